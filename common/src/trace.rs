//! The trace of a run: one row per integration step (or every K-th), its column
//! layout, and the summary computed from the rows. The CSV writers are the run
//! directory's (`teleop_files::trace`).
//!
//! The simulator and the process testbed fill the same flat row, so a merged
//! multi-process trace and `teleop sim`'s trace can be compared value for value.

use crate::time::{ns_to_secs, secs_to_ns};
use serde::{Deserialize, Serialize};

/// Column layout of a trace row for n joints, N slaves and a d-dimensional task space.
///
/// | columns | meaning |
/// |---|---|
/// | `t` | time (s) |
/// | `qm_j`, `dqm_j` | master joint position q_m (rad), velocity q̇_m (rad/s) |
/// | `taum_j`, `fm_j` | master control torque τ_m and external torque f_m (N·m) |
/// | `pm_1`, `pm_2` | master end-effector x, y (m) |
/// | `qs<i>_j`, `dqs<i>_j` | slave i's q_si, q̇_si |
/// | `taus<i>_j`, `fs<i>_j` | slave i's τ_si and f_si |
/// | `ps<i>_1`, `ps<i>_2` | slave i's end-effector x, y (m) |
/// | `e<i>_j` | position error e_i = q_m − (q_si − γ_i) (rad) |
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TraceLayout {
    /// Joints n.
    pub dof: usize,
    /// Slaves N.
    pub slaves: usize,
    /// Task-space dimension d.
    pub task: usize,
}

/// Quantities recorded per robot, in column order.
const ROBOT_BLOCKS: usize = 4;

impl TraceLayout {
    /// Columns of one robot: q, dq, tau, f (n each), p (d).
    fn robot_width(&self) -> usize {
        ROBOT_BLOCKS * self.dof + self.task
    }

    /// Columns of one slave: its robot columns and e_i.
    fn slave_width(&self) -> usize {
        self.robot_width() + self.dof
    }

    /// Total columns, `t` included.
    pub fn width(&self) -> usize {
        1 + self.robot_width() + self.slaves * self.slave_width()
    }

    /// Offset of the master's block (q_m first).
    pub fn master(&self) -> usize {
        1
    }

    /// Offset of slave i's block (0-based i; q_si first).
    pub fn slave(&self, i: usize) -> usize {
        1 + self.robot_width() + i * self.slave_width()
    }

    /// Offset of q̇ within a robot block.
    pub fn dq(&self) -> usize {
        self.dof
    }

    /// Offset of τ within a robot block.
    pub fn tau(&self) -> usize {
        2 * self.dof
    }

    /// Offset of f within a robot block.
    pub fn force(&self) -> usize {
        3 * self.dof
    }

    /// Offset of the end-effector position within a robot block.
    pub fn position(&self) -> usize {
        4 * self.dof
    }

    /// Offset of e_i within a slave block.
    pub fn error(&self) -> usize {
        self.robot_width()
    }

    /// Column names of one robot's block: `tag` is `m` or `s<i>`.
    pub fn robot_columns(&self, tag: &str) -> Vec<String> {
        let mut h = Vec::with_capacity(self.robot_width());
        for q in ["q", "dq", "tau", "f"] {
            for j in 1..=self.dof {
                h.push(format!("{q}{tag}_{j}"));
            }
        }
        for j in 1..=self.task {
            h.push(format!("p{tag}_{j}"));
        }
        h
    }

    /// Header of a robot process's own trace: `t` and its block.
    pub fn robot_header(&self, tag: &str) -> Vec<String> {
        let mut h = vec!["t".to_string()];
        h.extend(self.robot_columns(tag));
        h
    }

    /// Width of a robot process's own trace row.
    pub fn robot_row_width(&self) -> usize {
        1 + self.robot_width()
    }

    /// The CSV header.
    pub fn header(&self) -> Vec<String> {
        let mut h = self.robot_header("m");
        for i in 1..=self.slaves {
            h.extend(self.robot_columns(&format!("s{i}")));
            for j in 1..=self.dof {
                h.push(format!("e{i}_{j}"));
            }
        }
        h
    }
}

/// The error threshold below which max_i |e_i|∞ counts as settled (rad).
pub const SETTLING_THRESHOLD: f64 = 0.01;

/// A run is declared diverged when a state is not finite, some |e_i|∞ exceeds this
/// many radians (many turns: no stable P+d loop gets there), or …
pub const DIVERGED_ERROR: f64 = 100.0;
/// … some joint velocity exceeds this many rad/s.
pub const DIVERGED_VELOCITY: f64 = 1000.0;

/// … or some joint velocity alternates in sign from step to step for this many
/// consecutive steps, above [`OSCILLATION_VELOCITY`] at each, and the alternation's
/// amplitude |q̇_k − q̇_{k−1}|/2 at the window's end is no smaller than at its start:
/// the signature of a held torque that overshoots every step (K^d·dt ≥ 2·λ_min(M), see
/// `certify check`), a non-decaying oscillation that neither of the bounds above
/// catches. An alternation that decays is a stable step-to-step mode (|z| = 0.995 loses
/// 40 % in 100 steps), not divergence: its window restarts, and it is judged again
/// 100 steps later.
pub const OSCILLATION_STEPS: u32 = 100;
/// The speed (rad/s) above which a sign alternation counts towards
/// [`OSCILLATION_STEPS`].
pub const OSCILLATION_VELOCITY: f64 = 1.0;

/// … or the error stops decreasing while the velocities stay large: for this many
/// consecutive windows of [`STALL_WINDOW`] s, the RMS over the window of the joint
/// velocities of every robot, √(mean Σ q̇²), stays above [`STALL_VELOCITY`] and the
/// window's maximum of max_i |e_i|∞ is no smaller than the previous window's. This
/// catches an oscillation slower than a step that grows (or holds) without reaching
/// the bounds within the run (K^p = 100, K^d = 5 with delays up to 0.5 s: 200–800
/// rad/s and 20–90 rad of error for 30 s). The built-in scenarios stay below 1 rad/s
/// RMS after their first second, and an arm held still against a wall (error
/// constant, velocities ≈ 0) is not a stall.
pub const STALL_WINDOWS: u32 = 3;
/// The window length (s) of the stall criterion.
pub const STALL_WINDOW: f64 = 1.0;
/// The RMS joint speed (rad/s) above which a window counts towards [`STALL_WINDOWS`].
pub const STALL_VELOCITY: f64 = 5.0;

/// Which criterion declared a run diverged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Criterion {
    /// A non-finite state, the error bound or the speed bound.
    Bounds,
    /// Step-to-step sign alternation of a joint velocity.
    Alternation,
    /// The error stopped decreasing while the velocities stayed large.
    Stall,
}

/// The stall criterion's running window (see [`STALL_WINDOWS`]).
#[derive(Debug, Clone)]
struct StallWindow {
    /// Steps in a window: STALL_WINDOW / dt, rounded.
    steps: u32,
    /// Steps fed into the current window.
    filled: u32,
    /// Max of max_i |e_i|∞ over the current window.
    error: f64,
    /// Σ over the current window of Σ q̇².
    speed_sq: f64,
    /// The previous whole window's maximum error.
    previous_error: Option<f64>,
    /// Consecutive whole windows that met the criterion.
    stalled: u32,
}

impl StallWindow {
    fn new(dt: f64) -> Self {
        StallWindow {
            steps: ((STALL_WINDOW / dt).round() as u32).max(1),
            filled: 0,
            error: 0.0,
            speed_sq: 0.0,
            previous_error: None,
            stalled: 0,
        }
    }

    /// Feeds one step's max_i |e_i|∞ and Σ q̇²; true once [`STALL_WINDOWS`] windows in
    /// a row met the criterion.
    fn push(&mut self, error: f64, speed_sq: f64) -> bool {
        self.error = self.error.max(error);
        self.speed_sq += speed_sq;
        self.filled += 1;
        if self.filled < self.steps {
            return false;
        }
        let rms = (self.speed_sq / f64::from(self.steps)).sqrt();
        let not_decreasing = self.previous_error.is_some_and(|p| self.error >= p);
        self.stalled = if rms > STALL_VELOCITY && not_decreasing {
            self.stalled + 1
        } else {
            0
        };
        self.previous_error = Some(self.error);
        self.filled = 0;
        self.error = 0.0;
        self.speed_sq = 0.0;
        self.stalled >= STALL_WINDOWS
    }
}

/// max |e_i|∞ per slave over the last second of the rows fed, whenever the rows end
/// (a diverged run, a robot that ended early), not over the requested duration's.
///
/// A ring of per-bucket maxima, one bucket per max(dt, 1 ms) of run time, covering a
/// second: exact when dt ≥ 1 ms (a bucket is a step); for a smaller dt the window
/// starts at the bucket boundary at or before end − 1 s (up to 1 ms longer). Its size
/// is fixed at start: at most 1001 buckets per slave.
#[derive(Debug, Clone)]
struct LastSecond {
    slaves: usize,
    /// Bucket length (ns).
    bucket_ns: i64,
    /// Bucket index held by each slot (i64::MIN: none yet).
    ids: Vec<i64>,
    /// Per slot, per slave, the bucket's max.
    max: Vec<f64>,
}

impl LastSecond {
    fn new(slaves: usize, dt: f64) -> Self {
        let bucket_ns = secs_to_ns(dt).max(1_000_000);
        let slots = (1_000_000_000 / bucket_ns + 1) as usize;
        LastSecond {
            slaves,
            bucket_ns,
            ids: vec![i64::MIN; slots],
            max: vec![0.0; slots * slaves],
        }
    }

    /// The per-slave maxima of the bucket of time `t`, to raise (cleared when the
    /// bucket is new).
    fn row(&mut self, t: f64) -> &mut [f64] {
        let id = secs_to_ns(t).div_euclid(self.bucket_ns);
        let slot = id.rem_euclid(self.ids.len() as i64) as usize;
        let maxima = &mut self.max[slot * self.slaves..][..self.slaves];
        if self.ids[slot] != id {
            self.ids[slot] = id;
            maxima.fill(0.0);
        }
        maxima
    }

    /// The per-slave maxima over the buckets within a second of `end` (s).
    fn max(&self, end: f64) -> Vec<f64> {
        let end_ns = secs_to_ns(end);
        let (first, last) = (
            (end_ns - 1_000_000_000).div_euclid(self.bucket_ns),
            end_ns.div_euclid(self.bucket_ns),
        );
        let mut out = vec![0.0_f64; self.slaves];
        for (slot, id) in self.ids.iter().enumerate() {
            if (first..=last).contains(id) {
                let maxima = &self.max[slot * self.slaves..][..self.slaves];
                for (o, m) in out.iter_mut().zip(maxima) {
                    *o = o.max(*m);
                }
            }
        }
        out
    }
}

/// What `summary.json` reports of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Per slave, max of |e_i|∞ over the run's last second, the second before its
    /// last row (rad).
    pub max_error_last_second: Vec<f64>,
    /// Time from which max_i |e_i|∞ stays below [`SETTLING_THRESHOLD`] to the end,
    /// `None` if it is above at the end.
    pub settling_time: Option<f64>,
    /// The settling threshold (rad).
    pub settling_threshold: f64,
    /// ∫ Σ_i |e_i|² dt over the run (rad²·s), the cost to compare protocols by.
    pub cost: f64,
    /// q̇_m at the end (rad/s).
    pub final_velocity_master: Vec<f64>,
    /// q̇_si at the end, per slave (rad/s).
    pub final_velocity_slaves: Vec<Vec<f64>>,
    /// |f_m + (1/N) Σ_i f_si| at the end (N·m): force tracking, Theorem 1 claim 4.
    pub force_residual: f64,
    /// Whether the run diverged (see [`Summary::divergence_criterion`]).
    pub diverged: bool,
    /// Time of divergence (s).
    pub diverged_at: Option<f64>,
    /// The criterion, stated.
    pub divergence_criterion: String,
    /// Time of the last row (s).
    pub end_time: f64,
}

/// Streams rows into a [`Summary`] without keeping them.
#[derive(Debug, Clone)]
pub struct SummaryBuilder {
    layout: TraceLayout,
    duration: f64,
    dt: f64,
    last_above: Option<f64>,
    first_t: Option<f64>,
    cost: f64,
    last_row: Vec<f64>,
    diverged_at: Option<f64>,
    /// Per joint velocity column (master, then slaves): consecutive steps of sign
    /// alternation above [`OSCILLATION_VELOCITY`] in the current window, and the
    /// alternation's amplitude at the window's first step.
    alternations: Vec<(u32, f64)>,
    /// max |e_i|∞ per slave over the last second of the rows fed ([`LastSecond`]).
    last_second: LastSecond,
    /// The stall criterion's window.
    stall: StallWindow,
    /// Which criterion declared divergence, once one has.
    criterion: Option<Criterion>,
}

impl SummaryBuilder {
    /// A builder for a run of `duration` s at step `dt`, rows every `dt·every` s.
    pub fn new(layout: TraceLayout, duration: f64, dt: f64) -> Self {
        SummaryBuilder {
            layout,
            duration,
            dt,
            last_above: None,
            first_t: None,
            cost: 0.0,
            last_row: vec![0.0; layout.width()],
            diverged_at: None,
            alternations: vec![(0, 0.0); layout.dof * (layout.slaves + 1)],
            last_second: LastSecond::new(layout.slaves, dt),
            stall: StallWindow::new(dt),
            criterion: None,
        }
    }

    /// Feeds one row at every integration step; returns whether it shows divergence
    /// (then the run should stop: nothing after it is meaningful).
    pub fn push(&mut self, row: &[f64]) -> bool {
        let l = self.layout;
        let t = row[0];
        self.first_t.get_or_insert(t);
        let mut worst: f64 = 0.0;
        let mut sq = 0.0;
        // Non-short-circuiting folds: every row is scanned whole anyway (it is almost
        // never bad), and branch-free loops over it vectorise.
        let mut bad = row.iter().fold(false, |b, v| b | !v.is_finite());
        let too_fast = |dq: &[f64]| {
            dq.iter()
                .fold(false, |b, v| b | (v.abs() > DIVERGED_VELOCITY))
        };
        let speed_sq = |dq: &[f64]| dq.iter().map(|v| v * v).sum::<f64>();
        let mut v_sq = speed_sq(&row[l.master() + l.dq()..][..l.dof]);
        let slaves = row[l.slave(0)..].chunks_exact(l.slave_width());
        let errors = self.last_second.row(t);
        for (block, max_last) in slaves.zip(errors) {
            let (mut e_inf, mut e_sq) = (0.0_f64, 0.0);
            for x in &block[l.error()..][..l.dof] {
                e_inf = e_inf.max(x.abs());
                e_sq += x * x;
            }
            sq += e_sq;
            worst = worst.max(e_inf);
            *max_last = max_last.max(e_inf);
            bad |= too_fast(&block[l.dq()..][..l.dof]);
            v_sq += speed_sq(&block[l.dq()..][..l.dof]);
        }
        bad |= too_fast(&row[l.master() + l.dq()..][..l.dof]) || worst > DIVERGED_ERROR;
        // NaN counts as above: a non-finite error is not settled.
        if worst.is_nan() || worst >= SETTLING_THRESHOLD {
            self.last_above = Some(t);
        }
        // Left Riemann sum: the row's value holds over the step that follows it.
        if t < self.duration - 0.5 * self.dt {
            self.cost += sq * self.dt;
        }
        let oscillating = self.oscillation(row);
        let stalled = self.stall.push(worst, v_sq);
        self.last_row.copy_from_slice(row);
        let criterion = if bad {
            Some(Criterion::Bounds)
        } else if oscillating {
            Some(Criterion::Alternation)
        } else if stalled {
            Some(Criterion::Stall)
        } else {
            None
        };
        if let (Some(c), None) = (criterion, self.criterion) {
            self.criterion = Some(c);
            self.diverged_at = Some(t);
        }
        criterion.is_some()
    }

    /// Counts, per joint velocity, the steps its sign has alternated from the previous
    /// row's at a speed above [`OSCILLATION_VELOCITY`]; true once one reaches
    /// [`OSCILLATION_STEPS`]. Reads the previous row before it is overwritten.
    fn oscillation(&mut self, row: &[f64]) -> bool {
        let l = self.layout;
        let blocks = std::iter::once(l.master()).chain((0..l.slaves).map(|i| l.slave(i)));
        let mut hit = false;
        for (b, off) in blocks.enumerate() {
            for j in 0..l.dof {
                let c = off + l.dq() + j;
                let (now, before) = (row[c], self.last_row[c]);
                let (n, start) = &mut self.alternations[b * l.dof + j];
                let flips = self.first_t != Some(row[0])
                    && now * before < 0.0
                    && now.abs() > OSCILLATION_VELOCITY
                    && before.abs() > OSCILLATION_VELOCITY;
                let amplitude = 0.5 * (now - before).abs();
                *n = if flips { *n + 1 } else { 0 };
                if *n == 1 {
                    *start = amplitude;
                }
                if *n >= OSCILLATION_STEPS {
                    if amplitude >= *start {
                        hit = true;
                    } else {
                        // Decaying: a new window from the next alternation on.
                        *n = 0;
                    }
                }
            }
        }
        hit
    }

    /// The summary of the rows fed so far.
    pub fn finish(&self) -> Summary {
        let l = self.layout;
        let row = &self.last_row;
        let end_time = row[0];
        let settling_time = match (self.last_above, self.first_t) {
            (None, first) => first,
            (Some(t), _) if t >= end_time => None,
            // In integer ns: t + dt in floating point prints 9.450999999999999.
            (Some(t), _) => Some(ns_to_secs(secs_to_ns(t) + secs_to_ns(self.dt))),
        };
        let slice = |off: usize, len: usize| row[off..off + len].to_vec();
        let mut residual = vec![0.0; l.dof];
        for (j, r) in residual.iter_mut().enumerate() {
            let fs: f64 = (0..l.slaves)
                .map(|i| row[l.slave(i) + l.force() + j])
                .sum::<f64>()
                / l.slaves as f64;
            *r = row[l.master() + l.force() + j] + fs;
        }
        Summary {
            max_error_last_second: self.last_second.max(end_time),
            settling_time: if self.diverged_at.is_some() {
                None
            } else {
                settling_time
            },
            settling_threshold: SETTLING_THRESHOLD,
            cost: self.cost,
            final_velocity_master: slice(l.master() + l.dq(), l.dof),
            final_velocity_slaves: (0..l.slaves)
                .map(|i| slice(l.slave(i) + l.dq(), l.dof))
                .collect(),
            force_residual: residual.iter().map(|x| x * x).sum::<f64>().sqrt(),
            diverged: self.diverged_at.is_some(),
            diverged_at: self.diverged_at,
            divergence_criterion: match self.criterion {
                Some(Criterion::Alternation) => format!(
                    "a non-decaying oscillation: a joint velocity alternated in sign from step to step for {OSCILLATION_STEPS} consecutive steps above {OSCILLATION_VELOCITY} rad/s, its amplitude no smaller at the end than at the start"
                ),
                Some(Criterion::Stall) => format!(
                    "a non-decaying motion: for {STALL_WINDOWS} consecutive {STALL_WINDOW} s windows the joint velocities' RMS stayed above {STALL_VELOCITY} rad/s and max_i |e_i|∞ did not decrease from one window to the next"
                ),
                Some(Criterion::Bounds) | None => format!(
                    "a non-finite state, max_i |e_i|∞ > {DIVERGED_ERROR} rad, or a joint speed > {DIVERGED_VELOCITY} rad/s"
                ),
            },
            end_time,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_matches_width_and_names() {
        let l = TraceLayout {
            dof: 2,
            slaves: 3,
            task: 2,
        };
        let h = l.header();
        assert_eq!(h.len(), l.width());
        assert_eq!(h[l.master()], "qm_1");
        assert_eq!(h[l.master() + l.dq() + 1], "dqm_2");
        assert_eq!(h[l.slave(2)], "qs3_1");
        assert_eq!(h[l.slave(1) + l.error() + 1], "e2_2");
        assert_eq!(h[l.slave(0) + l.position()], "ps1_1");
        assert_eq!(h.last().map(String::as_str), Some("e3_2"));
    }

    #[test]
    fn summary_settling_and_cost() {
        let l = TraceLayout {
            dof: 1,
            slaves: 2,
            task: 1,
        };
        let mut b = SummaryBuilder::new(l, 3.0, 1.0);
        for (t, e) in [(0.0, 1.0), (1.0, 0.5), (2.0, 0.001), (3.0, 0.002)] {
            let mut row = vec![0.0; l.width()];
            row[0] = t;
            row[l.slave(0) + l.error()] = e;
            row[l.slave(1) + l.error()] = -e;
            assert!(!b.push(&row));
        }
        let s = b.finish();
        assert_eq!(s.settling_time, Some(2.0));
        assert!((s.cost - (2.0 + 0.5 + 2e-6)).abs() < 1e-12, "{}", s.cost);
        assert_eq!(s.max_error_last_second, vec![0.002, 0.002]);
        assert!(!s.diverged);
    }

    /// Feeds `seconds` of rows at dt = 1 ms: every joint velocity `speed(t)`, every
    /// error `error(t)`; returns the summary.
    fn feed(seconds: f64, speed: impl Fn(f64) -> f64, error: impl Fn(f64) -> f64) -> Summary {
        let l = TraceLayout {
            dof: 1,
            slaves: 2,
            task: 1,
        };
        let dt = 0.001;
        let mut b = SummaryBuilder::new(l, seconds, dt);
        let steps = (seconds / dt).round() as u64;
        for k in 0..=steps {
            let t = k as f64 * dt;
            let mut row = vec![0.0; l.width()];
            row[0] = t;
            row[l.master() + l.dq()] = speed(t);
            for i in 0..l.slaves {
                row[l.slave(i) + l.dq()] = speed(t);
                row[l.slave(i) + l.error()] = error(t);
            }
            if b.push(&row) {
                break;
            }
        }
        b.finish()
    }

    /// An oscillation of 10 rad/s with a period of 0.5 s (no step-to-step sign
    /// alternation, far below the speed bound) whose error grows slowly is divergence by
    /// the stall criterion, declared at the end of the fourth 1 s window (the first
    /// has no predecessor to compare with).
    #[test]
    fn a_large_motion_whose_error_does_not_decrease_is_a_stall() {
        use std::f64::consts::TAU;
        let s = feed(10.0, |t| 10.0 * (TAU * 2.0 * t).sin(), |t| 1.0 + 0.01 * t);
        assert!(s.diverged, "{s:?}");
        assert!(s.divergence_criterion.starts_with("a non-decaying motion"));
        assert_eq!(s.diverged_at, Some(3.999));
        assert_eq!(s.settling_time, None);
    }

    /// The same motion with an error that halves every second is a decaying
    /// transient, and a still arm with a constant error (held against a wall) is not a
    /// stall either.
    #[test]
    fn a_decreasing_error_or_a_still_arm_is_not_a_stall() {
        use std::f64::consts::TAU;
        let s = feed(10.0, |t| 10.0 * (TAU * 2.0 * t).sin(), |t| 0.5f64.powf(t));
        assert!(!s.diverged, "{s:?}");
        let s = feed(10.0, |_| 0.01, |_| 0.76);
        assert!(!s.diverged, "{s:?}");
        // Just below the speed threshold: 4.9 rad/s RMS.
        let s = feed(10.0, |_| 4.9 / 3f64.sqrt(), |t| 1.0 + t);
        assert!(!s.diverged, "{s:?}");
    }

    /// A step-to-step alternation of 50 rad/s around a slow motion: growing by 0.1 %
    /// a step or holding its amplitude it is divergence by the alternation criterion
    /// after its first window; decaying by 0.5 % a step (|z| = 0.995: 40 % lost over a
    /// window) it is not, however long it stays above the speed threshold.
    #[test]
    fn an_alternation_diverges_only_if_it_does_not_decay() {
        let alternating = |z: f64| {
            move |t: f64| {
                let k = (t / 0.001).round();
                let sign = if k as i64 % 2 == 0 { 1.0 } else { -1.0 };
                0.2 * t + sign * 50.0 * z.powf(k)
            }
        };
        for z in [1.001, 1.0] {
            let s = feed(2.0, alternating(z), |_| 0.5);
            assert!(s.diverged, "z = {z}: {s:?}");
            assert!(
                s.divergence_criterion
                    .starts_with("a non-decaying oscillation")
            );
            assert_eq!(s.diverged_at, Some(0.1), "z = {z}");
        }
        let s = feed(2.0, alternating(0.995), |_| 0.5);
        assert!(!s.diverged, "{s:?}");
    }

    /// max_error_last_second is the maximum over the second before the last row fed,
    /// not over the last second of the requested duration: a run that stops at 4 s of
    /// 10 reports its errors of 3–4 s.
    #[test]
    fn the_last_second_is_the_rows_last_second() {
        let l = TraceLayout {
            dof: 1,
            slaves: 2,
            task: 1,
        };
        let dt = 0.001;
        let mut b = SummaryBuilder::new(l, 10.0, dt);
        for k in 0..=4000 {
            let t = k as f64 * dt;
            let mut row = vec![0.0; l.width()];
            row[0] = t;
            // Slave 1's error is 0.3 until 3 s and 0.004 after; slave 2's 0.02 at 3.5 s.
            row[l.slave(0) + l.error()] = if t < 2.9995 { 0.3 } else { 0.004 };
            row[l.slave(1) + l.error()] = if k == 3500 { -0.02 } else { 0.001 };
            b.push(&row);
        }
        let s = b.finish();
        assert_eq!(s.max_error_last_second, vec![0.004, 0.02]);
        // With a step below a millisecond the buckets are 1 ms long.
        let mut b = SummaryBuilder::new(l, 10.0, 0.0001);
        for k in 0..=40000 {
            let t = k as f64 * 0.0001;
            let mut row = vec![0.0; l.width()];
            row[0] = t;
            row[l.slave(0) + l.error()] = if k < 29990 { 0.3 } else { 0.004 };
            b.push(&row);
        }
        assert_eq!(b.finish().max_error_last_second, vec![0.004, 0.0]);
    }
}
