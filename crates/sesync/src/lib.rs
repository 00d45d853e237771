//! Isotropic certifiable baselines for planar PGO: SE-Sync (Rosen, Carlone, Bandeira, Leonard,
//! IJRR 2019) and Cartan-Sync (Briales & Gonzalez-Jimenez, RA-L 2017), in 2D.
//!
//! Both solve the semidefinite relaxation of isotropic PGO (SE-Sync's Problem 7,
//! `min tr(Q Z) s.t. Z >= 0, Z_ii = I_2`) by the Riemannian staircase: Burer-Monteiro factorizations
//! `Z = Y^T Y` of increasing rank `r`, each optimized by the generic trust region of the `rtr` crate
//! ([`problem::StiefelProblem`]), certified by the sign of the minimum eigenvalue of
//! `S = Q - Lambda(Y)` ([`certify`]), escaped along a negative-curvature direction when not certified,
//! and rounded to `SO(2)^n` with the optimal translations ([`round_solution`]).
//!
//! - SE-Sync ([`Formulation::Simplified`]): translations eliminated; variables `St(2, r)^n`.
//! - Cartan-Sync ([`Formulation::Explicit`]): translations kept in the relaxation as `R^r` vectors next
//!   to each `St(2, r)` block (the SE(d) relaxation in homogeneous "Cartan" form); its SDP has the same
//!   optimum as SE-Sync's (the translation block is eliminated exactly by the Schur complement).
//!
//! The exact SDP for small graphs, on clarabel, is in [`sdp`].
#![warn(missing_docs)]

// Links the system BLAS/LAPACK that clarabel's SDP support calls.
use system_lapack as _;

pub mod certify;
pub mod data;
pub mod problem;
pub mod sdp;

pub use data::{SyncData, isotropic_weights};
pub use problem::{Formulation, StiefelProblem};

use nalgebra::{DMatrix, Matrix2, Vector2};
use posegraph::sparse::SpdFactor;
use posegraph::{GraphError, PoseGraph};
use pudq::Pose2;
use std::time::Instant;
use thiserror::Error;

/// Errors (not being certified is an outcome, not an error).
#[derive(Debug, Error)]
pub enum SyncError {
    /// The graph cannot be solved.
    #[error(transparent)]
    Graph(#[from] GraphError),
    /// Invalid settings.
    #[error(transparent)]
    Settings(#[from] rtr::SettingsError),
    /// Invalid staircase settings.
    #[error("invalid setting: {0}")]
    Invalid(String),
    /// The SDP solver failed.
    #[error("SDP solver: {0}")]
    Sdp(String),
}

/// Staircase settings; defaults are SE-Sync's.
#[derive(Clone, Debug, PartialEq)]
pub struct SyncSettings {
    /// Initial rank `r0`. Default 5.
    pub r0: usize,
    /// Maximum rank `rmax`. Default 10.
    pub rmax: usize,
    /// Trust region at each rank: gradient-norm tolerance 1e-2, relative function decrease 1e-6,
    /// tCG `kappa = 0.1`, `theta = 0.5`, at most 500 iterations.
    pub rtr: rtr::Settings,
    /// Certificate tolerance `eta`: certified when `lambda_min(S) >= -eta`. Default 1e-3.
    pub min_eig_tol: f64,
    /// Maximum inverse iterations for the minimum eigenpair. Default 100.
    pub max_eig_iterations: usize,
    /// Use SE-Sync's regularized-Cholesky preconditioner (`L(G~rho) + lambda_max/1e6 I`, or `M + ...`
    /// for the explicit form). Default true.
    pub precondition: bool,
    /// Wall-clock limit for the whole staircase, seconds. Default none.
    pub time_limit: Option<f64>,
    /// Relative gap between the rounded cost and the certified SDP value below which the relaxation is
    /// called exact (the estimate certified). Default 1e-6.
    pub exactness_tol: f64,
}

impl Default for SyncSettings {
    fn default() -> Self {
        SyncSettings {
            r0: 5,
            rmax: 10,
            rtr: rtr::Settings {
                grad_tol: 1e-2,
                rel_decrease_tol: Some(1e-6),
                kappa: 0.1,
                theta: 0.5,
                max_iterations: 500,
                ..Default::default()
            },
            min_eig_tol: 1e-3,
            max_eig_iterations: 100,
            precondition: true,
            time_limit: None,
            exactness_tol: 1e-6,
        }
    }
}

/// How the staircase ended (SE-Sync's outcome names).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// Certified global optimum of the relaxation (and of the MLE when the rounding is exact).
    GlobalOpt,
    /// Not certified at `rmax`.
    MaxRank,
    /// No descent from the saddle along the computed eigenvector (eigenvalue too imprecise).
    EigImprecision,
    /// The time limit elapsed.
    ElapsedTime,
}

impl Outcome {
    /// Short machine-readable name.
    pub fn name(&self) -> &'static str {
        match self {
            Outcome::GlobalOpt => "global_opt",
            Outcome::MaxRank => "max_rank",
            Outcome::EigImprecision => "eig_imprecision",
            Outcome::ElapsedTime => "elapsed_time",
        }
    }
}

/// Wall time of each phase, seconds.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TimeSplit {
    /// Building the data matrices and factorizations.
    pub data: f64,
    /// Chordal initialization.
    pub init: f64,
    /// The Riemannian optimizations of the staircase.
    pub staircase: f64,
    /// Certification (factorizations and inverse iterations).
    pub certification: f64,
    /// Rounding and translation recovery.
    pub rounding: f64,
    /// Everything.
    pub total: f64,
}

/// Result of a staircase run.
#[derive(Clone, Debug)]
pub struct SyncResult {
    /// The estimate (rounded rotations, optimal translations), anchor at its input pose.
    pub poses: Vec<Pose2>,
    /// How the run ended.
    pub outcome: Outcome,
    /// `true` when the SDP optimum is certified ([`Outcome::GlobalOpt`]) *and* the relaxation is exact:
    /// the rounded estimate's cost is within [`SyncSettings::exactness_tol`] (relative) of the SDP
    /// value, so the estimate is a certified global minimizer of the isotropic MLE.
    pub certified: bool,
    /// Estimate of `lambda_min(Q - Lambda(Y))` at the final rank.
    pub lambda_min: f64,
    /// Final rank.
    pub rank: usize,
    /// `F(Y) = tr(Q Y^T Y)` at the final rank: the SDP optimum when certified.
    pub sdp_value: f64,
    /// SE-Sync cost of the rounded estimate.
    pub rounded_cost: f64,
    /// Lower bound on the MLE cost: the SDP value when certified (as SE-Sync reports it), otherwise the
    /// dual bound `F(Y) + 2n lambda_min` (valid for an exact `lambda_min`).
    pub lower_bound: f64,
    /// `(rounded_cost - lower_bound) / lower_bound`: relative suboptimality bound of the estimate.
    pub relative_gap: f64,
    /// Total trust-region iterations over all ranks.
    pub iterations: usize,
    /// Total tCG iterations.
    pub inner_iterations: usize,
    /// Per-rank trust-region histories (cost and gradient norm per iteration).
    pub histories: Vec<(usize, Vec<rtr::IterInfo>)>,
    /// Phase timings.
    pub time: TimeSplit,
}

/// The preconditioner factor of SE-Sync's `RegularizedCholesky` option.
fn preconditioner(data: &SyncData, form: Formulation) -> Result<SpdFactor, GraphError> {
    match form {
        Formulation::Simplified => {
            let delta = data.lambda_max_bound(true) / 1e6;
            let mut v = data.pattern2.values();
            for (e, &(slot, transposed)) in data.edges.iter().zip(&data.slots2) {
                v.add(e.i, &(Matrix2::identity() * e.kappa));
                v.add(e.j, &(Matrix2::identity() * e.kappa));
                let b = -e.kappa * e.rot;
                v.add(slot, &if transposed { b.transpose() } else { b });
            }
            for i in 0..data.n {
                v.add(i, &(Matrix2::identity() * delta));
            }
            data.pattern2.factor(&v).map_err(GraphError::LinearAlgebra)
        }
        Formulation::Explicit => {
            let delta = data.lambda_max_bound(false) / 1e6;
            let mut v = data.pattern3.values();
            for (e, &(slot, transposed)) in data.edges.iter().zip(&data.slots3) {
                let (ii, ij, jj) = SyncData::m_blocks(e);
                v.add(e.i, &ii);
                v.add(e.j, &jj);
                v.add(slot, &if transposed { ij.transpose() } else { ij });
            }
            for i in 0..data.n {
                v.add(i, &(nalgebra::Matrix3::identity() * delta));
            }
            data.pattern3.factor(&v).map_err(GraphError::LinearAlgebra)
        }
    }
}

/// Initial rank-`r` iterate from poses: `Y_i = [R_i; 0]` (and `t_i` padded for the explicit form).
fn lift(poses: &[Pose2], form: Formulation, r: usize) -> Vec<f64> {
    let w = if form == Formulation::Simplified {
        2
    } else {
        3
    };
    let mut y = vec![0.0; r * w * poses.len()];
    for (i, p) in poses.iter().enumerate() {
        let (s, c) = p.theta.sin_cos();
        let base = w * i * r;
        let o = if form == Formulation::Explicit {
            y[base] = p.x;
            y[base + 1] = p.y;
            r
        } else {
            0
        };
        y[base + o] = c;
        y[base + o + 1] = s;
        y[base + o + r] = -s;
        y[base + o + r + 1] = c;
    }
    y
}

/// Adds a zero row to an `r x ncols` column-major matrix.
fn add_row(y: &[f64], r: usize) -> Vec<f64> {
    let ncols = y.len() / r;
    let mut z = vec![0.0; (r + 1) * ncols];
    for k in 0..ncols {
        z[k * (r + 1)..k * (r + 1) + r].copy_from_slice(&y[k * r..(k + 1) * r]);
    }
    z
}

/// SE-Sync's `round_solution`: the rank-2 truncated SVD `Sigma_2 V_2^T` of the rotation columns of `Y`,
/// reflected if fewer than half of its blocks have positive determinant, each block projected to SO(2).
pub fn round_solution(problem: &StiefelProblem, y: &[f64]) -> Vec<Matrix2<f64>> {
    let (r, n) = (problem.r, problem.data.n);
    let (w, o) = problem.layout();
    let col = |i: usize, k: usize| &y[(w * i + o + k) * r..(w * i + o + k + 1) * r];
    // Gram matrix G = Y_R Y_R^T (r x r); its top-2 eigenvectors give the left singular vectors.
    let mut g = DMatrix::<f64>::zeros(r, r);
    for i in 0..n {
        for k in 0..2 {
            let c = col(i, k);
            for a in 0..r {
                for b in 0..r {
                    g[(a, b)] += c[a] * c[b];
                }
            }
        }
    }
    let eig = g.symmetric_eigen();
    let mut idx: Vec<usize> = (0..r).collect();
    idx.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let u0 = eig.eigenvectors.column(idx[0]).into_owned();
    let u1 = eig.eigenvectors.column(idx[1]).into_owned();
    let mut blocks: Vec<Matrix2<f64>> = (0..n)
        .map(|i| {
            let (c0, c1) = (col(i, 0), col(i, 1));
            let dot = |u: &nalgebra::DVector<f64>, c: &[f64]| -> f64 {
                (0..r).map(|k| u[k] * c[k]).sum()
            };
            Matrix2::new(dot(&u0, c0), dot(&u0, c1), dot(&u1, c0), dot(&u1, c1))
        })
        .collect();
    let positive = blocks.iter().filter(|b| b.determinant() > 0.0).count();
    if 2 * positive < n {
        for b in blocks.iter_mut() {
            b[(1, 0)] = -b[(1, 0)];
            b[(1, 1)] = -b[(1, 1)];
        }
    }
    blocks
        .iter()
        .map(|b| {
            // Nearest rotation (polar factor with positive determinant) of a 2x2 matrix.
            let a = (b[(1, 0)] - b[(0, 1)]).atan2(b[(0, 0)] + b[(1, 1)]);
            let (s, c) = a.sin_cos();
            Matrix2::new(c, -s, s, c)
        })
        .collect()
}

/// Runs the Riemannian staircase from the chordal initialization.
pub fn solve(
    graph: &PoseGraph,
    form: Formulation,
    settings: &SyncSettings,
) -> Result<SyncResult, SyncError> {
    settings.rtr.validate()?;
    if let Some(t) = settings.time_limit
        && (t.is_nan() || t <= 0.0)
    {
        return Err(SyncError::Invalid(format!("time_limit = {t}: must be > 0")));
    }
    if settings.r0 < 2 || settings.rmax < settings.r0 {
        return Err(SyncError::Invalid(format!(
            "need 2 <= r0 <= rmax, got r0 = {}, rmax = {}",
            settings.r0, settings.rmax
        )));
    }
    let start = Instant::now();
    let mut time = TimeSplit::default();
    let data = SyncData::new(graph)?;
    let precon = if settings.precondition {
        Some(preconditioner(&data, form)?)
    } else {
        None
    };
    time.data = start.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let init = posegraph::chordal_initialization(graph)?;
    time.init = t0.elapsed().as_secs_f64();
    let init_gauge: Vec<Pose2> = {
        let a = init[graph.anchor()].inverse();
        init.iter().map(|p| a.compose(p)).collect()
    };
    let mut r = settings.r0;
    let mut y = lift(&init_gauge, form, r);
    let mut histories = Vec::new();
    let (mut iterations, mut inner) = (0, 0);
    let (outcome, cert, problem_r) = loop {
        let mut problem = StiefelProblem::new(&data, form, r, precon.as_ref());
        let mut rs = settings.rtr.clone();
        if let Some(limit) = settings.time_limit {
            rs.time_limit = Some((limit - start.elapsed().as_secs_f64()).max(1e-3));
        }
        let t = Instant::now();
        let report = rtr::solve(&mut problem, y.clone(), &rs, &mut rtr::Silent)?;
        time.staircase += t.elapsed().as_secs_f64();
        iterations += report.iterations;
        inner += report.inner_iterations;
        y = report.x;
        histories.push((r, report.history));
        let t = Instant::now();
        let cert = certify::verify_solution(
            &problem,
            &y,
            settings.min_eig_tol,
            settings.max_eig_iterations,
        );
        time.certification += t.elapsed().as_secs_f64();
        if cert.certified {
            break (Outcome::GlobalOpt, cert, r);
        }
        if settings
            .time_limit
            .is_some_and(|l| start.elapsed().as_secs_f64() >= l)
        {
            break (Outcome::ElapsedTime, cert, r);
        }
        if r >= settings.rmax {
            break (Outcome::MaxRank, cert, r);
        }
        // Escape the saddle along the negative-curvature direction at rank r + 1 (SE-Sync Alg. 3).
        let t = Instant::now();
        let escaped = escape(&data, form, &y, r, &cert, settings, precon.as_ref());
        time.staircase += t.elapsed().as_secs_f64();
        match escaped {
            Some(y_next) => {
                y = y_next;
                r += 1;
            }
            None => break (Outcome::EigImprecision, cert, r),
        }
    };
    let t = Instant::now();
    let problem = StiefelProblem::new(&data, form, problem_r, None);
    let sdp_value = {
        let mut tmp = vec![0.0; y.len()];
        problem.data_product(&y, &mut tmp)
    };
    let rotations = round_solution(&problem, &y);
    let translations = data.recover_translations(&rotations);
    let rounded_cost = data.pose_cost(&rotations, &translations);
    let lower_bound = if outcome == Outcome::GlobalOpt {
        sdp_value
    } else {
        sdp_value + 2.0 * data.n as f64 * cert.lambda_min.min(0.0)
    };
    let relative_gap = (rounded_cost - lower_bound) / lower_bound.abs().max(f64::MIN_POSITIVE);
    let poses = to_poses(graph, &rotations, &translations);
    time.rounding = t.elapsed().as_secs_f64();
    time.total = start.elapsed().as_secs_f64();
    Ok(SyncResult {
        poses,
        outcome,
        certified: outcome == Outcome::GlobalOpt && relative_gap <= settings.exactness_tol,
        lambda_min: cert.lambda_min,
        rank: problem_r,
        sdp_value,
        rounded_cost,
        lower_bound,
        relative_gap,
        iterations,
        inner_iterations: inner,
        histories,
        time,
    })
}

/// Line search along the lifted eigenvector: the first step (halving from 1) that decreases the cost
/// and leaves a gradient above the tolerance (so the next trust-region run does not stop at once).
fn escape(
    data: &SyncData,
    form: Formulation,
    y: &[f64],
    r: usize,
    cert: &certify::Certificate,
    settings: &SyncSettings,
    precon: Option<&SpdFactor>,
) -> Option<Vec<f64>> {
    use rtr::Problem;
    if !cert.lambda_min.is_finite() || cert.lambda_min >= 0.0 {
        return None;
    }
    let y_plus = add_row(y, r);
    let mut p = StiefelProblem::new(data, form, r + 1, precon);
    let ncols = p.ncols();
    let mut dir = vec![0.0; y_plus.len()];
    let (w, o) = p.layout();
    for i in 0..data.n {
        if form == Formulation::Explicit {
            dir[(w * i) * (r + 1) + r] = cert.eigvec_trans[i];
        }
        for k in 0..2 {
            dir[(w * i + o + k) * (r + 1) + r] = cert.eigvec_rot[2 * i + k];
        }
    }
    debug_assert_eq!(dir.len(), ncols * (r + 1));
    let f0 = p.cost(&y_plus);
    let mut grad = vec![0.0; y_plus.len()];
    let mut alpha = 1.0;
    while alpha > 1e-10 {
        let step: Vec<f64> = dir.iter().map(|d| alpha * d).collect();
        let cand = p.retract(&y_plus, &step);
        let f = p.linearize(&cand, &mut grad);
        let gnorm = grad.iter().map(|g| g * g).sum::<f64>().sqrt();
        if f < f0 && gnorm > settings.rtr.grad_tol {
            return Some(cand);
        }
        alpha *= 0.5;
    }
    None
}

/// Poses from rotation blocks and translations, the anchor moved to its input pose.
fn to_poses(
    graph: &PoseGraph,
    rotations: &[Matrix2<f64>],
    translations: &[Vector2<f64>],
) -> Vec<Pose2> {
    let raw: Vec<Pose2> = rotations
        .iter()
        .zip(translations)
        .map(|(r, t)| Pose2::new(t[0], t[1], r[(1, 0)].atan2(r[(0, 0)])))
        .collect();
    let a = graph.anchor();
    let g = graph.vertices[a].pose.compose(&raw[a].inverse());
    raw.iter().map(|p| g.compose(p)).collect()
}

#[cfg(test)]
mod tests;
