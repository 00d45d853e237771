//! Certification of a rank-r critical point (SE-Sync, Theorem 7 / Algorithm 2 `verify_solution`).
//!
//! `Y` gives a certified global optimum of the SDP when `S = Q - Lambda(Y)` is positive semidefinite,
//! `Lambda` the block-diagonal multipliers. `S` is dense (it contains `L(W~tau)^+`), but it is the Schur
//! complement of the sparse matrix
//! `K(sigma) = M + w e_t0 e_t0^T - blockdiag(0, Lambda_i - sigma I)` (per vertex `(t_i, R_i)`) with
//! respect to its translation block (the pinning term only fixes the translation gauge). Hence
//! `S + sigma I > 0` exactly when the sparse Cholesky factorization of `K(sigma)` succeeds
//! (Sylvester's criterion), and solving with `K(sigma)` on right-hand sides `[0; b]` applies
//! `(S + sigma I)^-1` to `b`. This gives
//! - the certificate: Cholesky of `K(eta)` succeeds  <=>  `lambda_min(S) > -eta`;
//! - the minimum eigenpair by shifted inverse iteration with `K(sigma)`, `sigma` doubled from `eta`
//!   until `K(sigma) > 0` (a spectral shift making the smallest eigenvalue dominant), with the
//!   Rayleigh quotient of `S` itself as the eigenvalue estimate.

use crate::data::SyncData;
use crate::problem::StiefelProblem;
use nalgebra::{Matrix2, Matrix3};
use posegraph::sparse::{BlockValues, SpdFactor};

/// Outcome of a certification.
#[derive(Clone, Debug)]
pub struct Certificate {
    /// `true` when `lambda_min(S) >= -eta` was established by a successful Cholesky of `K(eta)`.
    pub certified: bool,
    /// Estimate of `lambda_min(S)` (Rayleigh quotient of the inverse-iteration vector).
    pub lambda_min: f64,
    /// The corresponding unit vector over the rotation variables (length `2n`), and over the
    /// translations (length `n`, for the explicit formulation's escape direction).
    pub eigvec_rot: Vec<f64>,
    /// Translation part of the eigenvector of `K` (zero mean not enforced).
    pub eigvec_trans: Vec<f64>,
    /// Inverse iterations done.
    pub iterations: usize,
}

fn k_values(data: &SyncData, lambda: &[Matrix2<f64>], sigma: f64) -> BlockValues<3> {
    let mut v = data.pattern3.values();
    for (e, &(slot, transposed)) in data.edges.iter().zip(&data.slots3) {
        let (ii, ij, jj) = SyncData::m_blocks(e);
        v.add(data.pattern3.diagonal(e.i), &ii);
        v.add(data.pattern3.diagonal(e.j), &jj);
        v.add(slot, &if transposed { ij.transpose() } else { ij });
    }
    let mut pin = Matrix3::zeros();
    pin[(0, 0)] = data.pin;
    v.add(data.pattern3.diagonal(0), &pin);
    for (i, l) in lambda.iter().enumerate() {
        let mut d = Matrix3::zeros();
        for a in 0..2 {
            for b in 0..2 {
                d[(1 + a, 1 + b)] = -l[(a, b)];
            }
            d[(1 + a, 1 + a)] += sigma;
        }
        v.add(data.pattern3.diagonal(i), &d);
    }
    v
}

fn try_factor(data: &SyncData, lambda: &[Matrix2<f64>], sigma: f64) -> Option<SpdFactor> {
    data.pattern3.factor(&k_values(data, lambda, sigma)).ok()
}

/// `S v = Q v - Lambda v` for a rotation-space vector `v` (length `2n`).
fn s_product(data: &SyncData, lambda: &[Matrix2<f64>], v: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; v.len()];
    data.q_product(v, 1, &mut out);
    for (i, l) in lambda.iter().enumerate() {
        let (a, b) = (v[2 * i], v[2 * i + 1]);
        out[2 * i] -= l[(0, 0)] * a + l[(0, 1)] * b;
        out[2 * i + 1] -= l[(1, 0)] * a + l[(1, 1)] * b;
    }
    out
}

fn normalize(v: &mut [f64]) -> f64 {
    let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    if n > 0.0 {
        v.iter_mut().for_each(|x| *x /= n);
    }
    n
}

/// Certifies the critical point `y` of `problem` with tolerance `eta` (SE-Sync's
/// `min_eig_num_tol`), estimating the minimum eigenpair with at most `max_iterations` inverse
/// iterations.
pub fn verify_solution(
    problem: &StiefelProblem,
    y: &[f64],
    eta: f64,
    max_iterations: usize,
) -> Certificate {
    let data = problem.data;
    let n = data.n;
    let lambda = problem.lambda_blocks(y);
    let certified_factor = try_factor(data, &lambda, eta);
    let certified = certified_factor.is_some();
    // A shift that makes K positive definite: eta itself when certified, else doubled from eta.
    let mut sigma = eta.max(f64::MIN_POSITIVE);
    let factor = match certified_factor {
        Some(f) => Some(f),
        None => {
            let mut f = None;
            for _ in 0..200 {
                sigma *= 2.0;
                f = try_factor(data, &lambda, sigma);
                if f.is_some() {
                    break;
                }
            }
            f
        }
    };
    // Deterministic start with components in every direction.
    let mut v: Vec<f64> = (0..2 * n)
        .map(|k| ((k as f64 + 1.0) * 0.618_033_988_75).fract() - 0.5)
        .collect();
    normalize(&mut v);
    let mut t = vec![0.0; n];
    let mut lambda_min = f64::NAN;
    let mut iterations = 0;
    if let Some(f) = factor {
        let mut rhs = vec![0.0; 3 * n];
        for it in 1..=max_iterations {
            iterations = it;
            for i in 0..n {
                rhs[3 * i] = 0.0;
                rhs[3 * i + 1] = v[2 * i];
                rhs[3 * i + 2] = v[2 * i + 1];
            }
            f.solve_in_place(&mut rhs);
            for i in 0..n {
                t[i] = rhs[3 * i];
                v[2 * i] = rhs[3 * i + 1];
                v[2 * i + 1] = rhs[3 * i + 2];
            }
            let scale = normalize(&mut v);
            t.iter_mut().for_each(|x| *x /= scale);
            let sv = s_product(data, &lambda, &v);
            let rq: f64 = v.iter().zip(&sv).map(|(a, b)| a * b).sum();
            let converged = (rq - lambda_min).abs() <= 1e-8 * rq.abs().max(eta);
            lambda_min = rq;
            if converged && it > 2 {
                break;
            }
        }
    }
    Certificate {
        certified,
        lambda_min,
        eigvec_rot: v,
        eigvec_trans: t,
        iterations,
    }
}
