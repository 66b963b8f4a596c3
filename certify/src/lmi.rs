//! Affine symmetric matrix functions F(x) = F_0 + Σ_k x_k F_k and their hand-over to
//! clarabel's PSD cone.
//!
//! Every constraint of the paper is written as `F(x) < 0`. We ask the solver for
//! `F(x) ⪯ −ε I`, i.e. the slack `S = −F(x) − ε I` in the PSD cone. clarabel's
//! `PSDTriangleConeT(m)` takes S as the columns of its upper triangle stacked
//! ((0,0), (0,1), (1,1), (0,2), …) with every off-diagonal entry multiplied by √2, so
//! that the Euclidean inner product of two packed vectors equals the trace inner
//! product of the matrices.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::{DMatrix, SymmetricEigen};

/// Number of scalars in the upper triangle of an n×n symmetric matrix.
pub(crate) fn triangle(n: usize) -> usize {
    n * (n + 1) / 2
}

/// Position of entry (row, col), row ≤ col, in the packed upper triangle.
fn packed_index(row: usize, col: usize) -> usize {
    debug_assert!(row <= col);
    col * (col + 1) / 2 + row
}

/// A symmetric n×n matrix decision variable occupying `triangle(n)` consecutive
/// scalars of x, packed like clarabel's cone (but without the √2: these are plain
/// entries X[r][c]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct MatrixVar {
    pub offset: usize,
    pub n: usize,
}

impl MatrixVar {
    fn scalar(&self, r: usize, c: usize) -> usize {
        self.offset + packed_index(r.min(c), r.max(c))
    }

    pub fn value(&self, x: &[f64]) -> DMatrix<f64> {
        DMatrix::from_fn(self.n, self.n, |r, c| x[self.scalar(r, c)])
    }
}

/// One term coef·x_var at entry (row, col) of the upper triangle, mirrored below.
#[derive(Debug, Clone, Copy)]
struct Term {
    var: usize,
    row: usize,
    col: usize,
    coef: f64,
}

/// F(x) = F_0 + Σ_k x_k F_k, built from n×n blocks.
#[derive(Debug, Clone)]
pub(crate) struct AffineLmi {
    pub label: String,
    block: usize,
    constant: DMatrix<f64>,
    terms: Vec<Term>,
}

impl AffineLmi {
    /// A zero `blocks·n` square matrix function.
    pub fn new(label: String, blocks: usize, n: usize) -> Self {
        AffineLmi {
            label,
            block: n,
            constant: DMatrix::zeros(blocks * n, blocks * n),
            terms: Vec::new(),
        }
    }

    pub fn size(&self) -> usize {
        self.constant.nrows()
    }

    /// Adds `coef·m` at block (bi, bj) and its transpose at (bj, bi).
    pub fn add_constant(&mut self, bi: usize, bj: usize, m: &DMatrix<f64>, coef: f64) {
        let n = self.block;
        for r in 0..n {
            for c in 0..n {
                let v = coef * m[(r, c)];
                self.constant[(bi * n + r, bj * n + c)] += v;
                if bi != bj {
                    self.constant[(bj * n + c, bi * n + r)] += v;
                }
            }
        }
    }

    /// Adds `coef·X` at block (bi, bj) (and Xᵀ = X at (bj, bi)).
    pub fn add_variable(&mut self, bi: usize, bj: usize, x: MatrixVar, coef: f64) {
        let (bi, bj) = (bi.min(bj), bi.max(bj));
        let n = self.block;
        for r in 0..n {
            for c in 0..n {
                let (row, col) = (bi * n + r, bj * n + c);
                // Within a diagonal block only the upper triangle is stored; the mirror
                // image is implied.
                if row <= col {
                    self.terms.push(Term {
                        var: x.scalar(r, c),
                        row,
                        col,
                        coef,
                    });
                }
            }
        }
    }

    /// The index sets of the diagonal blocks F(x) splits into for every x (connected
    /// components of its sparsity pattern), each sorted. F ⪯ −εI holds iff it holds on
    /// every block, so each goes to the solver as its own, smaller cone; e.g. Π_i of
    /// `eq:LMI_RR` with n = 1 splits into {q̇_m, ∫q̇_si} and {q̇_si, ∫q̇_m}.
    pub fn components(&self) -> Vec<Vec<usize>> {
        let m = self.size();
        let mut parent: Vec<usize> = (0..m).collect();
        fn root(parent: &mut [usize], mut i: usize) -> usize {
            while parent[i] != i {
                parent[i] = parent[parent[i]];
                i = parent[i];
            }
            i
        }
        let join = |parent: &mut Vec<usize>, a: usize, b: usize| {
            let (ra, rb) = (root(parent, a), root(parent, b));
            if ra != rb {
                parent[ra.max(rb)] = ra.min(rb);
            }
        };
        for r in 0..m {
            for c in r + 1..m {
                if self.constant[(r, c)] != 0.0 {
                    join(&mut parent, r, c);
                }
            }
        }
        for t in &self.terms {
            join(&mut parent, t.row, t.col);
        }
        let mut groups: Vec<Vec<usize>> = Vec::new();
        let mut slot = vec![usize::MAX; m];
        for i in 0..m {
            let r = root(&mut parent, i);
            if slot[r] == usize::MAX {
                slot[r] = groups.len();
                groups.push(Vec::new());
            }
            groups[slot[r]].push(i);
        }
        groups
    }

    /// Adds `coef·x_s·m` at block (bi, bj) (and its transpose at (bj, bi)) for the
    /// scalar variable `s` and a constant symmetric block `m`.
    pub fn add_scaled(&mut self, bi: usize, bj: usize, s: usize, m: &DMatrix<f64>, coef: f64) {
        let (bi, bj, transpose) = if bi <= bj {
            (bi, bj, false)
        } else {
            (bj, bi, true)
        };
        let n = self.block;
        for r in 0..n {
            for c in 0..n {
                let (row, col) = (bi * n + r, bj * n + c);
                let v = if transpose { m[(c, r)] } else { m[(r, c)] };
                if row <= col && v != 0.0 {
                    self.terms.push(Term {
                        var: s,
                        row,
                        col,
                        coef: coef * v,
                    });
                }
            }
        }
    }

    /// F(x) as a dense symmetric matrix.
    pub fn evaluate(&self, x: &[f64]) -> DMatrix<f64> {
        let mut f = self.constant.clone();
        for t in &self.terms {
            let v = t.coef * x[t.var];
            f[(t.row, t.col)] += v;
            if t.row != t.col {
                f[(t.col, t.row)] += v;
            }
        }
        f
    }
}

/// One scalar of the slack S = −F(x) − εI, as `b − Σ coef·x_var`.
#[derive(Debug, Clone, Default)]
struct Entry {
    b: f64,
    coefs: Vec<(usize, f64)>,
}

impl Entry {
    /// `self·w + other·v`, for the linear combinations the cones need.
    fn combine(&self, w: f64, other: &Entry, v: f64) -> Entry {
        let mut coefs: Vec<(usize, f64)> = self.coefs.iter().map(|&(k, c)| (k, w * c)).collect();
        coefs.extend(other.coefs.iter().map(|&(k, c)| (k, v * c)));
        Entry {
            b: w * self.b + v * other.b,
            coefs,
        }
    }
}

/// The rows of A x + s = b and the cones, built constraint by constraint.
#[derive(Default)]
struct Stack {
    rows: Vec<usize>,
    cols: Vec<usize>,
    vals: Vec<f64>,
    b: Vec<f64>,
    cones: Vec<SupportedConeT<f64>>,
}

impl Stack {
    fn row(&mut self, e: &Entry) {
        let r = self.b.len();
        self.b.push(e.b);
        for &(k, c) in &e.coefs {
            self.rows.push(r);
            self.cols.push(k);
            self.vals.push(c);
        }
    }

    /// Adds "S restricted to `idx` is PSD" with the cheapest exact cone:
    /// 1×1 → nonnegative, 2×2 [[a, b], [b, c]] ⪰ 0 ⇔ a + c ≥ ‖(a − c, 2b)‖ → second-order
    /// cone, larger → clarabel's PSD triangle (√2-scaled upper triangle, by columns).
    /// The 1×1 and 2×2 cones need none of the dense LAPACK calls of the PSD code, which
    /// dominate the cost of these small problems.
    fn push(&mut self, lmi: &AffineLmi, idx: &[usize], margin: f64) {
        let entry = |r: usize, c: usize| -> Entry {
            let (row, col) = (idx[r.min(c)], idx[r.max(c)]);
            let shift = if row == col { margin } else { 0.0 };
            Entry {
                b: -lmi.constant[(row, col)] - shift,
                coefs: lmi
                    .terms
                    .iter()
                    .filter(|t| t.row == row && t.col == col)
                    .map(|t| (t.var, t.coef))
                    .collect(),
            }
        };
        match idx.len() {
            1 => {
                self.row(&entry(0, 0));
                match self.cones.last_mut() {
                    Some(SupportedConeT::NonnegativeConeT(k)) => *k += 1,
                    _ => self.cones.push(SupportedConeT::NonnegativeConeT(1)),
                }
            }
            2 => {
                let (a, b, c) = (entry(0, 0), entry(0, 1), entry(1, 1));
                self.row(&a.combine(1.0, &c, 1.0));
                self.row(&a.combine(1.0, &c, -1.0));
                self.row(&b.combine(2.0, &Entry::default(), 0.0));
                self.cones.push(SupportedConeT::SecondOrderConeT(3));
            }
            m => {
                let sqrt2 = std::f64::consts::SQRT_2;
                for col in 0..m {
                    for row in 0..=col {
                        let w = if row == col { 1.0 } else { sqrt2 };
                        self.row(&entry(row, col).combine(w, &Entry::default(), 0.0));
                    }
                }
                self.cones.push(SupportedConeT::PSDTriangleConeT(m));
            }
        }
    }
}

/// What clarabel said about `F_j(x) ⪯ −ε I for all j`.
#[derive(Debug, Clone)]
pub(crate) struct SolverOutcome {
    pub status: SolverStatus,
    pub x: Vec<f64>,
    pub iterations: u32,
    pub solve_time: f64,
    /// The message when clarabel panicked (status is then NumericalError).
    pub panic: Option<String>,
}

/// Solves the pure feasibility problem (zero objective) `F_j(x) ⪯ −ε I` for every j.
///
/// A zero objective is deliberate: every feasible set here is bounded (each decision
/// variable is squeezed between εI and a multiple of the gains), so the interior-point
/// iterates stay well inside it and the returned point has slack to spare, which makes
/// the independent eigenvalue check in [`max_eigenvalue_over`] robust.
pub(crate) fn solve_feasibility(
    lmis: &[AffineLmi],
    scalars: usize,
    margin: f64,
    max_iterations: u32,
) -> Result<SolverOutcome, String> {
    let mut stack = Stack::default();
    for lmi in lmis {
        for component in lmi.components() {
            stack.push(lmi, &component, margin);
        }
    }
    let Stack {
        rows,
        cols,
        vals,
        b,
        cones,
    } = stack;
    let a = CscMatrix::new_from_triplets(b.len(), scalars, rows, cols, vals);
    let p = CscMatrix::zeros((scalars, scalars));
    let q = vec![0.0; scalars];
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(max_iterations)
        .build()
        .map_err(|e| format!("clarabel settings: {e}"))?;
    let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings)
        .map_err(|e| format!("clarabel setup: {e}"))?;
    // clarabel 0.11 `expect`s inside its PSD step-length code when LAPACK's eigensolver
    // fails on a badly conditioned iterate; that is numerical trouble, not a bug of the
    // caller, so it is turned into an error the caller reports as inconclusive.
    let solved = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| solver.solve()));
    if let Err(payload) = solved {
        let message = payload
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_else(|| "unknown panic".to_string());
        return Ok(SolverOutcome {
            status: SolverStatus::NumericalError,
            x: Vec::new(),
            iterations: 0,
            solve_time: 0.0,
            panic: Some(message),
        });
    }
    let solution = &solver.solution;
    Ok(SolverOutcome {
        status: solution.status,
        x: solution.x.clone(),
        iterations: solution.iterations,
        solve_time: solution.solve_time,
        panic: None,
    })
}

/// max_j λ_max(F_j(x)) and the label of the worst F_j: the point is a certificate iff
/// the value is negative.
pub(crate) fn max_eigenvalue_over<'a>(lmis: &'a [AffineLmi], x: &[f64]) -> (f64, &'a str) {
    lmis.iter()
        .map(|lmi| {
            let top = SymmetricEigen::new(lmi.evaluate(x))
                .eigenvalues
                .iter()
                .copied()
                .fold(f64::NEG_INFINITY, f64::max);
            (top, lmi.label.as_str())
        })
        .fold((f64::NEG_INFINITY, ""), |a, b| {
            if b.0 > a.0 || b.0.is_nan() { b } else { a }
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The off-diagonal √2 must match clarabel's convention: −[[x, 3],[3, x]] ⪯ −εI holds
    /// iff x ≥ 3 + ε. A wrong scale would move that threshold to 3√2 or 3/√2, so a cap of
    /// 2.9 (must be infeasible) and 3.1 (must be feasible) catches either mistake.
    #[test]
    fn packing_matches_clarabel_convention() {
        let x = MatrixVar { offset: 0, n: 1 };
        let mut lmi = AffineLmi::new("t".into(), 2, 1);
        lmi.add_variable(0, 0, x, -1.0);
        lmi.add_variable(1, 1, x, -1.0);
        lmi.add_constant(0, 1, &DMatrix::from_element(1, 1, 3.0), -1.0);
        for (cap, feasible) in [(2.9, false), (3.1, true)] {
            let mut upper = AffineLmi::new("cap".into(), 1, 1);
            upper.add_variable(0, 0, x, 1.0);
            upper.add_constant(0, 0, &DMatrix::from_element(1, 1, cap), -1.0);
            let out =
                solve_feasibility(&[lmi.clone(), upper.clone()], 1, 1e-6, 100).expect("setup");
            let solved = matches!(out.status, SolverStatus::Solved);
            assert_eq!(solved, feasible, "cap {cap}: {:?}", out.status);
            if solved {
                assert!(max_eigenvalue_over(&[lmi.clone(), upper], &out.x).0 < 0.0);
            }
        }
    }
}
