use super::*;
use nalgebra::Matrix3;
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rtr::Problem;

fn random_graph(n: usize, extra: usize, noise: f64, seed: u64) -> PoseGraph {
    posegraph::synthetic::random_graph(n, extra, noise, seed)
}

#[test]
fn isotropic_weights_follow_se_sync() {
    let info = Matrix3::new(4.0, 1.0, 0.3, 1.0, 2.0, -0.2, 0.3, -0.2, 7.0);
    let (kappa, tau) = isotropic_weights(&info).unwrap();
    // inverse of [[4, 1], [1, 2]] has trace (2 + 4) / 7.
    assert!((tau - 2.0 / (6.0 / 7.0)).abs() < 1e-12);
    assert_eq!(kappa, 7.0);
}

/// Dense M from the per-edge blocks, and Q as its Schur complement with a dense pseudo-inverse: an
/// independent construction to check the matrix-free products against.
fn dense_m(data: &SyncData) -> DMatrix<f64> {
    let n = data.n;
    let mut m = DMatrix::zeros(3 * n, 3 * n);
    for e in &data.edges {
        let (ii, ij, jj) = SyncData::m_blocks(e);
        let mut add = |a: usize, b: usize, blk: &Matrix3<f64>| {
            for r in 0..3 {
                for c in 0..3 {
                    m[(3 * a + r, 3 * b + c)] += blk[(r, c)];
                }
            }
        };
        add(e.i, e.i, &ii);
        add(e.j, e.j, &jj);
        add(e.i, e.j, &ij);
        add(e.j, e.i, &ij.transpose());
    }
    m
}

#[test]
fn matrix_free_products_match_dense_construction() {
    let g = random_graph(12, 10, 0.1, 1);
    let data = SyncData::new(&g).unwrap();
    let n = data.n;
    let m = dense_m(&data);
    // Schur complement: Q = M_RR - M_Rt M_tt^+ M_tR.
    let t_idx: Vec<usize> = (0..n).map(|i| 3 * i).collect();
    let r_idx: Vec<usize> = (0..n).flat_map(|i| [3 * i + 1, 3 * i + 2]).collect();
    let sub = |rows: &[usize], cols: &[usize]| {
        DMatrix::from_fn(rows.len(), cols.len(), |a, b| m[(rows[a], cols[b])])
    };
    let mtt = sub(&t_idx, &t_idx);
    let mtr = sub(&t_idx, &r_idx);
    let mrr = sub(&r_idx, &r_idx);
    let pinv = mtt.clone().pseudo_inverse(1e-10).unwrap();
    let q_ref = &mrr - mtr.transpose() * pinv * &mtr;
    let q = sdp::dense_q(&data);
    assert!(
        (&q - &q_ref).amax() < 1e-9 * q_ref.amax(),
        "Q mismatch {}",
        (&q - &q_ref).amax()
    );
    // X M for a random r x 3n matrix.
    let mut rng = StdRng::seed_from_u64(2);
    let r = 4;
    let x: Vec<f64> = (0..r * 3 * n)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let mut xm = vec![0.0; x.len()];
    let cost = data.m_product(&x, r, &mut xm);
    let xmat = DMatrix::from_column_slice(r, 3 * n, &x);
    let xm_ref = &xmat * &m;
    assert!((DMatrix::from_column_slice(r, 3 * n, &xm) - &xm_ref).amax() < 1e-10);
    assert!((cost - (&xmat * &m * xmat.transpose()).trace()).abs() < 1e-9 * cost.abs());
    // svec/smat round trip with clarabel's scaling.
    let s = DMatrix::from_fn(5, 5, |a, b| (a + b) as f64 + if a == b { 3.0 } else { 0.0 });
    assert!((sdp::smat(&sdp::svec(&s), 5) - &s).amax() < 1e-14);
    assert!((sdp::svec(&s).iter().map(|v| v * v).sum::<f64>() - s.norm_squared()).abs() < 1e-9);
}

/// At a random point of `p`'s manifold and along random tangent directions `u`, `v`: the gradient
/// and `<v, Hess v>` against central differences through the retraction (second order, so the
/// second difference is the Riemannian Hessian's quadratic form), and the Hessian's symmetry.
/// Returns `(u, v)` for further checks.
fn check_derivatives<P: Problem<Point = Vec<f64>>>(
    p: &mut P,
    project: impl Fn(&P, &[f64], &mut [f64]),
    seed: u64,
    label: &str,
) -> (Vec<f64>, Vec<f64>) {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut random =
        |n: usize| -> Vec<f64> { (0..n).map(|_| rng.random_range(-1.0..1.0)).collect() };
    let raw = random(p.tangent_len());
    let y = p.retract(&raw, &vec![0.0; raw.len()]);
    let mut gr = vec![0.0; y.len()];
    let f0 = p.linearize(&y, &mut gr);
    let (mut u, mut v) = (random(y.len()), random(y.len()));
    project(p, &y, &mut u);
    project(p, &y, &mut v);
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let at = |p: &mut P, s: f64| {
        let step: Vec<f64> = v.iter().map(|c| c * s).collect();
        let z = p.retract(&y, &step);
        p.cost(&z)
    };
    let h = 1e-6;
    let fd = (at(p, h) - at(p, -h)) / (2.0 * h);
    let an = dot(&gr, &v);
    assert!(
        (fd - an).abs() < 1e-5 * f0.abs().max(1.0),
        "{label}: grad {fd} vs {an}"
    );
    let fd2 = (at(p, 1e-4) - 2.0 * f0 + at(p, -1e-4)) / 1e-8;
    let (mut hu, mut hv) = (vec![0.0; u.len()], vec![0.0; v.len()]);
    p.hess_vec(&v, &mut hv);
    p.hess_vec(&u, &mut hu);
    let an2 = dot(&hv, &v);
    assert!(
        (fd2 - an2).abs() < 1e-3 * an2.abs().max(1.0),
        "{label}: hess {fd2} vs {an2}"
    );
    assert!(
        (dot(&hu, &v) - dot(&hv, &u)).abs() < 1e-9 * dot(&hu, &v).abs().max(1.0),
        "{label}: Hessian not symmetric"
    );
    (u, v)
}

#[test]
fn stiefel_gradient_and_hessian_match_finite_differences() {
    let g = random_graph(10, 8, 0.2, 3);
    let data = SyncData::new(&g).unwrap();
    for form in [Formulation::Simplified, Formulation::Explicit] {
        let mut p = StiefelProblem::new(&data, form, 4, None);
        check_derivatives(&mut p, StiefelProblem::project, 4, &format!("{form:?}"));
    }
}

#[test]
fn staircase_matches_the_exact_sdp_on_m3500_subgraphs() {
    let dir = posegraph::published_data_dir().expect("published datasets in ../shared");
    let full = posegraph::read_g2o(dir.join("M3500_1.g2o"), &Default::default()).unwrap();
    for n in [20, 50, 100] {
        let g = full.induced_subgraph(n);
        let exact = sdp::solve_sdp(&g).unwrap();
        let s = SyncSettings {
            rtr: rtr::Settings {
                grad_tol: 1e-6,
                rel_decrease_tol: None,
                ..SyncSettings::default().rtr
            },
            ..Default::default()
        };
        for form in [Formulation::Simplified, Formulation::Explicit] {
            let st = solve(&g, form, &s).unwrap();
            let rel = (st.sdp_value - exact.value).abs() / exact.value;
            println!(
                "N = {n} {form:?}: staircase {:.12e} ({}), clarabel {:.12e} ({}), rel {rel:.2e}, Z eig {:?}",
                st.sdp_value,
                st.outcome.name(),
                exact.value,
                exact.status,
                &exact.z_eigenvalues[..3]
            );
            assert!(st.certified, "N = {n}: {:?}", st.outcome);
            assert!(
                rel < 1e-6,
                "N = {n} {form:?}: optimal values differ by {rel:.2e}"
            );
            let pairs: Vec<(usize, usize)> = g.edges.iter().map(|e| (e.i, e.j)).collect();
            let rpe = posegraph::rpe_l(&pairs, &st.poses, &exact.poses);
            assert!(
                rpe < 1e-6,
                "N = {n} {form:?}: RPE between the estimates {rpe:.2e}"
            );
        }
    }
}

#[test]
fn no_false_certificate_on_a_non_tight_problem() {
    // Very large noise on a small dense graph: the relaxation is not tight (rank(Z*) > 2).
    let mut found_non_tight = false;
    for seed in 0..6 {
        let mut g = random_graph(8, 20, 3.0, 100 + seed);
        for e in g.edges.iter_mut() {
            e.measurement.theta = pudq::wrap_angle(e.measurement.theta);
        }
        let exact = sdp::solve_sdp(&g).unwrap();
        let tight = exact.z_eigenvalues[2] <= 1e-4 * exact.z_eigenvalues[1];
        let s = SyncSettings {
            rtr: rtr::Settings {
                grad_tol: 1e-8,
                rel_decrease_tol: None,
                ..SyncSettings::default().rtr
            },
            ..Default::default()
        };
        for form in [Formulation::Simplified, Formulation::Explicit] {
            let st = solve(&g, form, &s).unwrap();
            println!(
                "seed {seed} {form:?}: {} certified {} gap {:.3e}; SDP tight {tight} (eig {:?})",
                st.outcome.name(),
                st.certified,
                st.relative_gap,
                &exact.z_eigenvalues[..3]
            );
            if st.outcome == Outcome::GlobalOpt {
                // A claimed SDP optimum must be the SDP optimum.
                assert!((st.sdp_value - exact.value).abs() <= 1e-5 * exact.value.abs());
            }
            if !tight {
                assert!(
                    !st.certified,
                    "seed {seed}: certified a non-tight relaxation"
                );
            }
        }
        found_non_tight |= !tight;
    }
    assert!(
        found_non_tight,
        "the construction should produce at least one non-tight instance"
    );
}

#[test]
fn invalid_ranks_are_rejected() {
    let g = random_graph(5, 2, 0.1, 1);
    let s = SyncSettings {
        r0: 1,
        ..Default::default()
    };
    assert!(solve(&g, Formulation::Simplified, &s).is_err());
}

/// The smallest isotropic cost found by local solves (the polish) from `starts` random rotations.
fn multistart_minimum(g: &PoseGraph, starts: usize, seed: u64) -> f64 {
    let data = SyncData::new(g).unwrap();
    let rs = SyncSettings::default().rtr;
    let precon = preconditioner(&data, Formulation::Simplified).unwrap();
    let mut rng = StdRng::seed_from_u64(seed);
    (0..starts)
        .filter_map(|_| {
            let rot: Vec<Matrix2<f64>> = (0..g.num_vertices())
                .map(|_| {
                    let (s, c) = rng.random_range(-3.2..3.2f64).sin_cos();
                    Matrix2::new(c, -s, s, c)
                })
                .collect();
            polish(&data, &rot, &rs, Some(&precon))
                .unwrap()
                .map(|(_, c)| c)
        })
        .fold(f64::INFINITY, f64::min)
}

/// Weak duality, tested: no solver's lower bound exceeds a cost that some estimate reaches (random
/// multi-start local minima and every solver's own estimate), on small graphs from low noise (tight)
/// to 3 rad (far from tight).
#[test]
fn lower_bounds_never_exceed_a_reached_cost() {
    for (k, noise) in [0.05, 0.3, 1.0, 3.0].into_iter().enumerate() {
        for seed in 0..3 {
            let mut g = random_graph(8, 14, noise, 300 + 10 * k as u64 + seed);
            for e in g.edges.iter_mut() {
                e.measurement.theta = pudq::wrap_angle(e.measurement.theta);
            }
            let s = SyncSettings::default();
            let results = [
                solve(&g, Formulation::Simplified, &s).unwrap(),
                solve(&g, Formulation::Explicit, &s).unwrap(),
                complex::solve(&g, &s).unwrap(),
            ];
            let best = results
                .iter()
                .map(|r| r.cost)
                .fold(multistart_minimum(&g, 30, seed), f64::min);
            for (name, r) in ["sesync", "cartan-sync", "cpl-sync"].iter().zip(&results) {
                println!(
                    "noise {noise} seed {seed} {name}: bound {:.9}, cost {:.9}, best {best:.9}, certified {}",
                    r.lower_bound, r.cost, r.certified
                );
                assert!(
                    r.lower_bound <= best + 1e-9 * best.abs(),
                    "{name}: bound {} above a reached cost {best}",
                    r.lower_bound
                );
                if r.certified {
                    assert!(
                        r.cost <= best + 1e-6 * best.abs() + 1e-9,
                        "{name}: certified {} > {best}",
                        r.cost
                    );
                }
            }
        }
    }
}

/// Zero-residual problems (a single edge, headings of +-pi, identical parallel edges) certify with
/// every certifiable solver: the gap is at the rounding level, inside the absolute tolerance.
#[test]
fn zero_residual_problems_certify() {
    use posegraph::parse_g2o;
    let cases = [
        "EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n",
        "EDGE_SE2 0 1 1 0 3.141592653589793 1 0 0 1 0 1\n",
        "EDGE_SE2 0 1 1 0 -3.141592653589793 1 0 0 1 0 1\n",
        "EDGE_SE2 0 1 1 2 0.5 1 0 0 1 0 1\nEDGE_SE2 0 1 1 2 0.5 1 0 0 1 0 1\nEDGE_SE2 0 1 1 2 0.5 1 0 0 1 0 1\n",
        "EDGE_SE2 0 1 1 0 1.5707963267948966 50 0 0 50 0 200\nEDGE_SE2 1 2 1 0 1.5707963267948966 50 0 0 50 0 200\nEDGE_SE2 2 0 1 1 3.141592653589793 50 0 0 50 0 200\n",
    ];
    for text in cases {
        let g = parse_g2o(text.as_bytes(), "t", &Default::default()).unwrap();
        let s = SyncSettings::default();
        for (name, r) in [
            ("sesync", solve(&g, Formulation::Simplified, &s).unwrap()),
            ("cartan-sync", solve(&g, Formulation::Explicit, &s).unwrap()),
            ("cpl-sync", complex::solve(&g, &s).unwrap()),
        ] {
            assert!(r.cost.abs() < 1e-12, "{name} {text:?}: cost {}", r.cost);
            assert!(
                r.certified && r.relaxation_exact && r.outcome == Outcome::GlobalOpt,
                "{name} {text:?}: certified {} exact {} {:?}, bound {}",
                r.certified,
                r.relaxation_exact,
                r.outcome,
                r.lower_bound
            );
        }
    }
}

/// The complex relaxation is at least as tight as the real one (module doc of [`complex`]), and on
/// this constructed graph (heavy rotation noise) strictly: the real SDP (clarabel) has rank above 2,
/// while the complex staircase certifies the estimate, whose cost lies above the real SDP value.
#[test]
fn the_complex_relaxation_is_tight_where_the_real_one_is_not() {
    let mut g = random_graph(8, 20, 3.0, 100);
    for e in g.edges.iter_mut() {
        e.measurement.theta = pudq::wrap_angle(e.measurement.theta);
    }
    let exact = sdp::solve_sdp(&g).unwrap();
    assert!(
        exact.z_eigenvalues[2] > 1e-2 * exact.z_eigenvalues[1],
        "the real relaxation should not be tight: {:?}",
        &exact.z_eigenvalues[..3]
    );
    let real = solve(&g, Formulation::Simplified, &SyncSettings::default()).unwrap();
    assert!(!real.certified);
    let c = complex::solve(&g, &SyncSettings::default()).unwrap();
    assert!(c.certified, "gap {}", c.relative_gap);
    assert!(
        c.sdp_value >= exact.value,
        "{} < {}",
        c.sdp_value,
        exact.value
    );
    assert!(c.cost > exact.value * (1.0 + 1e-3));
    // Both end at the same estimate after polish (the complex one certified).
    assert!(real.cost >= c.cost - 1e-9 * c.cost);
    assert!(multistart_minimum(&g, 30, 1) >= c.lower_bound - 1e-9 * c.cost);
}

/// The complex objective equals SE-Sync's: at rank 1 on rotations, and at rank r through the
/// embedding `Y_i = [u_i, J u_i]` of the module doc.
#[test]
fn complex_objective_equals_the_real_one_through_the_embedding() {
    let g = random_graph(9, 7, 0.4, 21);
    let data = SyncData::new(&g).unwrap();
    let mut rng = StdRng::seed_from_u64(5);
    let n = data.n;
    // Rank 1: rotations.
    let angles: Vec<f64> = (0..n).map(|_| rng.random_range(-3.0..3.0)).collect();
    let rot: Vec<Matrix2<f64>> = angles
        .iter()
        .map(|a| {
            let (s, c) = a.sin_cos();
            Matrix2::new(c, -s, s, c)
        })
        .collect();
    let real = data.pose_cost(&rot, &data.recover_translations(&rot));
    let z: Vec<f64> = angles.iter().flat_map(|a| [a.cos(), a.sin()]).collect();
    let cp = complex::problem::ComplexProblem::new(&data, 1, None);
    assert!((cp.objective(&z) - real).abs() < 1e-10 * real);
    // Rank 3 complex = real rank 6 with Y_i = [u_i, J u_i].
    let r = 3;
    let y: Vec<f64> = (0..2 * r * n)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let cp = complex::problem::ComplexProblem::new(&data, r, None);
    let y = rtr::Problem::retract(&cp, &y, &vec![0.0; y.len()]);
    let mut yr = vec![0.0; 2 * r * 2 * n];
    for i in 0..n {
        for c in 0..r {
            let (re, im) = (y[2 * (i * r + c)], y[2 * (i * r + c) + 1]);
            // Real rows (2c, 2c + 1) of column 2i are (re, im); of column 2i + 1, J (re, im).
            yr[(2 * i) * 2 * r + 2 * c] = re;
            yr[(2 * i) * 2 * r + 2 * c + 1] = im;
            yr[(2 * i + 1) * 2 * r + 2 * c] = -im;
            yr[(2 * i + 1) * 2 * r + 2 * c + 1] = re;
        }
    }
    let sp = StiefelProblem::new(&data, Formulation::Simplified, 2 * r, None);
    let mut tmp = vec![0.0; yr.len()];
    let f_real = sp.data_product(&yr, &mut tmp);
    let f_c = cp.objective(&y);
    assert!(
        (f_real - f_c).abs() < 1e-9 * f_real.abs(),
        "{f_real} vs {f_c}"
    );
}

#[test]
fn complex_gradient_and_hessian_match_finite_differences() {
    use complex::problem::{ComplexProblem, preconditioner};
    let g = random_graph(10, 8, 0.2, 3);
    let data = SyncData::new(&g).unwrap();
    let precon = preconditioner(&data).unwrap();
    let mut p = ComplexProblem::new(&data, 3, Some(&precon));
    // Normalization is a second-order retraction on spheres.
    let (u, v) = check_derivatives(&mut p, ComplexProblem::project, 4, "complex");
    // The preconditioner is symmetric positive definite on the tangent space.
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let (mut pu, mut pv) = (vec![0.0; u.len()], vec![0.0; v.len()]);
    p.precondition(&u, &mut pu);
    p.precondition(&v, &mut pv);
    assert!(dot(&pu, &u) > 0.0);
    assert!((dot(&pu, &v) - dot(&pv, &u)).abs() < 1e-9 * dot(&pu, &v).abs().max(1e-12));
}
