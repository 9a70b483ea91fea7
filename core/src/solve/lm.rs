//! Levenberg–Marquardt for sparse-in-structure least squares, with the covariance of the result.
//!
//! A problem is a set of residual blocks; each block reads a few entries of the parameter
//! vector (its `params`) and writes a few residuals. The Jacobian is taken per block, exactly
//! where the problem gives it ([`Residuals::eval_jacobian`], checked by
//! [`jacobian_discrepancy`]) and otherwise by forward differences over that block's parameters
//! only, so its cost grows with the number of observations, not with observations × parameters. Residuals are expected to be whitened
//! (divided by their noise standard deviation) by the problem, so that `JᵀJ` is the Fisher
//! information and its inverse the covariance at unit variance.

use nalgebra::{DMatrix, DMatrixView, DVector, DVectorView};

/// A least-squares problem: `min Σ_b |r_b(x)|²`.
pub trait Residuals {
    /// Length of the parameter vector.
    fn n_params(&self) -> usize;
    /// Number of residual blocks.
    fn n_blocks(&self) -> usize;
    /// Indices of the parameters block `b` depends on (free or fixed).
    fn block_params(&self, b: usize) -> &[usize];
    /// Number of residuals of block `b`.
    fn block_len(&self, b: usize) -> usize;
    /// Writes the residuals of block `b` at `x` into `out` (length `block_len(b)`).
    fn eval(&self, b: usize, x: &[f64], out: &mut [f64]);
    /// Finite-difference step for parameter `j` at value `xj`.
    fn step(&self, _j: usize, xj: f64) -> f64 {
        1e-6 * xj.abs().max(1.0)
    }
    /// Block `b`'s residuals at `x` and their exact derivatives, where the problem has them:
    /// `jac[k·m + i] = ∂r_i/∂x_p` for `p = block_params(b)[k]` and `m = block_len(b)`. Returns
    /// false (the default) to have them taken by forward differences.
    fn eval_jacobian(&self, _b: usize, _x: &[f64], _r: &mut [f64], _jac: &mut [f64]) -> bool {
        false
    }
    /// Whether every block is one residual over the same parameters (`block_params(0)`), and
    /// [`Residuals::eval_rows`] gives a run of them at once: a sphere fit's points.
    fn one_row_blocks(&self) -> bool {
        false
    }
    /// For a problem of [`Residuals::one_row_blocks`]: blocks `first..first + r.len()` at `x`,
    /// their residuals into `r` and their exact Jacobians into `rows`, one row of
    /// `block_params(0).len()` values a block (in that order). The values must be
    /// [`Residuals::eval_jacobian`]'s to the bit. Returns false (the default) where any of these
    /// blocks has no exact Jacobian: they are then taken one by one.
    fn eval_rows(&self, _first: usize, _x: &[f64], _r: &mut [f64], _rows: &mut [f64]) -> bool {
        false
    }
}

/// Options of the solver.
#[derive(Debug, Clone, Copy)]
pub struct Options {
    pub max_iterations: usize,
    /// Stop when the cost falls by less than this fraction in an accepted step. With whitened
    /// residuals (cost ≈ n), 1e-10 is a step of about 1e-5·√n standard deviations: far below
    /// anything reported, and above the round-off of summing the cost (≈ 1e-13 relative), where
    /// further steps only wander (measured on a `paper` session: `joint_refine`'s three rounds
    /// took 27 iterations at 1e-14 and 15 at 1e-10, the same calibration to 3e-5 of its
    /// standard deviations; 8 since their weights start from the start's residuals).
    pub cost_tol: f64,
    /// Stop when every step is below this fraction of its parameter's magnitude (or of 1).
    pub step_tol: f64,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            cost_tol: 1e-10,
            step_tol: 1e-13,
        }
    }
}

impl Options {
    /// For one round of a loop of solves (re-weighting, re-predicting a bias): a round before
    /// the last only feeds the next round, which a step of 1e-3 sd more or less does not
    /// change, so it stops at a cost tolerance of 1e-6; the last at the default.
    pub fn for_round(last: bool) -> Self {
        let default = Self::default();
        Self {
            cost_tol: if last { default.cost_tol } else { 1e-6 },
            ..default
        }
    }
}

/// The result of a solve.
#[derive(Debug, Clone)]
pub struct Solution {
    pub x: Vec<f64>,
    /// Σ r² at `x`.
    pub cost: f64,
    pub n_residuals: usize,
    /// Number of free parameters.
    pub n_free: usize,
    pub iterations: usize,
    /// `JᵀJ` over the free parameters at `x` (in the order of `free`).
    pub information: DMatrix<f64>,
    /// Indices of the free parameters.
    pub free: Vec<usize>,
}

impl Solution {
    /// σ̂² = cost / (n − p): the a-posteriori variance factor of whitened residuals.
    pub fn variance_factor(&self) -> f64 {
        let dof = self.n_residuals.saturating_sub(self.n_free);
        if dof == 0 {
            f64::NAN
        } else {
            self.cost / dof as f64
        }
    }

    /// Covariance of the free parameters at unit variance, `(JᵀJ)⁻¹`, expanded to the full
    /// parameter vector (fixed parameters have zero rows and columns). `None` if singular.
    pub fn covariance_unit(&self, n_params: usize) -> Option<DMatrix<f64>> {
        let inv = self.information.clone().cholesky()?.inverse();
        let mut full = DMatrix::zeros(n_params, n_params);
        for (a, &i) in self.free.iter().enumerate() {
            for (b, &j) in self.free.iter().enumerate() {
                full[(i, j)] = inv[(a, b)];
            }
        }
        Some(full)
    }
}

/// Why a solve failed.
#[derive(Debug, Clone, PartialEq)]
pub enum Failure {
    /// A residual was NaN or infinite at the start.
    NotFinite,
    /// The normal equations are singular even with damping: some parameter is not determined.
    Singular,
    /// A block lists a parameter twice. Its meaning is ambiguous (forward differences give each
    /// copy the whole derivative, an exact Jacobian may split it between them), and `JᵀJ`'s sums
    /// take a block's parameters as distinct: the problem is refused, not solved wrongly.
    RepeatedParameter { block: usize, param: usize },
}

/// Total cost at x.
pub fn cost(problem: &impl Residuals, x: &[f64]) -> f64 {
    let mut buf = Vec::new();
    let mut c = 0.0;
    for b in 0..problem.n_blocks() {
        buf.resize(problem.block_len(b), 0.0);
        problem.eval(b, x, &mut buf);
        c += buf.iter().map(|r| r * r).sum::<f64>();
    }
    c
}

/// The bits of a [`linearise`] result (`JᵀJ`, `Jᵀr`, then the cost), for checks that two ways
/// of forming a linearisation agree to the bit.
pub(crate) fn linearisation_bits((jtj, jtr, cost): (DMatrix<f64>, DVector<f64>, f64)) -> Vec<u64> {
    jtj.iter()
        .chain(jtr.iter())
        .chain([&cost])
        .map(|v| v.to_bits())
        .collect()
}

/// Gradient-side quantities at x: `JᵀJ`, `Jᵀr`, cost. `slot[j]` maps a parameter to its free
/// position or `usize::MAX` if fixed.
///
/// Without an exact Jacobian, a block's is a forward difference over its free parameters (`p + 1`
/// evaluations of the block, where central differences took `2p + 1`). Its truncation error,
/// relative ~1e-6 at the problems' steps, moves neither the solution (which solves `Jᵀr = 0`
/// with residuals at the noise: a shift of ~1e-6 of a standard deviation; on exact data `r = 0`
/// and the solution is exact) nor the covariance beyond its sixth digit.
pub(crate) fn linearise(
    problem: &impl Residuals,
    x: &[f64],
    slot: &[usize],
    nf: usize,
) -> (DMatrix<f64>, DVector<f64>, f64) {
    let mut sums = Sums {
        nf,
        upper: vec![0.0; nf * nf],
        jtr: DVector::zeros(nf),
    };
    let mut batch = Batch::default();
    let mut total = 0.0;
    let mut xw = x.to_vec();
    let mut r0 = Vec::new();
    let mut rp = Vec::new();
    // The block's Jacobian, column after column (`m` residuals each), and their free slots.
    let mut jac: Vec<f64> = Vec::new();
    let mut cols: Vec<usize> = Vec::new();
    let mut exact: Vec<f64> = Vec::new();
    // The previous block's parameters: most blocks read the same ones as the block before
    // (a view's circles, a session's stripe samples), whose free slots are then known, and
    // whose exact Jacobian is then the batch's row as it stands when every one is free. Most
    // problems lend every such block the same list, which is then known to be the same
    // without reading it.
    let mut last_params: &[usize] = &[];
    let mut all_free = false;
    // One block, its Jacobian exact or by forward differences, pushed onto the batch.
    let mut block = |b: usize, batch: &mut Batch, sums: &mut Sums, total: &mut f64| {
        let m = problem.block_len(b);
        r0.resize(m, 0.0);
        rp.resize(m, 0.0);
        let params = problem.block_params(b);
        let same_params = std::ptr::eq(params, last_params) || params == last_params;
        if !same_params {
            last_params = params;
            cols.clear();
            cols.extend(params.iter().map(|&j| slot[j]).filter(|&s| s != usize::MAX));
            all_free = cols.len() == params.len();
        }
        exact.resize(m * params.len(), 0.0);
        let jacobian = if problem.eval_jacobian(b, x, &mut r0, &mut exact) {
            if all_free {
                &exact
            } else {
                jac.clear();
                for (k, &j) in params.iter().enumerate() {
                    if slot[j] != usize::MAX {
                        jac.extend_from_slice(&exact[k * m..(k + 1) * m]);
                    }
                }
                &jac
            }
        } else {
            problem.eval(b, x, &mut r0);
            jac.clear();
            for &j in params {
                if slot[j] == usize::MAX {
                    continue;
                }
                let h = problem.step(j, x[j]);
                xw[j] = x[j] + h;
                problem.eval(b, &xw, &mut rp);
                xw[j] = x[j];
                jac.extend(rp.iter().zip(&r0).map(|(p, q)| (p - q) / h));
            }
            &jac
        };
        *total += r0.iter().map(|r| r * r).sum::<f64>();
        batch.push(sums, m, jacobian, &cols, same_params, &r0);
    };
    let n = problem.n_blocks();
    // A problem of one-residual blocks over the same free parameters fills each stack of
    // `BATCH_ROWS` blocks in one call, where a block at a time cost several times the
    // residual's own arithmetic. The stacks are the ones the blocks one by one would make, and
    // the cost is summed in the same order: the sums are the same to the bit.
    let uniform_cols: Option<Vec<usize>> = (problem.one_row_blocks() && n > 0)
        .then(|| {
            problem
                .block_params(0)
                .iter()
                .map(|&j| slot[j])
                .collect::<Vec<_>>()
        })
        .filter(|c| c.iter().all(|&s| s != usize::MAX));
    match uniform_cols {
        Some(ucols) => {
            let k = ucols.len();
            batch.restart(&mut sums, &ucols);
            for first in (0..n).step_by(BATCH_ROWS) {
                let len = BATCH_ROWS.min(n - first);
                // The stack's room stays from one stack to the next (zeroed once, not for
                // every stack).
                batch.rows.resize(len * k, 0.0);
                batch.res.resize(len, 0.0);
                if problem.eval_rows(first, x, &mut batch.res, &mut batch.rows) {
                    for r in &batch.res {
                        total += r * r;
                    }
                    batch.add_stack(&mut sums);
                } else {
                    batch.rows.clear();
                    batch.res.clear();
                    for b in first..first + len {
                        block(b, &mut batch, &mut sums, &mut total);
                    }
                    batch.flush(&mut sums);
                }
            }
            batch.rows.clear();
            batch.res.clear();
        }
        None => {
            for b in 0..n {
                block(b, &mut batch, &mut sums, &mut total);
            }
        }
    }
    batch.flush(&mut sums);
    let upper = &sums.upper;
    let jtj = DMatrix::from_fn(nf, nf, |i, j| upper[i.min(j) * nf + i.max(j)]);
    (jtj, sums.jtr, total)
}

/// The most residuals stacked into one [`Batch`] product: 256 rows of a 30-parameter Jacobian
/// are 60 kB, which stays in the L2 cache with the product's packed copies.
const BATCH_ROWS: usize = 256;

/// Consecutive blocks that read the same free parameters (every circle of a view, every stripe
/// sample of a session), stacked, and added to `JᵀJ` and `Jᵀr` as one matrix product. Adding
/// them one block at a time costs `k²/2` scalar multiply–adds per residual for `k` parameters,
/// in an order no compiler vectorises; the product (nalgebra's `gemm`, which hands products
/// larger than 5 × 5 to matrixmultiply's packed kernels) does the same arithmetic several times
/// faster. Sums are formed in another order than block by block: the results agree to rounding
/// (~1e-16 relative).
#[derive(Default)]
struct Batch {
    /// The blocks' free slots, in their Jacobians' column order.
    cols: Vec<usize>,
    /// The stacked Jacobian, row-major (one row of `cols.len()` values per residual); read as
    /// column-major it is `Jᵀ`.
    rows: Vec<f64>,
    res: Vec<f64>,
    /// `JᵀJ` of the stack, `k × k`.
    prod: DMatrix<f64>,
}

impl Batch {
    /// Adds one block: `m` residuals `r`, its Jacobian `jac` column after column (`m` values
    /// each) over the free slots `cols`.
    /// `same_cols` says that `cols` are the previous block's (which the batch holds, then).
    ///
    /// Inlined into the linearisation's loop, where blocks of one residual (a sphere fit's
    /// points, the stripe samples) are most of the blocks; their values are pushed one by one
    /// into room the batch keeps for a whole stack (a slice copy of four values was a call to
    /// `memcpy`).
    #[inline]
    fn push(
        &mut self,
        sums: &mut Sums,
        m: usize,
        jac: &[f64],
        cols: &[usize],
        same_cols: bool,
        r: &[f64],
    ) {
        let other = !same_cols && cols != self.cols.as_slice();
        if other || self.res.len() + m > BATCH_ROWS {
            self.restart(sums, cols);
        }
        if m == 1 {
            for &value in jac {
                self.rows.push(value);
            }
            self.res.extend(r.first());
        } else {
            let k = cols.len();
            let at = self.rows.len();
            self.rows.resize(at + m * k, 0.0);
            for (a, column) in jac.chunks_exact(m).enumerate() {
                for (i, &value) in column.iter().enumerate() {
                    self.rows[at + i * k + a] = value;
                }
            }
            self.res.extend_from_slice(r);
        }
    }

    /// Flushes the stack and starts the next over the free slots `cols`, with room for a
    /// whole stack of them.
    #[inline(never)]
    fn restart(&mut self, sums: &mut Sums, cols: &[usize]) {
        self.flush(sums);
        self.cols.clear();
        self.cols.extend_from_slice(cols);
        self.rows.reserve(BATCH_ROWS * cols.len());
        self.res.reserve(BATCH_ROWS);
    }

    /// Adds the stack to `sums` ([`Sums::add`]) and empties it.
    fn flush(&mut self, sums: &mut Sums) {
        self.add_stack(sums);
        self.rows.clear();
        self.res.clear();
    }

    /// Adds the stack to `sums` ([`Sums::add`]), leaving it as it is.
    fn add_stack(&mut self, sums: &mut Sums) {
        let (k, n) = (self.cols.len(), self.res.len());
        if k > 0 && n > 0 {
            match k {
                1 => self.add_small::<1>(sums),
                2 => self.add_small::<2>(sums),
                3 => self.add_small::<3>(sums),
                4 => self.add_small::<4>(sums),
                5 => self.add_small::<5>(sums),
                _ => self.add_product(sums),
            }
        }
    }

    /// The stack's `JᵀJ` by nalgebra's `gemm` (matrixmultiply's kernels above 5 × 5).
    fn add_product(&mut self, sums: &mut Sums) {
        let (k, n) = (self.cols.len(), self.res.len());
        let jt = DMatrixView::from_slice(&self.rows, k, n);
        let j = DMatrixView::from_slice_with_strides(&self.rows, n, k, k, 1);
        if self.prod.shape() != (k, k) {
            self.prod = DMatrix::zeros(k, k);
        }
        self.prod.gemm(1.0, &jt, &j, 0.0);
        let g = jt * DVectorView::from_slice(&self.res, n);
        let prod = &self.prod;
        sums.add(&self.cols, |a, c| prod[(a, c)], g.as_slice());
    }

    /// The stack's `JᵀJ` (upper triangle) and `Jᵀr` over `K ≤ 5` columns, summed row by row.
    /// nalgebra's `gemm` of a product this small runs its own loop, one call per column of the
    /// product and row of the stack (`axcpy` over `K` values): most of the sphere fit's
    /// linearisation, one residual and four parameters a block. Its sums are formed in the same
    /// order, residual by residual, from the same products, so the result is the same to the
    /// bit (unit-tested against it).
    fn add_small<const K: usize>(&self, sums: &mut Sums) {
        let mut prod = [[0.0f64; K]; K];
        let mut g = [0.0f64; K];
        for (row, &r) in self.rows.chunks_exact(K).zip(&self.res) {
            for a in 0..K {
                g[a] += row[a] * r;
                for c in a..K {
                    prod[a][c] += row[a] * row[c];
                }
            }
        }
        sums.add(&self.cols, |a, c| prod[a][c], &g);
    }
}

/// `JᵀJ` (its upper triangle, row-major) and `Jᵀr` over `nf` free parameters.
struct Sums {
    nf: usize,
    upper: Vec<f64>,
    jtr: DVector<f64>,
}

impl Sums {
    /// Adds a batch's `JᵀJ` (`prod(a, c)` for columns a ≤ c) and `Jᵀr` (`g`) over its free
    /// slots `cols`. Only the upper triangle of `JᵀJ` is kept (`upper[i·nf + j]` for i ≤ j); a
    /// slot repeated within `cols` meets itself there once.
    fn add(&mut self, cols: &[usize], prod: impl Fn(usize, usize) -> f64, g: &[f64]) {
        let nf = self.nf;
        for (a, &ia) in cols.iter().enumerate() {
            self.jtr[ia] += g[a];
            for (c, &ic) in cols.iter().enumerate().skip(a) {
                self.upper[ia.min(ic) * nf + ia.max(ic)] += prod(a, c);
            }
        }
    }
}

/// How far a problem's exact Jacobian ([`Residuals::eval_jacobian`]) is from central
/// differences at `x`: per parameter, the largest difference over all blocks relative to the
/// largest entry of its column; the worst parameter's. A check of hand- or dual-number
/// derivatives, in the manner of Ceres' gradient checker. 0 when the problem has none.
pub fn jacobian_discrepancy(problem: &impl Residuals, x: &[f64]) -> f64 {
    let n = problem.n_params();
    let (mut diff, mut size) = (vec![0.0f64; n], vec![0.0f64; n]);
    let mut xw = x.to_vec();
    for b in 0..problem.n_blocks() {
        let m = problem.block_len(b);
        let params = problem.block_params(b);
        let (mut r, mut rp, mut rm) = (vec![0.0; m], vec![0.0; m], vec![0.0; m]);
        let mut jac = vec![0.0; m * params.len()];
        if !problem.eval_jacobian(b, x, &mut r, &mut jac) {
            continue;
        }
        for (k, &j) in params.iter().enumerate() {
            let h = problem.step(j, x[j]);
            xw[j] = x[j] + h;
            problem.eval(b, &xw, &mut rp);
            xw[j] = x[j] - h;
            problem.eval(b, &xw, &mut rm);
            xw[j] = x[j];
            for i in 0..m {
                let fd = (rp[i] - rm[i]) / (2.0 * h);
                diff[j] = diff[j].max((jac[k * m + i] - fd).abs());
                size[j] = size[j].max(fd.abs());
            }
        }
    }
    diff.iter()
        .zip(&size)
        .map(|(d, s)| if *s > 0.0 { d / s } else { *d })
        .fold(0.0, f64::max)
}

/// The covariance at unit variance, `(JᵀJ)⁻¹`, at `x` without a step (full size, zero rows and
/// columns for fixed parameters).
pub fn covariance_at(
    problem: &impl Residuals,
    x: &[f64],
    fixed: &[bool],
) -> Result<DMatrix<f64>, Failure> {
    let s = solve(
        problem,
        x,
        fixed,
        &Options {
            max_iterations: 0,
            ..Default::default()
        },
    )?;
    s.covariance_unit(problem.n_params())
        .ok_or(Failure::Singular)
}

/// The first block that lists a parameter twice, with that parameter. A block whose list is
/// its predecessor's is not read again.
fn repeated_parameter(problem: &impl Residuals) -> Option<(usize, usize)> {
    let mut previous: &[usize] = &[];
    for b in 0..problem.n_blocks() {
        let params = problem.block_params(b);
        if params != previous {
            let twice = (1..params.len()).find_map(|i| {
                let p = params[i];
                params[..i].contains(&p).then_some(p)
            });
            if let Some(param) = twice {
                return Some((b, param));
            }
        }
        previous = params;
    }
    None
}

/// Each parameter's position among the free ones (`usize::MAX` if fixed), and the free ones.
pub(crate) fn slots(n: usize, fixed: &[bool]) -> (Vec<usize>, Vec<usize>) {
    let mut slot = vec![usize::MAX; n];
    let mut free = Vec::new();
    for j in 0..n {
        if !fixed.get(j).copied().unwrap_or(false) {
            slot[j] = free.len();
            free.push(j);
        }
    }
    (slot, free)
}

/// `JᵀJ` over the free parameters at `x` (no step taken), with the free parameters' indices:
/// what an identifiability analysis reads. For a problem [`solve`] accepts (no block lists a
/// parameter twice).
pub fn information(
    problem: &impl Residuals,
    x: &[f64],
    fixed: &[bool],
) -> (DMatrix<f64>, Vec<usize>) {
    let (slot, free) = slots(problem.n_params(), fixed);
    let (jtj, _, _) = linearise(problem, x, &slot, free.len());
    (jtj, free)
}

/// True when `JᵀJ`, scaled to unit diagonal, has a condition number above 1e12: some
/// combination of parameters is not determined by the data.
pub fn is_singular(jtj: &DMatrix<f64>) -> bool {
    let n = jtj.nrows();
    if n == 0 {
        return false;
    }
    let d: Vec<f64> = (0..n).map(|k| jtj[(k, k)]).collect();
    if d.iter().any(|&v| !(v > 0.0) || !v.is_finite()) {
        return true;
    }
    let scaled = DMatrix::from_fn(n, n, |i, j| jtj[(i, j)] / (d[i] * d[j]).sqrt());
    let eig = scaled.symmetric_eigenvalues();
    let max = eig.max();
    let min = eig.min();
    !(min > 1e-12 * max)
}

/// Minimises the problem from `x0`; parameters with `fixed[j]` stay at their start value.
pub fn solve(
    problem: &impl Residuals,
    x0: &[f64],
    fixed: &[bool],
    opts: &Options,
) -> Result<Solution, Failure> {
    if let Some((block, param)) = repeated_parameter(problem) {
        return Err(Failure::RepeatedParameter { block, param });
    }
    let (slot, free) = slots(problem.n_params(), fixed);
    let nf = free.len();
    let n_residuals: usize = (0..problem.n_blocks()).map(|b| problem.block_len(b)).sum();
    let mut x = x0.to_vec();
    let (mut jtj, mut jtr, mut c) = linearise(problem, &x, &slot, nf);
    if !c.is_finite() {
        return Err(Failure::NotFinite);
    }
    let mut lambda = 1e-4;
    let mut iterations = 0;
    while iterations < opts.max_iterations {
        iterations += 1;
        if c == 0.0 {
            break;
        }
        let mut accepted = false;
        let mut converged = false;
        for _ in 0..30 {
            let mut a = jtj.clone();
            for k in 0..nf {
                let d = jtj[(k, k)].max(1e-12 * (1.0 + jtj[(k, k)]));
                a[(k, k)] += lambda * d.max(1e-30);
            }
            let Some(chol) = a.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let delta = chol.solve(&(-&jtr));
            let mut trial = x.clone();
            for (k, &j) in free.iter().enumerate() {
                trial[j] += delta[k];
            }
            let ct = cost(problem, &trial);
            if ct.is_finite() && ct <= c {
                let small = free
                    .iter()
                    .enumerate()
                    .all(|(k, &j)| delta[k].abs() <= opts.step_tol * x[j].abs().max(1.0));
                let rel = (c - ct) / c.max(1e-300);
                x = trial;
                (jtj, jtr, c) = linearise(problem, &x, &slot, nf);
                lambda = (lambda / 10.0).max(1e-12);
                accepted = true;
                converged = small || rel < opts.cost_tol;
                break;
            }
            lambda *= 10.0;
        }
        if !accepted || converged {
            break;
        }
    }
    if is_singular(&jtj) {
        return Err(Failure::Singular);
    }
    Ok(Solution {
        x,
        cost: c,
        n_residuals,
        n_free: nf,
        iterations,
        information: jtj,
        free,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Fit y = a·exp(b·t) to exact samples.
    struct Exp {
        t: Vec<f64>,
        y: Vec<f64>,
        params: [usize; 2],
    }

    impl Residuals for Exp {
        fn n_params(&self) -> usize {
            2
        }
        fn n_blocks(&self) -> usize {
            self.t.len()
        }
        fn block_params(&self, _b: usize) -> &[usize] {
            &self.params
        }
        fn block_len(&self, _b: usize) -> usize {
            1
        }
        fn eval(&self, b: usize, x: &[f64], out: &mut [f64]) {
            out[0] = x[0] * (x[1] * self.t[b]).exp() - self.y[b];
        }
    }

    #[test]
    fn exact_exponential_fit() {
        let t: Vec<f64> = (0..20).map(|k| k as f64 * 0.1).collect();
        let y = t.iter().map(|t| 2.5 * (-1.3 * t).exp()).collect();
        let p = Exp {
            t,
            y,
            params: [0, 1],
        };
        let s = solve(&p, &[1.0, 0.0], &[false, false], &Options::default()).expect("solves");
        // Exact data: the optimum is the truth to double precision.
        assert!(
            (s.x[0] - 2.5).abs() < 1e-10 && (s.x[1] + 1.3).abs() < 1e-10,
            "{:?}",
            s.x
        );
        let fixed = solve(&p, &[2.5, 0.0], &[true, false], &Options::default()).expect("solves");
        assert_eq!(fixed.x[0], 2.5);
        assert!((fixed.x[1] + 1.3).abs() < 1e-10);
    }

    /// The same fit with its exact Jacobian: the same optimum, and the information of the
    /// forward differences agrees with the exact one to their truncation error.
    #[test]
    fn exact_jacobian_agrees_with_forward_differences() {
        struct Exact(Exp);
        impl Residuals for Exact {
            fn n_params(&self) -> usize {
                2
            }
            fn n_blocks(&self) -> usize {
                self.0.n_blocks()
            }
            fn block_params(&self, b: usize) -> &[usize] {
                self.0.block_params(b)
            }
            fn block_len(&self, _b: usize) -> usize {
                1
            }
            fn eval(&self, b: usize, x: &[f64], out: &mut [f64]) {
                self.0.eval(b, x, out);
            }
            fn eval_jacobian(&self, b: usize, x: &[f64], r: &mut [f64], jac: &mut [f64]) -> bool {
                let e = (x[1] * self.0.t[b]).exp();
                r[0] = x[0] * e - self.0.y[b];
                jac[0] = e;
                jac[1] = x[0] * self.0.t[b] * e;
                true
            }
        }
        let t: Vec<f64> = (0..20).map(|k| k as f64 * 0.1).collect();
        // Noisy samples (a deterministic ±0.01 pattern): a non-zero residual at the optimum.
        let y: Vec<f64> = t
            .iter()
            .enumerate()
            .map(|(k, t)| 2.5 * (-1.3 * t).exp() + if k % 2 == 0 { 0.01 } else { -0.01 })
            .collect();
        let fd = Exp {
            t: t.clone(),
            y: y.clone(),
            params: [0, 1],
        };
        let exact = Exact(Exp {
            t,
            y,
            params: [0, 1],
        });
        let o = Options::default();
        let a = solve(&fd, &[1.0, 0.0], &[false, false], &o).expect("solves");
        let b = solve(&exact, &[1.0, 0.0], &[false, false], &o).expect("solves");
        // Forward differences' relative error ~1e-6 in J shifts the optimum by ~1e-6 of the
        // residual-driven part of the solution: far below 1e-7 here.
        for k in 0..2 {
            assert!((a.x[k] - b.x[k]).abs() < 1e-7, "{:?} {:?}", a.x, b.x);
        }
        for (p, q) in a.information.iter().zip(b.information.iter()) {
            assert!((p - q).abs() <= 1e-5 * q.abs().max(1.0), "{p} {q}");
        }
    }

    #[test]
    fn undetermined_parameter_is_singular() {
        // y = (a + b)·t: only a + b is determined.
        struct Sum;
        impl Residuals for Sum {
            fn n_params(&self) -> usize {
                2
            }
            fn n_blocks(&self) -> usize {
                5
            }
            fn block_params(&self, _b: usize) -> &[usize] {
                &[0, 1]
            }
            fn block_len(&self, _b: usize) -> usize {
                1
            }
            fn eval(&self, b: usize, x: &[f64], out: &mut [f64]) {
                out[0] = (x[0] + x[1]) * b as f64 - 3.0 * b as f64;
            }
        }
        let r = solve(&Sum, &[0.0, 0.0], &[false, false], &Options::default());
        assert_eq!(r.err(), Some(Failure::Singular));
    }

    #[test]
    fn a_block_listing_a_parameter_twice_is_refused() {
        // y = a·t, but the third block lists a twice: refused with the block and the parameter.
        struct Twice;
        impl Residuals for Twice {
            fn n_params(&self) -> usize {
                2
            }
            fn n_blocks(&self) -> usize {
                4
            }
            fn block_params(&self, b: usize) -> &[usize] {
                if b == 2 { &[1, 0, 1] } else { &[0, 1] }
            }
            fn block_len(&self, _b: usize) -> usize {
                1
            }
            fn eval(&self, b: usize, x: &[f64], out: &mut [f64]) {
                out[0] = x[0] * b as f64 + x[1] - 2.0 * b as f64;
            }
        }
        let r = solve(&Twice, &[0.0, 0.0], &[false, false], &Options::default());
        assert_eq!(
            r.err(),
            Some(Failure::RepeatedParameter { block: 2, param: 1 })
        );
    }

    #[test]
    fn batched_sums_agree_with_block_by_block_sums() {
        // Blocks of 1, 2 and 3 residuals over column sets that change, repeat a slot, come out
        // of order, are narrower and wider than nalgebra's matrixmultiply threshold (5), and
        // overflow a batch (BATCH_ROWS): JᵀJ and Jᵀr must equal the sums formed block by
        // block, to rounding (1e-12 relative: a few hundred products of O(1) values).
        let nf = 9;
        let col_sets: [&[usize]; 4] = [
            &[3, 0, 4, 3, 1],
            &[0, 1, 2, 3, 4, 5, 6, 7, 8],
            &[8, 2],
            &[5, 6, 7, 0, 1, 2, 3],
        ];
        let mut state = 99u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        let mut sums = Sums {
            nf,
            upper: vec![0.0; nf * nf],
            jtr: DVector::zeros(nf),
        };
        let mut batch = Batch::default();
        let (mut upper, mut jtr) = (vec![0.0; nf * nf], vec![0.0; nf]);
        let runs = [(0, 40), (1, 300), (2, 3), (3, 200), (1, 1), (0, 7)];
        for (b, &(set, count)) in runs.iter().enumerate() {
            let cols = col_sets[set];
            for i in 0..count {
                let m = 1 + b % 3;
                // As linearise says it: the run's first block has other columns.
                let jac: Vec<f64> = (0..m * cols.len()).map(|_| next()).collect();
                let r: Vec<f64> = (0..m).map(|_| next()).collect();
                batch.push(&mut sums, m, &jac, cols, i > 0, &r);
                for (a, &ia) in cols.iter().enumerate() {
                    let ja = &jac[a * m..(a + 1) * m];
                    jtr[ia] += ja.iter().zip(&r).map(|(p, q)| p * q).sum::<f64>();
                    for (c, &ic) in cols.iter().enumerate().skip(a) {
                        let jc = &jac[c * m..(c + 1) * m];
                        let s: f64 = ja.iter().zip(jc).map(|(p, q)| p * q).sum();
                        upper[ia.min(ic) * nf + ia.max(ic)] += s;
                    }
                }
            }
        }
        batch.flush(&mut sums);
        let scale = upper.iter().chain(&jtr).fold(0.0f64, |m, v| m.max(v.abs()));
        for (i, (a, b)) in sums.upper.iter().zip(&upper).enumerate() {
            assert!((a - b).abs() <= 1e-12 * scale, "JᵀJ entry {i}: {a} vs {b}");
        }
        for (i, (a, b)) in sums.jtr.iter().zip(&jtr).enumerate() {
            assert!((a - b).abs() <= 1e-12 * scale, "Jᵀr entry {i}: {a} vs {b}");
        }
        assert!(sums.upper.iter().any(|v| *v != 0.0));
    }

    #[test]
    fn small_batches_equal_the_product_to_the_bit() {
        // For 1 to 5 columns the row-by-row sums must be nalgebra's gemm to the bit, not to
        // rounding: the solvers' results (the calibrations' JSON) are compared byte for byte
        // across such changes. Values of mixed sign over twelve decades, so that any other
        // summation order would round differently somewhere.
        let mut state = 7u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = (state >> 11) as f64 / (1u64 << 53) as f64;
            (u * 2.0 - 1.0) * 10f64.powi((state % 13) as i32 - 6)
        };
        for k in 1..=5 {
            for n in [1, 2, 7, 255, 256] {
                let cols: Vec<usize> = (0..k).map(|a| (3 * a + 1) % 7).collect();
                let mut batch = Batch {
                    cols: cols.clone(),
                    rows: (0..n * k).map(|_| next()).collect(),
                    res: (0..n).map(|_| next()).collect(),
                    prod: DMatrix::zeros(0, 0),
                };
                let fresh = || Sums {
                    nf: 7,
                    upper: vec![0.0; 49],
                    jtr: DVector::zeros(7),
                };
                let (mut by_rows, mut by_product) = (fresh(), fresh());
                match k {
                    1 => batch.add_small::<1>(&mut by_rows),
                    2 => batch.add_small::<2>(&mut by_rows),
                    3 => batch.add_small::<3>(&mut by_rows),
                    4 => batch.add_small::<4>(&mut by_rows),
                    _ => batch.add_small::<5>(&mut by_rows),
                }
                batch.add_product(&mut by_product);
                let bits = |s: &Sums| -> Vec<u64> {
                    s.upper
                        .iter()
                        .chain(s.jtr.iter())
                        .map(|v| v.to_bits())
                        .collect()
                };
                assert_eq!(bits(&by_rows), bits(&by_product), "{k} columns, {n} rows");
                assert!(by_rows.upper.iter().any(|v| *v != 0.0));
            }
        }
    }

    #[test]
    fn rows_at_once_equal_blocks_one_by_one_to_the_bit() {
        // y = a·exp(b·t) + c over 700 samples (two whole stacks and part of a third), once
        // through `eval_rows` and once block by block: JᵀJ, Jᵀr and the cost must agree to
        // the bit. The sample `refuse` has no exact Jacobian: its stack falls back to blocks
        // one by one (forward differences for it). With a parameter fixed, rows are not used.
        struct Rows {
            t: Vec<f64>,
            y: Vec<f64>,
            rows: bool,
            refuse: usize,
        }
        impl Rows {
            fn at(&self, b: usize, x: &[f64]) -> (f64, [f64; 3]) {
                let e = (x[1] * self.t[b]).exp();
                let r = x[0] * e + x[2] - self.y[b];
                (r, [e, x[0] * self.t[b] * e, 1.0])
            }
        }
        impl Residuals for Rows {
            fn n_params(&self) -> usize {
                3
            }
            fn n_blocks(&self) -> usize {
                self.t.len()
            }
            fn block_params(&self, _b: usize) -> &[usize] {
                &[0, 1, 2]
            }
            fn block_len(&self, _b: usize) -> usize {
                1
            }
            fn eval(&self, b: usize, x: &[f64], out: &mut [f64]) {
                out[0] = self.at(b, x).0;
            }
            fn eval_jacobian(&self, b: usize, x: &[f64], r: &mut [f64], jac: &mut [f64]) -> bool {
                let (value, row) = self.at(b, x);
                r[0] = value;
                jac[..3].copy_from_slice(&row);
                b != self.refuse
            }
            fn one_row_blocks(&self) -> bool {
                self.rows
            }
            fn eval_rows(&self, first: usize, x: &[f64], r: &mut [f64], rows: &mut [f64]) -> bool {
                for (k, (r, out)) in r.iter_mut().zip(rows.chunks_exact_mut(3)).enumerate() {
                    let (value, row) = self.at(first + k, x);
                    *r = value;
                    out.copy_from_slice(&row);
                }
                !(first..first + r.len()).contains(&self.refuse)
            }
        }
        let t: Vec<f64> = (0..700).map(|k| k as f64 * 0.003).collect();
        let y = t
            .iter()
            .enumerate()
            .map(|(k, t)| 2.5 * (-1.3 * t).exp() + 0.2 + 1e-3 * ((k * 7 % 13) as f64 - 6.0))
            .collect();
        let mut p = Rows {
            t,
            y,
            rows: true,
            refuse: 300,
        };
        let x = [2.0, -1.0, 0.1];
        let bits = linearisation_bits;
        for fixed in [[false; 3], [false, true, false]] {
            let (slot, free) = slots(3, &fixed);
            p.rows = true;
            let rows = bits(linearise(&p, &x, &slot, free.len()));
            p.rows = false;
            let blocks = bits(linearise(&p, &x, &slot, free.len()));
            assert_eq!(rows, blocks, "fixed {fixed:?}");
        }
        // And the fallback is taken: without the refusal the stack of sample 300 differs
        // (forward differences against the exact row), so the comparison above saw it.
        p.rows = true;
        let (slot, free) = slots(3, &[false; 3]);
        let refused = bits(linearise(&p, &x, &slot, free.len()));
        p.refuse = usize::MAX;
        assert_ne!(bits(linearise(&p, &x, &slot, free.len())), refused);
    }
}
