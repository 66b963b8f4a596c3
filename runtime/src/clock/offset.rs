//! The scheduler's clock seen from a robot: s_k, t_k and every latency are defined
//! on the scheduler's CLOCK_MONOTONIC, and a robot on another host (or in a time
//! namespace, `run.sh --netns-skew`) has its own. Before its first hello a robot in
//! real time exchanges [`CLOCK_ROUNDS`] timestamped rounds with the scheduler over
//! `status` and `control`, four timestamps each (NTP's on-wire exchange, RFC 5905):
//! t₁ its send, t₂ the scheduler's receive, t₃ the scheduler's send, t₄ its
//! receive. A round gives the offset θ = ((t₂ − t₁) + (t₃ − t₄)) / 2 of the
//! scheduler's clock over ours and the round trip δ = (t₄ − t₁) − (t₃ − t₂); θ is
//! exact when the two one-way delays are equal and off by at most δ/2 otherwise, so
//! the round with the smallest δ is kept and δ/2 is the uncertainty reported.
//!
//! During the run the robot goes on: one round every [`TRACK_EVERY_STEPS`] steps,
//! its request sent at the step before a sampling instant (when the scheduler is
//! awake and polling), its answer read at the robot's next step (so δ holds up to
//! a step of the robot's own polling: an in-run estimate is coarser than the join's).
//! [`OffsetTrack`] keeps the best round of every [`TRACK_WINDOW`] rounds; each
//! window's estimate gives the drift since the join's, and moves the applied offset
//! when it lies outside the uncertainties of both (the clocks drifted apart by more
//! than either estimate can tell).

/// Rounds a robot completes before its first hello.
pub const CLOCK_ROUNDS: u32 = 8;
/// Time between two clock requests of a robot (ns).
pub const CLOCK_REQUEST_EVERY_NS: i64 = 10_000_000;

/// One round's four timestamps (ns): t₁, t₄ on the robot's clock, t₂, t₃ on the
/// scheduler's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Round {
    pub t1: i64,
    pub t2: i64,
    pub t3: i64,
    pub t4: i64,
}

impl Round {
    /// δ: the round trip minus the scheduler's time between receive and send.
    pub fn delay(&self) -> i64 {
        (self.t4 - self.t1) - (self.t3 - self.t2)
    }

    /// θ: the scheduler's clock minus ours.
    pub fn offset(&self) -> i64 {
        ((self.t2 - self.t1) + (self.t3 - self.t4)) / 2
    }
}

/// The best round so far.
#[derive(Debug, Clone, Copy, Default)]
pub struct OffsetEstimate {
    best: Option<Round>,
    rounds: u32,
}

impl OffsetEstimate {
    /// Takes a round; kept if its δ is the smallest yet (a round whose δ is
    /// negative is impossible on two steady clocks and is dropped).
    pub fn add(&mut self, r: Round) {
        if r.delay() < 0 {
            return;
        }
        self.rounds += 1;
        if self.best.is_none_or(|b| r.delay() < b.delay()) {
            self.best = Some(r);
        }
    }

    /// The round kept, if any.
    pub fn best(&self) -> Option<Round> {
        self.best
    }

    /// Rounds taken.
    pub fn rounds(&self) -> u32 {
        self.rounds
    }

    /// θ (ns): add it to a time on our clock to get the scheduler's; 0 before any
    /// round.
    pub fn offset_ns(&self) -> i64 {
        self.best.map_or(0, |b| b.offset())
    }

    /// The offset a robot applies to the session epoch (ns): θ, or 0 when |θ| is
    /// within its uncertainty. On one host the clocks are the same and θ is noise
    /// (about ±100 µs here); shifting the epoch by it would only misalign the robots'
    /// steps, which share CLOCK_MONOTONIC exactly.
    pub fn applied_ns(&self) -> i64 {
        match self.uncertainty_ns() {
            Some(u) if self.offset_ns().abs() > u => self.offset_ns(),
            _ => 0,
        }
    }

    /// Half the best round trip (ns), `None` before any round: the true offset lies
    /// within it of [`OffsetEstimate::offset_ns`] (to 1 ns of rounding) whatever the
    /// asymmetry of the two one-way delays.
    pub fn uncertainty_ns(&self) -> Option<i64> {
        self.best.map(|b| b.delay() / 2)
    }
}

/// Steps between two in-run clock rounds of a robot (1 s at dt = 1 ms).
pub const TRACK_EVERY_STEPS: i64 = 1000;
/// In-run rounds per window: each window's best round is one estimate.
pub const TRACK_WINDOW: u32 = 10;

/// One window's estimate during the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrackEstimate {
    /// t₁ of its best round, on the robot's clock (ns).
    pub at_ns: i64,
    /// θ (ns).
    pub offset_ns: i64,
    /// δ/2 (ns).
    pub uncertainty_ns: i64,
}

impl TrackEstimate {
    /// The estimate of a round.
    pub fn of(r: &Round) -> Self {
        TrackEstimate {
            at_ns: r.t1,
            offset_ns: r.offset(),
            uncertainty_ns: r.delay() / 2,
        }
    }

    /// The drift from `earlier` to this estimate (ns per s: parts per billion);
    /// `None` when they are at the same time.
    pub fn drift_ppb(&self, earlier: &TrackEstimate) -> Option<f64> {
        let span = self.at_ns - earlier.at_ns;
        (span > 0).then(|| (self.offset_ns - earlier.offset_ns) as f64 / span as f64 * 1e9)
    }

    /// Whether this estimate and `applied` cannot both be right: they differ by
    /// more than their uncertainties together.
    pub fn disagrees_with(&self, applied: &TrackEstimate) -> bool {
        (self.offset_ns - applied.offset_ns).abs() > self.uncertainty_ns + applied.uncertainty_ns
    }
}

/// The in-run rounds, window by window.
#[derive(Debug, Clone, Copy, Default)]
pub struct OffsetTrack {
    window: OffsetEstimate,
}

impl OffsetTrack {
    /// Takes a round; at the end of a window, its estimate.
    pub fn add(&mut self, r: Round) -> Option<TrackEstimate> {
        self.window.add(r);
        if self.window.rounds() < TRACK_WINDOW {
            return None;
        }
        let best = self.window.best.map(|b| TrackEstimate::of(&b));
        self.window = OffsetEstimate::default();
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// With symmetric delays the offset is exact; the round with the smallest round
    /// trip wins, and its error is within half of it.
    #[test]
    fn the_shortest_round_gives_the_offset_within_half_its_round_trip() {
        let theta = 1_000_000_000_000; // the scheduler's clock 1000 s ahead
        let round = |t1: i64, up: i64, hold: i64, down: i64| Round {
            t1,
            t2: t1 + up + theta,
            t3: t1 + up + hold + theta,
            t4: t1 + up + hold + down,
        };
        let mut e = OffsetEstimate::default();
        assert_eq!(e.offset_ns(), 0);
        assert_eq!(e.uncertainty_ns(), None);
        e.add(round(0, 5_000, 100, 9_000)); // asymmetric, long
        e.add(round(10, 1_000, 50, 1_200)); // the shortest
        e.add(round(20, 3_000, 10, 3_000));
        assert_eq!(e.rounds(), 3);
        assert_eq!(e.uncertainty_ns(), Some(1_100));
        let err = (e.offset_ns() - theta).abs();
        assert_eq!(err, 100, "(1000 − 1200) / 2");
        assert!(err <= e.uncertainty_ns().unwrap_or(0));
        assert_eq!(e.applied_ns(), e.offset_ns());
        // An impossible round is dropped.
        e.add(Round {
            t1: 0,
            t2: 10,
            t3: 1_000_000,
            t4: 5,
        });
        assert_eq!(e.rounds(), 3);
        // On one clock, an offset within its uncertainty is not applied.
        let mut same = OffsetEstimate::default();
        same.add(Round {
            t1: 0,
            t2: 150,
            t3: 160,
            t4: 250,
        });
        assert_eq!((same.offset_ns(), same.uncertainty_ns()), (30, Some(120)));
        assert_eq!(same.applied_ns(), 0);
    }

    /// A window of rounds gives one estimate, its best round's; a clock drifting by
    /// 50 ppm shows as 50 000 ppb, and an estimate moved by more than both
    /// uncertainties disagrees with the one applied.
    #[test]
    fn windows_follow_a_drifting_clock() {
        // The scheduler's clock runs 50 ppm fast: θ(t) = 5e-5 · t.
        let round = |t1: i64, trip: i64| {
            let theta = t1 / 20_000;
            Round {
                t1,
                t2: t1 + trip / 2 + theta,
                t3: t1 + trip / 2 + theta,
                t4: t1 + trip,
            }
        };
        let mut track = OffsetTrack::default();
        let mut estimates = Vec::new();
        for i in 0..2 * TRACK_WINDOW as i64 {
            // Every third round is slow: the window keeps its fastest.
            let trip = if i % 3 == 0 { 900_000 } else { 100_000 };
            if let Some(e) = track.add(round(i * 1_000_000_000, trip)) {
                estimates.push(e);
            }
        }
        assert_eq!(estimates.len(), 2);
        assert!(estimates.iter().all(|e| e.uncertainty_ns == 50_000));
        let drift = estimates[1].drift_ppb(&estimates[0]).expect("a span");
        assert!((drift - 50_000.0).abs() < 1.0, "{drift}");
        let joined = TrackEstimate::of(&round(0, 100_000));
        assert!(!estimates[0].disagrees_with(&joined), "{:?}", estimates[0]);
        assert!(estimates[1].disagrees_with(&joined), "{:?}", estimates[1]);
    }
}
