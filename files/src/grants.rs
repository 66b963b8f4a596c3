//! `grants.csv`: every sampling instant's grant, written the same way by `teleop sim`
//! and the scheduler process, and parsed back by every reader of a run.

use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;
use teleop_common::RobotId;
use teleop_common::fault::Fault;
use teleop_common::network::Grant;
use teleop_common::time::{ns_to_secs, secs_to_ns};

/// One line of `grants.csv`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GrantRecord {
    /// The network's decision.
    pub grant: Grant,
    /// When the network handed the packet to its receivers (ns): in the simulator and
    /// in lockstep the step at or after t_k, where it also takes effect; in real time
    /// the scheduler's send, right after the grant and ahead of t_k (each receiver
    /// applies it at its first step at or after t_k and records when, in
    /// `<role>.deliveries.csv`). `None` if the run ended first or the packet was lost.
    pub sent_ns: Option<i64>,
}

/// All grants of a run, in order of k, and which robots the network counted as lost.
#[derive(Debug, Clone, Default)]
pub struct GrantLog {
    records: Vec<GrantRecord>,
    /// (k, lost from s_k on: index 0 the master, i slave i), one entry per change:
    /// a run without faults stores none.
    lost_changes: Vec<(u64, Vec<bool>)>,
}

impl GrantLog {
    /// The most grants [`GrantLog::with_capacity`] reserves: an hour at h = 0.1 s,
    /// a few MB.
    pub const MAX_PREALLOCATED: usize = 1 << 16;

    /// An empty log with room for `capacity` grants, but for no more than
    /// [`GrantLog::MAX_PREALLOCATED`]: callers size it from the run's duration, which
    /// a scenario sets, and a long run's log grows as grants come instead of
    /// reserving it all up front.
    pub fn with_capacity(capacity: usize) -> Self {
        GrantLog {
            records: Vec::with_capacity(capacity.min(Self::MAX_PREALLOCATED)),
            lost_changes: Vec::new(),
        }
    }

    /// Logs a new grant, with the robots lost at its s_k (`Network::lost`).
    pub fn granted(&mut self, grant: Grant, lost: &[bool]) {
        let last = self.lost_changes.last().map(|(_, l)| l.as_slice());
        let changed = match last {
            Some(l) => l != lost,
            None => lost.iter().any(|x| *x),
        };
        if changed {
            self.lost_changes.push((grant.k, lost.to_vec()));
        }
        self.records.push(GrantRecord {
            grant,
            sent_ns: None,
        });
    }

    /// The robots lost at instant k (empty slice when none is).
    pub fn lost_at(&self, k: u64) -> &[bool] {
        let i = self.lost_changes.partition_point(|(kk, _)| *kk <= k);
        match i {
            0 => &[],
            _ => &self.lost_changes[i - 1].1,
        }
    }

    /// Every span of instants a robot was lost, in order of start.
    pub fn outages(&self, sampling_ns: i64) -> Vec<OutageSpan> {
        let mut open: Vec<Option<u64>> = Vec::new();
        let mut spans = Vec::new();
        let secs = |k: u64| ns_to_secs(k as i64 * sampling_ns);
        let close = |r: usize, from: u64, to: Option<u64>, spans: &mut Vec<OutageSpan>| {
            spans.push(OutageSpan {
                robot: RobotId::from_index(r).name(),
                from_k: from,
                to_k: to,
                from: secs(from),
                to: to.map(secs),
            })
        };
        for (k, lost) in &self.lost_changes {
            // Lines parsed without N carry only as many flags as they name.
            open.resize(open.len().max(lost.len()), None);
            for (r, l) in lost.iter().enumerate() {
                match (open[r], *l) {
                    (None, true) => open[r] = Some(*k),
                    (Some(from), false) => {
                        close(r, from, Some(*k), &mut spans);
                        open[r] = None;
                    }
                    _ => {}
                }
            }
        }
        for (r, from) in open.iter().enumerate() {
            if let Some(from) = from {
                close(r, *from, None, &mut spans);
            }
        }
        spans.sort_by_key(|s| s.from_k);
        spans
    }

    /// Marks grant k as sent at `at_ns`.
    pub fn sent(&mut self, k: u64, at_ns: i64) {
        if let Some(r) = self.records.get_mut(k as usize)
            && r.grant.k == k
        {
            r.sent_ns = Some(at_ns);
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

    /// Writes `grants.csv` whole. Columns: `k,s_k,slave,T_k,t_k,sent,fault,lost`
    /// (s; slave 1-based, empty when none was live; t_k the effective in-order
    /// arrival; `sent` empty when the run ended first or the packet was lost;
    /// `fault` `loss`, `spike` or empty; `lost` the robots lost at s_k, `m` for the
    /// master and i for slave i, separated by `;`). Formatting goes straight into the
    /// buffer: nothing allocates per line.
    pub fn write_csv(&self, path: &Path) -> std::io::Result<()> {
        let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
        writeln!(w, "{GRANTS_HEADER}")?;
        for i in 0..self.records.len() {
            self.write_line(&mut w, i)?;
        }
        w.flush()
    }

    /// Writes record `i`'s line.
    fn write_line(&self, w: &mut impl Write, i: usize) -> std::io::Result<()> {
        let r = &self.records[i];
        write_record(w, r, self.lost_at(r.grant.k).iter().copied())
    }
}

/// Writes one line of `grants.csv`: `r` and the robots lost at its s_k (`lost`, one
/// flag per robot, the master first). The one place the line's format is written.
fn write_record(
    w: &mut impl Write,
    r: &GrantRecord,
    lost: impl Iterator<Item = bool>,
) -> std::io::Result<()> {
    let s = ns_to_secs;
    let g = r.grant;
    write!(w, "{},{},", g.k, s(g.s_k_ns))?;
    if let Some(i) = g.slave {
        write!(w, "{}", i + 1)?;
    }
    write!(w, ",{},{},", s(g.delay_ns), s(g.arrival_ns))?;
    if let Some(a) = r.sent_ns {
        write!(w, "{}", s(a))?;
    }
    write!(w, ",{},", g.fault.as_str())?;
    let mut first = true;
    for (i, _) in lost.enumerate().filter(|(_, l)| *l) {
        if !first {
            w.write_all(b";")?;
        }
        first = false;
        match RobotId::from_index(i) {
            RobotId::Master => w.write_all(b"m")?,
            RobotId::Slave(i) => write!(w, "{i}")?,
        }
    }
    w.write_all(b"\n")
}

/// The robots lost at one s_k as a bit set (bit r: robot r, the master 0), so that a
/// line can be handed to a writer thread by value, without allocating. Holds up to
/// 128 robots: the process testbed runs at most 64 slaves.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LostSet(u128);

impl LostSet {
    /// The robots flagged in `lost` (flags past the 128th are ignored).
    pub fn of(lost: &[bool]) -> Self {
        LostSet(
            lost.iter()
                .take(128)
                .enumerate()
                .filter(|(_, l)| **l)
                .fold(0, |acc, (r, _)| acc | 1 << r),
        )
    }

    /// One flag per robot, through the highest robot lost.
    fn flags(self) -> impl Iterator<Item = bool> {
        let n = 128 - self.0.leading_zeros() as usize;
        (0..n).map(move |r| self.0 >> r & 1 == 1)
    }
}

/// `grants.csv` written by a thread of its own, so that a real-time loop never
/// formats or writes a line (the scheduler's): the loop hands each final record by
/// value through a bounded, preallocated channel ([`GrantWriter::hand_final`]), and
/// the thread writes it and flushes once a second, so that a scheduler killed by
/// SIGKILL leaves every line up to about a second before. A record is final once its
/// packet was sent or lost; arrivals keep their order, so lines are final in
/// order of k. The columns are [`GrantLog::write_csv`]'s.
pub struct GrantWriter {
    tx: Option<std::sync::mpsc::SyncSender<(GrantRecord, LostSet)>>,
    written: usize,
    thread: Option<std::thread::JoinHandle<std::io::Result<()>>>,
}

/// Lines the loop can hand over before the writer must have taken one: ten
/// seconds of instants at h = 10 ms; a full channel only delays the hand-over to
/// the next event, it never blocks the loop.
const GRANT_CHANNEL: usize = 1024;

impl GrantWriter {
    /// Creates the file, writes the header and starts the writer thread.
    pub fn create(path: &Path) -> std::io::Result<Self> {
        let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
        writeln!(w, "{GRANTS_HEADER}")?;
        w.flush()?;
        let (tx, rx) = std::sync::mpsc::sync_channel::<(GrantRecord, LostSet)>(GRANT_CHANNEL);
        let thread = std::thread::Builder::new()
            .name("grants-writer".into())
            .spawn(move || -> std::io::Result<()> {
                crate::writer_started();
                use std::sync::mpsc::RecvTimeoutError;
                let second = std::time::Duration::from_secs(1);
                let mut flushed = std::time::Instant::now();
                loop {
                    match rx.recv_timeout(second) {
                        Ok((r, lost)) => write_record(&mut w, &r, lost.flags())?,
                        Err(RecvTimeoutError::Timeout) => {}
                        Err(RecvTimeoutError::Disconnected) => return w.flush(),
                    }
                    if flushed.elapsed() >= second {
                        w.flush()?;
                        flushed = std::time::Instant::now();
                    }
                }
            })?;
        Ok(GrantWriter {
            tx: Some(tx),
            written: 0,
            thread: Some(thread),
        })
    }

    /// Hands the writer the records that are final by now, in order of k; never
    /// blocks (a full channel, or a writer that failed, leaves them for later: the
    /// error is [`GrantWriter::finish`]'s to report).
    pub fn hand_final(&mut self, log: &GrantLog) {
        let Some(tx) = &self.tx else { return };
        while let Some(r) = log.records.get(self.written)
            && (r.sent_ns.is_some() || r.grant.fault == Fault::Loss)
        {
            if tx
                .try_send((*r, LostSet::of(log.lost_at(r.grant.k))))
                .is_err()
            {
                return;
            }
            self.written += 1;
        }
    }

    /// Writes every remaining line (packets never sent), flushes, stops the
    /// thread and reports its I/O result.
    pub fn finish(mut self, log: &GrantLog) -> std::io::Result<()> {
        if let Some(tx) = self.tx.take() {
            for r in &log.records[self.written.min(log.records.len())..] {
                // A send fails only once the writer has stopped on an error, which
                // its join reports.
                if tx.send((*r, LostSet::of(log.lost_at(r.grant.k)))).is_err() {
                    break;
                }
            }
        }
        match self.thread.take() {
            Some(h) => h
                .join()
                .unwrap_or_else(|_| Err(std::io::Error::other("grants writer panicked"))),
            None => Ok(()),
        }
    }
}

/// The header of `grants.csv`.
pub const GRANTS_HEADER: &str = "k,s_k,slave,T_k,t_k,sent,fault,lost";

/// The largest slave number [`parse_grant_line`] accepts when it is not told N.
pub const MAX_SLAVE_NUMBER: usize = 1 << 16;

/// Why a line of `grants.csv` does not parse: the field, and a message naming its
/// value and what is allowed.
#[derive(Debug, Clone, PartialEq)]
pub struct GrantFieldError {
    /// The column (`k`, `slave`, `lost`, …), or `line` when the field count is wrong.
    pub field: &'static str,
    /// What is wrong, with the value.
    pub message: String,
}

impl std::fmt::Display for GrantFieldError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for GrantFieldError {}

impl GrantRecord {
    /// s_k (s), as `grants.csv` writes it.
    pub fn s_k(&self) -> f64 {
        ns_to_secs(self.grant.s_k_ns)
    }
    /// T_k as drawn (s).
    pub fn delay(&self) -> f64 {
        ns_to_secs(self.grant.delay_ns)
    }
    /// The effective in-order arrival t_k (s).
    pub fn t_k(&self) -> f64 {
        ns_to_secs(self.grant.arrival_ns)
    }
    /// When the packet was sent (s), if it was.
    pub fn sent(&self) -> Option<f64> {
        self.sent_ns.map(ns_to_secs)
    }
    /// The granted slave, `None` when no slave was live at s_k.
    pub fn slave_id(&self) -> Option<RobotId> {
        self.grant.slave.map(RobotId::slave)
    }
    /// The granted slave's number i (1-based, as `grants.csv` writes it).
    pub fn slave_number(&self) -> Option<usize> {
        self.slave_id().map(RobotId::index)
    }
}

impl GrantLog {
    /// Appends a record read back, with the robots lost at its s_k.
    pub fn push(&mut self, record: GrantRecord, lost: &[bool]) {
        self.granted(record.grant, lost);
        if let Some(r) = self.records.last_mut() {
            r.sent_ns = record.sent_ns;
        }
    }

    /// Parses one line of `grants.csv` and appends it (see [`parse_grant_line`]).
    pub fn push_line(
        &mut self,
        line: &str,
        slaves: Option<usize>,
        expected_k: Option<u64>,
    ) -> Result<(), GrantFieldError> {
        let (record, lost) = parse_grant_line(line, slaves, expected_k)?;
        self.push(record, &lost);
        Ok(())
    }
}

/// Parses one line of `grants.csv` into its record and the robots lost at its s_k
/// (index 0 the master; as long as the largest index named + 1, or N + 1 when N is
/// known). Times go back to integer ns with [`secs_to_ns`], which inverts the
/// `ns as f64 · 1e-9` of [`GrantLog::write_csv`] exactly for runs of days (f64 keeps
/// ns well below half a unit there). With `slaves`, slave numbers are checked against
/// 1..=N; with `expected_k`, k must be the line's index (the log is indexed by k, and
/// a gap means lost lines). Errors name the field, the value and what is allowed.
pub fn parse_grant_line(
    line: &str,
    slaves: Option<usize>,
    expected_k: Option<u64>,
) -> Result<(GrantRecord, Vec<bool>), GrantFieldError> {
    let err = |field: &'static str, message: String| GrantFieldError { field, message };
    let f: Vec<&str> = line.trim_end().split(',').collect();
    if f.len() != 8 {
        return Err(err(
            "line",
            format!("{} fields, expected 8 ({GRANTS_HEADER})", f.len()),
        ));
    }
    let secs = |i: usize, name: &'static str| -> Result<i64, GrantFieldError> {
        f[i].parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .map(secs_to_ns)
            .ok_or_else(|| {
                err(
                    name,
                    format!("{name} = `{}` is not a time in seconds", f[i]),
                )
            })
    };
    let k: u64 = f[0]
        .parse()
        .map_err(|_| err("k", format!("k = `{}` is not a sampling index", f[0])))?;
    if let Some(e) = expected_k
        && k != e
    {
        return Err(err("k", format!("k = {k} where {e} was expected")));
    }
    // Without N, a slave number is still bounded: a corrupt file must not make the
    // reader allocate flags for 10¹² robots.
    let n = slaves.unwrap_or(MAX_SLAVE_NUMBER);
    let in_range = |i: usize| (1..=n).contains(&i);
    let range = || format!("in 1..={n}");
    let slave = match f[2] {
        "" => None,
        s => match s.parse::<usize>() {
            Ok(i) if in_range(i) => Some(i - 1),
            _ => return Err(err("slave", format!("slave = `{s}` is not {}", range()))),
        },
    };
    let sent_ns = match f[5] {
        "" => None,
        _ => Some(secs(5, "sent")?),
    };
    let fault = Fault::parse(f[6]).ok_or_else(|| {
        err(
            "fault",
            format!("fault = `{}` is not loss, spike or empty", f[6]),
        )
    })?;
    let mut lost = vec![false; slaves.map_or(0, |n| n + 1)];
    for part in f[7].split(';').filter(|p| !p.is_empty()) {
        let r = match part {
            "m" => 0,
            _ => part
                .parse::<usize>()
                .ok()
                .filter(|i| in_range(*i))
                .ok_or_else(|| {
                    err(
                        "lost",
                        format!(
                            "lost = `{}`: `{part}` is neither m nor a slave {}",
                            f[7],
                            range()
                        ),
                    )
                })?,
        };
        if lost.len() <= r {
            lost.resize(r + 1, false);
        }
        lost[r] = true;
    }
    let record = GrantRecord {
        grant: Grant {
            k,
            s_k_ns: secs(1, "s_k")?,
            slave,
            delay_ns: secs(3, "T_k")?,
            arrival_ns: secs(4, "t_k")?,
            fault,
        },
        sent_ns,
    };
    Ok((record, lost))
}

/// A span of sampling instants in which the network counted a robot as lost.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OutageSpan {
    /// `master` or `slave<i>`.
    pub robot: String,
    /// First instant lost.
    pub from_k: u64,
    /// First instant heard again (`None`: lost to the end).
    pub to_k: Option<u64>,
    /// s of `from_k`.
    pub from: f64,
    /// s of `to_k`.
    pub to: Option<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grant_line_parses_back_to_ns() {
        let g = parse_grant_line(
            "3,0.30000000000000004,2,0.05,0.35,0.351,,",
            Some(3),
            Some(3),
        )
        .expect("parses");
        let (g, lost) = g;
        assert_eq!(
            (g.grant.k, g.grant.s_k_ns, g.grant.slave, g.grant.delay_ns),
            (3, 300_000_000, Some(1), 50_000_000)
        );
        assert_eq!(
            (g.grant.arrival_ns, g.grant.fault),
            (350_000_000, Fault::None)
        );
        assert_eq!(g.sent_ns, Some(351_000_000));
        assert_eq!(lost, vec![false; 4]);
        let (g, lost) =
            parse_grant_line("0,0,,0.04,0.04,,loss,m;3", Some(3), Some(0)).expect("parses");
        assert_eq!((g.grant.slave, g.sent_ns), (None, None));
        assert_eq!(
            (g.grant.fault, lost),
            (Fault::Loss, vec![true, false, false, true])
        );
        let (g, lost) = parse_grant_line("0,0,,0.04,0.04,,spike,2", None, None).expect("parses");
        assert_eq!(
            (g.grant.fault, lost),
            (Fault::Spike, vec![false, false, true])
        );
        let bad = |l: &str| {
            parse_grant_line(l, Some(3), Some(0))
                .expect_err(l)
                .to_string()
        };
        assert_eq!(bad("1,0,1,0,0,,,"), "k = 1 where 0 was expected");
        assert_eq!(bad("0,0,4,0,0,,,"), "slave = `4` is not in 1..=3");
        assert_eq!(
            bad("0,0,1,0,0,,"),
            "7 fields, expected 8 (k,s_k,slave,T_k,t_k,sent,fault,lost)"
        );
        assert_eq!(
            bad("0,0,1,0,0,,drop,"),
            "fault = `drop` is not loss, spike or empty"
        );
        assert_eq!(
            bad("0,0,1,0,0,,,4"),
            "lost = `4`: `4` is neither m nor a slave in 1..=3"
        );
        assert_eq!(bad("0,x,1,0,0,,,"), "s_k = `x` is not a time in seconds");
    }

    fn grant(k: u64) -> Grant {
        Grant {
            k,
            s_k_ns: k as i64 * 100_000_000,
            slave: Some(0),
            delay_ns: 0,
            arrival_ns: k as i64 * 100_000_000,
            fault: Fault::None,
        }
    }

    /// Only changes are stored, and outages come back as spans per robot.
    #[test]
    fn lost_robots_become_outage_spans_and_csv_columns() {
        let mut log = GrantLog::default();
        let none = [false; 3];
        let s2 = [false, false, true];
        let m_s2 = [true, false, true];
        for k in 0..10 {
            let lost: &[bool] = match k {
                3..=4 => &s2,
                5 => &m_s2,
                6 => &s2,
                8.. => &s2,
                _ => &none,
            };
            log.granted(grant(k), lost);
        }
        assert_eq!(log.lost_changes.len(), 5, "{:?}", log.lost_changes);
        assert_eq!(log.lost_at(0), &[] as &[bool]);
        assert_eq!(log.lost_at(5), &m_s2);
        let spans = log.outages(100_000_000);
        let brief: Vec<_> = spans
            .iter()
            .map(|s| (s.robot.as_str(), s.from_k, s.to_k))
            .collect();
        assert_eq!(
            brief,
            vec![
                ("slave2", 3, Some(7)),
                ("master", 5, Some(6)),
                ("slave2", 8, None)
            ]
        );
        assert_eq!(spans[0].from, 0.3);
        let dir = std::env::temp_dir().join(format!("teleop-grants-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("grants.csv");
        log.write_csv(&path).expect("write");
        let text = std::fs::read_to_string(&path).expect("read");
        std::fs::remove_dir_all(&dir).expect("clean");
        let lost: Vec<&str> = text
            .lines()
            .skip(1)
            .map(|l| l.rsplit(',').next().unwrap_or("?"))
            .collect();
        assert_eq!(lost, ["", "", "", "2", "2", "m;2", "2", "", "2", "2"]);
        let back = text
            .lines()
            .skip(1)
            .map(|l| parse_grant_line(l, Some(2), None).expect("parses").1)
            .collect::<Vec<_>>();
        assert_eq!(back[5], m_s2);
    }
}
