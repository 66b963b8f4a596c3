//! Fault injection in the network (the scenario's `[faults]` table): what a real
//! link does that the paper's does not. Every draw is seeded and made once per
//! sampling instant whatever the outcome, so a run with faults is as repeatable as
//! one without, and the simulator and the scheduler process inject the same faults
//! at the same instants.
//!
//! - `loss`: the whole transmission of instant k (both directions) is lost. The
//!   protocol still counts it as sent: Try-Once-Discard tries once and discards, so
//!   η_i (`eq:eta_TOD`) is measured from the value that was sent, not received.
//! - `spike_probability`, `spike_delay`: T_k is replaced by `spike_delay`, which may
//!   exceed MAD. The in-order rule still holds (later samples queue behind the spike),
//!   and the run's summary flags it as outside the certified assumptions.
//! - `outage`: one slave's link is down for the instants s_k in [from, to): its
//!   samples do not reach the network (it is not granted, and is lost after the link
//!   timeout) and the master's samples do not reach it (it goes to safe hold).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// One slave's link down over a window of sampling instants.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Outage {
    /// The slave, 1-based.
    pub slave: usize,
    /// Start of the window (s).
    pub from: f64,
    /// End of the window (s), excluded.
    pub to: f64,
}

/// The scenario's `[faults]` table; all off by default.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Faults {
    /// Probability that an instant's transmission is lost, in [0, 1).
    #[serde(default)]
    pub loss: f64,
    /// Probability that T_k is replaced by `spike_delay`, in [0, 1].
    #[serde(default)]
    pub spike_probability: f64,
    /// The delay of a spike (s), > 0; may exceed MAD.
    #[serde(default)]
    pub spike_delay: f64,
    /// Seed of the loss and spike draws.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// One slave's outage window.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outage: Option<Outage>,
}

fn default_seed() -> u64 {
    1
}

impl Default for Faults {
    fn default() -> Self {
        Faults {
            loss: 0.0,
            spike_probability: 0.0,
            spike_delay: 0.0,
            seed: default_seed(),
            outage: None,
        }
    }
}

impl Faults {
    /// Whether no fault is injected (the scenario then omits the table).
    pub fn is_none(&self) -> bool {
        *self == Faults::default()
    }

    /// The largest delay a packet can be given (s): MAD or a longer spike.
    pub fn max_delay(&self, mad: f64) -> f64 {
        if self.spike_probability > 0.0 {
            mad.max(self.spike_delay)
        } else {
            mad
        }
    }

    /// Why the table is invalid for a run with `slaves` slaves, if it is.
    pub fn check(&self, slaves: usize) -> Result<(), InvalidFaults> {
        let bad = |f: &str, v: String, a: &str| {
            Err(InvalidFaults {
                field: format!("faults.{f}"),
                value: v,
                allowed: a.to_string(),
            })
        };
        if !(self.loss.is_finite() && (0.0..1.0).contains(&self.loss)) {
            return bad(
                "loss",
                format!("{:?}", self.loss),
                "a probability in [0, 1)",
            );
        }
        if !(self.spike_probability.is_finite() && (0.0..=1.0).contains(&self.spike_probability)) {
            return bad(
                "spike_probability",
                format!("{:?}", self.spike_probability),
                "a probability in [0, 1]",
            );
        }
        if self.spike_probability > 0.0 && !(self.spike_delay.is_finite() && self.spike_delay > 0.0)
        {
            return bad(
                "spike_delay",
                format!("{:?}", self.spike_delay),
                "a finite delay > 0 s (it may exceed MAD)",
            );
        }
        if let Some(o) = &self.outage {
            if !(1..=slaves).contains(&o.slave) {
                return bad(
                    "outage.slave",
                    o.slave.to_string(),
                    &format!("a slave of 1..={slaves}"),
                );
            }
            if !(o.from.is_finite() && o.to.is_finite() && 0.0 <= o.from && o.from < o.to) {
                return bad(
                    "outage",
                    format!("from = {:?}, to = {:?}", o.from, o.to),
                    "a window 0 ≤ from < to (s)",
                );
            }
        }
        Ok(())
    }
}

/// A `[faults]` field outside what is allowed ([`Faults::check`]). The scenario's
/// validation reports it as [`crate::config::ConfigError::Invalid`] (the `From`
/// lives there, so that this module does not import the one that imports it).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InvalidFaults {
    /// Dotted path of the field, e.g. `faults.outage.slave`.
    pub field: String,
    /// The offending value as written.
    pub value: String,
    /// What is allowed.
    pub allowed: String,
}

impl std::fmt::Display for InvalidFaults {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "`{}` = {}: {}", self.field, self.value, self.allowed)
    }
}

impl std::error::Error for InvalidFaults {}

/// What the injector decided for one instant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Fault {
    /// Delivered as drawn.
    #[default]
    None,
    /// Lost: nothing is delivered.
    Loss,
    /// Delayed by the spike instead of the model's T_k.
    Spike,
}

impl Fault {
    /// The name in `grants.csv` (empty for none).
    pub fn as_str(self) -> &'static str {
        match self {
            Fault::None => "",
            Fault::Loss => "loss",
            Fault::Spike => "spike",
        }
    }

    /// From the name in `grants.csv`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "" => Some(Fault::None),
            "loss" => Some(Fault::Loss),
            "spike" => Some(Fault::Spike),
            _ => None,
        }
    }
}

/// The scenario's faults, drawn instant by instant.
#[derive(Debug, Clone)]
pub struct FaultInjector {
    faults: Faults,
    spike_ns: i64,
    outage_ns: Option<(usize, i64, i64)>,
    rng: ChaCha8Rng,
}

impl FaultInjector {
    /// The injector of a validated `[faults]` table.
    pub fn new(faults: &Faults) -> Self {
        let ns = crate::time::secs_to_ns;
        FaultInjector {
            faults: *faults,
            spike_ns: ns(faults.spike_delay),
            outage_ns: faults
                .outage
                .map(|o| (o.slave.saturating_sub(1), ns(o.from), ns(o.to))),
            rng: ChaCha8Rng::seed_from_u64(faults.seed),
        }
    }

    /// Whether slave `slave` (0-based) is cut off at instant s_k.
    pub fn in_outage(&self, slave: usize, s_k_ns: i64) -> bool {
        self.outage_ns
            .is_some_and(|(i, from, to)| i == slave && (from..to).contains(&s_k_ns))
    }

    /// The slave (0-based) cut off at s_k, if any.
    pub fn cut_at(&self, s_k_ns: i64) -> Option<usize> {
        self.outage_ns
            .filter(|(_, from, to)| (*from..*to).contains(&s_k_ns))
            .map(|(i, _, _)| i)
    }

    /// The fault of the next instant and its delay: the model's `delay_ns` or the
    /// spike's. Two draws every instant, whatever they give.
    pub fn draw(&mut self, delay_ns: i64) -> (Fault, i64) {
        let lose: f64 = self.rng.random();
        let spike: f64 = self.rng.random();
        if lose < self.faults.loss {
            (Fault::Loss, delay_ns)
        } else if spike < self.faults.spike_probability {
            (Fault::Spike, self.spike_ns)
        } else {
            (Fault::None, delay_ns)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_are_seeded_and_near_their_probabilities() {
        let f = Faults {
            loss: 0.1,
            spike_probability: 0.05,
            spike_delay: 0.5,
            seed: 9,
            outage: None,
        };
        let run = || {
            let mut inj = FaultInjector::new(&f);
            (0..20_000).map(|_| inj.draw(7).0).collect::<Vec<_>>()
        };
        let a = run();
        assert_eq!(a, run(), "same seed, same faults");
        let loss = a.iter().filter(|x| **x == Fault::Loss).count() as f64 / 20_000.0;
        let spike = a.iter().filter(|x| **x == Fault::Spike).count() as f64 / 20_000.0;
        assert!((loss - 0.1).abs() < 0.01, "loss rate {loss}");
        // A spike needs the loss draw to have missed: 0.9 · 0.05.
        assert!((spike - 0.045).abs() < 0.006, "spike rate {spike}");
        let mut inj = FaultInjector::new(&f);
        assert!((0..1000).all(|_| inj.draw(7) != (Fault::None, 500_000_000)));
    }

    #[test]
    fn outage_window_is_half_open() {
        let f = Faults {
            outage: Some(Outage {
                slave: 2,
                from: 1.0,
                to: 2.0,
            }),
            ..Faults::default()
        };
        let inj = FaultInjector::new(&f);
        assert!(!inj.in_outage(1, 999_999_999));
        assert!(inj.in_outage(1, 1_000_000_000));
        assert!(!inj.in_outage(0, 1_500_000_000));
        assert!(!inj.in_outage(1, 2_000_000_000));
        assert_eq!(inj.cut_at(1_500_000_000), Some(1));
        assert_eq!(f.check(3), Ok(()));
        assert_eq!(
            f.check(1),
            Err(InvalidFaults {
                field: "faults.outage.slave".into(),
                value: "2".into(),
                allowed: "a slave of 1..=1".into(),
            })
        );
    }
}
