//! The Cayley-map pose-graph SDP (crates/cayley) on clarabel: a K = 20 synthetic trajectory
//! (sigma 0.1, the paper's Fig. 9 setting) and the first 20 and 50 vertices of M3500_1, each with all
//! redundant constraints and chordal decomposition, plus the local solver it is polished with.

use cayley::SdpOptions;
use cayley::graph::{CayleyGraph, trajectory};
use cayley::pose::Redundant;
use criterion::{Criterion, criterion_group, criterion_main};
use pgo_benches::load;
use rand::SeedableRng;
use std::hint::black_box;

fn cayley(c: &mut Criterion) {
    let mut group = c.benchmark_group("cayley");
    group.sample_size(10);
    let (traj, truth) = trajectory(20, 0.1, &mut rand::rngs::StdRng::seed_from_u64(0));
    group.bench_function("trajectory K=20: SDP + extraction + polish", |b| {
        b.iter(|| {
            traj.sdp_solve(Redundant::ALL, &SdpOptions::default())
                .unwrap()
        })
    });
    group.bench_function("trajectory K=20: local solve from the truth", |b| {
        b.iter(|| traj.local_solve(black_box(&truth)).unwrap())
    });
    let g = load("M3500_1");
    for n in [20, 50] {
        let sub = g.induced_subgraph(n);
        let init = posegraph::chordal_initialization(&sub).unwrap();
        let cg = CayleyGraph::from_pose_graph(&sub, init[sub.anchor()]);
        group.bench_function(
            format!("M3500_1 first {n}: SDP + extraction + polish"),
            |b| {
                b.iter(|| {
                    cg.sdp_solve(Redundant::ALL, &SdpOptions::default())
                        .unwrap()
                })
            },
        );
    }
    group.finish();
}

criterion_group!(benches, cayley);
criterion_main!(benches);
