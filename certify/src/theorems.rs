//! Assembly of the LMIs of Theorem 1 (`eq:LMI_RR`), Lemma 3 (`eq:Omega_TOD`) and
//! Theorem 2 (`eq:LMI_TOD`) as affine functions of the decision variables.
//!
//! Block order of Π_i follows χ_i of `eq: Xi`:
//! `χ_i = col{q̇_m, q̇_si, ∫_{t−d_m}^t q̇_m, ∫_{t−d_si}^t q̇_si}`, and Σ_i appends
//! ρ = col{η_j, j ∈ J} after it.

use nalgebra::DMatrix;
use serde::Serialize;

use crate::gains::Gains;
use crate::lmi::{AffineLmi, MatrixVar, triangle};

/// How to read the index sets of L_i and Ψ_i in `eq:LMI_TOD`.
///
/// The LMI is printed with `j ≠ i`, while the proof of Theorem 2 bounds the terms
/// 2 q̇_mᵀ K_j^p η_j − h_M^{-1} η_jᵀ U_j η_j for `j ≠ i_k^*`, the slave that was *not*
/// scheduled. For gains that are equal across slaves both readings give the same bound
/// (the LMI family is permutation invariant and a symmetric solution exists); with
/// different gains the any-scheduled reading is at least as conservative, since it
/// contains the paper's LMIs as the pairs i_k^* = i.
///
/// What they give on Table III (K^p = 10, 20, 30 I, K^d = 20 I, N = 3): the paper's
/// reading reproduces the printed 0.2066 s (MAD = 0) and 0.0066 s (MAD = 0.2); the
/// any-scheduled reading certifies about 0.1853 s at MAD = 0 and nothing at MAD = 0.2
/// (h_M ≈ 0.185 s < 0.2 s). On Tables I/II (equal gains) both give the same numbers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum TodReading {
    /// As printed: Σ_i with J = {j ≠ i}, N LMIs.
    #[default]
    Paper,
    /// Σ_{i,i*} with J = {j ≠ i*} for every slave i and every possible scheduled slave
    /// i*: N² LMIs, valid whichever slave the protocol schedules.
    AnyScheduled,
}

/// How the TOD weights Q_i enter the LMIs.
#[derive(Debug, Clone)]
pub(crate) enum Weights {
    /// Q_i are decision variables (the theorem as stated).
    Free(Vec<MatrixVar>),
    /// Q_i = c·W_i for given W_i and one scalar variable c > 0 (x[scale]): the TOD
    /// protocol only compares |√Q_i η_i|², so a common scale of the weights is free but
    /// their shape is what the scheduler actually uses.
    Fixed {
        /// Index of c in x.
        scale: usize,
        /// W_i.
        weights: Vec<DMatrix<f64>>,
    },
}

impl Weights {
    /// Q_i at the solution x.
    pub fn value(&self, i: usize, x: &[f64]) -> DMatrix<f64> {
        match self {
            Weights::Free(q) => q[i].value(x),
            Weights::Fixed { scale, weights } => &weights[i] * x[*scale],
        }
    }

    /// Number of weights.
    pub fn len(&self) -> usize {
        match self {
            Weights::Free(q) => q.len(),
            Weights::Fixed { weights, .. } => weights.len(),
        }
    }

    fn add(&self, lmi: &mut AffineLmi, bi: usize, bj: usize, i: usize, coef: f64) {
        match self {
            Weights::Free(q) => lmi.add_variable(bi, bj, q[i], coef),
            Weights::Fixed { scale, weights } => lmi.add_scaled(bi, bj, *scale, &weights[i], coef),
        }
    }
}

/// Where each matrix variable of the theorems lives in the solver's vector x.
#[derive(Debug, Clone)]
pub(crate) struct Layout {
    /// R_m: weight of the master's velocity in V_3 (shared by all slaves).
    pub r_m: MatrixVar,
    /// R_si: weight of slave i's velocity in V_3.
    pub r_s: Vec<MatrixVar>,
    /// G_i of V_G (`eq:VG`), TOD only.
    pub g: Vec<MatrixVar>,
    /// Q_i: the TOD weights of `eq:Def_TOD`, TOD only.
    pub q: Weights,
    /// U_i of W_e (`eq:We`), TOD only.
    pub u: Vec<MatrixVar>,
    /// Length of x.
    pub scalars: usize,
}

impl Layout {
    fn new(n: usize, slaves: usize, tod: bool, fixed: Option<&[DMatrix<f64>]>) -> Layout {
        let t = triangle(n);
        let mut next = 0;
        let mut take = || {
            let v = MatrixVar { offset: next, n };
            next += t;
            v
        };
        let r_m = take();
        let r_s = (0..slaves).map(|_| take()).collect();
        let per_slave = if tod { slaves } else { 0 };
        let g = (0..per_slave).map(|_| take()).collect();
        let free = match fixed {
            Some(_) => Vec::new(),
            None => (0..per_slave).map(|_| take()).collect(),
        };
        let u = (0..per_slave).map(|_| take()).collect();
        // The scale of fixed weights goes last, after every matrix variable.
        let q = match fixed {
            Some(w) if tod => {
                let scale = next;
                next += 1;
                Weights::Fixed {
                    scale,
                    weights: w.to_vec(),
                }
            }
            _ => Weights::Free(free),
        };
        Layout {
            r_m,
            r_s,
            g,
            q,
            u,
            scalars: next,
        }
    }

    fn all(&self) -> Vec<(String, MatrixVar)> {
        let mut out = vec![("R_m".to_string(), self.r_m)];
        let free_q: &[MatrixVar] = match &self.q {
            Weights::Free(q) => q,
            Weights::Fixed { .. } => &[],
        };
        for (name, list) in [
            ("R_s", &self.r_s[..]),
            ("G_", &self.g[..]),
            ("Q_", free_q),
            ("U_", &self.u[..]),
        ] {
            for (i, v) in list.iter().enumerate() {
                out.push((format!("{name}{}", i + 1), *v));
            }
        }
        out
    }
}

/// Every decision variable must be positive definite: X ⪰ εI, written −X ⪯ −εI (and
/// the common scale c ≥ ε of fixed TOD weights, which makes every c·W_i > 0).
fn positivity(layout: &Layout, n: usize) -> Vec<AffineLmi> {
    let mut out: Vec<AffineLmi> = layout
        .all()
        .into_iter()
        .map(|(name, v)| {
            let mut lmi = AffineLmi::new(format!("{name} > 0"), 1, n);
            lmi.add_variable(0, 0, v, -1.0);
            lmi
        })
        .collect();
    if let Weights::Fixed { scale, .. } = &layout.q {
        let mut lmi = AffineLmi::new("weight scale c > 0".to_string(), 1, 1);
        lmi.add_variable(
            0,
            0,
            MatrixVar {
                offset: *scale,
                n: 1,
            },
            -1.0,
        );
        out.push(lmi);
    }
    out
}

/// Fills the 4×4 block matrix Π_i of `eq:LMI_RR` into the top-left of `lmi`:
///
/// ```text
/// Π_i = [ −2K_i^d + h_M R_m   0                    0           −K_i^p      ]
///       [ *                  −2K_i^d + h_S R_si   −K_i^p       0           ]
///       [ *                   *                   −R_m / h_M    0           ]
///       [ *                   *                    *           −R_si / h_S  ]
/// ```
fn fill_pi(lmi: &mut AffineLmi, gains: &Gains, i: usize, layout: &Layout, h_m: f64, h_s: f64) {
    let (kp, kd) = (gains.proportional(i), gains.damping(i));
    lmi.add_constant(0, 0, kd, -2.0);
    lmi.add_variable(0, 0, layout.r_m, h_m);
    lmi.add_constant(1, 1, kd, -2.0);
    lmi.add_variable(1, 1, layout.r_s[i], h_s);
    lmi.add_variable(2, 2, layout.r_m, -1.0 / h_m);
    lmi.add_variable(3, 3, layout.r_s[i], -1.0 / h_s);
    lmi.add_constant(0, 3, kp, -1.0);
    lmi.add_constant(1, 2, kp, -1.0);
}

/// Theorem 1: R_m, R_si > 0 and Π_i < 0 for i = 1…N with h_M = MATI + MAD,
/// h_S = N·MATI + MAD.
pub(crate) fn round_robin(gains: &Gains, h_m: f64, h_s: f64) -> (Layout, Vec<AffineLmi>) {
    let n = gains.dof();
    let layout = Layout::new(n, gains.slaves(), false, None);
    let mut lmis = positivity(&layout, n);
    for i in 0..gains.slaves() {
        let mut pi = AffineLmi::new(format!("Pi_{} (eq:LMI_RR)", i + 1), 4, n);
        fill_pi(&mut pi, gains, i, &layout, h_m, h_s);
        lmis.push(pi);
    }
    (layout, lmis)
}

/// Theorem 2 with Lemma 3: R_m, R_si, G_i, Q_i, U_i > 0, Ω_i < 0 (`eq:Omega_TOD`) and
/// Σ_i < 0 (`eq:LMI_TOD`), where Π_i has h_S replaced by h_M = MATI + MAD:
///
/// ```text
/// Ω_i = [ −Q_i/(N−1) + U_i   Q_i        ]      Σ_i = [ Π̄_i   L_iᵀ ]
///       [ *                  −G_i + Q_i ]            [ *      Ψ_i  ]
/// Π̄_i = Π_i + h_M D_1ᵀ G_i D_1,  D_1 = [0, I, 0, 0]   (adds h_M G_i at q̇_si)
/// L_i = [1, 0, 0, 0] ⊗ col{K_j^p, j ∈ J},  Ψ_i = −h_M^{-1} diag{U_j, j ∈ J}
/// ```
///
/// `J = {j ≠ i}` in the paper's reading. In the any-scheduled reading the derivative
/// of V_e on [t_k, t_{k+1}) couples q̇_m with η_j for j ≠ i_k^*, whichever slave i_k^*
/// the protocol picked, so Σ is required for every pair (i, i_k^*) with J = {j ≠ i_k^*};
/// the pairs with i_k^* = i are exactly the paper's LMIs.
///
/// With `weights`, Q_i = c·W_i (see [`Weights::Fixed`]) instead of free variables.
pub(crate) fn try_once_discard(
    gains: &Gains,
    h_m: f64,
    reading: TodReading,
    weights: Option<&[DMatrix<f64>]>,
) -> (Layout, Vec<AffineLmi>) {
    let n = gains.dof();
    let slaves = gains.slaves();
    let layout = Layout::new(n, slaves, true, weights);
    let mut lmis = positivity(&layout, n);
    let inv = 1.0 / (slaves as f64 - 1.0);
    for i in 0..slaves {
        let mut omega = AffineLmi::new(format!("Omega_{} (eq:Omega_TOD)", i + 1), 2, n);
        layout.q.add(&mut omega, 0, 0, i, -inv);
        omega.add_variable(0, 0, layout.u[i], 1.0);
        layout.q.add(&mut omega, 0, 1, i, 1.0);
        omega.add_variable(1, 1, layout.g[i], -1.0);
        layout.q.add(&mut omega, 1, 1, i, 1.0);
        lmis.push(omega);
    }
    for i in 0..slaves {
        let scheduled: Vec<usize> = match reading {
            TodReading::Paper => vec![i],
            TodReading::AnyScheduled => (0..slaves).collect(),
        };
        for star in scheduled {
            let others: Vec<usize> = (0..slaves).filter(|&j| j != star).collect();
            let label = match reading {
                TodReading::Paper => format!("Sigma_{} (eq:LMI_TOD)", i + 1),
                TodReading::AnyScheduled => {
                    format!("Sigma_{} with i_k*={} (eq:LMI_TOD)", i + 1, star + 1)
                }
            };
            let mut sigma = AffineLmi::new(label, 4 + others.len(), n);
            fill_pi(&mut sigma, gains, i, &layout, h_m, h_m);
            sigma.add_variable(1, 1, layout.g[i], h_m);
            for (t, &j) in others.iter().enumerate() {
                sigma.add_constant(0, 4 + t, gains.proportional(j), 1.0);
                sigma.add_variable(4 + t, 4 + t, layout.u[j], -1.0 / h_m);
            }
            lmis.push(sigma);
        }
    }
    (layout, lmis)
}
