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

/// `$s.$m::<R>(args)` with the rank `$r` a compile-time constant `R` for the polish's and the
/// staircase's usual ranks (2, 5, 6: the loops over a block's `r` entries unrolled), `R = 0` (the
/// rank at run time) for the others. Each method takes `R` as `if R > 0 { R } else { rank }`.
macro_rules! by_rank {
    ($r:expr, $s:ident.$m:ident($($a:expr),*)) => {
        match $r {
            2 => $s.$m::<2>($($a),*),
            5 => $s.$m::<5>($($a),*),
            6 => $s.$m::<6>($($a),*),
            _ => $s.$m::<0>($($a),*),
        }
    };
}

pub mod certify;
pub mod complex;
pub mod data;
pub mod problem;
pub mod sdp;

pub use data::{Preconditioner, SyncData, isotropic_cost, isotropic_weights};
pub use problem::{Formulation, StiefelProblem};

use nalgebra::{DMatrix, Matrix2, Vector2};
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
    /// Relative tolerance of the certificate: the estimate is certified when its cost is within
    /// `max(exactness_tol |cost|, abs tolerance)` of the rigorous lower bound. Default 1e-6.
    pub exactness_tol: f64,
    /// Absolute tolerance of the certificate, in units of `information_scale * n` (the graph's
    /// [`PoseGraph::information_scale`] times the number of poses): a bound gap of `2n sigma` with
    /// `sigma ~ 1e-14 information_scale` (the rounding level of the certificate matrix) is then
    /// inside it, so zero-residual problems certify; on the published trials it is 1e-7 to 1e-3,
    /// far below the relative tolerance. Default 1e-12.
    pub certify_abs_tol: f64,
    /// Scale the absolute tolerances (`rtr.grad_tol`, `min_eig_tol`, the radii) to the data
    /// ([`rtr::DataScale`]), so that multiplying every information matrix by a constant gives the same
    /// estimate and decision. Default true (a no-op on every published trial).
    pub scale_tolerances: bool,
    /// Refine the rounded estimate by a local trust-region solve of the isotropic objective (the
    /// rank-2 problem, i.e. `SO(2)^n` with optimal translations), kept when it lowers the cost, so the
    /// output is a first-order critical point. Default true; `false` reproduces SE-Sync C++'s output.
    pub polish: bool,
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
            certify_abs_tol: 1e-12,
            scale_tolerances: true,
            polish: true,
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
    /// [`rtr::request_stop`] was called (Ctrl-C in `pgo solve`): the current iterate is rounded.
    Interrupted,
}

impl Outcome {
    /// Short machine-readable name.
    pub fn name(&self) -> &'static str {
        match self {
            Outcome::GlobalOpt => "global_opt",
            Outcome::MaxRank => "max_rank",
            Outcome::EigImprecision => "eig_imprecision",
            Outcome::ElapsedTime => "elapsed_time",
            Outcome::Interrupted => "interrupted",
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
    /// The estimate (rounded, then polished when that lowered the cost), anchor at its input pose.
    pub poses: Vec<Pose2>,
    /// The rounded estimate before polish (SE-Sync C++'s output).
    pub rounded_poses: Vec<Pose2>,
    /// How the staircase ended.
    pub outcome: Outcome,
    /// `true` when the estimate is a certified global minimizer of the isotropic objective: its cost
    /// is within `max(exactness_tol |cost|, certify_abs_tol information_scale n)` of
    /// [`SyncResult::lower_bound`], a bound weak duality guarantees.
    pub certified: bool,
    /// The relaxation (SDP) was solved: `lambda_min(S) >= -eta` at the final rank
    /// ([`Outcome::GlobalOpt`]).
    pub relaxation_solved: bool,
    /// The relaxation was solved and is exact here: the estimate attains the SDP value (within the
    /// certificate's tolerance). `relaxation_solved && !relaxation_exact` is a relaxation that is not
    /// tight for this instance (its optimum has rank above 2).
    pub relaxation_exact: bool,
    /// Estimate of `lambda_min(Q - Lambda(Y))` at the final rank (a Rayleigh quotient).
    pub lambda_min: f64,
    /// A guaranteed lower estimate of `lambda_min(Q - Lambda(Y))` (see [`certify`]).
    pub lambda_min_lower: f64,
    /// Final rank.
    pub rank: usize,
    /// `F(Y) = tr(Q Y^T Y)` at the final rank: the SDP optimum when the relaxation was solved.
    pub sdp_value: f64,
    /// SE-Sync cost of the rounded estimate.
    pub rounded_cost: f64,
    /// SE-Sync cost of the polished estimate (`None` without polish).
    pub polished_cost: Option<f64>,
    /// SE-Sync cost of the returned estimate.
    pub cost: f64,
    /// Rigorous lower bound on the isotropic objective over all poses (weak duality, see
    /// [`certify`]): `F(Y) + 2n min(0, lambda_min_lower)`.
    pub lower_bound: f64,
    /// `(cost - lower_bound) / max(|cost|, abs tolerance)`: relative suboptimality bound of the
    /// estimate.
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

/// The preconditioner factor of SE-Sync's `RegularizedCholesky` option: `L(G~rho) + delta I`
/// (simplified form; [`SyncData::connection_laplacian_preconditioner`], in complex form from
/// [`data::COMPLEX_PRECONDITIONER_MIN_VERTICES`] vertices) or
/// `M + delta I` (explicit form), `delta = lambda_max / 1e6`.
pub(crate) fn preconditioner(
    data: &SyncData,
    form: Formulation,
) -> Result<Preconditioner, GraphError> {
    match form {
        Formulation::Simplified => {
            let complex = data.n >= data::COMPLEX_PRECONDITIONER_MIN_VERTICES;
            data.connection_laplacian_preconditioner(1.0, false, complex)
        }
        Formulation::Explicit => {
            let delta = data.lambda_max_bound(false) / 1e6;
            let p3 = data.pattern3()?;
            let mut v = p3.pattern.values();
            for (e, &(slot, transposed)) in data.edges.iter().zip(&p3.slots) {
                let (ii, ij, jj) = SyncData::m_blocks(e);
                v.add(e.i, &ii);
                v.add(e.j, &jj);
                v.add(slot, &if transposed { ij.transpose() } else { ij });
            }
            for i in 0..data.n {
                v.add(i, &(nalgebra::Matrix3::identity() * delta));
            }
            let f = p3.pattern.factor(&v).map_err(GraphError::LinearAlgebra)?;
            Ok(Preconditioner::Real(f))
        }
    }
}

/// Initial rank-`r` iterate from poses: `Y_i = [R_i; 0]` (and `t_i` padded for the explicit form).
pub(crate) fn lift(poses: &[Pose2], form: Formulation, r: usize) -> Vec<f64> {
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
    // The data's scale, judged at the chordal initialization.
    let scale = graph.data_scale(rtr::Problem::cost(
        &mut StiefelProblem::new(&data, form, r, None),
        &y,
    ));
    let eta = if settings.scale_tolerances {
        scale.eig_tol(settings.min_eig_tol)
    } else {
        settings.min_eig_tol
    };
    let mut histories = Vec::new();
    let (mut iterations, mut inner) = (0, 0);
    let mut rs = settings.rtr.clone();
    if settings.scale_tolerances {
        rs.data_scale = Some(scale);
    }
    let (outcome, cert, problem_r) = loop {
        let mut problem = StiefelProblem::new(&data, form, r, precon.as_ref());
        if let Some(limit) = settings.time_limit {
            rs.time_limit = Some((limit - start.elapsed().as_secs_f64()).max(1e-3));
        }
        let t = Instant::now();
        let report = rtr::solve(&mut problem, y.clone(), &rs, &mut rtr::Silent)?;
        time.staircase += t.elapsed().as_secs_f64();
        let grad_tol = report.grad_tol;
        iterations += report.iterations;
        inner += report.inner_iterations;
        y = report.x;
        histories.push((r, report.history));
        let t = Instant::now();
        let cert = certify::verify_solution(&problem, &y, eta, settings.max_eig_iterations);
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
        if rtr::stop_requested() {
            break (Outcome::Interrupted, cert, r);
        }
        if r >= settings.rmax {
            break (Outcome::MaxRank, cert, r);
        }
        // Escape the saddle along the negative-curvature direction at rank r + 1 (SE-Sync Alg. 3).
        let t = Instant::now();
        let escaped = escape(&data, form, &y, r, &cert, grad_tol, precon.as_ref());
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
    let mut sdp_value =
        rtr::Problem::cost(&mut StiefelProblem::new(&data, form, problem_r, None), &y);
    let rotations = round_solution(&problem, &y);
    let simplified = precon.as_ref().filter(|_| form == Formulation::Simplified);
    let finish = finish_estimate(&data, graph, rotations, settings, &rs, simplified)?;
    time.rounding = t.elapsed().as_secs_f64();
    // The certificate of the estimate, from the rotation part of Y in the simplified form (for
    // Cartan-Sync's explicit form too: its multipliers then satisfy tr(Lambda) = F(Y_R) exactly,
    // and eliminating the translations can only lower the bound's F).
    let t = Instant::now();
    let mut y_r = rotation_part(&y, form, problem_r, data.n);
    let simple = StiefelProblem::new(&data, Formulation::Simplified, problem_r, None);
    let mut cert = if form == Formulation::Simplified {
        cert
    } else {
        certify::verify_solution(&simple, &y_r, eta, settings.max_eig_iterations)
    };
    let bound_at = |y_r: &[f64], estimate: f64| {
        let trace: f64 = simple.lambda_blocks(y_r).iter().map(|l| l.trace()).sum();
        let enough = bound_precision(settings, trace, &scale, data.n, 2.0 * data.n as f64);
        let (lo, _) = certify::certificate_lower_bound(
            &simple,
            y_r,
            estimate,
            scale.information_scale,
            enough,
        );
        (trace, lo)
    };
    let (mut trace_lambda, mut lambda_min_lower) = bound_at(&y_r, cert.lambda_min);
    let certification = |trace_lambda: f64, lambda_lo: f64, sdp_value: f64| {
        Certification::new(
            &finish,
            trace_lambda,
            sdp_value,
            lambda_lo,
            2.0 * data.n as f64,
            outcome == Outcome::GlobalOpt,
            data.n,
            &scale,
            settings,
        )
    };
    let mut c = certification(trace_lambda, lambda_min_lower, sdp_value);
    time.certification += t.elapsed().as_secs_f64();
    if c.relaxation_exact && !c.certified {
        // The estimate attains F(Y), but Y is an inexact critical point (the rank-r run stopped on
        // its relative decrease), so S has a small negative eigenvalue that loosens the bound:
        // refine Y_R at the same rank (simplified form), stopped on the gradient tolerance or a
        // relative decrease of 1e-12 (the gradient's rounding floor), then bound again.
        let t = Instant::now();
        let built;
        let simple_precon = match simplified {
            Some(p) => Some(p),
            None if settings.precondition => {
                built = preconditioner(&data, Formulation::Simplified)?;
                Some(&built)
            }
            None => None,
        };
        let mut p = StiefelProblem::new(&data, Formulation::Simplified, problem_r, simple_precon);
        let mut s = rs.clone();
        s.rel_decrease_tol = Some(1e-12);
        let report = rtr::solve(&mut p, y_r.clone(), &s, &mut rtr::Silent)?;
        iterations += report.iterations;
        inner += report.inner_iterations;
        y_r = report.x;
        sdp_value = report.cost;
        cert = certify::verify_solution(&simple, &y_r, eta, settings.max_eig_iterations);
        time.staircase += t.elapsed().as_secs_f64();
        let t = Instant::now();
        (trace_lambda, lambda_min_lower) = bound_at(&y_r, cert.lambda_min);
        c = certification(trace_lambda, lambda_min_lower, sdp_value);
        time.certification += t.elapsed().as_secs_f64();
    }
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
        rank: problem_r,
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

/// The estimate from rounded rotations: optimal translations, then (with [`SyncSettings::polish`])
/// the local solve of the isotropic objective from there, kept when it lowers the cost.
pub(crate) struct Finished {
    pub(crate) poses: Vec<Pose2>,
    pub(crate) rounded_poses: Vec<Pose2>,
    pub(crate) rounded_cost: f64,
    pub(crate) polished_cost: Option<f64>,
    pub(crate) cost: f64,
}

/// `precon`: SE-Sync's preconditioner of the simplified form if already built (else the polish
/// builds it when preconditioning is on).
pub(crate) fn finish_estimate(
    data: &SyncData,
    graph: &PoseGraph,
    rotations: Vec<Matrix2<f64>>,
    settings: &SyncSettings,
    rs: &rtr::Settings,
    precon: Option<&Preconditioner>,
) -> Result<Finished, SyncError> {
    let translations = data.recover_translations(&rotations);
    let rounded_cost = data.pose_cost(&rotations, &translations);
    let rounded_poses = to_poses(graph, &rotations, &translations);
    let mut out = Finished {
        poses: rounded_poses.clone(),
        rounded_poses,
        rounded_cost,
        polished_cost: None,
        cost: rounded_cost,
    };
    let built;
    let precon = match precon {
        Some(p) => Some(p),
        None if settings.polish && settings.precondition => {
            built = preconditioner(data, Formulation::Simplified)?;
            Some(&built)
        }
        None => None,
    };
    if settings.polish
        && let Some((rot, cost)) = polish(data, &rotations, rs, precon)?
    {
        out.polished_cost = Some(cost);
        if cost < rounded_cost {
            let t = data.recover_translations(&rot);
            out.poses = to_poses(graph, &rot, &t);
            out.cost = cost;
        }
    }
    Ok(out)
}

/// Polished rotations and their cost.
type Polished = (Vec<Matrix2<f64>>, f64);

/// The local solve of the polish: SE-Sync's problem at rank 2 (`St(2, 2)^n` with the translations
/// eliminated, whose component of `SO(2)^n` holds the rounded rotations) by the shared trust region
/// with SE-Sync's preconditioner, stopped on the (scaled) gradient tolerance or when an accepted step
/// changes the cost by less than 1e-12 of it: the gradient of the eliminated form has a rounding
/// floor (measured: 0.04 on city10000_1, whose information is 1e5) that can lie above the tolerance.
/// (Measured alternatives, slower on city10000_1: the complex rank-1 form, 0.35 s; the explicit
/// rank-2 form with `M + delta I`, 0.27 s, 9-25 tCG steps per iteration.) Returns the rotations and
/// their cost, or `None` if a block left SO(2) (it cannot continuously; the guard is for rounding).
fn polish(
    data: &SyncData,
    rotations: &[Matrix2<f64>],
    rs: &rtr::Settings,
    precon: Option<&Preconditioner>,
) -> Result<Option<Polished>, SyncError> {
    let poses: Vec<Pose2> = rotations
        .iter()
        .map(|r| Pose2::new(0.0, 0.0, r[(1, 0)].atan2(r[(0, 0)])))
        .collect();
    let y0 = lift(&poses, Formulation::Simplified, 2);
    let mut problem = StiefelProblem::new(data, Formulation::Simplified, 2, precon);
    let mut s = rs.clone();
    s.rel_decrease_tol = Some(1e-12);
    s.time_limit = None;
    let y = rtr::solve(&mut problem, y0, &s, &mut rtr::Silent)?.x;
    let mut out = Vec::with_capacity(data.n);
    for i in 0..data.n {
        let b = Matrix2::new(y[4 * i], y[4 * i + 2], y[4 * i + 1], y[4 * i + 3]);
        if b.determinant() <= 0.0 {
            return Ok(None);
        }
        let a = (b[(1, 0)] - b[(0, 1)]).atan2(b[(0, 0)] + b[(1, 1)]);
        let (sn, cs) = a.sin_cos();
        out.push(Matrix2::new(cs, -sn, sn, cs));
    }
    let t = data.recover_translations(&out);
    let cost = data.pose_cost(&out, &t);
    Ok(cost.is_finite().then_some((out, cost)))
}

/// The eigenvalue precision the bound needs: shifts below 1% of the certificate's tolerance (at cost
/// `f`) over the trace of `Z` cannot change the decision.
pub(crate) fn bound_precision(
    settings: &SyncSettings,
    f: f64,
    scale: &rtr::DataScale,
    n: usize,
    trace_z: f64,
) -> f64 {
    let tol = (settings.exactness_tol * f.abs())
        .max(settings.certify_abs_tol * scale.information_scale * n as f64);
    0.01 * tol / trace_z
}

/// The rotation columns of a rank-`r` iterate, in the simplified layout (two columns per vertex).
fn rotation_part(y: &[f64], form: Formulation, r: usize, n: usize) -> Vec<f64> {
    match form {
        Formulation::Simplified => y.to_vec(),
        Formulation::Explicit => (0..n)
            .flat_map(|i| y[(3 * i + 1) * r..(3 * i + 3) * r].iter().copied())
            .collect(),
    }
}

/// The certificate of an estimate: the rigorous lower bound and what it decides.
pub(crate) struct Certification {
    pub(crate) lower_bound: f64,
    pub(crate) relative_gap: f64,
    pub(crate) certified: bool,
    pub(crate) relaxation_exact: bool,
}

impl Certification {
    /// `lower_bound = tr(Lambda) + trace_z min(0, lambda_lo)` with `trace_z` the trace of every
    /// feasible `Z` (`2n` for SE-Sync's real relaxation, `n` for the complex one; [`certify`]);
    /// `certified` when the estimate's cost is within the tolerance of it; `relaxation_exact` when
    /// it attains the relaxation's value `sdp_value`.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn new(
        finish: &Finished,
        trace_lambda: f64,
        sdp_value: f64,
        lambda_lo: f64,
        trace_z: f64,
        relaxation_solved: bool,
        n: usize,
        scale: &rtr::DataScale,
        settings: &SyncSettings,
    ) -> Self {
        let lower_bound = trace_lambda + trace_z * lambda_lo.min(0.0);
        let abs_tol = settings.certify_abs_tol * scale.information_scale * n as f64;
        let tol = (settings.exactness_tol * finish.cost.abs()).max(abs_tol);
        let gap = finish.cost - lower_bound;
        let within = |v: f64| v.is_finite() && v <= tol;
        Certification {
            lower_bound,
            relative_gap: gap / finish.cost.abs().max(abs_tol).max(f64::MIN_POSITIVE),
            certified: within(gap),
            relaxation_exact: relaxation_solved && within(finish.cost - sdp_value),
        }
    }
}

/// The escape from a saddle at rank `r` of the real staircase: the minimum eigenvector lifted into a
/// new row, then [`escape_along`].
fn escape(
    data: &SyncData,
    form: Formulation,
    y: &[f64],
    r: usize,
    cert: &certify::Certificate,
    grad_tol: f64,
    precon: Option<&Preconditioner>,
) -> Option<Vec<f64>> {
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
    escape_along(&mut p, &y_plus, &dir, grad_tol)
}

/// SE-Sync's escape line search (Algorithm 3), for any of the staircases: from `y_plus` (the
/// critical point lifted by a zero row) along `dir` (the minimum eigenvector in the new row), the
/// first step, halving from 1, that lowers the cost and leaves a gradient above `grad_tol` (so the
/// next trust-region run does not stop at once).
pub(crate) fn escape_along<P: rtr::Problem<Point = Vec<f64>>>(
    p: &mut P,
    y_plus: &Vec<f64>,
    dir: &[f64],
    grad_tol: f64,
) -> Option<Vec<f64>> {
    let f0 = p.cost(y_plus);
    let mut grad = vec![0.0; y_plus.len()];
    let mut alpha = 1.0;
    while alpha > 1e-10 {
        let step: Vec<f64> = dir.iter().map(|d| alpha * d).collect();
        let cand = p.retract(y_plus, &step);
        let f = p.linearize(&cand, &mut grad);
        let gnorm = grad.iter().map(|g| g * g).sum::<f64>().sqrt();
        if f < f0 && gnorm > grad_tol {
            return Some(cand);
        }
        alpha *= 0.5;
    }
    None
}

/// Poses from rotation blocks and translations, the anchor moved to its input pose.
pub(crate) fn to_poses(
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
