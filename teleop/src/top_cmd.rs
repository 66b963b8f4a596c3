//! `teleop top --prefix P [--once] [--json]`: the live view of a running real-time
//! testbed, read from the telemetry the scheduler publishes once a second
//! (`teleop/<prefix>/telemetry`, [`teleop_runtime::telemetry`]): a header line
//! (time, k, grants, delivery lateness) and one row per robot (wake-up p50/p99/max
//! over its last second, overruns, lost or held), redrawn in place (ANSI clear and
//! home) as each second arrives.
//!
//! A reader never disturbs the run: it opens the existing service (never creates
//! it), the scheduler's publisher overwrites what it has not taken, and one that is
//! killed leaves a dead node the run's own clean-up removes.
//!
//! Exit codes: 0 when the run ends (its scheduler is gone) or on Ctrl-C, and with
//! `--once` once a table is printed; 1 if the run ends before its first second or
//! the telemetry cannot be read; 2 for a bad `--prefix` or when no run with that
//! prefix publishes telemetry within `--wait` seconds (the message names those
//! that do).

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};
use teleop_cli::CliError;
use teleop_runtime::telemetry::{second_of, us};
use teleop_runtime::transport::{
    ServiceNames, TelemetryReader, live_node, node_name, telemetry_prefixes,
};
use teleop_runtime::wire::{ROW_HELD, ROW_LOST, ROW_REPORTED, TelemetryMsg, TelemetryRow};

/// Arguments of `teleop top`.
#[derive(Debug, clap::Args)]
pub struct TopArgs {
    /// The run's `--prefix`.
    #[arg(long)]
    prefix: String,
    /// Print one table (the latest second) and exit.
    #[arg(long)]
    once: bool,
    /// JSON instead of a table: one object per second, one per line (ns, integers).
    #[arg(long)]
    json: bool,
    /// Seconds to wait for the run's telemetry to appear, in (0, 600].
    #[arg(long, default_value = "3", allow_hyphen_values = true)]
    wait: String,
}

/// How often the reader looks for a new second.
const POLL: Duration = Duration::from_millis(100);
/// How often it checks that the run's scheduler still lives.
const ALIVE_EVERY: Duration = Duration::from_millis(500);
/// `--once`: how long after opening the service a second may take to come (the
/// first is published 1.3 s after the Start, every later one is there at once).
const FIRST_WITHIN: Duration = Duration::from_secs(5);

/// Runs `teleop top`.
pub fn run(a: TopArgs) -> Result<(), CliError> {
    ServiceNames::new(&a.prefix).map_err(|e| CliError::BadInput(e.to_string()))?;
    let wait = a
        .wait
        .parse::<f64>()
        .ok()
        .filter(|w| w.is_finite() && *w > 0.0 && *w <= 600.0)
        .ok_or_else(|| {
            CliError::BadInput(format!(
                "--wait '{}': a number of seconds in (0, 600] is allowed",
                a.wait
            ))
        })?;
    teleop_runtime::init();
    let stop = teleop_runtime::robot::stop_flag();
    let failed =
        |e: teleop_runtime::transport::TransportError| CliError::Failed(format!("teleop top: {e}"));
    let deadline = Instant::now() + Duration::from_secs_f64(wait);
    let reader = loop {
        if stop.load(Ordering::SeqCst) {
            return Ok(());
        }
        if let Some(r) = TelemetryReader::open(&a.prefix, "top").map_err(failed)? {
            break r;
        }
        if Instant::now() >= deadline {
            return Err(CliError::BadInput(no_run(&a.prefix, wait)));
        }
        std::thread::sleep(POLL);
    };
    let scheduler = node_name(&a.prefix, "scheduler");
    let opened = Instant::now();
    let mut next_alive = Instant::now();
    let mut shown = false;
    loop {
        if stop.load(Ordering::SeqCst) {
            return Ok(());
        }
        if let Some(m) = reader.latest().map_err(failed)? {
            let text = match a.json {
                true => format!("{}\n", json(&a.prefix, &m)),
                false => table(&a.prefix, &m),
            };
            match (a.once, a.json) {
                (false, false) => teleop_cli::out!("\x1b[H\x1b[2J{text}"),
                _ => teleop_cli::out!("{text}"),
            }
            shown = true;
            if a.once {
                return Ok(());
            }
        }
        if Instant::now() >= next_alive {
            next_alive = Instant::now() + ALIVE_EVERY;
            if live_node(&scheduler, None).is_none() {
                // Our port goes with the reader: the service with the run.
                drop(reader);
                if !shown {
                    return Err(CliError::Failed(format!(
                        "teleop top: the run on --prefix `{}` ended before its first second",
                        a.prefix
                    )));
                }
                if !a.json {
                    teleop_cli::say!("teleop top: the run on --prefix `{}` ended", a.prefix);
                }
                return Ok(());
            }
        }
        if a.once && opened.elapsed() >= FIRST_WITHIN {
            return Err(CliError::Failed(format!(
                "teleop top: no telemetry from the run on --prefix `{}` within {} s",
                a.prefix,
                FIRST_WITHIN.as_secs()
            )));
        }
        std::thread::sleep(POLL);
    }
}

/// Why there is nothing to show, naming the runs there are.
fn no_run(prefix: &str, wait: f64) -> String {
    let others = telemetry_prefixes();
    let there = match others.is_empty() {
        true => {
            "no run on this machine publishes telemetry (a lockstep run publishes none)".to_string()
        }
        false => format!("runs publishing telemetry: --prefix {}", others.join(", ")),
    };
    format!(
        "--prefix `{prefix}`: no run with that prefix publishes telemetry (waited {wait} s); {there}"
    )
}

/// ns as µs with one decimal, `-` for none.
fn us1(ns: i64) -> String {
    match ns {
        n if n < 0 => "-".into(),
        n => format!("{}.{}", n / 1000, (n % 1000) / 100),
    }
}

/// A row's state in words.
fn state(r: &TelemetryRow) -> &'static str {
    match (r.state & ROW_LOST != 0, r.state & ROW_HELD != 0) {
        (true, true) => "lost, held",
        (true, false) => "lost",
        (false, true) => "held",
        _ if r.state & ROW_REPORTED == 0 => "no report yet",
        _ => "ok",
    }
}

/// The table `teleop top` draws.
pub fn table(prefix: &str, m: &TelemetryMsg) -> String {
    let mut s = format!(
        "teleop top: --prefix {prefix}, {} of {} s, k = {}, {} grants\n",
        second_of(m.elapsed_ns),
        second_of(m.duration_ns),
        m.k,
        m.grants
    );
    s += &format!(
        "lateness µs over the last second: {} deliveries, mean {}, max {}; run max {}\n\n",
        m.deliveries,
        us(m.lateness_mean_ns),
        us(m.lateness_max_ns),
        us(m.lateness_run_max_ns)
    );
    s += &format!(
        "{:<8} {:>8} {:>6} {:>12} {:>12} {:>12} {:>9}  {}\n",
        "robot", "pid", "second", "wake p50 µs", "wake p99 µs", "wake max µs", "overruns", "state"
    );
    for (id, r) in m.robot_rows() {
        let reported = r.state & ROW_REPORTED != 0;
        let (pid, second) = match reported {
            false => ("-".to_string(), "-".to_string()),
            true => (r.pid.to_string(), r.interval.to_string()),
        };
        s += &format!(
            "{:<8} {:>8} {:>6} {:>12} {:>12} {:>12} {:>9}  {}\n",
            id.name(),
            pid,
            second,
            us1(r.wake_p50_ns),
            us1(r.wake_p99_ns),
            us1(r.wake_max_ns),
            r.overruns,
            state(r)
        );
    }
    s
}

/// One second as a JSON object (times in ns; a robot's figures null before its
/// first report).
pub fn json(prefix: &str, m: &TelemetryMsg) -> serde_json::Value {
    let ns = |v: i64| match v {
        v if v < 0 => serde_json::Value::Null,
        v => v.into(),
    };
    let robots: Vec<serde_json::Value> = m
        .robot_rows()
        .map(|(id, r)| {
            serde_json::json!({
                "robot": id.name(),
                "pid": r.pid,
                "reported": r.state & ROW_REPORTED != 0,
                "wake_second": match r.state & ROW_REPORTED {
                    0 => serde_json::Value::Null,
                    _ => r.interval.into(),
                },
                "wake_p50_ns": ns(r.wake_p50_ns),
                "wake_p99_ns": ns(r.wake_p99_ns),
                "wake_max_ns": ns(r.wake_max_ns),
                "overruns": r.overruns,
                "lost": r.state & ROW_LOST != 0,
                "held": r.state & ROW_HELD != 0,
            })
        })
        .collect();
    serde_json::json!({
        "prefix": prefix,
        "seq": m.seq,
        "elapsed_ns": m.elapsed_ns,
        "duration_ns": m.duration_ns,
        "k": m.k,
        "grants": m.grants,
        "deliveries": m.deliveries,
        "lateness_mean_ns": m.lateness_mean_ns,
        "lateness_max_ns": m.lateness_max_ns,
        "lateness_run_max_ns": m.lateness_run_max_ns,
        "robots": robots,
    })
}
