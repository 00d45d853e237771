//! Large maps: a constant-density city of 10^5 poses (`PGO_BENCH_LARGE_N` overrides the size; CI
//! runs each benchmark once at 1,000 poses with `--test` and times nothing). The Gauss-Newton
//! factorization of PUDQ-RTR at the chordal estimate (the symbolic analysis, whose METIS ordering
//! the process caches after the first sample, and one numeric refactorization), and one whole
//! PUDQ-RTR solve from the chordal estimate; the same for the multigrid preconditioner (one
//! recomputation of the hierarchy, one V-cycle, one solve), on the problem renumbered as
//! `pudq_pgo::solve` does for it; and one LM-SE2 solve with each linear solver.

use criterion::{Criterion, criterion_group, criterion_main};
use pudq_pgo::{InformationModel, PgoSettings, Preconditioner, PudqPgo};
use rtr::Problem;
use std::hint::black_box;

fn large(c: &mut Criterion) {
    let n: usize = std::env::var("PGO_BENCH_LARGE_N")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100_000);
    let truth = datagen::truth::GridWorld::city_scaled(n).generate(&mut datagen::rng(7));
    let opts = datagen::NoiseOptions {
        sigma_w: 3.2e-4,
        scale: datagen::WishartScale::PerDof,
        model: datagen::NoiseModel::Euclidean,
    };
    let g = datagen::noisy_trial(&truth, &opts, &mut datagen::rng(8)).expect("representable noise");
    let init = posegraph::chordal_initialization(&g).unwrap();
    let x: Vec<pudq::Pudq> = init.iter().map(pudq::Pudq::from_pose).collect();
    let mut group = c.benchmark_group(format!("large/city{n}"));
    group.sample_size(10);
    group.bench_function(
        "symbolic analysis (pattern, ordering; METIS cached after the first sample)",
        |b| {
            b.iter(|| {
                PudqPgo::new(
                    black_box(&g),
                    InformationModel::Se2,
                    Preconditioner::Cholesky,
                )
                .unwrap()
            })
        },
    );
    let mut p = PudqPgo::new(&g, InformationModel::Se2, Preconditioner::Cholesky).unwrap();
    let mut grad = vec![0.0; p.tangent_len()];
    p.linearize(&x, &mut grad);
    group.bench_function(
        "linearization + numeric factorization of the Gauss-Newton matrix",
        |b| {
            b.iter(|| {
                // A fresh linearization makes the factor stale, so prepare_model refactors.
                p.linearize(black_box(&x), &mut grad);
                p.prepare_model()
            })
        },
    );
    let s = PgoSettings {
        scale_reference: posegraph::ScaleReference::Start,
        preconditioner: Preconditioner::Cholesky,
        ..Default::default()
    };
    group.bench_function("pudq-rtr solve from chordal", |b| {
        b.iter(|| pudq_pgo::solve(&g, black_box(&init), &s, &mut rtr::Silent).unwrap())
    });
    // In the renumbered order `solve` uses with the multigrid.
    let mut p = PudqPgo::new(&g, InformationModel::Se2, Preconditioner::Amg)
        .unwrap()
        .in_bandwidth_order();
    let x = p.to_problem_order(&x);
    p.linearize(&x, &mut grad);
    p.prepare_model();
    group.bench_function(
        "amg: linearization + recomputation of the hierarchy (structure kept)",
        |b| {
            b.iter(|| {
                p.linearize(black_box(&x), &mut grad);
                p.prepare_model()
            })
        },
    );
    let mut z = vec![0.0; grad.len()];
    group.bench_function("amg: one V-cycle", |b| {
        b.iter(|| p.precondition(black_box(&grad), &mut z))
    });
    let s_amg = PgoSettings {
        preconditioner: Preconditioner::Amg,
        ..s
    };
    group.bench_function("amg: pudq-rtr solve from chordal", |b| {
        b.iter(|| pudq_pgo::solve(&g, black_box(&init), &s_amg, &mut rtr::Silent).unwrap())
    });
    for linear_solver in [lm::LinearSolver::Cholesky, lm::LinearSolver::Amg] {
        let s = lm::LmSettings {
            scale_reference: posegraph::ScaleReference::Start,
            linear_solver,
            ..Default::default()
        };
        group.bench_function(
            format!("lm-se2 solve from chordal ({})", linear_solver.name()),
            |b| b.iter(|| lm::solve(&g, black_box(&init), &s, &mut rtr::Silent).unwrap()),
        );
    }
    group.finish();
}

criterion_group!(benches, large);
criterion_main!(benches);
