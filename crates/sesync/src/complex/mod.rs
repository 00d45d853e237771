//! The complex-number relaxation of planar isotropic PGO (CPL-SLAM: Fan, Wang, Rubenstein, Murphey,
//! "CPL-SLAM: Efficient and Certifiably Correct Planar Graph-Based SLAM Using the Complex Number
//! Representation", IEEE T-RO 2020), on the shared trust region: `--solver cpl-sync`.
//!
//! Same objective `F` as SE-Sync (the same weights, no 1/2). Rotations are unit complex numbers, so
//! the relaxation is the complex SDP `min tr(Q_c Z) s.t. Z >= 0 (Hermitian), Z_ii = 1`, solved by a
//! staircase of complex Burer-Monteiro factorizations `Z = Y^H Y`, `Y` in `C^(r x n)` with unit
//! columns ([`problem`]), certified through the sparse Cholesky of the Hermitian `K_c` ([`certify`]),
//! escaped along the minimum eigenvector, rounded by the top singular vector of `Y`, and polished.
//!
//! # Why it is at least as tight as SE-Sync's real relaxation
//! Map a complex feasible `Z` to the real `2n x 2n` matrix of its real forms (each entry `z` as
//! `[[Re z, -Im z], [Im z, Re z]]`): it is positive semidefinite, its diagonal blocks are `I_2`, and
//! `tr(Q Z_R) = tr(Q_c Z)` because only the rotation-scaling part of each 2x2 block of `Q` pairs with
//! a rotation-scaling block (the other part, `[[p, q], [q, -p]]`, is orthogonal to every such block).
//! So the complex feasible set embeds in the real one with the same objective, and
//! `SDP_complex >= SDP_real`: whenever the real relaxation is exact, so is the complex one, and the
//! complex one can be exact where the real one is not (M3500_5: a test). No rotation sign ambiguity
//! arises in rounding (no reflections in `U(1)`).

pub mod certify;
pub mod problem;

use crate::data::SyncData;
use crate::{
    Certification, Outcome, SyncError, SyncResult, SyncSettings, TimeSplit, bound_precision,
    finish_estimate,
};
use nalgebra::{Complex, DMatrix, Matrix2};
use posegraph::PoseGraph;
use problem::ComplexProblem;
use std::time::Instant;

/// Initial complex rank (CPL-SLAM's default).
pub const R0: usize = 2;

/// Rank-`r` iterate from rotation angles: `y_i = (e^(i theta_i), 0, ..., 0)`.
fn lift(angles: &[f64], r: usize) -> Vec<f64> {
    let mut y = vec![0.0; 2 * r * angles.len()];
    for (i, a) in angles.iter().enumerate() {
        let (s, c) = a.sin_cos();
        y[2 * i * r] = c;
        y[2 * i * r + 1] = s;
    }
    y
}

/// Adds a zero row to an `r`-row complex matrix.
fn add_row(y: &[f64], r: usize) -> Vec<f64> {
    let n = y.len() / (2 * r);
    let mut z = vec![0.0; 2 * (r + 1) * n];
    for i in 0..n {
        z[2 * i * (r + 1)..2 * i * (r + 1) + 2 * r].copy_from_slice(&y[2 * i * r..2 * (i + 1) * r]);
    }
    z
}

/// Rounding: `z_i = u^H y_i` with `u` the top left singular vector of `Y` (top eigenvector of the
/// Hermitian `r x r` Gram matrix `Y Y^H`), projected to the unit circle.
fn round_solution(y: &[f64], r: usize, n: usize) -> Vec<Matrix2<f64>> {
    let c = |i: usize, k: usize| Complex::new(y[2 * (i * r + k)], y[2 * (i * r + k) + 1]);
    let mut g = DMatrix::<Complex<f64>>::zeros(r, r);
    for i in 0..n {
        for a in 0..r {
            for b in 0..r {
                g[(a, b)] += c(i, a) * c(i, b).conj();
            }
        }
    }
    let eig = g.symmetric_eigen();
    let top = (0..r)
        .max_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]))
        .unwrap_or(0);
    let u = eig.eigenvectors.column(top).into_owned();
    (0..n)
        .map(|i| {
            let z: Complex<f64> = (0..r).map(|k| u[k].conj() * c(i, k)).sum();
            let a = z.im.atan2(z.re);
            let (s, co) = a.sin_cos();
            Matrix2::new(co, -s, s, co)
        })
        .collect()
}

/// The escape from a saddle at complex rank `r`: the minimum eigenvector as a new row, then SE-Sync's
/// line search ([`crate::escape_along`]).
fn escape(
    data: &SyncData,
    y: &[f64],
    r: usize,
    eigvec: &[f64],
    grad_tol: f64,
    precon: Option<&crate::data::Preconditioner>,
) -> Option<Vec<f64>> {
    let y_plus = add_row(y, r);
    let mut p = ComplexProblem::new(data, r + 1, precon);
    let mut dir = vec![0.0; y_plus.len()];
    for i in 0..data.n {
        dir[2 * (i * (r + 1) + r)] = eigvec[2 * i];
        dir[2 * (i * (r + 1) + r) + 1] = eigvec[2 * i + 1];
    }
    crate::escape_along(&mut p, &y_plus, &dir, grad_tol)
}

/// Runs the complex staircase from the chordal initialization (ranks `R0..=settings.rmax`; the
/// other settings as for SE-Sync).
pub fn solve(graph: &PoseGraph, settings: &SyncSettings) -> Result<SyncResult, SyncError> {
    settings.rtr.validate()?;
    if let Some(t) = settings.time_limit
        && (t.is_nan() || t <= 0.0)
    {
        return Err(SyncError::Invalid(format!("time_limit = {t}: must be > 0")));
    }
    let start = Instant::now();
    let mut time = TimeSplit::default();
    let data = SyncData::new(graph)?;
    let precon = if settings.precondition {
        Some(problem::preconditioner(&data)?)
    } else {
        None
    };
    let kc = certify::ComplexK::new(&data)?;
    time.data = start.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let init = posegraph::chordal_initialization(graph)?;
    time.init = t0.elapsed().as_secs_f64();
    let a = init[graph.anchor()].theta;
    let angles: Vec<f64> = init.iter().map(|p| p.theta - a).collect();
    let rmax = settings.rmax.max(R0);
    let mut r = R0;
    let mut y = lift(&angles, r);
    // The data's scale, judged at the chordal initialization.
    let scale = graph.data_scale(ComplexProblem::new(&data, r, None).objective(&y));
    let eta = if settings.scale_tolerances {
        scale.eig_tol(settings.min_eig_tol)
    } else {
        settings.min_eig_tol
    };
    let mut rs = settings.rtr.clone();
    if settings.scale_tolerances {
        rs.data_scale = Some(scale);
    }
    let (mut histories, mut iterations, mut inner) = (Vec::new(), 0, 0);
    let (outcome, cert) = loop {
        let mut problem = ComplexProblem::new(&data, r, precon.as_ref());
        if let Some(limit) = settings.time_limit {
            rs.time_limit = Some((limit - start.elapsed().as_secs_f64()).max(1e-3));
        }
        let t = Instant::now();
        let report = rtr::solve(&mut problem, y.clone(), &rs, &mut rtr::Silent)?;
        time.staircase += t.elapsed().as_secs_f64();
        iterations += report.iterations;
        inner += report.inner_iterations;
        let grad_tol = report.grad_tol;
        y = report.x;
        histories.push((r, report.history));
        let t = Instant::now();
        let cert = certify::verify_solution(&problem, &kc, &y, eta, settings.max_eig_iterations);
        time.certification += t.elapsed().as_secs_f64();
        if cert.certified {
            break (Outcome::GlobalOpt, cert);
        }
        if settings
            .time_limit
            .is_some_and(|l| start.elapsed().as_secs_f64() >= l)
        {
            break (Outcome::ElapsedTime, cert);
        }
        if rtr::stop_requested() {
            break (Outcome::Interrupted, cert);
        }
        if r >= rmax {
            break (Outcome::MaxRank, cert);
        }
        let t = Instant::now();
        let escaped = if cert.lambda_min.is_finite() && cert.lambda_min < 0.0 {
            escape(&data, &y, r, &cert.eigvec_rot, grad_tol, precon.as_ref())
        } else {
            None
        };
        time.staircase += t.elapsed().as_secs_f64();
        match escaped {
            Some(next) => {
                y = next;
                r += 1;
            }
            None => break (Outcome::EigImprecision, cert),
        }
    };
    let t = Instant::now();
    let problem = ComplexProblem::new(&data, r, None);
    let sdp_value = problem.objective(&y);
    let enough = bound_precision(settings, sdp_value, &scale, data.n, data.n as f64);
    let (lambda_min_lower, _) = certify::certificate_lower_bound(
        &problem,
        &kc,
        &y,
        cert.lambda_min,
        scale.information_scale,
        enough,
    );
    time.certification += t.elapsed().as_secs_f64();
    let t = Instant::now();
    let rotations = round_solution(&y, r, data.n);
    let finish = finish_estimate(&data, graph, rotations, settings, &rs, None)?;
    time.rounding = t.elapsed().as_secs_f64();
    // sum_i lambda_i = F(Y) exactly here (no translations in the variable).
    let c = Certification::new(
        &finish,
        sdp_value,
        sdp_value,
        lambda_min_lower,
        data.n as f64,
        outcome == Outcome::GlobalOpt,
        data.n,
        &scale,
        settings,
    );
    time.total = start.elapsed().as_secs_f64();
    Ok(SyncResult {
        poses: finish.poses,
        rounded_poses: finish.rounded_poses,
        outcome,
        certified: c.certified,
        relaxation_solved: outcome == Outcome::GlobalOpt,
        relaxation_exact: c.relaxation_exact,
        lambda_min: cert.lambda_min,
        lambda_min_lower,
        rank: r,
        sdp_value,
        rounded_cost: finish.rounded_cost,
        polished_cost: finish.polished_cost,
        cost: finish.cost,
        lower_bound: c.lower_bound,
        relative_gap: c.relative_gap,
        iterations,
        inner_iterations: inner,
        histories,
        time,
    })
}
