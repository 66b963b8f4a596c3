//! The first two lines `teleop sim` and `teleop merge` print of a run: what ran, and
//! how it settled; and the last: which of the certificate's assumptions it broke.

use teleop_common::config::Scenario;
use teleop_files::assumptions::BrokenAssumption;
use teleop_files::summary::RunSummary;

/// Where the summary came from, which decides the details each line carries.
#[derive(Debug, Clone, Copy)]
pub enum Source {
    /// `teleop sim`, which took `wall` seconds.
    Simulated {
        /// Wall-clock time of the simulation (s).
        wall: f64,
    },
    /// `teleop merge`, which merged `rows` rows.
    Merged {
        /// Rows merged.
        rows: i64,
    },
}

/// Prints the run's line (scenario, protocol, N, h, MAD, how much ran) and its
/// settling line (settling time, cost, divergence).
pub fn print_summary(s: &Scenario, r: &RunSummary, source: Source) {
    let m = &r.summary;
    let ran = match source {
        Source::Simulated { wall } => format!(
            ", {} s simulated in {:.3} s ({:.0}× real time)",
            m.end_time,
            wall,
            m.end_time / wall.max(1e-9)
        ),
        Source::Merged { rows } => format!(
            "; {rows} rows merged, up to t = {:.3} s of {} s",
            m.end_time, s.duration
        ),
    };
    teleop_cli::outln!(
        "{} / {}: N = {}, h = {} s, MAD = {} s{ran}",
        s.name,
        s.protocol,
        s.n_slaves(),
        s.sampling,
        s.mad,
    );
    let last = m.max_error_last_second.iter().copied().fold(0.0, f64::max);
    let settle = match (m.settling_time, m.diverged) {
        (Some(t), _) => format!("{t:.3} s"),
        (None, true) => "not settled (diverged)".to_string(),
        // Not settled by the end: say how far off, so that an offset (the printed
        // master law, a wall) is not read as a slow convergence.
        (None, false) => {
            format!("not settled: max_i |e_i|∞ = {last:.4} rad over the run's last second")
        }
    };
    let tail = match source {
        Source::Simulated { .. } => format!(
            "cost ∫Σ|e_i|² dt = {:.6}; force residual = {:.4} N·m; diverged: {}",
            m.cost, m.force_residual, m.diverged
        ),
        Source::Merged { .. } => format!(
            "cost = {:.6}; diverged: {}",
            m.cost,
            m.diverged_at
                .map_or("no".to_string(), |t| format!("YES at t = {t} s"))
        ),
    };
    teleop_cli::outln!(
        "  settling (max |e_i| < {} rad): {settle}; {tail}",
        m.settling_threshold
    );
}

/// The assumptions of Theorems 1–2 the run broke, one per line, or "none": what
/// `teleop sim`, `teleop merge` (so `scripts/run.sh`) and `teleop check` end with.
pub fn print_assumptions(list: &[BrokenAssumption]) {
    for line in assumption_lines(list) {
        teleop_cli::outln!("{line}");
    }
}

/// [`print_assumptions`]'s lines.
pub fn assumption_lines(list: &[BrokenAssumption]) -> Vec<String> {
    if list.is_empty() {
        return vec!["  certificate assumptions broken: none".into()];
    }
    let mut lines = vec![format!(
        "  certificate assumptions broken: {} (outside the certificate; summary.json's certificate_assumptions)",
        list.len()
    )];
    lines.extend(list.iter().map(|b| format!("    {b}")));
    lines
}
