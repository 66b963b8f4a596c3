//! `teleop-certify check --batch`: one process answers many scenarios, each as the
//! single `check --json` of the same TOML would.

use std::io::Write;
use std::process::{Command, Stdio};
use teleop_common::config::{Gain, ProtocolKind, Scenario};

/// `v` without the solver's wall times (`solve_time_s`), which differ from run to run.
fn without_times(v: &serde_json::Value) -> serde_json::Value {
    match v {
        serde_json::Value::Object(m) => m
            .iter()
            .filter(|(k, _)| k.as_str() != "solve_time_s")
            .map(|(k, v)| (k.clone(), without_times(v)))
            .collect(),
        serde_json::Value::Array(a) => a.iter().map(without_times).collect(),
        other => other.clone(),
    }
}

/// What the single check says of a scenario file: exit code, its `--json` report
/// (null when it printed none) and its error message without the program's name.
fn single(path: &std::path::Path) -> (i32, serde_json::Value, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_teleop-certify"))
        .args(["check", "--json", "--scenario"])
        .arg(path)
        .output()
        .expect("run teleop-certify check");
    let report = serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let last = stderr.lines().last().unwrap_or("").trim();
    let message = last.strip_prefix("teleop: ").unwrap_or(last).to_string();
    (out.status.code().unwrap_or(-1), report, message)
}

/// The same scenarios through one `--batch` process: one answer per request, in
/// order, each with the single check's exit code, verdict and report (but the solver's
/// wall times), and the
/// single check's error message as `why_not` (not certified) or `error` (bad
/// input); the process ends by itself when its input does, exit 0.
#[test]
fn batch_answers_every_request_as_the_single_check_does() {
    let dir = std::env::temp_dir().join(format!("certify-batch-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let free = Scenario::builtin("free-motion").expect("built-in");
    let mut slow = free.clone();
    slow.sampling = 1.14;
    let mut kd40 = free.clone();
    for c in &mut kd40.slaves {
        c.kd = Gain::Scalar(40.0);
    }
    let mut tod = Scenario::builtin("bounded-force").expect("built-in");
    tod.protocol = ProtocolKind::Tod;
    let mut texts: Vec<String> = [&free, &slow, &kd40, &tod]
        .iter()
        .map(|s| s.to_toml())
        .collect();
    // Valid TOML, invalid scenario: bad input.
    texts.push(free.to_toml().replace("dt = 0.001", "dt = -1.0"));
    assert!(
        texts[4].contains("dt = -1.0"),
        "the bad scenario was not made"
    );

    let mut expected = Vec::new();
    for (k, text) in texts.iter().enumerate() {
        let path = dir.join(format!("s{k}.toml"));
        std::fs::write(&path, text).expect("write scenario");
        expected.push(single(&path));
    }
    let codes: Vec<i32> = expected.iter().map(|e| e.0).collect();
    assert_eq!(codes, [0, 1, 1, 0, 2], "the single checks' exit codes");

    let mut child = Command::new(env!("CARGO_BIN_EXE_teleop-certify"))
        .args(["check", "--batch"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start --batch");
    {
        let mut stdin = child.stdin.take().expect("stdin");
        for text in &texts {
            let line = serde_json::json!({ "scenario": text }).to_string();
            writeln!(stdin, "{line}").expect("send a request");
        }
    }
    let out = child.wait_with_output().expect("wait for --batch");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "stderr: {stderr}");
    let answers: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("an answer is one line of JSON"))
        .collect();
    assert_eq!(answers.len(), texts.len(), "one answer per request");
    for (k, (a, (code, report, message))) in answers.iter().zip(&expected).enumerate() {
        assert_eq!(a["exit_code"], *code, "request {k}: {a}");
        match code {
            0 | 1 => {
                assert_eq!(a["certified"], *code == 0, "request {k}: {a}");
                assert_eq!(
                    without_times(&a["report"]),
                    without_times(report),
                    "request {k}: the report differs"
                );
                assert!(a.get("error").is_none(), "request {k}: {a}");
            }
            _ => {
                assert!(a.get("certified").is_none(), "request {k}: {a}");
                let error = a["error"].as_str().unwrap_or("");
                // The file's name differs (`--batch request line 5`): the field and
                // the value are the same.
                assert!(
                    error.contains("dt") && message.contains("dt"),
                    "{error} / {message}"
                );
                assert!(error.contains("-1"), "{error}");
            }
        }
        match code {
            1 => assert_eq!(a["why_not"], message.as_str(), "request {k}"),
            _ => assert!(a.get("why_not").is_none(), "request {k}: {a}"),
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A line that is not a request is answered with an error naming its line and what
/// a request is (exit code 2), and the next request is still answered.
#[test]
fn batch_answers_a_bad_request_and_goes_on() {
    let free = Scenario::builtin("free-motion").expect("built-in");
    let input = format!(
        "{{\"scenario\": 3}}\n\n{}\n",
        serde_json::json!({ "scenario": free.to_toml() })
    );
    let mut child = Command::new(env!("CARGO_BIN_EXE_teleop-certify"))
        .args(["check", "--batch"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start --batch");
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(input.as_bytes())
        .expect("send");
    let out = child.wait_with_output().expect("wait");
    assert_eq!(out.status.code(), Some(0));
    let answers: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("JSON"))
        .collect();
    assert_eq!(answers.len(), 2, "{answers:?}");
    assert_eq!(answers[0]["exit_code"], 2);
    let error = answers[0]["error"].as_str().unwrap_or("");
    assert!(
        error.contains("request line 1") && error.contains("{\"scenario\": \"<TOML>\"}"),
        "{error}"
    );
    assert_eq!(answers[1]["certified"], true, "{}", answers[1]);
}

/// `--batch` takes its scenarios from stdin: with `--json`, `--run` or
/// `--write-weights` it is refused as bad input.
#[test]
fn batch_refuses_the_single_check_flags() {
    for flags in [
        &["--json"][..],
        &["--run", "x"],
        &["--write-weights", "x.toml"],
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_teleop-certify"))
            .args(["check", "--batch"])
            .args(flags)
            .stdin(Stdio::null())
            .output()
            .expect("run");
        assert_eq!(out.status.code(), Some(2), "{flags:?}");
    }
}
