//! The rank-restricted Burer-Monteiro problem of SE-Sync (Problem 9 of the SE-Sync report) on
//! `St(2, r)^n` (SE-Sync, translations eliminated) or `(R^r x St(2, r))^n` (Cartan-Sync-style, the
//! translations kept in the relaxation), for the generic trust region of the `rtr` crate.
//!
//! A point is an `r x ncols` matrix stored column-major; tangent vectors are matrices of the same shape
//! with the Euclidean inner product (the embedded metric). With `F(Y) = tr(Y S Y^T)` (`S` = `Q` or `M`):
//! Euclidean gradient `2 Y S`; Riemannian gradient `P_Y(2 Y S)` with the Stiefel projection
//! `P_i(V) = V - Y_i sym(Y_i^T V)` on each rotation block; Riemannian Hessian
//! `P_Y(2 Ydot S - [Ydot_i sym(Y_i^T (2 Y S)_i)]_i)` (Weingarten correction); retraction: polar
//! factor of `Y_i + V_i` on rotation blocks, addition on translations.

use crate::data::Preconditioner;
use crate::data::SyncData;
use nalgebra::{Matrix2, SymmetricEigen};

/// Which relaxation is optimized.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Formulation {
    /// SE-Sync: translations eliminated analytically, variables `St(2, r)^n`, data matrix `Q`.
    Simplified,
    /// Cartan-Sync: translations kept as `R^r` columns beside each rotation block, data matrix `M`.
    Explicit,
}

/// The Burer-Monteiro problem at rank `r`.
pub struct StiefelProblem<'a> {
    pub(crate) data: &'a SyncData,
    pub(crate) form: Formulation,
    pub(crate) r: usize,
    /// Cached at the last linearization: the point and `sym(Y_i^T (2 Y S)_i)` per vertex.
    y: Vec<f64>,
    sym: Vec<Matrix2<f64>>,
    precon: Option<&'a Preconditioner>,
    scratch: std::cell::RefCell<Vec<f64>>,
}

impl<'a> StiefelProblem<'a> {
    /// A problem at rank `r`, with an optional preconditioner factor: of `L(G~rho) + delta I`
    /// (per-vertex 2x2 blocks) for `Simplified`, of `M + delta I` (per-vertex 3x3 blocks) for `Explicit`.
    pub fn new(
        data: &'a SyncData,
        form: Formulation,
        r: usize,
        precon: Option<&'a Preconditioner>,
    ) -> Self {
        StiefelProblem {
            data,
            form,
            r,
            y: Vec::new(),
            sym: vec![Matrix2::zeros(); data.n],
            precon,
            scratch: std::cell::RefCell::new(Vec::new()),
        }
    }

    /// Columns per vertex (2 or 3) and the offset of the rotation block inside them.
    pub(crate) fn layout(&self) -> (usize, usize) {
        match self.form {
            Formulation::Simplified => (2, 0),
            Formulation::Explicit => (3, 1),
        }
    }

    /// Number of columns of the variable.
    pub fn ncols(&self) -> usize {
        self.layout().0 * self.data.n
    }

    /// `out = Y S` and returns `F(Y) = tr(Y S Y^T)`.
    pub fn data_product(&self, y: &[f64], out: &mut [f64]) -> f64 {
        match self.form {
            Formulation::Simplified => {
                self.data.q_product(y, self.r, out);
                y.iter().zip(out.iter()).map(|(a, b)| a * b).sum()
            }
            Formulation::Explicit => self.data.m_product(y, self.r, out),
        }
    }

    /// Rotation block `i` of `m` as `(column 0, column 1)` offsets.
    fn rot_cols(&self, i: usize) -> (usize, usize) {
        let (w, o) = self.layout();
        ((w * i + o) * self.r, (w * i + o + 1) * self.r)
    }

    /// `sym(Y_i^T V_i)` for rotation block `i` (`R`: the rank as a compile-time constant, 0 for
    /// `self.r`; see `by_rank!`).
    fn sym_block<const R: usize>(&self, y: &[f64], v: &[f64], i: usize) -> Matrix2<f64> {
        let r = if R > 0 { R } else { self.r };
        let (c0, c1) = self.rot_cols(i);
        let d = |a: usize, b: usize| -> f64 { (0..r).map(|k| y[a + k] * v[b + k]).sum() };
        let m = Matrix2::new(d(c0, c0), d(c0, c1), d(c1, c0), d(c1, c1));
        0.5 * (m + m.transpose())
    }

    /// `v_i -= y_i * s` on rotation block `i`.
    fn sub_block_times<const R: usize>(
        &self,
        y: &[f64],
        s: &Matrix2<f64>,
        i: usize,
        v: &mut [f64],
    ) {
        let r = if R > 0 { R } else { self.r };
        let (c0, c1) = self.rot_cols(i);
        for k in 0..r {
            let (a, b) = (y[c0 + k], y[c1 + k]);
            v[c0 + k] -= a * s[(0, 0)] + b * s[(1, 0)];
            v[c1 + k] -= a * s[(0, 1)] + b * s[(1, 1)];
        }
    }

    /// Projects `v` onto the tangent space at `y` (identity on translation columns).
    pub fn project(&self, y: &[f64], v: &mut [f64]) {
        by_rank!(self.r, self.project_rank(y, v))
    }

    fn project_rank<const R: usize>(&self, y: &[f64], v: &mut [f64]) {
        for i in 0..self.data.n {
            let s = self.sym_block::<R>(y, v, i);
            self.sub_block_times::<R>(y, &s, i, v);
        }
    }

    /// `sym(Y_i^T V_i)` of every rotation block.
    fn sym_blocks<const R: usize>(&self, y: &[f64], v: &[f64]) -> Vec<Matrix2<f64>> {
        (0..self.data.n)
            .map(|i| self.sym_block::<R>(y, v, i))
            .collect()
    }

    /// `out_i -= v_i sym(Y_i^T grad_i)` per rotation block, with the blocks cached by the last
    /// linearization (the Hessian's Weingarten term; with `v = y` the Riemannian gradient's
    /// projection).
    fn weingarten<const R: usize>(&self, v: &[f64], out: &mut [f64]) {
        for (i, s) in self.sym.iter().enumerate() {
            self.sub_block_times::<R>(v, s, i, out);
        }
    }

    /// `Lambda_i = sym(Y_i^T (Y S)_i)`, the Lagrange multipliers of SE-Sync's certificate.
    pub fn lambda_blocks(&self, y: &[f64]) -> Vec<Matrix2<f64>> {
        let mut ys = vec![0.0; y.len()];
        self.data_product(y, &mut ys);
        (0..self.data.n)
            .map(|i| self.sym_block::<0>(y, &ys, i))
            .collect()
    }
}

/// Polar factor `A (A^T A)^-1/2` of an `r x 2` matrix given by two columns.
fn polar(c0: &mut [f64], c1: &mut [f64]) {
    let d = |a: &[f64], b: &[f64]| -> f64 { a.iter().zip(b).map(|(x, y)| x * y).sum() };
    let g = Matrix2::new(d(c0, c0), d(c0, c1), d(c1, c0), d(c1, c1));
    let eig = SymmetricEigen::new(g);
    let inv_sqrt = eig.eigenvectors
        * Matrix2::from_diagonal(&eig.eigenvalues.map(|l| 1.0 / l.max(1e-300).sqrt()))
        * eig.eigenvectors.transpose();
    for k in 0..c0.len() {
        let (a, b) = (c0[k], c1[k]);
        c0[k] = a * inv_sqrt[(0, 0)] + b * inv_sqrt[(1, 0)];
        c1[k] = a * inv_sqrt[(0, 1)] + b * inv_sqrt[(1, 1)];
    }
}

impl rtr::Problem for StiefelProblem<'_> {
    type Point = Vec<f64>;

    fn tangent_len(&self) -> usize {
        self.r * self.ncols()
    }

    fn cost(&mut self, y: &Vec<f64>) -> f64 {
        let mut s = self.scratch.borrow_mut();
        s.resize(y.len(), 0.0);
        self.data_product(y, &mut s)
    }

    fn linearize(&mut self, y: &Vec<f64>, grad: &mut [f64]) -> f64 {
        let f = self.data_product(y, grad);
        grad.iter_mut().for_each(|g| *g *= 2.0);
        self.sym = by_rank!(self.r, self.sym_blocks(y, grad));
        by_rank!(self.r, self.weingarten(y, grad));
        self.y = y.clone();
        f
    }

    fn hess_vec(&self, v: &[f64], out: &mut [f64]) {
        self.data_product(v, out);
        out.iter_mut().for_each(|o| *o *= 2.0);
        // Weingarten term: - V_i sym(Y_i^T grad_i).
        by_rank!(self.r, self.weingarten(v, out));
        self.project(&self.y, out);
    }

    fn precondition(&self, r: &[f64], out: &mut [f64]) {
        let Some(f) = self.precon else {
            out.copy_from_slice(r);
            return;
        };
        // The r x ncols matrix column-major is its transpose row by row: one pass over the factor
        // for all r rows.
        out.copy_from_slice(r);
        f.solve_rows_in_place(out, self.r);
        self.project(&self.y, out);
    }

    fn retract(&self, y: &Vec<f64>, v: &[f64]) -> Vec<f64> {
        let mut z: Vec<f64> = y.iter().zip(v).map(|(a, b)| a + b).collect();
        for i in 0..self.data.n {
            let (c0, c1) = self.rot_cols(i);
            let (a, b) = z.split_at_mut(c1);
            polar(&mut a[c0..c0 + self.r], &mut b[..self.r]);
        }
        z
    }
}
