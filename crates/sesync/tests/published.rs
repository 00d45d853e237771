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

/// SE-Sync reproduces Table I (its output polished; the rounded output SE-Sync C++ returns is within
/// 5% too), certifies 13 of 15 trials with its rigorous bound (all but Grid1000_5 and M3500_5, as
/// SE-Sync C++), and the complex relaxation (cpl-sync) certifies 14 (all but Grid1000_5), agreeing
/// with SE-Sync to 1e-8 relative in F wherever both certify.
#[test]
fn sesync_and_cpl_sync_reproduce_table_i_and_certify_where_their_relaxations_are_exact() {
    let (mut sesync_certified, mut cpl_certified) = (0, 0);
    for (d, cells) in TABLE_I {
        let truth = load(&format!("{d}_ground_truth")).poses();
        for (k, &paper) in cells.iter().enumerate() {
            let g = load(&format!("{d}_{}", k + 1));
            let r = solve(&g, Formulation::Simplified, &SyncSettings::default()).unwrap();
            let c = sesync::complex::solve(&g, &SyncSettings::default()).unwrap();
            let rpe = evaluate(&g, &r.poses, &truth).rpe_l;
            let rpe_rounded = evaluate(&g, &r.rounded_poses, &truth).rpe_l;
            let rel = (rpe - paper) / paper;
            println!(
                "{d}_{}: RPE-L {rpe:.4e} (rounded {rpe_rounded:.4e}; paper {paper:.1e}, {:+.1}%), {} rank {} certified {} gap {:.2e} lambda_min {:.2e}, {:.2} s; cpl-sync rank {} certified {} F {:.9} gap {:.2e}, {:.2} s",
                k + 1,
                100.0 * rel,
                r.outcome.name(),
                r.rank,
                r.certified,
                r.relative_gap,
                r.lambda_min,
                r.time.total,
                c.rank,
                c.certified,
                c.cost,
                c.relative_gap,
                c.time.total
            );
            assert!(rel.abs() <= 0.05, "{d}_{}: {rpe:.4e} vs {paper:.1e}", k + 1);
            assert!((rpe_rounded - paper).abs() <= 0.05 * paper);
            // The SDP optimum is found everywhere; the relaxation is not exact on the noisiest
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
            assert_eq!(r.relaxation_exact, !inexact);
            if inexact {
                assert!(r.relative_gap > 1e-4 && r.relative_gap < 1e-2);
            }
            assert_eq!(
                c.certified,
                !(d == "Grid1000" && k == 4),
                "{d}_{}: cpl-sync",
                k + 1
            );
            if c.certified && r.certified {
                assert!(
                    (c.cost - r.cost).abs() <= 1e-8 * r.cost,
                    "{d}_{}: F {} vs {}",
                    k + 1,
                    c.cost,
                    r.cost
                );
            }
            // Every bound is below every cost reached, up to the rounding of F (its translation
            // elimination: measured below 1e-10 relative).
            let best = r.cost.min(c.cost) * (1.0 + 1e-9);
            assert!(r.lower_bound <= best && c.lower_bound <= best);
            sesync_certified += usize::from(r.certified);
            cpl_certified += usize::from(c.certified);
            if d == "M3500" && k == 4 {
                // Certified by the complex relaxation at the value CPL-SLAM's C++ reports, where the
                // real relaxation's value lies below it (not tight).
                assert!(
                    (c.cost - 23272.508013).abs() <= 1e-6 * 23272.508013,
                    "{}",
                    c.cost
                );
                assert!(r.sdp_value < c.cost * (1.0 - 1e-5));
            }
        }
    }
    assert_eq!((sesync_certified, cpl_certified), (13, 14));
}

/// The polish makes the output a critical point of F where the rounding is not (the relaxation is
/// not tight), and `polish: false` returns the rounded estimate, SE-Sync C++'s output.
#[test]
fn polish_reaches_the_local_minimum_on_the_noisiest_trials() {
    for (name, polished_max, rounded) in [
        ("Grid1000_5", 2816.77, 2829.322),
        ("M3500_5", 23272.52, 23285.555),
    ] {
        let g = load(name);
        let r = solve(&g, Formulation::Simplified, &SyncSettings::default()).unwrap();
        assert!(r.cost <= polished_max, "{name}: {}", r.cost);
        assert!(
            (r.rounded_cost - rounded).abs() < 1e-3,
            "{name}: rounded {}",
            r.rounded_cost
        );
        let raw = solve(
            &g,
            Formulation::Simplified,
            &SyncSettings {
                polish: false,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(raw.polished_cost, None);
        assert_eq!(raw.cost, raw.rounded_cost);
        assert!((raw.cost - rounded).abs() < 1e-3, "{name}: {}", raw.cost);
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
