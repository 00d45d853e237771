//! Micro-benchmarks of the hot paths on M3500_1: residuals + Jacobians of all edges (one
//! linearization), the Gauss-Newton Hessian-vector product, one preconditioned tCG step (Hessian-vector
//! product + Cholesky solve), and chordal initialization.

use criterion::{Criterion, criterion_group, criterion_main};
use pgo_benches::load;
use pudq_pgo::{InformationModel, Preconditioner, PudqPgo};
use rtr::Problem;
use std::hint::black_box;

fn hot_paths(c: &mut Criterion) {
    let g = load("M3500_1");
    let init = posegraph::chordal_initialization(&g).unwrap();
    let x: Vec<pudq::Pudq> = init.iter().map(pudq::Pudq::from_pose).collect();
    let mut group = c.benchmark_group("hot_paths/M3500_1");
    let mut p = PudqPgo::new(&g, InformationModel::Se2, Preconditioner::None).unwrap();
    let n = p.tangent_len();
    let mut grad = vec![0.0; n];
    group.bench_function(
        "linearize (residuals + Jacobians + gradient, all edges)",
        |b| b.iter(|| p.linearize(black_box(&x), &mut grad)),
    );
    let v: Vec<f64> = (0..n).map(|k| ((k as f64) * 0.37).sin()).collect();
    let mut out = vec![0.0; n];
    group.bench_function("gauss-newton hessian-vector product", |b| {
        b.iter(|| p.hess_vec(black_box(&v), &mut out))
    });
    let mut pc = PudqPgo::new(&g, InformationModel::Se2, Preconditioner::Cholesky).unwrap();
    pc.linearize(&x, &mut grad);
    pc.prepare_model();
    let mut z = vec![0.0; n];
    group.bench_function("one preconditioned tCG step (Hv + Cholesky solve)", |b| {
        b.iter(|| {
            pc.hess_vec(black_box(&v), &mut out);
            pc.precondition(&out, &mut z);
        })
    });
    group.bench_function(
        "cholesky refactorization (linearize with preconditioner)",
        |b| {
            b.iter(|| {
                pc.linearize(black_box(&x), &mut grad);
                pc.prepare_model();
            })
        },
    );
    group.bench_function("chordal initialization", |b| {
        b.iter(|| posegraph::chordal_initialization(black_box(&g)).unwrap())
    });
    group.finish();
}

criterion_group!(benches, hot_paths);
criterion_main!(benches);
