//! PUDQ-RTR on the published Table I trials (../shared/datasets/planar_pgo).

use posegraph::{InitMethod, PoseGraph, ReadOptions, evaluate, initialize, read_g2o};
use pudq_pgo::{PgoSettings, solve};

fn load(name: &str) -> PoseGraph {
    let dir = posegraph::published_data_dir().expect(
        "published datasets not found: expected ../shared/datasets/planar_pgo beside the workspace",
    );
    read_g2o(dir.join(format!("{name}.g2o")), &ReadOptions::default()).unwrap()
}

/// Table I, Algorithm 1 column, RPE-L.
const TABLE_I: [(&str, [f64; 5]); 3] = [
    ("Grid1000", [5.4e-3, 1.3e-2, 3.1e-2, 7.0e-2, 1.7e-1]),
    ("M3500", [4.4e-3, 1.0e-2, 2.5e-2, 6.0e-2, 1.4e-1]),
    ("city10000", [3.6e-3, 8.5e-3, 2.0e-2, 4.8e-2, 1.2e-1]),
];

/// Runs from `init`, checks Lemma 4 (monotone cost over the iterates, up to rounding)
/// and the stopping criterion; returns the RPE-L against ground truth.
fn run_and_check(g: &PoseGraph, init: &[pudq::Pose2], truth: &PoseGraph, what: &str) -> f64 {
    let s = PgoSettings::default();
    let r = solve(g, init, &s, &mut rtr::Silent).unwrap();
    let rep = &r.report;
    assert_eq!(
        rep.stop,
        rtr::StopReason::GradientTolerance,
        "{what}: {:?} after {}",
        rep.stop,
        rep.iterations
    );
    assert!(rep.grad_norm <= s.rtr.grad_tol, "{what}");
    for w in rep.history.windows(2) {
        let guard = s.rtr.accepted_increase_bound(w[0].cost, w[1].rho);
        assert!(
            w[1].cost <= w[0].cost + guard,
            "{what}: cost increased at iteration {}",
            w[1].k
        );
    }
    assert!(r.poses.iter().all(|p| p.is_finite()));
    evaluate(g, &r.poses, &truth.poses()).rpe_l
}

#[test]
fn table_i_algorithm_1_column_grid1000_and_m3500_within_5_percent() {
    for (d, cells) in &TABLE_I[..2] {
        let truth = load(&format!("{d}_ground_truth"));
        for (k, &paper) in cells.iter().enumerate() {
            let g = load(&format!("{d}_{}", k + 1));
            let init = initialize(&g, InitMethod::Chordal, 0).unwrap();
            let rpe = run_and_check(&g, &init, &truth, &format!("{d}_{}", k + 1));
            let rel = (rpe - paper) / paper;
            println!(
                "{d}_{}: RPE-L {rpe:.4e}, paper {paper:.1e}, {:+.1}%",
                k + 1,
                100.0 * rel
            );
            assert!(
                rel.abs() <= 0.05,
                "{d}_{}: RPE-L {rpe:.4e} vs Table I {paper:.1e}",
                k + 1
            );
        }
    }
}

#[test]
fn converges_from_odometry_on_grid1000_and_m3500() {
    for d in ["Grid1000", "M3500"] {
        let truth = load(&format!("{d}_ground_truth"));
        for k in 1..=5 {
            let g = load(&format!("{d}_{k}"));
            let init = initialize(&g, InitMethod::Odometry, 0).unwrap();
            let rpe = run_and_check(&g, &init, &truth, &format!("{d}_{k} odometry"));
            println!("{d}_{k} from odometry: RPE-L {rpe:.4e}");
        }
    }
}

#[test]
fn converges_from_three_random_initializations_on_grid1000() {
    let truth = load("Grid1000_ground_truth");
    for k in 1..=5 {
        let g = load(&format!("Grid1000_{k}"));
        for seed in 1..=3 {
            let init = initialize(&g, InitMethod::Random, seed).unwrap();
            let rpe = run_and_check(
                &g,
                &init,
                &truth,
                &format!("Grid1000_{k} random seed {seed}"),
            );
            println!(
                "Grid1000_{k} from random seed {seed}: RPE-L {rpe:.4e} (a stationary point, not the global one)"
            );
        }
    }
}
