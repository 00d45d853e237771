//! Synthetic ground truths: random walks on a Manhattan grid with proximity loop closures.
//!
//! Grid1000 (footnote 4): "a ground truth trajectory is computed along a randomized grid resembling
//! the Manhattan datasets; loop closure edges were selected at random, with 3.0% probability of an
//! edge at Euclidean inter-pose distances of up to 2 meters". The robot moves one unit per pose along
//! the streets of a grid (street spacing `block`), choosing a turn at each intersection, inside a square
//! that keeps it revisiting places; every pair of non-consecutive poses within `radius` becomes a loop
//! closure with probability `p_loop`. The presets are tuned so that N and M match Grid1000, M3500 and
//! City10000 (M within a few percent; checked by tests).

use crate::Rng;
use nalgebra::Matrix3;
use posegraph::{Edge, PoseGraph, Vertex};
use pudq::{Pose2, wrap_angle};
use rand::RngExt;
use std::collections::HashMap;
use std::f64::consts::FRAC_PI_2;

/// Parameters of the grid-world generator.
#[derive(Clone, Debug, PartialEq)]
pub struct GridWorld {
    /// Number of poses `N`.
    pub n: usize,
    /// Street spacing, in steps (1: every grid point is an intersection).
    pub block: i64,
    /// Half-width of the square the walk stays in, in steps.
    pub half_width: i64,
    /// Probability of turning left and right at an intersection (each); otherwise straight on.
    pub p_turn: f64,
    /// Loop-closure radius, metres (one step = 1 m).
    pub radius: f64,
    /// Probability that a pair of poses within `radius` is a loop closure.
    pub p_loop: f64,
    /// Loop closures per pose to aim for instead of `p_loop`: each pair within `radius` is then a
    /// loop closure with probability `loops_per_pose * n / pairs` (the walk's revisits grow slowly
    /// with `n`; this keeps the number of edges per pose fixed). `None`: `p_loop` as given.
    pub loops_per_pose: Option<f64>,
}

impl GridWorld {
    /// Grid1000: N = 1000, loop closures with 3% probability within 2 m (footnote 4); M close to 1250.
    pub fn grid1000() -> Self {
        GridWorld {
            n: 1000,
            block: 1,
            half_width: 15,
            p_turn: 0.2,
            radius: 2.0,
            p_loop: 0.03,
            loops_per_pose: None,
        }
    }

    /// This world resized for `n` poses at the preset's density: the square's side grows with
    /// `sqrt(n / n_ref)` (`n_ref` = 1000, 3500, 10000 for the grid, Manhattan and city presets), so
    /// the area per pose stays the preset's, and the loop closures per pose are held at the
    /// preset's (measured at `n_ref`: 0.255, 0.670 and 1.008; see `loops_per_pose`), with the same
    /// spatial radius. At `n = n_ref` it is the preset itself, byte for byte.
    pub fn at_constant_density(mut self, n: usize, n_ref: usize) -> Self {
        if n == n_ref {
            return self;
        }
        let scale = (n as f64 / n_ref.max(1) as f64).sqrt();
        self.half_width = ((self.half_width as f64 * scale).round() as i64).max(self.block);
        self.loops_per_pose = Some(match (self.block, n_ref) {
            (1, _) => 0.255,
            (_, 3500) => 0.670,
            _ => 1.008,
        });
        self.n = n;
        self
    }

    /// The grid preset for `n` poses at Grid1000's density.
    pub fn grid(n: usize) -> Self {
        Self::grid1000().at_constant_density(n, 1000)
    }

    /// The Manhattan preset for `n` poses at M3500's density.
    pub fn manhattan_scaled(n: usize) -> Self {
        Self::manhattan(3500).at_constant_density(n, 3500)
    }

    /// The city preset for `n` poses at City10000's density.
    pub fn city_scaled(n: usize) -> Self {
        Self::city(10000).at_constant_density(n, 10000)
    }

    /// Manhattan-style (like M3500: N = 3500, M close to 5598), in M3500's world whatever `n` (the
    /// density then grows with `n`; [`GridWorld::manhattan_scaled`] keeps it).
    pub fn manhattan(n: usize) -> Self {
        GridWorld {
            n,
            block: 5,
            half_width: 30,
            p_turn: 0.3,
            radius: 1.0,
            p_loop: 0.121,
            loops_per_pose: None,
        }
    }

    /// City-style (like City10000: N = 10000, M close to 20687), in City10000's world whatever `n`
    /// ([`GridWorld::city_scaled`] keeps the density).
    pub fn city(n: usize) -> Self {
        GridWorld {
            n,
            block: 4,
            half_width: 25,
            p_turn: 0.3,
            radius: 1.0,
            p_loop: 0.0614,
            loops_per_pose: None,
        }
    }

    /// Generates the ground-truth graph: poses, exact relative measurements, and the placeholder
    /// information `diag(5e-4)` of the published ground-truth files.
    pub fn generate(&self, rng: &mut Rng) -> PoseGraph {
        let dirs = [(1i64, 0i64), (0, 1), (-1, 0), (0, -1)];
        let mut pos = (0i64, 0i64);
        let mut heading = 0usize; // index into dirs, angle = heading * pi/2
        let mut cells: Vec<((i64, i64), usize)> = Vec::with_capacity(self.n);
        for k in 0..self.n {
            if k > 0 {
                pos = (pos.0 + dirs[heading].0, pos.1 + dirs[heading].1);
            }
            // Choose the heading for the next step at intersections; never leave the square.
            let at_intersection =
                pos.0.rem_euclid(self.block) == 0 && pos.1.rem_euclid(self.block) == 0;
            let inside = |h: usize| {
                let (x, y) = (
                    pos.0 + self.block * dirs[h].0,
                    pos.1 + self.block * dirs[h].1,
                );
                x.abs() <= self.half_width && y.abs() <= self.half_width
            };
            if at_intersection {
                let u: f64 = rng.random();
                let mut h = if u < self.p_turn {
                    (heading + 1) % 4
                } else if u < 2.0 * self.p_turn {
                    (heading + 3) % 4
                } else {
                    heading
                };
                if !inside(h) {
                    let options: Vec<usize> = [1, 3, 0, 2]
                        .iter()
                        .map(|d| (heading + d) % 4)
                        .filter(|&c| inside(c))
                        .collect();
                    h = options[rng.random_range(0..options.len())];
                }
                heading = h;
            }
            cells.push((pos, heading));
        }
        let poses: Vec<Pose2> = cells
            .iter()
            .map(|&((x, y), h)| Pose2::new(x as f64, y as f64, wrap_angle(h as f64 * FRAC_PI_2)))
            .collect();
        // Spatial hash for the proximity search.
        let cell = self.radius.max(1.0);
        let key = |p: &Pose2| ((p.x / cell).floor() as i64, (p.y / cell).floor() as i64);
        let mut grid: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
        let info = Matrix3::identity() * 5e-4;
        // The earlier non-neighbour poses within the radius of pose j, in index order.
        let near_pairs =
            |grid: &HashMap<(i64, i64), Vec<usize>>, j: usize, near: &mut Vec<usize>| {
                let (cx, cy) = key(&poses[j]);
                near.clear();
                for dx in -1..=1 {
                    for dy in -1..=1 {
                        if let Some(v) = grid.get(&(cx + dx, cy + dy)) {
                            near.extend(v.iter().copied().filter(|&i| {
                                i + 1 < j
                                    && (poses[i].translation() - poses[j].translation()).norm()
                                        <= self.radius + 1e-9
                            }));
                        }
                    }
                }
                near.sort_unstable();
            };
        let mut near: Vec<usize> = Vec::new();
        let p_loop = match self.loops_per_pose {
            None => self.p_loop,
            Some(target) => {
                let mut pairs = 0usize;
                let mut g: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
                for (j, pose) in poses.iter().enumerate().take(self.n) {
                    near_pairs(&g, j, &mut near);
                    pairs += near.len();
                    g.entry(key(pose)).or_default().push(j);
                }
                (target * self.n as f64 / pairs.max(1) as f64).min(1.0)
            }
        };
        let mut edges = Vec::new();
        for j in 0..self.n {
            if j > 0 {
                edges.push(Edge {
                    i: j - 1,
                    j,
                    measurement: poses[j - 1].between(&poses[j]),
                    information: info,
                });
            }
            near_pairs(&grid, j, &mut near);
            for &i in &near {
                if rng.random::<f64>() < p_loop {
                    edges.push(Edge {
                        i,
                        j,
                        measurement: poses[i].between(&poses[j]),
                        information: info,
                    });
                }
            }
            grid.entry(key(&poses[j])).or_default().push(j);
        }
        PoseGraph {
            vertices: poses
                .iter()
                .enumerate()
                .map(|(k, p)| Vertex::new(k as i64, *p))
                .collect(),
            edges,
            ..Default::default()
        }
    }
}
