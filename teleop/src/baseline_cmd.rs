//! `teleop cyclictest-hgrm IN OUT`: turns cyclictest's `-h` histogram output into
//! an HdrHistogram percentile distribution, so the OS's own wake-up floor is drawn
//! and compared in the same format as our loops' (`teleop report` overlays it).
//!
//! Output of several threads (`cyclictest -t N`) gives OUT with every thread's
//! wake-ups pooled and, beside it, `cyclictest-thread<i>.hgrm` per thread, which
//! `teleop bench-table` compares one for one with the robots' processes.

use hdrhistogram::Histogram;
use std::path::PathBuf;
use teleop_cli::CliError;
use teleop_files::hdr::{histogram, read_cyclictest_threads, write_hgrm};

/// Arguments of `teleop cyclictest-hgrm`.
#[derive(Debug, clap::Args)]
pub struct CyclictestArgs {
    /// cyclictest's output with `-h N` (histogram rows `bucket count…`, µs buckets,
    /// a count column per thread).
    input: PathBuf,
    /// The `.hgrm` to write (conventionally `RUN_DIR/cyclictest.hgrm`).
    output: PathBuf,
}

/// Adds a thread's `(bucket µs, count)` rows to `h`.
fn record(h: &mut Histogram<u64>, rows: &[(u64, u64)]) -> Result<(), CliError> {
    for (bucket_us, count) in rows {
        if *count > 0 {
            // A bucket counts latencies in [b, b + 1) µs: record its lower edge.
            h.record_n((bucket_us * 1000).max(1), *count)
                .map_err(|e| CliError::BadInput(format!("bucket {bucket_us}: {e:?}")))?;
        }
    }
    Ok(())
}

/// Runs `teleop cyclictest-hgrm`.
pub fn run(a: CyclictestArgs) -> Result<(), CliError> {
    let text = std::fs::read_to_string(&a.input)
        .map_err(|e| CliError::BadInput(format!("cannot read {}: {e}", a.input.display())))?;
    let (threads, overflows) = read_cyclictest_threads(&text);
    if threads.iter().all(Vec::is_empty) {
        return Err(CliError::BadInput(format!(
            "{}: no histogram rows (run cyclictest with -h N)",
            a.input.display()
        )));
    }
    let write = |path: &std::path::Path, h: &Histogram<u64>| {
        write_hgrm(path, h)
            .map_err(|e| CliError::Failed(format!("cannot write {}: {e}", path.display())))
    };
    let mut pooled = histogram();
    for (i, rows) in threads.iter().enumerate() {
        record(&mut pooled, rows)?;
        if threads.len() > 1 {
            let mut h = histogram();
            record(&mut h, rows)?;
            let dir = a.output.parent().unwrap_or(std::path::Path::new("."));
            write(&dir.join(format!("cyclictest-thread{i}.hgrm")), &h)?;
        }
    }
    if overflows > 0 {
        teleop_cli::say!(
            "teleop: {overflows} cyclictest samples overflowed its histogram and are not in {}",
            a.output.display()
        );
    }
    write(&a.output, &pooled)
}
