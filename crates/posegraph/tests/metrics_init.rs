mod common;
use common::*;
use posegraph::{InitMethod, ate, evaluate, initialize};
use pudq::Pose2;

#[test]
fn rpe_of_ground_truth_against_itself_is_zero() {
    for d in posegraph::PUBLISHED_DATASETS {
        let g = load(&format!("{d}_ground_truth"));
        let m = evaluate(&g, &g.poses(), &g.poses());
        assert_eq!((m.rpe_l, m.rpe_e, m.ate), (0.0, 0.0, 0.0), "{d}");
    }
}

#[test]
fn rpe_of_the_noisy_files_own_vertices_is_recorded() {
    // Regression values: RPE-L / RPE-E of the odometry-composed VERTEX values of each published trial
    // against the ground truth, over the trial's edges (computed once by this code, recorded here).
    let truth = load("Grid1000_ground_truth").poses();
    let g = load("Grid1000_1");
    let m = evaluate(&g, &g.poses(), &truth);
    let (l, e) = (m.rpe_l, m.rpe_e);
    println!("Grid1000_1 own vertices: rpe_l {l} rpe_e {e} ate {}", m.ate);
    assert!((l - RECORDED_GRID1000_1_RPE_L).abs() < 1e-9 * l, "{l}");
    // RPE-E is about twice RPE-L (the PUDQ tangent holds half-angles and half-translations).
    assert!(e > 1.5 * l && e < 2.5 * l);
}
const RECORDED_GRID1000_1_RPE_L: f64 = 0.06390020059123766;

#[test]
fn ate_is_invariant_to_rigid_motion_and_sees_distortion() {
    let truth = load("M3500_ground_truth").poses();
    let g = Pose2::new(3.0, -7.0, 2.1);
    let moved: Vec<Pose2> = truth.iter().map(|p| g.compose(p)).collect();
    assert!(ate(&moved, &truth) < 1e-9);
    let mut shifted = truth.clone();
    shifted[10].x += 10.0;
    let a = ate(&shifted, &truth);
    // One point moved by 10 among 3500: RMSE after alignment close to 10 / sqrt(3500).
    assert!((a - 10.0 / 3500f64.sqrt()).abs() < 0.01, "{a}");
}

#[test]
fn chordal_and_odometry_recover_noise_free_ground_truth() {
    for d in posegraph::PUBLISHED_DATASETS {
        let g = load(&format!("{d}_ground_truth"));
        for method in [InitMethod::Chordal, InitMethod::Odometry] {
            let est = initialize(&g, method, 0).unwrap();
            let m = evaluate(&g, &est, &g.poses());
            // Ground-truth measurements are printed with 6 decimals, so agreement is at that level;
            // composing them along the odometry chain accumulates that rounding.
            // city10000's ground-truth file is itself not self-consistent: its edge measurements
            // differ from its vertices' relative poses by up to 5.8e-3 (10538 of 20687 edges by more
            // than 1e-4, measured), so only the looser bound applies there.
            let (tol_l, tol_ate) = match (method, d) {
                (_, "city10000") => (2e-3, 5e-2),
                (InitMethod::Chordal, _) => (1e-5, 1e-3),
                _ => (1e-3, 5e-2),
            };
            assert!(m.rpe_l < tol_l && m.ate < tol_ate, "{d} {method:?}: {m:?}");
        }
    }
}

#[test]
fn chordal_on_every_noisy_trial_is_finite_and_better_than_odometry() {
    for d in posegraph::PUBLISHED_DATASETS {
        let truth = load(&format!("{d}_ground_truth")).poses();
        for k in 1..=5 {
            let g = load(&format!("{d}_{k}"));
            let est = initialize(&g, InitMethod::Chordal, 0).unwrap();
            assert!(est.iter().all(|p| p.is_finite()));
            assert_eq!(est[0], g.vertices[0].pose, "anchor keeps its pose");
            let m = evaluate(&g, &est, &truth);
            let odo = evaluate(
                &g,
                &initialize(&g, InitMethod::Odometry, 0).unwrap(),
                &truth,
            );
            println!(
                "{d}_{k}: chordal rpe_l {:.4e} rpe_e {:.4e} ate {:.4e}; odometry rpe_l {:.4e}",
                m.rpe_l, m.rpe_e, m.ate, odo.rpe_l
            );
            assert!(m.rpe_l.is_finite() && m.rpe_l < odo.rpe_l, "{d}_{k}");
        }
    }
}

#[test]
fn random_initialization_is_seeded() {
    let g = load("Grid1000_1");
    let a = initialize(&g, InitMethod::Random, 7).unwrap();
    let b = initialize(&g, InitMethod::Random, 7).unwrap();
    let c = initialize(&g, InitMethod::Random, 8).unwrap();
    assert_eq!(a, b);
    assert_ne!(a, c);
    assert_eq!(a[0], g.vertices[0].pose);
    assert!(
        a.iter()
            .all(|p| p.is_finite() && p.theta.abs() <= std::f64::consts::PI)
    );
}
