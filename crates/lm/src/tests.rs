use super::*;
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};

fn random_graph(n: usize, extra: usize, seed: u64) -> (PoseGraph, Vec<Pose2>) {
    let g = posegraph::synthetic::random_graph(n, extra, 0.1, seed);
    let init = posegraph::synthetic::perturb(&g.poses(), 0.2, seed + 1000);
    (g, init)
}

#[test]
fn jacobians_match_central_differences() {
    let mut rng = StdRng::seed_from_u64(1);
    for k in 0..200 {
        let xi = Pose2::new(
            rng.random_range(-3.0..3.0),
            rng.random_range(-3.0..3.0),
            rng.random_range(-3.1..3.1),
        );
        let xj = Pose2::new(
            rng.random_range(-3.0..3.0),
            rng.random_range(-3.0..3.0),
            rng.random_range(-3.1..3.1),
        );
        // Measurements near the relative pose (residual rotation away from pi), some exactly equal.
        let noise = if k % 10 == 0 {
            Pose2::identity()
        } else {
            Pose2::new(0.1, -0.2, rng.random_range(-1.0..1.0))
        };
        let z = xi.between(&xj).compose(&noise);
        let (_, ja, jb) = edge_jacobians(&z, &xi, &xj);
        let h = 1e-6;
        for c in 0..3 {
            let mut d = Vector3::zeros();
            d[c] = h;
            let r = |a: &Pose2, b: &Pose2| z.inverse().compose(&a.between(b)).log();
            let fa = (r(&xi.compose(&Pose2::exp(&d)), &xj) - r(&xi.compose(&Pose2::exp(&-d)), &xj))
                / (2.0 * h);
            let fb = (r(&xi, &xj.compose(&Pose2::exp(&d))) - r(&xi, &xj.compose(&Pose2::exp(&-d))))
                / (2.0 * h);
            assert!(
                (ja.column(c) - fa).norm() < 1e-6 * (1.0 + fa.norm()),
                "A col {c}: {} vs {fa}",
                ja.column(c)
            );
            assert!(
                (jb.column(c) - fb).norm() < 1e-6 * (1.0 + fb.norm()),
                "B col {c}: {} vs {fb}",
                jb.column(c)
            );
        }
    }
}

#[test]
fn edge_jacobians_are_bit_for_bit_the_pose_methods_composition() {
    // The linearization's shared rotations and sine-cosine pairs must not change a bit: the
    // reference is the plain composition of the Pose2 methods, including headings at +-pi (where
    // the inverse's heading wraps), zero, and residual angles on both sides of the series
    // thresholds.
    let reference = |z: &Pose2, xi: &Pose2, xj: &Pose2| {
        let tij = xi.between(xj);
        let e = z.inverse().compose(&tij).log();
        let jr_inv = right_jacobian(&e)
            .try_inverse()
            .unwrap_or_else(Matrix3::identity);
        (e, -jr_inv * adjoint(&tij.inverse()), jr_inv)
    };
    let pi = std::f64::consts::PI;
    let mut rng = StdRng::seed_from_u64(11);
    let special = [0.0, -0.0, pi, -pi, 0.5 * pi, 1e-6, -3e-5, 2e-4];
    for k in 0..4000 {
        let mut angle = || {
            if k % 4 == 0 {
                special[rng.random_range(0..special.len())]
            } else {
                rng.random_range(-pi..pi)
            }
        };
        let (a, b, c) = (angle(), angle(), angle());
        let xi = Pose2::new(rng.random_range(-9.0..9.0), rng.random_range(-9.0..9.0), a);
        let xj = Pose2::new(rng.random_range(-9.0..9.0), rng.random_range(-9.0..9.0), b);
        // Measurements at the relative pose up to a residual of heading c (or none).
        let z = xi.between(&xj).compose(&Pose2::new(0.01, -0.02, c));
        let zs = [z, xi.between(&xj), Pose2::new(z.x, z.y, a)];
        for z in zs {
            let (e, ja, jb) = edge_jacobians(&z, &xi, &xj);
            let (e0, ja0, jb0) = reference(&z, &xi, &xj);
            let bits = |m: &[f64]| m.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(e.as_slice()),
                bits(e0.as_slice()),
                "{z:?} {xi:?} {xj:?}"
            );
            assert_eq!(
                bits(ja.as_slice()),
                bits(ja0.as_slice()),
                "{z:?} {xi:?} {xj:?}"
            );
            assert_eq!(
                bits(jb.as_slice()),
                bits(jb0.as_slice()),
                "{z:?} {xi:?} {xj:?}"
            );
        }
    }
}

#[test]
fn rigid_motions_of_the_map_are_in_the_kernel_of_every_edge_jacobian() {
    // The multigrid's near-null space: moving every pose by one Exp(xi) on the left leaves each
    // residual unchanged, and in right-perturbation coordinates that motion is Ad(x_v^-1) xi.
    let mut rng = StdRng::seed_from_u64(6);
    let mut pose = || {
        Pose2::new(
            rng.random_range(-5.0..5.0),
            rng.random_range(-5.0..5.0),
            rng.random_range(-3.1..3.1),
        )
    };
    for _ in 0..100 {
        let (xi, xj, noise) = (pose(), pose(), pose());
        let z =
            xi.between(&xj)
                .compose(&Pose2::new(0.1 * noise.x, 0.1 * noise.y, 0.3 * noise.theta));
        let (_, ja, jb) = edge_jacobians(&z, &xi, &xj);
        let k = ja * adjoint(&xi.inverse()) + jb * adjoint(&xj.inverse());
        assert!(k.norm() < 1e-12 * (1.0 + ja.norm()), "{k}");
    }
}

#[test]
fn the_multigrid_linear_solver_reaches_the_cholesky_minimum() {
    // Large enough for a hierarchy of several levels (the coarsest is solved densely from 100
    // blocks), so the CG steps are inexact.
    let (g, init) = random_graph(3000, 1500, 7);
    let s = |linear_solver| LmSettings {
        linear_solver,
        grad_tol: 1e-6,
        rel_decrease_tol: 0.0,
        scale_tolerances: false,
        ..Default::default()
    };
    let chol = solve(&g, &init, &s(LinearSolver::Cholesky), &mut rtr::Silent).unwrap();
    let amg = solve(&g, &init, &s(LinearSolver::Amg), &mut rtr::Silent).unwrap();
    assert_eq!(chol.linear_solver, LinearSolver::Cholesky);
    assert_eq!(amg.linear_solver, LinearSolver::Amg);
    assert_eq!(chol.cg_iterations, None);
    let cg = amg.cg_iterations.expect("CG steps are counted");
    assert!(cg > amg.report.iterations, "{cg} CG steps");
    for r in [&chol, &amg] {
        assert_eq!(r.report.stop, rtr::StopReason::GradientTolerance);
        assert!(r.report.history.windows(2).all(|w| w[1].cost <= w[0].cost));
    }
    let (fc, fa) = (chol.report.cost, amg.report.cost);
    assert!((fc - fa).abs() <= 1e-10 * fc, "{fc} vs {fa}");
    // Nielsen's damping update: a successful step divides lambda by at most 3 with Cholesky, by at
    // most 1 / AMG_DAMPING_DECREASE with the multigrid, which this solve reaches.
    let decreases = |r: &LmResult| -> Vec<f64> {
        let h = &r.report.history;
        (1..h.len() - 1)
            .filter(|&k| h[k].accepted)
            .map(|k| h[k + 1].radius / h[k].radius)
            .collect()
    };
    let (dc, da) = (decreases(&chol), decreases(&amg));
    assert!(dc.iter().all(|&q| q >= (1.0 - 1e-12) / 3.0), "{dc:?}");
    assert!(
        da.iter()
            .all(|&q| q >= (1.0 - 1e-12) * AMG_DAMPING_DECREASE),
        "{da:?}"
    );
    assert!(da.iter().any(|&q| q < 0.3), "{da:?}");
    let pairs: Vec<(usize, usize)> = g.edges.iter().map(|e| (e.i, e.j)).collect();
    assert!(posegraph::rpe_l(&pairs, &amg.poses, &chol.poses) < 1e-6);
    // The anchor stays put under the renumbering.
    let a = g.anchor();
    assert_eq!(amg.poses[a], init[a]);
    // The default takes the multigrid when a factorization is expensive (random long edges fill
    // in), the factorization otherwise.
    let auto = solve(&g, &init, &s(LinearSolver::Auto), &mut rtr::Silent).unwrap();
    assert_eq!(auto.linear_solver, LinearSolver::Amg);
    assert_eq!(auto.report.cost, fa);
    // From a poor start (poses perturbed by 1 m and 1 rad), through steps the model predicts
    // poorly: the same minimum as Cholesky from there.
    let far = posegraph::synthetic::perturb(&g.poses(), 1.0, 9);
    let chol = solve(&g, &far, &s(LinearSolver::Cholesky), &mut rtr::Silent).unwrap();
    let amg = solve(&g, &far, &s(LinearSolver::Amg), &mut rtr::Silent).unwrap();
    let (fc, fa) = (chol.report.cost, amg.report.cost);
    assert_eq!(amg.report.stop, rtr::StopReason::GradientTolerance);
    assert!((fc - fa).abs() <= 1e-9 * fc, "{fc} vs {fa}");
    let (small, start) = random_graph(200, 20, 8);
    let auto = solve(&small, &start, &s(LinearSolver::Auto), &mut rtr::Silent).unwrap();
    assert_eq!(auto.linear_solver, LinearSolver::Cholesky);
}

#[test]
fn se2_objective_equals_pudq_rtr_objective() {
    // Not "proportional": identical, because e_pudq = 1/2 B e_se2 and Omega_p = 4 B Omega B^T.
    use rtr::Problem as _;
    let (g, init) = random_graph(30, 20, 2);
    let mut p = pudq_pgo::PudqPgo::new(
        &g,
        pudq_pgo::InformationModel::Se2,
        pudq_pgo::Preconditioner::None,
    )
    .unwrap();
    let x: Vec<pudq::Pudq> = init.iter().map(pudq::Pudq::from_pose).collect();
    let f_pudq = p.cost(&x);
    let r = solve(
        &g,
        &init,
        &LmSettings {
            max_iterations: 0,
            ..Default::default()
        },
        &mut rtr::Silent,
    )
    .unwrap();
    assert!(
        (r.report.cost - f_pudq).abs() <= 1e-11 * f_pudq,
        "{} vs {f_pudq}",
        r.report.cost
    );
}

#[test]
fn lm_and_gauss_newton_reach_the_pudq_rtr_minimum() {
    let (g, init) = random_graph(40, 30, 3);
    // 1e-7: near the optimum f changes by ~||g||^2 / ||H||, which f64 resolves down to about here.
    let tight = pudq_pgo::PgoSettings {
        rtr: rtr::Settings {
            grad_tol: 1e-7,
            ..Default::default()
        },
        ..Default::default()
    };
    let reference = pudq_pgo::solve(&g, &init, &tight, &mut rtr::Silent).unwrap();
    for method in [Method::LevenbergMarquardt, Method::GaussNewton] {
        // An absolute 1e-7 (this small-noise graph's cost per measurement is far below 0.1, where
        // the data scaling would tighten the tolerance further, below what rounding allows).
        let s = LmSettings {
            method,
            grad_tol: 1e-7,
            rel_decrease_tol: 0.0,
            scale_tolerances: false,
            ..Default::default()
        };
        let r = solve(&g, &init, &s, &mut rtr::Silent).unwrap();
        assert_eq!(
            r.report.stop,
            rtr::StopReason::GradientTolerance,
            "{method:?}"
        );
        assert!((r.report.cost - reference.report.cost).abs() <= 1e-9 * reference.report.cost);
        let pairs: Vec<(usize, usize)> = g.edges.iter().map(|e| (e.i, e.j)).collect();
        assert!(posegraph::rpe_l(&pairs, &r.poses, &reference.poses) < 1e-7);
        // Monotone cost over accepted LM iterates.
        if method == Method::LevenbergMarquardt {
            assert!(r.report.history.windows(2).all(|w| w[1].cost <= w[0].cost));
        }
    }
}

#[test]
fn weights_variants_and_bad_input() {
    let (g, init) = random_graph(10, 5, 4);
    for w in [Weights::Se2, Weights::Euclidean, Weights::Isotropic] {
        let r = solve(
            &g,
            &init,
            &LmSettings {
                weights: w,
                ..Default::default()
            },
            &mut rtr::Silent,
        )
        .unwrap();
        assert!(
            r.poses.iter().all(|p| p.is_finite()) && r.report.cost.is_finite(),
            "{w:?}"
        );
    }
    let iso = edge_weight(
        &g.edges[0].information,
        &g.edges[0].measurement,
        Weights::Isotropic,
    )
    .unwrap();
    assert_eq!(iso[(0, 1)], 0.0);
    assert_eq!(iso[(2, 2)], 2.0 * g.edges[0].information[(2, 2)]);
    assert!(solve(&g, &init[..3], &LmSettings::default(), &mut rtr::Silent).is_err());
}

#[test]
fn rejected_steps_restore_the_model_and_the_reported_cost_is_the_cost_of_the_estimate() {
    // Each trial point is linearized at once and x is linearized again after a rejection (in test
    // builds the solver checks after every iteration that the model it holds is x's, which fails
    // without that restore): from a far start (rejections happen) LM must reach the minimum, and
    // the cost it reports must be the cost of the poses it returns, bit for bit in the graph's
    // order (the Cholesky path keeps that order; the multigrid's renumbers and sums in another).
    let g = posegraph::synthetic::random_graph(40, 30, 0.1, 8);
    let init = posegraph::synthetic::perturb(&g.poses(), 2.0, 8);
    let edges = lm_edges(&g, LmSettings::default().weights).unwrap();
    let mut minima = Vec::new();
    for linear_solver in [LinearSolver::Cholesky, LinearSolver::Amg] {
        let s = LmSettings {
            grad_tol: 1e-7,
            rel_decrease_tol: 0.0,
            scale_tolerances: false,
            linear_solver,
            ..Default::default()
        };
        let r = solve(&g, &init, &s, &mut rtr::Silent).unwrap();
        assert_eq!(r.report.stop, rtr::StopReason::GradientTolerance);
        assert!(
            r.report.history.iter().any(|h| !h.accepted),
            "{linear_solver:?}: no step was rejected, so the restore is not tested"
        );
        let f = edges_cost(&edges, &r.poses);
        if linear_solver == LinearSolver::Cholesky {
            assert_eq!(r.report.cost.to_bits(), f.to_bits());
        } else {
            assert!((r.report.cost - f).abs() <= 1e-14 * f);
        }
        minima.push(r.report.cost);
    }
    assert!((minima[0] - minima[1]).abs() <= 1e-9 * minima[0]);
}

#[test]
fn the_multigrid_forcing_is_capped_except_where_the_tolerance_needs_less() {
    let (g0, tol) = (1e6, 1e-2);
    // Far from the minimum: Eisenstat & Walker's term, capped.
    assert_eq!(amg_forcing(1e5, g0, tol, 1.0), AMG_MAX_FORCING);
    assert!((amg_forcing(1e4, g0 * 1e6, tol, 1.0) - 1e-4).abs() < 1e-18);
    // Near it: a model gradient of half the tolerance, however loose that is.
    let eta = amg_forcing(2e-2, g0, tol, 1.0);
    assert!((eta - 0.25).abs() < 1e-15, "{eta}");
    assert!((eta * 2e-2 - 0.5 * tol).abs() < 1e-15);
    // Poorly predicted steps tighten it, down to the floor.
    assert!((amg_forcing(2e-2, g0, tol, 0.1) - 0.025).abs() < 1e-15);
    assert_eq!(amg_forcing(1e-3 * g0, g0, tol, 1e-9), AMG_MIN_FORCING);
}
