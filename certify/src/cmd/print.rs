//! What every report shares: the theorem's name, JSON on stdout, certified seconds.

use teleop_cli::CliError;
use teleop_common::config::ProtocolKind;

use crate::theorems::TodReading;

/// The theorem and equations behind a protocol's verdict, for the reports.
pub(super) fn theorem(protocol: ProtocolKind, reading: TodReading) -> String {
    match (protocol, reading) {
        (ProtocolKind::Rr, _) => "Theorem 1 (RR, eq:LMI_RR)".into(),
        (ProtocolKind::Tod, TodReading::Paper) => {
            "Theorem 2 (TOD, eq:Omega_TOD + eq:LMI_TOD, paper reading j ≠ i)".into()
        }
        (ProtocolKind::Tod, TodReading::AnyScheduled) => {
            "Theorem 2 (TOD, eq:Omega_TOD + eq:LMI_TOD, any-scheduled reading j ≠ i_k*)".into()
        }
    }
}

/// Prints `value` as pretty JSON on stdout.
pub(super) fn print_json(value: &impl serde::Serialize) -> Result<(), CliError> {
    use std::io::Write;
    let text = serde_json::to_string_pretty(value)
        .map_err(|e| CliError::Failed(format!("cannot encode JSON: {e}")))?;
    match writeln!(std::io::stdout().lock(), "{text}") {
        // A reader that stopped early (`| head`) is not a failure of ours.
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(CliError::Failed(format!("cannot write to stdout: {e}")))
        }
        _ => Ok(()),
    }
}

/// A certified value (a lower bound of the supremum) printed without rounding up:
/// truncated to five decimals.
pub(super) fn seconds(v: f64) -> String {
    format!("{:.5}", (v * 1e5).floor() / 1e5)
}
