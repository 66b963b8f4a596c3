//! `teleop bench-table WORK --duration S --policy P`: the Markdown of
//! `BENCHMARKS.md` from the run directories `scripts/bench.sh` leaves in `WORK`:
//! `ct-<load>/cyclictest.hgrm` (cyclictest's wake-up floor), `iox-<load>` and
//! `udp-<load>` (N = 3 over iceoryx2 and UDP), `iox-n<N>-<load>` (N = 2, 8, 16, 32),
//! for `<load>` `idle` and `loaded`, and `netns` (N = 3 across five hosts through
//! the Zenoh tunnel, `--netns-skew 1000`, when bench.sh could run it). Every figure
//! is read through [`RunDir`]: the robots' and the scheduler's stats, typed, the
//! receivers' `<role>.deliveries.csv`, and the baseline's `.hgrm`.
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
    dir: RunDir,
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
            dir,
        })
    }

    /// The scheduler's send lateness percentile `pick` (send − s_k), in µs.
    fn send(&self, pick: fn(&teleop_files::hdr::LatencySummary) -> u64) -> f64 {
        self.scheduler_latency("lateness", pick)
    }

    /// The scheduler's `metric` percentile `pick`, in µs.
    fn scheduler_latency(
        &self,
        metric: &str,
        pick: fn(&teleop_files::hdr::LatencySummary) -> u64,
    ) -> f64 {
        self.scheduler
            .as_ref()
            .and_then(|s| s.latency.get(metric))
            .map_or(f64::NAN, |t| pick(t) as f64 / 1000.0)
    }

    /// Over every receiver's deliveries: received − s_k at p50 and p99 (µs), how
    /// many arrived after their t_k, how many took effect late, and of how many.
    fn deliveries(&self) -> (f64, f64, usize, usize, usize) {
        let mut received = Vec::new();
        let (mut after, mut late) = (0, 0);
        for name in self.dir.delivery_files() {
            for d in self.dir.deliveries(&name).unwrap_or_default() {
                received.push((d.received_ns - d.s_k_ns) as f64 / 1000.0);
                after += usize::from(d.received_ns > d.t_k_ns);
                late += usize::from(d.late);
            }
        }
        received.sort_by(f64::total_cmp);
        let q = |p: f64| {
            received
                .get(((received.len() as f64 * p) as usize).min(received.len().saturating_sub(1)))
                .copied()
                .unwrap_or(f64::NAN)
        };
        (q(0.5), q(0.99), after, late, received.len())
    }

    /// The robots' clock-offset estimates against the truth: the largest error and
    /// the median uncertainty, in µs. The truth is each host's `monotonic_skew_s`
    /// in `hosts.json` (the scheduler's minus the robot's), 0 without one.
    fn offset_error(&self) -> (f64, f64) {
        let skews: std::collections::BTreeMap<String, i64> =
            std::fs::read_to_string(self.dir.file("hosts.json"))
                .ok()
                .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
                .and_then(|v| v["hosts"].as_array().cloned())
                .unwrap_or_default()
                .iter()
                .filter_map(|h| {
                    Some((
                        h["role"].as_str()?.to_string(),
                        h["monotonic_skew_s"].as_i64()?,
                    ))
                })
                .collect();
        let skew = |role: &str| skews.get(role).copied().unwrap_or(0) * 1_000_000_000;
        let mut worst = f64::NAN;
        let mut u: Vec<f64> = Vec::new();
        for r in &self.robots {
            let truth = skew("scheduler") - skew(&r.role);
            let error = (r.clock_offset_ns - truth).abs() as f64 / 1000.0;
            worst = if worst.is_nan() {
                error
            } else {
                worst.max(error)
            };
            if let Some(x) = r.clock_uncertainty_ns {
                u.push(x as f64 / 1000.0);
            }
        }
        u.sort_by(f64::total_cmp);
        (worst, u.get(u.len() / 2).copied().unwrap_or(f64::NAN))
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
        self.scheduler_latency("transport", pick)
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
        "## Across hosts (N = 3, idle)".into(),
        String::new(),
        "One-way: a delivery's receive minus its send, on the scheduler's clock through \
         each robot's offset estimate (median over the robots). Send: the scheduler's send \
         minus s_k (it sends at the grant, ahead of t_k, after waiting for the samples). \
         Received: receive minus s_k over every delivery; after t_k: deliveries that \
         arrived after their t_k; late: that took effect after their step (arrived late, or \
         the loop was behind). Offset error: |estimate − true offset| at worst, the truth \
         being the hosts' CLOCK_MONOTONIC skews; uncertainty: half the best round trip, \
         median."
            .into(),
        String::new(),
        "| case | one-way p50 | one-way p99 | send p50 | send p99 | received p50 | received p99 | after t_k | late | offset error max | uncertainty median |".into(),
        "|---|---|---|---|---|---|---|---|---|---|---|".into(),
    ]);
    for (name, label) in [
        ("iox-idle", "iceoryx2, one host"),
        ("udp-idle", "UDP loopback, one host"),
        (
            "netns",
            "iceoryx2 + Zenoh tunnel, 5 hosts (`--netns --netns-skew 1000`)",
        ),
    ] {
        let Some(c) = Case::read(work, name) else {
            let why = match work.join(format!("{name}.skipped")).exists() {
                true => "skipped: needs root and the tunnel (`scripts/deps.sh --netns`)",
                false => "run failed, see logs",
            };
            lines.push(format!("| {label} | {why} | | | | | | | | | |"));
            continue;
        };
        let (r50, r99, after, late, count) = c.deliveries();
        let (error, u) = c.offset_error();
        lines.push(format!(
            "| {label} | {} | {} | {} | {} | {} | {} | {after} of {count} | {late} | {} | {} |",
            f1(c.pooled("transport", p50)),
            f1(c.pooled("transport", p99)),
            f1(c.send(p50)),
            f1(c.send(p99)),
            f1(r50),
            f1(r99),
            f1(error),
            f1(u)
        ));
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

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_common::config::Scenario;

    /// The across-hosts row reads each robot's offset error against the skews in
    /// `hosts.json` (slave i's clock i·1000 s ahead: true offset −i·1000 s) and the
    /// receivers' deliveries: one arrived after its t_k, one took effect late.
    #[test]
    fn across_hosts_row_reads_offsets_against_skews_and_the_deliveries() {
        let work = std::env::temp_dir().join(format!("bench-table-{}", std::process::id()));
        let run = work.join("netns");
        std::fs::create_dir_all(&run).expect("dir");
        let s = Scenario::builtin("free-motion").expect("built-in");
        std::fs::write(run.join("scenario.toml"), s.to_toml()).expect("scenario");
        std::fs::write(run.join("summary.json"), "{}").expect("summary");
        let mut hosts = Vec::new();
        for (i, role) in ["scheduler", "master", "slave1", "slave2", "slave3"]
            .iter()
            .enumerate()
        {
            let skew = i.saturating_sub(1) as i64 * 1000;
            hosts.push(serde_json::json!({"role": role, "monotonic_skew_s": skew}));
            if i == 0 {
                continue;
            }
            let stats = RobotStats {
                role: role.to_string(),
                // 3 ms off the truth for slave 3, within 1 ms for the others.
                clock_offset_ns: -skew * 1_000_000_000 + if i == 4 { 3_000_000 } else { 500_000 },
                clock_uncertainty_ns: Some(4_000_000),
                ..RobotStats::default()
            };
            teleop_files::write_json(&run.join(format!("{role}.stats.json")), &stats)
                .expect("stats");
            let header = teleop_files::deliveries::DELIVERIES_HEADER_LINE;
            // k = 1 arrived 2 ms after its t_k (and so is late); the rest early.
            let rows = match i {
                1 => {
                    "0,0,40000000,20000000,40000000,0\n1,100000000,140000000,142000000,143000000,1\n"
                }
                _ => "0,0,40000000,20000000,40000000,0\n",
            };
            std::fs::write(
                run.join(format!("{role}.deliveries.csv")),
                format!("{header}\n{rows}"),
            )
            .expect("deliveries");
        }
        std::fs::write(
            run.join("hosts.json"),
            serde_json::json!({ "hosts": hosts }).to_string(),
        )
        .expect("hosts");
        let lines = table(&work, "10", "SCHED_OTHER");
        let row = lines
            .iter()
            .find(|l| l.starts_with("| iceoryx2 + Zenoh tunnel"))
            .expect("the netns row");
        let cells: Vec<&str> = row.split('|').map(str::trim).collect();
        assert_eq!(cells[8], "1 of 5", "{row}");
        assert_eq!(cells[9], "1", "{row}");
        assert_eq!(cells[10], "3000.0", "offset error µs: {row}");
        assert_eq!(cells[11], "4000.0", "uncertainty µs: {row}");
        let one_host = lines
            .iter()
            .find(|l| l.starts_with("| iceoryx2, one host"))
            .expect("the one-host row");
        assert!(one_host.contains("run failed"), "{one_host}");
        std::fs::remove_dir_all(&work).ok();
    }
}
