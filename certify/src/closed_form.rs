//! Closed-form bounds for scalar gains, derived by hand; the tests hold the SDP to them.
//!
//! # Theorem 1 with K_i^p = k_p I, K_i^d = k_d I
//!
//! *Reduction to n = 1.* For gains k·I_n, any scalar solution r gives the matrix
//! solution r·I_n; conversely compressing Π_i with I_4 ⊗ e_1 maps a matrix solution to a
//! scalar one (r = e_1ᵀ R e_1). So the scalar LMI decides.
//!
//! *Decoupling.* In `eq:LMI_RR` q̇_m couples only with ∫q̇_si and q̇_si only with ∫q̇_m,
//! so a permutation turns the 4×4 matrix Π_i into diag(A_i, B_i):
//!
//! ```text
//! A_i = [ −2k_d + h_M r_m   −k_p        ]     B_i = [ −2k_d + h_S r_si   −k_p       ]
//!       [ −k_p              −r_si / h_S ]           [ −k_p               −r_m / h_M ]
//! ```
//!
//! With a = h_M r_m and b = h_S r_si, A_i, B_i < 0 iff a, b ∈ (0, 2k_d) and
//!
//! ```text
//! (2k_d − a)·b > k_p² h_S²      and      (2k_d − b)·a > k_p² h_M².
//! ```
//!
//! For fixed a a suitable b exists iff k_p² h_S² / (2k_d − a) < 2k_d − k_p² h_M² / a,
//! i.e. φ(a) = (2k_d − a)(2k_d − k_p² h_M² / a) > k_p² h_S². φ′(a) = 0 at a = k_p h_M,
//! where φ = (2k_d − k_p h_M)². Hence Theorem 1 holds iff
//!
//! ```text
//! h_M + h_S < 2 k_d / k_p,
//! ```
//!
//! and with h_M = MATI + MAD, h_S = N·MATI + MAD:
//!
//! ```text
//! MATI < (2 k_d / k_p − 2 MAD) / (N + 1),   nothing certifiable when MAD ≥ k_d / k_p.
//! ```
//!
//! The inequality is strict, so this is a supremum the SDP approaches from below.
//! For K^p = K^d = 20 I it gives 2/3, 0.5333, 1/3 (N = 2) and 1/2, 0.4, 1/4 (N = 3),
//! Table I's RR row.
//!
//! *Different k_p,i, common k_d.* Slave i's LMI alone forces h_M + h_S < 2k_d / k_p,i,
//! so the largest k_p binds. It is also enough: with a = k_p,max h_M every slave has
//! φ_i(a) = (2k_d − k_p,max h_M)(2k_d − k_p,i² h_M / k_p,max) ≥ (2k_d − k_p,max h_M)²,
//! which exceeds k_p,max² h_S² ≥ k_p,i² h_S². So MATI < (2k_d / k_p,max − 2MAD)/(N + 1); for Table III
//! (k_p = 10, 20, 30, k_d = 20, N = 3) that is 1/3, 0.2333 and 1/12 = 0.0833 at
//! MAD = 0, 0.2, 0.5, where the paper prints 0.1.
//!
//! # Theorem 2 with K_i^p = k_p I, K_i^d = k_d I
//!
//! The LMI family is invariant under permuting the slaves (in both
//! [`TodReading`](crate::TodReading)s) and convex, so averaging a solution over all
//! permutations gives one with equal r_si = r_s, g_i = g, q_i = q, u_i = u; the two
//! readings then coincide. `eq:Omega_TOD` with q = t·g, u = υ·g is
//! (t/(N−1) − υ)(1 − t) > t², and sup_t of t/(N−1) − t²/(1 − t) is
//! c_N = (√(N/(N−1)) − 1)², so some q exists iff u < c_N g. Σ_i decouples into
//! {q̇_m, ∫q̇_si, η_j (N−1 of them)} and {q̇_si, ∫q̇_m}; with Schur complements, and
//! r_m = k_p a, r_s = k_p b, g = k_p γ, Y = 2k_d / (k_p h_M), m = (N−1)/c_N:
//!
//! ```text
//! a + 1/b + m/γ < Y      and      b + γ + 1/a < Y.
//! ```
//!
//! The KKT conditions of min max(…) give a = b = 1, γ = √m and the value 2 + √m, with
//! √m = (N−1)(√N + √(N−1)). Hence
//!
//! ```text
//! h_M < 2 k_d / (k_p (2 + (N−1)(√N + √(N−1)))),   MATI < that − MAD.
//! ```
//!
//! For k_p = k_d: 2/(3 + √2) = 0.45308 (N = 2) and 0.24118 (N = 3), Table II's h_M.

/// sup MATI of Theorem 1 for K^p = k_p I, K^d = k_d I on every slave; `None` if no
/// MATI > 0 is certifiable. See the module documentation for the derivation.
pub fn round_robin_mati_sup(slaves: usize, kp: f64, kd: f64, mad: f64) -> Option<f64> {
    round_robin_mati_sup_common_damping(&vec![kp; slaves], kd, mad)
}

/// sup MATI of Theorem 1 for K_i^p = k_p,i I (any positive values) and a common
/// K^d = k_d I; N is `kp.len()`.
pub fn round_robin_mati_sup_common_damping(kp: &[f64], kd: f64, mad: f64) -> Option<f64> {
    let kp_max = kp.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let sup = (2.0 * kd / kp_max - 2.0 * mad) / (kp.len() as f64 + 1.0);
    (sup > 0.0).then_some(sup)
}

/// Theorem 1's exact condition for scalar gains: h_M + h_S < 2 k_d / k_p.
pub fn round_robin_condition(kp: f64, kd: f64, h_m: f64, h_s: f64) -> bool {
    h_m + h_s < 2.0 * kd / kp
}

/// sup h_M of Theorem 2 for K^p = k_p I, K^d = k_d I on every slave, N ≥ 2.
pub fn tod_h_m_sup(slaves: usize, kp: f64, kd: f64) -> f64 {
    let n = slaves as f64;
    2.0 * kd / (kp * (2.0 + (n - 1.0) * (n.sqrt() + (n - 1.0).sqrt())))
}

/// sup MATI of Theorem 2 for equal scalar gains: h_M sup − MAD; `None` if ≤ 0.
pub fn tod_mati_sup(slaves: usize, kp: f64, kd: f64, mad: f64) -> Option<f64> {
    let sup = tod_h_m_sup(slaves, kp, kd) - mad;
    (sup > 0.0).then_some(sup)
}
