//! `teleop doctor`: what this machine offers a real-time loop, item by item, each
//! with its verdict for a 1 kHz loop (`ok`, `warn` and why, `unknown`) — the
//! preemption model, HZ, timers, clocksource, idle states, frequency scaling, CPUs
//! online and isolated, RT throttling, whether SCHED_FIFO, mlockall and
//! `/dev/cpu_dma_latency` are permitted, the timer slack, virtualisation.
//!
//! `--json` prints the [`MachineReport`] the scheduler records as `machine` in
//! every run's `scheduler.stats.json`; `--markdown` a table for the header of
//! BENCHMARKS.md.
//!
//! Exit codes: 0 whatever the machine offers (what cannot be read is `unknown`);
//! 2 for bad flags.

use teleop_cli::CliError;
use teleop_files::machine::{MachineReport, Verdict};

/// Arguments of `teleop doctor`.
#[derive(Debug, clap::Args)]
pub struct DoctorArgs {
    /// Print the report as JSON (the `machine` of `scheduler.stats.json`).
    #[arg(long, conflicts_with = "markdown")]
    json: bool,
    /// Print a Markdown table, for the header of BENCHMARKS.md.
    #[arg(long)]
    markdown: bool,
}

/// Runs `teleop doctor`.
pub fn run(a: DoctorArgs) -> Result<(), CliError> {
    let m = teleop_runtime::doctor::probe();
    if a.json {
        let text = serde_json::to_string_pretty(&m)
            .map_err(|e| CliError::Failed(format!("cannot write the report as JSON: {e}")))?;
        teleop_cli::outln!("{text}");
    } else if a.markdown {
        teleop_cli::out!("{}", markdown(&m));
    } else {
        teleop_cli::out!("{}", table(&m));
    }
    Ok(())
}

/// `ok`, `warn: why`, `unknown: why`.
fn verdict(v: Verdict, why: &str) -> String {
    match why.is_empty() {
        true => v.name().into(),
        false => format!("{}: {why}", v.name()),
    }
}

/// The report as an aligned table: item, value, verdict.
pub fn table(m: &MachineReport) -> String {
    let w_item = m
        .checks
        .iter()
        .map(|c| c.item.chars().count())
        .max()
        .unwrap_or(0);
    let w_value = m
        .checks
        .iter()
        .map(|c| c.value.chars().count())
        .max()
        .unwrap_or(0);
    let mut s = format!(
        "{:w_item$}  {:w_value$}  for a 1 kHz loop\n",
        "item", "value"
    );
    for c in &m.checks {
        s += &format!(
            "{:w_item$}  {:w_value$}  {}\n",
            c.item,
            c.value,
            verdict(c.verdict, &c.why)
        );
    }
    let warns = m
        .checks
        .iter()
        .filter(|c| c.verdict == Verdict::Warn)
        .count();
    s += &format!(
        "{warns} warning(s); recorded as `machine` in every run's scheduler.stats.json (teleop doctor --json)\n"
    );
    s
}

/// The report as a Markdown table (a `|` in a cell escaped).
pub fn markdown(m: &MachineReport) -> String {
    let cell = |s: &str| s.replace('|', "\\|");
    let mut s = String::from(
        "**Machine** (`teleop doctor --markdown`)\n\n| item | value | for a 1 kHz loop |\n|---|---|---|\n",
    );
    for c in &m.checks {
        s += &format!(
            "| {} | {} | {} |\n",
            cell(&c.item),
            cell(&c.value),
            cell(&verdict(c.verdict, &c.why))
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_files::machine::Check;

    fn report() -> MachineReport {
        MachineReport {
            checks: vec![
                Check {
                    item: "preempt".into(),
                    value: "none (PREEMPT_DYNAMIC)".into(),
                    verdict: Verdict::Warn,
                    why: "no PREEMPT_RT".into(),
                },
                Check {
                    item: "HZ".into(),
                    value: "250|x".into(),
                    verdict: Verdict::Ok,
                    why: String::new(),
                },
            ],
            ..MachineReport::default()
        }
    }

    /// The table's columns line up: every row's verdict starts at the same column.
    #[test]
    fn the_table_is_aligned() {
        let t = table(&report());
        let lines: Vec<&str> = t.lines().collect();
        let at = |l: &str, what: &str| l.find(what).expect(what);
        assert_eq!(at(lines[1], "warn"), at(lines[0], "for a 1 kHz loop"));
        assert_eq!(at(lines[2], "ok"), at(lines[0], "for a 1 kHz loop"));
        assert!(lines[3].starts_with("1 warning(s)"), "{t}");
    }

    /// The Markdown is a table of one row per item, a `|` in a value escaped.
    #[test]
    fn the_markdown_is_a_table() {
        let md = markdown(&report());
        let rows: Vec<&str> = md.lines().filter(|l| l.starts_with('|')).collect();
        assert_eq!(rows.len(), 4, "{md}");
        assert_eq!(rows[3], "| HZ | 250\\|x | ok |");
        assert!(rows[2].contains("warn: no PREEMPT_RT"), "{md}");
    }
}
