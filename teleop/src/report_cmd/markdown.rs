//! `report.md`: the tables of `summary.json` and the latency histograms, with the
//! figures embedded by relative links, so that the report and its pictures can be
//! moved or committed together.

use super::data::{Latencies, Run, role_key};
use super::figure::Figure;
use super::figures::metric_title;
use serde_json::Value;
use std::fmt::Write;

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

/// A JSON value as a table cell; `|` is escaped so that it cannot split the cell.
fn cell(v: Option<&Value>) -> String {
    let s = match v {
        None | Some(Value::Null) => "–".to_string(),
        Some(Value::Number(n)) => n.as_f64().map_or_else(|| n.to_string(), num),
        Some(Value::Bool(b)) => if *b { "yes" } else { "no" }.to_string(),
        Some(Value::String(s)) => s.clone(),
        Some(Value::Array(a)) => a
            .iter()
            .map(|x| cell(Some(x)))
            .collect::<Vec<_>>()
            .join(", "),
        Some(Value::Object(_)) => "{…}".to_string(),
    };
    s.replace('|', "\\|")
}

fn get<'a>(run: &'a Run, path: &[&str]) -> Option<&'a Value> {
    let mut v = run.summary.as_ref()?;
    for k in path {
        v = v.get(k)?;
    }
    Some(v)
}

fn settling(run: &Run) -> String {
    match get(run, &["settling_time"]) {
        Some(Value::Number(n)) => format!("{} s", n.as_f64().map_or_else(|| n.to_string(), num)),
        Some(Value::Null) => {
            let th = get(run, &["settling_threshold"]).map_or("?".to_string(), |v| cell(Some(v)));
            format!("not settled (threshold {th} rad)")
        }
        _ => "–".to_string(),
    }
}

fn max_error(run: &Run) -> Option<f64> {
    get(run, &["max_error_last_second"])?
        .as_array()?
        .iter()
        .filter_map(Value::as_f64)
        .reduce(f64::max)
}

/// The run's key figures, one per row.
fn summary_table(out: &mut String, run: &Run) {
    out.push_str("| quantity | value |\n|---|---|\n");
    let rows: [(&str, String); 14] = [
        ("scenario", cell(get(run, &["scenario"]))),
        ("protocol", cell(get(run, &["protocol"]))),
        ("N (slaves)", cell(get(run, &["slaves"]))),
        ("n (joints per robot)", cell(get(run, &["dof"]))),
        ("h, sampling interval (s)", cell(get(run, &["sampling"]))),
        ("MAD, maximum allowable delay (s)", cell(get(run, &["mad"]))),
        ("dt, integration step (s)", cell(get(run, &["dt"]))),
        ("duration (s)", cell(get(run, &["duration"]))),
        ("cost ∫ Σ_i ‖e_i‖² dt (rad²·s)", cell(get(run, &["cost"]))),
        ("settling time", settling(run)),
        (
            "max error over the last second, worst slave (rad)",
            max_error(run).map_or("–".into(), num),
        ),
        (
            "force residual ‖f_m + mean_i f_si‖ at the end (N·m)",
            cell(get(run, &["force_residual"])),
        ),
        (
            "diverged",
            match get(run, &["diverged_at"]).and_then(Value::as_f64) {
                Some(t) => format!("yes, at t = {} s", num(t)),
                None => cell(get(run, &["diverged"])),
            },
        ),
        (
            "grants: count, held back, max effective delay (s)",
            format!(
                "{}, {}, {}",
                cell(get(run, &["grants", "count"])),
                cell(get(run, &["grants", "held_back"])),
                cell(get(run, &["grants", "max_effective_delay"]))
            ),
        ),
    ];
    for (k, v) in rows {
        let _ = writeln!(out, "| {k} | {v} |");
    }
    if let Some(Value::Bool(c)) = get(run, &["complete"]) {
        let _ = writeln!(
            out,
            "| merged run complete | {} |",
            if *c {
                "yes".to_string()
            } else {
                format!("no: {}", cell(get(run, &["incomplete"])))
            }
        );
    }
    out.push('\n');
}

/// What faults the run had, if any: injected ones, lost links and safe holds.
fn faults_table(out: &mut String, run: &Run) {
    let Some(f) = get(run, &["faults"]) else {
        return;
    };
    let count = |k: &str| f.get(k).and_then(Value::as_u64).unwrap_or(0);
    let list = |k: &str| {
        f.get(k)
            .and_then(Value::as_array)
            .cloned()
            .unwrap_or_default()
    };
    let (outages, holds) = (list("outages"), list("safe_holds"));
    let outside = f.get("outside_certified").and_then(Value::as_bool) == Some(true);
    if count("lost_packets") == 0
        && count("delay_spikes") == 0
        && outages.is_empty()
        && holds.is_empty()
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
        count("lost_packets"),
        count("delay_spikes")
    );
    if outside {
        out.push_str(
            "| **outside the certified assumptions** | some effective delay exceeded MAD |
",
        );
    }
    let span = |from: Option<&Value>, to: Option<&Value>| {
        let end = match to {
            None | Some(Value::Null) => "the end".to_string(),
            t => format!("{} s", cell(t)),
        };
        format!("{} s to {end}", cell(from))
    };
    for o in &outages {
        let _ = writeln!(
            out,
            "| {} lost (instants {} to {}) | {} |",
            cell(o.get("robot")),
            cell(o.get("from_k")),
            cell(o.get("to_k")),
            span(o.get("from"), o.get("to"))
        );
    }
    for h in &holds {
        for sp in h
            .get("spans")
            .and_then(Value::as_array)
            .into_iter()
            .flatten()
        {
            let _ = writeln!(
                out,
                "| {} in safe hold | {} |",
                cell(h.get("robot")),
                span(sp.get("from"), sp.get("to"))
            );
        }
    }
    out.push('\n');
}

/// Per-slave rows: the error over the last second, the grants and the final speed.
fn slave_table(out: &mut String, run: &Run) {
    let errors = get(run, &["max_error_last_second"]).and_then(Value::as_array);
    let grants = get(run, &["grants", "per_slave"]).and_then(Value::as_array);
    let speeds = get(run, &["final_velocity_slaves"]).and_then(Value::as_array);
    let n = [errors, grants, speeds]
        .iter()
        .map(|a| a.map_or(0, Vec::len))
        .max()
        .unwrap_or(0);
    if n == 0 {
        return;
    }
    out.push_str(
        "| slave | max error over the last second (rad) | grants | final joint velocity (rad/s) |\n\
         |---|---|---|---|\n",
    );
    for i in 0..n {
        let at = |a: Option<&Vec<Value>>| cell(a.and_then(|a| a.get(i)));
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} |",
            i + 1,
            at(errors),
            at(grants),
            at(speeds)
        );
    }
    out.push('\n');
}

/// Keys of a process's stats shown first, in this order; the rest follow sorted.
const PROCESS_KEYS: [&str; 8] = [
    "steps",
    "overruns",
    "missed_steps",
    "max_wake_latency_ns",
    "deliveries",
    "stale_deliveries",
    "samples",
    "stopped_early",
];

/// The `processes` of a merged testbed run: one row per process, one column per
/// scalar statistic any of them has (overruns, missed steps, …), then the latency
/// summaries recorded there, as they are.
fn process_tables(out: &mut String, run: &Run) {
    let Some(Value::Object(map)) = get(run, &["processes"]) else {
        return;
    };
    // serde_json's map is sorted by name (slave10 before slave2): restore role order.
    let mut procs: Vec<(&String, &Value)> = map.iter().collect();
    procs.sort_by_key(|(role, _)| role_key(role));
    let mut keys: Vec<String> = PROCESS_KEYS
        .iter()
        .filter(|k| {
            procs
                .iter()
                .any(|(_, p)| p.get(**k).is_some_and(|v| !v.is_object()))
        })
        .map(|k| k.to_string())
        .collect();
    let mut rest: Vec<String> = procs
        .iter()
        .filter_map(|(_, p)| p.as_object())
        .flat_map(|o| o.iter())
        .filter(|(k, v)| !v.is_object() && !v.is_array() && k.as_str() != "role")
        .map(|(k, _)| k.clone())
        .filter(|k| !keys.contains(k))
        .collect();
    rest.sort();
    rest.dedup();
    keys.extend(rest);
    out.push_str("### Processes\n\n");
    let _ = writeln!(out, "| process | {} |", keys.join(" | ").replace('_', " "));
    let _ = writeln!(out, "|---|{}", "---|".repeat(keys.len()));
    for &(role, stats) in &procs {
        if stats.is_null() {
            let _ = writeln!(
                out,
                "| {role} | no stats file{} |",
                " |".repeat(keys.len().saturating_sub(1))
            );
            continue;
        }
        let cells: Vec<String> = keys.iter().map(|k| cell(stats.get(k))).collect();
        let _ = writeln!(out, "| {role} | {} |", cells.join(" | "));
    }
    out.push('\n');

    // Nested objects with percentiles: the latency summaries of the jitter harness.
    let pct = [
        "count", "min", "p50", "p90", "p99", "p99_9", "p99_99", "max",
    ];
    let mut rows = Vec::new();
    for &(role, stats) in &procs {
        let Some(o) = stats.as_object() else { continue };
        for (metric, v) in o {
            if v.get("p50").is_some() {
                let cells: Vec<String> = pct.iter().map(|k| cell(v.get(*k))).collect();
                rows.push(format!("| {role} | {metric} | {} |", cells.join(" | ")));
            }
            // One level deeper (e.g. `"latency": {"wake": {…}}`).
            if let Some(inner) = v.as_object() {
                for (m, w) in inner {
                    if w.get("p50").is_some() {
                        let cells: Vec<String> = pct.iter().map(|k| cell(w.get(*k))).collect();
                        rows.push(format!("| {role} | {metric}.{m} | {} |", cells.join(" | ")));
                    }
                }
            }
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
}

/// Embeds a figure: the SVG inline, the PNG linked.
fn embed(out: &mut String, f: &Figure) {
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
    if run.summary.is_some() {
        summary_table(out, run);
        faults_table(out, run);
        slave_table(out, run);
        process_tables(out, run);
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
    row(out, "scenario", &|r| cell(get(r, &["scenario"])));
    row(out, "protocol", &|r| cell(get(r, &["protocol"])));
    row(out, "N, h (s), MAD (s)", &|r| {
        format!(
            "{}, {}, {}",
            cell(get(r, &["slaves"])),
            cell(get(r, &["sampling"])),
            cell(get(r, &["mad"]))
        )
    });
    row(out, "cost (rad²·s)", &|r| cell(get(r, &["cost"])));
    row(out, "settling time", &settling);
    row(
        out,
        "max error over the last second, worst slave (rad)",
        &|r| max_error(r).map_or("–".into(), num),
    );
    let n = [a, b]
        .iter()
        .filter_map(|r| {
            get(r, &["max_error_last_second"])
                .and_then(Value::as_array)
                .map(Vec::len)
        })
        .max()
        .unwrap_or(0);
    for i in 0..n {
        row(
            out,
            &format!("max error over the last second, slave {} (rad)", i + 1),
            &|r| cell(get(r, &["max_error_last_second"]).and_then(|v| v.get(i))),
        );
    }
    row(out, "grants per slave", &|r| {
        cell(get(r, &["grants", "per_slave"]))
    });
    row(out, "diverged", &|r| cell(get(r, &["diverged"])));
    out.push('\n');
    if a.summary.is_none() || b.summary.is_none() {
        out.push_str("A run without `summary.json` shows – in the table.\n\n");
    }
    match figure {
        Some(f) => embed(out, f),
        None => out.push_str("No error plot: both runs need a `trace.csv`.\n\n"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_print_compactly() {
        assert_eq!(num(3.0), "3");
        assert_eq!(num(0.1), "0.1");
        assert_eq!(num(0.09997441600000001), "0.09997");
        assert_eq!(num(1.0104140429132467), "1.010");
        assert_eq!(num(123.456), "123.5");
        assert_eq!(num(2.5e-5), "2.500e-5");
    }

    #[test]
    fn cells_escape_pipes_and_show_missing_values() {
        assert_eq!(cell(None), "–");
        assert_eq!(cell(Some(&Value::String("a|b".into()))), "a\\|b");
        assert_eq!(cell(Some(&serde_json::json!([1, 2]))), "1, 2");
    }
}
