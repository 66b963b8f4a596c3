//! `report.md`: the tables of `summary.json` and the latency histograms, with the
//! figures embedded by relative links, so that the report and its pictures can be
//! moved or committed together.

use super::data::{Latencies, Run, role_key};
use super::figure::Figure;
use super::figures::metric_title;
use std::fmt::Write;
use teleop_files::provenance::{Certification, Provenance};
use teleop_files::stats::{RobotStats, RtReport, SchedulerStats};
use teleop_files::summary::{FaultReport, ProcessStats, Processes, RunSummary, SummaryFile};

/// A number as the tables print it: integers and short decimals as such, others with
/// 4 significant digits, very small or large ones in exponent form.
pub fn num(v: f64) -> String {
    if !v.is_finite() {
        return v.to_string();
    }
    if v == v.trunc() && v.abs() < 1e9 {
        return format!("{v:.0}");
    }
    // Short values (parameters such as h = 0.1) print exactly as written.
    let shortest = v.to_string();
    if shortest.len() <= 6 {
        return shortest;
    }
    let a = v.abs();
    if !(1e-3..1e5).contains(&a) {
        format!("{v:.3e}")
    } else {
        let digits = 3 - a.log10().floor() as i32;
        format!("{v:.*}", digits.max(0) as usize)
    }
}

/// A text cell; `|` is escaped so that it cannot split the cell.
fn text(s: &str) -> String {
    s.replace('|', "\\|")
}

/// A number cell; `–` for NaN, which is what `null` (serde_json's non-finite
/// number) reads as.
fn number(v: f64) -> String {
    if v.is_nan() {
        "–".to_string()
    } else {
        num(v)
    }
}

/// A cell of an integer count or time.
fn int(v: impl Into<i128>) -> String {
    num(v.into() as f64)
}

/// A cell of a size or count held as `usize`.
fn size(v: usize) -> String {
    num(v as f64)
}

fn yes_no(b: bool) -> String {
    if b { "yes" } else { "no" }.to_string()
}

/// A list cell: the cells of its items, comma-separated.
fn list(items: impl IntoIterator<Item = String>) -> String {
    text(&items.into_iter().collect::<Vec<_>>().join(", "))
}

/// A cell of what may be absent: `–` then.
fn or_dash(v: Option<String>) -> String {
    v.unwrap_or_else(|| "–".to_string())
}

fn settling(run: Option<&RunSummary>) -> String {
    let Some(r) = run else {
        return "–".to_string();
    };
    match r.summary.settling_time {
        Some(t) => format!("{} s", number(t)),
        None => format!(
            "not settled (threshold {} rad)",
            number(r.summary.settling_threshold)
        ),
    }
}

/// The worst slave's max error over the last second (NaN, a non-finite one, left out).
fn max_error(run: Option<&RunSummary>) -> Option<f64> {
    worst(&run?.summary.max_error_last_second)
}

/// The largest of the slaves' errors `errs`, NaN left out; `None` with none.
pub(crate) fn worst(errs: &[f64]) -> Option<f64> {
    errs.iter()
        .copied()
        .filter(|e| !e.is_nan())
        .reduce(f64::max)
}

/// The run's key figures, one per row.
fn summary_table(out: &mut String, file: &SummaryFile) {
    let (r, m, g) = (&file.run, &file.run.summary, &file.run.grants);
    out.push_str("| quantity | value |\n|---|---|\n");
    let rows: [(&str, String); 14] = [
        ("scenario", text(&r.scenario)),
        ("protocol", text(&r.protocol)),
        ("N (slaves)", size(r.slaves)),
        ("n (joints per robot)", size(r.dof)),
        ("h, sampling interval (s)", number(r.sampling)),
        ("MAD, maximum allowable delay (s)", number(r.mad)),
        ("dt, integration step (s)", number(r.dt)),
        ("duration (s)", number(r.duration)),
        ("cost ∫ Σ_i ‖e_i‖² dt (rad²·s)", number(m.cost)),
        ("settling time", settling(Some(r))),
        (
            "max error over the last second, worst slave (rad)",
            max_error(Some(r)).map_or("–".into(), num),
        ),
        (
            "force residual ‖f_m + mean_i f_si‖ at the end (N·m)",
            number(m.force_residual),
        ),
        (
            "diverged",
            match m.diverged_at {
                Some(t) => format!("yes, at t = {} s", num(t)),
                None => yes_no(m.diverged),
            },
        ),
        (
            "grants: count, held back, max effective delay (s)",
            format!(
                "{}, {}, {}",
                size(g.count),
                size(g.held_back),
                number(g.max_effective_delay)
            ),
        ),
    ];
    for (k, v) in rows {
        let _ = writeln!(out, "| {k} | {v} |");
    }
    if let Some(c) = file.complete {
        let incomplete = file
            .incomplete
            .as_ref()
            .map(|files| list(files.iter().map(|f| text(f))));
        let _ = writeln!(
            out,
            "| merged run complete | {} |",
            if c {
                "yes".to_string()
            } else {
                format!("no: {}", or_dash(incomplete))
            }
        );
    }
    out.push('\n');
}

/// What a verdict means, for a reader of the report.
fn certification_text(c: Option<Certification>) -> String {
    match c {
        Some(Certification::Certified) => {
            "certified (Theorems 1 and 2, `teleop certify check`)".into()
        }
        Some(Certification::NotCertified) => {
            "**not certified**: the simulator ran a configuration the theorems do not cover".into()
        }
        Some(Certification::Forced) => "**not certified**, run anyway (`--uncertified`)".into(),
        Some(Certification::Unknown) | None => "unknown (no check could be run)".into(),
    }
}

/// One process's real-time set-up in a few words.
fn rt_text(r: &RtReport) -> String {
    let mut parts = vec![
        if r.profile.is_empty() {
            "profile –".to_string()
        } else {
            r.profile.clone()
        },
        r.policy.clone(),
    ];
    if let Some(cpu) = r.cpu {
        parts.push(format!("CPU {cpu}"));
    }
    if r.phase_ns != 0 {
        parts.push(format!("phase {} µs", num(r.phase_ns as f64 * 1e-3)));
    }
    if r.mlockall {
        parts.push("mlockall".into());
    }
    if r.dma_latency_zero {
        parts.push("dma-latency 0".into());
    }
    if !r.failures.is_empty() {
        parts.push(format!("{} refused", r.failures.len()));
    }
    parts.join(", ")
}

/// What produced the run: transport, clock, each process's real-time set-up (the
/// processes with the same set-up on one line), certification and build.
fn provenance_table(out: &mut String, p: Option<&Provenance>, c: Option<Certification>) {
    out.push_str("| provenance | |\n|---|---|\n");
    let Some(p) = p else {
        let _ = writeln!(out, "| certification | {} |", certification_text(c));
        out.push_str(
            "| transport, clock, real-time set-up, build | not recorded (a run of an older build) |\n\n",
        );
        return;
    };
    let _ = writeln!(out, "| transport | {} |", text(&p.transport));
    let _ = writeln!(out, "| clock | {} |", text(&p.clock));
    let mut groups: Vec<(String, Vec<&str>)> = Vec::new();
    for (stem, rt) in &p.rt {
        let t = rt_text(rt);
        match groups.iter_mut().find(|(g, _)| *g == t) {
            Some((_, stems)) => stems.push(stem),
            None => groups.push((t, vec![stem])),
        }
    }
    let rt = if groups.is_empty() {
        "– (one process, no real-time loop)".to_string()
    } else {
        groups
            .iter()
            .map(|(t, stems)| format!("{}: {}", stems.join(", "), text(t)))
            .collect::<Vec<_>>()
            .join("; ")
    };
    let _ = writeln!(out, "| real-time set-up | {rt} |");
    let _ = writeln!(out, "| certification | {} |", certification_text(c));
    let _ = writeln!(out, "| build (git) | `{}` |\n", p.commit);
}

/// What faults the run had, if any: injected ones, lost links and safe holds.
fn faults_table(out: &mut String, f: &FaultReport) {
    if f.lost_packets == 0 && f.delay_spikes == 0 && f.outages.is_empty() && f.safe_holds.is_empty()
    {
        return;
    }
    out.push_str(
        "### Faults

| fault | when |
|---|---|
",
    );
    let _ = writeln!(
        out,
        "| injected: lost packets, delay spikes | {}, {} |",
        f.lost_packets, f.delay_spikes
    );
    let span = |from: f64, to: Option<f64>| {
        let end = match to {
            None => "the end".to_string(),
            Some(t) => format!("{} s", number(t)),
        };
        format!("{} s to {end}", number(from))
    };
    for o in &f.outages {
        let _ = writeln!(
            out,
            "| {} lost (instants {} to {}) | {} |",
            text(&o.robot),
            int(o.from_k),
            or_dash(o.to_k.map(int)),
            span(o.from, o.to)
        );
    }
    for h in &f.safe_holds {
        for sp in &h.spans {
            let _ = writeln!(
                out,
                "| {} in safe hold | {} |",
                text(&h.robot),
                span(sp.from, sp.to)
            );
        }
    }
    out.push('\n');
}

/// Which assumptions of Theorems 1–2 the run broke, one row each, or that it broke
/// none (`summary.json`'s `certificate_assumptions`).
fn assumptions_table(out: &mut String, r: &RunSummary) {
    out.push_str(
        "### Certificate assumptions

",
    );
    let list = &r.certificate_assumptions;
    if list.is_empty() {
        out.push_str(if r.faults.outside_certified {
            "**Outside the certificate**: some effective delay exceeded MAD (a run of an older \
             build, whose summary lists no more).\n\n"
        } else {
            "None broken: every delay within MAD, a transmission at every sampling instant, \
             every robot in the loop under its control law.\n\n"
        });
        return;
    }
    out.push_str(
        "**Outside the certificate**: the run broke these assumptions of Theorems 1–2, so \
         their verdict does not cover it.\n\n\
         | assumption broken | count | total time (s) | what |\n|---|---|---|---|\n",
    );
    for b in list {
        let _ = writeln!(
            out,
            "| `{}` | {} | {} | {} |",
            b.kind,
            int(b.count),
            b.total_time.map_or("–".to_string(), number),
            text(&b.text)
        );
    }
    out.push('\n');
}

/// Per-slave rows: the error over the last second, the grants and the final speed.
fn slave_table(out: &mut String, r: &RunSummary) {
    let errors = &r.summary.max_error_last_second;
    let grants = &r.grants.per_slave;
    let speeds = &r.summary.final_velocity_slaves;
    let n = errors.len().max(grants.len()).max(speeds.len());
    if n == 0 {
        return;
    }
    out.push_str(
        "| slave | max error over the last second (rad) | grants | final joint velocity (rad/s) |\n\
         |---|---|---|---|\n",
    );
    for i in 0..n {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} |",
            i + 1,
            or_dash(errors.get(i).copied().map(number)),
            or_dash(grants.get(i).copied().map(int)),
            or_dash(speeds.get(i).map(|v| list(v.iter().copied().map(number)))),
        );
    }
    out.push('\n');
}

/// A column of the Processes table: its heading (with `_` for a space), and its
/// cell for a robot's stats and for the scheduler's (`None`: that process has no
/// such statistic, and shows `–`).
struct Column {
    name: &'static str,
    robot: Option<fn(&RobotStats) -> String>,
    scheduler: Option<fn(&SchedulerStats) -> String>,
}

/// The scalar statistics of [`RobotStats`] and [`SchedulerStats`] (their lists and
/// maps are left out; the latency summaries get a table of their own): the loop's
/// own figures first, then the rest by name. A column is shown when some process
/// with stats has it.
const COLUMNS: [Column; 15] = [
    Column {
        name: "steps",
        robot: Some(|r| int(r.steps)),
        scheduler: None,
    },
    Column {
        name: "overruns",
        robot: Some(|r| int(r.overruns)),
        scheduler: None,
    },
    Column {
        name: "missed_steps",
        robot: Some(|r| int(r.missed_steps)),
        scheduler: None,
    },
    Column {
        name: "max_wake_latency_ns",
        robot: Some(|r| int(r.max_wake_latency_ns)),
        scheduler: None,
    },
    Column {
        name: "deliveries",
        robot: Some(|r| int(r.deliveries)),
        scheduler: None,
    },
    Column {
        name: "stale_deliveries",
        robot: Some(|r| int(r.stale_deliveries)),
        scheduler: None,
    },
    Column {
        name: "samples",
        robot: Some(|r| int(r.samples)),
        scheduler: None,
    },
    Column {
        name: "stopped_early",
        robot: Some(|r| yes_no(r.stopped_early)),
        scheduler: Some(|s| yes_no(s.stopped_early)),
    },
    Column {
        name: "clock",
        robot: Some(|r| text(&r.clock)),
        scheduler: Some(|s| text(&s.clock)),
    },
    Column {
        name: "ended",
        robot: Some(|r| text(&r.ended)),
        scheduler: None,
    },
    Column {
        name: "first_step",
        robot: Some(|r| int(r.first_step)),
        scheduler: None,
    },
    Column {
        name: "grants",
        robot: None,
        scheduler: Some(|s| size(s.grants)),
    },
    Column {
        name: "incarnation",
        robot: Some(|r| int(r.incarnation)),
        scheduler: None,
    },
    Column {
        name: "max_delivery_lateness_ns",
        robot: None,
        scheduler: Some(|s| int(s.max_delivery_lateness_ns)),
    },
    Column {
        name: "missing_samples",
        robot: None,
        scheduler: Some(|s| int(s.missing_samples)),
    },
];

impl Column {
    /// This column's cell for `stats`, if that kind of process has it.
    fn cell(&self, stats: &ProcessStats) -> Option<String> {
        match stats {
            ProcessStats::Robot(r) => self.robot.map(|f| f(r)),
            ProcessStats::Scheduler(s) => self.scheduler.map(|f| f(s)),
        }
    }
}

/// The `processes` of a merged testbed run: one row per process, one column per
/// scalar statistic any of them has (overruns, missed steps, …), then the latency
/// summaries recorded there, as they are.
fn process_tables(out: &mut String, processes: &Processes) {
    // Master, slaves by number, scheduler, then restarts by name.
    let mut procs: Vec<(&str, Option<&ProcessStats>)> = processes
        .0
        .iter()
        .map(|(stem, stats)| (stem.as_str(), stats.as_ref()))
        .collect();
    procs.sort_by_key(|(stem, _)| (role_key(stem), *stem));
    let columns: Vec<&Column> = COLUMNS
        .iter()
        .filter(|c| {
            procs
                .iter()
                .any(|(_, p)| p.and_then(|p| c.cell(p)).is_some())
        })
        .collect();
    let names: Vec<&str> = columns.iter().map(|c| c.name).collect();
    out.push_str("### Processes\n\n");
    let _ = writeln!(out, "| process | {} |", names.join(" | ").replace('_', " "));
    let _ = writeln!(out, "|---|{}", "---|".repeat(columns.len()));
    for &(role, stats) in &procs {
        let Some(stats) = stats else {
            let _ = writeln!(
                out,
                "| {role} | no stats file{} |",
                " |".repeat(columns.len().saturating_sub(1))
            );
            continue;
        };
        let cells: Vec<String> = columns.iter().map(|c| or_dash(c.cell(stats))).collect();
        let _ = writeln!(out, "| {role} | {} |", cells.join(" | "));
    }
    out.push('\n');

    // The latency summaries of the jitter harness, by metric name.
    let mut rows = Vec::new();
    for &(role, stats) in &procs {
        let latency = match stats {
            Some(ProcessStats::Robot(r)) => &r.latency,
            Some(ProcessStats::Scheduler(s)) => &s.latency,
            None => continue,
        };
        for (metric, l) in latency {
            let cells: Vec<String> = [
                l.count, l.min, l.p50, l.p90, l.p99, l.p99_9, l.p99_99, l.max,
            ]
            .into_iter()
            .map(int)
            .collect();
            rows.push(format!(
                "| {role} | latency.{metric} | {} |",
                cells.join(" | ")
            ));
        }
    }
    if !rows.is_empty() {
        out.push_str(
            "Latency summaries in `summary.json`, exact over every recorded value, in ns \
             (the jitter harness records nanoseconds):\n\n\
             | process | metric | count | min | p50 | p90 | p99 | p99.9 | p99.99 | max |\n\
             |---|---|---|---|---|---|---|---|---|---|\n",
        );
        for r in rows {
            out.push_str(&r);
            out.push('\n');
        }
        out.push('\n');
    }
}

/// Percentiles read back from the `.hgrm` files, in µs, with the baseline last.
fn latency_table(out: &mut String, l: &Latencies) {
    if l.processes.is_empty() && l.baseline.is_none() {
        return;
    }
    out.push_str(
        "Percentiles read back from the `.hgrm` files the curves are drawn from. A file \
         has rows at HdrHistogram's percentile ticks, not at 99 % exactly, so each value \
         is the first row at or above the percentile: at most one row above the exact \
         value.\n\n",
    );
    out.push_str(
        "| process | metric | count | p50 (µs) | p90 (µs) | p99 (µs) | p99.9 (µs) | p99.99 (µs) | max (µs) |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    for h in l.processes.iter().chain(&l.baseline) {
        let v = |p: f64| h.value_at(p).map_or("–".into(), num);
        let metric = if h.metric.is_empty() {
            "wake-up latency (baseline)".to_string()
        } else {
            metric_title(&h.metric)
        };
        let _ = writeln!(
            out,
            "| {} | {metric} | {} | {} | {} | {} | {} | {} | {} |",
            h.role,
            h.count(),
            v(0.5),
            v(0.9),
            v(0.99),
            v(0.999),
            v(0.9999),
            h.max().map_or("–".into(), num)
        );
    }
    out.push('\n');
    out.push_str(
        "What each metric is: **wake** the loop's wake-up minus its deadline (what \
         cyclictest measures, the baseline beside it); **period** wake to wake; **exec** \
         the cycle's work; **lateness** the scheduler's send of s_k's deliveries minus \
         s_k; **transport** a sample's publish to the scheduler's take, which takes at \
         once: the transport itself; **pickup** a delivery's send to the step of the \
         robot that takes it up: mostly the wait until the robot's next 1 ms step (about \
         half a step on average, spread evenly over one), not the transport. The curves \
         put percentiles on a log scale of 1/(1 − p) and latency on a log axis, so the \
         body (tens of µs) and the tail (ms) both read.\n\n",
    );
}

/// Embeds a figure: the SVG inline, the PNG linked.
pub fn embed(out: &mut String, f: &Figure) {
    let _ = writeln!(
        out,
        "![{title}]({stem}.svg)\n\n[PNG]({stem}.png) · [SVG]({stem}.svg)\n",
        title = f.title.replace(['[', ']'], ""),
        stem = f.stem
    );
}

/// One run's section: tables, then its figures.
pub fn run_section(
    out: &mut String,
    heading: &str,
    run: &Run,
    figures: &[Figure],
    latency: &[Figure],
) {
    let _ = writeln!(out, "## {heading}: {}\n", run.label());
    let _ = writeln!(out, "Run directory: `{}`\n", run.dir.display());
    if run.certification.is_some_and(Certification::warns) {
        let _ = writeln!(
            out,
            "> **Warning:** this configuration is not certified by the paper's theorems \
             ({}); its stability is not guaranteed.\n",
            run.certification.map_or("unknown", Certification::name)
        );
    }
    if let Some(file) = &run.summary {
        summary_table(out, file);
        provenance_table(out, file.run.provenance.as_ref(), run.certification);
        assumptions_table(out, &file.run);
        faults_table(out, &file.run.faults);
        slave_table(out, &file.run);
        if let Some(p) = &file.processes {
            process_tables(out, p);
        }
    }
    if let Some(t) = &run.trace {
        let _ = writeln!(
            out,
            "`trace.csv`: {} rows, {} slaves with {} joints each; long traces are plotted \
             through their minimum and maximum per pixel column, so no extreme is lost.\n",
            t.rows, t.slaves, t.dof
        );
    }
    if !run.absent.is_empty() {
        let _ = writeln!(
            out,
            "Not in the run directory: {} (their tables and figures are left out).\n",
            run.absent
                .iter()
                .map(|f| format!("`{f}`"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    if !figures.is_empty() {
        out.push_str("### Figures\n\n");
        for f in figures {
            embed(out, f);
        }
    }
    out.push_str("### Latency\n\n");
    let l = &run.latencies;
    if l.processes.is_empty() && l.baseline.is_none() {
        out.push_str(
            "No latency histograms (`<role>.<metric>.hgrm`, `cyclictest.hgrm`) in this run \
             directory: `teleop sim` records none; the process testbed writes them.\n\n",
        );
    } else {
        latency_table(out, l);
        if l.baseline.is_none() {
            out.push_str("No `cyclictest.hgrm` in this run: the curves have no OS baseline.\n\n");
        }
        for f in latency {
            embed(out, f);
        }
    }
    for (file, why) in &l.skipped {
        let _ = writeln!(out, "Skipped `{file}`: {why}.\n");
    }
}

/// The comparison section: the key metrics of both runs side by side, then the plot.
pub fn compare_section(
    out: &mut String,
    a: &Run,
    b: &Run,
    labels: (&str, &str),
    figure: Option<&Figure>,
) {
    let _ = writeln!(out, "## Comparison: {} against {}\n", labels.0, labels.1);
    let _ = writeln!(
        out,
        "| metric | {} | {} |\n|---|---|---|",
        labels.0, labels.1
    );
    let row = |out: &mut String, name: &str, f: &dyn Fn(&Run) -> String| {
        let _ = writeln!(out, "| {name} | {} | {} |", f(a), f(b));
    };
    let dash = || "–".to_string();
    row(out, "scenario", &|r| {
        r.run_summary().map_or_else(dash, |s| text(&s.scenario))
    });
    row(out, "protocol", &|r| {
        r.run_summary().map_or_else(dash, |s| text(&s.protocol))
    });
    row(out, "N, h (s), MAD (s)", &|r| match r.run_summary() {
        Some(s) => format!(
            "{}, {}, {}",
            size(s.slaves),
            number(s.sampling),
            number(s.mad)
        ),
        None => "–, –, –".to_string(),
    });
    row(out, "cost (rad²·s)", &|r| {
        r.run_summary()
            .map_or_else(dash, |s| number(s.summary.cost))
    });
    row(out, "settling time", &|r| settling(r.run_summary()));
    row(
        out,
        "max error over the last second, worst slave (rad)",
        &|r| max_error(r.run_summary()).map_or_else(dash, num),
    );
    let n = [a, b]
        .iter()
        .filter_map(|r| r.run_summary())
        .map(|s| s.summary.max_error_last_second.len())
        .max()
        .unwrap_or(0);
    for i in 0..n {
        row(
            out,
            &format!("max error over the last second, slave {} (rad)", i + 1),
            &|r| {
                let s = r.run_summary();
                or_dash(
                    s.and_then(|s| s.summary.max_error_last_second.get(i).copied())
                        .map(number),
                )
            },
        );
    }
    row(out, "grants per slave", &|r| {
        r.run_summary()
            .map_or_else(dash, |s| list(s.grants.per_slave.iter().copied().map(int)))
    });
    row(out, "diverged", &|r| {
        r.run_summary()
            .map_or_else(dash, |s| yes_no(s.summary.diverged))
    });
    out.push('\n');
    if a.summary.is_none() || b.summary.is_none() {
        out.push_str("A run without `summary.json` shows – in the table.\n\n");
    }
    match figure {
        Some(f) => embed(out, f),
        None => out.push_str("No error plot: both runs need a `trace.csv`.\n\n"),
    }
}

/// The cost of real time of a real-time run: its cost beside its replays with each
/// departure from the model removed, then the figure.
pub fn cost_section(
    out: &mut String,
    c: &crate::replay_cmd::CostOfRealTime,
    figure: Option<&Figure>,
) {
    out.push_str(
        "### The cost of real time

",
    );
    let _ = writeln!(
        out,
        "`teleop replay` drives the model through the run's recorded decisions ({}), then \
         again with one departure from the model removed at a time, and with all of them \
         (ideal timing: what `teleop sim` does). Δ is the cost the departure caused: the \
         recorded cost minus the replay's (they interact, so the rows need not add up to \
         the last).\n",
        if c.explained {
            "which reproduce it bit for bit"
        } else {
            "which do **not** reproduce it bit for bit: read the rows with care"
        }
    );
    out.push_str("| replay | cost (rad²·s) | Δ cost | settling time (s) |\n|---|---|---|---|\n");
    let settle = |t: Option<f64>| t.map_or("not settled".to_string(), |t| format!("{t:.3}"));
    let (cost, settling) = c.recorded;
    let _ = writeln!(out, "| recorded | {cost:.6} | 0 | {} |", settle(settling));
    for (what, cf, st) in &c.removed {
        let _ = writeln!(
            out,
            "| without {what} | {cf:.6} | {:+.6} | {} |",
            cost - cf,
            settle(*st)
        );
    }
    out.push_str("\nThe same timing with one thing changed (`teleop replay RUN_DIR --protocol …`, `--mad …`):\n\n");
    out.push_str("| counterfactual | cost (rad²·s) | against recorded | settling time (s) |\n|---|---|---|---|\n");
    for (what, cf, st) in &c.counterfactuals {
        let _ = writeln!(
            out,
            "| {what} | {cf:.6} | {:+.6} | {} |",
            cf - cost,
            settle(*st)
        );
    }
    out.push('\n');
    if let Some(f) = figure {
        embed(out, f);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_files::hdr::LatencySummary;

    #[test]
    fn numbers_print_compactly() {
        assert_eq!(num(3.0), "3");
        assert_eq!(num(0.1), "0.1");
        assert_eq!(num(0.09997441600000001), "0.09997");
        assert_eq!(num(1.0104140429132467), "1.010");
        assert_eq!(num(123.456), "123.5");
        assert_eq!(num(2.5e-5), "2.500e-5");
    }

    /// One column per statistic some process with stats has, robots' first; a
    /// missing stats file is a row of its own; processes in role order; the latency
    /// summaries below, by metric.
    #[test]
    fn process_table_shows_what_the_processes_have() {
        let robot = |steps| {
            Some(ProcessStats::Robot(RobotStats {
                steps,
                clock: "lockstep".into(),
                ended: "finished".into(),
                stopped_early: true,
                latency: [(
                    "wake".to_string(),
                    LatencySummary {
                        count: 2,
                        max: 2_000_000_000,
                        ..LatencySummary::default()
                    },
                )]
                .into(),
                ..RobotStats::default()
            }))
        };
        let only_robots = Processes(vec![("slave1".into(), None), ("master".into(), robot(5))]);
        let mut out = String::new();
        process_tables(&mut out, &only_robots);
        let lines: Vec<&str> = out.lines().collect();
        assert_eq!(
            lines[2],
            "| process | steps | overruns | missed steps | max wake latency ns | deliveries \
             | stale deliveries | samples | stopped early | clock | ended | first step | incarnation |"
        );
        assert_eq!(
            lines[4],
            "| master | 5 | 0 | 0 | 0 | 0 | 0 | 0 | yes | lockstep | finished | 0 | 0 |"
        );
        assert_eq!(
            lines[5],
            format!("| slave1 | no stats file{} |", " |".repeat(11))
        );
        assert!(
            out.contains("| master | latency.wake | 2 | 0 | 0 | 0 | 0 | 0 | 0 | 2.000e9 |"),
            "{out}"
        );

        let scheduler = SchedulerStats {
            grants: 7,
            clock: "realtime".into(),
            ..SchedulerStats::default()
        };
        let all = Processes(vec![
            ("slave2.r1".into(), robot(3)),
            ("scheduler".into(), Some(ProcessStats::Scheduler(scheduler))),
            ("master".into(), robot(5)),
        ]);
        let mut out = String::new();
        process_tables(&mut out, &all);
        let rows: Vec<&str> = out.lines().filter(|l| l.starts_with("| ")).collect();
        assert!(
            rows[0].ends_with("| incarnation | max delivery lateness ns | missing samples |"),
            "{}",
            rows[0]
        );
        assert!(rows[0].contains("| first step | grants |"), "{}", rows[0]);
        assert!(
            rows[1].starts_with("| master | 5 |") && rows[1].ends_with("| – | 0 | – | – |"),
            "{}",
            rows[1]
        );
        assert_eq!(
            rows[2],
            "| scheduler | – | – | – | – | – | – | – | no | realtime | – | – | 7 | – | 0 | 0 |"
        );
        assert!(rows[3].starts_with("| slave2.r1 | 3 |"), "{}", rows[3]);
    }

    #[test]
    fn cells_escape_pipes_and_show_missing_values() {
        assert_eq!(or_dash(None), "–");
        assert_eq!(number(f64::NAN), "–", "null in summary.json reads as NaN");
        assert_eq!(text("a|b"), "a\\|b");
        assert_eq!(list([int(1u64), int(2u64)]), "1, 2");
    }
}
