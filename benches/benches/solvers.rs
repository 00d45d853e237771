//! End-to-end solve time per solver (initialization excluded) on Grid1000_1, M3500_1, city10000_1.

use criterion::{Criterion, criterion_group, criterion_main};
use pgo_benches::load;
use std::hint::black_box;

fn solvers(c: &mut Criterion) {
    let mut group = c.benchmark_group("solve");
    group.sample_size(10);
    for name in ["Grid1000_1", "M3500_1", "city10000_1"] {
        let g = load(name);
        let init = posegraph::chordal_initialization(&g).unwrap();
        // The start is the chordal estimate, so it also judges the data's scale (as `pgo solve`).
        let pudq_settings = pudq_pgo::PgoSettings {
            scale_reference: posegraph::ScaleReference::Start,
            ..Default::default()
        };
        group.bench_function(format!("pudq-rtr/{name}"), |b| {
            b.iter(|| {
                pudq_pgo::solve(&g, black_box(&init), &pudq_settings, &mut rtr::Silent).unwrap()
            })
        });
        let lm_settings = lm::LmSettings {
            scale_reference: posegraph::ScaleReference::Start,
            ..Default::default()
        };
        group.bench_function(format!("lm-se2/{name}"), |b| {
            b.iter(|| lm::solve(&g, black_box(&init), &lm_settings, &mut rtr::Silent).unwrap())
        });
        // Like SE-Sync's, cpl-sync's time includes its chordal initialization and the polish.
        group.bench_function(format!("cpl-sync/{name}"), |b| {
            b.iter(|| sesync::complex::solve(black_box(&g), &Default::default()).unwrap())
        });
        if name != "city10000_1" {
            // SE-Sync's time includes its own chordal initialization, as SE-Sync reports it.
            group.bench_function(format!("sesync/{name}"), |b| {
                b.iter(|| {
                    sesync::solve(
                        black_box(&g),
                        sesync::Formulation::Simplified,
                        &Default::default(),
                    )
                    .unwrap()
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, solvers);
criterion_main!(benches);
