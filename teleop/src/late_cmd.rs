//! `teleop late RUN_DIR [--json]`: who delayed each late wake-up of a run made with
//! `--trace-sched` (`teleop_files::wakers`): the counts and shares per cause, the
//! wakers, and the tasks that held the robots' CPUs while they waited. `--json`
//! prints the report alone, every late wake-up with its attribution.
//!
//! Exit codes: 0 printed; 2 not a run directory, or one without `sched.trace`; 1 a
//! file of it cannot be read.

use std::collections::BTreeMap;
use std::path::PathBuf;
use teleop_cli::CliError;
use teleop_files::run_dir::RunDir;
use teleop_files::wakers::{self, Report, WakersError};

/// Arguments of `teleop late`.
#[derive(Debug, clap::Args)]
pub struct LateArgs {
    /// A run directory of `scripts/run.sh --trace-sched`.
    #[arg(value_name = "RUN_DIR")]
    run_dir: PathBuf,
    /// Print the report as JSON (every late wake-up, attributed).
    #[arg(long)]
    json: bool,
}

/// µs with one decimal, from ns.
fn us(ns: f64) -> String {
    match ns.is_finite() {
        true => format!("{:.1}", ns / 1000.0),
        false => "–".into(),
    }
}

/// The mean of some values, NaN for none.
fn mean(v: impl Iterator<Item = i64>) -> f64 {
    let (n, sum) = v.fold((0u64, 0i64), |(n, s), x| (n + 1, s + x));
    match n {
        0 => f64::NAN,
        n => sum as f64 / n as f64,
    }
}

/// Runs `teleop late`.
pub fn run(a: LateArgs) -> Result<(), CliError> {
    let dir = RunDir::open(&a.run_dir)
        .map_err(|e| CliError::BadInput(format!("RUN_DIR '{}': {e}", a.run_dir.display())))?;
    let report = wakers::analyse(&dir).map_err(|e| match e {
        WakersError::NoTrace(_) => CliError::BadInput(format!(
            "RUN_DIR '{}': {e}; allowed: a run of scripts/run.sh --trace-sched",
            a.run_dir.display()
        )),
        WakersError::Read(_) => CliError::Failed(e.to_string()),
    })?;
    if a.json {
        let text = serde_json::to_string_pretty(&report)
            .map_err(|e| CliError::Failed(format!("cannot print the report: {e}")))?;
        teleop_cli::outln!("{text}");
        return Ok(());
    }
    for line in table(&report, &a.run_dir.display().to_string()) {
        teleop_cli::outln!("{line}");
    }
    Ok(())
}

/// The printed tables.
pub fn table(r: &Report, name: &str) -> Vec<String> {
    let mut out = vec![
        format!(
            "late wake-ups (> 100 µs) of {name}: {}, {} of them in the kernel trace",
            r.late, r.traced
        ),
        String::new(),
        "| cause | late wake-ups | share % | mean latency µs | before the wake-up µs | on the run queue µs |".into(),
        "|---|---|---|---|---|---|".into(),
    ];
    for c in &r.causes {
        let of = || r.wake_ups.iter().filter(|w| w.cause_label == c.cause);
        out.push(format!(
            "| {} | {} | {:.1} | {} | {} | {} |",
            c.cause,
            c.count,
            c.share_pct,
            us(mean(of().map(|w| w.late_ns))),
            us(mean(of().filter_map(|w| w.before_wake_ns))),
            us(mean(of().filter_map(|w| w.runqueue_ns))),
        ));
    }
    let mut wakers: BTreeMap<String, usize> = BTreeMap::new();
    for w in &r.wake_ups {
        if let Some(c) = &w.waker_class {
            *wakers.entry(c.clone()).or_default() += 1;
        }
    }
    let mut wakers: Vec<(String, usize)> = wakers.into_iter().collect();
    wakers.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    out.extend([
        String::new(),
        "Wakers (the task a timer interrupt hit; idle: the CPU was idle):".into(),
        String::new(),
        "| waker | late wake-ups |".into(),
        "|---|---|".into(),
    ]);
    out.extend(wakers.iter().map(|(w, n)| format!("| {w} | {n} |")));
    // Who held the CPUs, over every late wake-up.
    let mut held: BTreeMap<(String, String), (i64, usize)> = BTreeMap::new();
    for w in &r.wake_ups {
        for o in &w.occupants {
            let e = held.entry((o.comm.clone(), o.class.clone())).or_default();
            e.0 += o.ns;
            e.1 += 1;
        }
    }
    let mut held: Vec<_> = held.into_iter().collect();
    held.sort_by(|a, b| b.1.0.cmp(&a.1.0).then(a.0.cmp(&b.0)));
    out.extend([
        String::new(),
        "Who held the CPU while a late loop waited (the 10 longest, over every late wake-up):"
            .into(),
        String::new(),
        "| task | class | total µs | late wake-ups |".into(),
        "|---|---|---|---|".into(),
    ]);
    out.extend(held.iter().take(10).map(|((comm, class), (ns, n))| {
        format!("| {comm} | {class} | {} | {n} |", us(*ns as f64))
    }));
    out
}
