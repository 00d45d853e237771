//! Anisotropic SE(2) Gauss-Newton / Levenberg-Marquardt for planar PGO: what a GTSAM, g2o or Ceres user
//! runs, with the full 3x3 information, on the same Lie-theoretic objective as PUDQ-RTR.
//!
//! # Objective
//! `F(X) = 1/2 sum_(i,j) e_ij^T Omega_ij e_ij`, `e_ij = Log_SE(2)(z_ij^-1 x_i^-1 x_j)` in
//! `(rho_x, rho_y, theta)` order (GTSAM's `BetweenFactor<Pose2>`). Under the `se2` reading this is
//! *exactly* PUDQ-RTR's objective: the PUDQ tangent residual is `1/2 B Log_SE(2)` (eq. 89) and its
//! information `4 B Omega B^T` (eq. 91), so both costs are the same number (a test checks it). The
//! `euclidean` reading converts the stored matrix as PUDQ-RTR does (eq. 86 at the measurement heading,
//! then back to se(2) by eq. 91); `isotropic` uses SE-Sync's weights `diag(tau, tau, 2 kappa)` (the
//! rotation weight doubled because `kappa ||R_j - R_i R~||_F^2 ~ 2 kappa dtheta^2`).
//!
//! # Why SE(2) rather than the PUDQ group
//! An independent parameterization makes the comparison with PUDQ-RTR a genuine cross-check of the
//! objective, and it is what the libraries users compare against do.
//!
//! # Method
//! Right perturbations `x (+) d = x Exp(d)`; Jacobians `de/dd_j = J_r^-1(e)` and
//! `de/dd_i = -J_r^-1(e) Ad(T_ij^-1)`, `T_ij = x_i^-1 x_j` (checked by central differences). Normal
//! equations over the non-anchor poses, `(H + lambda D) d = -g` with `D = diag(H)` (Marquardt scaling,
//! as Ceres), solved by faer's sparse Cholesky whose symbolic analysis (AMD ordering) is done once and
//! reused every iteration, or on large maps ([`LinearSolver::Auto`]) by CG preconditioned with a
//! smoothed-aggregation multigrid V-cycle, stopped early (inexact LM: 10^6 poses 207 -> 80 s, see
//! README). The damping follows Nielsen (1999): on an accepted step
//! `lambda *= max(1/3, 1 - (2 rho - 1)^3)`, `nu = 2`; on a rejected one `lambda *= nu`, `nu *= 2`.
//! Gauss-Newton is `lambda = 0` with every step taken.
#![warn(missing_docs)]

use nalgebra::{Matrix2, Matrix3, Vector3};
use posegraph::amg::{Amg, AmgSettings, CgError, EdgeSlots, SymBsr, pcg};
use posegraph::sparse::{BlockPattern, BlockPatternBuilder, BlockValues, SpdFactor};
use posegraph::{GraphError, PoseGraph};
use pudq::{Pose2, euclidean_to_pudq_info, pudq_to_se2_info};
use std::time::Instant;
use thiserror::Error;

/// How the stored information is read.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Weights {
    /// se(2) Lie-algebra information (the default, as PUDQ-RTR's `se2`).
    Se2,
    /// Euclidean error-vector information converted as PUDQ-RTR's `euclidean`.
    Euclidean,
    /// SE-Sync's isotropic weights `diag(tau, tau, 2 kappa)`.
    Isotropic,
}

/// Gauss-Newton or Levenberg-Marquardt.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Method {
    /// Levenberg-Marquardt with Nielsen's damping update.
    #[value(name = "lm")]
    LevenbergMarquardt,
    /// Undamped Gauss-Newton.
    #[value(name = "gn")]
    GaussNewton,
}

impl Method {
    /// The CLI name.
    pub fn name(&self) -> &'static str {
        match self {
            Method::LevenbergMarquardt => "lm",
            Method::GaussNewton => "gn",
        }
    }
}

impl Weights {
    /// The CLI name.
    pub fn name(&self) -> &'static str {
        match self {
            Weights::Se2 => "se2",
            Weights::Euclidean => "euclidean",
            Weights::Isotropic => "isotropic",
        }
    }
}

/// Settings.
#[derive(Clone, Debug, PartialEq)]
pub struct LmSettings {
    /// Method. Default: Levenberg-Marquardt.
    pub method: Method,
    /// Information reading. Default: se2.
    pub weights: Weights,
    /// Stop when the gradient norm (in the right-perturbation coordinates) is below this. Default 1e-2.
    pub grad_tol: f64,
    /// Stop when an accepted step decreases the cost by less than this fraction and the gradient
    /// norm by less than half. Default 1e-10.
    pub rel_decrease_tol: f64,
    /// Initial damping `lambda` (dimensionless: the damping matrix is `lambda diag(H)`). Default 1e-8 (measured: from a chordal start the
    /// undamped step is almost always accepted, and larger values only add iterations).
    pub lambda0: f64,
    /// Maximum iterations. Default 200.
    pub max_iterations: usize,
    /// Scale `grad_tol` to the data (as [`rtr::DataScale`]), so that multiplying every information
    /// matrix by a constant gives the same estimate. Default true (a no-op on data whose cost per
    /// measurement is between 0.1 and 100, e.g. every published trial).
    pub scale_tolerances: bool,
    /// Which estimate judges the data's scale. Default [`posegraph::ScaleReference::Chordal`]; pass
    /// `Start` when the initial estimate is the chordal initialization.
    pub scale_reference: posegraph::ScaleReference,
    /// How the damped normal equations are solved. Default [`LinearSolver::Auto`].
    pub linear_solver: LinearSolver,
}

impl Default for LmSettings {
    fn default() -> Self {
        LmSettings {
            method: Method::LevenbergMarquardt,
            weights: Weights::Se2,
            grad_tol: 1e-2,
            rel_decrease_tol: 1e-10,
            lambda0: 1e-8,
            max_iterations: 200,
            scale_tolerances: true,
            scale_reference: posegraph::ScaleReference::Chordal,
            linear_solver: LinearSolver::Auto,
        }
    }
}

/// Errors.
#[derive(Debug, Error)]
pub enum LmError {
    /// The graph cannot be solved.
    #[error(transparent)]
    Graph(#[from] GraphError),
    /// A bad initial estimate.
    #[error("invalid initial estimate: {0}")]
    BadInitialEstimate(String),
}

/// Where the time went, seconds.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Profile {
    /// Symbolic analysis, or the multigrid's pattern and renumbering (once).
    pub symbolic: f64,
    /// Residuals, Jacobians and assembly of `H`, `g`.
    pub linearize: f64,
    /// Numeric Cholesky factorizations, or multigrid hierarchies.
    pub factor: f64,
    /// Triangular solves, or the CG iterations.
    pub solve: f64,
    /// Retractions to trial points (their costs come with their linearizations).
    pub evaluate: f64,
    /// Total.
    pub total: f64,
}

/// Result.
#[derive(Clone, Debug)]
pub struct LmResult {
    /// The estimate.
    pub poses: Vec<Pose2>,
    /// Iterations, costs, gradient norms (`radius` holds lambda), stop reason.
    pub report: rtr::Report<()>,
    /// Time profile.
    pub profile: Profile,
    /// Numeric factorizations done (with [`LinearSolver::Amg`]: hierarchies built).
    pub factorizations: usize,
    /// The linear solver used ([`LinearSolver::Auto`] resolved).
    pub linear_solver: LinearSolver,
    /// CG steps over all iterations ([`LinearSolver::Amg`] only).
    pub cg_iterations: Option<usize>,
}

/// SE(2) right Jacobian `J_r(xi)` in `(rho_x, rho_y, theta)` order (Sola et al., "A micro Lie theory",
/// eq. 163), with series near `theta = 0`.
pub fn right_jacobian(xi: &Vector3<f64>) -> Matrix3<f64> {
    right_jacobian_with(xi, xi[2].sin_cos())
}

/// [`right_jacobian`] given `(sin, cos)` of `xi[2]` (from [`Pose2::log_with_sin_cos`]).
fn right_jacobian_with(xi: &Vector3<f64>, (s, co): (f64, f64)) -> Matrix3<f64> {
    let (px, py, th) = (xi[0], xi[1], xi[2]);
    let (a, b, c, d) = if th.abs() < 1e-5 {
        // sin/th, (1 - cos)/th, (th - sin)/th^2, (1 - cos)/th^2.
        (
            1.0 - th * th / 6.0,
            th / 2.0,
            th / 6.0,
            0.5 - th * th / 24.0,
        )
    } else {
        (
            s / th,
            (1.0 - co) / th,
            (th - s) / (th * th),
            (1.0 - co) / (th * th),
        )
    };
    Matrix3::new(a, b, c * px - d * py, -b, a, d * px + c * py, 0.0, 0.0, 1.0)
}

/// Adjoint of an SE(2) element in `(rho, theta)` order: `[[R, (t_y, -t_x)^T], [0, 1]]`.
pub fn adjoint(t: &Pose2) -> Matrix3<f64> {
    let (s, c) = t.theta.sin_cos();
    Matrix3::new(c, -s, t.y, s, c, -t.x, 0.0, 0.0, 1.0)
}

/// Residual `Log(z^-1 x_i^-1 x_j)` and its Jacobians with respect to right perturbations of `x_i`, `x_j`.
pub fn edge_jacobians(
    z: &Pose2,
    xi: &Pose2,
    xj: &Pose2,
) -> (Vector3<f64>, Matrix3<f64>, Matrix3<f64>) {
    let z_inv = z.inverse();
    edge_jacobians_with(&z_inv, &z_inv.rotation(), xi, &xi.rotation(), xj)
}

/// [`edge_jacobians`] given `z^-1` and the rotation matrices of `z^-1` and `x_i`, which the
/// linearization computes once per edge and once per pose: two sine-cosine pairs per edge instead
/// of seven (at 10^6 poses the linearization was 5.0 s of LM-SE2's 44 s solve). The same
/// operations in the same order, so bit for bit the same result (a test checks it).
fn edge_jacobians_with(
    z_inv: &Pose2,
    z_inv_rot: &Matrix2<f64>,
    xi: &Pose2,
    xi_rot: &Matrix2<f64>,
    xj: &Pose2,
) -> (Vector3<f64>, Matrix3<f64>, Matrix3<f64>) {
    let tij = xi.between_with(xi_rot, xj);
    let (e, sin_cos) = z_inv.compose_with(z_inv_rot, &tij).log_with_sin_cos();
    let jr_inv = right_jacobian_with(&e, sin_cos)
        .try_inverse()
        .unwrap_or_else(Matrix3::identity);
    let jb = jr_inv;
    let ja = -jr_inv * adjoint_of_inverse(&tij);
    (e, ja, jb)
}

/// The rotation matrix of `(sin, cos)` as [`Pose2::rotation`] builds it.
fn rotation((s, c): (f64, f64)) -> Matrix2<f64> {
    Matrix2::new(c, -s, s, c)
}

/// `Ad(t^-1)` with one sine-cosine pair: the inverse's heading is `-theta`, whose sine is exactly
/// `-sin(theta)` and cosine `cos(theta)` (libm's sine is odd and its cosine even), unless the
/// heading wraps (`theta = pi`), where the inverse's own are taken. Bit for bit
/// `adjoint(&t.inverse())`.
fn adjoint_of_inverse(t: &Pose2) -> Matrix3<f64> {
    let (s, c) = t.theta.sin_cos();
    let inv = t.inverse_with(&rotation((s, c)));
    let (s, c) = if inv.theta == -t.theta {
        (-s, c)
    } else {
        inv.theta.sin_cos()
    };
    Matrix3::new(c, -s, inv.y, s, c, -inv.x, 0.0, 0.0, 1.0)
}

/// The se(2) information an edge is weighted with.
pub fn edge_weight(info: &Matrix3<f64>, z: &Pose2, w: Weights) -> Result<Matrix3<f64>, GraphError> {
    Ok(match w {
        Weights::Se2 => *info,
        Weights::Euclidean => pudq_to_se2_info(
            &euclidean_to_pudq_info(info, pudq::wrap_angle(z.theta))
                .unwrap_or(pudq::se2_to_pudq_info(info)),
        ),
        Weights::Isotropic => {
            let (kappa, tau) = posegraph::isotropic_weights(info).ok_or_else(|| {
                GraphError::LinearAlgebra("singular translational information".into())
            })?;
            Matrix3::from_diagonal(&Vector3::new(tau, tau, 2.0 * kappa))
        }
    })
}

/// How the damped normal equations are solved.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum LinearSolver {
    /// [`LinearSolver::Cholesky`] when one factorization costs at most
    /// [`posegraph::sparse::AUTO_MAX_FACTOR_FLOPS`] and there are at most
    /// [`posegraph::sparse::ND_MIN_BLOCKS`] poses (every published trial), else
    /// [`LinearSolver::Amg`]: the rule of PUDQ-RTR's `auto` preconditioner.
    #[default]
    Auto,
    /// faer's sparse Cholesky, refactored every iteration (what GTSAM, g2o and Ceres do by default).
    Cholesky,
    /// Inexact LM: CG preconditioned by one smoothed-aggregation V-cycle of the damped matrix
    /// ([`posegraph::amg`], the map's rigid motions as near-null space), stopped at the relative
    /// residual `eta_k = max(min(AMG_MAX_FORCING, sqrt(|g_k| / |g_0|)), grad_tol / (2 |g_k|))`
    /// ([`amg_forcing`]: Eisenstat & Walker's forcing, loose far from the minimum, tight near it,
    /// but no tighter than reaching the gradient tolerance needs). A successful step may divide
    /// the damping by up to 10 ([`AMG_DAMPING_DECREASE`]; 3 with Cholesky). The poses are
    /// renumbered for memory locality.
    Amg,
}

impl LinearSolver {
    /// The CLI name.
    pub fn name(&self) -> &'static str {
        match self {
            LinearSolver::Auto => "auto",
            LinearSolver::Cholesky => "cholesky",
            LinearSolver::Amg => "amg",
        }
    }
}

/// The loosest relative residual of a [`LinearSolver::Amg`] step, unless a looser one already
/// reaches the gradient tolerance ([`amg_forcing`]). Measured at 10^6 poses: 0.01 takes 14
/// iterations and 107 CG steps (solve 89 s), 0.1 takes 20 and 102 (104 s, with rejected steps);
/// at 10^5 the two are within noise (4.0-4.8 s).
pub const AMG_MAX_FORCING: f64 = 0.01;

/// The relative residual to which CG solves a [`LinearSolver::Amg`] step at gradient norm `gnorm`
/// (`g0` at the start): Eisenstat & Walker's `sqrt(|g_k| / |g_0|)`, at most [`AMG_MAX_FORCING`],
/// but no tighter than `grad_tol / (2 |g_k|)`, which puts the model's gradient at half the
/// tolerance: in the last iteration that floor is looser than the cap (at 10^6 poses 0.27 from
/// |grad| 1.9e-2, where the cap took 9 CG steps), and tighter solves there only overshoot. Then
/// `tighten` (at most 1, after poorly predicted steps) and [`AMG_MIN_FORCING`] apply.
pub fn amg_forcing(gnorm: f64, g0: f64, grad_tol: f64, tighten: f64) -> f64 {
    let eisenstat_walker = (gnorm / g0.max(f64::MIN_POSITIVE)).sqrt();
    (eisenstat_walker
        .min(AMG_MAX_FORCING)
        .max(0.5 * grad_tol / gnorm)
        * tighten)
        .max(AMG_MIN_FORCING)
}

/// The tightest relative residual of a [`LinearSolver::Amg`] step. After a step whose cost
/// decrease is under a quarter of the model's (or rejected) the forcing is tightened tenfold, down
/// to this, and relaxed tenfold after one over three quarters: far from the minimum loose steps
/// make the damping grow. Measured on the 10^5 city from an odometry start, cost after 60
/// iterations: 3.6e7 with the forcing fixed, 1.9e7 with this rule, 9.5e6 with every step solved to
/// 1e-6, 9.0e6 with Cholesky. From a chordal start no step is that poor, so nothing changes there.
pub const AMG_MIN_FORCING: f64 = 1e-6;

/// The smallest factor by which a successful [`LinearSolver::Amg`] step multiplies the damping
/// `lambda` (Nielsen's update `lambda *= max(f, 1 - (2 rho - 1)^3)`, whose `f` is 1/3, kept for
/// [`LinearSolver::Cholesky`]). On a large map the softest modes of `H` (bending the whole map)
/// have eigenvalues far below `lambda diag(H)` even at `lambda` 1e-10, so while the damping falls
/// by 3x per step the cost creeps along them: at 10^6 poses iterations 4-11 each gain about 3e-7
/// of the cost, and undamped Gauss-Newton from the same start takes 7 iterations against 14. CG's
/// truncation (its iterates from zero grow in norm, as in a trust region) also limits the inexact
/// step. Measured (iterations / CG steps): 10^6 14 / 96 with 1/3, 12 / 77 with 0.1, 12 / 93 with
/// 0.05, 12 / 142 with 0.01 (rejected steps); 10^5 7 / 51, 6 / 39, 6 / 39; 10^5 from the odometry
/// start unchanged (cost 1.893e7 after 60 iterations); 10^4 5 / 31 and the 3x10^4-pose file 5 /
/// 26 either way.
pub const AMG_DAMPING_DECREASE: f64 = 0.1;

/// The most CG steps of one [`LinearSolver::Amg`] step (the iterate is used when they run out: CG
/// iterates from zero are descent steps).
pub const AMG_MAX_CG: usize = 500;

/// One measurement of the problem: endpoints in the problem's vertex order, the measurement's
/// inverse with its heading's sine and cosine (for [`edge_jacobians_with`]), and its se(2) weight.
#[derive(Clone)]
struct LmEdge {
    i: usize,
    j: usize,
    z_inv: Pose2,
    /// `(sin, cos)` of `z_inv`'s heading.
    z_inv_sin_cos: (f64, f64),
    omega: Matrix3<f64>,
}

/// The LM problem: its edges and where each free pose's unknowns sit. With the multigrid the
/// vertices are renumbered in a bandwidth-reducing order and the edges sorted by endpoint, so the
/// per-edge loops and the sweeps read memory in order (as PUDQ-RTR's `in_bandwidth_order`).
struct Problem {
    edges: Vec<LmEdge>,
    /// Per vertex: its block row in the normal equations (`None` for the anchor).
    row: Vec<Option<usize>>,
    /// The renumbering of the graph's vertices (`None`: the graph's order).
    order: Option<posegraph::sparse::Renumbering>,
}

impl Problem {
    /// Graph-order poses in the problem's order.
    fn to_problem_order(&self, x: &[Pose2]) -> Vec<Pose2> {
        self.order
            .as_ref()
            .map_or_else(|| x.to_vec(), |o| o.to_new(x))
    }

    /// The problem's poses in graph order.
    fn to_graph_order(&self, y: Vec<Pose2>) -> Vec<Pose2> {
        match &self.order {
            None => y,
            Some(o) => o.to_old(&y),
        }
    }
}

/// The graph's edges with the weights LM minimizes, in the graph's order.
fn lm_edges(graph: &PoseGraph, weights: Weights) -> Result<Vec<LmEdge>, GraphError> {
    graph
        .edges
        .iter()
        .map(|e| {
            let z_inv = e.measurement.inverse();
            Ok(LmEdge {
                i: e.i,
                j: e.j,
                z_inv,
                z_inv_sin_cos: z_inv.theta.sin_cos(),
                omega: edge_weight(&e.information, &e.measurement, weights)?,
            })
        })
        .collect()
}

fn edges_cost(edges: &[LmEdge], x: &[Pose2]) -> f64 {
    edges
        .iter()
        .map(|e| {
            let r = e.z_inv.compose(&x[e.i].between(&x[e.j])).log();
            0.5 * r.dot(&(e.omega * r))
        })
        .sum::<rtr::CompensatedSum>()
        .value()
}

/// The off-diagonal blocks of `H` and the back end that solves the damped system.
enum Normal {
    Cholesky {
        pattern: BlockPattern<3>,
        /// Per edge: slot and transposition flag of its `(i, j)` block, if both ends are free.
        slots: Vec<Option<(usize, bool)>>,
        values: BlockValues<3>,
        factor: Option<SpdFactor>,
    },
    Amg(AmgNormal),
}

struct AmgNormal {
    /// `H` without its diagonal blocks, at the current linearization point.
    h: SymBsr<3>,
    /// Per edge between free poses: the slot of its `(i, j)` block.
    edge: EdgeSlots,
    hierarchy: Option<Amg<3>>,
    cg_iterations: usize,
}

/// The outcome of one damped solve.
enum Step {
    /// `delta` holds the step; the predicted decrease of the undamped quadratic model.
    Ok { predicted: f64 },
    /// The damped matrix is not positive definite: damp more.
    Indefinite,
}

/// Seconds since `t`, added to `into`.
fn lap(t: Instant, into: &mut f64) {
    *into += t.elapsed().as_secs_f64();
}

impl Normal {
    fn clear(&mut self) {
        match self {
            Normal::Cholesky { values, .. } => values.clear(),
            Normal::Amg(m) => m.h.clear(),
        }
    }

    /// Adds `hij` as the `(i, j)` block of edge `k`.
    fn add_edge(&mut self, k: usize, hij: &Matrix3<f64>) {
        match self {
            Normal::Cholesky { slots, values, .. } => {
                if let Some((slot, transposed)) = slots[k] {
                    values.add(slot, &if transposed { hij.transpose() } else { *hij });
                }
            }
            Normal::Amg(m) => {
                if let Some(slot) = m.edge[k] {
                    m.h.add_pair(slot, hij);
                }
            }
        }
    }

    /// Solves `(H + lambda D) delta = -g` with `D = diag(H)` (floored at 1e-12), `H`'s diagonal
    /// blocks in `diag`; `null` gives the multigrid's near-null space and `eta` its tolerance. The
    /// factorization (or hierarchy) and solve times go to `prof`.
    #[allow(clippy::too_many_arguments)]
    fn solve(
        &mut self,
        diag: &[Matrix3<f64>],
        lambda: f64,
        g: &[f64],
        delta: &mut [f64],
        null: impl FnOnce() -> Vec<Matrix3<f64>>,
        eta: f64,
        prof: &mut Profile,
    ) -> Step {
        let t = Instant::now();
        let damped = |d: &Matrix3<f64>| {
            let mut m = *d;
            for c in 0..3 {
                m[(c, c)] += lambda * d[(c, c)].max(1e-12);
            }
            m
        };
        let gd = |delta: &[f64]| g.iter().zip(delta).map(|(a, b)| a * b).sum::<f64>();
        // lambda delta^T D delta.
        let dd = |delta: &[f64]| {
            let mut s = 0.0;
            for (a, d) in diag.iter().enumerate() {
                for c in 0..3 {
                    s += lambda * d[(c, c)].max(1e-12) * delta[3 * a + c] * delta[3 * a + c];
                }
            }
            s
        };
        match self {
            Normal::Cholesky {
                pattern,
                values,
                factor,
                ..
            } => {
                let mut a = values.clone();
                for (i, d) in diag.iter().enumerate() {
                    a.add(pattern.diagonal(i), &damped(d));
                }
                let ok = match factor {
                    Some(f) => pattern.refactor(&a, f).is_ok(),
                    None => match pattern.factor(&a) {
                        Ok(f) => {
                            *factor = Some(f);
                            true
                        }
                        Err(_) => false,
                    },
                };
                lap(t, &mut prof.factor);
                let Some(f) = factor.as_ref().filter(|_| ok) else {
                    return Step::Indefinite;
                };
                let t = Instant::now();
                delta.iter_mut().zip(g).for_each(|(d, gv)| *d = -gv);
                f.solve_one_in_place(delta);
                lap(t, &mut prof.solve);
                // With the exact step: -g.d - 1/2 d.H d = 1/2 d.(lambda D d) - 1/2 g.d.
                Step::Ok {
                    predicted: 0.5 * (dd(delta) - gd(delta)),
                }
            }
            Normal::Amg(m) => {
                let set_damped_diagonal = |a: &mut SymBsr<3>| {
                    for (i, d) in diag.iter().enumerate() {
                        a.set_diagonal(i, &damped(d));
                    }
                };
                let built = match m.hierarchy.take() {
                    // The damped matrix is written into the hierarchy's own finest matrix.
                    Some(mut h) => h
                        .rebuild_in_place(
                            |a| {
                                a.copy_values_from(&m.h);
                                set_damped_diagonal(a);
                            },
                            null(),
                        )
                        .map(|()| h),
                    None => {
                        let mut a = m.h.clone();
                        set_damped_diagonal(&mut a);
                        Amg::new(a, null(), AmgSettings::default())
                    }
                };
                lap(t, &mut prof.factor);
                let Ok(h) = built else {
                    return Step::Indefinite;
                };
                let t = Instant::now();
                let b: Vec<f64> = g.iter().map(|v| -v).collect();
                let mut r = vec![0.0; b.len()];
                let result = pcg(
                    h.matrix(),
                    |r, z| h.vcycle(r, z),
                    &b,
                    delta,
                    &mut r,
                    eta,
                    AMG_MAX_CG,
                );
                m.cg_iterations += match result {
                    Ok(k) | Err(CgError::NotConverged(k)) => k,
                    Err(CgError::Indefinite(_)) => {
                        m.hierarchy = Some(h);
                        lap(t, &mut prof.solve);
                        return Step::Indefinite;
                    }
                };
                // The step is inexact: -g.d - 1/2 d.H d with d.H d = d.A d - lambda d.D d, and
                // A d = b - r by CG's recurred residual (no product with A: 40 ms at 10^6).
                let dad: f64 = (b.iter().zip(&r).zip(delta.iter()))
                    .map(|((b, r), d)| (b - r) * d)
                    .sum();
                m.hierarchy = Some(h);
                lap(t, &mut prof.solve);
                Step::Ok {
                    predicted: -gd(delta) - 0.5 * (dad - dd(delta)),
                }
            }
        }
    }

    /// Hierarchies built or factorizations done so far are counted by the caller; CG steps here.
    fn cg_iterations(&self) -> Option<usize> {
        match self {
            Normal::Cholesky { .. } => None,
            Normal::Amg(m) => Some(m.cg_iterations),
        }
    }
}

/// Chooses the back end ([`LinearSolver::Auto`]'s rule) and sets up the problem: in the graph's
/// order for Cholesky (whose ordering is its own), renumbered for the multigrid.
fn normal_equations(
    graph: &PoseGraph,
    edges: Vec<LmEdge>,
    solver: LinearSolver,
) -> Result<(Normal, Problem, LinearSolver), GraphError> {
    let n = graph.num_vertices();
    let nf = n - 1;
    let free: Vec<Option<usize>> = (0..n).map(|v| graph.free_index(v)).collect();
    let wants_pattern = match solver {
        LinearSolver::Cholesky => true,
        LinearSolver::Auto => n <= posegraph::sparse::ND_MIN_BLOCKS,
        LinearSolver::Amg => false,
    };
    if wants_pattern {
        let mut builder = BlockPatternBuilder::<3>::new(nf.max(1));
        let slots = edges
            .iter()
            .map(|e| match (free[e.i], free[e.j]) {
                (Some(a), Some(b)) => Some(builder.push_off_diagonal(a, b)),
                _ => None,
            })
            .collect();
        let pattern = builder.build().map_err(GraphError::LinearAlgebra)?;
        if solver == LinearSolver::Cholesky
            || pattern.factor_flops() <= posegraph::sparse::AUTO_MAX_FACTOR_FLOPS
        {
            let values = pattern.values();
            let normal = Normal::Cholesky {
                pattern,
                slots,
                values,
                factor: None,
            };
            let problem = Problem {
                edges,
                row: free,
                order: None,
            };
            return Ok((normal, problem, LinearSolver::Cholesky));
        }
    }
    // Vertices in reverse Cuthill-McKee order, edges sorted by endpoint.
    let pairs: Vec<(usize, usize)> = edges.iter().map(|e| (e.i, e.j)).collect();
    let order = posegraph::sparse::Renumbering::bandwidth(&free, &pairs);
    let edges: Vec<LmEdge> = (order.edge_order(&pairs).into_iter())
        .map(|k| {
            let e = &edges[k];
            LmEdge {
                i: order.at[e.i],
                j: order.at[e.j],
                ..e.clone()
            }
        })
        .collect();
    let row = order.free.clone();
    let (h, edge) = SymBsr::edge_pattern(nf, edges.iter().map(|e| Some((row[e.i]?, row[e.j]?))));
    let normal = Normal::Amg(AmgNormal {
        h,
        edge,
        hierarchy: None,
        cg_iterations: 0,
    });
    let problem = Problem {
        edges,
        row,
        order: Some(order),
    };
    Ok((normal, problem, LinearSolver::Amg))
}

/// Solves from `init`.
pub fn solve(
    graph: &PoseGraph,
    init: &[Pose2],
    settings: &LmSettings,
    observer: &mut dyn rtr::Observer,
) -> Result<LmResult, LmError> {
    let start = Instant::now();
    graph.check_solvable("graph")?;
    let n = graph.num_vertices();
    if init.len() != n || init.iter().any(|p| !p.is_finite()) {
        return Err(LmError::BadInitialEstimate(format!(
            "need {n} finite poses, got {}",
            init.len()
        )));
    }
    let mut prof = Profile::default();
    let edges = lm_edges(graph, settings.weights)?;
    let nf = n - 1;
    // The data's scale is judged in the graph's order, before any renumbering.
    let grad_tol = if settings.scale_tolerances {
        let reference = settings.scale_reference.poses(graph, init);
        graph
            .data_scale(edges_cost(&edges, &reference))
            .grad_tol(settings.grad_tol)
    } else {
        settings.grad_tol
    };
    let (mut normal, problem, linear_solver) =
        normal_equations(graph, edges, settings.linear_solver)?;
    prof.symbolic = start.elapsed().as_secs_f64();

    let mut x = problem.to_problem_order(init);
    let mut g = vec![0.0; 3 * nf];
    let mut diag = vec![Matrix3::zeros(); nf];
    let mut history = Vec::new();
    let (mut lambda, mut nu) = (0.0, 2.0);
    let mut factorizations = 0;
    let mut k = 0;
    let mut stop = None;
    // Linearize at x: H's off-diagonal blocks (in `normal`) and diagonal blocks, g, cost; returns
    // (cost, |g|).
    // Each pose's heading's sine and cosine, once per linearization (a pose is in ~4 edges).
    let mut sin_cos = vec![(0.0, 0.0); n];
    let mut linearize =
        |x: &[Pose2], normal: &mut Normal, g: &mut [f64], diag: &mut [Matrix3<f64>]| {
            normal.clear();
            g.iter_mut().for_each(|v| *v = 0.0);
            diag.iter_mut().for_each(|d| *d = Matrix3::zeros());
            for (r, p) in sin_cos.iter_mut().zip(x) {
                *r = p.theta.sin_cos();
            }
            let mut f = rtr::CompensatedSum::default();
            for (k, e) in problem.edges.iter().enumerate() {
                let o = &e.omega;
                let (r, ja, jb) = edge_jacobians_with(
                    &e.z_inv,
                    &rotation(e.z_inv_sin_cos),
                    &x[e.i],
                    &rotation(sin_cos[e.i]),
                    &x[e.j],
                );
                let w = o * r;
                f.add(0.5 * r.dot(&w));
                let (fi, fj) = (problem.row[e.i], problem.row[e.j]);
                // `J_a^T Omega`, shared by the diagonal block and the edge's block (the products
                // associate left to right as before).
                let jat_o = ja.transpose() * o;
                let add_to = |g: &mut [f64], at: usize, v: Vector3<f64>| {
                    g[3 * at..3 * at + 3]
                        .iter_mut()
                        .zip(v.iter())
                        .for_each(|(s, v)| *s += v);
                };
                if let Some(a) = fi {
                    add_to(g, a, ja.transpose() * w);
                    diag[a] += jat_o * ja;
                }
                if let Some(b) = fj {
                    add_to(g, b, jb.transpose() * w);
                    diag[b] += jb.transpose() * o * jb;
                }
                if fi.is_some() && fj.is_some() {
                    normal.add_edge(k, &(jat_o * jb));
                }
            }
            let gn = g.iter().map(|v| v * v).sum::<f64>().sqrt();
            (f.value(), gn)
        };
    let t = Instant::now();
    let (mut f, mut gnorm) = linearize(&x, &mut normal, &mut g, &mut diag);
    prof.linearize += t.elapsed().as_secs_f64();
    let g0 = gnorm;
    if settings.method == Method::LevenbergMarquardt {
        lambda = settings.lambda0;
    }
    let info0 = rtr::IterInfo {
        k: 0,
        time_s: start.elapsed().as_secs_f64(),
        cost: f,
        grad_norm: gnorm,
        radius: lambda,
        rho: f64::NAN,
        accepted: true,
        inner_iterations: 0,
        tcg_stop: None,
    };
    if !rtr::keep_going(observer, &info0) {
        stop = Some(rtr::StopReason::Interrupted);
    }
    history.push(info0);
    let mut delta = vec![0.0; 3 * nf];
    // Factor on the multigrid's forcing (see `AMG_MIN_FORCING`).
    let mut tighten = 1.0;
    while stop.is_none() {
        if !f.is_finite() {
            stop = Some(rtr::StopReason::NonFinite);
            break;
        }
        if gnorm <= grad_tol {
            stop = Some(rtr::StopReason::GradientTolerance);
            break;
        }
        if k >= settings.max_iterations {
            stop = Some(rtr::StopReason::MaxIterations);
            break;
        }
        k += 1;
        let cg_before = normal.cg_iterations().unwrap_or(0);
        // The map's rigid motions in each pose's right-perturbation coordinates: a global
        // `Exp(xi) x_v` is `x_v Exp(Ad(x_v^-1) xi)`.
        let null = || {
            let mut blocks = vec![Matrix3::zeros(); nf];
            for (v, p) in x.iter().enumerate() {
                if let Some(a) = problem.row[v] {
                    blocks[a] = adjoint(&p.inverse());
                }
            }
            blocks
        };
        let eta = amg_forcing(gnorm, g0, grad_tol, tighten);
        let step = normal.solve(&diag, lambda, &g, &mut delta, null, eta, &mut prof);
        factorizations += 1;
        let predicted = match step {
            Step::Ok { predicted } => predicted,
            Step::Indefinite => {
                // Not positive definite: more damping (GN falls back to LM damping here).
                lambda = if lambda > 0.0 {
                    lambda * nu
                } else {
                    settings.lambda0
                };
                nu *= 2.0;
                continue;
            }
        };
        let t = Instant::now();
        let x_new: Vec<Pose2> = x
            .iter()
            .enumerate()
            .map(|(v, p)| match problem.row[v] {
                Some(a) => p.compose(&Pose2::exp(&Vector3::new(
                    delta[3 * a],
                    delta[3 * a + 1],
                    delta[3 * a + 2],
                ))),
                None => *p,
            })
            .collect();
        prof.evaluate += t.elapsed().as_secs_f64();
        // The trial point is linearized at once (its cost is `cost`'s, bit for bit): an accepted
        // step, the usual case, then needs no second pass over the edges; a rejected one
        // linearizes x again below.
        let t = Instant::now();
        let (f_new, gnorm_new) = linearize(&x_new, &mut normal, &mut g, &mut diag);
        prof.linearize += t.elapsed().as_secs_f64();
        let rho = (f - f_new) / predicted.max(f64::MIN_POSITIVE);
        tighten = if rho < 0.25 {
            tighten * 0.1
        } else if rho > 0.75 {
            (tighten * 10.0).min(1.0)
        } else {
            tighten
        };
        let accepted = match settings.method {
            Method::GaussNewton => f_new.is_finite(),
            Method::LevenbergMarquardt => rho > 0.0 && f_new.is_finite(),
        };
        let used_lambda = lambda;
        if accepted {
            let (f_old, g_old) = (f, gnorm);
            x = x_new;
            (f, gnorm) = (f_new, gnorm_new);
            if settings.method == Method::LevenbergMarquardt {
                // Nielsen's update; the multigrid path lets the damping fall faster.
                let floor = if linear_solver == LinearSolver::Amg {
                    AMG_DAMPING_DECREASE
                } else {
                    1.0 / 3.0
                };
                lambda *= (1.0 - (2.0 * rho - 1.0).powi(3)).max(floor);
                nu = 2.0;
            }
            // Stalled: the cost no longer resolves the decrease and the gradient is not falling
            // either (inexact CG steps shrink it by about `eta` each, below what the cost shows).
            if (f_old - f).abs() <= settings.rel_decrease_tol * f_old.abs()
                && gnorm > grad_tol
                && gnorm > 0.5 * g_old
            {
                stop = Some(rtr::StopReason::RelativeDecrease);
            }
        } else {
            let t = Instant::now();
            linearize(&x, &mut normal, &mut g, &mut diag);
            prof.linearize += t.elapsed().as_secs_f64();
            lambda *= nu;
            nu *= 2.0;
            // Damping this large means no step the cost can resolve exists: stalled at rounding level.
            if lambda > 1e16 {
                stop = Some(rtr::StopReason::RelativeDecrease);
            }
        }
        // The model held is x's, whether the trial point was accepted or x was linearized again.
        #[cfg(test)]
        {
            let (mut g_x, mut diag_x) = (vec![0.0; g.len()], vec![Matrix3::zeros(); nf]);
            let (f_x, _) = linearize(&x, &mut normal, &mut g_x, &mut diag_x);
            assert!(f_x.to_bits() == f.to_bits() && g_x == g && diag_x == diag);
        }
        let info = rtr::IterInfo {
            k,
            time_s: start.elapsed().as_secs_f64(),
            cost: f,
            grad_norm: gnorm,
            radius: used_lambda,
            rho,
            accepted,
            inner_iterations: normal.cg_iterations().map_or(1, |c| c - cg_before),
            tcg_stop: None,
        };
        if !rtr::keep_going(observer, &info) && stop.is_none() {
            stop = Some(rtr::StopReason::Interrupted);
        }
        history.push(info);
    }
    prof.total = start.elapsed().as_secs_f64();
    Ok(LmResult {
        poses: problem.to_graph_order(x),
        report: rtr::Report {
            x: (),
            stop: stop.unwrap_or(rtr::StopReason::MaxIterations),
            iterations: k,
            inner_iterations: factorizations,
            cost: f,
            grad_norm: gnorm,
            grad_tol,
            history,
            time_s: prof.total,
        },
        profile: prof,
        factorizations,
        linear_solver,
        cg_iterations: normal.cg_iterations(),
    })
}

#[cfg(test)]
mod tests;
