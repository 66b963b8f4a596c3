//! The robots' traces as `teleop merge` reads them: each on a reader thread of its
//! own that parses its lines a batch ahead ([`TraceSource`]), a robot's first
//! process's and its restarts' one after the other ([`RobotTraces`]).

use std::fs;
use std::io::{BufRead, BufReader};
use std::sync::mpsc;
use teleop_cli::CliError;
use teleop_common::trace::TraceLayout;
use teleop_files::run_dir::RunDir;
#[cfg(doc)]
use teleop_files::trace::FieldText;

/// One robot process's trace, read line by line in step with the others so that a
/// long run is merged without holding any trace in memory. Its lines are read and
/// parsed on a thread of its own ([`read_rows`]), a batch of rows ahead of the
/// merge, which then only places and copies them: on 2 cores the parsing and the
/// writing of the merged rows overlap.
pub(super) struct TraceSource {
    /// File name inside the run directory (for messages and `incomplete`).
    pub(super) name: String,
    /// `None` once the file is missing, has ended or has failed.
    pub(super) feed: Option<Feed>,
    /// Where the block's columns go in the full row (the `t` column excluded).
    pub(super) offset: usize,
    /// Rows read successfully.
    pub(super) rows: usize,
    /// Why the file ended before the merge needed it to, if it did.
    pub(super) problem: Option<String>,
    /// Fields per line, `t` included.
    width: usize,
}

/// The rows a trace's reader thread hands over.
pub(super) struct Feed {
    rows: mpsc::Receiver<Batch>,
    /// Batches taken, for the reader to fill again.
    spent: mpsc::SyncSender<Batch>,
    /// The batch being taken.
    batch: Batch,
    /// Its row after the current one.
    next: usize,
}

/// Rows per batch: a reader thread is woken once per this many.
const BATCH_ROWS: usize = 512;

/// A run of parsed rows of one trace, and how the trace went on after them.
#[derive(Default)]
struct Batch {
    /// Each row's fields (`t`, then the block), row after row. A field the merge
    /// only needs to know finite (see [`Field::Finite`]) holds 0 when it is.
    values: Vec<f64>,
    /// Each row's block as the robot wrote it (everything after `t,`), one after
    /// the other; `ends` says where each ends.
    text: String,
    ends: Vec<usize>,
    /// After the last row: `Some(None)` the file ended there cleanly, `Some(Some(why))`
    /// it failed there; `None` more rows follow.
    end: Option<Option<String>>,
}

impl Batch {
    fn clear(&mut self) {
        self.values.clear();
        self.text.clear();
        self.ends.clear();
        self.end = None;
    }
}

/// What the merge needs of one field of a robot's row.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Field {
    /// Its value: `t` (to place the row), q (for e_i), q̇ and f (for the summary).
    Value,
    /// Only whether it is a number and whether it is finite (the summary's bound on
    /// non-finite states): τ and p.
    Finite,
}

/// What reading the next row of a trace gave.
pub(super) enum Next {
    Row,
    End,
}

impl TraceSource {
    /// Opens `name` and checks its header against `expected`. A missing or empty file
    /// (a process that died before writing) is a short file, not an error; a complete
    /// header naming other columns means the file belongs to another scenario.
    pub(super) fn open(
        dir: &RunDir,
        name: String,
        expected: &[String],
        offset: usize,
        layout: &TraceLayout,
    ) -> Result<Self, CliError> {
        let path = dir.file(&name);
        let dof = layout.dof;
        // `t`, then the block: q, q̇, τ, f (dof each), p.
        let fields: Vec<Field> = (0..expected.len())
            .map(|i| match i.checked_sub(1) {
                Some(b) if (2 * dof..3 * dof).contains(&b) || b >= 4 * dof => Field::Finite,
                _ => Field::Value,
            })
            .collect();
        let mut src = TraceSource {
            name,
            feed: None,
            offset,
            rows: 0,
            problem: None,
            width: expected.len(),
        };
        let file = match fs::File::open(&path) {
            Ok(f) => f,
            Err(e) => {
                src.problem = Some(format!("cannot open: {e}"));
                return Ok(src);
            }
        };
        let mut reader = BufReader::with_capacity(1 << 18, file);
        let mut header = String::new();
        match read_full_line(&mut reader, &mut header) {
            Err(e) => src.problem = Some(format!("cannot read: {e}")),
            Ok(false) => src.problem = Some("no header: the file is empty or cut off".into()),
            Ok(true) => {
                let found: Vec<&str> = header.split(',').collect();
                if found != expected {
                    return Err(CliError::BadInput(format!(
                        "{}: {}",
                        path.display(),
                        header_mismatch(expected, &found)
                    )));
                }
                let (tx, rows) = mpsc::sync_channel(2);
                let (spent, back) = mpsc::sync_channel(3);
                let reader = std::thread::Builder::new()
                    .name("trace-reader".into())
                    .spawn(move || read_rows(reader, &fields, &tx, &back));
                match reader {
                    Ok(_) => {
                        src.feed = Some(Feed {
                            rows,
                            spent,
                            batch: Batch::default(),
                            next: 0,
                        })
                    }
                    Err(e) => src.problem = Some(format!("cannot start its reader: {e}")),
                }
            }
        }
        Ok(src)
    }

    /// Moves on to the next row, or records why there is none.
    pub(super) fn next(&mut self) -> Next {
        let Some(feed) = self.feed.as_mut() else {
            return Next::End;
        };
        loop {
            if feed.next < feed.batch.ends.len() {
                feed.next += 1;
                self.rows += 1;
                return Next::Row;
            }
            if let Some(end) = feed.batch.end.take() {
                self.feed = None;
                if let Some(why) = end {
                    self.fail(why);
                }
                return Next::End;
            }
            let Ok(batch) = feed.rows.recv() else {
                self.fail("its reader stopped".into());
                return Next::End;
            };
            let spent = std::mem::replace(&mut feed.batch, batch);
            // Full: the reader has batches enough, this one is dropped.
            let _ = feed.spent.try_send(spent);
            feed.next = 0;
        }
    }

    /// The current row's fields: `t`, then the block.
    pub(super) fn values(&self) -> &[f64] {
        match &self.feed {
            Some(f) if f.next > 0 => &f.batch.values[(f.next - 1) * self.width..][..self.width],
            _ => &[],
        }
    }

    /// The current row's `t`.
    fn t(&self) -> f64 {
        self.values().first().copied().unwrap_or(f64::NAN)
    }

    /// The current row's block as the robot wrote it (everything after `t,`).
    pub(super) fn block_text(&self) -> &str {
        match &self.feed {
            Some(f) if f.next > 0 => {
                let from = match f.next {
                    1 => 0,
                    n => f.batch.ends[n - 2],
                };
                &f.batch.text[from..f.batch.ends[f.next - 1]]
            }
            _ => "",
        }
    }

    /// Stops reading this file and records why.
    fn fail(&mut self, why: String) {
        // Dropping the feed ends its reader at its next hand-over.
        self.feed = None;
        self.problem.get_or_insert(why);
    }

    /// Reads (and discards) what is left, so a short file reports how short it is
    /// even when another file ended first.
    pub(super) fn count_rest(&mut self) {
        while let Next::Row = self.next() {}
    }
}

/// A trace's reader thread: reads and parses the lines after the header, hands them
/// over [`BATCH_ROWS`] at a time, and ends after the batch that says how the file
/// ended, or once the merge no longer takes its rows.
fn read_rows(
    mut reader: BufReader<fs::File>,
    fields: &[Field],
    rows: &mpsc::SyncSender<Batch>,
    spent: &mpsc::Receiver<Batch>,
) {
    let width = fields.len();
    let mut lines = Lines::default();
    let mut values = vec![0.0; width];
    let mut read = 0;
    loop {
        let mut batch = spent.try_recv().unwrap_or_else(|_| Batch {
            values: Vec::with_capacity(width * BATCH_ROWS),
            text: String::with_capacity(lines.line.len() * BATCH_ROWS),
            ends: Vec::with_capacity(BATCH_ROWS),
            end: None,
        });
        batch.clear();
        while batch.ends.len() < BATCH_ROWS && batch.end.is_none() {
            let line_no = read + 2;
            lines.advance();
            let row = match read_full_line(&mut reader, &mut lines.line) {
                Err(e) => Err(Some(format!("cannot read line {line_no}: {e}"))),
                Ok(false) if lines.line.is_empty() => Err(None),
                Ok(false) => Err(Some(format!(
                    "line {line_no} is cut off (no end of line): the process stopped mid-write"
                ))),
                Ok(true) => lines.parse(fields, line_no, &mut values).map_err(Some),
            };
            match row {
                Ok(start) => {
                    batch.values.extend_from_slice(&values);
                    batch.text.push_str(&lines.line[start..]);
                    batch.ends.push(batch.text.len());
                    read += 1;
                }
                Err(end) => batch.end = Some(end),
            }
        }
        let last = batch.end.is_some();
        if rows.send(batch).is_err() || last {
            return;
        }
    }
}

/// One robot's traces: its first process's, then each restart's (`<role>.r<n>`), in
/// order. A restart begins at a later step than its predecessor ended, so between the
/// two the robot has no row: a gap.
pub(super) struct RobotTraces {
    pub(super) parts: Vec<TraceSource>,
    pub(super) current: usize,
    /// The `t` of a row read ahead of its step (the first row after a gap), held in
    /// the current part.
    pub(super) pending: Option<f64>,
}

impl RobotTraces {
    /// This robot's row for time `t`, if it has one: `None` in a gap, or once every
    /// part has ended.
    pub(super) fn take(&mut self, t: f64) -> Option<&TraceSource> {
        loop {
            let part = self.parts.get_mut(self.current)?;
            if self.pending.is_none() {
                match part.next() {
                    Next::Row => self.pending = Some(part.t()),
                    Next::End => {
                        self.current += 1;
                        continue;
                    }
                }
            }
            let Some(tt) = self.pending else {
                continue;
            };
            if tt.to_bits() == t.to_bits() {
                self.pending = None;
                return self.parts.get(self.current);
            }
            if tt > t {
                return None;
            }
            // Earlier than the step we are at: the row is out of place.
            part.rows -= 1;
            let why = format!("line {}: t = {tt} where step is at t = {t}", part.rows + 2);
            part.fail(why);
            self.pending = None;
            self.current += 1;
        }
    }

    /// Whether every part has ended.
    pub(super) fn exhausted(&self) -> bool {
        self.current >= self.parts.len()
    }

    /// Rows read from every part.
    pub(super) fn rows(&self) -> usize {
        self.parts.iter().map(|p| p.rows).sum()
    }
}

/// Reads one line without its end of line; true if it was complete. A crashed writer
/// can leave a last line cut anywhere, even inside a number that still parses, so
/// only a line ending in `\n` is trusted.
fn read_full_line(r: &mut impl BufRead, line: &mut String) -> std::io::Result<bool> {
    teleop_files::run_dir::read_line(r, line)
}

/// A robot's line split into its fields, and the line before it: a field whose text
/// is the same as the line before's keeps the value parsed then (most do, see
/// [`FieldText`]).
#[derive(Default)]
struct Lines {
    line: String,
    /// Each field's byte range in `line`.
    spans: Vec<(usize, usize)>,
    prev: String,
    prev_spans: Vec<(usize, usize)>,
    /// The commas of `line`.
    commas: Vec<usize>,
}

impl Lines {
    /// Makes the current line the one before, for the next to be read into `line`.
    fn advance(&mut self) {
        std::mem::swap(&mut self.line, &mut self.prev);
        std::mem::swap(&mut self.spans, &mut self.prev_spans);
    }

    /// Parses `line`, a CSV line of exactly `fields.len()` numbers, into `values`,
    /// which hold the line before's: a [`Field::Finite`] field as 0 when it is a
    /// plain finite decimal, else as its value. Returns where the second field
    /// starts.
    fn parse(
        &mut self,
        fields: &[Field],
        line_no: usize,
        values: &mut [f64],
    ) -> Result<usize, String> {
        let width = fields.len();
        let line = self.line.as_str();
        self.commas.clear();
        comma_offsets(line.as_bytes(), &mut self.commas);
        let total = self.commas.len() + 1;
        self.spans.clear();
        let mut from = 0;
        for (i, &to) in self
            .commas
            .iter()
            .chain([&line.len()])
            .enumerate()
            .take(width)
        {
            // A comma is ASCII: the pieces between commas are `str`s.
            let field = &line[from..to];
            self.spans.push((from, to));
            from = to + 1;
            let same = self
                .prev_spans
                .get(i)
                .is_some_and(|&(a, b)| self.prev.as_bytes()[a..b] == *field.as_bytes());
            if same {
                continue;
            }
            let v = match fields[i] {
                Field::Finite if plain_finite(field.as_bytes()) => Some(0.0),
                _ => field.parse::<f64>().ok(),
            };
            values[i] = v.ok_or_else(|| {
                format!("line {line_no}, field {}: `{field}` is not a number", i + 1)
            })?;
        }
        if total != width {
            return Err(format!(
                "line {line_no} has {total} fields, expected {width}"
            ));
        }
        Ok(self.spans.get(1).map_or(line.len(), |&(a, _)| a))
    }
}

/// Pushes the byte offset of every comma of `s` onto `out`, eight bytes at a time:
/// a robot's trace is mostly short fields, and finding their ends byte by byte was
/// a fifth of the merge's time.
fn comma_offsets(s: &[u8], out: &mut Vec<usize>) {
    const ONES: u64 = 0x0101_0101_0101_0101;
    const LOW7: u64 = 0x7f7f_7f7f_7f7f_7f7f;
    let (words, rest) = s.as_chunks::<8>();
    for (w, word) in words.iter().enumerate() {
        let v = u64::from_le_bytes(*word) ^ (ONES * u64::from(b','));
        // The high bit of every byte of v that is zero, and only of those: the low
        // seven bits are added without a carry out of their byte.
        let mut zeros = !(((v & LOW7) + LOW7) | v | LOW7);
        while zeros != 0 {
            out.push(8 * w + (zeros.trailing_zeros() / 8) as usize);
            zeros &= zeros - 1;
        }
    }
    let base = 8 * words.len();
    out.extend(
        rest.iter()
            .enumerate()
            .filter(|(_, b)| **b == b',')
            .map(|(i, _)| base + i),
    );
}

/// Whether `s` is a plain decimal, `-?d+(.d+)?` with at most 308 integer digits: a
/// number that `str::parse::<f64>` reads as finite (under 10^308), known without
/// computing it. `{}` writes every finite f64 so.
fn plain_finite(s: &[u8]) -> bool {
    let s = s.strip_prefix(b"-").unwrap_or(s);
    let int = s.iter().take_while(|b| b.is_ascii_digit()).count();
    if int == 0 || int > 308 {
        return false;
    }
    match &s[int..] {
        [] => true,
        [b'.', frac @ ..] => !frac.is_empty() && frac.iter().all(u8::is_ascii_digit),
        _ => false,
    }
}

/// Says where a header departs from the expected one.
fn header_mismatch(expected: &[String], found: &[&str]) -> String {
    let first = expected
        .iter()
        .zip(found)
        .position(|(e, f)| e != f)
        .unwrap_or(expected.len().min(found.len()));
    let at = |v: Option<&str>| v.map_or("nothing".to_string(), |s| format!("`{s}`"));
    format!(
        "the header does not match the scenario ({} columns expected, {} found; column {} is {} where {} was expected)",
        expected.len(),
        found.len(),
        first + 1,
        at(found.get(first).copied()),
        at(expected.get(first).map(String::as_str)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Parses `text` as the next line of `lines`.
    fn parse(
        lines: &mut Lines,
        text: &str,
        fields: &[Field],
        values: &mut [f64],
    ) -> Result<usize, String> {
        lines.advance();
        lines.line = text.to_string();
        lines.parse(fields, 2, values)
    }

    #[test]
    fn fields_round_trip_the_exact_bits() {
        for v in [0.1 + 0.2, -0.0, 1e-300, f64::MAX, 5e-324, -1.0 / 3.0] {
            let text = format!("{v}");
            let mut got = [0.0];
            parse(&mut Lines::default(), &text, &[Field::Value], &mut got).expect("parses");
            assert_eq!(got[0].to_bits(), v.to_bits(), "{text}");
        }
    }

    #[test]
    fn fields_count_is_checked() {
        let two = [Field::Value, Field::Finite];
        let mut v = [0.0; 2];
        let mut lines = Lines::default();
        assert!(parse(&mut lines, "1,2,3", &two, &mut v).is_err());
        assert!(parse(&mut lines, "1", &two, &mut v).is_err());
        assert!(parse(&mut lines, "1,x", &two, &mut v).is_err());
        assert_eq!(parse(&mut lines, "1,2", &two, &mut v), Ok(2));
        assert_eq!(parse(&mut lines, "10,-2.5", &two, &mut v), Ok(3));
    }

    /// A field the merge only checks is 0 when finite and its value otherwise; a
    /// field whose text repeats the line before's keeps that line's value; anything
    /// else is parsed, or refused when it is no number.
    #[test]
    fn finite_fields_and_repeated_text() {
        let fields = [Field::Value, Field::Finite, Field::Finite];
        let mut v = [0.0; 3];
        let mut lines = Lines::default();
        parse(&mut lines, "0.5,-12.25,NaN", &fields, &mut v).expect("parses");
        assert_eq!(v[..2], [0.5, 0.0]);
        assert!(v[2].is_nan());
        parse(&mut lines, "0.5,inf,1e400", &fields, &mut v).expect("parses");
        assert_eq!(v, [0.5, f64::INFINITY, f64::INFINITY]);
        // A plain decimal of 309 digits may be past f64::MAX: parsed, not assumed.
        let big = "9".repeat(309);
        parse(&mut lines, &format!("0.25,{big},7"), &fields, &mut v).expect("parses");
        assert_eq!(v, [0.25, f64::INFINITY, 0.0]);
        let e = parse(&mut lines, "0.25,1.5.1,7", &fields, &mut v).expect_err("no number");
        assert_eq!(e, "line 2, field 2: `1.5.1` is not a number");
        for bad in ["", "-", "1.", ".5", "--1"] {
            assert!(!plain_finite(bad.as_bytes()), "{bad}");
        }
        for good in ["0", "-0", "12.5", "-0.000001", "100000000000000000000"] {
            assert!(plain_finite(good.as_bytes()), "{good}");
        }
    }

    /// Commas are found wherever they fall in the eight-byte words and the rest.
    #[test]
    fn commas_are_found_in_words_and_the_rest() {
        for text in [
            "",
            ",",
            "1,2",
            ",,,,,,,,,,",
            "0.123456,7,89,-1.5e3,,x,",
            "abcdefgh,",
        ] {
            let want: Vec<usize> = text
                .bytes()
                .enumerate()
                .filter(|(_, b)| *b == b',')
                .map(|(i, _)| i)
                .collect();
            let mut got = Vec::new();
            comma_offsets(text.as_bytes(), &mut got);
            assert_eq!(got, want, "{text:?}");
        }
    }

    #[test]
    fn cut_line_is_not_trusted() {
        let mut r = std::io::Cursor::new(b"1,2\n3,4".to_vec());
        let mut line = String::new();
        assert!(read_full_line(&mut r, &mut line).expect("read"));
        assert_eq!(line, "1,2");
        assert!(!read_full_line(&mut r, &mut line).expect("read"));
        assert_eq!(line, "3,4");
    }
}
