//! What `teleop bench transport` prints: the JSON of `--json`, exactly
//! `{"results": [{"transport", "mode", "payload", "one_way_p50_ns",
//! "one_way_p99_ns", "one_way_p999_ns", "round_trips"}, …]}`, or a Markdown table
//! with the iceoryx2/UDP ratio at p50 beside each iceoryx2 row.

use super::link::{Case, Transport};
use serde::Serialize;

/// One case's figures.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Measured {
    /// The case.
    pub(crate) case: Case,
    /// One-way latency (round trip / 2) at p50, p99 and p99.9 (ns).
    pub(crate) p50_ns: u64,
    pub(crate) p99_ns: u64,
    pub(crate) p999_ns: u64,
    /// Round trips recorded (warm-up and lost ones not counted).
    pub(crate) round_trips: u64,
    /// Round trips lost (UDP only: a datagram dropped).
    pub(crate) lost: u64,
}

/// One element of `results` in the JSON.
#[derive(Debug, Serialize)]
struct JsonResult {
    transport: &'static str,
    mode: &'static str,
    payload: usize,
    one_way_p50_ns: u64,
    one_way_p99_ns: u64,
    one_way_p999_ns: u64,
    round_trips: u64,
}

/// The JSON document.
#[derive(Debug, Serialize)]
struct Json {
    results: Vec<JsonResult>,
}

/// The `--json` document.
pub(crate) fn json(results: &[Measured]) -> String {
    let doc = Json {
        results: results
            .iter()
            .map(|m| JsonResult {
                transport: m.case.transport.name(),
                mode: m.case.mode.name(),
                payload: m.case.payload,
                one_way_p50_ns: m.p50_ns,
                one_way_p99_ns: m.p99_ns,
                one_way_p999_ns: m.p999_ns,
                round_trips: m.round_trips,
            })
            .collect(),
    };
    // Plain strings and integers: serialising cannot fail.
    serde_json::to_string_pretty(&doc).unwrap_or_default()
}

/// `1 MiB`, `16 KiB`, `112 B`.
pub(crate) fn size(bytes: usize) -> String {
    match bytes {
        b if b >= 1 << 20 && b % (1 << 20) == 0 => format!("{} MiB", b >> 20),
        b if b >= 1 << 10 && b % (1 << 10) == 0 => format!("{} KiB", b >> 10),
        b => format!("{b} B"),
    }
}

/// Nanoseconds as microseconds, two decimals.
fn micros(ns: u64) -> String {
    format!("{:.2}", ns as f64 / 1000.0)
}

/// The Markdown table, one row per case in the order run, with the ratio of
/// iceoryx2's p50 to UDP's for the same mode and payload on iceoryx2's rows.
pub(crate) fn markdown(results: &[Measured], duration_s: f64) -> String {
    let mut t = format!(
        "One-way latency = round trip / 2, in µs, between two processes; {} cases in {duration_s} s.\n\
         iceoryx2/UDP below 1× is iceoryx2 faster.\n\n",
        results.len()
    );
    t.push_str(
        "| transport | mode | payload | p50 µs | p99 µs | p99.9 µs | round trips | iceoryx2/UDP p50 |\n",
    );
    t.push_str("|---|---|---|---|---|---|---|---|\n");
    for m in results {
        let ratio = match m.case.transport {
            Transport::Iceoryx2 => results
                .iter()
                .find(|u| {
                    u.case.transport == Transport::Udp
                        && u.case.mode == m.case.mode
                        && u.case.payload == m.case.payload
                })
                .filter(|u| u.p50_ns > 0)
                .map(|u| format!("{:.2}×", m.p50_ns as f64 / u.p50_ns as f64))
                .unwrap_or_default(),
            _ => String::new(),
        };
        t.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} |\n",
            m.case.transport.name(),
            m.case.mode.name(),
            size(m.case.payload),
            micros(m.p50_ns),
            micros(m.p99_ns),
            micros(m.p999_ns),
            m.round_trips,
            ratio
        ));
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench_transport::link::Mode;

    fn measured(transport: Transport, p50_ns: u64) -> Measured {
        Measured {
            case: Case {
                transport,
                mode: Mode::Busy,
                payload: 1024,
            },
            p50_ns,
            p99_ns: p50_ns * 2,
            p999_ns: p50_ns * 3,
            round_trips: 10,
            lost: 0,
        }
    }

    /// The JSON has exactly the documented keys.
    #[test]
    fn json_has_the_documented_shape() {
        let text = json(&[measured(Transport::Udp, 5000)]);
        let v: serde_json::Value = serde_json::from_str(&text).expect("json");
        let r = &v["results"][0];
        let mut keys: Vec<_> = r.as_object().expect("object").keys().cloned().collect();
        keys.sort();
        assert_eq!(
            keys,
            [
                "mode",
                "one_way_p50_ns",
                "one_way_p999_ns",
                "one_way_p99_ns",
                "payload",
                "round_trips",
                "transport"
            ]
        );
        assert_eq!(r["transport"], "udp");
        assert_eq!(r["payload"], 1024);
    }

    /// The iceoryx2 row carries its p50 over UDP's; sizes print in binary units.
    #[test]
    fn markdown_has_the_ratio_on_iceoryx2_rows() {
        let t = markdown(
            &[
                measured(Transport::Iceoryx2, 1000),
                measured(Transport::Udp, 4000),
            ],
            1.0,
        );
        assert!(
            t.contains("| iceoryx2 | busy | 1 KiB | 1.00 | 2.00 | 3.00 | 10 | 0.25× |"),
            "{t}"
        );
        assert_eq!(size(112), "112 B");
        assert_eq!(size(1 << 20), "1 MiB");
    }
}
