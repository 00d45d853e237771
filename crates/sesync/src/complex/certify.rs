//! Certification of a complex rank-r critical point, as [`crate::certify`] does for SE-Sync.
//!
//! `S_c = Q_c - diag(lambda)` is Hermitian; it is the Schur complement, with respect to the
//! translations, of the sparse Hermitian `K_c(sigma) = M_c + w e_x0 e_x0^H - blockdiag(0,
//! lambda_i - sigma)` over `(x_i, z_i)` per vertex, `M_c` the complex data matrix of
//! `F = sum 2 kappa |z_j - r_ij z_i|^2 + tau |x_j - x_i - t_ij z_i|^2`. A Hermitian matrix is positive
//! definite exactly when its real form (each entry `h` as `[[Re h, -Im h], [Im h, Re h]]`) is, so
//! `K_c` is factored by the same real sparse Cholesky, with 4x4 blocks `(Re x, Im x, Re z, Im z)`.
//!
//! Weak duality as in [`crate::certify`], with `tr(Z) = n` for the complex SDP (`Z_ii = 1`): every
//! estimate's cost is at least `F(Y) + n min(0, lambda_lo)`.

use super::problem::{ComplexProblem, q_product};
use crate::certify::{Certificate, lambda_min_lower_bound, min_eigenpair};
use crate::data::{EdgePattern, SyncData};
use nalgebra::{Complex, Matrix4};
use posegraph::GraphError;
use posegraph::sparse::{BlockValues, SpdFactor};

type C = Complex<f64>;

/// The 4x4-block pattern of `K_c` and each edge's slot.
pub struct ComplexK {
    p4: EdgePattern<4>,
    /// The edge blocks `(ii, ij, jj)` of `M_c` in real form.
    blocks: Vec<(Matrix4<f64>, Matrix4<f64>, Matrix4<f64>)>,
}

/// Real form of a complex 2x2 block.
fn real_form(h: [[C; 2]; 2]) -> Matrix4<f64> {
    let mut m = Matrix4::zeros();
    for a in 0..2 {
        for b in 0..2 {
            let v = h[a][b];
            m[(2 * a, 2 * b)] = v.re;
            m[(2 * a, 2 * b + 1)] = -v.im;
            m[(2 * a + 1, 2 * b)] = v.im;
            m[(2 * a + 1, 2 * b + 1)] = v.re;
        }
    }
    m
}

impl ComplexK {
    /// The pattern (and its symbolic factorization) and the edge blocks of `M_c`.
    pub fn new(data: &SyncData) -> Result<Self, GraphError> {
        let p4 = EdgePattern::new(data.n, &data.edges, false)?;
        let blocks = data
            .edges
            .iter()
            .map(|e| {
                let r = C::new(e.rot[(0, 0)], e.rot[(1, 0)]);
                let t = C::new(e.t[0], e.t[1]);
                // Residual coefficients over (x_i, z_i, x_j, z_j).
                let a_r = [C::new(0.0, 0.0), -r, C::new(0.0, 0.0), C::new(1.0, 0.0)];
                let a_t = [C::new(-1.0, 0.0), -t, C::new(1.0, 0.0), C::new(0.0, 0.0)];
                let m = |p: usize, q: usize| {
                    a_r[p].conj() * a_r[q] * (2.0 * e.kappa) + a_t[p].conj() * a_t[q] * e.tau
                };
                let blk = |p: usize, q: usize| {
                    real_form([[m(p, q), m(p, q + 1)], [m(p + 1, q), m(p + 1, q + 1)]])
                };
                (blk(0, 0), blk(0, 2), blk(2, 2))
            })
            .collect();
        Ok(ComplexK { p4, blocks })
    }

    fn values(&self, data: &SyncData, lambda: &[f64], sigma: f64) -> BlockValues<4> {
        let mut v = self.p4.pattern.values();
        for ((e, &(slot, transposed)), (ii, ij, jj)) in
            data.edges.iter().zip(&self.p4.slots).zip(&self.blocks)
        {
            v.add(e.i, ii);
            v.add(e.j, jj);
            v.add(slot, &if transposed { ij.transpose() } else { *ij });
        }
        let mut pin = Matrix4::zeros();
        pin[(0, 0)] = data.pin;
        pin[(1, 1)] = data.pin;
        v.add(0, &pin);
        for (i, l) in lambda.iter().enumerate() {
            let mut d = Matrix4::zeros();
            d[(2, 2)] = sigma - l;
            d[(3, 3)] = sigma - l;
            v.add(i, &d);
        }
        v
    }

    /// The factor of `K_c(sigma)`, or `None` if it is not positive definite.
    pub fn factor(&self, data: &SyncData, lambda: &[f64], sigma: f64) -> Option<SpdFactor> {
        self.p4
            .pattern
            .factor(&self.values(data, lambda, sigma))
            .ok()
    }
}

/// `S_c v` for a complex vector `v` (n entries as 2n reals).
fn s_product(data: &SyncData, lambda: &[f64], v: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; v.len()];
    q_product(data, v, 1, &mut out);
    for (i, l) in lambda.iter().enumerate() {
        out[2 * i] -= l * v[2 * i];
        out[2 * i + 1] -= l * v[2 * i + 1];
    }
    out
}

/// Certifies the critical point `y` (`lambda_min(S_c) >= -eta`) and estimates the minimum eigenpair
/// (`eigvec_rot` holds the complex eigenvector as `n` (re, im) pairs).
pub fn verify_solution(
    problem: &ComplexProblem,
    k: &ComplexK,
    y: &[f64],
    eta: f64,
    max_iterations: usize,
) -> Certificate {
    let data = problem.data;
    let lambda = problem.multipliers(y);
    min_eigenpair(
        data.n,
        2,
        2,
        eta,
        max_iterations,
        |sigma| k.factor(data, &lambda, sigma),
        |v| s_product(data, &lambda, v),
    )
}

/// A guaranteed lower estimate of `lambda_min(S_c)` at `y` (see [`lambda_min_lower_bound`]).
pub fn certificate_lower_bound(
    problem: &ComplexProblem,
    k: &ComplexK,
    y: &[f64],
    estimate: f64,
    scale: f64,
    enough: f64,
) -> (f64, usize) {
    let lambda = problem.multipliers(y);
    lambda_min_lower_bound(estimate, scale, enough, |sigma| {
        k.factor(problem.data, &lambda, sigma).is_some()
    })
}
