//! LM on the published trials: the same minimizer as PUDQ-RTR from chordal initialization.

use posegraph::{InitMethod, ReadOptions, evaluate, initialize, read_g2o};

#[test]
fn same_rpe_as_pudq_rtr_to_three_digits_from_chordal() {
    let dir = posegraph::published_data_dir().expect("published datasets in ../shared");
    for d in ["Grid1000", "M3500"] {
        let truth = read_g2o(
            dir.join(format!("{d}_ground_truth.g2o")),
            &ReadOptions::default(),
        )
        .unwrap()
        .poses();
        for k in 1..=5 {
            let g = read_g2o(dir.join(format!("{d}_{k}.g2o")), &ReadOptions::default()).unwrap();
            let init = initialize(&g, InitMethod::Chordal, 0).unwrap();
            let a = pudq_pgo::solve(&g, &init, &Default::default(), &mut rtr::Silent).unwrap();
            let b = lm::solve(&g, &init, &Default::default(), &mut rtr::Silent).unwrap();
            let (ra, rb) = (
                evaluate(&g, &a.poses, &truth).rpe_l,
                evaluate(&g, &b.poses, &truth).rpe_l,
            );
            println!(
                "{d}_{k}: PUDQ-RTR {ra:.5e} (cost {:.6e}, {} it), LM {rb:.5e} (cost {:.6e}, {} it, {:?}), {:.3} s",
                a.report.cost,
                a.report.iterations,
                b.report.cost,
                b.report.iterations,
                b.report.stop,
                b.profile.total
            );
            // Equal to 3 significant digits.
            assert_eq!(format!("{ra:.2e}"), format!("{rb:.2e}"), "{d}_{k}");
        }
    }
}
