//! Tables I–IV of the paper's Section IV-A, recomputed and compared cell by cell.
//!
//! Table I/II: K_i^p = K_i^d = 20 I, N = 2 and 3, MAD = 0, 0.2, 0.5 s.
//! Table III/IV: K_1^p = 10 I, K_2^p = 20 I, K_3^p = 30 I, K_i^d = 20 I, N = 3.
//! Tables I and III give the max. MATI; II and IV the resulting h_S (RR) and h_M (TOD),
//! which we derive from our MATI exactly as the paper does (h_S = N·MATI + MAD,
//! h_M = MATI + MAD). The robots are 2-DOF as in the paper's simulations (n = 2).

use std::fmt;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use serde::Serialize;
use teleop_common::config::ProtocolKind;

use crate::bound::{MatiBound, MaxMatiError};
use crate::gains::{Gains, GainsError};
use crate::problem::{BuildError, Problem};
use crate::theorems::TodReading;

/// Two numbers agree when they differ by at most one unit in the paper's fourth
/// decimal (it prints four decimals, dropping trailing zeros, and sometimes truncates
/// rather than rounds: 2/3 appears as 0.6666).
pub const PAPER_PRECISION: f64 = 1e-4;

/// How far a printed cell may be from ours and still agree: [`PAPER_PRECISION`] for
/// a MATI or h_M = MATI + MAD, N times it for h_S = N·MATI + MAD, which the paper
/// computes from its own four-decimal MATI (Table II's h_S = 1.3332 is 2 × 0.6666,
/// the truncated 2/3, not a misprint of 4/3).
pub fn tolerance(quantity: Quantity, slaves: usize) -> f64 {
    match quantity {
        Quantity::HS => slaves as f64 * PAPER_PRECISION,
        Quantity::Mati | Quantity::HM => PAPER_PRECISION,
    }
}

/// The quantity a cell shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Quantity {
    /// max. allowable MATI (Tables I, III).
    Mati,
    /// The resulting h_S = N·MATI + MAD of Theorem 1 (Tables II, IV).
    HS,
    /// The resulting h_M = MATI + MAD of Theorem 2 (Tables II, IV).
    HM,
}

impl fmt::Display for Quantity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Quantity::Mati => "MATI",
            Quantity::HS => "h_S",
            Quantity::HM => "h_M",
        })
    }
}

/// One cell of Tables I–IV.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TableCell {
    /// 1…4 for Tables I…IV.
    pub table: u8,
    /// RR (Theorem 1) or TOD (Theorem 2).
    pub protocol: ProtocolKind,
    /// N.
    pub slaves: usize,
    /// MAD, seconds.
    pub mad: f64,
    /// What the cell shows.
    pub quantity: Quantity,
    /// Our value (`None`: not certifiable).
    pub ours: Option<f64>,
    /// The value the paper printed (`None`: the paper's "-").
    pub paper: Option<f64>,
    /// Whether they agree to [`PAPER_PRECISION`] (both "-" also agree).
    pub agrees: bool,
    /// ours − paper when both are numbers.
    pub difference: Option<f64>,
}

/// All cells plus the bounds they came from.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PaperTables {
    /// The TOD reading used.
    pub reading: TodReading,
    /// Every cell, in table order.
    pub cells: Vec<TableCell>,
    /// The 18 bisections behind them (12 for Tables I/II, 6 for III/IV).
    pub bounds: Vec<MatiBound>,
}

impl PaperTables {
    /// The cells where we and the paper differ.
    pub fn disagreements(&self) -> impl Iterator<Item = &TableCell> {
        self.cells.iter().filter(|c| !c.agrees)
    }
}

/// Why [`paper_tables`] failed.
#[derive(Debug, Clone, PartialEq)]
pub enum TablesError {
    /// The paper's gains were rejected (cannot happen with the built-in values).
    Gains(GainsError),
    /// The problem could not be built (e.g. a bad margin or tolerance).
    Build(BuildError),
    /// A bisection failed.
    Bound(MaxMatiError),
    /// A worker thread panicked.
    Worker,
}

impl fmt::Display for TablesError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TablesError::Gains(e) => write!(f, "paper gains rejected: {e}"),
            TablesError::Build(e) => write!(f, "{e}"),
            TablesError::Bound(e) => write!(f, "{e}"),
            TablesError::Worker => f.write_str("a worker thread panicked"),
        }
    }
}

impl std::error::Error for TablesError {}

/// Knobs for [`paper_tables`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TablesOptions {
    /// TOD index-set reading.
    pub reading: TodReading,
    /// Strictness margin ε, see [`crate::ProblemBuilder::margin`].
    pub margin: f64,
    /// Bisection tolerance, seconds.
    pub tolerance: f64,
    /// Worker threads (0: one per available core).
    pub threads: usize,
}

impl Default for TablesOptions {
    fn default() -> Self {
        TablesOptions {
            reading: TodReading::Paper,
            margin: crate::problem::DEFAULT_MARGIN,
            tolerance: crate::problem::DEFAULT_TOLERANCE,
            threads: 0,
        }
    }
}

const MADS: [f64; 3] = [0.0, 0.2, 0.5];

/// What the paper printed, per (table, protocol, N), one value per MAD of [`MADS`].
fn paper_values(table: u8, protocol: ProtocolKind, slaves: usize) -> [Option<f64>; 3] {
    use ProtocolKind::{Rr, Tod};
    match (table, protocol, slaves) {
        (1, Rr, 2) => [Some(0.6666), Some(0.5333), Some(0.3333)],
        (1, Rr, _) => [Some(0.5), Some(0.4), Some(0.25)],
        (1, Tod, 2) => [Some(0.4531), Some(0.2431), None],
        (1, Tod, _) => [Some(0.2411), Some(0.0411), None],
        (2, Rr, 2) => [Some(1.3332), Some(1.2666), Some(1.6666)],
        (2, Rr, _) => [Some(1.5), Some(1.4), Some(1.25)],
        (2, Tod, 2) => [Some(0.4531), Some(0.4531), None],
        (2, Tod, _) => [Some(0.2411), Some(0.2411), None],
        (3, Rr, _) => [Some(0.3333), Some(0.2333), Some(0.1)],
        (3, Tod, _) => [Some(0.2066), Some(0.0066), None],
        (4, Rr, _) => [Some(1.0), Some(0.8999), Some(0.8)],
        (_, Tod, _) => [Some(0.2066), Some(0.2066), None],
        (_, Rr, _) => [None, None, None],
    }
}

struct Job {
    heterogeneous: bool,
    protocol: ProtocolKind,
    slaves: usize,
    mad: f64,
}

/// Recomputes Tables I–IV (18 bisections, run on `options.threads` threads).
pub fn paper_tables(options: &TablesOptions) -> Result<PaperTables, TablesError> {
    // MAD-major order, so the workers start on jobs with different Problems and do not
    // wait on each other's shared TOD search.
    let mut jobs = Vec::new();
    for mad in MADS {
        for protocol in [ProtocolKind::Rr, ProtocolKind::Tod] {
            for (heterogeneous, slaves) in [(false, 2), (false, 3), (true, 3)] {
                jobs.push(Job {
                    heterogeneous,
                    protocol,
                    slaves,
                    mad,
                });
            }
        }
    }
    let problem = |job: &Job| -> Result<Problem, TablesError> {
        let kp: &[f64] = if job.heterogeneous {
            &[10.0, 20.0, 30.0]
        } else {
            &[20.0]
        };
        let gains = Gains::scalar(job.slaves, 2, kp, &[20.0]).map_err(TablesError::Gains)?;
        Problem::builder(job.protocol, gains)
            .tod_reading(options.reading)
            .margin(options.margin)
            .tolerance(options.tolerance)
            .build()
            .map_err(TablesError::Build)
    };
    // Jobs that differ only in MAD share one Problem: under TOD its h_M bisection is
    // then run once for all three MADs (see `Problem::max_mati`).
    let mut problems: Vec<Problem> = Vec::new();
    let mut owner = Vec::with_capacity(jobs.len());
    for (k, job) in jobs.iter().enumerate() {
        let shared = (0..k).find(|&j| {
            let other: &Job = &jobs[j];
            other.heterogeneous == job.heterogeneous
                && other.protocol == job.protocol
                && other.slaves == job.slaves
        });
        match shared {
            Some(j) => owner.push(owner[j]),
            None => {
                owner.push(problems.len());
                problems.push(problem(job)?);
            }
        }
    }

    let threads = match options.threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        t => t,
    }
    .min(jobs.len());
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<MatiBound, MaxMatiError>>>> =
        Mutex::new(vec![None; jobs.len()]);
    let joined = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    loop {
                        let k = next.fetch_add(1, Ordering::Relaxed);
                        let (Some(job), Some(&p)) = (jobs.get(k), owner.get(k)) else {
                            break;
                        };
                        let bound = problems[p].max_mati(job.mad);
                        if let Ok(mut slots) = results.lock() {
                            slots[k] = Some(bound);
                        }
                    }
                })
            })
            .collect();
        // Join every worker before judging, or the scope would re-raise a panic.
        let joined: Vec<bool> = workers.into_iter().map(|w| w.join().is_ok()).collect();
        joined.into_iter().all(|ok| ok)
    });
    if !joined {
        return Err(TablesError::Worker);
    }
    let bounds = results
        .into_inner()
        .map_err(|_| TablesError::Worker)?
        .into_iter()
        .map(|slot| slot.ok_or(TablesError::Worker)?.map_err(TablesError::Bound))
        .collect::<Result<Vec<_>, _>>()?;

    let mut cells = Vec::new();
    for (table, heterogeneous) in [(1u8, false), (2, false), (3, true), (4, true)] {
        for (job, bound) in jobs.iter().zip(&bounds) {
            if job.heterogeneous != heterogeneous {
                continue;
            }
            let column = MADS.iter().position(|&m| m == job.mad).unwrap_or(0);
            let paper = paper_values(table, job.protocol, job.slaves)[column];
            let (quantity, ours) = match (table, job.protocol) {
                (1 | 3, _) => (Quantity::Mati, bound.mati_max),
                (_, ProtocolKind::Rr) => (Quantity::HS, bound.h_s),
                (_, ProtocolKind::Tod) => (Quantity::HM, bound.h_m),
            };
            let difference = match (ours, paper) {
                (Some(o), Some(p)) => Some(o - p),
                _ => None,
            };
            let agrees = match (ours, paper) {
                (None, None) => true,
                (Some(o), Some(p)) => (o - p).abs() <= tolerance(quantity, job.slaves) + 1e-12,
                _ => false,
            };
            cells.push(TableCell {
                table,
                protocol: job.protocol,
                slaves: job.slaves,
                mad: job.mad,
                quantity,
                ours,
                paper,
                agrees,
                difference,
            });
        }
    }
    cells.sort_by(|a, b| {
        (a.table, a.protocol.as_str(), a.slaves)
            .cmp(&(b.table, b.protocol.as_str(), b.slaves))
            .then(a.mad.total_cmp(&b.mad))
    });
    Ok(PaperTables {
        reading: options.reading,
        cells,
        bounds,
    })
}

/// The table's caption, as in the paper.
pub fn caption(table: u8) -> &'static str {
    match table {
        1 => "Table I: max. allowable MATI for K_i^p = 20I, K_i^d = 20I",
        2 => "Table II: max. time delays h_S / h_M for K_i^p = 20I, K_i^d = 20I",
        3 => {
            "Table III: max. allowable MATI for K_1^p = 10I, K_2^p = 20I, K_3^p = 30I, K_i^d = 20I"
        }
        _ => {
            "Table IV: max. time delays h_S / h_M for K_1^p = 10I, K_2^p = 20I, K_3^p = 30I, K_i^d = 20I"
        }
    }
}
