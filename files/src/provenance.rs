//! `provenance` of `summary.json`: what produced a run — the transport, the clock,
//! each process's real-time set-up, the certification verdict and the build — so
//! that a figure or a number never outlives the set-up it was measured under.

use crate::stats::RtReport;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The `transport` and `clock` of a `teleop sim` run: one process, no wire, event
/// time.
pub const SIMULATOR: &str = "simulator";

/// Whether Theorems 1 and 2 certify the run's configuration (`teleop certify check`
/// on its `scenario.toml`), and what was done about it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Certification {
    /// Every LMI holds and the sampled inner loops are stable: the run is inside
    /// the certificate (as long as its delays stay within MAD).
    Certified,
    /// Not certified, and simulated anyway (`teleop sim` warns, never refuses).
    NotCertified,
    /// Not certified, and run anyway with `--uncertified` (`scripts/run.sh` and
    /// `teleop compare` refuse it otherwise), or on processes started by hand,
    /// without the launcher's pre-flight.
    Forced,
    /// The check could not be run (no `teleop-certify` beside `teleop`, or it
    /// failed); the reason was printed when the summary was written.
    Unknown,
}

impl Certification {
    /// The verdict as `summary.json` and report.md spell it.
    pub fn name(self) -> &'static str {
        match self {
            Certification::Certified => "certified",
            Certification::NotCertified => "not-certified",
            Certification::Forced => "forced",
            Certification::Unknown => "unknown",
        }
    }

    /// Whether a reader must be warned: anything but `certified`.
    pub fn warns(self) -> bool {
        self != Certification::Certified
    }
}

/// The `provenance` of `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// `iceoryx2`, `udp`, `iceoryx2+zenoh` (across hosts), or `simulator`; when the
    /// processes disagree, their transports joined by `, ` (master first).
    pub transport: String,
    /// `realtime`, `lockstep`, or `simulator`.
    pub clock: String,
    /// Each process's real-time set-up under its file stem (`master`, `slave2`,
    /// `scheduler`, `slave2.r1`); empty for `teleop sim`.
    pub rt: BTreeMap<String, RtReport>,
    /// The certification verdict.
    pub certification: Certification,
    /// `git describe --always --dirty` of the source tree the binaries were built
    /// from (`-dirty`: with uncommitted changes), or `unknown` outside a git tree.
    pub commit: String,
}

impl Provenance {
    /// One word for several processes' values of one setting: the value they share,
    /// or each distinct value once, in order, joined by `, `.
    pub fn agreed<'a>(values: impl IntoIterator<Item = &'a str>) -> String {
        let mut seen: Vec<&str> = Vec::new();
        for v in values {
            if !v.is_empty() && !seen.contains(&v) {
                seen.push(v);
            }
        }
        if seen.is_empty() {
            "unknown".into()
        } else {
            seen.join(", ")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The verdicts are spelt as summary.json documents them, and read back.
    #[test]
    fn verdicts_round_trip_in_kebab_case() {
        for c in [
            Certification::Certified,
            Certification::NotCertified,
            Certification::Forced,
            Certification::Unknown,
        ] {
            let text = serde_json::to_string(&c).unwrap_or_default();
            assert_eq!(text, format!("\"{}\"", c.name()));
            assert_eq!(serde_json::from_str::<Certification>(&text).ok(), Some(c));
        }
        assert!(!Certification::Certified.warns());
        assert!(Certification::Forced.warns());
    }

    /// Processes that agree give one word; ones that do not give each value once;
    /// none (stats of older builds) gives `unknown`.
    #[test]
    fn agreed_values_collapse_and_disagreements_show() {
        assert_eq!(Provenance::agreed(["udp", "udp", "udp"]), "udp");
        assert_eq!(
            Provenance::agreed(["iceoryx2+zenoh", "iceoryx2", "iceoryx2+zenoh"]),
            "iceoryx2+zenoh, iceoryx2"
        );
        assert_eq!(Provenance::agreed(["", ""]), "unknown");
    }
}
