//! `teleop bench-table WORK --duration S --policy P`: the Markdown of
//! `BENCHMARKS.md` from the run directories `scripts/bench.sh` leaves in `WORK`:
//! `ct-<load>/cyclictest.hgrm` (cyclictest's wake-up floor), `iox-<load>` and
//! `udp-<load>` (N = 3 over iceoryx2 and UDP), `iox-n<N>-<load>` (N = 2, 8, 16, 32),
//! for `<load>` `idle` and `loaded`. Every figure is read through [`RunDir`]: the
//! robots' and the scheduler's stats, typed, and the baseline's `.hgrm`.
//!
//! A case whose run has no `summary.json` (its merge never ran) is a row saying the
//! run failed. Values print as Python's `{:.1f}` does, `nan` for a figure with no data.
//!
//! Exit codes: 0 printed; 2 bad arguments.

use std::path::{Path, PathBuf};
use teleop_cli::CliError;
use teleop_files::run_dir::RunDir;
use teleop_files::stats::{RobotStats, SchedulerStats};

/// Arguments of `teleop bench-table`.
#[derive(Debug, clap::Args)]
pub struct BenchTableArgs {
    /// The directory `scripts/bench.sh` ran its cases in.
    #[arg(value_name = "WORK")]
    work: PathBuf,
    /// Seconds per case, as given to bench.sh (quoted in the text).
    #[arg(long, value_name = "S")]
    duration: String,
    /// Scheduling policy of the processes (quoted in the text).
    #[arg(long, value_name = "POLICY")]
    policy: String,
}

/// What a case's run left: its robot processes' and scheduler's stats.
struct Case {
    robots: Vec<RobotStats>,
    scheduler: Option<SchedulerStats>,
}

impl Case {
    /// The run in `work/name`, `None` if it has no `summary.json`.
    fn read(work: &Path, name: &str) -> Option<Case> {
        let path = work.join(name);
        if !path.join("summary.json").exists() {
            return None;
        }
        let dir = RunDir::open(&path).ok()?;
        let slaves = dir.scenario().map(|s| s.n_slaves()).unwrap_or(0);
        let robots = dir
            .robot_processes(slaves)
            .into_iter()
            .filter_map(|p| dir.robot_stats(p).ok())
            .collect();
        Some(Case {
            robots,
            scheduler: dir.scheduler_stats().ok(),
        })
    }

    /// The median over the robot processes (the upper one of an even count) of each
    /// one's `metric` percentile `pick`, in µs.
    fn pooled(&self, metric: &str, pick: fn(&teleop_files::hdr::LatencySummary) -> u64) -> f64 {
        let mut v: Vec<f64> = self
            .robots
            .iter()
            .filter_map(|r| r.latency.get(metric))
            .map(|l| pick(l) as f64 / 1000.0)
            .collect();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    }

    /// Overruns per step over every robot process, in %.
    fn overrun_pct(&self) -> f64 {
        let steps: i64 = self.robots.iter().map(|r| r.steps).sum();
        let overruns: u64 = self.robots.iter().map(|r| r.overruns).sum();
        if steps == 0 {
            f64::NAN
        } else {
            100.0 * overruns as f64 / steps as f64
        }
    }

    /// The scheduler's transport latency percentile `pick`, in µs.
    fn transport(&self, pick: fn(&teleop_files::hdr::LatencySummary) -> u64) -> f64 {
        self.scheduler
            .as_ref()
            .and_then(|s| s.latency.get("transport"))
            .map_or(f64::NAN, |t| pick(t) as f64 / 1000.0)
    }

    /// Missed steps over every robot process.
    fn missed(&self) -> u64 {
        self.robots.iter().map(|r| r.missed_steps).sum()
    }
}

fn p50(l: &teleop_files::hdr::LatencySummary) -> u64 {
    l.p50
}

fn p99(l: &teleop_files::hdr::LatencySummary) -> u64 {
    l.p99
}

/// The value at quantile `q` of an `.hgrm`: the first row at or above it, else the
/// last row, `NaN` for a file that is missing or has none.
fn hgrm_q(dir: &Path, name: &str, q: f64) -> f64 {
    let rows = RunDir::open(dir)
        .ok()
        .and_then(|d| d.hgrm(name).ok())
        .unwrap_or_default();
    rows.iter()
        .find(|r| r.1 >= q)
        .or(rows.last())
        .map_or(f64::NAN, |r| r.0)
}

/// `v` with `digits` decimals, as Python's `f"{v:.Nf}"` (`nan`, `inf`).
fn fixed(v: f64, digits: usize) -> String {
    if v.is_nan() {
        "nan".into()
    } else if v.is_infinite() {
        if v > 0.0 { "inf" } else { "-inf" }.into()
    } else {
        format!("{v:.digits$}")
    }
}

fn f1(v: f64) -> String {
    fixed(v, 1)
}

/// The lines of `BENCHMARKS.md`.
pub fn table(work: &Path, duration: &str, policy: &str) -> Vec<String> {
    let mut lines: Vec<String> = vec![
        "# Benchmarks".into(),
        String::new(),
        format!(
            "`scripts/bench.sh --duration {duration}`, policy {policy}, on this machine \
             (a 2-core VM whose host pauses it: tails past p99 belong to the VM). \
             Latencies in µs. Wake-up: the median over the robot processes of each one's \
             percentile; transport: robot → scheduler sample latency (send timestamp to \
             receive), the scheduler spinning from s_k while it waits for the samples."
        ),
        String::new(),
        "## N = 3, idle and loaded".into(),
        String::new(),
        "| case | wake p50 | wake p99 | cyclictest p50 | cyclictest p99 | wake p50 ratio | wake p99 ratio | transport p50 | transport p99 | UDP p50 | UDP p99 | UDP/iox p50 | overruns % |".into(),
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|".into(),
    ];
    for load in ["idle", "loaded"] {
        let iox = Case::read(work, &format!("iox-{load}"));
        let udp = Case::read(work, &format!("udp-{load}"));
        let ct = work.join(format!("ct-{load}"));
        let (Some(iox), true) = (iox, ct.join("cyclictest.hgrm").exists()) else {
            lines.push(format!(
                "| {load} | run failed, see logs | | | | | | | | | | | |"
            ));
            continue;
        };
        let (c50, c99) = (
            hgrm_q(&ct, "cyclictest.hgrm", 0.5),
            hgrm_q(&ct, "cyclictest.hgrm", 0.99),
        );
        let (w50, w99) = (iox.pooled("wake", p50), iox.pooled("wake", p99));
        let (t50, t99) = (iox.transport(p50), iox.transport(p99));
        let (u50, u99) = udp.as_ref().map_or((f64::NAN, f64::NAN), |u| {
            (u.transport(p50), u.transport(p99))
        });
        lines.push(format!(
            "| {load} | {} | {} | {} | {} | {}× | {}× | {} | {} | {} | {} | {}× | {} |",
            f1(w50),
            f1(w99),
            f1(c50),
            f1(c99),
            fixed(w50 / c50, 2),
            fixed(w99 / c99, 2),
            f1(t50),
            f1(t99),
            f1(u50),
            f1(u99),
            fixed(u50 / t50, 2),
            fixed(iox.overrun_pct(), 2)
        ));
    }
    lines.extend([
        String::new(),
        "## Scaling with N (iceoryx2)".into(),
        String::new(),
        "| load | N | wake p50 | wake p99 | transport p50 | transport p99 | overruns % | missed steps |".into(),
        "|---|---|---|---|---|---|---|---|".into(),
    ]);
    for load in ["idle", "loaded"] {
        for n in [2, 3, 8, 16, 32] {
            let name = match n {
                3 => format!("iox-{load}"),
                _ => format!("iox-n{n}-{load}"),
            };
            let Some(s) = Case::read(work, &name) else {
                lines.push(format!("| {load} | {n} | run failed | | | | | |"));
                continue;
            };
            lines.push(format!(
                "| {load} | {n} | {} | {} | {} | {} | {} | {} |",
                f1(s.pooled("wake", p50)),
                f1(s.pooled("wake", p99)),
                f1(s.transport(p50)),
                f1(s.transport(p99)),
                fixed(s.overrun_pct(), 2),
                s.missed()
            ));
        }
    }
    lines.extend([
        String::new(),
        "Targets (benchmark, never a test): wake p50 and p99 within 1.2× of cyclictest's; \
         iceoryx2 transport p50 at least 2× lower than UDP's; N = 32 with overruns below 1 %."
            .into(),
    ]);
    lines
}

/// Runs `teleop bench-table`.
pub fn run(a: BenchTableArgs) -> Result<(), CliError> {
    if !a.work.is_dir() {
        return Err(CliError::BadInput(format!(
            "WORK {}: not a directory",
            a.work.display()
        )));
    }
    teleop_cli::outln!("{}", table(&a.work, &a.duration, &a.policy).join("\n"));
    Ok(())
}
