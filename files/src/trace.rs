//! `trace.csv` and the robots' `<role>.trace.csv`: the CSV writer of trace rows (the
//! columns are [`TraceLayout`]'s) and the off-loop sink the real-time loops hand
//! their rows to.

use std::fmt::Write as _;
use std::io::Write;
use teleop_common::trace::TraceLayout;

/// Writes trace rows as CSV with Rust's shortest round-trip float format, so that
/// equal files mean bit-equal values.
pub struct TraceWriter<W: Write> {
    out: W,
    line: String,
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
        })
    }

    /// Writes one row.
    pub fn row(&mut self, row: &[f64]) -> std::io::Result<()> {
        self.line.clear();
        for (i, v) in row.iter().enumerate() {
            if i > 0 {
                self.line.push(',');
            }
            // Writing to a String cannot fail.
            let _ = write!(self.line, "{v}");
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

/// Rows handed from a real-time loop to a writer thread in fixed blocks, so the loop
/// never formats, writes or (in steady state) allocates: blocks come back to it
/// through a return channel once written.
pub struct RowSink {
    width: usize,
    rows_per_block: usize,
    block: Vec<f64>,
    full: std::sync::mpsc::Sender<Vec<f64>>,
    empty: std::sync::mpsc::Receiver<Vec<f64>>,
    writer: Option<std::thread::JoinHandle<std::io::Result<()>>>,
}

impl RowSink {
    /// Starts a writer thread writing `header` and then the rows to `path`.
    pub fn create(path: &std::path::Path, header: &[String]) -> std::io::Result<Self> {
        let width = header.len();
        // A block is a quarter of a second at 1 kHz, written and flushed as a whole:
        // a process killed by SIGKILL loses at most its last half second or so.
        let rows_per_block = 256;
        let file = std::fs::File::create(path)?;
        let mut w =
            TraceWriter::with_header(std::io::BufWriter::with_capacity(1 << 20, file), header)?;
        let (full_tx, full_rx) = std::sync::mpsc::channel::<Vec<f64>>();
        let (empty_tx, empty_rx) = std::sync::mpsc::channel::<Vec<f64>>();
        for _ in 0..4 {
            let _ = empty_tx.send(Vec::with_capacity(width * rows_per_block));
        }
        let writer = std::thread::Builder::new()
            .name("trace-writer".into())
            .spawn(move || -> std::io::Result<()> {
                for mut block in full_rx {
                    for row in block.chunks(width) {
                        w.row(row)?;
                    }
                    w.flush()?;
                    block.clear();
                    // The loop may have finished; a dropped receiver is fine.
                    let _ = empty_tx.send(block);
                }
                w.finish().map(|_| ())
            })?;
        Ok(RowSink {
            width,
            rows_per_block,
            block: Vec::with_capacity(width * rows_per_block),
            full: full_tx,
            empty: empty_rx,
            writer: Some(writer),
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
        let next = self
            .empty
            .try_recv()
            .unwrap_or_else(|_| Vec::with_capacity(self.width * self.rows_per_block));
        let full = std::mem::replace(&mut self.block, next);
        // If the writer died its error is reported by `finish`.
        let _ = self.full.send(full);
    }

    /// Writes what is queued, stops the writer and reports its I/O result.
    pub fn finish(mut self) -> std::io::Result<()> {
        self.close()
    }

    fn close(&mut self) -> std::io::Result<()> {
        if !self.block.is_empty() {
            self.hand_over();
        }
        // Closing the channel ends the writer's loop.
        let (dead_tx, _) = std::sync::mpsc::channel();
        drop(std::mem::replace(&mut self.full, dead_tx));
        match self.writer.take() {
            Some(h) => h
                .join()
                .unwrap_or_else(|_| Err(std::io::Error::other("trace writer panicked"))),
            None => Ok(()),
        }
    }
}

impl Drop for RowSink {
    /// A sink dropped without `finish` (an early return) still writes its rows.
    fn drop(&mut self) {
        let _ = self.close();
    }
}
