//! `teleop sweep --vary PARAM=FROM:TO:COUNT [--vary …] --protocols rr,tod --out DIR
//! [scenario options]`: the reference simulator over a grid of one or two varied
//! parameters, every point under every protocol, beside the certified region.
//!
//! Every point is `teleop sim` of the scenario with the point's values set (its cost,
//! settling time and divergence are `summary.json`'s, `common/src/trace.rs`) and
//! `teleop certify check` of the same effective scenario (`crate::certificate`: the
//! cache, and one `teleop-certify` process for all the points it does not hold).
//! Uncertified points are run too: a sweep explores, and marks them
//! `certified = false`. The runs go to a pool of `--threads` workers (default: one
//! per CPU); each result is written at its point's place, so the files are the same
//! byte for byte whatever the thread count.
//!
//! Writes into `DIR`:
//!
//! | file | what |
//! |---|---|
//! | `sweep.csv` | one row per point and protocol: the varied parameters, `protocol`, `cost`, `settling_time` (empty: not settled), `diverged`, `certified` |
//! | `sweep.json` | the scenario, the axes, and the same rows (full precision) |
//! | `sweep.svg/png` | two parameters: a heat map of `--metric` per protocol, side by side, the certified region outlined; one: the metric against the parameter, certified points filled |
//!
//! Exit codes: 0 written; 1 a run or the check failed; 2 bad input (nothing written
//! or run).

mod axis;
mod heatmap;

use axis::{Axis, Param};
use serde::Serialize;
use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use teleop_cli::{CliError, ScenarioArgs};
use teleop_common::config::{ProtocolKind, Scenario};
use teleop_common::sim::Simulation;
use teleop_common::trace::Summary;

/// The most varied parameters: a grid of two is a surface a heat map can show.
const MAX_AXES: usize = 2;

/// What the figure colours.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Metric {
    /// ∫ Σ_i |e_i|² dt (rad²·s).
    Cost,
    /// Settling time (s).
    Settling,
}

/// Arguments of `teleop sweep`.
#[derive(Debug, clap::Args)]
#[command(mut_arg("protocol", |a| a.hide(true)))]
pub struct SweepArgs {
    /// The scenario and its overrides, as `teleop sim` takes them (without
    /// --protocol: --protocols names them).
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// A varied parameter and its values, FROM to TO in COUNT even steps (COUNT ≤
    /// 100); PARAM is sampling, mad, slaves, kp, kd, loss, or the scenario's delay
    /// model's delay.value | delay.offset, delay.amplitude | delay.lo, delay.hi. At
    /// most two.
    #[arg(long, value_name = "PARAM=FROM:TO:COUNT", required = true)]
    vary: Vec<String>,
    /// The protocols to run at every point, comma-separated.
    #[arg(long, value_name = "rr,tod", default_value = "rr,tod")]
    protocols: String,
    /// Output directory (created); default `runs/sweep-<scenario>`.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// What the figure shows.
    #[arg(long, value_enum, default_value_t = Metric::Cost)]
    metric: Metric,
    /// Worker threads (0: one per CPU).
    #[arg(long, value_name = "N", default_value_t = 0)]
    threads: usize,
    /// Print nothing but errors.
    #[arg(long)]
    quiet: bool,
}

/// One point under one protocol.
#[derive(Debug, Clone, Serialize)]
pub struct Outcome {
    /// The varied parameters' values, in `--vary` order.
    pub values: Vec<f64>,
    /// The protocol.
    pub protocol: ProtocolKind,
    /// `summary.json`'s cost (rad²·s), up to divergence if it diverged.
    pub cost: f64,
    /// `summary.json`'s settling time (s), `None` if not settled.
    pub settling_time: Option<f64>,
    /// `summary.json`'s `diverged`.
    pub diverged: bool,
    /// `teleop certify check`'s verdict.
    pub certified: bool,
}

impl Outcome {
    /// The value `metric` colours, `None` where it has none (diverged, not settled).
    pub fn metric(&self, metric: Metric) -> Option<f64> {
        if self.diverged {
            return None;
        }
        match metric {
            Metric::Cost => Some(self.cost).filter(|c| c.is_finite()),
            Metric::Settling => self.settling_time,
        }
    }
}

/// The axis of sweep.json.
#[derive(Debug, Serialize)]
struct AxisLine {
    param: &'static str,
    from: f64,
    to: f64,
    count: usize,
    values: Vec<f64>,
}

#[derive(Debug, Serialize)]
struct SweepFile<'a> {
    scenario: &'a str,
    protocols: &'a [ProtocolKind],
    metric: Metric,
    vary: Vec<AxisLine>,
    points: &'a [Outcome],
}

/// A job: the scenario of one point under one protocol.
struct Job {
    values: Vec<f64>,
    scenario: Scenario,
}

/// A validated sweep: its axes, protocols and runs.
struct Plan {
    axes: Vec<Axis>,
    protocols: Vec<ProtocolKind>,
    jobs: Vec<Job>,
}

/// Parses and validates everything: the axes, and every point's scenario under every
/// protocol, so that a bad value anywhere on the grid stops the sweep before it runs.
fn plan(a: &SweepArgs) -> Result<Plan, CliError> {
    if let Some(p) = a.scenario.protocol {
        return Err(CliError::BadInput(format!(
            "--protocol {p}: sweep runs every protocol of --protocols (e.g. --protocols rr,tod)"
        )));
    }
    if a.vary.len() > MAX_AXES {
        return Err(CliError::BadInput(format!(
            "--vary given {} times: at most {MAX_AXES} parameters at a time",
            a.vary.len()
        )));
    }
    let axes = a
        .vary
        .iter()
        .map(|v| Axis::parse(v))
        .collect::<Result<Vec<_>, _>>()?;
    if axes.len() == 2 && axes[0].param == axes[1].param {
        return Err(CliError::BadInput(format!(
            "--vary {} given twice: vary two different parameters",
            axes[0].param.name()
        )));
    }
    let protocols = crate::compare_cmd::parse_protocols(&a.protocols, 1)?;
    let base = a
        .scenario
        .load()
        .map_err(|e| CliError::BadInput(e.to_string()))?;
    // Row-major: the first axis outer, as sweep.csv lists the points.
    let mut points: Vec<Vec<f64>> = vec![Vec::new()];
    for ax in &axes {
        points = points
            .into_iter()
            .flat_map(|p| {
                ax.values.iter().map(move |&v| {
                    let mut q = p.clone();
                    q.push(v);
                    q
                })
            })
            .collect();
    }
    // N first, so that set_slave_count's copies of the template get the swept
    // gains after it.
    let mut order: Vec<usize> = (0..axes.len()).collect();
    order.sort_by_key(|&k| axes[k].param != Param::Slaves);
    let mut jobs = Vec::with_capacity(points.len() * protocols.len());
    for values in points {
        for &p in &protocols {
            let mut s = base.clone();
            s.protocol = p;
            for &k in &order {
                axes[k].param.set(&mut s, values[k])?;
            }
            let at = || {
                axes.iter()
                    .zip(&values)
                    .map(|(ax, v)| format!("{} = {v}", ax.param.name()))
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            s.validate()
                .map_err(|e| CliError::BadInput(format!("--vary at {}: {e}", at())))?;
            Simulation::new(&s)
                .map_err(|e| CliError::BadInput(format!("--vary at {}: {e}", at())))?;
            jobs.push(Job {
                values: values.clone(),
                scenario: s,
            });
        }
    }
    Ok(Plan {
        axes,
        protocols,
        jobs,
    })
}

/// Runs one job's simulation (no files).
fn simulate(job: &Job) -> Result<Summary, CliError> {
    Ok(Simulation::new(&job.scenario)
        .map_err(|e| CliError::BadInput(e.to_string()))?
        .run(&mut ()))
}

/// Every job's verdict, in job order, through one [`Checker`](crate::certificate::Checker):
/// the cache, and one `teleop-certify` process for the points it does not hold.
/// Stops at the first failure.
fn certify_all(jobs: &[Job]) -> Result<Vec<bool>, CliError> {
    let mut checker = crate::certificate::Checker::new()?;
    jobs.iter()
        .map(|j| checker.check(&j.scenario).map(|c| c.certified))
        .collect()
}

/// Runs every job on `threads` workers, while one more thread certifies them all
/// (its `teleop-certify` process is a process of its own, beside the workers); the
/// results in job order whatever the number of workers or who finished first.
fn run_all(jobs: &[Job], threads: usize) -> Result<Vec<Outcome>, CliError> {
    let next = AtomicUsize::new(0);
    let (verdicts, mut done) = std::thread::scope(|scope| {
        let certifier = scope.spawn(|| certify_all(jobs));
        let workers: Vec<_> = (0..threads.clamp(1, jobs.len().max(1)))
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let k = next.fetch_add(1, Ordering::Relaxed);
                        let Some(job) = jobs.get(k) else { break };
                        mine.push((k, simulate(job)));
                    }
                    mine
                })
            })
            .collect();
        let done: Vec<(usize, Result<Summary, CliError>)> = workers
            .into_iter()
            .flat_map(|w| {
                w.join().unwrap_or_else(|_| {
                    vec![(
                        usize::MAX,
                        Err(CliError::Failed("a sweep worker panicked".into())),
                    )]
                })
            })
            .collect();
        let verdicts = certifier
            .join()
            .unwrap_or_else(|_| Err(CliError::Failed("the sweep's certifier panicked".into())));
        (verdicts, done)
    });
    done.sort_by_key(|(k, _)| *k);
    let summaries = done
        .into_iter()
        .map(|(_, r)| r)
        .collect::<Result<Vec<Summary>, CliError>>()?;
    Ok(jobs
        .iter()
        .zip(summaries)
        .zip(verdicts?)
        .map(|((job, summary), certified)| Outcome {
            values: job.values.clone(),
            protocol: job.scenario.protocol,
            cost: summary.cost,
            settling_time: summary.settling_time,
            diverged: summary.diverged,
            certified,
        })
        .collect())
}

/// A number for sweep.csv: 6 significant digits, written as short as they allow
/// (1.66864, 0.0125, 3.2e-7), never with the float noise of a full-precision print.
fn csv_number(v: f64) -> String {
    if !v.is_finite() {
        return v.to_string();
    }
    let rounded: f64 = format!("{v:.5e}").parse().unwrap_or(v);
    rounded.to_string()
}

fn csv(axes: &[Axis], rows: &[Outcome]) -> String {
    let mut out = String::new();
    for ax in axes {
        out.push_str(ax.param.name());
        out.push(',');
    }
    out.push_str("protocol,cost,settling_time,diverged,certified\n");
    for r in rows {
        for v in &r.values {
            let _ = write!(out, "{v},");
        }
        let _ = writeln!(
            out,
            "{},{},{},{},{}",
            r.protocol,
            csv_number(r.cost),
            r.settling_time.map_or(String::new(), csv_number),
            r.diverged,
            r.certified
        );
    }
    out
}

fn write(path: &Path, text: &str) -> Result<(), CliError> {
    fs::write(path, text)
        .map_err(|e| CliError::Failed(format!("cannot write {}: {e}", path.display())))
}

/// Runs `teleop sweep`.
pub fn run(a: SweepArgs) -> Result<(), CliError> {
    let Plan {
        axes,
        protocols,
        jobs,
    } = plan(&a)?;
    let name = jobs
        .first()
        .map_or("", |j| j.scenario.name.as_str())
        .to_string();
    let out = a.out.clone().unwrap_or_else(|| {
        PathBuf::from(format!(
            "runs/sweep-{}",
            teleop_files::output::path_component(&name)
        ))
    });
    teleop_files::output::check_out_dir(&out, None)
        .map_err(|e| CliError::BadInput(e.to_string()))?;
    let threads = match a.threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    };
    crate::report_cmd::figure::register_font().map_err(CliError::Failed)?;
    let started = std::time::Instant::now();
    let rows = run_all(&jobs, threads)?;
    let wall = started.elapsed().as_secs_f64();

    fs::create_dir_all(&out)
        .map_err(|e| CliError::Failed(format!("cannot create {}: {e}", out.display())))?;
    write(&out.join("sweep.csv"), &csv(&axes, &rows))?;
    let file = SweepFile {
        scenario: &name,
        protocols: &protocols,
        metric: a.metric,
        vary: axes
            .iter()
            .map(|ax| AxisLine {
                param: ax.param.name(),
                from: ax.from,
                to: ax.to,
                count: ax.values.len(),
                values: ax.values.clone(),
            })
            .collect(),
        points: &rows,
    };
    let json = serde_json::to_string_pretty(&file)
        .map_err(|e| CliError::Failed(format!("cannot write sweep.json: {e}")))?;
    write(&out.join("sweep.json"), &(json + "\n"))?;
    heatmap::render(&out, &name, &axes, &protocols, &rows, a.metric).map_err(CliError::Failed)?;

    if !a.quiet {
        let certified = rows.iter().filter(|r| r.certified).count();
        let diverged = rows.iter().filter(|r| r.diverged).count();
        teleop_cli::outln!(
            "{name}: {} runs ({} points × {} protocols) on {} threads in {wall:.1} s; {certified} certified, {diverged} diverged",
            rows.len(),
            rows.len() / protocols.len().max(1),
            protocols.len(),
            threads.min(jobs.len()).max(1),
        );
        teleop_cli::outln!(
            "wrote {}/sweep.csv, sweep.json, sweep.svg, sweep.png",
            out.display()
        );
    }
    Ok(())
}
