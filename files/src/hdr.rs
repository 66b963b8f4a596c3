//! The latency files of a run directory: HdrHistogram percentile distributions
//! (`<role>.<metric>.hgrm`), interval logs (`<role>.hlog`, V2-compressed, one tag
//! per metric) and cyclictest-style histograms (`<role>.cyclictest`), written and
//! read back; and [`LatencySummary`], the percentiles the stats files carry. Values
//! are recorded in nanoseconds; the files are in microseconds, as cyclictest and
//! HdrHistogram's plotter show them.

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Largest value a histogram holds (ns): 10 s, beyond any VM pause.
pub const MAX_NS: u64 = 10_000_000_000;
/// Significant digits kept.
pub const SIGFIG: u8 = 3;
/// Length of one interval of the `.hlog` (ns).
pub const INTERVAL_NS: i64 = 1_000_000_000;
/// Buckets (1 µs each) of the cyclictest-style histogram.
pub const CYCLICTEST_BUCKETS: u64 = 1000;

/// A new empty histogram with the harness's bounds.
pub fn histogram() -> Histogram<u64> {
    // The bounds are constants that hdrhistogram accepts (low 1 ≤ high/2, 3 digits).
    Histogram::new_with_bounds(1, MAX_NS, SIGFIG)
        .unwrap_or_else(|_| Histogram::new(SIGFIG).expect("3 significant digits"))
}

/// Percentiles of one metric, in nanoseconds, as `summary.json` reports them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct LatencySummary {
    /// Values recorded.
    pub count: u64,
    /// Smallest value.
    pub min: u64,
    /// Mean.
    pub mean: f64,
    /// Median.
    pub p50: u64,
    /// 90th percentile.
    pub p90: u64,
    /// 99th percentile.
    pub p99: u64,
    /// 99.9th percentile.
    pub p99_9: u64,
    /// 99.99th percentile.
    pub p99_99: u64,
    /// Largest value.
    pub max: u64,
}

impl LatencySummary {
    /// The summary of a histogram.
    pub fn of(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return LatencySummary::default();
        }
        LatencySummary {
            count: h.len(),
            min: h.min(),
            mean: h.mean(),
            p50: h.value_at_quantile(0.5),
            p90: h.value_at_quantile(0.9),
            p99: h.value_at_quantile(0.99),
            p99_9: h.value_at_quantile(0.999),
            p99_99: h.value_at_quantile(0.9999),
            max: h.max(),
        }
    }
}

/// Where a process's latency files are: `<dir>/<role>.hlog`,
/// `<dir>/<role>.<metric>.hgrm`, and `<dir>/<role>.cyclictest` for the metric named
/// `wake`.
#[derive(Debug, Clone)]
pub struct LatencyFiles {
    /// Run directory.
    pub dir: PathBuf,
    /// File stem of the process (`master`, `slave2`, `slave2.r1`, `scheduler`).
    pub role: String,
}

impl LatencyFiles {
    /// Path of the interval log.
    pub fn hlog(&self) -> PathBuf {
        self.dir.join(format!("{}.hlog", self.role))
    }
    /// Path of a metric's percentile distribution.
    pub fn hgrm(&self, metric: &str) -> PathBuf {
        self.dir.join(format!("{}.{metric}.hgrm", self.role))
    }
    /// Path of the cyclictest-style summary of wake-up latency.
    pub fn cyclictest(&self) -> PathBuf {
        self.dir.join(format!("{}.cyclictest", self.role))
    }
}

/// Writes HdrHistogram's percentile distribution (`outputPercentileDistribution`
/// with 5 ticks per half distance, values scaled to µs).
pub fn write_hgrm(path: &Path, h: &Histogram<u64>) -> std::io::Result<()> {
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(
        w,
        "{:>12} {:>14} {:>10} {:>14}\n",
        "Value", "Percentile", "TotalCount", "1/(1-Percentile)"
    )?;
    let us = |v: u64| v as f64 / 1000.0;
    if !h.is_empty() {
        for v in h.iter_quantiles(5) {
            let q = v.quantile_iterated_to();
            let inverse = if q < 1.0 {
                format!("{:14.2}", 1.0 / (1.0 - q))
            } else {
                String::new()
            };
            writeln!(
                w,
                "{:12.3} {:2.12} {:10} {inverse}",
                us(h.highest_equivalent(v.value_iterated_to())),
                q,
                h.count_between(0, v.value_iterated_to())
            )?;
        }
    }
    writeln!(
        w,
        "#[Mean    = {:12.3}, StdDeviation   = {:12.3}]",
        us(h.mean() as u64),
        h.stdev() / 1000.0
    )?;
    writeln!(
        w,
        "#[Max     = {:12.3}, Total count    = {:12}]",
        us(h.max()),
        h.len()
    )?;
    writeln!(
        w,
        "#[Buckets = {:12}, SubBuckets     = {:12}]",
        h.buckets(),
        h.distinct_values()
    )?;
    w.flush()
}

/// Writes cyclictest's `-h` histogram output for one thread: 1 µs buckets up to
/// [`CYCLICTEST_BUCKETS`], then the totals it prints.
pub fn write_cyclictest(path: &Path, h: &Histogram<u64>) -> std::io::Result<()> {
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(w, "# Histogram")?;
    let mut counts = vec![0u64; CYCLICTEST_BUCKETS as usize];
    let mut overflows = 0;
    for v in h.iter_recorded() {
        let bucket = v.value_iterated_to() / 1000;
        match counts.get_mut(bucket as usize) {
            Some(c) => *c += v.count_at_value(),
            None => overflows += v.count_at_value(),
        }
    }
    for (i, c) in counts.iter().enumerate() {
        writeln!(w, "{i:06} {c:06}")?;
    }
    let (min, avg, max) = if h.is_empty() {
        (0, 0, 0)
    } else {
        (h.min() / 1000, h.mean() as u64 / 1000, h.max() / 1000)
    };
    writeln!(w, "# Total: {:09}", h.len() - overflows)?;
    writeln!(w, "# Min Latencies: {min:05}")?;
    writeln!(w, "# Avg Latencies: {avg:05}")?;
    writeln!(w, "# Max Latencies: {max:05}")?;
    writeln!(w, "# Histogram Overflows: {overflows:05}")?;
    w.flush()
}

/// One row of a `.hgrm`: value (µs), percentile in [0, 1], total count up to it.
pub type HgrmRow = (f64, f64, u64);

/// Parses HdrHistogram's percentile-distribution text: a header line naming `Value`
/// and `Percentile`, rows `value percentile total_count [1/(1-percentile)]`, and
/// `#[…]` footer lines. Returns the rows, or why the text is not such a file (naming
/// the line and the field).
pub fn parse_hgrm(text: &str) -> Result<Vec<HgrmRow>, String> {
    let mut rows = Vec::new();
    for (i, l) in text.lines().enumerate() {
        let l = l.trim();
        if l.is_empty() || l.starts_with('#') || (l.contains("Value") && l.contains("Percentile")) {
            continue;
        }
        let mut f = l.split_whitespace();
        let mut next = || f.next().unwrap_or("");
        let (v, p, c) = (next(), next(), next());
        let value: f64 = v
            .parse()
            .map_err(|_| format!("line {}: value `{v}` is not a number", i + 1))?;
        let pct: f64 = p
            .parse()
            .ok()
            .filter(|p: &f64| (0.0..=1.0).contains(p))
            .ok_or_else(|| format!("line {}: percentile `{p}` is not in [0, 1]", i + 1))?;
        let count: u64 = c
            .parse()
            .map_err(|_| format!("line {}: total count `{c}` is not a count", i + 1))?;
        rows.push((value, pct, count));
    }
    if rows.is_empty() {
        return Err("no percentile rows (an empty histogram)".into());
    }
    Ok(rows)
}

/// Reads a `.hgrm` back as (value µs, quantile) rows; empty when it has none or does
/// not parse (see [`parse_hgrm`] for why).
pub fn read_hgrm(text: &str) -> Vec<(f64, f64)> {
    parse_hgrm(text)
        .map(|rows| rows.into_iter().map(|(v, q, _)| (v, q)).collect())
        .unwrap_or_default()
}

/// One interval of a `.hlog`: its tag (the metric), its start (s after the run's
/// epoch) and its histogram.
pub struct HlogInterval {
    /// The metric.
    pub tag: String,
    /// Start of the interval (s).
    pub start_s: f64,
    /// Its histogram (ns).
    pub histogram: Histogram<u64>,
}

/// Reads every interval of a `.hlog`, in file order.
pub fn read_hlog_intervals(bytes: &[u8]) -> Result<Vec<HlogInterval>, String> {
    use hdrhistogram::serialization::Deserializer;
    use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
    let mut out = Vec::new();
    let mut de = Deserializer::new();
    for entry in IntervalLogIterator::new(bytes) {
        if let LogEntry::Interval(i) = entry.map_err(|e| format!("{e:?}"))? {
            let Some(tag) = i.tag().map(|t| t.as_str().to_string()) else {
                continue;
            };
            use base64::Engine as _;
            let raw = base64::engine::general_purpose::STANDARD
                .decode(i.encoded_histogram())
                .map_err(|e| format!("{e}"))?;
            let histogram: Histogram<u64> = de
                .deserialize(&mut std::io::Cursor::new(raw))
                .map_err(|e| format!("{e:?}"))?;
            out.push(HlogInterval {
                tag,
                start_s: i.start_timestamp().as_secs_f64(),
                histogram,
            });
        }
    }
    Ok(out)
}

/// Reads a `.hlog` back: the sum of the intervals tagged `tag`.
pub fn read_hlog(bytes: &[u8], tag: &str) -> Result<Histogram<u64>, String> {
    let mut total = histogram();
    for i in read_hlog_intervals(bytes)?.iter().filter(|i| i.tag == tag) {
        total.add(&i.histogram).map_err(|e| format!("{e:?}"))?;
    }
    Ok(total)
}

/// Reads a cyclictest-style file back: (bucket µs, count) rows and the overflows.
pub fn read_cyclictest(text: &str) -> (Vec<(u64, u64)>, u64) {
    let mut rows = Vec::new();
    let mut overflows = 0;
    for l in text.lines() {
        if let Some(v) = l.strip_prefix("# Histogram Overflows:") {
            overflows = v.trim().parse().unwrap_or(0);
        } else if !l.starts_with('#') {
            let mut f = l.split_whitespace();
            if let (Some(Ok(b)), Some(Ok(c))) = (f.next().map(str::parse), f.next().map(str::parse))
            {
                rows.push((b, c));
            }
        }
    }
    (rows, overflows)
}

/// cyclictest's `-h` output of one or more threads (`-t N`): per thread its
/// `(bucket µs, count)` rows, and the overflows of all threads together.
pub fn read_cyclictest_threads(text: &str) -> (Vec<Vec<(u64, u64)>>, u64) {
    let mut threads: Vec<Vec<(u64, u64)>> = Vec::new();
    let mut overflows = 0;
    for l in text.lines() {
        if let Some(v) = l.strip_prefix("# Histogram Overflows:") {
            overflows = v
                .split_whitespace()
                .filter_map(|c| c.parse::<u64>().ok())
                .sum();
        } else if !l.starts_with('#') {
            let mut f = l.split_whitespace().map(str::parse::<u64>);
            let Some(Ok(bucket)) = f.next() else {
                continue;
            };
            for (i, c) in f.enumerate() {
                let Ok(c) = c else { break };
                if threads.len() <= i {
                    threads.push(Vec::new());
                }
                threads[i].push((bucket, c));
            }
        }
    }
    (threads, overflows)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every thread's column is its own histogram; the overflows add up.
    #[test]
    fn cyclictest_threads_are_read_column_by_column() {
        let text = "# comment\n000000 000001\t000002\n000001 000003\t000004\n\
                    # Histogram Overflows: 00005 00002\n";
        let (threads, overflows) = read_cyclictest_threads(text);
        assert_eq!(threads, vec![vec![(0, 1), (1, 3)], vec![(0, 2), (1, 4)]]);
        assert_eq!(overflows, 7);
        assert_eq!(read_cyclictest(text).0, threads[0]);
    }

    /// What is not a percentile distribution is refused, naming the line and field.
    #[test]
    fn hgrm_rejects_garbage_and_empty_files() {
        assert!(parse_hgrm("Value Percentile\n").is_err());
        assert_eq!(
            parse_hgrm("1.0 2.0 3\n"),
            Err("line 1: percentile `2.0` is not in [0, 1]".to_string())
        );
        assert!(parse_hgrm("abc 0.5 3\n").is_err());
        assert_eq!(read_hgrm("Value Percentile\n"), Vec::new());
    }
}
