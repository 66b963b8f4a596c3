//! `teleop compare --protocols rr,tod [scenario options] [--out DIR]`: one scenario
//! under both protocols, on the same plant, side by side.
//!
//! Each protocol's run is `teleop sim`'s, written as `teleop sim` writes it into
//! `DIR/<protocol>/` (so `teleop report DIR/rr DIR/tod` works on them too). Beside
//! them:
//!
//! | file | what |
//! |---|---|
//! | `positions.svg/png` | q_m and every q_si per joint, both protocols on one axis, joints side by side |
//! | `errors.svg/png` | e_i per joint, both protocols on one axis |
//! | `compare.svg/png` | max_i max_j \|e_ij\| of both on a log scale with the settling threshold (`teleop report A B`'s) |
//! | `compare.md` | the table of cost, settling time and max error (`teleop report A B`'s) and the figures |
//! | `compare.json` | `{"scenario": …, "runs": [{"protocol", "certified", "cost", "settling_time", "max_error_last_second", "diverged", "dir"}, …]}` |
//!
//! Cost, settling time and max error are `summary.json`'s (`common/src/trace.rs`):
//! the numbers are `teleop sim`'s for each protocol alone.
//!
//! Like `scripts/run.sh`, a configuration that `teleop certify check` does not
//! certify under one of the protocols is refused (exit 1, nothing written) unless
//! `--uncertified`, which warns and runs it. Exit codes: 0 written; 1 refused or
//! failed; 2 bad input (nothing written).

mod figures;

use crate::report_cmd::data::Run;
use crate::report_cmd::{figure, figures as report_figures, markdown};
use figures::Curves;
use serde::Serialize;
use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};
use teleop_cli::{CliError, ScenarioArgs};
use teleop_common::config::{ProtocolKind, Scenario};
use teleop_common::sim::Simulation;
use teleop_files::provenance::Certification;

/// Arguments of `teleop compare`.
#[derive(Debug, clap::Args)]
#[command(mut_arg("protocol", |a| a.hide(true)))]
pub struct CompareArgs {
    /// The scenario and its overrides, as `teleop sim` takes them (without
    /// --protocol: --protocols names both).
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// The two protocols to compare, comma-separated.
    #[arg(long, value_name = "rr,tod", default_value = "rr,tod")]
    protocols: String,
    /// Output directory (created); default `runs/compare-<scenario>`.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Run a configuration that `teleop certify check` does not certify (warns).
    #[arg(long)]
    uncertified: bool,
    /// Print nothing but errors and warnings.
    #[arg(long)]
    quiet: bool,
}

/// Parses `--protocols`: comma-separated protocol names, each at most once, at least
/// `at_least` of them.
pub fn parse_protocols(text: &str, at_least: usize) -> Result<Vec<ProtocolKind>, CliError> {
    let mut out: Vec<ProtocolKind> = Vec::new();
    for part in text.split(',') {
        let p: ProtocolKind = part
            .trim()
            .parse()
            .map_err(|e| CliError::BadInput(format!("--protocols `{text}`: {e}")))?;
        if out.contains(&p) {
            return Err(CliError::BadInput(format!(
                "--protocols `{text}`: `{p}` is given twice (allowed: rr, tod, each once)"
            )));
        }
        out.push(p);
    }
    if out.len() < at_least {
        return Err(CliError::BadInput(format!(
            "--protocols `{text}`: give at least {at_least} different protocols (allowed: rr, tod)"
        )));
    }
    Ok(out)
}

/// One protocol's line of `compare.json`.
#[derive(Debug, Serialize)]
struct RunLine {
    protocol: ProtocolKind,
    /// `teleop certify check`'s verdict on the configuration under this protocol.
    certified: bool,
    /// ∫ Σ_i |e_i|² dt (rad²·s), `summary.json`'s `cost`.
    cost: f64,
    /// `summary.json`'s `settling_time` (s); null if not settled.
    settling_time: Option<f64>,
    /// Per slave, `summary.json`'s `max_error_last_second` (rad).
    max_error_last_second: Vec<f64>,
    diverged: bool,
    /// The run directory, relative to compare.json.
    dir: String,
}

#[derive(Debug, Serialize)]
struct CompareFile {
    scenario: String,
    slaves: usize,
    sampling: f64,
    mad: f64,
    runs: Vec<RunLine>,
}

fn failed_write(path: &Path, e: impl std::fmt::Display) -> CliError {
    CliError::Failed(format!("cannot write {}: {e}", path.display()))
}

/// Runs `teleop compare`.
pub fn run(a: CompareArgs) -> Result<(), CliError> {
    // Everything is checked before anything is written or run.
    if let Some(p) = a.scenario.protocol {
        return Err(CliError::BadInput(format!(
            "--protocol {p}: compare runs every protocol of --protocols (e.g. --protocols rr,tod)"
        )));
    }
    let protocols = parse_protocols(&a.protocols, 2)?;
    let scenarios = protocols
        .iter()
        .map(|&p| {
            let mut args = a.scenario.clone();
            args.protocol = Some(p);
            let s = args.load().map_err(|e| CliError::BadInput(e.to_string()))?;
            Simulation::new(&s).map_err(|e| CliError::BadInput(e.to_string()))?;
            Ok(s)
        })
        .collect::<Result<Vec<Scenario>, CliError>>()?;
    let first = &scenarios[0];
    let out = a.out.clone().unwrap_or_else(|| {
        PathBuf::from(format!(
            "runs/compare-{}",
            teleop_files::output::path_component(&first.name)
        ))
    });
    teleop_files::output::check_out_dir(&out, None)
        .map_err(|e| CliError::BadInput(e.to_string()))?;
    let mut certified = Vec::with_capacity(scenarios.len());
    let mut refusals = Vec::new();
    let mut checker = crate::certificate::Checker::new()?;
    for s in &scenarios {
        let c = checker.check(s)?;
        if !c.certified {
            refusals.push(format!(
                "{}: {}",
                s.protocol.as_str().to_uppercase(),
                c.why_not
            ));
        }
        certified.push(c.certified);
    }
    if !refusals.is_empty() {
        if !a.uncertified {
            return Err(CliError::Failed(format!(
                "refusing an uncertified configuration ({}); pass --uncertified to run it anyway",
                refusals.join("; ")
            )));
        }
        for r in &refusals {
            teleop_cli::say!(
                "teleop compare: WARNING: running an uncertified configuration (--uncertified): {r}"
            );
        }
    }
    figure::register_font().map_err(CliError::Failed)?;

    let mut runs = Vec::with_capacity(scenarios.len());
    for (s, &ok) in scenarios.iter().zip(&certified) {
        let dir = out.join(s.protocol.as_str());
        // Refused above unless --uncertified: so what runs uncertified was forced.
        let verdict = if ok {
            Certification::Certified
        } else {
            Certification::Forced
        };
        crate::sim_cmd::simulate_into(s, &dir, 1, crate::provenance::of_sim(verdict))?;
        runs.push(Run::read(&dir, "run")?);
    }
    let names: Vec<String> = scenarios
        .iter()
        .map(|s| s.protocol.as_str().to_uppercase())
        .collect();
    let what = format!(
        "{}, N = {}, h = {} s, MAD = {} s",
        first.name,
        first.n_slaves(),
        first.sampling,
        first.mad
    );
    let curves: Vec<Curves> = runs
        .iter()
        .zip(&names)
        .filter_map(|(r, name)| {
            Some(Curves {
                name: name.clone(),
                trace: r.trace.as_ref()?,
            })
        })
        .collect();
    let overlays = figures::overlays(&curves, &what);
    for f in &overlays {
        f.render(&out).map_err(CliError::Failed)?;
    }
    let max_error = report_figures::compare_figure(&runs[0], &runs[1], (&names[0], &names[1]));
    if let Some(f) = &max_error {
        f.render(&out).map_err(CliError::Failed)?;
    }

    let mut md = String::new();
    let _ = writeln!(md, "# Compare: {} ({what})\n", names.join(" against "));
    md.push_str(
        "Written by `teleop compare`. Each protocol's run is `teleop sim`'s, in the \
         directory named after it. Cost is ∫ Σ_i |e_i|² dt over the run; settling time \
         is when max_i |e_i|∞ stays below the threshold to the end.\n\n",
    );
    let verdicts: Vec<String> = names
        .iter()
        .zip(&certified)
        .map(|(n, c)| format!("{n} {}", if *c { "yes" } else { "no" }))
        .collect();
    let _ = writeln!(
        md,
        "Certified by `teleop certify check`: {}{}.\n",
        verdicts.join(", "),
        if refusals.is_empty() {
            ""
        } else {
            " (run with --uncertified)"
        }
    );
    markdown::compare_section(
        &mut md,
        &runs[0],
        &runs[1],
        (&names[0], &names[1]),
        max_error.as_ref(),
    );
    for f in &overlays {
        markdown::embed(&mut md, f);
    }
    let md_path = out.join("compare.md");
    fs::write(&md_path, md).map_err(|e| failed_write(&md_path, e))?;

    let lines: Vec<RunLine> = runs
        .iter()
        .zip(&scenarios)
        .zip(&certified)
        .filter_map(|((r, s), &certified)| {
            let m = &r.run_summary()?.summary;
            Some(RunLine {
                protocol: s.protocol,
                certified,
                cost: m.cost,
                settling_time: m.settling_time,
                max_error_last_second: m.max_error_last_second.clone(),
                diverged: m.diverged,
                dir: s.protocol.as_str().to_string(),
            })
        })
        .collect();
    let file = CompareFile {
        scenario: first.name.clone(),
        slaves: first.n_slaves(),
        sampling: first.sampling,
        mad: first.mad,
        runs: lines,
    };
    let json_path = out.join("compare.json");
    let text = serde_json::to_string_pretty(&file).map_err(|e| failed_write(&json_path, e))?;
    fs::write(&json_path, text + "\n").map_err(|e| failed_write(&json_path, e))?;

    if !a.quiet {
        print_table(&what, &file);
        teleop_cli::outln!("wrote {} and {}", md_path.display(), json_path.display());
    }
    Ok(())
}

/// The comparison as the terminal shows it, the numbers as `compare.md` prints them.
fn print_table(what: &str, f: &CompareFile) {
    teleop_cli::outln!("{what}");
    teleop_cli::outln!(
        "  {:<9} {:>10} {:>14} {:>22} {:>9}",
        "protocol",
        "cost",
        "settling (s)",
        "max |e| last 1 s (rad)",
        "diverged"
    );
    for r in &f.runs {
        let worst = markdown::worst(&r.max_error_last_second);
        teleop_cli::outln!(
            "  {:<9} {:>10} {:>14} {:>22} {:>9}",
            format!(
                "{}{}",
                r.protocol.as_str().to_uppercase(),
                if r.certified { "" } else { "*" }
            ),
            markdown::num(r.cost),
            r.settling_time.map_or("not settled".into(), markdown::num),
            worst.map_or("–".into(), |e| format!("{e:.3e}")),
            if r.diverged { "yes" } else { "no" }
        );
    }
    if f.runs.iter().any(|r| !r.certified) {
        teleop_cli::outln!("  * not certified by `teleop certify check`");
    }
}
