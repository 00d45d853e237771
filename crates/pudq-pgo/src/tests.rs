use super::*;
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rtr::Problem;

/// A random graph (ground truth in its vertices) and a perturbed estimate.
fn random_graph(n: usize, extra: usize, seed: u64) -> (PoseGraph, Vec<Pose2>) {
    let g = posegraph::synthetic::random_graph(n, extra, 0.1, seed);
    let init = posegraph::synthetic::perturb(&g.poses(), 0.3, seed + 1000);
    (g, init)
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn random_tangent(n: usize, rng: &mut StdRng) -> Vec<f64> {
    (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
}

/// The Gauss-Newton product `H v` at `x` edge by edge (eqs. 119-121), from the Jacobians.
fn matrix_free_product(p: &PudqPgo, x: &[Pudq], v: &[f64]) -> Vec<f64> {
    let mut hv = vec![0.0; v.len()];
    for e in &p.edges {
        let (_, ja, jb) = PudqPgo::edge_linearization(e, x);
        let (ti, tj) = (p.tangent_index(e.i), p.tangent_index(e.j));
        let w = e.omega * (ja * get3(v, ti) + jb * get3(v, tj));
        add3(&mut hv, ti, &(ja.transpose() * w));
        add3(&mut hv, tj, &(jb.transpose() * w));
    }
    hv
}

fn check_gradient_and_gauss_newton(graph: &PoseGraph, init: &[Pose2], info: InformationModel) {
    // The multigrid's Hessian products are by the matrix the linearization assembles.
    for pre in [Preconditioner::Cholesky, Preconditioner::Amg] {
        check_gradient_and_gauss_newton_with(graph, init, info, pre);
    }
}

fn check_gradient_and_gauss_newton_with(
    graph: &PoseGraph,
    init: &[Pose2],
    info: InformationModel,
    pre: Preconditioner,
) {
    let mut p = PudqPgo::new(graph, info, pre).unwrap();
    let x: Vec<Pudq> = init.iter().map(Pudq::from_pose).collect();
    let n = p.tangent_len();
    let mut g = vec![0.0; n];
    let f0 = p.linearize(&x, &mut g);
    p.prepare_model();
    assert!((f0 - p.cost(&x)).abs() <= 1e-12 * f0.abs());
    let mut rng = StdRng::seed_from_u64(99);
    for _ in 0..5 {
        let v = random_tangent(n, &mut rng);
        // Central differences of F along the retraction curve t -> Exp_x(t v).
        let h = 1e-6;
        let scaled = |s: f64| v.iter().map(|c| c * s).collect::<Vec<_>>();
        let fp = p.cost(&p.retract(&x, &scaled(h)));
        let fm = p.cost(&p.retract(&x, &scaled(-h)));
        let fd = (fp - fm) / (2.0 * h);
        let an = dot(&g, &v);
        assert!(
            (fd - an).abs() <= 1e-6 * an.abs().max(f0.abs()).max(1.0),
            "grad: {fd} vs {an}"
        );
        // Taylor remainder slope 2 (manopt's check_gradient): halving t quarters the error.
        let mut rem = |t: f64| (p.cost(&p.retract(&x, &scaled(t))) - f0 - t * an).abs();
        let (r1, r2) = (rem(1e-3), rem(5e-4));
        let slope = (r1 / r2).log2();
        assert!((slope - 2.0).abs() < 0.2, "Taylor slope {slope}");
    }
    // Gauss-Newton form <u, H w> = sum (J u)^T Omega (J w), with J u from central differences of the
    // tangent residuals along the retraction.
    let omegas = p.informations();
    for _ in 0..3 {
        let u = random_tangent(n, &mut rng);
        let w = random_tangent(n, &mut rng);
        let jdir = |d: &[f64]| {
            let h = 1e-6;
            let dp: Vec<f64> = d.iter().map(|c| c * h).collect();
            let dm: Vec<f64> = d.iter().map(|c| -c * h).collect();
            let rp = p.residuals(&p.retract(&x, &dp));
            let rm = p.residuals(&p.retract(&x, &dm));
            rp.iter()
                .zip(&rm)
                .map(|(a, b)| (a - b) / (2.0 * h))
                .collect::<Vec<_>>()
        };
        let (ju, jw) = (jdir(&u), jdir(&w));
        let fd: f64 = ju
            .iter()
            .zip(&jw)
            .zip(&omegas)
            .map(|((a, b), o)| a.dot(&(o * b)))
            .sum();
        let mut hw = vec![0.0; n];
        p.hess_vec(&w, &mut hw);
        let an = dot(&u, &hw);
        assert!(
            (fd - an).abs() <= 1e-5 * an.abs().max(1.0),
            "GN: {fd} vs {an}"
        );
        // Symmetry and positive semi-definiteness.
        let mut hu = vec![0.0; n];
        p.hess_vec(&u, &mut hu);
        assert!((dot(&w, &hu) - an).abs() <= 1e-10 * an.abs().max(1.0));
        assert!(dot(&u, &hu) >= 0.0);
        // The Cholesky preconditioner inverts the assembled Gauss-Newton matrix: P H u = u.
        if pre == Preconditioner::Cholesky {
            let mut phu = vec![0.0; n];
            p.precondition(&hu, &mut phu);
            for k in 0..n {
                assert!(
                    (phu[k] - u[k]).abs() < 1e-7 * (1.0 + u[k].abs()),
                    "P H u = u at {k}"
                );
            }
        }
    }
    assert_eq!(p.cholesky_failures, 0);
}

#[test]
fn derivatives_match_finite_differences_on_random_graphs() {
    for seed in 0..5 {
        let (g, init) = random_graph(30, 25, seed);
        check_gradient_and_gauss_newton(&g, &init, InformationModel::Se2);
        check_gradient_and_gauss_newton(&g, &init, InformationModel::Euclidean);
    }
}

#[test]
fn derivatives_match_finite_differences_on_a_published_file() {
    let dir = posegraph::published_data_dir().expect("published datasets in ../shared");
    let g = posegraph::read_g2o(dir.join("Grid1000_4.g2o"), &Default::default()).unwrap();
    let init = posegraph::chordal_initialization(&g).unwrap();
    check_gradient_and_gauss_newton(&g, &init, InformationModel::Se2);
}

#[test]
fn se2_objective_is_half_the_se2_log_cost() {
    // Under the se2 reading F = 1/2 sum ||Log_SE2(z^-1 x_i^-1 x_j)||^2_{Omega_s} (eq. 89, 91).
    let (g, init) = random_graph(20, 10, 3);
    let mut p = PudqPgo::new(&g, InformationModel::Se2, Preconditioner::None).unwrap();
    let x: Vec<Pudq> = init.iter().map(Pudq::from_pose).collect();
    let f = p.cost(&x);
    let direct: f64 = g
        .edges
        .iter()
        .map(|e| {
            let r = e
                .measurement
                .inverse()
                .compose(&init[e.i].inverse())
                .compose(&init[e.j]);
            let l = r.log();
            0.5 * l.dot(&(e.information * l))
        })
        .sum();
    assert!((f - direct).abs() <= 1e-10 * direct, "{f} vs {direct}");
}

fn solve_tight(g: &PoseGraph, init: &[Pose2], pre: Preconditioner) -> PgoResult {
    let s = PgoSettings {
        preconditioner: pre,
        amg: AmgSettings {
            coarse_blocks: 2,
            ..Default::default()
        },
        rtr: rtr::Settings {
            grad_tol: 1e-9,
            ..Default::default()
        },
        ..Default::default()
    };
    solve(g, init, &s, &mut rtr::Silent).unwrap()
}

#[test]
fn all_preconditioners_reach_the_same_minimum() {
    let (g, init) = random_graph(40, 30, 11);
    let s = |pre| PgoSettings {
        preconditioner: pre,
        rtr: rtr::Settings {
            grad_tol: 1e-8,
            ..Default::default()
        },
        // Coarsen the 39 free vertices so that the hierarchy has real levels.
        amg: AmgSettings {
            coarse_blocks: 4,
            ..Default::default()
        },
        ..Default::default()
    };
    let costs: Vec<f64> = [
        Preconditioner::None,
        Preconditioner::Jacobi,
        Preconditioner::Cholesky,
        Preconditioner::Amg,
    ]
    .into_iter()
    .map(|pre| {
        let r = solve(&g, &init, &s(pre), &mut rtr::Silent).unwrap();
        assert_eq!(r.report.stop, rtr::StopReason::GradientTolerance, "{pre:?}");
        r.report.cost
    })
    .collect();
    assert!(
        costs.iter().all(|c| (costs[0] - c).abs() < 1e-9 * costs[0]),
        "{costs:?}"
    );
}

#[test]
fn pure_chain_solves_to_zero_cost_and_single_edge_works() {
    let (mut g, init) = random_graph(25, 0, 5);
    for pre in [
        Preconditioner::None,
        Preconditioner::Jacobi,
        Preconditioner::Cholesky,
        Preconditioner::Amg,
    ] {
        let r = solve_tight(&g, &init, pre);
        assert!(r.report.cost < 1e-12, "{pre:?}: {}", r.report.cost);
    }
    g.vertices.truncate(2);
    g.edges.truncate(1);
    for pre in [
        Preconditioner::None,
        Preconditioner::Jacobi,
        Preconditioner::Cholesky,
        Preconditioner::Amg,
    ] {
        let r = solve_tight(&g, &init[..2], pre);
        assert!(r.report.cost < 1e-12 && r.poses.iter().all(|p| p.is_finite()));
    }
}

#[test]
fn robust_to_pi_rotations_coincident_poses_and_extreme_information() {
    let (mut g, _) = random_graph(12, 8, 8);
    g.edges[0].measurement.theta = std::f64::consts::PI;
    g.edges[1].measurement.theta = -std::f64::consts::PI;
    g.edges[2].measurement = Pose2::new(0.0, 0.0, 0.0);
    g.edges[3].information = Matrix3::identity() * 1e9;
    g.edges[4].information = Matrix3::identity() * 1e-9;
    g.edges[5].information = Matrix3::from_diagonal(&Vector3::new(1e9, 1e-9, 1.0));
    // All vertices coincident at the origin, and heading exactly pi.
    let init = vec![Pose2::new(0.0, 0.0, 0.0); 12];
    let mut init_pi = init.clone();
    init_pi[3].theta = std::f64::consts::PI;
    for start in [init, init_pi] {
        for info in [InformationModel::Se2, InformationModel::Euclidean] {
            for pre in [
                Preconditioner::None,
                Preconditioner::Jacobi,
                Preconditioner::Cholesky,
                Preconditioner::Amg,
            ] {
                let s = PgoSettings {
                    information: info,
                    preconditioner: pre,
                    amg: AmgSettings {
                        coarse_blocks: 2,
                        ..Default::default()
                    },
                    rtr: rtr::Settings {
                        max_iterations: 200,
                        ..Default::default()
                    },
                    ..Default::default()
                };
                let r = solve(&g, &start, &s, &mut rtr::Silent).unwrap();
                assert!(
                    r.report.cost.is_finite() && r.report.grad_norm.is_finite(),
                    "{info:?} {pre:?}"
                );
                assert!(r.poses.iter().all(|p| p.is_finite()));
                assert!(r.report.history.iter().all(|h| h.cost.is_finite()));
            }
        }
    }
}

#[test]
fn rigid_motions_leave_every_residual_unchanged() {
    // The AMG near-null space: per vertex E_x^T Q_R(x) E_1 (the global left action), on which
    // every edge Jacobian between free vertices vanishes, and which finite differences confirm.
    let (g, init) = random_graph(30, 25, 4);
    let mut p = PudqPgo::new(&g, InformationModel::Se2, Preconditioner::Amg).unwrap();
    let x: Vec<Pudq> = init.iter().map(Pudq::from_pose).collect();
    let mut grad = vec![0.0; p.tangent_len()];
    p.linearize(&x, &mut grad);
    assert_eq!(p.lin.rigid.len(), p.num_free);
    for (k, e) in p.edges.iter().enumerate() {
        if let (Some(a), Some(b)) = (p.free[e.i], p.free[e.j]) {
            let (_, ja, jb) = PudqPgo::edge_linearization(e, &x);
            let u = ja * p.lin.rigid[a] + jb * p.lin.rigid[b];
            assert!(u.abs().max() < 1e-12, "edge {k}: {u}");
        }
    }
    // The same motion as a finite step: x_v -> Exp_1(h e_c) (+) x_v moves no residual.
    let h = 1e-6;
    for c in 0..3 {
        let mut v = Vector3::zeros();
        v[c] = h;
        let g0 = Pudq::exp(&v);
        let moved: Vec<Pudq> = x.iter().map(|xv| g0.compose(xv)).collect();
        let (r0, r1) = (p.residuals(&x), p.residuals(&moved));
        let worst = r0
            .iter()
            .zip(&r1)
            .map(|(a, b)| (a - b).abs().max())
            .fold(0.0, f64::max);
        assert!(worst < 1e-12, "generator {c}: {worst}");
        // And the tangent of that step at x_v is h times the rigid block's column.
        for (vtx, xv) in x.iter().enumerate().skip(1) {
            let f = p.free[vtx].unwrap();
            let d = xv.tangent_basis().transpose() * (moved[vtx].0 - xv.0) / h;
            assert!(
                (d - p.lin.rigid[f].column(c)).abs().max() < 1e-5,
                "vertex {vtx}"
            );
        }
    }
}

#[test]
fn amg_preconditioner_reaches_the_cholesky_optimum_on_a_published_file() {
    let dir = posegraph::published_data_dir().expect("published datasets in ../shared");
    let g = posegraph::read_g2o(dir.join("M3500_1.g2o"), &Default::default()).unwrap();
    let init = posegraph::chordal_initialization(&g).unwrap();
    let run = |pre| {
        let s = PgoSettings {
            preconditioner: pre,
            scale_reference: posegraph::ScaleReference::Start,
            ..Default::default()
        };
        solve(&g, &init, &s, &mut rtr::Silent).unwrap()
    };
    let (amg, chol) = (run(Preconditioner::Amg), run(Preconditioner::Cholesky));
    assert_eq!(amg.report.stop, rtr::StopReason::GradientTolerance);
    let levels = amg.amg_levels.expect("a hierarchy");
    assert!(
        levels.len() >= 3 && levels[0].0 == g.num_vertices() - 1,
        "{levels:?}"
    );
    let rel = (amg.report.cost - chol.report.cost).abs() / chol.report.cost;
    assert!(rel < 1e-12, "{} vs {}", amg.report.cost, chol.report.cost);
}

#[test]
fn bad_initial_estimates_are_errors() {
    let (g, init) = random_graph(5, 2, 1);
    assert!(matches!(
        solve(&g, &init[..3], &PgoSettings::default(), &mut rtr::Silent),
        Err(PgoError::BadInitialEstimate(_))
    ));
    let mut bad = init.clone();
    bad[2].x = f64::NAN;
    assert!(solve(&g, &bad, &PgoSettings::default(), &mut rtr::Silent).is_err());
}

#[test]
fn the_bandwidth_order_is_the_same_problem_renumbered() {
    let (g, init) = random_graph(40, 30, 5);
    let mut p0 = PudqPgo::new(&g, InformationModel::Se2, Preconditioner::Amg).unwrap();
    let mut p1 = PudqPgo::new(&g, InformationModel::Se2, Preconditioner::Amg)
        .unwrap()
        .in_bandwidth_order();
    let at = p1.order.as_ref().expect("renumbered").at.clone();
    assert!(at.iter().enumerate().any(|(v, &k)| v != k));
    let x: Vec<Pudq> = init.iter().map(Pudq::from_pose).collect();
    let y = p1.to_problem_order(&x);
    assert_eq!(p1.to_graph_order(&y), x);
    let (mut g0, mut g1) = (vec![0.0; p0.tangent_len()], vec![0.0; p1.tangent_len()]);
    let (f0, f1) = (p0.linearize(&x, &mut g0), p1.linearize(&y, &mut g1));
    assert!((f0 - f1).abs() <= 1e-12 * f0);
    for (v, &k) in at.iter().enumerate() {
        match (p0.free[v], p1.free[k]) {
            (Some(a), Some(b)) => {
                for c in 0..3 {
                    let (u, w) = (g0[3 * a + c], g1[3 * b + c]);
                    assert!(
                        (u - w).abs() <= 1e-9 * (1.0 + u.abs()),
                        "vertex {v}: {u} vs {w}"
                    );
                }
            }
            (None, None) => {}
            other => panic!("vertex {v}: anchor moved {other:?}"),
        }
    }
    // Solved through `solve`, which renumbers for the multigrid: the Cholesky run's minimum (to a
    // tight gradient tolerance), in the graph's vertex order.
    let run = |preconditioner| {
        let mut settings = PgoSettings {
            preconditioner,
            ..PgoSettings::default()
        };
        settings.rtr.grad_tol = 1e-9;
        solve(&g, &init, &settings, &mut rtr::Silent).unwrap()
    };
    let (amg, chol) = (run(Preconditioner::Amg), run(Preconditioner::Cholesky));
    assert_eq!(amg.report.stop, rtr::StopReason::GradientTolerance);
    assert!((amg.report.cost - chol.report.cost).abs() <= 1e-12 * chol.report.cost);
    for (a, b) in amg.poses.iter().zip(&chol.poses) {
        assert!(
            (a.x - b.x).abs() + (a.y - b.y).abs() < 1e-8,
            "{a:?} vs {b:?}"
        );
    }
}

#[test]
fn a_rejected_trial_restores_the_model_and_an_accepted_one_makes_it_current() {
    // The solver takes the cost of a trial point from `trial` and, on acceptance, its model from
    // `accept_trial` instead of `linearize`: the cost must be `cost`'s bit for bit (rho and the
    // iterates depend on it), a rejected step (`step_rejected`) must leave exactly the model at
    // the current point again, and an accepted trial exactly the model `linearize` builds there.
    let (g, init) = random_graph(40, 30, 11);
    let mut rng = StdRng::seed_from_u64(5);
    for pre in [Preconditioner::Amg, Preconditioner::Cholesky] {
        let mut p = PudqPgo::new(&g, InformationModel::Se2, pre).unwrap();
        let x: Vec<Pudq> = init.iter().map(Pudq::from_pose).collect();
        let y = p.retract(&x, &random_tangent(p.tangent_len(), &mut rng));
        let v = random_tangent(p.tangent_len(), &mut rng);
        let n = p.tangent_len();
        let (mut gx, mut gy, mut gt) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        let (mut hx, mut hy, mut h) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        let fy = p.linearize(&y, &mut gy);
        p.hess_vec(&v, &mut hy);
        let rigid_y = p.lin.rigid.clone();
        let fx = p.linearize(&x, &mut gx);
        p.hess_vec(&v, &mut hx);
        // The model at x: the Jacobians, or with the multigrid the Gauss-Newton matrix.
        let model = |p: &PudqPgo| {
            (
                p.lin.jac_i.clone(),
                p.lin.jac_j.clone(),
                p.amg_model_matrix().cloned(),
            )
        };
        let model_x = model(&p);
        assert_eq!(model_x.2.is_some(), pre == Preconditioner::Amg);
        assert_eq!(fx.to_bits(), p.cost(&x).to_bits());
        assert_eq!(fy.to_bits(), p.cost(&y).to_bits());
        for accept in [false, true] {
            let (ft, speculative) = p.trial(&y, &mut gt);
            assert!(speculative);
            assert_eq!(ft.to_bits(), fy.to_bits());
            assert_eq!(gt, gy);
            if accept {
                p.accept_trial();
                p.hess_vec(&v, &mut h);
                assert_eq!(h, hy, "the accepted trial's model is not linearize's");
                assert_eq!(p.lin.rigid, rigid_y);
                assert!(!p.factor_current);
            } else {
                p.step_rejected(&x);
                assert!(
                    model(&p) == model_x,
                    "a rejected trial left another model than the current point's"
                );
                // With the multigrid the rejection computes x's hierarchy, whose finest matrix
                // (the linearization's, swapped in) then gives the products.
                p.hess_vec(&v, &mut h);
                assert_eq!(h, hx);
            }
        }
    }
}

#[test]
fn the_multigrid_is_kept_only_while_no_pose_has_rotated() {
    let (g, init) = random_graph(40, 30, 12);
    let mut p = PudqPgo::new(&g, InformationModel::Se2, Preconditioner::Amg).unwrap();
    p.amg_settings.coarse_blocks = 4;
    let x: Vec<Pudq> = init.iter().map(Pudq::from_pose).collect();
    let mut grad = vec![0.0; p.tangent_len()];
    let mut at = |p: &mut PudqPgo, x: &[Pudq]| {
        p.linearize(&x.to_vec(), &mut grad);
        p.prepare_model();
        p.factorizations
    };
    assert_eq!(at(&mut p, &x), 1);
    // A pure translation, and a rotation just inside the bound (either sign of the double cover).
    let mut moved = x.clone();
    moved[7] = Pudq::from_pose(&Pose2::new(init[7].x + 0.3, init[7].y, init[7].theta));
    moved[9] = Pudq(-moved[9].0);
    moved[11] = Pudq::from_pose(&Pose2::new(
        init[11].x,
        init[11].y,
        init[11].theta + 0.9 * AMG_KEEP_MAX_ROTATION,
    ));
    assert_eq!(at(&mut p, &moved), 1);
    // The kept hierarchy's finest matrix is refreshed: the Hessian products by it are this
    // point's (the matrix-free ones up to the summation order), and its V-cycle stays SPD.
    let n = p.tangent_len();
    let mut rng = StdRng::seed_from_u64(3);
    let (v, w) = (random_tangent(n, &mut rng), random_tangent(n, &mut rng));
    let mut assembled = vec![0.0; n];
    assert!(p.amg_fine_current && !p.factor_current);
    p.hess_vec(&v, &mut assembled);
    let free = matrix_free_product(&p, &moved, &v);
    let scale = free.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    assert!(scale > 0.0);
    for (a, b) in assembled.iter().zip(&free) {
        assert!((a - b).abs() <= 1e-13 * scale, "{a} vs {b}");
    }
    let (mut mv, mut mw) = (vec![0.0; n], vec![0.0; n]);
    p.precondition(&v, &mut mv);
    p.precondition(&w, &mut mw);
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    assert!(dot(&v, &mv) > 0.0 && dot(&w, &mw) > 0.0);
    let (s12, s21) = (dot(&w, &mv), dot(&v, &mw));
    assert!(
        (s12 - s21).abs() <= 1e-10 * s12.abs().max(dot(&v, &mv)),
        "{s12} vs {s21}"
    );
    // One pose rotated past it: a fresh hierarchy, which then judges the next points.
    moved[11] = Pudq::from_pose(&Pose2::new(
        init[11].x,
        init[11].y,
        init[11].theta + 1.1 * AMG_KEEP_MAX_ROTATION,
    ));
    assert_eq!(at(&mut p, &moved), 2);
    assert_eq!(at(&mut p, &moved), 2);
    // A rejected step with a kept hierarchy gets a fresh one at the point.
    let mut near = moved.clone();
    near[3] = Pudq::from_pose(&Pose2::new(init[3].x, init[3].y - 0.2, init[3].theta));
    p.linearize(&near, &mut grad);
    p.prepare_model();
    assert_eq!(p.factorizations, 2);
    p.step_rejected(&near);
    assert_eq!(p.factorizations, 3);
    p.step_rejected(&near);
    assert_eq!(p.factorizations, 3);
}

#[test]
fn the_multigrid_matrix_is_the_gauss_newton_operator_with_parallel_edges() {
    // The assembly sets each off-diagonal slot at its first edge and adds the rest: with parallel
    // and reversed edges, at the first point and again (over the previous values) at a second.
    let (mut g, init) = random_graph(30, 25, 21);
    let copies: Vec<_> = g.edges[..8].to_vec();
    g.edges.extend(copies.iter().cloned());
    g.edges.extend(copies.into_iter().map(|mut e| {
        (e.i, e.j) = (e.j, e.i);
        e
    }));
    let mut p = PudqPgo::new(&g, InformationModel::Se2, Preconditioner::Amg).unwrap();
    p.amg_settings.coarse_blocks = 4;
    let mut rng = StdRng::seed_from_u64(8);
    let x: Vec<Pudq> = init.iter().map(Pudq::from_pose).collect();
    let y = p.retract(&x, &random_tangent(p.tangent_len(), &mut rng));
    let mut grad = vec![0.0; p.tangent_len()];
    for point in [&x, &y] {
        p.linearize(point, &mut grad);
        p.prepare_model();
        let a = p.amg.as_ref().expect("a hierarchy").matrix();
        let v = random_tangent(p.tangent_len(), &mut rng);
        let hv = matrix_free_product(&p, point, &v);
        let mut av = vec![0.0; v.len()];
        a.mul_vec(&v, &mut av);
        let scale = hv.iter().map(|h| h.abs()).fold(0.0, f64::max);
        let err = hv
            .iter()
            .zip(&av)
            .map(|(h, q)| (h - q).abs())
            .fold(0.0, f64::max);
        assert!(err <= 1e-12 * scale, "{err:e} of {scale:e}");
    }
    assert_eq!(
        p.factorizations, 2,
        "the second point recomputes the hierarchy"
    );
}
