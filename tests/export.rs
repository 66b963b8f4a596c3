//! `teleop export mcap`: a run as one MCAP file that Foxglove, Lichtblick,
//! PlotJuggler and the Python `mcap` package read.

use std::collections::BTreeMap;
use teleop_tests::{TempDir, read_csv, run_in};

/// Every message of the file, by topic, as JSON, read with the `mcap` crate.
fn messages(path: &std::path::Path) -> BTreeMap<String, Vec<(u64, serde_json::Value)>> {
    let bytes = std::fs::read(path).expect("the mcap file");
    let mut out: BTreeMap<String, Vec<(u64, serde_json::Value)>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).expect("an mcap file") {
        let m = m.expect("a message");
        assert_eq!(m.channel.message_encoding, "json");
        let schema = m.channel.schema.as_ref().expect("a schema");
        assert_eq!(schema.encoding, "jsonschema");
        let v: serde_json::Value = serde_json::from_slice(&m.data).expect("json");
        out.entry(m.channel.topic.clone())
            .or_default()
            .push((m.log_time, v));
    }
    out
}

/// A simulated run exported to MCAP reads back with one joint-state message per
/// trace row and robot, one error message per row and slave, one grant per line of
/// grants.csv, every value bit-equal to the CSV's and every log time the row's t;
/// the arms' poses are there for Foxglove's 3-D panel; and the Python `mcap`
/// package (when installed: scripts/test.sh installs it) counts the same.
#[test]
fn a_run_exported_to_mcap_reads_back_value_for_value() {
    let tmp = TempDir::new("export-mcap");
    let dir = tmp.path();
    run_in(
        dir,
        "teleop",
        &["sim", "--duration", "2", "--out", "run", "--quiet"],
    )
    .expect_code(0);
    let r = run_in(
        dir,
        "teleop",
        &["export", "mcap", "run", "--out", "run.mcap"],
    );
    assert_eq!(r.code(), 0, "{}", r.describe());
    let msgs = messages(&dir.join("run.mcap"));
    let (header, rows) = read_csv(&dir.join("run/trace.csv"));
    let col = |name: &str| header.iter().position(|h| h == name).expect(name);
    for robot in ["master", "slave1", "slave2", "slave3"] {
        let js = &msgs[&format!("/{robot}/joint_state")];
        assert_eq!(js.len(), rows.len(), "{robot}: a message per row");
        let tag = match robot {
            "master" => "m".to_string(),
            s => format!("s{}", &s[5..]),
        };
        for (row, (log_time, m)) in rows.iter().zip(js) {
            assert_eq!(*log_time, (row[0] * 1e9).round() as u64);
            for (key, prefix) in [("q", "q"), ("dq", "dq"), ("tau", "tau"), ("f", "f")] {
                for j in 1..=2 {
                    let want = row[col(&format!("{prefix}{tag}_{j}"))];
                    let got = m[key][j - 1].as_f64().expect("a number");
                    assert_eq!(got.to_bits(), want.to_bits(), "{robot} {key}_{j}");
                }
            }
        }
    }
    for i in 1..=3 {
        let e = &msgs[&format!("/slave{i}/error")];
        assert_eq!(e.len(), rows.len());
        let last = &e[e.len() - 1].1["e"][1];
        let want = rows[rows.len() - 1][col(&format!("e{i}_2"))];
        assert_eq!(last.as_f64().map(f64::to_bits), Some(want.to_bits()));
    }
    let grants = std::fs::read_to_string(dir.join("run/grants.csv")).expect("grants");
    assert_eq!(msgs["/grants"].len(), grants.lines().count() - 1);
    let tf = &msgs["/tf"];
    assert_eq!(tf.len(), rows.len().div_ceil(10), "every 10th row");
    assert_eq!(tf[0].1["transforms"].as_array().map(Vec::len), Some(16));

    // Outside Rust: the Python `mcap` package, if there.
    let py = std::process::Command::new("python3")
        .args(["-c", "import mcap"])
        .status();
    if !py.is_ok_and(|s| s.success()) {
        teleop_cli::say!(
            "export: the Python `mcap` package is not installed: its read-back is skipped"
        );
        return;
    }
    let script = "import sys, collections\n\
        from mcap.reader import make_reader\n\
        c = collections.Counter()\n\
        with open(sys.argv[1], 'rb') as f:\n\
        \x20   for schema, channel, message in make_reader(f).iter_messages():\n\
        \x20       c[channel.topic] += 1\n\
        print(c['/master/joint_state'], c['/slave3/error'], c['/grants'], c['/tf'])\n";
    let out = std::process::Command::new("python3")
        .args(["-c", script, "run.mcap"])
        .current_dir(dir)
        .output()
        .expect("python3");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let counts = String::from_utf8_lossy(&out.stdout).trim().to_string();
    let want = format!(
        "{} {} {} {}",
        rows.len(),
        rows.len(),
        grants.lines().count() - 1,
        tf.len()
    );
    assert_eq!(counts, want, "what Python reads");
}

/// A directory that is not a run is refused (exit 2), naming it, and nothing is
/// written.
#[test]
fn exporting_what_is_not_a_run_is_refused() {
    let tmp = TempDir::new("export-bad");
    let dir = tmp.path();
    std::fs::create_dir_all(dir.join("empty")).expect("dir");
    let r = run_in(dir, "teleop", &["export", "mcap", "empty"]);
    assert_eq!(r.code(), 2, "{}", r.describe());
    assert!(r.stderr().contains("scenario.toml"), "{}", r.describe());
    assert!(!dir.join("empty/run.mcap").exists());
}
