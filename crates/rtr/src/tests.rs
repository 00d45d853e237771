//! RTR on a toy manifold with a known optimum: the Rayleigh quotient `x^T A x` on the unit sphere,
//! minimized by the eigenvector of the smallest eigenvalue.

use super::*;

struct Rayleigh {
    a: Vec<Vec<f64>>,
    x: Vec<f64>,
    precond: bool,
}

impl Rayleigh {
    fn av(&self, v: &[f64]) -> Vec<f64> {
        self.a.iter().map(|row| dot(row, v)).collect()
    }
    fn project(x: &[f64], v: &mut [f64]) {
        let c = dot(x, v);
        axpy(-c, x, v);
    }
}

impl Problem for Rayleigh {
    type Point = Vec<f64>;
    fn tangent_len(&self) -> usize {
        self.a.len()
    }
    fn cost(&mut self, x: &Vec<f64>) -> f64 {
        dot(x, &self.av(x))
    }
    fn linearize(&mut self, x: &Vec<f64>, grad: &mut [f64]) -> f64 {
        self.x = x.clone();
        let ax = self.av(x);
        let f = dot(x, &ax);
        for (g, v) in grad.iter_mut().zip(&ax) {
            *g = 2.0 * v;
        }
        Self::project(x, grad);
        f
    }
    fn hess_vec(&self, v: &[f64], out: &mut [f64]) {
        // Riemannian Hessian of x^T A x on the sphere: 2 (P A v - (x^T A x) v).
        let av = self.av(v);
        let f = dot(&self.x, &self.av(&self.x));
        for k in 0..v.len() {
            out[k] = 2.0 * (av[k] - f * v[k]);
        }
        Self::project(&self.x, out);
    }
    fn precondition(&self, r: &[f64], out: &mut [f64]) {
        if self.precond {
            for k in 0..r.len() {
                out[k] = r[k] / (2.0 * self.a[k][k]);
            }
            Self::project(&self.x, out);
        } else {
            out.copy_from_slice(r);
        }
    }
    fn retract(&self, x: &Vec<f64>, v: &[f64]) -> Vec<f64> {
        let mut y: Vec<f64> = x.iter().zip(v).map(|(a, b)| a + b).collect();
        let n = dot(&y, &y).sqrt();
        y.iter_mut().for_each(|c| *c /= n);
        y
    }
}

fn problem(n: usize, precond: bool) -> Rayleigh {
    // A = diag(1..n) + a small symmetric coupling; its smallest eigenvalue is computed densely below.
    let mut a = vec![vec![0.0; n]; n];
    for i in 0..n {
        a[i][i] = 1.0 + i as f64;
        if i + 1 < n {
            a[i][i + 1] = 0.1;
            a[i + 1][i] = 0.1;
        }
    }
    Rayleigh {
        a,
        x: vec![],
        precond,
    }
}

fn min_eigenvalue(a: &[Vec<f64>]) -> f64 {
    let n = a.len();
    let m = nalgebra::DMatrix::from_fn(n, n, |i, j| a[i][j]);
    m.symmetric_eigenvalues().min()
}

#[test]
fn finds_the_smallest_eigenvalue_with_and_without_preconditioner() {
    for precond in [false, true] {
        let mut p = problem(30, precond);
        let lambda = min_eigenvalue(&p.a);
        let x0: Vec<f64> = (0..30).map(|k| 1.0 + (k as f64).sin()).collect();
        let x0 = p.retract(&x0, &vec![0.0; 30]);
        // Near the optimum f changes by ~||g||^2, so 1e-7 is as far as f64 resolves the gradient.
        let s = Settings {
            grad_tol: 1e-7,
            ..Settings::default()
        };
        let mut costs = Vec::new();
        let mut obs = |i: &IterInfo| {
            costs.push((i.cost, i.rho));
            true
        };
        let r = solve(&mut p, x0, &s, &mut obs).unwrap();
        assert_eq!(r.stop, StopReason::GradientTolerance, "precond {precond}");
        assert!((r.cost - lambda).abs() < 1e-12, "{} vs {lambda}", r.cost);
        assert!(r.grad_norm <= 1e-7);
        // Monotone decrease over accepted iterates (Lemma 4), up to rounding.
        assert!(
            costs
                .windows(2)
                .all(|w| w[1].0 <= w[0].0 + s.accepted_increase_bound(w[0].0, w[1].1)),
            "{costs:?}"
        );
        assert_eq!(r.history.len(), r.iterations + 1);
        assert_eq!(
            r.inner_iterations,
            r.history.iter().map(|h| h.inner_iterations).sum::<usize>()
        );
    }
}

#[test]
fn small_radius_forces_boundary_steps_and_growth() {
    let mut p = problem(10, false);
    let x0 = p.retract(&vec![1.0; 10], &[0.0; 10]);
    let s = Settings {
        delta0: 1e-3,
        grad_tol: 1e-7,
        ..Settings::default()
    };
    let r = solve(&mut p, x0, &s, &mut Silent).unwrap();
    assert_eq!(r.stop, StopReason::GradientTolerance);
    assert!(
        r.history
            .iter()
            .any(|h| h.tcg_stop == Some(TcgStop::ExceededTrustRegion))
    );
    assert!(
        r.history.iter().map(|h| h.radius).fold(0.0, f64::max) > 1e-3,
        "radius grew"
    );
}

#[test]
fn limits_and_observer_stop_the_run() {
    let mut p = problem(10, false);
    let x0 = p.retract(&vec![1.0; 10], &[0.0; 10]);
    let s = Settings {
        grad_tol: 1e-300,
        max_iterations: 3,
        ..Settings::default()
    };
    let r = solve(&mut p, x0.clone(), &s, &mut Silent).unwrap();
    assert_eq!((r.stop, r.iterations), (StopReason::MaxIterations, 3));
    let mut calls = 0;
    let mut stop_after_two = |_: &IterInfo| {
        calls += 1;
        calls < 2
    };
    let r = solve(&mut p, x0, &Settings::default(), &mut stop_after_two).unwrap();
    assert_eq!(r.stop, StopReason::Interrupted);
    assert_eq!(r.iterations, 1);
}

#[test]
fn invalid_settings_are_rejected() {
    let bad = [
        Settings {
            grad_tol: 0.0,
            ..Settings::default()
        },
        Settings {
            delta0: 2e6,
            ..Settings::default()
        },
        Settings {
            rho_prime: 0.3,
            ..Settings::default()
        },
        Settings {
            kappa: 1.5,
            ..Settings::default()
        },
        Settings {
            theta: 0.0,
            ..Settings::default()
        },
        Settings {
            time_limit: Some(-1.0),
            ..Settings::default()
        },
        Settings {
            rounding_band: -1.0,
            ..Settings::default()
        },
    ];
    for s in bad {
        assert!(s.validate().is_err(), "{s:?}");
    }
    assert!(Settings::default().validate().is_ok());
}

/// A stiff quadratic `c + lambda/2 ||x||^2` near its minimum, whose cost carries rounding-like
/// noise of `amp` (as a sum of many rounded residuals does): `-amp` at the start, `+amp` elsewhere,
/// so that the exact Newton step appears to increase the cost.
struct NoisyStiff {
    c: f64,
    lambda: f64,
    amp: f64,
    x0: Vec<f64>,
    /// Added to every gradient entry away from the start (a gradient the step does not reduce).
    grad_offset: f64,
    linearizations: usize,
}

impl NoisyStiff {
    fn f(&self, x: &[f64]) -> f64 {
        let noise = if x == self.x0.as_slice() {
            -self.amp
        } else {
            self.amp
        };
        self.c + 0.5 * self.lambda * dot(x, x) + noise
    }
}

impl Problem for NoisyStiff {
    type Point = Vec<f64>;
    fn tangent_len(&self) -> usize {
        self.x0.len()
    }
    fn cost(&mut self, x: &Vec<f64>) -> f64 {
        self.f(x)
    }
    fn linearize(&mut self, x: &Vec<f64>, grad: &mut [f64]) -> f64 {
        self.linearizations += 1;
        let offset = if x == &self.x0 { 0.0 } else { self.grad_offset };
        for (g, v) in grad.iter_mut().zip(x) {
            *g = self.lambda * v + offset;
        }
        self.f(x)
    }
    fn hess_vec(&self, v: &[f64], out: &mut [f64]) {
        for (o, a) in out.iter_mut().zip(v) {
            *o = self.lambda * a;
        }
    }
    fn retract(&self, x: &Vec<f64>, v: &[f64]) -> Vec<f64> {
        x.iter().zip(v).map(|(a, b)| a + b).collect()
    }
}

#[test]
fn steps_below_the_cost_rounding_are_judged_by_the_gradient() {
    // |grad| = 0.1 > grad_tol, but the remaining decrease (5e-11) is below the noise (1.1e-10,
    // 50 eps f), so the cost alone can never accept the Newton step.
    let make = || NoisyStiff {
        c: 1e4,
        lambda: 1e8,
        amp: 50.0 * f64::EPSILON * 1e4,
        x0: vec![6e-10, 8e-10],
        grad_offset: 0.0,
        linearizations: 0,
    };
    let by_cost = Settings {
        rounding_band: 0.0,
        ..Settings::default()
    };
    let mut p = make();
    let x0 = p.x0.clone();
    let r = solve(&mut p, x0, &by_cost, &mut Silent).unwrap();
    assert_eq!(r.stop, StopReason::Stalled);
    assert!(r.grad_norm > 0.09);

    let mut p = make();
    let x0 = p.x0.clone();
    let r = solve(&mut p, x0, &Settings::default(), &mut Silent).unwrap();
    assert_eq!(r.stop, StopReason::GradientTolerance);
    assert_eq!(r.iterations, 1);
    assert!(r.grad_norm < 1e-6, "{}", r.grad_norm);
    assert!(r.history[1].accepted && r.history[1].rho < 0.0);
    // The start, then the trial point (kept): no re-linearization after an accepted trial.
    assert_eq!(p.linearizations, 2);
    // A trial that does not reduce the gradient is undone: rejected, and x linearized again (until
    // the radius, shrunk from the step's length, stalls).
    let mut p = make();
    p.grad_offset = 1.0;
    let settings = Settings {
        max_iterations: 3,
        ..Settings::default()
    };
    let x0 = p.x0.clone();
    let r = solve(&mut p, x0, &settings, &mut Silent).unwrap();
    assert!(r.history.iter().skip(1).all(|h| !h.accepted));
    assert_eq!(r.x, p.x0);
    assert!(r.iterations >= 2);
    // The rejected Newton step (length |x0| = 1e-9, inside the radius 100) sets the next radius.
    assert!(
        (r.history[2].radius - 0.25e-9).abs() < 1e-22,
        "{}",
        r.history[2].radius
    );
    assert_eq!(p.linearizations, 1 + 2 * r.iterations);
}

#[test]
fn the_finishing_target_ends_the_solve_one_iteration_sooner() {
    // Without a preconditioner tCG gains little per step, so the paper's kappa stops the last
    // subproblems well short of the tolerance.
    let run = |tcg_finish: bool| {
        let mut p = problem(60, false);
        let x0: Vec<f64> = (0..60).map(|k| 1.0 + (k as f64).sin()).collect();
        let x0 = p.retract(&x0, &vec![0.0; 60]);
        let s = Settings {
            grad_tol: 1e-7,
            tcg_finish,
            ..Settings::default()
        };
        let r = solve(&mut p, x0, &s, &mut Silent).unwrap();
        (r, min_eigenvalue(&p.a), s)
    };
    let (paper, lambda, _) = run(false);
    let (finish, _, s) = run(true);
    for r in [&paper, &finish] {
        assert_eq!(r.stop, StopReason::GradientTolerance);
        assert!((r.cost - lambda).abs() < 1e-12, "{} vs {lambda}", r.cost);
    }
    assert!(
        finish.iterations < paper.iterations,
        "{} vs {} iterations",
        finish.iterations,
        paper.iterations
    );
    // The rule acts only within reach of the tolerance, so both runs agree until it first does,
    // and it ends the solve.
    let first = finish
        .history
        .iter()
        .position(|h| h.tcg_stop == Some(TcgStop::ReachedTolerance))
        .expect("the finishing target was reached");
    assert_eq!(first, finish.iterations, "it ends the last subproblem");
    let g = finish.history[first - 1].grad_norm;
    assert!(
        s.kappa * s.kappa * g <= 0.5 * s.grad_tol,
        "started at |grad| {g}"
    );
    for (a, b) in paper.history[..first].iter().zip(&finish.history[..first]) {
        assert_eq!((a.cost, a.inner_iterations), (b.cost, b.inner_iterations));
    }
}
