//! Scheduling protocols: which one slave may transmit at sampling instant s_k.
//!
//! A protocol sees the slaves' fresh samples q_si(s_k), the values last sent
//! q̂_si(s_{k−1}), and which slaves are alive, and names one slave (`i_k^*`). A new
//! protocol is one new file implementing [`Protocol`] plus a variant of
//! [`crate::config::ProtocolKind`].

mod rr;
mod tod;

pub use rr::RoundRobin;
pub use tod::TryOnceDiscard;

use nalgebra::DVector;

/// What a protocol may look at when it grants s_k.
#[derive(Debug, Clone, Copy)]
pub struct GrantContext<'a> {
    /// Sampling index k.
    pub k: u64,
    /// q_si(s_k), one per slave (0-based index i − 1).
    pub samples: &'a [DVector<f64>],
    /// q̂_si(s_{k−1}): the last value of each slave actually sent (zero before its first
    /// grant, the paper's q̂(s₋₁) = 0).
    pub last_sent: &'a [DVector<f64>],
    /// Whether each slave is reachable; a protocol never grants a dead one.
    pub live: &'a [bool],
}

/// A scheduling protocol. `select` is called once per sampling instant, in order of k.
pub trait Protocol: Send + std::fmt::Debug {
    /// Short name used in outputs (`rr`, `tod`, …).
    fn name(&self) -> &'static str;
    /// The 0-based index of the granted slave, `None` if no slave is live.
    fn select(&mut self, ctx: &GrantContext<'_>) -> Option<usize>;
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_vectors(rng: &mut ChaCha8Rng, n: usize) -> Vec<DVector<f64>> {
        (0..n)
            .map(|_| DVector::from_fn(2, |_, _| rng.random_range(-1.0..1.0)))
            .collect()
    }

    /// `eq:ikstar_RR` and `eq:ik_RR`: every window of N consecutive instants grants
    /// each slave exactly once.
    #[test]
    fn rr_grants_each_slave_once_per_window() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for n in 2..=7 {
            let mut order: Vec<usize> = (0..n).collect();
            // A shuffled cyclic order must keep the property.
            for i in (1..n).rev() {
                order.swap(i, rng.random_range(0..=i));
            }
            let mut rr = RoundRobin::new(order.clone());
            let live = vec![true; n];
            let grants: Vec<usize> = (0..(5 * n as u64))
                .map(|k| {
                    let s = random_vectors(&mut rng, n);
                    let ctx = GrantContext {
                        k,
                        samples: &s,
                        last_sent: &s,
                        live: &live,
                    };
                    rr.select(&ctx).expect("a live slave")
                })
                .collect();
            assert_eq!(grants[0], order[0]);
            for w in grants.windows(n) {
                let mut seen = w.to_vec();
                seen.sort_unstable();
                assert_eq!(seen, (0..n).collect::<Vec<_>>(), "window {w:?}");
            }
        }
    }

    #[test]
    fn rr_skips_dead_slaves_and_resumes() {
        let mut rr = RoundRobin::new(vec![0, 1, 2]);
        let s = vec![DVector::zeros(2); 3];
        let mut grant = |k, live: &[bool]| {
            rr.select(&GrantContext {
                k,
                samples: &s,
                last_sent: &s,
                live,
            })
        };
        assert_eq!(grant(0, &[true, true, true]), Some(0));
        assert_eq!(grant(1, &[true, false, true]), Some(2));
        assert_eq!(grant(2, &[true, false, true]), Some(0));
        assert_eq!(grant(3, &[true, true, true]), Some(1));
        assert_eq!(grant(4, &[false, false, false]), None);
    }

    /// `eq:Def_TOD`: the grant maximises |√Q_i η_i|², η_i = q̂_si(s_{k−1}) − q_si(s_k).
    #[test]
    fn tod_grants_argmax_of_weighted_error() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..500 {
            let n = rng.random_range(2..6);
            let weights: Vec<DMatrix<f64>> = (0..n)
                .map(|_| {
                    let a = DMatrix::from_fn(2, 2, |_, _| rng.random_range(-1.0..1.0));
                    &a * a.transpose() + DMatrix::identity(2, 2) * 0.1
                })
                .collect();
            let mut tod = TryOnceDiscard::new(weights.clone());
            let samples = random_vectors(&mut rng, n);
            let sent = random_vectors(&mut rng, n);
            let live = vec![true; n];
            let got = tod
                .select(&GrantContext {
                    k: 0,
                    samples: &samples,
                    last_sent: &sent,
                    live: &live,
                })
                .expect("live");
            let score = |i: usize| {
                let eta = &sent[i] - &samples[i];
                eta.dot(&(&weights[i] * &eta))
            };
            for i in 0..n {
                assert!(
                    score(got) >= score(i),
                    "granted {got} but {i} scores higher"
                );
            }
        }
    }

    #[test]
    fn tod_breaks_ties_by_lowest_index_and_ignores_dead() {
        let mut tod = TryOnceDiscard::new(vec![DMatrix::identity(2, 2); 3]);
        let samples = vec![DVector::from_row_slice(&[1.0, 0.0]); 3];
        let sent = vec![DVector::zeros(2); 3];
        let mut pick = |live: &[bool]| {
            tod.select(&GrantContext {
                k: 0,
                samples: &samples,
                last_sent: &sent,
                live,
            })
        };
        assert_eq!(pick(&[true, true, true]), Some(0));
        assert_eq!(pick(&[false, true, true]), Some(1));
        assert_eq!(pick(&[false, false, false]), None);
    }
}
