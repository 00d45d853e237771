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
//!   Rayleigh quotient of `S` itself as the eigenvalue estimate;
//! - a guaranteed lower estimate of `lambda_min(S)` ([`lambda_min_lower_bound`]): `-sigma` for the
//!   smallest tried `sigma` at which `K(sigma)` factors. The Rayleigh quotient is an upper estimate,
//!   so it cannot serve as a bound; a successful Cholesky factorization proves `S + sigma I > 0` up
//!   to the backward error of the factorization itself (rounding of the computed factor, a relative
//!   1e-16 of `||K||`), as in SE-Sync's own test.
//!
//! # The lower bound (weak duality)
//! For any block-diagonal symmetric `Lambda` and any `Z` feasible for the SDP (`Z >= 0`,
//! `Z_ii = I_2`), in particular `Z = R^T R` of any rotations, `tr(Q Z) = tr((Q - Lambda) Z) +
//! tr(Lambda) >= lambda_min(Q - Lambda) tr(Z) + tr(Lambda)`, and `tr(Z) = 2n`. With the
//! multipliers of [`crate::problem::StiefelProblem::lambda_blocks`], `tr(Lambda) = tr(Y Q Y^T) =
//! F(Y)`, so every estimate's cost is at least `F(Y) + 2n min(0, lambda_lo)` for any guaranteed
//! `lambda_lo <= lambda_min(S)`. This holds at any rank and whether or not `Y` is optimal.

use crate::data::{EdgePattern, SyncData};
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
    /// The corresponding unit vector over the rotation variables (length `2n`: two per vertex, the
    /// rows of `R_i`, or the real and imaginary parts of a complex rotation).
    pub eigvec_rot: Vec<f64>,
    /// Translation part of the eigenvector of `K` (one per vertex for SE-Sync, zero mean not
    /// enforced).
    pub eigvec_trans: Vec<f64>,
    /// Inverse iterations done.
    pub iterations: usize,
}

fn k_values(
    data: &SyncData,
    p3: &EdgePattern<3>,
    lambda: &[Matrix2<f64>],
    sigma: f64,
) -> BlockValues<3> {
    let mut v = p3.pattern.values();
    for (e, &(slot, transposed)) in data.edges.iter().zip(&p3.slots) {
        let (ii, ij, jj) = SyncData::m_blocks(e);
        v.add(e.i, &ii);
        v.add(e.j, &jj);
        v.add(slot, &if transposed { ij.transpose() } else { ij });
    }
    let mut pin = Matrix3::zeros();
    pin[(0, 0)] = data.pin;
    v.add(0, &pin);
    for (i, l) in lambda.iter().enumerate() {
        let mut d = Matrix3::zeros();
        for a in 0..2 {
            for b in 0..2 {
                d[(1 + a, 1 + b)] = -l[(a, b)];
            }
            d[(1 + a, 1 + a)] += sigma;
        }
        v.add(i, &d);
    }
    v
}

/// The factor of `K(sigma)` for multipliers `lambda`, or `None` if it is not positive definite.
fn k_factor(data: &SyncData, lambda: &[Matrix2<f64>], sigma: f64) -> Option<SpdFactor> {
    let p3 = data.pattern3().ok()?;
    p3.pattern.factor(&k_values(data, p3, lambda, sigma)).ok()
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
    // K's variables per vertex: (t_i, R_i row 0, R_i row 1); the rotation part of a solve with
    // `[0; v]` applies `(S + sigma I)^-1` to `v`.
    min_eigenpair(
        n,
        2,
        1,
        eta,
        max_iterations,
        |sigma| k_factor(data, &lambda, sigma),
        |v| s_product(data, &lambda, v),
    )
}

/// Shifted inverse iteration for the smallest eigenpair of a certificate matrix `S` (over `n`
/// vertices of `rot` rotation and `trans` translation variables each, `K(sigma)` ordered
/// translations first per vertex): `factor(sigma)` factors `K(sigma)` (`None` if not positive
/// definite), `s_product` applies `S`. Certified when `K(eta)` factors.
pub(crate) fn min_eigenpair(
    n: usize,
    rot: usize,
    trans: usize,
    eta: f64,
    max_iterations: usize,
    factor: impl Fn(f64) -> Option<SpdFactor>,
    s_product: impl Fn(&[f64]) -> Vec<f64>,
) -> Certificate {
    let certified_factor = factor(eta);
    let certified = certified_factor.is_some();
    // A shift that makes K positive definite: eta itself when certified, else doubled from eta.
    let mut sigma = eta.max(f64::MIN_POSITIVE);
    let factor = match certified_factor {
        Some(f) => Some(f),
        None => {
            let mut f = None;
            for _ in 0..200 {
                sigma *= 2.0;
                f = factor(sigma);
                if f.is_some() {
                    break;
                }
            }
            f
        }
    };
    // Deterministic start with components in every direction.
    let mut v: Vec<f64> = (0..rot * n)
        .map(|k| ((k as f64 + 1.0) * 0.618_033_988_75).fract() - 0.5)
        .collect();
    normalize(&mut v);
    let mut t = vec![0.0; trans * n];
    let mut lambda_min = f64::NAN;
    let mut iterations = 0;
    let w = rot + trans;
    if let Some(f) = factor {
        let mut rhs = vec![0.0; w * n];
        for it in 1..=max_iterations {
            iterations = it;
            for i in 0..n {
                rhs[w * i..w * i + trans].iter_mut().for_each(|x| *x = 0.0);
                rhs[w * i + trans..w * (i + 1)].copy_from_slice(&v[rot * i..rot * (i + 1)]);
            }
            f.solve_in_place(&mut rhs);
            for i in 0..n {
                t[trans * i..trans * (i + 1)].copy_from_slice(&rhs[w * i..w * i + trans]);
                v[rot * i..rot * (i + 1)].copy_from_slice(&rhs[w * i + trans..w * (i + 1)]);
            }
            let scale = normalize(&mut v);
            t.iter_mut().for_each(|x| *x /= scale);
            let sv = s_product(&v);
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

/// A guaranteed lower estimate of the smallest eigenvalue of a symmetric matrix `S` from Cholesky
/// tests: `spd_with_shift(sigma)` must return whether `S + sigma I` is positive definite (a sparse
/// Cholesky attempt). `estimate` estimates `lambda_min` (a Rayleigh quotient, which lies above it),
/// `scale` is the magnitude of the matrix entries, and shifts up to `enough` are precise enough for
/// the caller (e.g. a small fraction of the certificate's tolerance over the trace of `Z`). Tries
/// `sigma_0 = max(0, -estimate) + delta` (`delta = max(estimate / 4, 1e-14 scale)`), then
/// `max(sigma_0 + 3 delta, enough)`, then growing by 4; a success above `enough` after a failure is
/// bisected twice. Returns `(-sigma, factorizations)` for the smallest succeeding `sigma`, or
/// `(-inf, ...)` if none of 40 shifts does.
pub fn lambda_min_lower_bound(
    estimate: f64,
    scale: f64,
    enough: f64,
    mut spd_with_shift: impl FnMut(f64) -> bool,
) -> (f64, usize) {
    let est = if estimate.is_finite() { estimate } else { 0.0 };
    let base = (-est).max(0.0);
    let delta = (0.25 * est.abs())
        .max(1e-14 * scale.abs())
        .max(f64::MIN_POSITIVE);
    let mut attempts = 0;
    let mut fail: Option<f64> = None;
    let mut sigma = base + delta;
    for _ in 0..40 {
        attempts += 1;
        if spd_with_shift(sigma) {
            let Some(mut lo) = fail.filter(|_| sigma > enough) else {
                return (-sigma, attempts);
            };
            let mut hi = sigma;
            for _ in 0..2 {
                let mid = 0.5 * (lo + hi);
                attempts += 1;
                if spd_with_shift(mid) {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            return (-hi, attempts);
        }
        fail = Some(sigma);
        sigma = if attempts == 1 {
            (base + 4.0 * delta).max(enough)
        } else {
            4.0 * sigma
        };
    }
    (f64::NEG_INFINITY, attempts)
}

/// [`lambda_min_lower_bound`] for SE-Sync's certificate matrix `S = Q - Lambda(Y)` of `problem` at
/// `y`, through the sparse Cholesky of `K(sigma)`.
pub fn certificate_lower_bound(
    problem: &StiefelProblem,
    y: &[f64],
    estimate: f64,
    scale: f64,
    enough: f64,
) -> (f64, usize) {
    let lambda = problem.lambda_blocks(y);
    lambda_min_lower_bound(estimate, scale, enough, |sigma| {
        k_factor(problem.data, &lambda, sigma).is_some()
    })
}
