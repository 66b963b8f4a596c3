//! Network delays T_k, one per sampling instant (Assumption 1: 0 ≤ T_k ≤ MAD).
//!
//! The paper's delays are symmetric: the master's sample to the slaves and the granted
//! slave's sample to the master both take T_k.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// How T_k is drawn, as written in a scenario's `[delay]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "kebab-case", deny_unknown_fields)]
pub enum DelayModel {
    /// T_k = value.
    Constant {
        /// The delay (s).
        value: f64,
    },
    /// The paper's T_k = offset + amplitude · |sin s_k| (0.04 + 0.06 |sin s_k|).
    Paper {
        /// Constant part (s).
        offset: f64,
        /// Amplitude of |sin s_k| (s).
        amplitude: f64,
    },
    /// T_k uniform in [lo, hi], from a ChaCha8 stream seeded with `seed` (the same
    /// seed gives the same delays on every machine).
    Uniform {
        /// Lower bound (s).
        lo: f64,
        /// Upper bound (s).
        hi: f64,
        /// Seed of the generator.
        seed: u64,
    },
    /// T_k read from a CSV file with one delay in seconds per line (a header line is
    /// allowed), or from the column named `T_k` of a file whose header has one (a
    /// run's `grants.csv`: its delays drive `teleop sim`), every row with as many
    /// fields as the header; when the list runs out it repeats from the start. A relative path is relative to the scenario file's
    /// folder.
    Csv {
        /// Path of the file.
        path: PathBuf,
    },
    /// T_k is what the network gives (`[delay] model = "network"`): the scheduler
    /// adds nothing (T_k = 0, t_k = s_k), so a delivery takes effect when it arrives,
    /// and the receivers measure the delay, which is checked against MAD after the
    /// run (`teleop certify check --run DIR`). Where no network is crossed (`teleop
    /// sim`, lockstep) the delay is 0.
    Network,
}

/// Why a delay model cannot be used.
#[derive(Debug, Clone, PartialEq)]
pub enum DelayError {
    /// The model can produce a delay outside [0, MAD].
    OutOfBounds {
        /// The smallest delay the model produces (s).
        min: f64,
        /// The largest delay the model produces (s).
        max: f64,
        /// The bound MAD (s).
        mad: f64,
    },
    /// A parameter is not a finite number, or lo > hi.
    BadParameter(String),
    /// The CSV file could not be read or parsed.
    Csv {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
}

impl std::fmt::Display for DelayError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DelayError::OutOfBounds { min, max, mad } => write!(
                f,
                "the delay model produces delays in [{min}, {max}] s, outside [0, MAD = {mad}] s"
            ),
            DelayError::BadParameter(m) => f.write_str(m),
            DelayError::Csv { path, reason } => {
                write!(f, "delay list {}: {reason}", path.display())
            }
        }
    }
}

impl std::error::Error for DelayError {}

/// A source of T_k, built from a [`DelayModel`] and checked against MAD.
#[derive(Debug, Clone)]
pub struct DelaySource {
    kind: Source,
}

#[derive(Debug, Clone)]
enum Source {
    Constant(f64),
    Paper {
        offset: f64,
        amplitude: f64,
    },
    Uniform {
        lo: f64,
        hi: f64,
        rng: Box<ChaCha8Rng>,
    },
    List(Vec<f64>),
    /// T_k = 0: the network's own latency is the delay.
    Network,
}

impl DelayModel {
    /// Whether T_k is the network's own latency (the `network` model), measured by
    /// the receivers rather than drawn by the scheduler.
    pub fn is_network(&self) -> bool {
        matches!(self, DelayModel::Network)
    }

    /// The model's delays' range [min, max] (s); for `Csv`, of the file's values.
    fn range(&self, base: &Path) -> Result<(f64, f64, Option<Vec<f64>>), DelayError> {
        let finite = |name: &str, v: f64| {
            if v.is_finite() {
                Ok(v)
            } else {
                Err(DelayError::BadParameter(format!(
                    "delay.{name} = {v} is not a finite number of seconds"
                )))
            }
        };
        Ok(match self {
            DelayModel::Constant { value } => {
                let v = finite("value", *value)?;
                (v, v, None)
            }
            DelayModel::Paper { offset, amplitude } => {
                let (o, a) = (finite("offset", *offset)?, finite("amplitude", *amplitude)?);
                // |sin s_k| spans [0, 1].
                (o + a.min(0.0), o + a.max(0.0), None)
            }
            DelayModel::Uniform { lo, hi, .. } => {
                let (lo, hi) = (finite("lo", *lo)?, finite("hi", *hi)?);
                if lo > hi {
                    return Err(DelayError::BadParameter(format!(
                        "delay.lo = {lo} is greater than delay.hi = {hi} (allowed: lo ≤ hi)"
                    )));
                }
                (lo, hi, None)
            }
            DelayModel::Csv { path } => {
                let full = base.join(path);
                let values = read_delay_list(&full)?;
                let min = values.iter().copied().fold(f64::INFINITY, f64::min);
                let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                (min, max, Some(values))
            }
            DelayModel::Network => (0.0, 0.0, None),
        })
    }

    /// Builds the source, checking every delay it can produce lies in [0, MAD].
    /// `base` is the folder relative `Csv` paths are resolved against.
    pub fn build(&self, mad: f64, base: &Path) -> Result<DelaySource, DelayError> {
        let (min, max, list) = self.range(base)?;
        if min < 0.0 || max > mad {
            return Err(DelayError::OutOfBounds { min, max, mad });
        }
        let kind = match (self, list) {
            (DelayModel::Constant { value }, _) => Source::Constant(*value),
            (DelayModel::Paper { offset, amplitude }, _) => Source::Paper {
                offset: *offset,
                amplitude: *amplitude,
            },
            (DelayModel::Uniform { lo, hi, seed }, _) => Source::Uniform {
                lo: *lo,
                hi: *hi,
                rng: Box::new(ChaCha8Rng::seed_from_u64(*seed)),
            },
            (DelayModel::Csv { .. }, Some(v)) => Source::List(v),
            (DelayModel::Network, _) => Source::Network,
            (DelayModel::Csv { path }, None) => {
                return Err(DelayError::Csv {
                    path: path.clone(),
                    reason: "no values".into(),
                });
            }
        };
        Ok(DelaySource { kind })
    }
}

/// The largest delay list read (16 MiB, some two million delays): a list is one
/// number per sampling instant and repeats when it runs out, so anything bigger is a
/// wrong path (a device, a trace), and reading it would hold it all in memory.
pub const MAX_DELAY_LIST_BYTES: u64 = 16 << 20;

fn read_delay_list(path: &Path) -> Result<Vec<f64>, DelayError> {
    use std::io::Read;
    let err = |reason: String| DelayError::Csv {
        path: path.to_path_buf(),
        reason,
    };
    // Look before opening: opening a named pipe blocks until a writer comes, and a
    // device such as /dev/zero never ends.
    let meta = std::fs::metadata(path).map_err(|e| err(e.to_string()))?;
    if !meta.is_file() {
        return Err(err(
            "not a regular file (allowed: a CSV file with one delay in seconds per line)".into(),
        ));
    }
    if meta.len() > MAX_DELAY_LIST_BYTES {
        return Err(err(format!(
            "{} bytes (allowed: at most {MAX_DELAY_LIST_BYTES} bytes)",
            meta.len()
        )));
    }
    let mut text = String::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(MAX_DELAY_LIST_BYTES + 1).read_to_string(&mut text))
        .map_err(|e| err(e.to_string()))?;
    if text.len() as u64 > MAX_DELAY_LIST_BYTES {
        return Err(err(format!(
            "grew past {MAX_DELAY_LIST_BYTES} bytes while being read (allowed: at most {MAX_DELAY_LIST_BYTES} bytes)"
        )));
    }
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .from_reader(text.as_bytes());
    let mut values = Vec::new();
    // The header, if the first line is one: its line and its field count, which every
    // row must have (a row with more fields than a `T_k` header would otherwise be
    // read by its `T_k` column and the rest dropped).
    let mut header: Option<(usize, usize)> = None;
    // A header naming `T_k` (a run's grants.csv) picks that column.
    let mut column: Option<usize> = None;
    for (index, record) in reader.records().enumerate() {
        let record = record.map_err(|e| err(e.to_string()))?;
        let line = record
            .position()
            .map_or(index + 1, |p| line_of(&text, p.byte() as usize));
        let fields = record.len();
        if index == 0 {
            let first = record.get(0).unwrap_or("").trim();
            if let Some(c) = record.iter().position(|f| f.trim() == "T_k") {
                column = Some(c);
                header = Some((line, fields));
                continue;
            }
            // A header line is allowed only as the first line.
            if first.parse::<f64>().is_err() {
                header = Some((line, fields));
                continue;
            }
        }
        if let Some((at, expected)) = header
            && fields != expected
        {
            return Err(err(format!(
                "line {line}: {fields} {} where the header (line {at}) has {expected} (allowed: as many fields as the header)",
                plural(fields, "field", "fields")
            )));
        }
        let field = match column {
            Some(c) => record.get(c).unwrap_or("").trim(),
            None => {
                // One delay per line: a second number would be silently dropped.
                if fields != 1 {
                    let all: Vec<&str> = record.iter().collect();
                    return Err(err(format!(
                        "line {line}: `{}` holds {fields} fields (allowed: one delay in seconds per line, or a header naming a `T_k` column)",
                        all.join(","),
                    )));
                }
                record.get(0).unwrap_or("").trim()
            }
        };
        match field.parse::<f64>() {
            Ok(v) if v.is_finite() => values.push(v),
            _ if column.is_some() => {
                return Err(err(format!(
                    "line {line}: T_k = `{field}` is not a delay in seconds"
                )));
            }
            _ => {
                return Err(err(format!(
                    "line {line}: `{field}` is not a delay in seconds"
                )));
            }
        }
    }
    if values.is_empty() {
        return Err(err("the file holds no delays".into()));
    }
    Ok(values)
}

/// The 1-based line of the record the reader places at byte `at`: csv's position of
/// a record that follows blank lines is that of the first blank line (the reader
/// skips them), so the line is counted from the record's first character.
fn line_of(text: &str, at: usize) -> usize {
    let rest = text.get(at..).unwrap_or("");
    let start = at + (rest.len() - rest.trim_start_matches(['\r', '\n']).len());
    text.as_bytes()[..start.min(text.len())]
        .iter()
        .filter(|b| **b == b'\n')
        .count()
        + 1
}

fn plural(n: usize, one: &'static str, many: &'static str) -> &'static str {
    if n == 1 { one } else { many }
}

impl DelaySource {
    /// T_k (s) for sampling instant k at time s_k (s). Called once per k, in order.
    pub fn next(&mut self, k: u64, s_k: f64) -> f64 {
        match &mut self.kind {
            Source::Constant(v) => *v,
            Source::Paper { offset, amplitude } => *offset + *amplitude * s_k.sin().abs(),
            Source::Uniform { lo, hi, rng } => {
                if lo == hi {
                    *lo
                } else {
                    rng.random_range(*lo..=*hi)
                }
            }
            Source::List(v) => v[(k % v.len() as u64) as usize],
            Source::Network => 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_model_and_bounds() {
        let m = DelayModel::Paper {
            offset: 0.04,
            amplitude: 0.06,
        };
        let mut s = m.build(0.1, Path::new(".")).expect("within MAD");
        assert!((s.next(0, 0.0) - 0.04).abs() < 1e-15);
        assert!((s.next(1, std::f64::consts::FRAC_PI_2) - 0.1).abs() < 1e-15);
        assert!(matches!(
            m.build(0.09, Path::new(".")),
            Err(DelayError::OutOfBounds { .. })
        ));
    }

    #[test]
    fn uniform_is_seeded_and_bounded() {
        let m = DelayModel::Uniform {
            lo: 0.01,
            hi: 0.05,
            seed: 9,
        };
        let mut a = m.build(0.05, Path::new(".")).expect("ok");
        let mut b = m.build(0.05, Path::new(".")).expect("ok");
        for k in 0..1000 {
            let x = a.next(k, 0.0);
            assert_eq!(x, b.next(k, 0.0));
            assert!((0.01..=0.05).contains(&x));
        }
    }

    #[test]
    fn csv_list_cycles_and_is_checked() {
        let dir = std::env::temp_dir().join(format!("delay-csv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp");
        std::fs::write(dir.join("d.csv"), "delay\n0.01\n0.02\n0.03\n").expect("write");
        let m = DelayModel::Csv {
            path: "d.csv".into(),
        };
        let mut s = m.build(0.05, &dir).expect("ok");
        let got: Vec<f64> = (0..5).map(|k| s.next(k, 0.0)).collect();
        assert_eq!(got, vec![0.01, 0.02, 0.03, 0.01, 0.02]);
        assert!(matches!(
            m.build(0.025, &dir),
            Err(DelayError::OutOfBounds { max, .. }) if max == 0.03
        ));
        std::fs::write(dir.join("d.csv"), "0.01\nabc\n").expect("write");
        assert!(matches!(m.build(0.05, &dir), Err(DelayError::Csv { .. })));
        // A run's grants.csv: its T_k column, by name.
        std::fs::write(
            dir.join("d.csv"),
            "k,s_k,slave,T_k,t_k,sent,fault,lost\n0,0,1,0.04,0.04,0.04,,\n1,0.1,2,0.045,0.145,0.145,,2\n",
        )
        .expect("write");
        let mut s = m.build(0.05, &dir).expect("grants.csv");
        assert_eq!([s.next(0, 0.0), s.next(1, 0.1)], [0.04, 0.045]);
        std::fs::write(dir.join("d.csv"), "k,T_k\n0,x\n").expect("write");
        assert!(
            matches!(m.build(0.05, &dir), Err(DelayError::Csv { reason, .. }) if reason.contains("T_k = `x`"))
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    /// A row whose field count differs from its header's is refused, naming the line
    /// and both counts: a `T_k` header with a row of two (which read its `T_k` column
    /// and dropped the rest), a grants.csv row one field short, a two-field header
    /// over one-field rows; the line is the file's, blank lines counted.
    #[test]
    fn csv_rows_have_their_headers_field_count() {
        let dir = std::env::temp_dir().join(format!("delay-fields-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp");
        let m = DelayModel::Csv {
            path: "d.csv".into(),
        };
        let cases = [
            (
                "T_k\n0.05,0.06\n",
                "line 2: 2 fields where the header (line 1) has 1",
            ),
            (
                "k,s_k,slave,T_k,t_k,sent,fault,lost\n0,0,1,0.04,0.04,0.04,,\n\n1,0.1,2,0.045,0.145,0.145,\n",
                "line 4: 7 fields where the header (line 1) has 8",
            ),
            (
                "delay,note\n0.05\n",
                "line 2: 1 field where the header (line 1) has 2",
            ),
            (
                "delay\n0.05\n0.05,0.06\n",
                "line 3: 2 fields where the header (line 1) has 1",
            ),
            (
                "delay,note\n0.05,fast\n",
                "line 2: `0.05,fast` holds 2 fields (allowed: one delay in seconds per line, or a header naming a `T_k` column)",
            ),
            ("0.05\n0.05,\n", "line 2: `0.05,` holds 2 fields"),
        ];
        for (text, expect) in cases {
            std::fs::write(dir.join("d.csv"), text).expect("write");
            let e = m.build(0.1, &dir).expect_err(text);
            let msg = e.to_string();
            let file = format!("delay list {}: ", dir.join("d.csv").display());
            assert!(
                msg.starts_with(&file) && msg.contains(expect),
                "{text:?}: {msg}"
            );
        }
        // Equal counts are read: the T_k column of each row.
        std::fs::write(dir.join("d.csv"), "T_k,note\n0.05,a\n0.06,b\n").expect("write");
        let mut s = m.build(0.1, &dir).expect("equal counts");
        assert_eq!([s.next(0, 0.0), s.next(1, 0.1)], [0.05, 0.06]);
        std::fs::remove_dir_all(&dir).ok();
    }
}
