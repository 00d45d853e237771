//! A generic Riemannian trust-region method (RTR) with the Steihaug-Toint truncated conjugate-gradient
//! (tCG) inner solver, as used by PUDQ-RTR (Warke et al., Sec. IV, eqs. 14-18, Algorithm 1) and by the
//! Riemannian staircase of SE-Sync.
//!
//! Notation follows Boumal, "An Introduction to Optimization on Smooth Manifolds", Sec. 6.4-6.5:
//! the model `m_k(s) = f(x_k) + <grad f(x_k), s> + 1/2 <s, H_k s>` (eq. 14) is minimized over
//! `||s|| <= Delta_k` (eq. 15) by tCG, stopped when the residual satisfies
//! `||r_j|| <= ||r_0|| min(||r_0||^theta, kappa)` (no looser than `grad_tol / 2` once that is in
//! reach: [`Settings::tcg_finish`]), on negative curvature, or on the boundary.
//! The ratio `rho_k` (eq. 16) drives the radius update (eq. 17) and the acceptance test (eq. 18).
//!
//! A problem supplies its manifold through [`Problem`]: tangent vectors are flat `f64` slices with the
//! Euclidean inner product (an orthonormal basis or an embedded representation); the problem keeps
//! them tangent (its Hessian and preconditioner map tangent vectors to tangent vectors).
//!
//! With a preconditioner `P ~ H^-1`, the trust region is measured in the `P^-1`-norm, as in
//! Steihaug's method, manopt and SE-Sync; with the identity preconditioner this is the paper's
//! Euclidean ball.
#![warn(missing_docs)]

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;
use thiserror::Error;

/// A smooth cost on a manifold, with a quadratic model at the current point.
pub trait Problem {
    /// A point of the manifold.
    type Point: Clone;

    /// Length of the flat representation of a tangent vector.
    fn tangent_len(&self) -> usize;

    /// The cost `f(x)`.
    fn cost(&mut self, x: &Self::Point) -> f64;

    /// Evaluates `f(x)` and writes the Riemannian gradient into `grad`; caches whatever
    /// [`Problem::hess_vec`] and [`Problem::precondition`] need at `x` (Jacobians, factorizations).
    fn linearize(&mut self, x: &Self::Point, grad: &mut [f64]) -> f64;

    /// Evaluates `f` at a trial point `x` (the retracted tCG step). A problem may linearize there as
    /// well, writing the gradient into `grad`, and return `true`: [`Problem::accept_trial`] then
    /// makes that linearization current, so an accepted step costs one pass over the data instead
    /// of two. The model at the current point must be in place again for the next subproblem if
    /// the step is rejected: kept aside, or rebuilt in [`Problem::step_rejected`]. The cost must be
    /// what [`Problem::cost`] returns, bit for bit. Default: [`Problem::cost`] alone (`false`).
    fn trial(&mut self, x: &Self::Point, grad: &mut [f64]) -> (f64, bool) {
        let _ = grad;
        (self.cost(x), false)
    }

    /// Makes the linearization of the last [`Problem::trial`] (one that returned `true`) current,
    /// as [`Problem::linearize`] at that point would. Default: nothing.
    fn accept_trial(&mut self) {}

    /// Called once per linearized point, just before its first trust-region subproblem (so never after
    /// the point that meets the stopping test): build what only the model needs, e.g. a preconditioner
    /// factorization. Default: nothing.
    fn prepare_model(&mut self) {}

    /// Told how each trust-region subproblem ended (tCG's stop reason and its iterations), e.g. to
    /// decide whether a preconditioner from an earlier point is still good. Default: nothing.
    fn subproblem_solved(&mut self, _stop: TcgStop, _inner_iterations: usize) {}

    /// Told that the last step was rejected; the next subproblem is at the same point `x` (e.g. to
    /// replace a preconditioner from an earlier point by this point's, or to rebuild the model a
    /// [`Problem::trial`] displaced). Default: nothing.
    fn step_rejected(&mut self, x: &Self::Point) {
        let _ = x;
    }

    /// `out = H v`, the (approximate) Hessian at the last linearized point applied to `v`.
    fn hess_vec(&self, v: &[f64], out: &mut [f64]);

    /// [`Problem::hess_vec`], returning `<v, H v>` summed in index order (a problem may fuse the
    /// two passes, bit for bit). Default: the product, then the dot product.
    fn hess_vec_dot(&self, v: &[f64], out: &mut [f64]) -> f64 {
        self.hess_vec(v, out);
        dot(v, out)
    }

    /// `out = P r`, a symmetric positive definite approximation of `H^-1` (default: identity).
    fn precondition(&self, r: &[f64], out: &mut [f64]) {
        out.copy_from_slice(r);
    }

    /// The retraction `R_x(v)`.
    fn retract(&self, x: &Self::Point, v: &[f64]) -> Self::Point;
}

/// Invalid settings.
#[derive(Debug, Error, PartialEq)]
pub enum SettingsError {
    /// A parameter outside its valid range.
    #[error("invalid trust-region setting {name} = {value}: {why}")]
    OutOfRange {
        /// Parameter name.
        name: &'static str,
        /// Its value.
        value: f64,
        /// The valid range.
        why: &'static str,
    },
}

/// RTR and tCG parameters. Defaults are the paper's (Sec. VI-B).
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    /// Stop when `||grad f|| <= grad_tol` (`eps_g`). Default `1e-2`. Range: `> 0`.
    pub grad_tol: f64,
    /// Initial radius `Delta_0`. Default `100`. Range: `(0, delta_max]`.
    pub delta0: f64,
    /// Maximum radius `Delta_bar`. Default `1e6`. Range: `> 0`.
    pub delta_max: f64,
    /// Acceptance threshold `rho'`. Default `1e-2`. Range: `(0, 1/4)`.
    pub rho_prime: f64,
    /// tCG linear-convergence target `kappa`. Default `0.05`. Range: `(0, 1)`.
    pub kappa: f64,
    /// tCG superlinear-convergence exponent `theta`. Default `0.25`. Range: `(0, 1]`.
    pub theta: f64,
    /// Maximum outer iterations. Default `1000`.
    pub max_iterations: usize,
    /// Maximum tCG iterations per outer iteration; `None` = the tangent dimension. Default `None`.
    pub max_inner_iterations: Option<usize>,
    /// Wall-clock limit in seconds. Default `None`.
    pub time_limit: Option<f64>,
    /// Also stop when an accepted step decreases the cost by less than this fraction of it
    /// (SE-Sync's `rel_func_decrease_tol`). Default `None` (the paper stops on the gradient only).
    pub rel_decrease_tol: Option<f64>,
    /// Rounding guard of eq. 16: both the actual and the predicted decrease are shifted by
    /// `rho_regularization * eps * max(1, |f|)` so that rho stays meaningful when both are at the
    /// rounding level of `f`. manopt uses 1e3; that shift can exceed the predicted decrease on
    /// large-cost problems and make rho accept steps the cost does not confirm. Default `10`.
    pub rho_regularization: f64,
    /// The cost's rounding band, in units of `eps * max(1, |f|)`: a step whose model decrease and
    /// cost change both lie inside it cannot be judged by the cost (the rounding of the residuals
    /// of 10^4 edges moves `f` by 10-100 `eps |f|`), so it is judged by the gradient instead:
    /// accepted when `||grad f||` at the trial point is smaller. Without this, iterates whose
    /// remaining decrease is below the rounding (stiff problems: city10000's |grad| 0.15 is a decrease
    /// of 3e-11 in 1.6e4) are rejected until the radius collapses, and the solve stalls above
    /// `grad_tol` depending on the rounding of the factorization. Default `1e3` (manopt's level);
    /// `0` judges every step by the cost alone.
    pub rounding_band: f64,
    /// Scale the absolute quantities (`grad_tol`, `delta0`, `delta_max`) to the data, so that
    /// multiplying every information matrix by a constant gives the same iterates (see
    /// [`DataScale`]). Default `None` (the settings are used as given).
    pub data_scale: Option<DataScale>,
    /// Not in the paper: once `kappa^2 ||grad f|| <= grad_tol / 2` (at most a `1 / kappa^2`
    /// decrease of the gradient is left, within Gauss-Newton's rate near a minimum: 40-200x per
    /// iteration measured on the city maps), tCG also stops no earlier than `||r|| <= grad_tol / 2`.
    /// Its residual is the linear model's gradient at the step, so the step can end the solve,
    /// where the paper's `kappa` would stop it short and leave one more outer iteration (one more
    /// linearization and preconditioner, and a new tCG solve from zero). Default `false`, the
    /// paper's rule, which SE-Sync's staircase keeps (with this on, its polished Grid1000_5
    /// estimate moves off SE-Sync C++'s, and its tCG steps change on most published trials, e.g.
    /// M3500_5 721 -> 847); PUDQ-RTR turns it on (`pudq_pgo::PgoSettings`).
    pub tcg_finish: bool,
}

/// What makes the absolute settings scale with the data.
///
/// PGO costs are sums of whitened squared residuals: with information that whitens them (every
/// published trial) the cost per measurement `f / m` of a good estimate (the chordal
/// initialization: 2-10 on the published trials) lies in `[0.1, 100]`, and `grad_tol` (the paper's
/// `eps_g = 1e-2`) is used as given. Multiplying every information matrix by `s` multiplies `f`, the
/// gradient and the Hessian by `s`, so the test `||grad|| <= grad_tol` alone passes at once for
/// small `s` and never for large `s`. The caller therefore judges the data once, at a good estimate
/// (`tolerance_factor`, from [`tolerance_factor`]: `f / m` over the nearer band edge outside the
/// band, 1 inside), and the tolerance is `grad_tol * tolerance_factor`, floored at
/// [`DataScale::grad_floor`] (the gradient of residuals at the rounding level, which lets
/// zero-residual problems stop). The factor is fixed for the run: judged at the current iterate, it
/// would also loosen the test at bad stationary points (random starts reach `f / m` of 5e3). The
/// radii, measured in the preconditioner's norm (which scales with `sqrt(s)`), are multiplied by
/// [`DataScale::radius_factor`]: 1 for every published trial.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DataScale {
    /// Number of measurements `m` (edges).
    pub measurements: usize,
    /// A typical information entry of the data (e.g. the median over edges of the largest diagonal
    /// entry of the information), in the units of the cost.
    pub information_scale: f64,
    /// The factor of the absolute tolerances ([`tolerance_factor`] of a good estimate's cost).
    pub tolerance_factor: f64,
}

impl DataScale {
    /// The gradient floor `1e-12 * information_scale * sqrt(m)`.
    pub fn grad_floor(&self) -> f64 {
        1e-12 * self.information_scale * (self.measurements as f64).sqrt()
    }

    /// The factor of the trust-region radii, `sqrt(max(1, information_scale / 1e8))` (the published
    /// trials' median information is 1e2-1e5). (Growing them with the number of measurements as
    /// well, so that the first steps of a 10^6-pose solve are not cut short, was measured to cost
    /// more rejected steps than it saved: 18 instead of 15 iterations.)
    pub fn radius_factor(&self) -> f64 {
        (self.information_scale / 1e8).max(1.0).sqrt()
    }

    /// The gradient tolerance: `grad_tol * tolerance_factor`, floored.
    pub fn grad_tol(&self, grad_tol: f64) -> f64 {
        (grad_tol * self.tolerance_factor).max(self.grad_floor())
    }

    /// An eigenvalue tolerance (e.g. SE-Sync's certificate `eta`): `eta * tolerance_factor`, floored
    /// at `1e-10 information_scale` (eigenvalues at the rounding level of the matrix, e.g. the exact
    /// zero modes of a zero-residual problem's certificate, stay inside it).
    pub fn eig_tol(&self, eta: f64) -> f64 {
        (eta * self.tolerance_factor).max(1e-10 * self.information_scale)
    }
}

/// The factor of the absolute tolerances for an estimate of cost `cost` over `m` measurements: 1
/// while `f / m` is in `[0.1, 100]`, else `f / m` divided by the nearer band edge (see
/// [`DataScale`]).
pub fn tolerance_factor(cost: f64, measurements: usize) -> f64 {
    let q = cost.abs() / measurements.max(1) as f64;
    if !q.is_finite() {
        1.0
    } else if q < 0.1 {
        q / 0.1
    } else if q > 100.0 {
        q / 100.0
    } else {
        1.0
    }
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            grad_tol: 1e-2,
            delta0: 100.0,
            delta_max: 1e6,
            rho_prime: 1e-2,
            kappa: 0.05,
            theta: 0.25,
            max_iterations: 1000,
            max_inner_iterations: None,
            time_limit: None,
            rel_decrease_tol: None,
            rho_regularization: 10.0,
            rounding_band: 1e3,
            data_scale: None,
            tcg_finish: false,
        }
    }
}

/// `factor eps max(1, |f|)`: the unit of the rounding guard of rho and of the rounding band.
fn rounding_level(f: f64, factor: f64) -> f64 {
    f.abs().max(1.0) * f64::EPSILON * factor
}

impl Settings {
    /// The largest cost increase an accepted step from cost `f` with agreement `rho` can make
    /// (Lemma 4 up to rounding): the guard of rho when the cost accepted it (`rho > rho_prime`),
    /// else the rounding band, inside which the gradient accepted it.
    pub fn accepted_increase_bound(&self, f: f64, rho: f64) -> f64 {
        let factor = if rho > self.rho_prime {
            self.rho_regularization
        } else {
            self.rounding_band
        };
        rounding_level(f, factor)
    }

    /// Checks every parameter's range.
    pub fn validate(&self) -> Result<(), SettingsError> {
        let check = |ok: bool, name, value, why| {
            if ok {
                Ok(())
            } else {
                Err(SettingsError::OutOfRange { name, value, why })
            }
        };
        check(
            self.grad_tol > 0.0,
            "grad_tol",
            self.grad_tol,
            "must be > 0",
        )?;
        check(
            self.delta_max > 0.0,
            "delta_max",
            self.delta_max,
            "must be > 0",
        )?;
        check(
            self.delta0 > 0.0 && self.delta0 <= self.delta_max,
            "delta0",
            self.delta0,
            "must be in (0, delta_max]",
        )?;
        check(
            self.rho_prime > 0.0 && self.rho_prime < 0.25,
            "rho_prime",
            self.rho_prime,
            "must be in (0, 1/4)",
        )?;
        check(
            self.kappa > 0.0 && self.kappa < 1.0,
            "kappa",
            self.kappa,
            "must be in (0, 1)",
        )?;
        check(
            self.theta > 0.0 && self.theta <= 1.0,
            "theta",
            self.theta,
            "must be in (0, 1]",
        )?;
        if let Some(t) = self.time_limit {
            check(t > 0.0, "time_limit", t, "must be > 0")?;
        }
        check(
            self.rho_regularization >= 0.0,
            "rho_regularization",
            self.rho_regularization,
            "must be >= 0",
        )?;
        check(
            self.rounding_band >= 0.0,
            "rounding_band",
            self.rounding_band,
            "must be >= 0",
        )?;
        if let Some(t) = self.rel_decrease_tol {
            check(t >= 0.0, "rel_decrease_tol", t, "must be >= 0")?;
        }
        Ok(())
    }
}

/// Why tCG stopped (manopt's names).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TcgStop {
    /// A direction of non-positive curvature was found; the step goes to the boundary.
    NegativeCurvature,
    /// The next iterate would leave the trust region; the step stops on the boundary.
    ExceededTrustRegion,
    /// `||r|| <= kappa ||r_0||`.
    ReachedTargetLinear,
    /// `||r|| <= ||r_0||^(1 + theta)`.
    ReachedTargetSuperlinear,
    /// `||r|| <= grad_tol / 2`, tighter than the two targets above ([`Settings::tcg_finish`]).
    ReachedTolerance,
    /// The inner iteration limit.
    MaxInnerIterations,
    /// The model value increased (rounding); the previous iterate is returned.
    ModelIncreased,
}

impl TcgStop {
    /// `true` when the step lies on the trust-region boundary.
    pub fn on_boundary(&self) -> bool {
        matches!(
            self,
            TcgStop::NegativeCurvature | TcgStop::ExceededTrustRegion
        )
    }
}

/// Why RTR stopped. Not converging is a status, not an error.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopReason {
    /// `||grad f|| <= grad_tol`.
    GradientTolerance,
    /// An accepted step decreased the cost by less than `rel_decrease_tol`.
    RelativeDecrease,
    /// `max_iterations` outer iterations were done.
    MaxIterations,
    /// `time_limit` elapsed.
    TimeLimit,
    /// An observer or [`request_stop`] asked to stop.
    Interrupted,
    /// The cost or gradient at the current point is not finite.
    NonFinite,
    /// The radius fell below `1e-12 delta0` through rejected steps: no step changes the cost by
    /// more than its rounding (the gradient's floor lies above `grad_tol`).
    Stalled,
}

impl StopReason {
    /// Short machine-readable name.
    pub fn name(&self) -> &'static str {
        match self {
            StopReason::GradientTolerance => "grad_tol",
            StopReason::RelativeDecrease => "rel_decrease",
            StopReason::MaxIterations => "max_iterations",
            StopReason::TimeLimit => "time_limit",
            StopReason::Interrupted => "interrupted",
            StopReason::NonFinite => "non_finite",
            StopReason::Stalled => "stalled",
        }
    }
}

/// What one outer iteration did (iteration 0 describes the initial point).
#[derive(Clone, Debug, PartialEq)]
pub struct IterInfo {
    /// Outer iteration index.
    pub k: usize,
    /// Seconds since the start.
    pub time_s: f64,
    /// Cost at the current iterate (after this iteration's acceptance decision).
    pub cost: f64,
    /// Gradient norm at the current iterate.
    pub grad_norm: f64,
    /// Radius used by this iteration's subproblem.
    pub radius: f64,
    /// Agreement ratio `rho_k` (NaN for iteration 0).
    pub rho: f64,
    /// Whether the step was accepted.
    pub accepted: bool,
    /// tCG iterations of this outer iteration.
    pub inner_iterations: usize,
    /// Why tCG stopped (`None` for iteration 0).
    pub tcg_stop: Option<TcgStop>,
}

static STOP_REQUESTED: AtomicBool = AtomicBool::new(false);

/// Asks every solve of this process, running or to come, to stop after its current outer
/// iteration with [`StopReason::Interrupted`] and the iterate reached (`pgo solve` on Ctrl-C). An
/// atomic store, so a signal handler may call it.
pub fn request_stop() {
    STOP_REQUESTED.store(true, Ordering::SeqCst);
}

/// Whether [`request_stop`] was called.
pub fn stop_requested() -> bool {
    STOP_REQUESTED.load(Ordering::SeqCst)
}

/// Shows `info` to `observer` and tells whether the solve goes on: neither the observer nor
/// [`request_stop`] asked to stop. Every solver's loop (this crate's, LM's) asks this once per
/// outer iteration and once for the initial point.
pub fn keep_going(observer: &mut dyn Observer, info: &IterInfo) -> bool {
    observer.observe(info) && !stop_requested()
}

/// Receives per-iteration information; returning `false` stops the solver.
pub trait Observer {
    /// Called once for the initial point and after every outer iteration.
    fn observe(&mut self, info: &IterInfo) -> bool;
}

/// An observer that does nothing.
pub struct Silent;
impl Observer for Silent {
    fn observe(&mut self, _: &IterInfo) -> bool {
        true
    }
}

impl<F: FnMut(&IterInfo) -> bool> Observer for F {
    fn observe(&mut self, info: &IterInfo) -> bool {
        self(info)
    }
}

/// The result of a run.
#[derive(Clone, Debug)]
pub struct Report<P> {
    /// The final iterate.
    pub x: P,
    /// Why the run stopped.
    pub stop: StopReason,
    /// Outer iterations done.
    pub iterations: usize,
    /// Total tCG iterations.
    pub inner_iterations: usize,
    /// Final cost.
    pub cost: f64,
    /// Final gradient norm.
    pub grad_norm: f64,
    /// The gradient tolerance in force at the final iterate (`grad_tol`, scaled by
    /// [`Settings::data_scale`] when set).
    pub grad_tol: f64,
    /// Per-iteration history, starting with iteration 0.
    pub history: Vec<IterInfo>,
    /// Wall time in seconds.
    pub time_s: f64,
}

/// Neumaier's compensated summation: the error of a sum of many terms stays at the rounding of the
/// result (`eps |sum|`) instead of growing with their number. Costs of large graphs need it: the
/// acceptance ratio compares cost differences at the level of the predicted decrease, and plain
/// summation of 2e5 edge terms is off by ~1e-8 on a cost of 1.5e5, more than that decrease near
/// the solution.
#[derive(Clone, Copy, Debug, Default)]
pub struct CompensatedSum {
    sum: f64,
    c: f64,
}

impl CompensatedSum {
    /// Adds a term.
    #[inline]
    pub fn add(&mut self, x: f64) {
        let t = self.sum + x;
        if self.sum.abs() >= x.abs() {
            self.c += (self.sum - t) + x;
        } else {
            self.c += (x - t) + self.sum;
        }
        self.sum = t;
    }

    /// The sum.
    #[inline]
    pub fn value(&self) -> f64 {
        self.sum + self.c
    }
}

impl std::iter::Sum<f64> for CompensatedSum {
    fn sum<I: Iterator<Item = f64>>(iter: I) -> Self {
        let mut s = CompensatedSum::default();
        for x in iter {
            s.add(x);
        }
        s
    }
}

/// `a . b`, summed in index order (the tCG's dot products).
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn axpy(alpha: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += alpha * xi;
    }
}

/// Workspace and result of one tCG solve.
struct Tcg {
    eta: Vec<f64>,
    heta: Vec<f64>,
    r: Vec<f64>,
    z: Vec<f64>,
    delta: Vec<f64>,
    hdelta: Vec<f64>,
    eta_prev: Vec<f64>,
    heta_prev: Vec<f64>,
    /// `||eta||_P`, the step's length in the trust region's norm.
    eta_norm: f64,
}

impl Tcg {
    fn new(n: usize) -> Self {
        let v = || vec![0.0; n];
        Tcg {
            eta: v(),
            heta: v(),
            r: v(),
            z: v(),
            delta: v(),
            hdelta: v(),
            eta_prev: v(),
            heta_prev: v(),
            eta_norm: 0.0,
        }
    }

    /// Steihaug-Toint tCG (Boumal Alg. 6.3 with preconditioning as in manopt's `trs_tCG`).
    /// Leaves the step in `eta` and `H eta` in `heta`; returns (stop reason, iterations).
    fn solve<P: Problem>(
        &mut self,
        problem: &P,
        grad: &[f64],
        radius: f64,
        s: &Settings,
        max_inner: usize,
        grad_tol: f64,
    ) -> (TcgStop, usize) {
        self.eta.iter_mut().for_each(|v| *v = 0.0);
        self.heta.iter_mut().for_each(|v| *v = 0.0);
        self.eta_norm = 0.0;
        self.r.copy_from_slice(grad);
        let r0_norm = dot(&self.r, &self.r).sqrt();
        problem.precondition(&self.r, &mut self.z);
        let mut z_r = dot(&self.z, &self.r);
        // delta = -z; the P^-1-norms of eta and delta are tracked incrementally.
        for (d, z) in self.delta.iter_mut().zip(&self.z) {
            *d = -z;
        }
        let (mut e_pe, mut e_pd, mut d_pd) = (0.0, 0.0, z_r);
        let mut model = 0.0;
        let paper_target = r0_norm * r0_norm.powf(s.theta).min(s.kappa);
        let finish = 0.5 * grad_tol;
        let target = if s.tcg_finish && s.kappa * s.kappa * r0_norm <= finish {
            paper_target.min(finish)
        } else {
            paper_target
        };
        let r2 = radius * radius;
        for j in 1..=max_inner {
            let d_hd = problem.hess_vec_dot(&self.delta, &mut self.hdelta);
            let alpha = z_r / d_hd;
            let e_pe_new = e_pe + 2.0 * alpha * e_pd + alpha * alpha * d_pd;
            if d_hd <= 0.0 || e_pe_new >= r2 || !alpha.is_finite() {
                // Step to the boundary along delta: tau >= 0 with ||eta + tau delta||_P = radius.
                let disc = (e_pd * e_pd + d_pd * (r2 - e_pe)).max(0.0);
                let tau = (-e_pd + disc.sqrt()) / d_pd;
                axpy(tau, &self.delta, &mut self.eta);
                axpy(tau, &self.hdelta, &mut self.heta);
                self.eta_norm = radius;
                let stop = if d_hd <= 0.0 {
                    TcgStop::NegativeCurvature
                } else {
                    TcgStop::ExceededTrustRegion
                };
                return (stop, j);
            }
            // The new eta and H eta go into the spare buffers (the current ones are kept in case
            // the model increases), with the model's two dot products and the residual's update
            // and norm in the same pass: one pass over the vectors where copies, updates and dots
            // took six (at 10^6 poses each pass is 24 MB; the residual is not used once the model
            // increases). Every term and sum is the separate loops' in their order.
            let n = self.eta.len();
            let (eta, delta, grad) = (&self.eta[..n], &self.delta[..n], &grad[..n]);
            let (heta, hdelta) = (&self.heta[..n], &self.hdelta[..n]);
            let (eta_new, heta_new) = (&mut self.eta_prev[..n], &mut self.heta_prev[..n]);
            let r = &mut self.r[..n];
            let (mut e_g, mut e_he, mut r_r) = (-0.0, -0.0, -0.0);
            for k in 0..n {
                let e = eta[k] + alpha * delta[k];
                let he = heta[k] + alpha * hdelta[k];
                eta_new[k] = e;
                heta_new[k] = he;
                e_g += e * grad[k];
                e_he += e * he;
                r[k] += alpha * hdelta[k];
                r_r += r[k] * r[k];
            }
            std::mem::swap(&mut self.eta, &mut self.eta_prev);
            std::mem::swap(&mut self.heta, &mut self.heta_prev);
            let e_pe_prev = std::mem::replace(&mut e_pe, e_pe_new);
            self.eta_norm = e_pe.max(0.0).sqrt();
            // Model value <eta, g> + 1/2 <eta, H eta> must decrease.
            let new_model = e_g + 0.5 * e_he;
            if new_model >= model {
                std::mem::swap(&mut self.eta, &mut self.eta_prev);
                std::mem::swap(&mut self.heta, &mut self.heta_prev);
                self.eta_norm = e_pe_prev.max(0.0).sqrt();
                return (TcgStop::ModelIncreased, j);
            }
            model = new_model;
            let r_norm = f64::sqrt(r_r);
            if r_norm <= target {
                let stop = if target < paper_target {
                    TcgStop::ReachedTolerance
                } else if s.kappa < r0_norm.powf(s.theta) {
                    TcgStop::ReachedTargetLinear
                } else {
                    TcgStop::ReachedTargetSuperlinear
                };
                return (stop, j);
            }
            if j == max_inner {
                // The last step: its preconditioned residual would not be used.
                break;
            }
            problem.precondition(&self.r, &mut self.z);
            let z_r_old = z_r;
            z_r = dot(&self.z, &self.r);
            let beta = z_r / z_r_old;
            for (d, z) in self.delta.iter_mut().zip(&self.z) {
                *d = -z + beta * *d;
            }
            e_pd = beta * (e_pd + alpha * d_pd);
            d_pd = z_r + beta * beta * d_pd;
        }
        (TcgStop::MaxInnerIterations, max_inner)
    }
}

/// Runs RTR (Algorithm 1) from `x0`.
pub fn solve<P: Problem>(
    problem: &mut P,
    x0: P::Point,
    settings: &Settings,
    observer: &mut dyn Observer,
) -> Result<Report<P::Point>, SettingsError> {
    settings.validate()?;
    let start = Instant::now();
    let n = problem.tangent_len();
    let max_inner = settings.max_inner_iterations.unwrap_or(n).max(1);
    let mut x = x0;
    let mut grad = vec![0.0; n];
    let mut grad_trial = vec![0.0; n];
    let mut f = problem.linearize(&x, &mut grad);
    let mut grad_norm = dot(&grad, &grad).sqrt();
    let radius_factor = settings.data_scale.map_or(1.0, |d| d.radius_factor());
    let delta_max = settings.delta_max * radius_factor;
    let grad_tol = match settings.data_scale {
        Some(d) => d.grad_tol(settings.grad_tol),
        None => settings.grad_tol,
    };
    let mut radius = settings.delta0 * radius_factor;
    let mut tcg = Tcg::new(n);
    let mut history = vec![IterInfo {
        k: 0,
        time_s: 0.0,
        cost: f,
        grad_norm,
        radius,
        rho: f64::NAN,
        accepted: true,
        inner_iterations: 0,
        tcg_stop: None,
    }];
    let mut total_inner = 0;
    let mut k = 0;
    let mut model_ready = false;
    let mut stop = if keep_going(observer, &history[0]) {
        None
    } else {
        Some(StopReason::Interrupted)
    };
    while stop.is_none() {
        if !f.is_finite() || !grad_norm.is_finite() {
            stop = Some(StopReason::NonFinite);
            break;
        }
        if grad_norm <= grad_tol {
            stop = Some(StopReason::GradientTolerance);
            break;
        }
        if k >= settings.max_iterations {
            stop = Some(StopReason::MaxIterations);
            break;
        }
        if settings
            .time_limit
            .is_some_and(|t| start.elapsed().as_secs_f64() >= t)
        {
            stop = Some(StopReason::TimeLimit);
            break;
        }
        k += 1;
        if !model_ready {
            problem.prepare_model();
            model_ready = true;
        }
        let (tcg_stop, inner) = tcg.solve(problem, &grad, radius, settings, max_inner, grad_tol);
        problem.subproblem_solved(tcg_stop, inner);
        total_inner += inner;
        let x_prop = problem.retract(&x, &tcg.eta);
        // With `speculative`, `grad_trial` holds the gradient at x_prop and the model at x is kept.
        let (f_prop, speculative) = problem.trial(&x_prop, &mut grad_trial);
        // eq. 16, with a rounding guard on both terms (see `Settings::rho_regularization`).
        let reg = rounding_level(f, settings.rho_regularization);
        let model_decrease = -dot(&grad, &tcg.eta) - 0.5 * dot(&tcg.eta, &tcg.heta);
        let rho = if f_prop.is_finite() {
            (f - f_prop + reg) / (model_decrease + reg)
        } else {
            f64::NEG_INFINITY
        };
        // Inside the cost's rounding band the gradient judges (see `Settings::rounding_band`); a
        // change of the cost beyond the band, either way, is resolved and judged by rho.
        let band = rounding_level(f, settings.rounding_band);
        let in_band = model_decrease > 0.0
            && model_decrease <= band
            && f_prop.is_finite()
            && (f_prop - f).abs() <= band;
        // The cost and gradient at x_prop when the gradient accepted it (already linearized there).
        let mut by_gradient = None;
        let (accepted, shrink, grow) = if in_band {
            let f_trial = if speculative {
                f_prop
            } else {
                problem.linearize(&x_prop, &mut grad_trial)
            };
            let better = f_trial.is_finite()
                && f_trial - f <= band
                && dot(&grad_trial, &grad_trial).sqrt() < grad_norm;
            if better {
                by_gradient = Some(f_trial);
            } else if !speculative {
                // Restore the model at x.
                problem.linearize(&x, &mut grad);
            }
            (better, !better, better && tcg_stop.on_boundary())
        } else {
            // eq. 18: accept when the model agrees. Then f decreases (Lemma 4) up to the rounding
            // guard `reg` in rho, which lets converged iterates move by rounding-level amounts.
            let shrink = rho < 0.25 || !rho.is_finite();
            (
                rho > settings.rho_prime && model_decrease > 0.0,
                shrink,
                !shrink && rho > 0.75 && tcg_stop.on_boundary(),
            )
        };
        let used_radius = radius;
        // eq. 17. A step that ended inside the region shrinks the radius from its own length: a
        // radius that still contains the rejected step would give the same step again.
        if shrink {
            radius = 0.25 * radius.min(tcg.eta_norm);
        } else if grow {
            radius = (2.0 * radius).min(delta_max);
        }
        if !accepted {
            problem.step_rejected(&x);
            if radius < 1e-12 * settings.delta0 * radius_factor {
                stop = Some(StopReason::Stalled);
            }
        }
        if accepted {
            let f_old = f;
            x = x_prop;
            if speculative {
                problem.accept_trial();
                f = f_prop;
                std::mem::swap(&mut grad, &mut grad_trial);
            } else if let Some(f_trial) = by_gradient {
                f = f_trial;
                std::mem::swap(&mut grad, &mut grad_trial);
            } else {
                f = problem.linearize(&x, &mut grad);
            }
            model_ready = false;
            grad_norm = dot(&grad, &grad).sqrt();
            if let Some(tol) = settings.rel_decrease_tol
                && (f_old - f) <= tol * f_old.abs()
            {
                stop = Some(StopReason::RelativeDecrease);
            }
        }
        let info = IterInfo {
            k,
            time_s: start.elapsed().as_secs_f64(),
            cost: f,
            grad_norm,
            radius: used_radius,
            rho,
            accepted,
            inner_iterations: inner,
            tcg_stop: Some(tcg_stop),
        };
        if !keep_going(observer, &info) && stop.is_none() {
            stop = Some(StopReason::Interrupted);
        }
        history.push(info);
    }
    Ok(Report {
        x,
        stop: stop.unwrap_or(StopReason::MaxIterations),
        iterations: k,
        inner_iterations: total_inner,
        cost: f,
        grad_norm,
        grad_tol,
        history,
        time_s: start.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests;
