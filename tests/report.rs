//! `teleop report` as a user runs it: on short `teleop sim` runs, alone and RR
//! against TOD, with and without latency histograms, and on bad input.

use std::fs;
use std::path::Path;
use teleop_tests::{TempDir, run_in};

/// Every figure is at least this wide and tall (px); the per-joint ones set joints
/// (a) and (b) side by side, [`TWO_COLUMNS`] wide.
const WIDTH: u32 = 1200;
const HEIGHT: u32 = 500;
/// The width of a figure of two columns of panels.
const TWO_COLUMNS: u32 = 1600;

/// The figures drawn from any `teleop sim` run.
const RUN_FIGURES: [&str; 5] = [
    "positions",
    "errors",
    "velocities",
    "end_effector",
    "grants",
];

/// Runs a short simulation into `dir/out`.
fn sim(dir: &Path, out: &str, extra: &[&str]) {
    let mut args = vec!["sim", "--duration", "2", "--out", out, "--quiet"];
    args.extend_from_slice(extra);
    run_in(dir, "teleop", &args).expect_code(0);
}

/// A light structural check of an SVG: an `<svg` root that is closed, and text in it
/// (plotters writes labels as `<text>`; none would mean the labels were lost).
fn check_svg(path: &Path, must_contain: &str) -> (u32, u32) {
    let text = fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(!text.is_empty(), "{} is empty", path.display());
    let head = text.trim_start();
    assert!(
        head.starts_with("<svg") || head.starts_with("<?xml"),
        "{} does not start with <svg or <?xml: {:?}",
        path.display(),
        &head[..head.len().min(60)]
    );
    assert!(text.contains("</svg>"), "{} has no </svg>", path.display());
    assert!(text.contains("<text"), "{} has no text", path.display());
    assert!(
        text.contains(must_contain),
        "{} lacks `{must_contain}`",
        path.display()
    );
    let attr = |name: &str| -> u32 {
        let key = format!("{name}=\"");
        text.find(&key)
            .and_then(|i| text[i + key.len()..].split('"').next())
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("{} has no {name}", path.display()))
    };
    (attr("width"), attr("height"))
}

/// Checks the PNG signature and reads width and height from the IHDR chunk, which
/// the PNG specification requires to come first.
fn png_size(path: &Path) -> (u32, u32) {
    let bytes = fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        bytes.len() > 33,
        "{} is too short for a PNG",
        path.display()
    );
    assert_eq!(
        &bytes[..8],
        b"\x89PNG\r\n\x1a\n",
        "{} has no PNG signature",
        path.display()
    );
    assert_eq!(&bytes[8..12], &[0, 0, 0, 13], "IHDR length");
    assert_eq!(&bytes[12..16], b"IHDR", "{}: first chunk", path.display());
    let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    // A blank 1200×900 canvas deflates to a few kB; curves and text make tens.
    assert!(
        bytes.len() > 20_000,
        "{} is only {} bytes: is it blank?",
        path.display(),
        bytes.len()
    );
    (be(&bytes[16..20]), be(&bytes[20..24]))
}

/// Checks `<stem>.svg` and `<stem>.png` in `dir`.
/// The SVG and the PNG are the same drawing, so of one size, at least
/// [`WIDTH`]×[`HEIGHT`]; the per-joint figures (positions, errors, velocities,
/// forces) are two columns wide.
fn check_figure(dir: &Path, stem: &str, svg_text: &str) {
    let svg = check_svg(&dir.join(format!("{stem}.svg")), svg_text);
    let png = png_size(&dir.join(format!("{stem}.png")));
    assert_eq!(png, svg, "{stem}.png against {stem}.svg");
    assert!(png.0 >= WIDTH && png.1 >= HEIGHT, "{stem}: {png:?}");
    let per_joint = ["positions", "errors", "velocities", "forces"];
    if per_joint
        .iter()
        .any(|p| stem.trim_start_matches("b_") == *p)
    {
        assert_eq!(png.0, TWO_COLUMNS, "{stem}: joints side by side");
    }
}

/// Every picture in `dir` is referenced by `dir/report.md`; returns how many.
fn check_report_links(dir: &Path) -> usize {
    let md = fs::read_to_string(dir.join("report.md")).expect("report.md");
    let mut n = 0;
    for e in fs::read_dir(dir).expect("list") {
        let name = e.expect("entry").file_name().to_string_lossy().into_owned();
        if name.ends_with(".svg") || name.ends_with(".png") {
            assert!(
                md.contains(&format!("({name})")),
                "report.md does not link {name}"
            );
            n += 1;
        }
    }
    n
}

/// RR against TOD: each run's figures (B's prefixed `b_`), the comparison plot, and
/// report.md with the metrics of both side by side and a link to every picture.
#[test]
fn report_of_rr_against_tod_draws_and_links_every_figure() {
    let dir = TempDir::new("report-two");
    sim(dir.path(), "a", &[]);
    sim(dir.path(), "b", &["--protocol", "tod"]);
    let out = run_in(dir.path(), "teleop", &["report", "a", "b"]).expect_code(0);
    assert!(out.stdout().contains("report.md"), "{}", out.describe());

    let a = dir.path().join("a");
    for stem in RUN_FIGURES {
        check_figure(&a, stem, "RR (free-motion)");
        check_figure(&a, &format!("b_{stem}"), "TOD (free-motion)");
    }
    check_figure(&a, "compare", "RR (free-motion) against TOD (free-motion)");
    check_svg(&a.join("positions.svg"), "formation centre");
    check_svg(&a.join("grants.svg"), "T_k as drawn");
    assert!(
        !a.join("forces.svg").exists(),
        "free motion has no wall forces to plot"
    );
    assert!(
        !a.join("latency_wake.svg").exists(),
        "a sim run has no histograms"
    );
    assert_eq!(check_report_links(&a), 2 * (2 * RUN_FIGURES.len() + 1));

    let md = fs::read_to_string(a.join("report.md")).expect("report.md");
    assert!(md.contains("## Comparison: RR (free-motion) against TOD (free-motion)"));
    // The comparison table's cost row shows both runs' summary.json costs, A first.
    let row = md
        .lines()
        .find(|l| l.starts_with("| cost"))
        .expect("a cost row");
    let shown: Vec<f64> = row
        .split('|')
        .filter_map(|c| c.trim().parse().ok())
        .collect();
    assert_eq!(shown.len(), 2, "{row}");
    for (run, v) in ["a", "b"].iter().zip(shown) {
        let s = teleop_tests::read_json(&dir.path().join(run).join("summary.json"));
        let cost = s["cost"].as_f64().expect("cost");
        assert!(
            (v - cost).abs() <= 1e-3 * cost,
            "{run}: cost {cost}, shown {v}"
        );
    }
    assert!(md.contains("No latency histograms"));
    assert!(
        !dir.path().join("b").join("report.md").exists(),
        "output goes to RUN_DIR only"
    );
}

/// A `.hgrm` in HdrHistogram's percentile-distribution format, values in µs.
fn hgrm(scale: f64) -> String {
    let mut s = String::from("       Value     Percentile TotalCount 1/(1-Percentile)\n\n");
    for k in 0..=20 {
        let p = 1.0 - 0.5f64.powf(k as f64 / 2.0);
        let v = scale * (1.0 + k as f64);
        s += &format!(
            "{v:12.3} {p:2.12} {:10} {:14.2}\n",
            (p * 1000.0) as u64,
            1.0 / (1.0 - p)
        );
    }
    s += &format!("{:12.3} {:2.12} {:10}\n", scale * 30.0, 1.0, 1000);
    s + "#[Mean    =        6.000, StdDeviation   =        3.000]\n"
}

/// Wall contact adds the torque figure and the input forces in N (the operator's
/// F(t), the wall's force on each slave); histograms in the run directory add one
/// latency figure per metric with the cyclictest baseline; --out puts everything
/// elsewhere and leaves the run directory as it was.
#[test]
fn report_draws_forces_and_latency_curves_into_out_dir() {
    let dir = TempDir::new("report-wall");
    sim(dir.path(), "w", &["--scenario", "wall-contact"]);
    let w = dir.path().join("w");
    fs::write(w.join("master.wake.hgrm"), hgrm(2.0)).expect("write");
    fs::write(w.join("slave1.wake.hgrm"), hgrm(3.0)).expect("write");
    fs::write(w.join("scheduler.transport.hgrm"), hgrm(5.0)).expect("write");
    fs::write(w.join("cyclictest.hgrm"), hgrm(1.0)).expect("write");
    let before: Vec<_> = fs::read_dir(&w).expect("list").collect();

    run_in(dir.path(), "teleop", &["report", "w", "--out", "c"]).expect_code(0);
    let c = dir.path().join("c");
    for stem in RUN_FIGURES {
        check_figure(&c, stem, "wall-contact");
    }
    check_figure(&c, "forces", "mean_i f_si");
    check_figure(&c, "force_input", "F(t)");
    check_svg(&c.join("force_input.svg"), "wall on slave 3");
    check_figure(&c, "latency_wake", "cyclictest");
    check_figure(&c, "latency_transport", "scheduler");
    check_svg(&c.join("latency_wake.svg"), "slave1");
    assert_eq!(check_report_links(&c), 2 * (RUN_FIGURES.len() + 4));
    let md = fs::read_to_string(c.join("report.md")).expect("report.md");
    // The percentile table: count from the last row, p50 and p90 the first rows at
    // or above 50 % (k = 2: 2·3 µs) and 90 % (k = 7: 2·8 µs).
    assert!(
        md.contains("| master | wake-up latency (actual wake − deadline) | 1000 | 6 | 16 |"),
        "{md}"
    );
    assert!(md.contains("| cyclictest |"), "{md}");
    assert_eq!(
        fs::read_dir(&w).expect("list").count(),
        before.len(),
        "--out leaves RUN_DIR alone"
    );
}

/// A missing run directory is bad input (exit 2) named in the message, and nothing
/// is written, not even for the run that does exist.
#[test]
fn report_of_a_missing_run_dir_exits_2_naming_it() {
    let dir = TempDir::new("report-missing");
    let r = run_in(dir.path(), "teleop", &["report", "no-such-run"]).expect_code(2);
    assert!(r.stderr().contains("no-such-run"), "{}", r.describe());
    assert!(r.stderr().contains("RUN_DIR"), "{}", r.describe());

    sim(dir.path(), "a", &[]);
    let r = run_in(dir.path(), "teleop", &["report", "a", "nor-this-one"]).expect_code(2);
    assert!(r.stderr().contains("nor-this-one"), "{}", r.describe());
    assert!(
        !dir.path().join("a").join("report.md").exists(),
        "bad input writes nothing"
    );
}

/// A malformed trace is bad input whose message names the file, the line and the
/// column; a directory with no run files at all is not a run.
#[test]
fn report_rejects_malformed_and_empty_run_dirs() {
    let dir = TempDir::new("report-bad");
    sim(dir.path(), "a", &[]);
    let trace = dir.path().join("a").join("trace.csv");
    let text = fs::read_to_string(&trace).expect("trace");
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let mut fields: Vec<&str> = lines[3].split(',').collect();
    fields[1] = "oops";
    lines[3] = fields.join(",");
    fs::write(&trace, lines.join("\n") + "\n").expect("write");
    let r = run_in(dir.path(), "teleop", &["report", "a"]).expect_code(2);
    let err = r.stderr();
    assert!(
        err.contains("trace.csv") && err.contains("line 4") && err.contains("qm_1"),
        "{}",
        r.describe()
    );

    fs::create_dir_all(dir.path().join("empty")).expect("mkdir");
    let r = run_in(dir.path(), "teleop", &["report", "empty"]).expect_code(2);
    assert!(
        r.stderr().contains("not a run directory"),
        "{}",
        r.describe()
    );
}
