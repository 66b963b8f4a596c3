//! `teleop cyclictest-hgrm IN OUT`: turns cyclictest's `-h` histogram output into
//! an HdrHistogram percentile distribution, so the OS's own wake-up floor is drawn
//! and compared in the same format as our loops' (`teleop report` overlays it).

use std::path::PathBuf;
use teleop_cli::CliError;
use teleop_files::hdr::{histogram, read_cyclictest, write_hgrm};

/// Arguments of `teleop cyclictest-hgrm`.
#[derive(Debug, clap::Args)]
pub struct CyclictestArgs {
    /// cyclictest's output with `-h N` (histogram rows `bucket count`, µs buckets).
    input: PathBuf,
    /// The `.hgrm` to write (conventionally `RUN_DIR/cyclictest.hgrm`).
    output: PathBuf,
}

/// Runs `teleop cyclictest-hgrm`.
pub fn run(a: CyclictestArgs) -> Result<(), CliError> {
    let text = std::fs::read_to_string(&a.input)
        .map_err(|e| CliError::BadInput(format!("cannot read {}: {e}", a.input.display())))?;
    let (rows, overflows) = read_cyclictest(&text);
    if rows.is_empty() {
        return Err(CliError::BadInput(format!(
            "{}: no histogram rows (run cyclictest with -h N)",
            a.input.display()
        )));
    }
    let mut h = histogram();
    for (bucket_us, count) in &rows {
        if *count > 0 {
            // A bucket counts latencies in [b, b + 1) µs: record its lower edge.
            h.record_n((bucket_us * 1000).max(1), *count)
                .map_err(|e| CliError::BadInput(format!("bucket {bucket_us}: {e:?}")))?;
        }
    }
    if overflows > 0 {
        teleop_cli::say!(
            "teleop: {overflows} cyclictest samples overflowed its histogram and are not in {}",
            a.output.display()
        );
    }
    write_hgrm(&a.output, &h)
        .map_err(|e| CliError::Failed(format!("cannot write {}: {e}", a.output.display())))
}
