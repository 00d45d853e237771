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

#[test]
fn stiefel_gradient_and_hessian_match_finite_differences() {
    let g = random_graph(10, 8, 0.2, 3);
    let data = SyncData::new(&g).unwrap();
    for form in [Formulation::Simplified, Formulation::Explicit] {
        let r = 4;
        let mut p = StiefelProblem::new(&data, form, r, None);
        let mut rng = StdRng::seed_from_u64(4);
        let raw: Vec<f64> = (0..p.tangent_len())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let y = p.retract(&raw, &vec![0.0; raw.len()]);
        let mut gr = vec![0.0; y.len()];
        let f0 = p.linearize(&y, &mut gr);
        let mut v: Vec<f64> = (0..y.len()).map(|_| rng.random_range(-1.0..1.0)).collect();
        p.project(&y, &mut v);
        let h = 1e-6;
        let at = |p: &mut StiefelProblem, s: f64| {
            let step: Vec<f64> = v.iter().map(|c| c * s).collect();
            let z = p.retract(&y, &step);
            p.cost(&z)
        };
        let fd = (at(&mut p, h) - at(&mut p, -h)) / (2.0 * h);
        let an: f64 = gr.iter().zip(&v).map(|(a, b)| a * b).sum();
        assert!(
            (fd - an).abs() < 1e-5 * f0.abs().max(1.0),
            "{form:?} grad {fd} vs {an}"
        );
        // Second derivative along the (second-order) polar retraction equals <v, Hess v>.
        let fd2 = (at(&mut p, 1e-4) - 2.0 * f0 + at(&mut p, -1e-4)) / 1e-8;
        let mut hv = vec![0.0; v.len()];
        p.hess_vec(&v, &mut hv);
        let an2: f64 = hv.iter().zip(&v).map(|(a, b)| a * b).sum();
        assert!(
            (fd2 - an2).abs() < 1e-3 * an2.abs().max(1.0),
            "{form:?} hess {fd2} vs {an2}"
        );
        // The Hessian is symmetric on the tangent space.
        let mut u: Vec<f64> = (0..y.len()).map(|_| rng.random_range(-1.0..1.0)).collect();
        p.project(&y, &mut u);
        let mut hu = vec![0.0; u.len()];
        p.hess_vec(&u, &mut hu);
        let a: f64 = hu.iter().zip(&v).map(|(x, y)| x * y).sum();
        let b: f64 = hv.iter().zip(&u).map(|(x, y)| x * y).sum();
        assert!((a - b).abs() < 1e-9 * a.abs().max(1.0));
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
