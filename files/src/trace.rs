//! `trace.csv` and the robots' `<role>.trace.csv`: the CSV writer of trace rows (the
//! columns are [`TraceLayout`]'s) and the off-loop sink the real-time loops hand
//! their rows to.

use crate::handoff::Handoff;
use std::io::Write;
use std::sync::mpsc;
use teleop_common::trace::TraceLayout;

/// Writes trace rows as CSV with Rust's shortest round-trip float format (`{}`'s
/// text, by [`crate::float_text`]), so that equal files mean bit-equal values.
pub struct TraceWriter<W: Write> {
    out: W,
    line: String,
    /// Each column's last value and its text.
    columns: Vec<FieldText>,
}

/// One column's last value and its text (`{}` of it): a value with the same bits
/// as the last is written from the text instead of being formatted again. Formatting
/// is most of what writing a trace costs, and most values repeat from one step to
/// the next (80 % of the robots' in a 200 s free-motion run, measured: arms at rest,
/// forces zero), while the text of a value depends on its bits alone.
#[derive(Debug, Clone)]
pub struct FieldText {
    bits: u64,
    text: String,
}

impl Default for FieldText {
    fn default() -> Self {
        FieldText {
            bits: 0.0_f64.to_bits(),
            text: "0".into(),
        }
    }
}

impl FieldText {
    /// `{}` of `v`.
    pub fn text(&mut self, v: f64) -> &str {
        if v.to_bits() != self.bits {
            self.bits = v.to_bits();
            self.text.clear();
            crate::float_text::push(&mut self.text, v);
        }
        &self.text
    }
}

impl<W: Write> TraceWriter<W> {
    /// Writes the header of `layout` to `out`.
    pub fn new(out: W, layout: &TraceLayout) -> std::io::Result<Self> {
        Self::with_header(out, &layout.header())
    }

    /// Writes `header` to `out`.
    pub fn with_header(mut out: W, header: &[String]) -> std::io::Result<Self> {
        writeln!(out, "{}", header.join(","))?;
        Ok(TraceWriter {
            out,
            line: String::with_capacity(32 * header.len()),
            columns: vec![FieldText::default(); header.len()],
        })
    }

    /// Writes one row.
    pub fn row(&mut self, row: &[f64]) -> std::io::Result<()> {
        self.line.clear();
        if self.columns.len() < row.len() {
            self.columns.resize(row.len(), FieldText::default());
        }
        for (i, (v, column)) in row.iter().zip(&mut self.columns).enumerate() {
            if i > 0 {
                self.line.push(',');
            }
            self.line.push_str(column.text(*v));
        }
        self.line.push('\n');
        self.out.write_all(self.line.as_bytes())
    }

    /// Pushes what is buffered to the sink.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }

    /// Flushes and returns the sink.
    pub fn finish(mut self) -> std::io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

/// Rows per block: a quarter of a second at 1 kHz, written and flushed as a whole, so
/// a process killed by SIGKILL loses at most its last half second or so.
const ROWS_PER_BLOCK: usize = 256;

/// Blocks in circulation in steady state: the loop's current one and the four spares
/// made at start (enough for one being written, one queued behind it and two ready
/// to swap in). Both channels are sized to hold all of them; see [`RowSink`].
const BLOCKS: usize = 5;

/// Rows handed from a real-time loop to a writer thread in fixed blocks, so the loop
/// never formats, writes or (in steady state) allocates: blocks come back to it
/// through a return channel once written.
///
/// Both channels are `sync_channel(BLOCKS)`: the array flavour, whose slots are
/// allocated once here (the unbounded `channel` allocates a block of slots every
/// 31 sends). The loop always holds its current block, so at most `BLOCKS - 1`
/// are anywhere else and either channel has room for all of them: in steady state
/// neither the loop's `try_send` nor the writer's is ever refused.
///
/// When the writer lags (a slow disk) and no spare has come back, the loop
/// allocates a fresh block rather than lose rows, as it always has. Only then can
/// more blocks exist than the channel holds, so the channel can fill; sizing it
/// never to be full would mean bounding those allocations, that is dropping rows.
/// Instead the loop never waits on it: a block the channel refuses waits in the
/// loop's backlog, in order, and is sent at the next hand-over (or, at the end, by
/// `finish`, which may wait). The writer drops a written block the return channel
/// has no room for: a surplus from the lag, freed off the loop, which brings the
/// circulation back to `BLOCKS`.
pub struct RowSink {
    width: usize,
    rows_per_block: usize,
    block: Vec<f64>,
    full: Handoff<Vec<f64>>,
    empty: mpsc::Receiver<Vec<f64>>,
    writer: Option<std::thread::JoinHandle<std::io::Result<()>>>,
    /// The file, renamed to `<file>.partial` when a write fails.
    path: Option<std::path::PathBuf>,
}

/// Renames `path` to `<path>.partial` after a write error, so that no reader takes
/// the rows before it for the whole trace; the error says where they are.
pub fn mark_partial(path: &std::path::Path, e: std::io::Error) -> std::io::Error {
    let mut partial = path.as_os_str().to_owned();
    partial.push(".partial");
    let partial = std::path::PathBuf::from(partial);
    let kept = match std::fs::rename(path, &partial) {
        Ok(()) => format!("the rows written before it are in {}", partial.display()),
        Err(r) => format!(
            "{} is cut short (renaming it to {} failed: {r})",
            path.display(),
            partial.display()
        ),
    };
    std::io::Error::new(e.kind(), format!("{e}; {kept}"))
}

impl RowSink {
    /// Starts a writer thread writing `header` and then the rows to `path`.
    pub fn create(path: &std::path::Path, header: &[String]) -> std::io::Result<Self> {
        Self::create_with_blocks(path, header, ROWS_PER_BLOCK)
    }

    /// As [`RowSink::create`], written and flushed every `rows_per_block` rows: a
    /// file of rare rows (one delivery per sampling interval) must not wait a block
    /// of a trace's size, which a killed process would lose.
    pub fn create_with_blocks(
        path: &std::path::Path,
        header: &[String],
        rows_per_block: usize,
    ) -> std::io::Result<Self> {
        let file = std::fs::File::create(path)?;
        let mut sink = Self::spawn(
            std::io::BufWriter::with_capacity(1 << 20, file),
            header,
            rows_per_block.max(1),
        )
        .map_err(|e| mark_partial(path, e))?;
        sink.path = Some(path.to_path_buf());
        Ok(sink)
    }

    /// Starts a writer thread writing `header` and then blocks of `rows_per_block`
    /// rows to `out`, flushing it after each block.
    fn spawn<W: Write + Send + 'static>(
        out: W,
        header: &[String],
        rows_per_block: usize,
    ) -> std::io::Result<Self> {
        let width = header.len();
        let mut w = TraceWriter::with_header(out, header)?;
        let (full_tx, full_rx) = mpsc::sync_channel::<Vec<f64>>(BLOCKS);
        let (empty_tx, empty_rx) = mpsc::sync_channel::<Vec<f64>>(BLOCKS);
        for _ in 1..BLOCKS {
            let _ = empty_tx.try_send(Vec::with_capacity(width * rows_per_block));
        }
        let writer = std::thread::Builder::new()
            .name("trace-writer".into())
            .spawn(move || -> std::io::Result<()> {
                crate::writer_started();
                for mut block in full_rx {
                    for row in block.chunks(width) {
                        w.row(row)?;
                    }
                    w.flush()?;
                    block.clear();
                    // Full: a surplus block from a lag, dropped here rather than on
                    // the loop. Disconnected: the loop has finished.
                    let _ = empty_tx.try_send(block);
                }
                w.finish().map(|_| ())
            })?;
        Ok(RowSink {
            width,
            rows_per_block,
            block: Vec::with_capacity(width * rows_per_block),
            full: Handoff::new(full_tx, BLOCKS),
            empty: empty_rx,
            writer: Some(writer),
            path: None,
        })
    }

    /// Queues one row (its length must be the header's).
    pub fn push(&mut self, row: &[f64]) {
        debug_assert_eq!(row.len(), self.width);
        self.block.extend_from_slice(row);
        if self.block.len() >= self.width * self.rows_per_block {
            self.hand_over();
        }
    }

    fn hand_over(&mut self) {
        let next = match self.empty.try_recv() {
            Ok(block) => block,
            // The writer lags: allocate rather than lose rows (off the steady state).
            Err(mpsc::TryRecvError::Empty) => Vec::with_capacity(self.width * self.rows_per_block),
            // The writer stopped on an I/O error, which `finish` reports: no more rows
            // can be written, so drop them and reuse the block.
            Err(mpsc::TryRecvError::Disconnected) => {
                self.block.clear();
                return;
            }
        };
        let full = std::mem::replace(&mut self.block, next);
        self.full.send(full);
    }

    /// Writes what is queued, stops the writer and reports its I/O result; after a
    /// write error the file is renamed `<file>.partial` (a full disk leaves a cut
    /// trace that must not pass for a whole one).
    pub fn finish(mut self) -> std::io::Result<()> {
        self.close()
    }

    fn close(&mut self) -> std::io::Result<()> {
        if !self.block.is_empty() {
            let last = std::mem::take(&mut self.block);
            self.full.push(last);
        }
        // Closing the channel ends the writer's loop.
        self.full.close();
        let result = match self.writer.take() {
            Some(h) => h
                .join()
                .unwrap_or_else(|_| Err(std::io::Error::other("trace writer panicked"))),
            None => Ok(()),
        };
        match (result, self.path.take()) {
            (Err(e), Some(path)) => Err(mark_partial(&path, e)),
            (r, _) => r,
        }
    }
}

impl Drop for RowSink {
    /// A sink dropped without `finish` (an early return) still writes its rows.
    fn drop(&mut self) {
        let _ = self.close();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::{Arc, Mutex};
    use std::time::Duration;

    /// An in-memory sink whose flush (once per block) takes `pause`, or fails.
    struct SlowSink {
        out: Arc<Mutex<Vec<u8>>>,
        pause: Duration,
        fail: bool,
    }

    impl Write for SlowSink {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.out.lock().expect("sink").extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            std::thread::sleep(self.pause);
            if self.fail {
                Err(std::io::Error::other("disk gone"))
            } else {
                Ok(())
            }
        }
    }

    fn header() -> Vec<String> {
        ["t", "q", "dq"].map(String::from).to_vec()
    }

    fn row(i: usize) -> [f64; 3] {
        [i as f64 * 1e-3, (i as f64).sin(), -(i as f64) / 7.0]
    }

    /// A value written from its column's last text reads as `{}` of it: the same
    /// bits give the same text, and any other bits (-0 after 0, one NaN after
    /// another, a value after a repeat) are formatted anew.
    #[test]
    fn repeated_values_are_written_as_formatted() {
        let rows: Vec<[f64; 3]> = vec![
            [0.0, -0.0, f64::NAN],
            [0.0, 0.0, f64::NAN],
            [-0.0, 0.1 + 0.2, -f64::NAN],
            [1e-300, 0.1 + 0.2, f64::INFINITY],
            [1e-300, 0.3, f64::NEG_INFINITY],
            [f64::MAX, 0.3, 5e-324],
            [f64::MAX, 0.3, 5e-324],
        ];
        let mut w = TraceWriter::with_header(Vec::new(), &header()).expect("header");
        let mut want = String::from("t,q,dq\n");
        for r in &rows {
            w.row(r).expect("row");
            want += &format!("{},{},{}\n", r[0], r[1], r[2]);
        }
        let got = w.finish().expect("finish");
        assert_eq!(String::from_utf8(got).expect("utf-8"), want);
    }

    /// With a writer far slower than the loop, 500 blocks go through a channel of
    /// five: the channel fills, blocks wait in the backlog, and every row still
    /// reaches the file once, in order, exactly as `TraceWriter` writes it.
    #[test]
    fn lagging_writer_loses_no_row_and_keeps_the_order() {
        let out = Arc::new(Mutex::new(Vec::new()));
        let sink = SlowSink {
            out: out.clone(),
            pause: Duration::from_millis(2),
            fail: false,
        };
        let mut rows = RowSink::spawn(sink, &header(), 2).expect("sink");
        let mut most_waiting = 0;
        for i in 0..1000 {
            rows.push(&row(i));
            most_waiting = most_waiting.max(rows.full.backlog());
        }
        rows.push(&row(1000));
        assert!(most_waiting > 0, "the channel never filled");
        rows.finish().expect("finish");

        let mut want = TraceWriter::with_header(Vec::new(), &header()).expect("header");
        for i in 0..=1000 {
            want.row(&row(i)).expect("row");
        }
        let want = want.finish().expect("finish");
        let got = out.lock().expect("sink").clone();
        assert_eq!(String::from_utf8(got), String::from_utf8(want));
    }

    /// Once the writer has stopped on an I/O error the loop neither waits nor
    /// piles up rows: the backlog stays empty, the block is reused, and `finish`
    /// reports the error.
    #[test]
    fn dead_writer_neither_blocks_nor_grows_the_loop() {
        let sink = SlowSink {
            out: Arc::new(Mutex::new(Vec::new())),
            pause: Duration::ZERO,
            fail: true,
        };
        let mut rows = RowSink::spawn(sink, &header(), 2).expect("sink");
        rows.push(&row(0));
        rows.push(&row(1));
        while !rows.writer.as_ref().is_some_and(|w| w.is_finished()) {
            std::thread::sleep(Duration::from_millis(1));
        }
        for i in 2..10_000 {
            rows.push(&row(i));
        }
        assert!(rows.full.backlog() == 0);
        assert_eq!(rows.block.capacity(), 3 * 2);
        let err = rows.finish().expect_err("the writer failed");
        assert_eq!(err.to_string(), "disk gone");
    }
}
