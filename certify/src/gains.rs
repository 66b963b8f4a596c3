//! The controller gains K_i^p and K_i^d of the P+d controllers `eq:taum` / `eq:taus`.
//!
//! The paper asks for `0 < K_i^p, K_i^d ∈ ℝ^{n×n}`; the LMIs only ever use them as
//! symmetric matrices, so [`Gains`] insists on symmetric positive-definite input and
//! rejects anything else before a solver sees it.

use std::fmt;

use nalgebra::{DMatrix, SymmetricEigen};

/// Which of the two gain matrices a [`GainsError`] is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GainKind {
    /// The position gain K_i^p.
    Proportional,
    /// The damping gain K_i^d.
    Damping,
    /// A TOD weight Q_i of `eq:Def_TOD` given to [`crate::ProblemBuilder::tod_weights`].
    TodWeight,
}

impl fmt::Display for GainKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            GainKind::Proportional => "K^p",
            GainKind::Damping => "K^d",
            GainKind::TodWeight => "TOD weight Q",
        })
    }
}

/// Why [`Gains::new`] or [`Gains::scalar`] refused its input.
#[derive(Debug, Clone, PartialEq)]
pub enum GainsError {
    /// No slave was given; the paper needs N ≥ 1 (N ≥ 2 for TOD).
    NoSlaves,
    /// The number of degrees of freedom n was zero.
    ZeroDof,
    /// A different number of K^p and K^d matrices was given.
    CountMismatch {
        /// Number of K^p matrices.
        proportional: usize,
        /// Number of K^d matrices.
        damping: usize,
    },
    /// [`Gains::scalar`] got a list whose length is neither 1 nor the number of slaves.
    ScalarCount {
        /// Which list.
        kind: GainKind,
        /// Its length.
        given: usize,
        /// The number of slaves N.
        slaves: usize,
    },
    /// A gain matrix is not square, or not n×n with the n of slave 1.
    Shape {
        /// Which gain.
        kind: GainKind,
        /// Slave index, 1-based as in the paper.
        slave: usize,
        /// Rows found.
        rows: usize,
        /// Columns found.
        cols: usize,
        /// The n every matrix must have.
        expected: usize,
    },
    /// A gain entry is NaN or infinite.
    NotFinite {
        /// Which gain.
        kind: GainKind,
        /// Slave index, 1-based.
        slave: usize,
    },
    /// A gain matrix is not symmetric (relative asymmetry above 1e-9).
    NotSymmetric {
        /// Which gain.
        kind: GainKind,
        /// Slave index, 1-based.
        slave: usize,
        /// max |K − Kᵀ| / max |K|.
        asymmetry: f64,
    },
    /// A gain matrix is not positive definite, as `eq:taus` requires.
    NotPositiveDefinite {
        /// Which gain.
        kind: GainKind,
        /// Slave index, 1-based.
        slave: usize,
        /// Its smallest eigenvalue.
        min_eigenvalue: f64,
    },
}

impl fmt::Display for GainsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            GainsError::NoSlaves => f.write_str("no slave given: at least one slave is required"),
            GainsError::ZeroDof => f.write_str("dof is 0: the robots need at least one joint"),
            GainsError::CountMismatch {
                proportional,
                damping,
            } => write!(
                f,
                "{proportional} K^p matrices but {damping} K^d matrices: give one pair per slave"
            ),
            GainsError::ScalarCount {
                kind,
                given,
                slaves,
            } => write!(
                f,
                "{kind}: {given} values given for {slaves} slaves: give 1 value (used for every slave) or exactly {slaves}"
            ),
            GainsError::Shape {
                kind,
                slave,
                rows,
                cols,
                expected,
            } => write!(
                f,
                "{kind} of slave {slave} is {rows}×{cols}: it must be {expected}×{expected}"
            ),
            GainsError::NotFinite { kind, slave } => {
                write!(f, "{kind} of slave {slave} has a NaN or infinite entry")
            }
            GainsError::NotSymmetric {
                kind,
                slave,
                asymmetry,
            } => write!(
                f,
                "{kind} of slave {slave} is not symmetric (relative asymmetry {asymmetry:.3e}; at most 1e-9 allowed)"
            ),
            GainsError::NotPositiveDefinite {
                kind,
                slave,
                min_eigenvalue,
            } => write!(
                f,
                "{kind} of slave {slave} is not positive definite (smallest eigenvalue {min_eigenvalue}); the controller needs {kind} > 0"
            ),
        }
    }
}

impl std::error::Error for GainsError {}

/// Per-slave gains K_i^p, K_i^d (i = 1…N), each a symmetric positive-definite n×n matrix.
///
/// The master's gain in `eq:taum` is the average of the slaves' gains, so the slaves'
/// gains are all the LMIs need.
#[derive(Debug, Clone, PartialEq)]
pub struct Gains {
    proportional: Vec<DMatrix<f64>>,
    damping: Vec<DMatrix<f64>>,
    dof: usize,
}

impl Gains {
    /// Gains from full matrices, one K^p and one K^d per slave.
    pub fn new(
        proportional: Vec<DMatrix<f64>>,
        damping: Vec<DMatrix<f64>>,
    ) -> Result<Self, GainsError> {
        if proportional.len() != damping.len() {
            return Err(GainsError::CountMismatch {
                proportional: proportional.len(),
                damping: damping.len(),
            });
        }
        let Some(first) = proportional.first() else {
            return Err(GainsError::NoSlaves);
        };
        let dof = first.nrows();
        if dof == 0 {
            return Err(GainsError::ZeroDof);
        }
        let mut gains = Gains {
            proportional,
            damping,
            dof,
        };
        for (kind, list) in [
            (GainKind::Proportional, &mut gains.proportional),
            (GainKind::Damping, &mut gains.damping),
        ] {
            for (index, matrix) in list.iter_mut().enumerate() {
                *matrix = validated(kind, index + 1, dof, matrix)?;
            }
        }
        Ok(gains)
    }

    /// Gains K_i^p = kp_i·I_n, K_i^d = kd_i·I_n. Each list has one value (used for every
    /// slave) or exactly `slaves` values.
    pub fn scalar(
        slaves: usize,
        dof: usize,
        proportional: &[f64],
        damping: &[f64],
    ) -> Result<Self, GainsError> {
        if slaves == 0 {
            return Err(GainsError::NoSlaves);
        }
        if dof == 0 {
            return Err(GainsError::ZeroDof);
        }
        let expand = |kind, values: &[f64]| -> Result<Vec<DMatrix<f64>>, GainsError> {
            match values.len() {
                1 => Ok(vec![DMatrix::identity(dof, dof) * values[0]; slaves]),
                len if len == slaves => Ok(values
                    .iter()
                    .map(|&k| DMatrix::identity(dof, dof) * k)
                    .collect()),
                given => Err(GainsError::ScalarCount {
                    kind,
                    given,
                    slaves,
                }),
            }
        };
        Gains::new(
            expand(GainKind::Proportional, proportional)?,
            expand(GainKind::Damping, damping)?,
        )
    }

    /// The number of slaves N.
    pub fn slaves(&self) -> usize {
        self.proportional.len()
    }

    /// The number of degrees of freedom n of every robot.
    pub fn dof(&self) -> usize {
        self.dof
    }

    /// K_i^p of slave `i` (0-based). Panics if `i >= slaves()`.
    pub fn proportional(&self, i: usize) -> &DMatrix<f64> {
        &self.proportional[i]
    }

    /// K_i^d of slave `i` (0-based). Panics if `i >= slaves()`.
    pub fn damping(&self, i: usize) -> &DMatrix<f64> {
        &self.damping[i]
    }

    /// The same gains with the slaves reordered: slave `k` of the result is slave
    /// `order[k]` of `self`. `None` unless `order` is a permutation of 0…N−1.
    pub fn permuted(&self, order: &[usize]) -> Option<Gains> {
        let n = self.slaves();
        let mut seen = vec![false; n];
        if order.len() != n {
            return None;
        }
        for &k in order {
            if k >= n || std::mem::replace(&mut seen[k], true) {
                return None;
            }
        }
        Some(Gains {
            proportional: order
                .iter()
                .map(|&k| self.proportional[k].clone())
                .collect(),
            damping: order.iter().map(|&k| self.damping[k].clone()).collect(),
            dof: self.dof,
        })
    }

    /// The largest eigenvalue over all gains. Every LMI of the paper is homogeneous of
    /// degree one in (gains, decision variables), so dividing the gains by this number
    /// changes no verdict and puts every problem on the same numerical scale.
    pub(crate) fn scale(&self) -> f64 {
        self.proportional
            .iter()
            .chain(&self.damping)
            .map(max_eigenvalue)
            .fold(0.0, f64::max)
    }

    /// If every gain is a multiple k·I_n of the identity, the same gains with n = 1.
    ///
    /// Why it is exact: with gains k·I_n, a scalar solution r of the LMIs gives the
    /// matrix solution r·I_n, whose LMI matrices are the scalar ones ⊗ I_n (same
    /// eigenvalues, so the same margin); conversely compressing a matrix solution's LMIs
    /// with I ⊗ e_1 gives a scalar solution with at least the same margin. So the
    /// verdict is identical, and the solver works on n-times smaller matrices.
    pub(crate) fn as_scalar(&self) -> Option<Gains> {
        let n = self.dof;
        let scalar_of = |k: &DMatrix<f64>| -> Option<f64> {
            let d = k[(0, 0)];
            let exact = (0..n).all(|r| {
                (0..n).all(|c| {
                    let expected = if r == c { d } else { 0.0 };
                    (k[(r, c)] - expected).abs() <= 1e-14 * d.abs()
                })
            });
            exact.then_some(d)
        };
        let kp = self
            .proportional
            .iter()
            .map(scalar_of)
            .collect::<Option<Vec<_>>>()?;
        let kd = self
            .damping
            .iter()
            .map(scalar_of)
            .collect::<Option<Vec<_>>>()?;
        let one = |v: Vec<f64>| {
            v.into_iter()
                .map(|k| DMatrix::from_element(1, 1, k))
                .collect()
        };
        Some(Gains {
            proportional: one(kp),
            damping: one(kd),
            dof: 1,
        })
    }

    /// These gains divided by `s`.
    pub(crate) fn scaled(&self, s: f64) -> Gains {
        Gains {
            proportional: self.proportional.iter().map(|k| k / s).collect(),
            damping: self.damping.iter().map(|k| k / s).collect(),
            dof: self.dof,
        }
    }

    /// λ* = min_i λ_min((K_i^p)^{-1/2} K_i^d (K_i^p)^{-1/2}).
    ///
    /// Why it matters: compressing `eq:LMI_RR` with I_4 ⊗ v for a unit vector v gives the
    /// scalar LMI of [`crate::closed_form`] with k_p = vᵀK^p v, k_d = vᵀK^d v, whose
    /// condition is h_M + h_S < 2 k_d / k_p. Hence h_M + h_S < 2λ* is *necessary* for
    /// Theorem 1 (and 2h_M < 2λ* for Theorem 2, whose Σ_i contains Π_i(h_M, h_M)).
    /// The bisections use it only as the upper end of their bracket, and probe it.
    pub(crate) fn damping_ratio_bound(&self) -> f64 {
        self.proportional
            .iter()
            .zip(&self.damping)
            .map(|(kp, kd)| {
                // Kp was checked positive definite, so Cholesky exists; fall back to the
                // scalar ratio of extreme eigenvalues (a valid lower estimate) otherwise.
                match kp.clone().cholesky() {
                    Some(chol) => {
                        let l = chol.l();
                        let left = l.solve_lower_triangular(kd).unwrap_or_else(|| kd.clone());
                        let both = l.solve_lower_triangular(&left.transpose()).unwrap_or(left);
                        let sym = (&both + both.transpose()) * 0.5;
                        min_eigenvalue(&sym)
                    }
                    None => min_eigenvalue(kd) / max_eigenvalue(kp),
                }
            })
            .fold(f64::INFINITY, f64::min)
    }
}

pub(crate) fn validated(
    kind: GainKind,
    slave: usize,
    dof: usize,
    matrix: &DMatrix<f64>,
) -> Result<DMatrix<f64>, GainsError> {
    if matrix.nrows() != dof || matrix.ncols() != dof {
        return Err(GainsError::Shape {
            kind,
            slave,
            rows: matrix.nrows(),
            cols: matrix.ncols(),
            expected: dof,
        });
    }
    if matrix.iter().any(|v| !v.is_finite()) {
        return Err(GainsError::NotFinite { kind, slave });
    }
    let magnitude = matrix.amax();
    let asymmetry = (matrix - matrix.transpose()).amax() / magnitude.max(f64::MIN_POSITIVE);
    if asymmetry > 1e-9 {
        return Err(GainsError::NotSymmetric {
            kind,
            slave,
            asymmetry,
        });
    }
    // Rounding-level asymmetry is removed so every later eigen-decomposition sees an
    // exactly symmetric matrix.
    let symmetric = (matrix + matrix.transpose()) * 0.5;
    let min_eigenvalue = min_eigenvalue(&symmetric);
    if min_eigenvalue.is_nan() || min_eigenvalue <= 0.0 {
        return Err(GainsError::NotPositiveDefinite {
            kind,
            slave,
            min_eigenvalue,
        });
    }
    Ok(symmetric)
}

/// k if `m` is exactly k·I (to 1e-14 relative), else `None`.
pub(crate) fn scalar_of(m: &DMatrix<f64>) -> Option<f64> {
    let n = m.nrows();
    let d = m[(0, 0)];
    let exact = (0..n).all(|r| {
        (0..n).all(|c| {
            let expected = if r == c { d } else { 0.0 };
            (m[(r, c)] - expected).abs() <= 1e-14 * d.abs()
        })
    });
    exact.then_some(d)
}

pub(crate) fn min_eigenvalue(m: &DMatrix<f64>) -> f64 {
    SymmetricEigen::new(m.clone())
        .eigenvalues
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min)
}

pub(crate) fn max_eigenvalue(m: &DMatrix<f64>) -> f64 {
    SymmetricEigen::new(m.clone())
        .eigenvalues
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max)
}
