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
//!
//! Both channels are `sync_channel(SETS)`: the array flavour, whose slots are
//! allocated once at start (the unbounded `channel` allocates a block of slots every
//! 31 sends). `SETS` is every set in circulation in steady state: the loop's
//! current one and two spares (one being written, one ready to swap in). The loop
//! always holds its current set, so at most `SETS - 1` are anywhere else and either
//! channel has room for all of them: in steady state no `try_send` is refused.
//!
//! When the writer lags by more than the spares (a stalled disk), the loop
//! allocates a fresh set rather than lose an interval, as it always has. Only then
//! can more sets exist than the channel holds, so the channel can fill; sizing it
//! never to be full would mean bounding those allocations, that is dropping
//! intervals (merging them instead would change the `.hlog`). So the loop never
//! waits on it: an interval the channel refuses waits in the loop's backlog, in
//! order, and is sent at the next hand-over (or, at the end, by `finish`, which
//! may wait). The writer drops an emptied set the return channel has no room for:
//! a surplus from the lag, freed off the loop, which brings the circulation back to
//! `SETS`.
//!
//! The live view (`teleop top`) wants each second's wake-up percentiles: the writer
//! thread computes them from the interval it was handed ([`IntervalFigures`]) and
//! leaves them in a slot the loop polls with one atomic load per step
//! ([`JitterRecorder::fresh_figures`]), so the loop never walks a histogram.

use hdrhistogram::Histogram;
use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
use std::io::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use teleop_files::handoff::Handoff;
use teleop_files::hdr::{
    INTERVAL_NS, LatencyFiles, LatencySummary, MAX_NS, histogram, write_cyclictest, write_hgrm,
};

/// Sets of histograms in circulation in steady state: the loop's current one and two
/// spares; both channels hold this many (see the module documentation).
const SETS: usize = 3;

/// One closed interval: its start (CLOCK_MONOTONIC ns) and its histograms.
type Interval = (i64, Vec<Histogram<u64>>);

/// One metric's figures over one closed interval, for the live view.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IntervalFigures {
    /// The interval, counted from the recorder's start (0 the first second).
    pub interval: u64,
    /// Values recorded in it.
    pub count: u64,
    /// Median (ns; 0 when `count` is 0).
    pub p50_ns: i64,
    /// 99th percentile (ns).
    pub p99_ns: i64,
    /// Largest (ns).
    pub max_ns: i64,
}

impl IntervalFigures {
    fn of(interval: u64, h: &Histogram<u64>) -> Self {
        let ns = |v: u64| v.min(i64::MAX as u64) as i64;
        IntervalFigures {
            interval,
            count: h.len(),
            p50_ns: ns(h.value_at_quantile(0.5)),
            p99_ns: ns(h.value_at_quantile(0.99)),
            max_ns: ns(h.max()),
        }
    }
}

/// Where the writer leaves the watched metric's latest figures: `seq` counts them,
/// so the loop knows with one load whether there is news.
#[derive(Default)]
struct FigureSlot {
    seq: AtomicU64,
    figures: Mutex<Option<IntervalFigures>>,
}

/// Records the metrics of one loop; see the module documentation.
pub struct JitterRecorder {
    names: Vec<&'static str>,
    current: Vec<Histogram<u64>>,
    interval_start_ns: i64,
    full: Handoff<Interval>,
    empty: mpsc::Receiver<Vec<Histogram<u64>>>,
    writer: Option<std::thread::JoinHandle<std::io::Result<Vec<LatencySummary>>>>,
    /// The watched metric's figures, from the writer.
    slot: Arc<FigureSlot>,
    /// The last `slot.seq` taken.
    seen: u64,
}

impl JitterRecorder {
    /// A recorder of `names` starting its first interval at `start_ns`
    /// (CLOCK_MONOTONIC), writing to `files`.
    pub fn new(
        names: &[&'static str],
        start_ns: i64,
        files: LatencyFiles,
    ) -> std::io::Result<Self> {
        let log_file = std::fs::File::create(files.hlog())?;
        Self::spawn(names, start_ns, files, std::io::BufWriter::new(log_file))
    }

    /// A recorder whose interval log goes to `log` (the rest to `files`).
    fn spawn<W: Write + Send + 'static>(
        names: &[&'static str],
        start_ns: i64,
        files: LatencyFiles,
        log: W,
    ) -> std::io::Result<Self> {
        let (full_tx, full_rx) = mpsc::sync_channel::<Interval>(SETS);
        let (empty_tx, empty_rx) = mpsc::sync_channel::<Vec<Histogram<u64>>>(SETS);
        let set = || names.iter().map(|_| histogram()).collect::<Vec<_>>();
        for _ in 1..SETS {
            let _ = empty_tx.try_send(set());
        }
        let metric_names: Vec<&'static str> = names.to_vec();
        let slot = Arc::new(FigureSlot::default());
        let watched = (names.iter().position(|n| *n == "wake"), slot.clone());
        let writer = std::thread::Builder::new()
            .name("jitter-writer".into())
            .spawn(move || {
                teleop_files::writer_started();
                write_loop(
                    metric_names,
                    files,
                    log,
                    start_ns,
                    full_rx,
                    empty_tx,
                    watched,
                )
            })?;
        Ok(JitterRecorder {
            names: names.to_vec(),
            current: set(),
            interval_start_ns: start_ns,
            full: Handoff::new(full_tx, SETS),
            empty: empty_rx,
            writer: Some(writer),
            slot,
            seen: 0,
        })
    }

    /// The wake-up metric's figures over the last interval the writer has taken, once
    /// each: one atomic load when there is nothing new (every step), a lock the
    /// writer holds for a copy when there is (once a second; if it is held right
    /// then, the figures wait for the next step).
    pub fn fresh_figures(&mut self) -> Option<IntervalFigures> {
        let seq = self.slot.seq.load(Ordering::Acquire);
        if seq == self.seen {
            return None;
        }
        let figures = *self.slot.figures.try_lock().ok()?;
        self.seen = seq;
        figures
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
            Err(mpsc::TryRecvError::Empty) => self.names.iter().map(|_| histogram()).collect(),
            // The writer stopped on an I/O error, which `finish` reports: no more
            // intervals can be written, so drop this one and reuse its set.
            Err(mpsc::TryRecvError::Disconnected) => {
                self.current.iter_mut().for_each(Histogram::reset);
                self.interval_start_ns = now_ns;
                return;
            }
        };
        let done = std::mem::replace(&mut self.current, next);
        self.full.send((self.interval_start_ns, done));
        self.interval_start_ns = now_ns;
    }

    /// Closes the last interval, writes every file and returns each metric's summary
    /// (in the order of `names`).
    pub fn finish(mut self, now_ns: i64) -> std::io::Result<Vec<(&'static str, LatencySummary)>> {
        self.hand_over(now_ns);
        // Closing the channel ends the writer's loop.
        self.full.close();
        let summaries = match self.writer.take() {
            Some(h) => h
                .join()
                .unwrap_or_else(|_| Err(std::io::Error::other("jitter writer panicked")))?,
            None => Vec::new(),
        };
        Ok(self.names.iter().copied().zip(summaries).collect())
    }
}

fn write_loop<W: Write>(
    names: Vec<&'static str>,
    files: LatencyFiles,
    mut out: W,
    start_ns: i64,
    full: mpsc::Receiver<Interval>,
    empty: mpsc::SyncSender<Vec<Histogram<u64>>>,
    (watched, slot): (Option<usize>, Arc<FigureSlot>),
) -> std::io::Result<Vec<LatencySummary>> {
    let mut totals: Vec<Histogram<u64>> = names.iter().map(|_| histogram()).collect();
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
            if let Some(h) = watched.and_then(|i| set.get(i)) {
                let interval = (start.as_nanos() / INTERVAL_NS as u128) as u64;
                // Computed before the lock: the loop's `try_lock` finds it held only
                // for the copy.
                let figures = IntervalFigures::of(interval, h);
                if let Ok(mut f) = slot.figures.lock() {
                    *f = Some(figures);
                }
                slot.seq.fetch_add(1, Ordering::Release);
            }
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
            // Full: a surplus set from a lag, dropped here rather than on the loop.
            // Disconnected: the loop has finished.
            let _ = empty.try_send(set);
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
    use std::sync::{Arc, Mutex};
    use teleop_files::hdr::{read_cyclictest, read_hgrm, read_hlog};

    /// An in-memory log whose first write waits until `gate`'s sender is dropped: a
    /// writer thread stalled from its very start.
    struct GatedLog {
        gate: Option<mpsc::Receiver<()>>,
        out: Arc<Mutex<Vec<u8>>>,
    }

    impl Write for GatedLog {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            if let Some(gate) = self.gate.take() {
                // Err once the test drops the sender: the gate opens.
                let _ = gate.recv();
            }
            self.out.lock().expect("log").extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    /// A channel of three refuses the fourth item and the loop does not wait: the
    /// rest wait in the backlog, drain as room appears, and `close` delivers every
    /// item once, in order.
    #[test]
    fn handoff_never_waits_and_keeps_the_order() {
        let (tx, rx) = mpsc::sync_channel(SETS);
        let mut h = Handoff::new(tx, SETS);
        for i in 0..10 {
            h.send(i);
        }
        assert_eq!(h.backlog(), 10 - SETS);
        let mut got: Vec<i32> = vec![rx.recv().expect("0"), rx.recv().expect("1")];
        h.send(10);
        assert_eq!(h.backlog(), 11 - SETS - 2);
        let closer = std::thread::spawn(move || h.close());
        got.extend(rx.iter());
        closer.join().expect("close");
        assert_eq!(got, (0..=10).collect::<Vec<_>>());
    }

    /// With the writer stalled, 20 one-second intervals go into a channel of three:
    /// the loop allocates fresh sets and queues 17 intervals in its backlog, and once
    /// the writer resumes every interval is in the `.hlog`, once, in order, with its
    /// own value.
    #[test]
    fn stalled_writer_loses_no_interval_and_keeps_the_order() {
        let d = dir("stall");
        let files = LatencyFiles {
            dir: d.clone(),
            role: "test".into(),
        };
        let (open, gate) = mpsc::channel::<()>();
        let out = Arc::new(Mutex::new(Vec::new()));
        let log = GatedLog {
            gate: Some(gate),
            out: out.clone(),
        };
        let mut r = JitterRecorder::spawn(&["wake"], 0, files, log).expect("recorder");
        for k in 0..20i64 {
            r.record(0, 100 + k);
            r.tick((k + 1) * INTERVAL_NS);
        }
        assert_eq!(r.full.backlog(), 20 - SETS);
        r.record(0, 120);
        drop(open);
        let summaries = r.finish(21 * INTERVAL_NS).expect("finish");
        assert_eq!(summaries[0].1.count, 21);

        use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
        let bytes = out.lock().expect("log").clone();
        let intervals: Vec<(u64, f64)> = IntervalLogIterator::new(&bytes)
            .filter_map(|e| match e.expect("entry") {
                LogEntry::Interval(i) => Some((i.start_timestamp().as_secs(), i.max())),
                _ => None,
            })
            .collect();
        let want: Vec<(u64, f64)> = (0..=20).map(|k| (k, 100.0 + k as f64)).collect();
        assert_eq!(intervals, want);
        std::fs::remove_dir_all(&d).ok();
    }

    /// The writer leaves each closed interval's wake-up median, p99 and max for the
    /// loop, which takes each interval's figures once; an interval without wake-ups
    /// says so by its count.
    #[test]
    fn each_closed_interval_leaves_its_wake_figures_once() {
        let d = dir("figures");
        let files = LatencyFiles {
            dir: d.clone(),
            role: "test".into(),
        };
        let mut r = JitterRecorder::new(&["exec", "wake"], 0, files).expect("recorder");
        assert_eq!(r.fresh_figures(), None);
        for us in 1..=100i64 {
            r.record(1, us * 1000);
            r.record(0, 7);
        }
        r.tick(INTERVAL_NS);
        let wait_for = |r: &mut JitterRecorder| {
            for _ in 0..2000 {
                if let Some(f) = r.fresh_figures() {
                    return f;
                }
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            panic!("the writer left no figures");
        };
        let f = wait_for(&mut r);
        let within = |got: i64, want: i64| (got - want).abs() <= want / 500;
        assert_eq!((f.interval, f.count), (0, 100));
        assert!(within(f.p50_ns, 50_000), "{f:?}");
        assert!(within(f.p99_ns, 99_000), "{f:?}");
        assert!(within(f.max_ns, 100_000), "{f:?}");
        assert_eq!(r.fresh_figures(), None);
        r.tick(2 * INTERVAL_NS);
        let f = wait_for(&mut r);
        assert_eq!((f.interval, f.count), (1, 0));
        r.finish(2 * INTERVAL_NS + 1).expect("finish");
        std::fs::remove_dir_all(&d).ok();
    }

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
