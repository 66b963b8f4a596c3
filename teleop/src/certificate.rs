//! Whether a scenario is certified, asked of `teleop-certify check` as a subprocess:
//! the certification links OpenBLAS, which `teleop` must not load (see the crate
//! documentation), so `compare` and `sweep` run the sibling binary as `teleop
//! certify` and `scripts/run.sh`'s pre-flight do.
//!
//! The effective scenario (every override and swept value applied) goes to the check
//! as TOML on its standard input (`--scenario /dev/stdin`), so that what is certified
//! is exactly what is simulated and no file is written for it.

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use teleop_cli::CliError;
use teleop_common::config::Scenario;

/// The check's answer for one scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Certification {
    /// `certified` of `teleop certify check --json`: the theorem of the scenario's
    /// protocol holds at its h and MAD and every sampled inner loop is stable.
    pub certified: bool,
    /// Why not, in the check's own words (its last line on stderr); empty when
    /// certified.
    pub why_not: String,
}

/// The `teleop-certify` binary beside the running `teleop`.
pub fn certify_binary() -> Result<PathBuf, CliError> {
    let exe = std::env::current_exe()
        .map_err(|e| CliError::Failed(format!("cannot locate the teleop binary: {e}")))?;
    Ok(exe.with_file_name("teleop-certify"))
}

/// Runs `teleop-certify check --json` on `s`. Exit 0 is certified and 1 is not
/// (both with the JSON report on stdout); anything else is a failure of the check,
/// named with its stderr.
pub fn check(s: &Scenario) -> Result<Certification, CliError> {
    let path = certify_binary()?;
    let failed = |why: String| {
        CliError::Failed(format!(
            "cannot certify scenario `{}` with {}: {why} (build it with `cargo build --release -p teleop-certify`)",
            s.name,
            path.display()
        ))
    };
    let mut child = Command::new(&path)
        .args(["check", "--scenario", "/dev/stdin", "--json"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| failed(e.to_string()))?;
    let toml = s.standalone_toml();
    let written = child
        .stdin
        .take()
        .map(|mut stdin| stdin.write_all(toml.as_bytes()));
    let out = child
        .wait_with_output()
        .map_err(|e| failed(e.to_string()))?;
    if let Some(Err(e)) = written {
        return Err(failed(format!("cannot send it the scenario: {e}")));
    }
    let stderr = String::from_utf8_lossy(&out.stderr);
    let last_line = stderr.lines().last().unwrap_or("").trim().to_string();
    let code = out.status.code();
    if !matches!(code, Some(0 | 1)) {
        let status = code.map_or_else(|| "killed by a signal".to_string(), |c| format!("exit {c}"));
        return Err(failed(format!("{status}: {last_line}")));
    }
    let report: serde_json::Value = serde_json::from_slice(&out.stdout)
        .map_err(|e| failed(format!("its JSON report does not parse: {e}")))?;
    let certified = report["certified"]
        .as_bool()
        .ok_or_else(|| failed("its JSON report has no boolean `certified`".to_string()))?;
    if certified != (code == Some(0)) {
        return Err(failed(format!(
            "its report says certified = {certified} but it exited {code:?}"
        )));
    }
    // The check's message starts with its program name; the caller names the
    // context itself.
    let why_not = match certified {
        true => String::new(),
        false => last_line
            .split_once(": ")
            .map_or(last_line.as_str(), |(_, m)| m)
            .to_string(),
    };
    Ok(Certification { certified, why_not })
}
