//! Resident memory of a process (`VmRSS` in /proc/<pid>/status) and its growth over
//! a soak.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// `VmRSS` in KiB from the text of /proc/<pid>/status; `None` without one (a zombie).
pub fn parse_vm_rss(status: &str) -> Option<u64> {
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line["VmRSS:".len()..]
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// The resident memory of process `pid` in KiB; `None` when it is gone.
pub fn vm_rss_kib(pid: u32) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    parse_vm_rss(&text)
}

/// One row of rss.csv.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RssSample {
    /// Whole seconds into the session.
    pub t: u64,
    /// `scheduler` or `master`.
    pub role: String,
    /// VmRSS (KiB).
    pub rss_kib: u64,
}

/// One process's resident memory from 10 s in to the end, as soak.json has it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct RssGrowth {
    /// The first sample at or after `from_s`.
    pub at_10s: u64,
    /// The last sample.
    pub end: u64,
    /// end − at_10s.
    pub growth: i64,
}

/// Per role, the growth from its first sample at or after `from_s` to its last.
pub fn growth(samples: &[RssSample], from_s: u64) -> BTreeMap<String, RssGrowth> {
    let mut out: BTreeMap<String, RssGrowth> = BTreeMap::new();
    for s in samples.iter().filter(|s| s.t >= from_s) {
        let g = out.entry(s.role.clone()).or_insert(RssGrowth {
            at_10s: s.rss_kib,
            end: s.rss_kib,
            growth: 0,
        });
        g.end = s.rss_kib;
        g.growth = g.end as i64 - g.at_10s as i64;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// VmRSS is read from its line, in KiB; a status without one gives none.
    #[test]
    fn parses_vm_rss() {
        let text = "Name:\tscheduler\nVmPeak:\t  9000 kB\nVmRSS:\t    4321 kB\nThreads:\t3\n";
        assert_eq!(parse_vm_rss(text), Some(4321));
        assert_eq!(parse_vm_rss("Name:\tzombie\nState:\tZ (zombie)\n"), None);
    }

    /// This very process has a resident size.
    #[test]
    fn own_rss_is_read() {
        assert!(vm_rss_kib(std::process::id()).is_some_and(|k| k > 0));
    }

    /// Growth runs from the first sample at or after 10 s to the last, per role.
    #[test]
    fn growth_from_ten_seconds_to_the_end() {
        let s = |t, role: &str, rss_kib| RssSample {
            t,
            role: role.into(),
            rss_kib,
        };
        let samples = [
            s(0, "scheduler", 100),
            s(0, "master", 50),
            s(10, "scheduler", 200),
            s(10, "master", 80),
            s(15, "scheduler", 260),
            s(15, "master", 70),
        ];
        let g = growth(&samples, 10);
        assert_eq!(g.keys().collect::<Vec<_>>(), ["master", "scheduler"]);
        assert_eq!(
            g["scheduler"],
            RssGrowth {
                at_10s: 200,
                end: 260,
                growth: 60
            }
        );
        assert_eq!(g["master"].growth, -10);
    }
}
