//! The complex Burer-Monteiro problem of the complex relaxation (CPL-SLAM, Fan et al. 2020): `Y` in
//! `C^(r x n)` with unit-norm columns (a product of spheres `S^(2r-1)`), cost `F(Y) = tr(Q_c Y^H Y)`.
//!
//! Rotations are unit complex numbers `z_i`, translations complex numbers `x_i`, the measurements
//! `r_ij = e^(i theta_ij)` and `t_ij` (complex). Since `||R_j - R_i R~_ij||_F^2 = 2 |z_j - z_i r_ij|^2`
//! and `R_i t~_ij = z_i t_ij`, SE-Sync's objective is
//! `F = sum 2 kappa |z_j - r_ij z_i|^2 + tau |x_j - x_i - t_ij z_i|^2`, the same number; the
//! translations are eliminated exactly as in [`crate::data`] (`Q_c = L_c + Sigma_c - V_c^H L^+ V_c`,
//! with the same real Laplacian `L(W~tau)`).
//!
//! A point is stored as `2 r n` reals, vertex-major: column `y_i` (rows `c = 0..r`) at
//! `[2 (i r + c)]` (real part) and `[2 (i r + c) + 1]` (imaginary part). The Euclidean gradient is
//! `2 Y Q_c`; the Riemannian gradient projects each column onto the tangent space of its sphere,
//! `v_i - Re<y_i, v_i> y_i`; the Hessian adds the Weingarten term `- Re<y_i, egrad_i> v_i`; the
//! retraction normalizes each column.

use crate::data::Preconditioner;
use crate::data::SyncData;
use nalgebra::Complex;
use posegraph::GraphError;

type C = Complex<f64>;

#[inline]
fn get(y: &[f64], k: usize) -> C {
    C::new(y[2 * k], y[2 * k + 1])
}

#[inline]
fn add(y: &mut [f64], k: usize, v: C) {
    y[2 * k] += v.re;
    y[2 * k + 1] += v.im;
}

/// `r_ij` and `t_ij` of an edge as complex numbers.
fn edge_complex(e: &crate::data::IsoEdge) -> (C, C) {
    (C::new(e.rot[(0, 0)], e.rot[(1, 0)]), C::new(e.t[0], e.t[1]))
}

/// `out = Y Q_c` (as the same layout, one column per vertex) for `Y` with `r` rows; returns
/// `F(Y) = Re sum_i <y_i, out_i>`.
pub fn q_product(data: &SyncData, y: &[f64], r: usize, out: &mut [f64]) -> f64 {
    let n = data.n;
    out.iter_mut().for_each(|o| *o = 0.0);
    // T = Y V_c^T (r rows x n), column `v` at `t[2 r v..]` in the layout of `y` (the real and
    // imaginary parts of its `r` entries interleaved): one row-wise Laplacian solve handles all
    // `2 r` real rows.
    let mut t = vec![0.0; 2 * r * n];
    for e in &data.edges {
        let (rij, tij) = edge_complex(e);
        let (k2, tau) = (2.0 * e.kappa, e.tau);
        let tt = tau * tij.norm_sqr();
        for c in 0..r {
            let (a, b) = (e.i * r + c, e.j * r + c);
            let (yi, yj) = (get(y, a), get(y, b));
            // 2 kappa |y_j - r y_i|^2 and tau |t y_i|^2.
            add(out, a, (yi - rij.conj() * yj) * k2 + yi * tt);
            add(out, b, (yj - rij * yi) * k2);
            let d = tij * yi * tau;
            add(&mut t, b, d);
            add(&mut t, a, -d);
        }
    }
    data.laplacian_solve_rows(&mut t, 2 * r);
    // - S V_c^H with S = T L^+: column i -= tau conj(t_ij) (S_j - S_i).
    for e in &data.edges {
        let (_, tij) = edge_complex(e);
        let w = tij.conj() * e.tau;
        for c in 0..r {
            let d = get(&t, e.j * r + c) - get(&t, e.i * r + c);
            add(out, e.i * r + c, -(w * d));
        }
    }
    y.iter().zip(out.iter()).map(|(a, b)| a * b).sum()
}

/// `Re<y_i, v_i>` for column `i` of two `r`-row matrices.
fn re_dot(y: &[f64], v: &[f64], i: usize, r: usize) -> f64 {
    let s = 2 * i * r;
    y[s..s + 2 * r]
        .iter()
        .zip(&v[s..s + 2 * r])
        .map(|(a, b)| a * b)
        .sum()
}

/// The factor of the complex connection Laplacian `L_c + delta I`, the preconditioner: the
/// complex counterpart of SE-Sync's regularized-Cholesky option.
pub fn preconditioner(data: &SyncData) -> Result<Preconditioner, GraphError> {
    // Block (i, j) of the Hessian of 2 kappa |z_j - r z_i|^2 is -2 kappa conj(r), whose real form
    // is -2 kappa R~^T.
    data.connection_laplacian_preconditioner(2.0, true, true)
}

/// The complex Burer-Monteiro problem at complex rank `r`.
pub struct ComplexProblem<'a> {
    pub(crate) data: &'a SyncData,
    pub(crate) r: usize,
    precon: Option<&'a Preconditioner>,
    /// Cached at the last linearization: the point and `Re<y_i, egrad_i>` per vertex.
    y: Vec<f64>,
    mult: Vec<f64>,
    scratch: std::cell::RefCell<Vec<f64>>,
}

impl<'a> ComplexProblem<'a> {
    /// The problem at complex rank `r`, with an optional [`preconditioner`] factor.
    pub fn new(data: &'a SyncData, r: usize, precon: Option<&'a Preconditioner>) -> Self {
        ComplexProblem {
            data,
            r,
            precon,
            y: Vec::new(),
            mult: vec![0.0; data.n],
            scratch: std::cell::RefCell::new(Vec::new()),
        }
    }

    /// `F(Y)`.
    pub fn objective(&self, y: &[f64]) -> f64 {
        let mut s = self.scratch.borrow_mut();
        s.resize(y.len(), 0.0);
        q_product(self.data, y, self.r, &mut s)
    }

    /// The multipliers `lambda_i = Re<y_i, (Y Q_c)_i>` of the certificate `S_c = Q_c - diag(lambda)`
    /// (so that `sum lambda_i = F(Y)`).
    pub fn multipliers(&self, y: &[f64]) -> Vec<f64> {
        let mut yq = vec![0.0; y.len()];
        q_product(self.data, y, self.r, &mut yq);
        (0..self.data.n)
            .map(|i| re_dot(y, &yq, i, self.r))
            .collect()
    }

    /// Projects `v` onto the tangent space at `y`.
    pub fn project(&self, y: &[f64], v: &mut [f64]) {
        let r = self.r;
        for i in 0..self.data.n {
            let d = re_dot(y, v, i, r);
            let s = 2 * i * r;
            for k in s..s + 2 * r {
                v[k] -= d * y[k];
            }
        }
    }
}

impl rtr::Problem for ComplexProblem<'_> {
    type Point = Vec<f64>;

    fn tangent_len(&self) -> usize {
        2 * self.r * self.data.n
    }

    fn cost(&mut self, y: &Vec<f64>) -> f64 {
        self.objective(y)
    }

    fn linearize(&mut self, y: &Vec<f64>, grad: &mut [f64]) -> f64 {
        let f = q_product(self.data, y, self.r, grad);
        grad.iter_mut().for_each(|g| *g *= 2.0);
        self.mult = (0..self.data.n)
            .map(|i| re_dot(y, grad, i, self.r))
            .collect();
        self.project(y, grad);
        self.y = y.clone();
        f
    }

    fn hess_vec(&self, v: &[f64], out: &mut [f64]) {
        q_product(self.data, v, self.r, out);
        out.iter_mut().for_each(|o| *o *= 2.0);
        let r = self.r;
        for i in 0..self.data.n {
            let s = 2 * i * r;
            for k in s..s + 2 * r {
                out[k] -= self.mult[i] * v[k];
            }
        }
        self.project(&self.y, out);
    }

    fn precondition(&self, g: &[f64], out: &mut [f64]) {
        let Some(f) = self.precon else {
            out.copy_from_slice(g);
            return;
        };
        // Each complex row of the r x n matrix is a real 2n vector for the real-form factor; all r
        // of them are solved in one pass, row by row: real row `2i + k` (part `k` of entry `i`)
        // holds the `r` values of vertex `i`'s column.
        let r = self.r;
        for (o, gi) in out.chunks_exact_mut(2 * r).zip(g.chunks_exact(2 * r)) {
            for c in 0..r {
                o[c] = gi[2 * c];
                o[r + c] = gi[2 * c + 1];
            }
        }
        f.solve_rows_in_place(out, r);
        let mut col = vec![0.0; 2 * r];
        for o in out.chunks_exact_mut(2 * r) {
            col.copy_from_slice(o);
            for c in 0..r {
                o[2 * c] = col[c];
                o[2 * c + 1] = col[r + c];
            }
        }
        self.project(&self.y, out);
    }

    fn retract(&self, y: &Vec<f64>, v: &[f64]) -> Vec<f64> {
        let r = self.r;
        let mut z: Vec<f64> = y.iter().zip(v).map(|(a, b)| a + b).collect();
        for col in z.chunks_mut(2 * r) {
            let norm = col.iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm > 0.0 {
                col.iter_mut().for_each(|x| *x /= norm);
            }
        }
        z
    }
}
