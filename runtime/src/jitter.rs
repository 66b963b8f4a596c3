//! The jitter harness: HdrHistograms of every loop's latencies, recorded without
//! allocating, and written in the formats users already read
//! ([`teleop_files::hdr`]).
//!
//! A loop records into per-interval histograms allocated at start. Once a second it
//! hands the interval's set to a writer thread and takes an emptied set back, so the
//! loop never allocates, serialises or writes. The writer thread accumulates the
//! totals, appends the interval to an HdrHistogram interval log (`.hlog`, V2
//! compressed, one tag per metric) and, at the end, writes for each metric the
//! percentile distribution (`.hgrm`) and, for wake-up latency, a cyclictest-style
//! histogram summary.

use hdrhistogram::Histogram;
use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
use std::io::Write;
use std::sync::mpsc;
use teleop_files::hdr::{
    INTERVAL_NS, LatencyFiles, LatencySummary, MAX_NS, histogram, write_cyclictest, write_hgrm,
};

/// Records the metrics of one loop; see the module documentation.
pub struct JitterRecorder {
    names: Vec<&'static str>,
    current: Vec<Histogram<u64>>,
    interval_start_ns: i64,
    full: Option<mpsc::Sender<(i64, Vec<Histogram<u64>>)>>,
    empty: mpsc::Receiver<Vec<Histogram<u64>>>,
    writer: Option<std::thread::JoinHandle<std::io::Result<Vec<LatencySummary>>>>,
}

impl JitterRecorder {
    /// A recorder of `names` starting its first interval at `start_ns`
    /// (CLOCK_MONOTONIC), writing to `files`.
    pub fn new(
        names: &[&'static str],
        start_ns: i64,
        files: LatencyFiles,
    ) -> std::io::Result<Self> {
        let (full_tx, full_rx) = mpsc::channel::<(i64, Vec<Histogram<u64>>)>();
        let (empty_tx, empty_rx) = mpsc::channel::<Vec<Histogram<u64>>>();
        let set = || names.iter().map(|_| histogram()).collect::<Vec<_>>();
        // Two spare sets: one being written, one ready to swap in.
        for _ in 0..2 {
            let _ = empty_tx.send(set());
        }
        let metric_names: Vec<&'static str> = names.to_vec();
        let log_file = std::fs::File::create(files.hlog())?;
        let writer = std::thread::Builder::new()
            .name("jitter-writer".into())
            .spawn(move || {
                write_loop(metric_names, files, log_file, start_ns, full_rx, empty_tx)
            })?;
        Ok(JitterRecorder {
            names: names.to_vec(),
            current: set(),
            interval_start_ns: start_ns,
            full: Some(full_tx),
            empty: empty_rx,
            writer: Some(writer),
        })
    }

    /// Index of metric `name` (for the hot loop, look it up once).
    pub fn index(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| *n == name)
    }

    /// Records `value_ns` (negative values count as 0, values past [`MAX_NS`] as
    /// [`MAX_NS`]).
    pub fn record(&mut self, metric: usize, value_ns: i64) {
        let v = value_ns.clamp(0, MAX_NS as i64) as u64;
        if let Some(h) = self.current.get_mut(metric) {
            // Within bounds by the clamp; a zero is recorded as the lowest bucket.
            let _ = h.record(v.max(1));
        }
    }

    /// Call once per loop iteration with the current time: closes the interval when a
    /// second has passed.
    pub fn tick(&mut self, now_ns: i64) {
        if now_ns - self.interval_start_ns >= INTERVAL_NS {
            self.hand_over(now_ns);
        }
    }

    fn hand_over(&mut self, now_ns: i64) {
        let next = match self.empty.try_recv() {
            Ok(set) => set,
            // The writer lags: allocate rather than lose data (rare, and off the
            // steady state).
            Err(_) => self.names.iter().map(|_| histogram()).collect(),
        };
        let done = std::mem::replace(&mut self.current, next);
        if let Some(tx) = &self.full {
            let _ = tx.send((self.interval_start_ns, done));
        }
        self.interval_start_ns = now_ns;
    }

    /// Closes the last interval, writes every file and returns each metric's summary
    /// (in the order of `names`).
    pub fn finish(mut self, now_ns: i64) -> std::io::Result<Vec<(&'static str, LatencySummary)>> {
        self.hand_over(now_ns);
        self.full = None;
        let summaries = match self.writer.take() {
            Some(h) => h
                .join()
                .unwrap_or_else(|_| Err(std::io::Error::other("jitter writer panicked")))?,
            None => Vec::new(),
        };
        Ok(self.names.iter().copied().zip(summaries).collect())
    }
}

fn write_loop(
    names: Vec<&'static str>,
    files: LatencyFiles,
    log_file: std::fs::File,
    start_ns: i64,
    full: mpsc::Receiver<(i64, Vec<Histogram<u64>>)>,
    empty: mpsc::Sender<Vec<Histogram<u64>>>,
) -> std::io::Result<Vec<LatencySummary>> {
    let mut totals: Vec<Histogram<u64>> = names.iter().map(|_| histogram()).collect();
    let mut out = std::io::BufWriter::new(log_file);
    let mut serializer = V2DeflateSerializer::new();
    {
        let mut log = IntervalLogWriterBuilder::new()
            .add_comment(&format!(
                "{}: latencies in ns, one tag per metric: {}",
                files.role,
                names.join(", ")
            ))
            .with_start_time(std::time::SystemTime::now())
            .begin_log_with(&mut out, &mut serializer)?;
        for (interval_start, mut set) in full {
            let start = std::time::Duration::from_nanos((interval_start - start_ns).max(0) as u64);
            for (i, h) in set.iter_mut().enumerate() {
                if h.is_empty() {
                    continue;
                }
                let _ = totals[i].add(&*h);
                let tag = Tag::new(names[i]);
                log.write_histogram(
                    h,
                    start,
                    std::time::Duration::from_nanos(INTERVAL_NS as u64),
                    tag,
                )
                .map_err(|e| std::io::Error::other(format!("{e:?}")))?;
                h.reset();
            }
            let _ = empty.send(set);
        }
    }
    out.flush()?;
    for (i, name) in names.iter().enumerate() {
        write_hgrm(&files.hgrm(name), &totals[i])?;
        if *name == "wake" {
            write_cyclictest(&files.cyclictest(), &totals[i])?;
        }
    }
    Ok(totals.iter().map(LatencySummary::of).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;
    use teleop_files::hdr::{read_cyclictest, read_hgrm, read_hlog};

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("jitter-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).expect("tmp");
        d
    }

    /// A known sequence in, known percentiles out, and every file reads back to them.
    #[test]
    fn known_sequence_round_trips_through_every_format() {
        let d = dir("seq");
        let files = LatencyFiles {
            dir: d.clone(),
            role: "test".into(),
        };
        let mut r = JitterRecorder::new(&["wake", "exec"], 0, files.clone()).expect("recorder");
        let wake = r.index("wake").expect("wake");
        // 1..=10000 µs over 3 intervals; exec gets a constant 5 µs.
        for i in 1..=10_000i64 {
            r.tick(i * 300_000);
            r.record(wake, i * 1000);
            r.record(1, 5000);
        }
        let summaries = r.finish(3_000_000_001).expect("finish");
        let (name, s) = summaries[0];
        assert_eq!(name, "wake");
        assert_eq!(s.count, 10_000);
        let within = |got: u64, want: u64| (got as f64 - want as f64).abs() <= want as f64 * 1e-3;
        assert!(within(s.p50, 5_000_000), "p50 {}", s.p50);
        assert!(within(s.p99, 9_900_000), "p99 {}", s.p99);
        assert!(within(s.max, 10_000_000), "max {}", s.max);
        assert!(within(summaries[1].1.p50, 5000));

        let log = read_hlog(&std::fs::read(files.hlog()).expect("hlog"), "wake").expect("parse");
        assert_eq!(log.len(), 10_000);
        assert_eq!(log.value_at_quantile(0.5), s.p50);
        assert_eq!(log.value_at_quantile(0.99), s.p99);

        // Every .hgrm row is the distribution's value at that row's percentile, and
        // the rows reach the median and the tail.
        let hgrm = read_hgrm(&std::fs::read_to_string(files.hgrm("wake")).expect("hgrm"));
        assert!(hgrm.len() > 20);
        for (v_us, q) in &hgrm {
            let want = log.value_at_quantile(*q) as f64 / 1000.0;
            assert!(
                (v_us - want).abs() <= want * 2e-3 + 0.001,
                "row ({v_us}, {q}) vs {want}"
            );
        }
        let first_at = |q: f64| {
            hgrm.iter()
                .find(|(_, p)| *p >= q)
                .map(|(v, _)| *v)
                .expect("row")
        };
        assert!((first_at(0.5) - 5000.0).abs() <= 10.0);
        assert_eq!(hgrm.last().map(|r| r.1), Some(1.0));

        let (rows, overflows) =
            read_cyclictest(&std::fs::read_to_string(files.cyclictest()).expect("ct"));
        // 1..=999 µs land in buckets, the rest overflow.
        assert_eq!(overflows, 10_000 - 999);
        assert_eq!(rows.iter().map(|(_, c)| c).sum::<u64>(), 999);
        assert_eq!(rows[500], (500, 1));
        std::fs::remove_dir_all(&d).ok();
    }
}
