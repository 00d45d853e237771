//! SE-Sync and Cartan-Sync on the published Table I trials.

use posegraph::{PoseGraph, ReadOptions, evaluate, read_g2o};
use sesync::{Formulation, SyncSettings, solve};

fn load(name: &str) -> PoseGraph {
    let dir = posegraph::published_data_dir()
        .expect("published datasets in ../shared/datasets/planar_pgo");
    read_g2o(dir.join(format!("{name}.g2o")), &ReadOptions::default()).unwrap()
}

/// Table I, SE-Sync column, RPE-L.
const TABLE_I: [(&str, [f64; 5]); 3] = [
    ("Grid1000", [6.2e-3, 1.5e-2, 3.5e-2, 7.9e-2, 1.9e-1]),
    ("M3500", [5.4e-3, 1.3e-2, 3.1e-2, 7.4e-2, 1.7e-1]),
    ("city10000", [4.9e-3, 1.2e-2, 2.8e-2, 6.6e-2, 1.6e-1]),
];

#[test]
fn sesync_reproduces_table_i_and_certifies_where_the_relaxation_is_exact() {
    for (d, cells) in TABLE_I {
        let truth = load(&format!("{d}_ground_truth")).poses();
        for (k, &paper) in cells.iter().enumerate() {
            let g = load(&format!("{d}_{}", k + 1));
            let r = solve(&g, Formulation::Simplified, &SyncSettings::default()).unwrap();
            let rpe = evaluate(&g, &r.poses, &truth).rpe_l;
            let rel = (rpe - paper) / paper;
            println!(
                "{d}_{}: RPE-L {rpe:.4e} (paper {paper:.1e}, {:+.1}%), {} rank {} certified {} gap {:.2e} lambda_min {:.2e}, {:.2} s",
                k + 1,
                100.0 * rel,
                r.outcome.name(),
                r.rank,
                r.certified,
                r.relative_gap,
                r.lambda_min,
                r.time.total
            );
            assert!(rel.abs() <= 0.05, "{d}_{}: {rpe:.4e} vs {paper:.1e}", k + 1);
            // The SDP optimum is certified everywhere; the rounding is exact except on the noisiest
            // Grid1000 and M3500 trials, where SE-Sync itself reports gaps of 0.67% and 0.087%.
            assert_eq!(r.outcome, sesync::Outcome::GlobalOpt, "{d}_{}", k + 1);
            let inexact = k == 4 && d != "city10000";
            assert_eq!(
                r.certified,
                !inexact,
                "{d}_{}: gap {:.3e}",
                k + 1,
                r.relative_gap
            );
            if inexact {
                assert!(r.relative_gap > 1e-4 && r.relative_gap < 1e-2);
            }
        }
    }
}

#[test]
fn cartan_sync_reaches_the_same_estimate_as_sesync() {
    for d in ["Grid1000", "M3500"] {
        let truth = load(&format!("{d}_ground_truth")).poses();
        for k in 1..=5 {
            let g = load(&format!("{d}_{k}"));
            let a = solve(&g, Formulation::Simplified, &SyncSettings::default()).unwrap();
            let b = solve(&g, Formulation::Explicit, &SyncSettings::default()).unwrap();
            let (ra, rb) = (
                evaluate(&g, &a.poses, &truth).rpe_l,
                evaluate(&g, &b.poses, &truth).rpe_l,
            );
            println!(
                "{d}_{k}: SE-Sync {ra:.5e}, Cartan-Sync {rb:.5e} ({}, rank {})",
                b.outcome.name(),
                b.rank
            );
            assert!((ra - rb).abs() <= 5e-4 * ra, "{d}_{k}: {ra} vs {rb}");
        }
    }
}
