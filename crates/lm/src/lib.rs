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
//! reused every iteration. The damping follows Nielsen (1999): on an accepted step
//! `lambda *= max(1/3, 1 - (2 rho - 1)^3)`, `nu = 2`; on a rejected one `lambda *= nu`, `nu *= 2`.
//! Gauss-Newton is `lambda = 0` with every step taken.
#![warn(missing_docs)]

use nalgebra::{Matrix3, Vector3};
use posegraph::sparse::{BlockPattern, BlockPatternBuilder, SpdFactor};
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
    /// Stop when an accepted step decreases the cost by less than this fraction. Default 1e-10.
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
    /// Symbolic analysis (once).
    pub symbolic: f64,
    /// Residuals, Jacobians and assembly of `H`, `g`.
    pub linearize: f64,
    /// Numeric Cholesky factorizations.
    pub factor: f64,
    /// Triangular solves.
    pub solve: f64,
    /// Cost evaluations of trial points and retractions.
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
    /// Numeric factorizations done.
    pub factorizations: usize,
}

/// SE(2) right Jacobian `J_r(xi)` in `(rho_x, rho_y, theta)` order (Sola et al., "A micro Lie theory",
/// eq. 163), with series near `theta = 0`.
pub fn right_jacobian(xi: &Vector3<f64>) -> Matrix3<f64> {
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
        let (s, co) = th.sin_cos();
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
    let tij = xi.between(xj);
    let e = z.inverse().compose(&tij).log();
    let jr_inv = right_jacobian(&e)
        .try_inverse()
        .unwrap_or_else(Matrix3::identity);
    let jb = jr_inv;
    let ja = -jr_inv * adjoint(&tij.inverse());
    (e, ja, jb)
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

/// The LM problem: edges, weights, and the sparse pattern.
struct Problem<'a> {
    graph: &'a PoseGraph,
    omega: Vec<Matrix3<f64>>,
    pattern: BlockPattern<3>,
    slots: Vec<Option<(usize, bool)>>,
}

impl Problem<'_> {
    fn cost(&self, x: &[Pose2]) -> f64 {
        self.graph
            .edges
            .iter()
            .zip(&self.omega)
            .map(|(e, o)| {
                let r = e
                    .measurement
                    .inverse()
                    .compose(&x[e.i].between(&x[e.j]))
                    .log();
                0.5 * r.dot(&(o * r))
            })
            .sum::<rtr::CompensatedSum>()
            .value()
    }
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
    let omega = graph
        .edges
        .iter()
        .map(|e| edge_weight(&e.information, &e.measurement, settings.weights))
        .collect::<Result<Vec<_>, _>>()?;
    let nf = n - 1;
    let mut builder = BlockPatternBuilder::<3>::new(nf.max(1));
    let slots = graph
        .edges
        .iter()
        .map(|e| match (graph.free_index(e.i), graph.free_index(e.j)) {
            (Some(a), Some(b)) => Some(builder.push_off_diagonal(a, b)),
            _ => None,
        })
        .collect();
    let pattern = builder.build().map_err(GraphError::LinearAlgebra)?;
    let problem = Problem {
        graph,
        omega,
        pattern,
        slots,
    };
    prof.symbolic = start.elapsed().as_secs_f64();

    let mut x = init.to_vec();
    let mut values = problem.pattern.values();
    let mut factor: Option<SpdFactor> = None;
    let mut g = vec![0.0; 3 * nf];
    let mut diag = vec![Matrix3::zeros(); nf];
    let mut history = Vec::new();
    let (mut lambda, mut nu) = (0.0, 2.0);
    let mut factorizations = 0;
    let mut k = 0;
    let mut stop = None;
    // Linearize at x: H (in `values`, without damping), g, cost; returns (cost, |g|).
    let linearize = |x: &[Pose2],
                     values: &mut posegraph::sparse::BlockValues<3>,
                     g: &mut [f64],
                     diag: &mut [Matrix3<f64>]| {
        values.clear();
        g.iter_mut().for_each(|v| *v = 0.0);
        diag.iter_mut().for_each(|d| *d = Matrix3::zeros());
        let mut f = rtr::CompensatedSum::default();
        for (k, e) in graph.edges.iter().enumerate() {
            let o = &problem.omega[k];
            let (r, ja, jb) = edge_jacobians(&e.measurement, &x[e.i], &x[e.j]);
            let w = o * r;
            f.add(0.5 * r.dot(&w));
            let (fi, fj) = (graph.free_index(e.i), graph.free_index(e.j));
            if let Some(a) = fi {
                let gi = ja.transpose() * w;
                g[3 * a..3 * a + 3]
                    .iter_mut()
                    .zip(gi.iter())
                    .for_each(|(s, v)| *s += v);
                diag[a] += ja.transpose() * o * ja;
            }
            if let Some(b) = fj {
                let gj = jb.transpose() * w;
                g[3 * b..3 * b + 3]
                    .iter_mut()
                    .zip(gj.iter())
                    .for_each(|(s, v)| *s += v);
                diag[b] += jb.transpose() * o * jb;
            }
            if let Some((slot, transposed)) = problem.slots[k] {
                let hij = ja.transpose() * o * jb;
                values.add(slot, &if transposed { hij.transpose() } else { hij });
            }
        }
        let gn = g.iter().map(|v| v * v).sum::<f64>().sqrt();
        (f.value(), gn)
    };
    let grad_tol = if settings.scale_tolerances {
        let reference = settings.scale_reference.poses(graph, init);
        graph
            .data_scale(problem.cost(&reference))
            .grad_tol(settings.grad_tol)
    } else {
        settings.grad_tol
    };
    let t = Instant::now();
    let (mut f, mut gnorm) = linearize(&x, &mut values, &mut g, &mut diag);
    prof.linearize += t.elapsed().as_secs_f64();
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
    if !observer.observe(&info0) {
        stop = Some(rtr::StopReason::Interrupted);
    }
    history.push(info0);
    let mut delta = vec![0.0; 3 * nf];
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
        // Damped system: diagonal blocks are added here (D = diag(H), scaled by lambda).
        let t = Instant::now();
        let mut damped = values.clone();
        for (a, d) in diag.iter().enumerate() {
            let mut m = *d;
            for c in 0..3 {
                m[(c, c)] += lambda * d[(c, c)].max(1e-12);
            }
            damped.add(problem.pattern.diagonal(a), &m);
        }
        let ok = match &mut factor {
            Some(fct) => problem.pattern.refactor(&damped, fct).is_ok(),
            None => match problem.pattern.factor(&damped) {
                Ok(fct) => {
                    factor = Some(fct);
                    true
                }
                Err(_) => false,
            },
        };
        factorizations += 1;
        prof.factor += t.elapsed().as_secs_f64();
        if !ok {
            // Not positive definite: more damping (GN falls back to LM damping here).
            lambda = if lambda > 0.0 {
                lambda * nu
            } else {
                settings.lambda0
            };
            nu *= 2.0;
            continue;
        }
        let t = Instant::now();
        delta.iter_mut().zip(&g).for_each(|(d, gv)| *d = -gv);
        if let Some(fct) = &factor {
            fct.solve_in_place(&mut delta);
        }
        prof.solve += t.elapsed().as_secs_f64();
        // Predicted decrease of the undamped quadratic model: -g.d - 1/2 d.H d = 1/2 d.(lambda D d) - 1/2 g.d
        let gd: f64 = g.iter().zip(&delta).map(|(a, b)| a * b).sum();
        let mut dd = 0.0;
        for (a, d) in diag.iter().enumerate() {
            for c in 0..3 {
                dd += lambda * d[(c, c)].max(1e-12) * delta[3 * a + c] * delta[3 * a + c];
            }
        }
        let predicted = 0.5 * (dd - gd);
        let t = Instant::now();
        let x_new: Vec<Pose2> = x
            .iter()
            .enumerate()
            .map(|(v, p)| match graph.free_index(v) {
                Some(a) => p.compose(&Pose2::exp(&Vector3::new(
                    delta[3 * a],
                    delta[3 * a + 1],
                    delta[3 * a + 2],
                ))),
                None => *p,
            })
            .collect();
        let f_new = problem.cost(&x_new);
        prof.evaluate += t.elapsed().as_secs_f64();
        let rho = (f - f_new) / predicted.max(f64::MIN_POSITIVE);
        let accepted = match settings.method {
            Method::GaussNewton => f_new.is_finite(),
            Method::LevenbergMarquardt => rho > 0.0 && f_new.is_finite(),
        };
        let used_lambda = lambda;
        if accepted {
            let f_old = f;
            x = x_new;
            let t = Instant::now();
            (f, gnorm) = linearize(&x, &mut values, &mut g, &mut diag);
            prof.linearize += t.elapsed().as_secs_f64();
            if settings.method == Method::LevenbergMarquardt {
                lambda *= (1.0 - (2.0 * rho - 1.0).powi(3)).max(1.0 / 3.0);
                nu = 2.0;
            }
            if (f_old - f).abs() <= settings.rel_decrease_tol * f_old.abs() && gnorm > grad_tol {
                stop = Some(rtr::StopReason::RelativeDecrease);
            }
        } else {
            lambda *= nu;
            nu *= 2.0;
            // Damping this large means no step the cost can resolve exists: stalled at rounding level.
            if lambda > 1e16 {
                stop = Some(rtr::StopReason::RelativeDecrease);
            }
        }
        let info = rtr::IterInfo {
            k,
            time_s: start.elapsed().as_secs_f64(),
            cost: f,
            grad_norm: gnorm,
            radius: used_lambda,
            rho,
            accepted,
            inner_iterations: 1,
            tcg_stop: None,
        };
        if !observer.observe(&info) && stop.is_none() {
            stop = Some(rtr::StopReason::Interrupted);
        }
        history.push(info);
    }
    prof.total = start.elapsed().as_secs_f64();
    Ok(LmResult {
        poses: x,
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
    })
}

#[cfg(test)]
mod tests;
