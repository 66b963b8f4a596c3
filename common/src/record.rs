//! What a run leaves in its directory besides the trace: `grants.csv` and
//! `summary.json`, written the same way by `teleop sim` and the process testbed.

use crate::config::Scenario;
use crate::network::Grant;
use crate::trace::Summary;
use serde::Serialize;
use std::io::Write;
use std::path::Path;

/// One line of `grants.csv`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GrantRecord {
    /// The network's decision.
    pub grant: Grant,
    /// When the packet took effect (ns): the step at or after t_k in the simulator,
    /// the actual delivery time in the process testbed; `None` if the run ended first.
    pub applied_ns: Option<i64>,
}

/// All grants of a run, in order of k.
#[derive(Debug, Clone, Default)]
pub struct GrantLog {
    records: Vec<GrantRecord>,
}

impl GrantLog {
    /// An empty log with room for `capacity` grants.
    pub fn with_capacity(capacity: usize) -> Self {
        GrantLog {
            records: Vec::with_capacity(capacity),
        }
    }

    /// Logs a new grant.
    pub fn granted(&mut self, grant: Grant) {
        self.records.push(GrantRecord {
            grant,
            applied_ns: None,
        });
    }

    /// Marks grant k as applied at `at_ns`.
    pub fn applied(&mut self, k: u64, at_ns: i64) {
        if let Some(r) = self.records.get_mut(k as usize)
            && r.grant.k == k
        {
            r.applied_ns = Some(at_ns);
        }
    }

    /// The records.
    pub fn records(&self) -> &[GrantRecord] {
        &self.records
    }

    /// Grants per slave (0-based).
    pub fn per_slave(&self, slaves: usize) -> Vec<u64> {
        let mut c = vec![0; slaves];
        for r in &self.records {
            if let Some(x) = r.grant.slave.and_then(|i| c.get_mut(i)) {
                *x += 1;
            }
        }
        c
    }

    /// Writes `grants.csv`: `k,s_k,slave,T_k,t_k,applied` (s; slave 1-based, empty
    /// when none was live; t_k is the effective in-order arrival, `applied` empty when
    /// the run ended first).
    pub fn write_csv(&self, path: &Path) -> std::io::Result<()> {
        let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
        writeln!(w, "k,s_k,slave,T_k,t_k,applied")?;
        let s = |ns: i64| ns as f64 * 1e-9;
        for r in &self.records {
            let g = r.grant;
            let slave = g.slave.map(|i| (i + 1).to_string()).unwrap_or_default();
            let applied = r.applied_ns.map(|a| s(a).to_string()).unwrap_or_default();
            writeln!(
                w,
                "{},{},{},{},{},{}",
                g.k,
                s(g.s_k_ns),
                slave,
                s(g.delay_ns),
                s(g.arrival_ns),
                applied
            )?;
        }
        w.flush()
    }
}

/// Statistics of the grants in `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GrantStats {
    /// Sampling instants granted.
    pub count: usize,
    /// Grants per slave, slave 1 first.
    pub per_slave: Vec<u64>,
    /// Packets held back by the in-order rule (t_k > s_k + T_k).
    pub held_back: usize,
    /// Largest effective delay t_k − s_k (s).
    pub max_effective_delay: f64,
}

impl GrantStats {
    /// Statistics of a log.
    pub fn of(log: &GrantLog, slaves: usize) -> Self {
        let r = log.records();
        GrantStats {
            count: r.len(),
            per_slave: log.per_slave(slaves),
            held_back: r
                .iter()
                .filter(|x| x.grant.arrival_ns > x.grant.s_k_ns + x.grant.delay_ns)
                .count(),
            max_effective_delay: r
                .iter()
                .map(|x| (x.grant.arrival_ns - x.grant.s_k_ns) as f64 * 1e-9)
                .fold(0.0, f64::max),
        }
    }
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunSummary {
    /// Scenario name.
    pub scenario: String,
    /// `rr` or `tod`.
    pub protocol: String,
    /// N.
    pub slaves: usize,
    /// n.
    pub dof: usize,
    /// h (s).
    pub sampling: f64,
    /// MAD (s).
    pub mad: f64,
    /// dt (s).
    pub dt: f64,
    /// Requested duration (s).
    pub duration: f64,
    /// The scenario's fingerprint (hex).
    pub fingerprint: String,
    /// Tracking results.
    #[serde(flatten)]
    pub summary: Summary,
    /// Grant statistics.
    pub grants: GrantStats,
}

impl RunSummary {
    /// Assembles the summary of a run of `s`.
    pub fn new(s: &Scenario, summary: Summary, grants: GrantStats) -> Self {
        RunSummary {
            scenario: s.name.clone(),
            protocol: s.protocol.to_string(),
            slaves: s.n_slaves(),
            dof: s.dof,
            sampling: s.sampling,
            mad: s.mad,
            dt: s.dt,
            duration: s.duration,
            fingerprint: format!("{:016x}", s.fingerprint()),
            summary,
            grants,
        }
    }

    /// Writes it as pretty JSON.
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        write_pretty_json(path, self)
    }
}

/// Writes `value` as pretty JSON with a final newline: every JSON file of a run.
pub fn write_pretty_json<T: Serialize>(path: &Path, value: &T) -> std::io::Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(std::io::Error::other)?;
    std::fs::write(path, text + "\n")
}
