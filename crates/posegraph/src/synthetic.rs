//! Small random pose graphs for tests and examples (the project's benchmark datasets are made by the
//! `datagen` crate).

use crate::graph::{Edge, PoseGraph, Vertex};
use nalgebra::Matrix3;
use pudq::Pose2;
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};

/// A random connected graph: `n` poses uniform in a 10 m square with headings in (-3.1, 3.1), a chain
/// plus `extra` random (possibly parallel) edges, each measurement the true relative pose composed on
/// the right with uniform noise of half-width `noise` on (x, y, theta), information `A A^T + I` with
/// `A` uniform in [-1, 1]. The vertex poses are the ground truth.
pub fn random_graph(n: usize, extra: usize, noise: f64, seed: u64) -> PoseGraph {
    let mut rng = StdRng::seed_from_u64(seed);
    let truth: Vec<Pose2> = (0..n)
        .map(|_| {
            Pose2::new(
                rng.random_range(-5.0..5.0),
                rng.random_range(-5.0..5.0),
                rng.random_range(-3.1..3.1),
            )
        })
        .collect();
    let mut pairs: Vec<(usize, usize)> = (0..n.saturating_sub(1)).map(|k| (k, k + 1)).collect();
    while n > 1 && pairs.len() < n - 1 + extra {
        let (a, b) = (rng.random_range(0..n), rng.random_range(0..n));
        if a != b {
            pairs.push((a, b));
        }
    }
    let u = |r: &mut StdRng| {
        if noise > 0.0 {
            r.random_range(-noise..noise)
        } else {
            0.0
        }
    };
    let edges = pairs
        .into_iter()
        .map(|(i, j)| {
            let eps = Pose2::new(u(&mut rng), u(&mut rng), u(&mut rng));
            let a = Matrix3::from_fn(|_, _| rng.random_range(-1.0..1.0));
            Edge {
                i,
                j,
                measurement: truth[i].between(&truth[j]).compose(&eps),
                information: a * a.transpose() + Matrix3::identity(),
            }
        })
        .collect();
    PoseGraph {
        vertices: truth
            .iter()
            .enumerate()
            .map(|(k, p)| Vertex::new(k as i64, *p))
            .collect(),
        edges,
        ..Default::default()
    }
}

/// Each pose composed on the right with uniform noise of half-width `scale` on (x, y, theta).
pub fn perturb(poses: &[Pose2], scale: f64, seed: u64) -> Vec<Pose2> {
    let mut rng = StdRng::seed_from_u64(seed);
    poses
        .iter()
        .map(|p| {
            p.compose(&Pose2::new(
                rng.random_range(-scale..scale),
                rng.random_range(-scale..scale),
                rng.random_range(-scale..scale),
            ))
        })
        .collect()
}
