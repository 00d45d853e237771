//! [`rtr::request_stop`] (Ctrl-C in `pgo solve`) is process-wide, so it is tested in a process of
//! its own: every staircase asked to stop ends with `Outcome::Interrupted` before its first
//! iteration and still returns an estimate, its start rounded (finite, costlier than the
//! certified optimum on the published Grid1000_1, and not a solved relaxation).

use posegraph::{ReadOptions, read_g2o};
use sesync::{Formulation, Outcome, SyncSettings};

#[test]
fn a_requested_stop_ends_every_staircase_with_its_rounded_start() {
    let dir = posegraph::published_data_dir().expect("published datasets");
    let g = read_g2o(dir.join("Grid1000_1.g2o"), &ReadOptions::default()).unwrap();
    let s = SyncSettings::default();
    let full = sesync::solve(&g, Formulation::Simplified, &s).unwrap();
    assert_eq!(full.outcome, Outcome::GlobalOpt);
    rtr::request_stop();
    let stopped = [
        sesync::solve(&g, Formulation::Simplified, &s).unwrap(),
        sesync::solve(&g, Formulation::Explicit, &s).unwrap(),
        sesync::complex::solve(&g, &s).unwrap(),
    ];
    for r in stopped {
        assert_eq!(r.outcome, Outcome::Interrupted);
        assert_eq!(r.outcome.name(), "interrupted");
        assert_eq!(r.iterations, 0);
        assert!(!r.relaxation_solved);
        assert!(r.cost.is_finite() && r.poses.iter().all(|p| p.is_finite()));
        // The chordal start, rounded: worse than the certified optimum.
        assert!(r.cost > full.cost, "{} against {}", r.cost, full.cost);
    }
}
