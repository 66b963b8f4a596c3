//! `teleop certify check`: is a scenario's sampling interval h and delay bound MAD
//! certified for its protocol, and by how much?
//!
//! RR: Theorem 1 at (h, MAD). TOD: Theorem 2 twice — with Q_i fixed to the weights the
//! scenario's scheduler uses (up to the common scale the protocol cannot see), which is
//! what certifies the run as configured, and with Q_i free, which is the theorem's best
//! and supplies weights for `--write-weights`.
//!
//! With `--run DIR` the scenario is the run's `scenario.toml`, and the report adds
//! whether the run stayed inside the certificate: every effective delay its
//! receivers measured (`<role>.deliveries.csv`, real time: with the `network`
//! delay model, the network's own delay) or, without those, `grants.csv`'s
//! t_k − s_k, at most MAD.
//!
//! Injected faults (`--loss`, `--spike` past MAD, `--outage`) do not change the
//! verdict, which is about the system the theorems model: a transmission at every
//! s_k, each within MAD. Each is named on stderr and in the JSON's
//! `faults_outside_certificate`: a run with it leaves the certificate, and its
//! `summary.json` lists how (`certificate_assumptions`).
//!
//! Exit codes: 0 certified (and, with `--run`, the run inside it); 1 not certified,
//! undecided, or the run outside it (the report says which); 2 bad input.

use std::path::{Path, PathBuf};

use nalgebra::DMatrix;
use serde::Serialize;
use teleop_cli::{CliError, ScenarioArgs};
use teleop_common::config::{Gain, ProtocolKind, Scenario};
use teleop_common::delay::DelayModel;

use super::bounds::{describe, matrix};
use super::flags::{SolverArgs, build_problem};
use super::print::{print_json, seconds, theorem};
use crate::gains::Gains;
use crate::law::LawCheck;
use crate::problem::{DelayBounds, Problem};
use crate::sampled::{InnerLoop, scenario_loops};
use crate::verdict::Verdict;

/// Arguments of `teleop certify check`.
#[derive(Debug, clap::Args)]
pub(super) struct CheckArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// A run directory (`scripts/run.sh`, `teleop sim`): certify its `scenario.toml`
    /// and say whether the run stayed inside the certificate (every effective delay
    /// its receivers measured at most MAD).
    #[arg(long, value_name = "DIR", conflicts_with = "scenario")]
    run: Option<PathBuf>,
    /// Write a copy of the scenario whose slaves' tod_weight are the Q_i found (TOD only).
    #[arg(long, value_name = "FILE")]
    write_weights: Option<PathBuf>,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
    /// Check many scenarios in this one process (what `teleop sim`, `sweep`,
    /// `compare`, `merge` and `report` ask): one JSON request per line on stdin,
    /// `{"scenario": "<TOML>"}`, and one JSON answer per line on stdout, until stdin
    /// ends (see [`batch`]).
    #[arg(long, conflicts_with_all = ["run", "write_weights", "json"])]
    batch: bool,
    #[command(flatten)]
    solver: SolverArgs,
}

/// The bounds around the scenario's point, for one configuration of the theorem.
#[derive(Debug, Serialize)]
struct Margins {
    /// Largest certified MATI at the scenario's MAD (null: none).
    mati_max: Option<f64>,
    /// mati_max − h: how far h may grow (negative: h is beyond the bound).
    mati_margin: Option<f64>,
    /// Largest certified MAD at the scenario's h (null: none).
    mad_max: Option<f64>,
    /// mad_max − MAD.
    mad_margin: Option<f64>,
}

#[derive(Debug, Serialize)]
struct Report {
    command: &'static str,
    scenario: String,
    protocol: ProtocolKind,
    theorem: String,
    slaves: usize,
    dof: usize,
    sampling: f64,
    mad: f64,
    h_m: f64,
    h_s: Option<f64>,
    /// Whether the run as configured is certified.
    certified: bool,
    /// The verdict for the run as configured (TOD: with the scenario's weights).
    verdict: Verdict,
    margins: Margins,
    /// TOD only: the verdict and margins with Q_i free.
    #[serde(skip_serializing_if = "Option::is_none")]
    free_weights: Option<FreeWeights>,
    /// TOD only: where the weights were written.
    #[serde(skip_serializing_if = "Option::is_none")]
    weights_written: Option<PathBuf>,
    /// Every robot's sampled inner loop at its dt (the master first): what the
    /// theorems, continuous in the robots' dynamics, do not cover.
    inner_loops: Vec<InnerLoop>,
    /// Whether every inner loop is stable.
    inner_loops_stable: bool,
    /// The master's law against the law the theorems analyse.
    master_law: LawCheck,
    /// With `--run`: the run's measured delays against MAD.
    #[serde(skip_serializing_if = "Option::is_none")]
    run: Option<RunDelays>,
    /// The scenario's injected faults (`--loss`, `--spike`, `--outage`, `[faults]`)
    /// that take its runs outside the theorems' assumptions (empty without any):
    /// `certified` is the verdict for the same configuration without them.
    faults_outside_certificate: Vec<FaultOutside>,
}

/// An injected fault that a run will break an assumption by.
#[derive(Debug, Serialize)]
struct FaultOutside {
    /// The assumption it breaks, as `summary.json`'s `certificate_assumptions`
    /// names it.
    kind: teleop_files::assumptions::AssumptionKind,
    /// What and why.
    text: String,
}

/// The faults of `s` that its runs will leave the certificate by: Theorems 1–2
/// assume a transmission at every sampling instant, delivered within MAD, to N
/// robots that are always in the loop.
fn faults_outside(s: &Scenario) -> Vec<FaultOutside> {
    use teleop_files::assumptions::AssumptionKind;
    let f = &s.faults;
    let mut out = Vec::new();
    if f.loss > 0.0 {
        out.push(FaultOutside {
            kind: AssumptionKind::LostPacket,
            text: format!(
                "faults.loss = {}: the certificate assumes a transmission at every sampling instant s_k; a run will lose about {:.0} % of them",
                f.loss,
                f.loss * 100.0
            ),
        });
    }
    if f.max_delay(s.mad) > s.mad {
        out.push(FaultOutside {
            kind: AssumptionKind::DelayPastMad,
            text: format!(
                "faults.spike_delay = {} s (probability {}) exceeds MAD = {} s: the certificate assumes every delay T_k ≤ MAD",
                f.spike_delay, f.spike_probability, s.mad
            ),
        });
    }
    if let Some(o) = &f.outage {
        out.push(FaultOutside {
            kind: AssumptionKind::Outage,
            text: format!(
                "faults.outage: slave {} cut off for s_k in [{}, {}) s: the certificate assumes a transmission at every sampling instant to N robots in the loop",
                o.slave, o.from, o.to
            ),
        });
    }
    out
}

/// A run's effective delays against the certificate's MAD (`--run`).
#[derive(Debug, Serialize)]
struct RunDelays {
    dir: PathBuf,
    /// Where the delays come from: `receivers` (a real-time run's
    /// `<role>.deliveries.csv`: what each loop saw) or `grants` (`grants.csv`'s
    /// effective t_k − s_k: the simulator's and lockstep's, where the model's delay
    /// is what the loops see).
    source: &'static str,
    /// The largest effective delay (s); `None` when nothing was delivered.
    max_effective_delay: Option<f64>,
    /// Deliveries past MAD (per receiver with `receivers`, per instant with `grants`).
    over_mad: usize,
    /// Every assumption of Theorems 1–2 the run broke, as `summary.json`'s
    /// `certificate_assumptions` (`teleop_files::assumptions::of_run`); `None` when
    /// the run's files cannot tell (no process stats, no summary).
    assumptions: Option<Vec<teleop_files::assumptions::BrokenAssumption>>,
    /// Whether the run stayed inside the certificate: every effective delay at most
    /// MAD and no assumption broken (false when the assumptions are unknown).
    inside: bool,
}

/// Reads the run directory's delays: the receivers' records when there are any,
/// else `grants.csv`.
fn run_delays(dir: &Path, s: &Scenario) -> Result<RunDelays, CliError> {
    let mad = s.mad;
    use teleop_files::deliveries::DeliveriesReport;
    use teleop_files::run_dir::RunDir;
    let bad = |e: teleop_files::run_dir::RunDirError| {
        CliError::BadInput(format!(
            "--run {}: {}: {}",
            dir.display(),
            e.file().display(),
            e.why()
        ))
    };
    let run = RunDir::open(dir).map_err(bad)?;
    let mad_ns = teleop_common::time::secs_to_ns(mad);
    let files = run.delivery_files();
    if !files.is_empty() {
        let mut report = DeliveriesReport::default();
        for name in &files {
            let records = run.deliveries(name).map_err(bad)?;
            report.add(name.trim_end_matches(".deliveries.csv"), &records, mad_ns);
        }
        let assumptions = run
            .grants(None)
            .ok()
            .and_then(|g| teleop_files::assumptions::of_run(&run, s, &g.log));
        return Ok(RunDelays {
            dir: dir.to_path_buf(),
            source: "receivers",
            max_effective_delay: report.max_effective_delay(),
            over_mad: report.receivers.values().map(|r| r.over_mad).sum(),
            inside: !report.outside_certified && assumptions.as_ref().is_some_and(Vec::is_empty),
            assumptions,
        });
    }
    let grants = run.grants(None).map_err(bad)?;
    let assumptions = teleop_files::assumptions::of_run(&run, s, &grants.log);
    let delays: Vec<i64> = grants
        .log
        .records()
        .iter()
        .filter(|r| r.sent_ns.is_some())
        .map(|r| r.grant.arrival_ns - r.grant.s_k_ns)
        .collect();
    let over_mad = delays.iter().filter(|d| **d > mad_ns).count();
    Ok(RunDelays {
        dir: dir.to_path_buf(),
        source: "grants",
        max_effective_delay: delays.iter().max().map(|d| *d as f64 * 1e-9),
        over_mad,
        inside: over_mad == 0 && assumptions.as_ref().is_some_and(Vec::is_empty),
        assumptions,
    })
}

/// Why a run is not inside its certificate, in words: its delays past MAD, the
/// assumptions it broke, or that the latter are unknown.
fn run_outside(r: &RunDelays, mad: f64) -> String {
    let mut why = Vec::new();
    if r.over_mad > 0 {
        why.push(format!(
            "{} deliveries took effect more than MAD = {mad} s after their s_k (largest {} s)",
            r.over_mad,
            r.max_effective_delay.unwrap_or(0.0)
        ));
    }
    match &r.assumptions {
        None => why.push(
            "its other assumptions are unknown (no process stats and no summary.json)".into(),
        ),
        // The delays past MAD are said above when they were measured here.
        Some(list) => why.extend(
            list.iter()
                .filter(|b| {
                    r.over_mad == 0
                        || b.kind != teleop_files::assumptions::AssumptionKind::DelayPastMad
                })
                .map(|b| b.to_string()),
        ),
    }
    format!("OUTSIDE the certificate: {}", why.join("; "))
}

#[derive(Debug, Serialize)]
struct FreeWeights {
    verdict: Verdict,
    margins: Margins,
}

fn margins(p: &Problem, h: f64, mad: f64) -> Result<Margins, CliError> {
    let mati = p
        .max_mati(mad)
        .map_err(|e| CliError::Failed(e.to_string()))?;
    let madb = p.max_mad(h).map_err(|e| CliError::Failed(e.to_string()))?;
    Ok(Margins {
        mati_max: mati.mati_max,
        mati_margin: mati.mati_max.map(|m| m - h),
        mad_max: madb.mad_max,
        mad_margin: madb.mad_max.map(|d| d - mad),
    })
}

/// Runs `teleop certify check`.
pub(super) fn run(a: CheckArgs) -> Result<(), CliError> {
    if a.batch {
        return batch(&a);
    }
    let s = match &a.run {
        Some(dir) => {
            let path = dir.join("scenario.toml");
            if !path.is_file() {
                return Err(CliError::BadInput(format!(
                    "--run {}: no scenario.toml there (allowed: a run directory of scripts/run.sh or teleop sim)",
                    dir.display()
                )));
            }
            let mut args = a.scenario.clone();
            args.scenario = path.display().to_string();
            args.load()
        }
        None => a.scenario.load(),
    }
    .map_err(|e| CliError::BadInput(e.to_string()))?;
    check(&a, s, None)
}

/// Checks `s` and returns the command's outcome: `Ok` when certified (and with
/// `--run`, the run inside the certificate), else the error that says why not. The
/// report goes to stdout, or, when `answer` is given (`--batch`), into it as JSON;
/// an error before there is a report (bad input, a failed solve) leaves it empty.
fn check(
    a: &CheckArgs,
    s: Scenario,
    answer: Option<&mut Option<serde_json::Value>>,
) -> Result<(), CliError> {
    let run_delays = a
        .run
        .as_deref()
        .map(|dir| run_delays(dir, &s))
        .transpose()?;
    let protocol = s.protocol;
    if a.write_weights.is_some() && protocol != ProtocolKind::Tod {
        return Err(CliError::BadInput(format!(
            "--write-weights applies to TOD scenarios; scenario `{}` uses protocol rr (add --protocol tod)",
            s.name
        )));
    }
    let n = s.n_slaves();
    let gains = Gains::new(
        (0..n).map(|i| s.kp(i)).collect(),
        (0..n).map(|i| s.kd(i)).collect(),
    )
    .map_err(|e| CliError::BadInput(format!("scenario `{}`: {e}", s.name)))?;
    let (h, mad) = (s.sampling, s.mad);
    let bounds = DelayBounds::of(protocol, n, h, mad);
    let certify = |p: &Problem| {
        p.certify(h, mad)
            .map_err(|e| CliError::BadInput(format!("scenario `{}`: {e}", s.name)))
    };

    let (verdict, margin, free) = match protocol {
        ProtocolKind::Rr => {
            let p = build_problem(protocol, gains, &a.solver, None)?;
            (certify(&p)?, margins(&p, h, mad)?, None)
        }
        ProtocolKind::Tod => {
            let weights: Vec<DMatrix<f64>> = (0..n).map(|i| s.tod_weight(i)).collect();
            let fixed = build_problem(protocol, gains.clone(), &a.solver, Some(weights))?;
            let free = build_problem(protocol, gains, &a.solver, None)?;
            let free_weights = FreeWeights {
                verdict: certify(&free)?,
                margins: margins(&free, h, mad)?,
            };
            (
                certify(&fixed)?,
                margins(&fixed, h, mad)?,
                Some(free_weights),
            )
        }
    };

    let weights_written = match &a.write_weights {
        None => None,
        Some(path) => {
            let found = free
                .as_ref()
                .and_then(|f| f.verdict.certificate())
                .ok_or_else(|| {
                    CliError::Failed(format!(
                        "no TOD weights certify h = {h} s, MAD = {mad} s for scenario `{}`: nothing written to {}",
                        s.name,
                        path.display()
                    ))
                })?;
            write_weights(&s, &found.q, path)?;
            Some(path.clone())
        }
    };

    let inner_loops = scenario_loops(&s);
    let inner_loops_stable = inner_loops.iter().all(|l| l.stable);
    let master_law = LawCheck::of(&s);
    let certified = crate::assess::all_hold(&verdict, inner_loops_stable, &master_law);
    let report = Report {
        command: "check",
        scenario: s.name.clone(),
        protocol: s.protocol,
        theorem: theorem(protocol, a.solver.reading.into()),
        slaves: n,
        dof: s.dof,
        sampling: h,
        mad,
        h_m: bounds.h_m,
        h_s: bounds.h_s,
        certified,
        verdict,
        margins: margin,
        free_weights: free,
        weights_written,
        inner_loops,
        inner_loops_stable,
        master_law,
        run: run_delays,
        faults_outside_certificate: faults_outside(&s),
    };
    match answer {
        Some(slot) => {
            let json = serde_json::to_value(&report)
                .map_err(|e| CliError::Failed(format!("cannot encode JSON: {e}")))?;
            *slot = Some(json);
        }
        None if a.json => print_json(&report)?,
        None => print_text(&report),
    }
    for f in &report.faults_outside_certificate {
        teleop_cli::say!(
            "teleop certify check: note: {}; a run with it leaves the certificate ({}), whose verdict above is for the same configuration without the fault",
            f.text,
            f.kind
        );
    }
    if let Some(r) = report.run.as_ref().filter(|r| !r.inside) {
        return Err(CliError::Failed(format!(
            "run {} {}",
            r.dir.display(),
            run_outside(r, mad)
        )));
    }
    if certified {
        return Ok(());
    }
    if let Some(why) = report.master_law.refusal() {
        return Err(CliError::Failed(format!(
            "scenario `{}` is not certified: {why}",
            report.scenario
        )));
    }
    if !report.inner_loops_stable {
        let reasons: Vec<String> = report
            .inner_loops
            .iter()
            .filter_map(InnerLoop::refusal)
            .collect();
        let more = match reasons.len() {
            0 | 1 => String::new(),
            n => format!(" (and {} more robots)", n - 1),
        };
        return Err(CliError::Failed(format!(
            "scenario `{}` is not certified: its sampled inner loop is unstable ({}): {}{more}",
            report.scenario,
            control_update_note(&s),
            reasons.first().map_or("", String::as_str),
        )));
    }
    let why = match &report.verdict {
        Verdict::Inconclusive { .. } => "could not be decided (solver inconclusive)",
        _ => "is not certified",
    };
    Err(CliError::Failed(format!(
        "scenario `{}` ({}, h = {h} s, MAD = {mad} s) {why} by {}",
        report.scenario, report.protocol, report.theorem
    )))
}

fn print_text(r: &Report) {
    let hs = r.h_s.map_or(String::new(), |v| format!(", h_S = {v} s"));
    teleop_cli::outln!(
        "scenario `{}`: {}, N = {}, n = {}, h = {} s, MAD = {} s (h_M = {} s{hs})",
        r.scenario,
        r.protocol.as_str().to_uppercase(),
        r.slaves,
        r.dof,
        r.sampling,
        r.mad,
        r.h_m
    );
    let weights_note = if r.free_weights.is_some() {
        " with the scenario's TOD weights"
    } else {
        ""
    };
    match &r.verdict {
        Verdict::Feasible(_) if !r.master_law.covered => teleop_cli::outln!(
            "  NOT CERTIFIED: {} holds{weights_note}, but for the formation-corrected master law, not this scenario's as-printed one (below)",
            r.theorem
        ),
        Verdict::Feasible(_) if !r.inner_loops_stable => teleop_cli::outln!(
            "  NOT CERTIFIED: {} holds{weights_note}, but a robot's sampled inner loop is unstable at its dt (below)",
            r.theorem
        ),
        Verdict::Feasible(c) => teleop_cli::outln!(
            "  CERTIFIED by {}{weights_note}: every LMI holds with slack {:.3e}",
            r.theorem,
            c.slack
        ),
        other => teleop_cli::outln!(
            "  NOT CERTIFIED by {}{weights_note}: {}",
            r.theorem,
            describe(Some(other))
        ),
    }
    if let Some(why) = r.master_law.refusal() {
        teleop_cli::outln!("  MASTER LAW: {why}");
    }
    print_inner_loops(&r.inner_loops);
    print_margins(&r.margins, r.sampling, r.mad);
    if let Some(run) = &r.run {
        let max = run
            .max_effective_delay
            .map_or("none delivered".to_string(), |d| format!("largest {d} s"));
        let from = match run.source {
            "receivers" => "as its receivers applied them",
            _ => "grants.csv's t_k − s_k",
        };
        match run.inside {
            true => teleop_cli::outln!(
                "  run {}: INSIDE the certificate: every effective delay ≤ MAD = {} s ({max}, {from}) and no assumption broken",
                run.dir.display(),
                r.mad
            ),
            false => teleop_cli::outln!(
                "  run {}: {} ({max}, {from})",
                run.dir.display(),
                run_outside(run, r.mad)
            ),
        }
    }
    if let Some(f) = &r.free_weights {
        match &f.verdict {
            Verdict::Feasible(c) => {
                teleop_cli::outln!(
                    "  with free TOD weights Q_i (the theorem's best): certified, slack {:.3e}",
                    c.slack
                );
                for (i, q) in c.q.iter().enumerate() {
                    teleop_cli::outln!("    Q_{} = {}", i + 1, matrix(q));
                }
            }
            other => teleop_cli::outln!(
                "  with free TOD weights Q_i (the theorem's best): {}",
                describe(Some(other))
            ),
        }
        print_margins(&f.margins, r.sampling, r.mad);
        if !r.certified && f.verdict.is_feasible() && r.weights_written.is_none() {
            teleop_cli::outln!(
                "  → certified with the weights Q_i above: --write-weights FILE writes a copy of the scenario that uses them"
            );
        }
    }
    if let Some(p) = &r.weights_written {
        teleop_cli::outln!(
            "  wrote {} (its slaves' tod_weight are the Q_i above, divided by the largest eigenvalue among them: a common scale does not change TOD's choice)",
            p.display()
        );
    }
}

/// One line for the inner loops when all are stable, one per robot otherwise.
fn print_inner_loops(loops: &[InnerLoop]) {
    match loops.iter().filter(|l| !l.stable).count() {
        0 => {
            let worst = loops.iter().map(|l| l.spectral_radius).fold(0.0, f64::max);
            let margin = loops
                .iter()
                .map(|l| l.kd_max / l.kd.max(f64::MIN_POSITIVE))
                .fold(f64::INFINITY, f64::min);
            let poses = loops.iter().map(|l| l.poses).max().unwrap_or(0);
            let contact = loops.iter().map(|l| l.contact_poses).max().unwrap_or(0);
            let wall = match contact {
                0 => String::new(),
                c => format!(", {c} of them against the wall"),
            };
            teleop_cli::outln!(
                "  sampled inner loops stable at dt: spectral radius ≤ {worst:.6} over {poses} poses per robot (q₁ every 30°, q₂ every 0.5°{wall}; gravity's gradient and the environment's stiffness included); K^d·dt < 2·λ_min(M) leaves K^d room to grow at most {margin:.2}×"
            );
        }
        _ => {
            for l in loops.iter().filter_map(InnerLoop::refusal) {
                teleop_cli::outln!("  UNSTABLE inner loop: {l}");
            }
        }
    }
}

fn control_update_note(s: &Scenario) -> &'static str {
    match s.control_update {
        teleop_common::control::ControlUpdate::Step => {
            "control_update = \"step\": τ held over each step"
        }
        teleop_common::control::ControlUpdate::Stage => {
            "control_update = \"stage\": τ at every RK4 stage"
        }
    }
}

fn print_margins(m: &Margins, h: f64, mad: f64) {
    match (m.mati_max, m.mati_margin) {
        (Some(max), Some(margin)) if margin >= 0.0 => teleop_cli::outln!(
            "    largest certified h at MAD = {mad} s: {} s (h may grow by {} s)",
            seconds(max),
            seconds(margin)
        ),
        (Some(max), Some(margin)) => teleop_cli::outln!(
            "    largest certified h at MAD = {mad} s: {} s (h = {h} s exceeds it by {:.5} s)",
            seconds(max),
            -margin
        ),
        _ => teleop_cli::outln!("    no h is certified at MAD = {mad} s"),
    }
    match (m.mad_max, m.mad_margin) {
        (Some(max), Some(margin)) if margin >= 0.0 => teleop_cli::outln!(
            "    largest certified MAD at h = {h} s: {} s (MAD may grow by {} s)",
            seconds(max),
            seconds(margin)
        ),
        (Some(max), Some(margin)) => teleop_cli::outln!(
            "    largest certified MAD at h = {h} s: {} s (MAD = {mad} s exceeds it by {:.5} s)",
            seconds(max),
            -margin
        ),
        _ => teleop_cli::outln!("    no MAD is certified at h = {h} s, not even 0"),
    }
}

/// A copy of `s` whose slaves use the weights `q`, written to `path`.
fn write_weights(s: &Scenario, q: &[DMatrix<f64>], path: &Path) -> Result<(), CliError> {
    let mut copy = s.clone();
    // Only the weights' shape matters to the protocol; scaling to a largest eigenvalue
    // of 1 keeps the numbers readable.
    let top = q
        .iter()
        .map(|m| m.clone().symmetric_eigen().eigenvalues.max())
        .fold(0.0, f64::max);
    for (slave, m) in copy.slaves.iter_mut().zip(q) {
        let m = m / top;
        let is_scalar = (0..m.nrows()).all(|r| (0..m.ncols()).all(|c| r == c || m[(r, c)] == 0.0))
            && m.diagonal().iter().all(|d| *d == m[(0, 0)]);
        slave.tod_weight = Some(if is_scalar {
            Gain::Scalar(m[(0, 0)])
        } else {
            Gain::Matrix(
                (0..m.nrows())
                    .map(|r| m.row(r).iter().copied().collect())
                    .collect(),
            )
        });
    }
    // A relative delay list is relative to the original file's folder; the copy may
    // live elsewhere, so it gets the resolved path.
    if let DelayModel::Csv { path: list } = &copy.delay
        && list.is_relative()
    {
        copy.delay = DelayModel::Csv {
            path: s.base_dir.join(list),
        };
    }
    std::fs::write(path, copy.to_toml())
        .map_err(|e| CliError::Failed(format!("cannot write {}: {e}", path.display())))
}

/// A request of `--batch`: one line of JSON.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct BatchRequest {
    /// The scenario as TOML (what `--scenario FILE` would read; a relative path in
    /// it is relative to the working directory); the command line's scenario
    /// overrides apply to it as they would to the file.
    scenario: String,
}

/// The answer of `--batch` to one request: one line of JSON. Certified or not, the
/// answer carries the report `--json` prints; an error (bad input, a failed solve)
/// carries the exit code the single check would have ended with and its message.
#[derive(Debug, Serialize)]
struct BatchAnswer {
    /// Whether the scenario is certified; absent on an error.
    #[serde(skip_serializing_if = "Option::is_none")]
    certified: Option<bool>,
    /// Why not, in the single check's words (its error message); absent when
    /// certified or on an error.
    #[serde(skip_serializing_if = "Option::is_none")]
    why_not: Option<String>,
    /// The error, when the scenario could not be checked.
    #[serde(skip_serializing_if = "Option::is_none")]
    error: Option<String>,
    /// The single check's exit code: 0 certified, 1 not certified or failed, 2 bad
    /// input.
    exit_code: u8,
    /// `--json`'s report; absent on an error.
    #[serde(skip_serializing_if = "Option::is_none")]
    report: Option<serde_json::Value>,
}

/// Answers one request line (the `line`-th, counted from 1, for messages).
fn batch_answer(a: &CheckArgs, text: &str, line: usize) -> BatchAnswer {
    use teleop_cli::ExitStatus;
    let error = |e: CliError| BatchAnswer {
        certified: None,
        why_not: None,
        exit_code: e.exit_code(),
        error: Some(e.to_string()),
        report: None,
    };
    let request: BatchRequest = match serde_json::from_str(text) {
        Ok(r) => r,
        Err(e) => {
            return error(CliError::BadInput(format!(
                "--batch: request line {line} is not {{\"scenario\": \"<TOML>\"}}: {e}"
            )));
        }
    };
    let source = format!("--batch request line {line}");
    let loaded = Scenario::from_toml(&request.scenario, &source).and_then(|mut s| {
        s.validate()?;
        s.apply(&a.scenario.overrides())?;
        Ok(s)
    });
    let s = match loaded {
        Ok(s) => s,
        Err(e) => return error(CliError::BadInput(e.to_string())),
    };
    let mut report = None;
    let outcome = check(a, s, Some(&mut report));
    let certified = report
        .as_ref()
        .and_then(|r| r.get("certified"))
        .and_then(serde_json::Value::as_bool);
    match (certified, outcome) {
        (Some(true), Ok(())) => BatchAnswer {
            certified: Some(true),
            why_not: None,
            error: None,
            exit_code: 0,
            report,
        },
        (Some(false), Err(e @ CliError::Failed(_))) => BatchAnswer {
            certified: Some(false),
            why_not: Some(e.to_string()),
            error: None,
            exit_code: 1,
            report,
        },
        (_, Err(e)) => error(e),
        (_, Ok(())) => error(CliError::Failed(
            "the check ended without a verdict (a bug: please report it)".into(),
        )),
    }
}

/// `--batch`: answers each request line of stdin with one line on stdout, flushed,
/// so that one process certifies every point of a sweep; ends when stdin does. An
/// empty line is skipped.
fn batch(a: &CheckArgs) -> Result<(), CliError> {
    use std::io::{BufRead, Write};
    let mut out = std::io::stdout().lock();
    for (k, line) in std::io::stdin().lock().lines().enumerate() {
        let line = line
            .map_err(|e| CliError::Failed(format!("--batch: cannot read standard input: {e}")))?;
        if line.trim().is_empty() {
            continue;
        }
        let answer = batch_answer(a, &line, k + 1);
        serde_json::to_writer(&mut out, &answer)
            .map_err(std::io::Error::from)
            .and_then(|()| out.write_all(b"\n"))
            .and_then(|()| out.flush())
            .map_err(|e| CliError::Failed(format!("--batch: cannot write standard output: {e}")))?;
    }
    Ok(())
}
