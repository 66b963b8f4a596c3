//! `teleop bench-table WORK --duration S [--json FILE] [--quick]`: the Markdown of
//! `BENCHMARKS.md` and its `bench.json` from the run directories `scripts/bench.sh`
//! leaves in `WORK`:
//!
//! | path | what |
//! |---|---|
//! | `s<i>/<profile>/ct1-<load>/cyclictest.hgrm` | sitting i: single-thread cyclictest with the profile's set-up |
//! | `s<i>/<profile>/ct4-<load>/cyclictest-thread<t>.hgrm` | cyclictest with a thread per robot at the robots' phases and CPUs |
//! | `s<i>/<profile>/iox-<load>`, `udp-<load>` | the testbed, N = 3, over iceoryx2 and UDP |
//! | `n/<profile>/iox-n<N>-<load>` | N = 2, 8, 16, 32 over iceoryx2 (once) |
//! | `s<i>/<profile>/trace-<load>`, `n/<profile>/trace-n32-<load>` | the same with `--trace-sched`: "Who delayed the late wake-ups" only |
//! | `netns` | N = 3 across five hosts through the Zenoh tunnel, when bench.sh could run it |
//! | `doctor.md` | `teleop doctor --markdown`: the machine, for the header |
//!
//! for `<load>` `idle` and `loaded`. Every figure is read through [`RunDir`]: the
//! robots' and the scheduler's stats, typed, the receivers' `<role>.deliveries.csv`,
//! and the baselines' `.hgrm`. A figure of the N = 3 tables is the median over the
//! sittings of that sitting's figure; a ratio is the median of the sittings' ratios
//! (each against its own sitting's baselines, measured minutes apart at most).
//!
//! A case whose run has no `summary.json` (its merge never ran) is a row saying the
//! run failed. Values print as Python's `{:.1f}` does, `nan` for a figure with no data
//! (`null` in bench.json).
//!
//! Exit codes: 0 printed; 2 bad arguments; 1 bench.json could not be written.

use serde_json::{Value, json};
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
    /// Also write the figures as JSON to this file (`bench.json`).
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// bench.sh ran `--quick` (quoted in the text).
    #[arg(long)]
    quick: bool,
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

    /// Over every robot process's loop thread (µs, %): the mean wake-up latency,
    /// the mean wait on the run queue per time on a CPU, the share of wake-ups on
    /// another CPU than the last, and of cycles preempted before they slept.
    fn breakdown(&self) -> [f64; 4] {
        let (mut wake_sum, mut wakes) = (0.0, 0u64);
        let (mut wait, mut slices, mut migrations, mut preempted) = (0u64, 0u64, 0u64, 0u64);
        for r in &self.robots {
            if let Some(w) = r.latency.get("wake") {
                wake_sum += w.mean * w.count as f64;
                wakes += w.count;
            }
            if let Some(s) = r.sched {
                wait += s.runqueue_wait_ns;
                slices += s.timeslices;
                migrations += s.migrations;
                preempted += s.involuntary_switches;
            }
        }
        let per = |x: f64, n: u64| if n == 0 { f64::NAN } else { x / n as f64 };
        [
            per(wake_sum / 1000.0, wakes),
            per(wait as f64 / 1000.0, slices),
            100.0 * per(migrations as f64, slices),
            100.0 * per(preempted as f64, slices),
        ]
    }

    /// The robots' late wake-ups (`<role>.late.csv`, `--attribute-late`): per 1000
    /// cycles, their mean latency (µs), the share of it spent on the run queue (%),
    /// and the share woken on another CPU than they slept on (%); `NaN` without.
    fn late(&self) -> [f64; 4] {
        let (mut n, mut wake, mut wait, mut moved) = (0u64, 0.0, 0.0, 0u64);
        let mut found = false;
        for r in &self.robots {
            let Ok(text) = std::fs::read_to_string(self.dir.file(&format!("{}.late.csv", r.role)))
            else {
                continue;
            };
            found = true;
            for line in text.lines().skip(1) {
                let v: Vec<f64> = line.split(',').filter_map(|x| x.parse().ok()).collect();
                if let [_, w, q, cpu, before, ..] = v[..] {
                    n += 1;
                    wake += w;
                    wait += q;
                    moved += u64::from(cpu != before);
                }
            }
        }
        let steps: i64 = self.robots.iter().map(|r| r.steps).sum();
        if !found || steps == 0 {
            return [f64::NAN; 4];
        }
        let share = |x: f64, of: f64| if of > 0.0 { 100.0 * x / of } else { f64::NAN };
        [
            1000.0 * n as f64 / steps as f64,
            if n > 0 {
                wake / n as f64 / 1000.0
            } else {
                f64::NAN
            },
            share(wait, wake),
            share(moved as f64, n as f64),
        ]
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

/// The cases' names for a load: `idle` or `loaded`.
const LOADS: [&str; 2] = ["idle", "loaded"];
/// The profiles in the order the tables list them.
const PROFILES: [&str; 3] = ["none", "soft", "strict"];
/// The transports of the N = 3 cases: (directory prefix, name in bench.json).
const TRANSPORTS: [(&str, &str); 2] = [("iox", "iceoryx2"), ("udp", "udp")];

/// cyclictest's p50 and p99 (µs) in `dir`: single-thread from `cyclictest.hgrm`;
/// with `threads`, the median over `cyclictest-thread<i>.hgrm` of each thread's
/// percentile, as the robots' figures are the median over their processes.
fn cyclictest(dir: &Path, threads: bool) -> (f64, f64) {
    let per_thread: Vec<String> = match threads {
        true => (0..)
            .map(|i| format!("cyclictest-thread{i}.hgrm"))
            .take_while(|n| dir.join(n).exists())
            .collect(),
        false => Vec::new(),
    };
    if per_thread.is_empty() {
        return (
            hgrm_q(dir, "cyclictest.hgrm", 0.5),
            hgrm_q(dir, "cyclictest.hgrm", 0.99),
        );
    }
    let pick = |q: f64| median(per_thread.iter().map(|n| hgrm_q(dir, n, q)).collect());
    (pick(0.5), pick(0.99))
}

/// The median of the finite values of `v` (the upper one of an even count), `NaN`
/// for none.
fn median(mut v: Vec<f64>) -> f64 {
    v.retain(|x| x.is_finite());
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// One testbed case's figures in one sitting, in µs (`NaN` for none).
#[derive(Debug, Clone, Copy)]
struct Figures {
    wake_p50: f64,
    wake_p99: f64,
    /// Single-thread cyclictest of the same sitting, profile and load.
    cyclictest_p50: f64,
    cyclictest_p99: f64,
    /// cyclictest with a thread per robot at the robots' phases (`NaN` without).
    threads_p50: f64,
    threads_p99: f64,
    transport_p50: f64,
    transport_p99: f64,
    pickup_p50: f64,
    pickup_p99: f64,
    overruns_pct: f64,
    missed_steps: f64,
    /// [`Case::breakdown`]: wake mean, run-queue wait mean, cross-CPU %, preempted %.
    breakdown: [f64; 4],
    /// [`Case::late`]: late per 1000, their mean, run-queue share %, moved %.
    late: [f64; 4],
}

impl Figures {
    /// The case in `run` against the baselines in `ct1` and `ct4` (if any);
    /// `None` when the run failed.
    fn read(run: &Path, ct1: &Path, ct4: Option<&Path>) -> Option<Figures> {
        let name = run.file_name()?.to_str()?;
        let c = Case::read(run.parent()?, name)?;
        let (c50, c99) = cyclictest(ct1, false);
        let (t50, t99) = ct4.map_or((f64::NAN, f64::NAN), |d| cyclictest(d, true));
        Some(Figures {
            wake_p50: c.pooled("wake", p50),
            wake_p99: c.pooled("wake", p99),
            cyclictest_p50: c50,
            cyclictest_p99: c99,
            threads_p50: t50,
            threads_p99: t99,
            transport_p50: c.transport(p50),
            transport_p99: c.transport(p99),
            pickup_p50: c.pooled("pickup", p50),
            pickup_p99: c.pooled("pickup", p99),
            overruns_pct: c.overrun_pct(),
            missed_steps: c.missed() as f64,
            breakdown: c.breakdown(),
            late: c.late(),
        })
    }

    /// The ratios against the baselines: p50, p99 single-thread; p50, p99 threads.
    fn ratios(&self) -> [f64; 4] {
        [
            self.wake_p50 / self.cyclictest_p50,
            self.wake_p99 / self.cyclictest_p99,
            self.wake_p50 / self.threads_p50,
            self.wake_p99 / self.threads_p99,
        ]
    }

    /// The figures as bench.json writes them.
    fn json(&self) -> Value {
        let [r50, r99, t50, t99] = self.ratios();
        json!({
            "wake_p50_us": num(self.wake_p50),
            "wake_p99_us": num(self.wake_p99),
            "cyclictest_p50_us": num(self.cyclictest_p50),
            "cyclictest_p99_us": num(self.cyclictest_p99),
            "cyclictest_threads_p50_us": num(self.threads_p50),
            "cyclictest_threads_p99_us": num(self.threads_p99),
            "wake_p50_ratio": num(r50),
            "wake_p99_ratio": num(r99),
            "wake_p50_ratio_threads": num(t50),
            "wake_p99_ratio_threads": num(t99),
            "transport_p50_us": num(self.transport_p50),
            "transport_p99_us": num(self.transport_p99),
            "pickup_p50_us": num(self.pickup_p50),
            "pickup_p99_us": num(self.pickup_p99),
            "overruns_pct": num(self.overruns_pct),
            "missed_steps": num(self.missed_steps),
            "wake_mean_us": num(self.breakdown[0]),
            "runqueue_wait_mean_us": num(self.breakdown[1]),
            "cross_cpu_wakeups_pct": num(self.breakdown[2]),
            "preempted_cycles_pct": num(self.breakdown[3]),
            "late_per_1000": num(self.late[0]),
            "late_mean_us": num(self.late[1]),
            "late_runqueue_pct": num(self.late[2]),
            "late_other_cpu_pct": num(self.late[3]),
        })
    }
}

/// A finite value rounded to 3 decimals (no float noise in the file), else `null`.
fn num(v: f64) -> Value {
    match v.is_finite() {
        true => json!((v * 1000.0).round() / 1000.0),
        false => Value::Null,
    }
}

/// A case over its sittings: the median of each figure and of each ratio.
#[derive(Debug, Clone)]
struct Sittings(Vec<Figures>);

impl Sittings {
    fn median_of(&self, f: impl Fn(&Figures) -> f64) -> f64 {
        median(self.0.iter().map(f).collect())
    }

    /// The median figures; the ratios are the medians of the sittings' ratios.
    fn figures(&self) -> (Figures, [f64; 4]) {
        let m = Figures {
            wake_p50: self.median_of(|f| f.wake_p50),
            wake_p99: self.median_of(|f| f.wake_p99),
            cyclictest_p50: self.median_of(|f| f.cyclictest_p50),
            cyclictest_p99: self.median_of(|f| f.cyclictest_p99),
            threads_p50: self.median_of(|f| f.threads_p50),
            threads_p99: self.median_of(|f| f.threads_p99),
            transport_p50: self.median_of(|f| f.transport_p50),
            transport_p99: self.median_of(|f| f.transport_p99),
            pickup_p50: self.median_of(|f| f.pickup_p50),
            pickup_p99: self.median_of(|f| f.pickup_p99),
            overruns_pct: self.median_of(|f| f.overruns_pct),
            missed_steps: self.median_of(|f| f.missed_steps),
            breakdown: [0, 1, 2, 3].map(|i| self.median_of(|f| f.breakdown[i])),
            late: [0, 1, 2, 3].map(|i| self.median_of(|f| f.late[i])),
        };
        let r = |i: usize| self.median_of(|f| f.ratios()[i]);
        (m, [r(0), r(1), r(2), r(3)])
    }
}

/// The sitting directories `s1`, `s2`, … of `work`, in order.
fn sitting_dirs(work: &Path) -> Vec<PathBuf> {
    (1..)
        .map(|i| work.join(format!("s{i}")))
        .take_while(|d| d.is_dir())
        .collect()
}

/// The profiles bench.sh ran (directories of the first sitting or of `n/`), in
/// table order.
fn profiles_run(work: &Path) -> Vec<&'static str> {
    let first = sitting_dirs(work).into_iter().next();
    PROFILES
        .into_iter()
        .filter(|p| {
            first.as_ref().is_some_and(|s| s.join(p).is_dir()) || work.join("n").join(p).is_dir()
        })
        .collect()
}

/// The N = 3 case of `profile`, `load` and transport directory prefix `tp` in every
/// sitting that has it.
fn n3_case(work: &Path, profile: &str, load: &str, tp: &str) -> Sittings {
    Sittings(
        sitting_dirs(work)
            .iter()
            .filter_map(|s| {
                let d = s.join(profile);
                Figures::read(
                    &d.join(format!("{tp}-{load}")),
                    &d.join(format!("ct1-{load}")),
                    Some(&d.join(format!("ct4-{load}"))),
                )
            })
            .collect(),
    )
}

/// A row of the breakdown table.
fn breakdown_row(profile: &str, load: &str, n: usize, f: &Figures) -> String {
    let [wake, wait, cross, preempted] = f.breakdown;
    let [late, late_mean, late_wait, late_moved] = f.late;
    format!(
        "| {profile} | {load} | {n:>2} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
        f1(wake),
        f1(wait),
        f1(wake - wait),
        f1(cross),
        fixed(preempted, 2),
        f1(late),
        f1(late_mean),
        f1(late_wait),
        f1(late_moved)
    )
}

/// A ratio cell: `1.23×`, or `nan`.
fn ratio(v: f64) -> String {
    format!("{}{}", fixed(v, 2), if v.is_finite() { "×" } else { "" })
}

/// The lines of `BENCHMARKS.md`, and bench.json.
pub fn table(work: &Path, duration: &str, quick: bool) -> (Vec<String>, Value) {
    let sittings = sitting_dirs(work).len();
    let profiles = profiles_run(work);
    let command = format!(
        "scripts/bench.sh --duration {duration}{}",
        match quick {
            true => " --quick".to_string(),
            false => format!(" --sittings {sittings}"),
        }
    );
    let machine = std::fs::read_to_string(work.join("doctor.md"))
        .unwrap_or_else(|_| "(no `teleop doctor` output in this run)\n".into());
    let mut lines: Vec<String> = vec![
        "# Benchmarks".into(),
        String::new(),
        format!(
            "`{command}`: {sittings} sitting(s), each idle and then under one SCHED_OTHER \
             busy loop per CPU, the real-time profiles {} interleaved; every figure is the \
             median over the sittings (ratios: the median of each sitting's ratio against \
             its own baselines). Latencies in µs. A 2-core VM whose host pauses it: tails \
             past p99 belong to the VM.",
            profiles.join(", ")
        ),
        String::new(),
        "## The machine (`teleop doctor`)".into(),
        String::new(),
        machine.trim_end().to_string(),
        String::new(),
        "## What the figures are".into(),
        String::new(),
        "- **wake**: a robot's wake-up minus its deadline, the median over the N + 1 robot \
         processes of each one's percentile; what cyclictest measures."
            .into(),
        "- **cyclictest ×1**: one cyclictest thread at 1 kHz, with the profile's set-up \
         (policy and priority, affinity, mlockall, `/dev/cpu_dma_latency`): the OS's floor \
         for one loop. **cyclictest ×4**: a thread per robot (`-t 4`) at the robots' \
         phases (`--aligned`, 0 without staggering) and CPUs (`-a`): the floor for N + 1 \
         loops on these cores; the median over its threads."
            .into(),
        "- **transport**: a sample's publish by a robot to the scheduler's take; the \
         scheduler spins from just before s_k, so it takes at once."
            .into(),
        "- **pickup**: a delivery's send by the scheduler to the robot's taking it at its \
         next step: the transport plus the wait for that step (up to dt = 1 ms, by design; \
         the delivery applies at its t_k anyway)."
            .into(),
        "- **overruns**: wake-ups after a later deadline, per cycle.".into(),
        String::new(),
        "## N = 3 against cyclictest".into(),
        String::new(),
        "| profile | load | transport | wake p50 | wake p99 | cyclictest ×1 p50 | ×1 p99 | ratio p50 | ratio p99 | cyclictest ×4 p50 | ×4 p99 | ratio ×4 p50 | ratio ×4 p99 | overruns % |".into(),
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|".into(),
    ];
    let mut cases: Vec<Value> = Vec::new();
    let mut transport_rows = Vec::new();
    let mut sitting_rows = Vec::new();
    let mut breakdown_rows = Vec::new();
    for profile in &profiles {
        for load in LOADS {
            let mut transport = Vec::new();
            for (tp, tname) in TRANSPORTS {
                let sit = n3_case(work, profile, load, tp);
                if sit.0.is_empty() {
                    lines.push(format!(
                        "| {profile} | {load} | {tname} | run failed, see logs | | | | | | | | | | |"
                    ));
                    transport.push(None);
                    continue;
                }
                let (m, [r50, r99, t50, t99]) = sit.figures();
                lines.push(format!(
                    "| {profile} | {load} | {tname} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                    f1(m.wake_p50),
                    f1(m.wake_p99),
                    f1(m.cyclictest_p50),
                    f1(m.cyclictest_p99),
                    ratio(r50),
                    ratio(r99),
                    f1(m.threads_p50),
                    f1(m.threads_p99),
                    ratio(t50),
                    ratio(t99),
                    fixed(m.overruns_pct, 2)
                ));
                if tp == "iox" {
                    breakdown_rows.push(breakdown_row(profile, load, 3, &m));
                    for (i, f) in sit.0.iter().enumerate() {
                        let [a, b, c, d] = f.ratios();
                        sitting_rows.push(format!(
                            "| {profile} | {load} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                            i + 1,
                            f1(f.wake_p50),
                            f1(f.cyclictest_p50),
                            ratio(a),
                            f1(f.wake_p99),
                            f1(f.cyclictest_p99),
                            ratio(b),
                            ratio(c),
                            ratio(d)
                        ));
                    }
                }
                let mut case = json!({
                    "name": load,
                    "slaves": 3,
                    "profile": profile,
                    "transport": tname,
                    "sittings": sit.0.iter().map(Figures::json).collect::<Vec<_>>(),
                });
                if let (Some(obj), Value::Object(fig)) = (case.as_object_mut(), m.json()) {
                    obj.extend(fig);
                    for (k, v) in [
                        ("wake_p50_ratio", r50),
                        ("wake_p99_ratio", r99),
                        ("wake_p50_ratio_threads", t50),
                        ("wake_p99_ratio_threads", t99),
                    ] {
                        obj.insert(k.into(), num(v));
                    }
                }
                cases.push(case);
                transport.push(Some(m));
            }
            let (iox, udp) = (transport[0], transport[1]);
            let cell =
                |f: Option<Figures>, g: fn(&Figures) -> f64| f1(f.as_ref().map_or(f64::NAN, g));
            transport_rows.push(format!(
                "| {profile} | {load} | {} | {} | {} | {} | {} | {} | {} |",
                cell(iox, |f| f.transport_p50),
                cell(iox, |f| f.transport_p99),
                cell(udp, |f| f.transport_p50),
                cell(udp, |f| f.transport_p99),
                ratio(
                    iox.map_or(f64::NAN, |f| f.transport_p50)
                        / udp.map_or(f64::NAN, |f| f.transport_p50)
                ),
                cell(iox, |f| f.pickup_p50),
                cell(iox, |f| f.pickup_p99),
            ));
        }
    }
    lines.extend([
        String::new(),
        "## Transport in the testbed: iceoryx2 against UDP (N = 3)".into(),
        String::new(),
        "| profile | load | iceoryx2 transport p50 | p99 | UDP transport p50 | p99 | iceoryx2 / UDP p50 | pickup p50 (iceoryx2) | pickup p99 |".into(),
        "|---|---|---|---|---|---|---|---|---|".into(),
    ]);
    lines.extend(transport_rows);
    lines.extend([
        String::new(),
        "## Sitting by sitting (N = 3, iceoryx2): how much a figure moves".into(),
        String::new(),
        "| profile | load | sitting | wake p50 | cyclictest ×1 p50 | ratio | wake p99 | cyclictest ×1 p99 | ratio | ratio ×4 p50 | ratio ×4 p99 |".into(),
        "|---|---|---|---|---|---|---|---|---|---|---|".into(),
    ]);
    lines.extend(sitting_rows);
    let scaling: Vec<(&str, &str, usize)> = profiles
        .iter()
        .flat_map(|p| LOADS.into_iter().map(move |l| (*p, l)))
        .flat_map(|(p, l)| [2, 3, 8, 16, 32].into_iter().map(move |n| (p, l, n)))
        .collect();
    if work.join("n").is_dir() {
        lines.extend([
            String::new(),
            "## Scaling with N (iceoryx2; N = 3 from the first sitting)".into(),
            String::new(),
            "| profile | load | N | wake p50 | wake p99 | ratio p50 | ratio p99 | transport p50 | transport p99 | overruns % | missed steps |".into(),
            "|---|---|---|---|---|---|---|---|---|---|---|".into(),
        ]);
        for (profile, load, n) in scaling {
            let s1 = work.join("s1").join(profile);
            let run = match n {
                3 => s1.join(format!("iox-{load}")),
                _ => work
                    .join("n")
                    .join(profile)
                    .join(format!("iox-n{n}-{load}")),
            };
            let Some(f) = Figures::read(&run, &s1.join(format!("ct1-{load}")), None) else {
                lines.push(format!(
                    "| {profile} | {load} | {n} | run failed | | | | | | | |"
                ));
                continue;
            };
            let [r50, r99, ..] = f.ratios();
            lines.push(format!(
                "| {profile} | {load} | {n} | {} | {} | {} | {} | {} | {} | {} | {} |",
                f1(f.wake_p50),
                f1(f.wake_p99),
                ratio(r50),
                ratio(r99),
                f1(f.transport_p50),
                f1(f.transport_p99),
                fixed(f.overruns_pct, 2),
                f.missed_steps
            ));
            if n != 3 {
                breakdown_rows.push(breakdown_row(profile, load, n, &f));
                let mut case = json!({
                    "name": load, "slaves": n, "profile": profile, "transport": "iceoryx2",
                });
                if let (Some(obj), Value::Object(fig)) = (case.as_object_mut(), f.json()) {
                    obj.extend(fig);
                }
                cases.push(case);
            }
        }
    }
    lines.extend([
        String::new(),
        "## Where a wake-up's latency goes (iceoryx2)".into(),
        String::new(),
        "From the kernel's counters of each robot's loop thread over the run \
         (`/proc/thread-self/schedstat` and `sched`, in `<role>.stats.json` `sched`), \
         over every robot: **run queue** is the mean time a woken loop waited for a CPU \
         (behind another of our processes, the load, or a kernel thread); **rest** is the \
         mean wake-up latency less that: the timer's delivery by the host and the CPU \
         leaving idle, which no set-up of ours changes; **cross-CPU** the wake-ups on \
         another CPU than the last; **preempted** the cycles switched away before they \
         slept. **Late**: each wake-up later than 100 µs, attributed one by one \
         (`--attribute-late`, `<role>.late.csv`: the run-queue wait between its sleep \
         and its wake-up, and its CPU before and after): how many per 1000 cycles, \
         their mean latency, the share of it spent on the run queue (the rest is the \
         timer's delivery by the host and leaving idle), and the share that woke on \
         another CPU."
            .into(),
        String::new(),
        "| profile | load | N | wake mean | run queue | rest | cross-CPU % | preempted % | late per 1000 | late mean | late: run queue % | late: other CPU % |".into(),
        "|---|---|---|---|---|---|---|---|---|---|---|---|".into(),
    ]);
    breakdown_rows.sort();
    lines.extend(breakdown_rows);
    lines.extend(who_delayed(work, &profiles));
    if !quick {
        let one_host = work
            .join("s1")
            .join(profiles.first().copied().unwrap_or("none"));
        lines.extend(across_hosts(work, &one_host));
    }
    lines.extend([
        String::new(),
        "Targets (#13; benchmarks, never tests): under `strict`, wake p50 ≤ 1.1× and p99 \
         ≤ 1.5× cyclictest ×1, and ≤ 1.05× cyclictest ×4, idle and loaded; transport over \
         iceoryx2 ≤ 0.5× UDP's at p50; N = 32 with overruns below 0.5 %."
            .into(),
    ]);
    let json = json!({
        "command": command,
        "duration_s": duration.parse::<f64>().ok(),
        "sittings": sittings,
        "cases": cases,
    });
    (lines, json)
}

/// The table "Who delayed the late wake-ups" from the runs bench.sh made with
/// `--trace-sched` (`trace-<load>`: N = 3 over iceoryx2, pooled over the sittings;
/// `n/<profile>/trace-n32-<load>`), apart from the runs the other tables compare:
/// per profile, load and N the share of the late wake-ups per cause
/// (`teleop_files::wakers`); nothing when no run has a `sched.trace`.
fn who_delayed(work: &Path, profiles: &[&str]) -> Vec<String> {
    use teleop_files::wakers::{self, FAMILIES};
    let mut rows = Vec::new();
    for profile in profiles {
        for load in LOADS {
            let mut n3: Vec<PathBuf> = sitting_dirs(work)
                .iter()
                .map(|s| s.join(profile).join(format!("trace-{load}")))
                .collect();
            n3.retain(|d| d.is_dir());
            let n32 = vec![
                work.join("n")
                    .join(profile)
                    .join(format!("trace-n32-{load}")),
            ];
            for (n, runs) in [(3, n3), (32, n32)] {
                let mut all = Vec::new();
                let mut traced_runs = 0;
                for run in &runs {
                    let Ok(r) = RunDir::open(run)
                        .map_err(|_| ())
                        .and_then(|d| wakers::analyse(&d).map_err(|_| ()))
                    else {
                        continue;
                    };
                    traced_runs += 1;
                    all.extend(r.wake_ups);
                }
                if traced_runs == 0 {
                    continue;
                }
                let r = wakers::Report::new(all);
                let shares = r.family_shares();
                rows.push(format!(
                    "| {profile} | {load} | {n:>2} | {} | {} | {} |",
                    r.late,
                    r.traced,
                    shares
                        .iter()
                        .map(|v| f1(*v))
                        .collect::<Vec<_>>()
                        .join(" | ")
                ));
            }
        }
    }
    if rows.is_empty() {
        return rows;
    }
    let mut lines = vec![
        String::new(),
        "### Who delayed the late wake-ups (`--trace-sched`)".into(),
        String::new(),
        "Each late wake-up (> 100 µs) joined with the kernel's scheduler events of its run \
         (an ftrace instance: `sched_waking`, `sched_switch`, the sleep timers; `teleop late \
         RUN_DIR` for one run): its cause is the larger of the delay before the loop was \
         woken (**timer/VM**: the timer's firing and the CPU leaving idle, the host's) and \
         its wait on the run queue after, there the class of the task that held its CPU \
         longest: **our process** (another robot, a writer thread), the **scheduler \
         spin**, the **load** (bench.sh's busy loops), a **kernel thread**, or **another \
         process** of the machine; **loop behind**: it never slept (its previous cycle \
         ended past the deadline); **untraced**: ftrace lost its events. Shares of the \
         late wake-ups, %; N = 3 pooled over the sittings."
            .into(),
        String::new(),
        format!(
            "| profile | load | N | late | traced | {} |",
            FAMILIES.join(" | ")
        ),
        format!("|---|---|---|---|---|{}", "---|".repeat(FAMILIES.len())),
    ];
    lines.extend(rows);
    lines
}

/// The across-hosts table: `netns` against the one-host runs in `one_host`.
fn across_hosts(work: &Path, one_host: &Path) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    lines.extend([
        String::new(),
        "## Across hosts (N = 3, idle)".into(),
        String::new(),
        "One-way: the scheduler's take of a sample minus its robot's publish, the publish \
         on the scheduler's clock through the robot's offset estimate (the scheduler \
         takes at once: this is the transport's latency, p50 and p99 over every sample). Send: the scheduler's send \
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
    for (dir, name, label) in [
        (one_host, "iox-idle", "iceoryx2, one host"),
        (one_host, "udp-idle", "UDP loopback, one host"),
        (
            work,
            "netns",
            "iceoryx2 + Zenoh tunnel, 5 hosts (`--netns --netns-skew 1000`)",
        ),
    ] {
        let Some(c) = Case::read(dir, name) else {
            let why = match dir.join(format!("{name}.skipped")).exists() {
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
            f1(c.transport(p50)),
            f1(c.transport(p99)),
            f1(c.send(p50)),
            f1(c.send(p99)),
            f1(r50),
            f1(r99),
            f1(error),
            f1(u)
        ));
    }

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
    let (lines, json) = table(&a.work, &a.duration, a.quick);
    if let Some(path) = &a.json {
        teleop_files::write_json(path, &json)
            .map_err(|e| CliError::Failed(format!("cannot write {}: {e}", path.display())))?;
    }
    teleop_cli::outln!("{}", lines.join("\n"));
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
        let (lines, _) = table(&work, "10", false);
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
