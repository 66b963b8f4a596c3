//! `teleop report RUN_DIR [RUN_DIR_B] [--out DIR]`: the pictures and tables of a run.
//!
//! From a run directory (of `teleop sim` or a merged testbed run) it draws, as SVG and
//! PNG of the same drawing:
//!
//! | file | what |
//! |---|---|
//! | `positions` | q_m and every q_si per joint, with the formation centre mean_i q_si (the paper's q̄_s) |
//! | `errors` | e_i = q_m − (q_si − γ_i) per joint |
//! | `velocities` | q̇_m and q̇_si per joint |
//! | `end_effector` | end-effector x and y of master and slaves |
//! | `forces` | only with wall contact (some `fs<i>_j` ≠ 0): f_m and −mean_i f_si per joint |
//! | `grants` | the grant timeline (granted slave per s_k, packet in flight to t_k) and T_k, t_k − s_k against MAD |
//! | `latency_<metric>` | only with `<role>.<metric>.hgrm` files: percentile curves per process, `cyclictest.hgrm` overlaid |
//! | `compare` | only with RUN_DIR_B: max_i max_j \|e_ij\| of both runs over time |
//! | `cost_of_real_time` | only for a real-time run of the process testbed: every e_i recorded against its ideal-timing replay (`teleop replay`), with a table of the cost each departure from the model caused |
//!
//! With RUN_DIR_B its own figures are written too, prefixed `b_`. `report.md` holds
//! the tables of `summary.json` (and of the histograms) and embeds every figure by a
//! relative link. Output goes to `--out DIR`, by default RUN_DIR.
//!
//! Every figure is [`figure::WIDTH`] × [`figure::MIN_HEIGHT`] px, taller only past three
//! panels (more than three joints). Text uses DejaVu Sans embedded in the binary, so
//! the PNGs have text on machines without fonts.
//!
//! Exit codes: 0 written; 2 a run directory is missing, not a run, or has a malformed
//! file (nothing is written, the message names the file and line); 1 writing failed.

pub(crate) mod data;
pub(crate) mod figure;
pub(crate) mod figures;
pub(crate) mod markdown;

use data::Run;
use figure::Figure;
use std::fs;
use std::path::PathBuf;
use teleop_cli::CliError;

/// Arguments of `teleop report`.
#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// Run directory (trace.csv, grants.csv, summary.json, and *.hgrm when the process
    /// testbed recorded latencies).
    #[arg(value_name = "RUN_DIR")]
    run_dir: PathBuf,
    /// A second run directory to compare against, e.g. the same scenario under the
    /// other protocol.
    #[arg(value_name = "RUN_DIR_B")]
    run_dir_b: Option<PathBuf>,
    /// Where report.md and the figures go (created); default RUN_DIR.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

/// All the figures of one run, in report order; file names start with `prefix`.
fn figures_of(run: &Run, prefix: &str) -> (Vec<Figure>, Vec<Figure>) {
    let label = run.label();
    let mut figs = Vec::new();
    if let Some(t) = &run.trace {
        figs.extend(figures::trace_figures(t, &label, prefix));
        if let Some(s) = &run.scenario
            && let Some(f) = figures::force_figure(t, s, &label, prefix)
        {
            figs.push(f);
        }
    }
    if let Some(g) = &run.grants
        && !g.is_empty()
    {
        let slaves = run
            .trace
            .as_ref()
            .map(|t| t.slaves)
            .or_else(|| run.run_summary().map(|s| s.slaves))
            .unwrap_or(0);
        figs.push(figures::grant_figure(
            g,
            slaves,
            run.run_summary().map(|s| s.mad),
            &label,
            prefix,
        ));
    }
    let l = &run.latencies;
    let mut latency = figures::latency_figures(l, &label, prefix);
    if latency.is_empty()
        && let Some(b) = &l.baseline
    {
        latency.push(figures::baseline_figure(b, &label, prefix));
    }
    (figs, latency)
}

/// The names the two runs go by in the comparison; the directory names are added
/// when protocol and scenario alone do not tell them apart.
fn labels(a: &Run, b: &Run) -> (String, String) {
    let (la, lb) = (a.label(), b.label());
    if la != lb {
        return (la, lb);
    }
    let name = |r: &Run| {
        r.dir.file_name().map_or_else(
            || r.dir.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        )
    };
    let (na, nb) = (name(a), name(b));
    if na != nb {
        (format!("{la} [{na}]"), format!("{lb} [{nb}]"))
    } else {
        (format!("{la} [A]"), format!("{lb} [B]"))
    }
}

/// Runs `teleop report`.
pub fn run(a: ReportArgs) -> Result<(), CliError> {
    // Everything is read and checked first: bad input writes nothing.
    let run_a = Run::read(&a.run_dir, "RUN_DIR")?;
    let run_b = a
        .run_dir_b
        .as_deref()
        .map(|d| Run::read(d, "RUN_DIR_B"))
        .transpose()?;
    let out = a.out.clone().unwrap_or_else(|| a.run_dir.clone());
    if out.exists() && !out.is_dir() {
        return Err(CliError::BadInput(format!(
            "--out {}: exists and is not a directory",
            out.display()
        )));
    }
    figure::register_font().map_err(CliError::Failed)?;
    for r in std::iter::once(&run_a).chain(&run_b) {
        if let Some(c) = r.certification.filter(|c| c.warns()) {
            teleop_cli::say!(
                "teleop report: WARNING: {}: an uncertified configuration ({})",
                r.dir.display(),
                c.name()
            );
        }
    }

    let (figs_a, lat_a) = figures_of(&run_a, "");
    // A real-time run: what its timing cost, by replaying it (nothing for others).
    let cost = match crate::replay_cmd::cost_of_real_time(&a.run_dir) {
        Ok(c) => c,
        Err(e) => {
            teleop_cli::say!("teleop report: the cost of real time is left out: {e}");
            None
        }
    };
    let cost_fig = cost.as_ref().and_then(|c| {
        let ideal =
            data::Trace::from_reader(std::io::Cursor::new(&c.ideal_trace), "ideal replay").ok()?;
        Some(figures::cost_of_real_time_figure(
            run_a.trace.as_ref()?,
            &ideal,
            &run_a.label(),
        ))
    });
    let b = run_b.as_ref().map(|rb| {
        let names = labels(&run_a, rb);
        let (figs, lat) = figures_of(rb, "b_");
        let cmp = figures::compare_figure(&run_a, rb, (&names.0, &names.1));
        (rb, names, figs, lat, cmp)
    });

    fs::create_dir_all(&out)
        .map_err(|e| CliError::Failed(format!("cannot create {}: {e}", out.display())))?;
    let mut all: Vec<&Figure> = figs_a.iter().chain(&lat_a).chain(&cost_fig).collect();
    if let Some((_, _, figs, lat, cmp)) = &b {
        all.extend(cmp.iter().chain(figs).chain(lat));
    }
    for f in &all {
        f.render(&out).map_err(CliError::Failed)?;
    }

    let mut md = String::new();
    let title = match &b {
        Some((_, names, ..)) => format!("# Report: {} against {}\n\n", names.0, names.1),
        None => format!("# Report: {}\n\n", run_a.label()),
    };
    md.push_str(&title);
    md.push_str(
        "Written by `teleop report`. Figures are SVG (embedded below) with a PNG of the \
         same drawing beside each.\n\n",
    );
    if let Some((rb, names, _, _, cmp)) = &b {
        markdown::compare_section(&mut md, &run_a, rb, (&names.0, &names.1), cmp.as_ref());
    }
    let heading_a = if b.is_some() { "Run A" } else { "Run" };
    markdown::run_section(&mut md, heading_a, &run_a, &figs_a, &lat_a);
    if let Some(c) = &cost {
        markdown::cost_section(&mut md, c, cost_fig.as_ref());
    }
    if let Some((rb, _, figs, lat, _)) = &b {
        markdown::run_section(&mut md, "Run B", rb, figs, lat);
    }
    let md_path = out.join("report.md");
    fs::write(&md_path, md)
        .map_err(|e| CliError::Failed(format!("cannot write {}: {e}", md_path.display())))?;

    teleop_cli::outln!(
        "wrote {} and {} figures (SVG and PNG, {}×{} px or taller) to {}",
        md_path.display(),
        all.len(),
        figure::WIDTH,
        figure::MIN_HEIGHT,
        out.display()
    );
    for f in &all {
        teleop_cli::outln!("  {}.svg  {}.png  {}", f.stem, f.stem, f.title);
    }
    Ok(())
}
