//! Initializations: chordal relaxation (Martinec & Pajdla; SE-Sync's default and the paper's), odometry
//! (composition along a spanning tree) and seeded random poses.
//!
//! Every initializer keeps the anchor vertex ([`PoseGraph::anchor`]) at its pose in the input.

use crate::error::GraphError;
use crate::graph::PoseGraph;
use crate::sparse::{
    BlockPattern, BlockPatternBuilder, BlockValues, ND_MIN_BLOCKS, Ordering, SpdFactor,
};
use faer::c64;
use nalgebra::{Matrix2, Vector2};
use pudq::{Pose2, wrap_angle};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use std::collections::VecDeque;

/// How to initialize the vertex poses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum InitMethod {
    /// Chordal relaxation of the rotations, then linear least squares for the translations.
    Chordal,
    /// Composition of measurements along a spanning tree that prefers odometry edges.
    Odometry,
    /// Uniformly random poses (seeded).
    Random,
    /// The poses stored in the file itself.
    File,
}

impl InitMethod {
    /// The CLI name.
    pub fn name(&self) -> &'static str {
        match self {
            InitMethod::Chordal => "chordal",
            InitMethod::Odometry => "odometry",
            InitMethod::Random => "random",
            InitMethod::File => "file",
        }
    }
}

/// Which estimate judges the data's scale for the scale-free tolerances ([`rtr::DataScale`]): a good
/// one, so the chordal initialization.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ScaleReference {
    /// The solver's starting poses: use when they are the chordal initialization (no extra work).
    Start,
    /// The chordal initialization, computed for the purpose (the default: right for any start).
    #[default]
    Chordal,
}

impl ScaleReference {
    /// The reference poses for a solve of `graph` from `start` (the start itself when the chordal
    /// initialization cannot be computed, e.g. its system is numerically singular).
    pub fn poses<'a>(
        &self,
        graph: &PoseGraph,
        start: &'a [Pose2],
    ) -> std::borrow::Cow<'a, [Pose2]> {
        match self {
            ScaleReference::Chordal => match chordal_initialization(graph) {
                Ok(p) => std::borrow::Cow::Owned(p),
                Err(_) => std::borrow::Cow::Borrowed(start),
            },
            ScaleReference::Start => std::borrow::Cow::Borrowed(start),
        }
    }
}

/// Computes an initial estimate with the given method (`seed` is used by `Random` only). `File` on a
/// graph with implied vertices (an edge-only file) is an error: such a file holds no poses.
pub fn initialize(
    graph: &PoseGraph,
    method: InitMethod,
    seed: u64,
) -> Result<Vec<Pose2>, GraphError> {
    match method {
        InitMethod::Chordal => chordal_initialization(graph),
        InitMethod::Odometry => Ok(odometry_initialization(graph)),
        InitMethod::Random => Ok(random_initialization(graph, seed)),
        InitMethod::File => graph.declared_poses("the input"),
    }
}

/// `B x B`-block pattern over the free (non-anchor) vertices, one off-diagonal block per edge.
struct FreeBlocks<const B: usize> {
    pattern: BlockPattern<B>,
    /// Per edge: slot and transposition flag of its `(i, j)` block, if both ends are free.
    edge_slots: Vec<Option<(usize, bool)>>,
}

impl<const B: usize> FreeBlocks<B> {
    fn new(graph: &PoseGraph, ordering: Ordering) -> Result<Self, GraphError> {
        let n = graph.num_vertices() - 1;
        let mut b = BlockPatternBuilder::<B>::new(n).ordering(ordering);
        let edge_slots = graph
            .edges
            .iter()
            .map(|e| match (graph.free_index(e.i), graph.free_index(e.j)) {
                (Some(a), Some(c)) => Some(b.push_off_diagonal(a, c)),
                _ => None,
            })
            .collect();
        let pattern = b.build().map_err(GraphError::LinearAlgebra)?;
        Ok(FreeBlocks {
            pattern,
            edge_slots,
        })
    }
}

impl FreeBlocks<2> {
    /// Adds `m` as the block `(i, j)` of edge `k` (row `i`, column `j`; its transpose is implied).
    fn add_edge_block(&self, vals: &mut BlockValues<2>, k: usize, m: &Matrix2<f64>) {
        if let Some((slot, transposed)) = self.edge_slots[k] {
            vals.add(slot, &if transposed { m.transpose() } else { *m });
        }
    }

    /// Solves the system of `vals` into `rhs`, refactoring into `factor` when there is one (the
    /// rotation and translation systems share the pattern, and a fresh factor is first-touch
    /// memory: city10000's initialization takes 39 ms instead of 45).
    fn solve(
        &self,
        vals: &BlockValues<2>,
        rhs: &mut [f64],
        factor: &mut Option<SpdFactor>,
    ) -> Result<(), GraphError> {
        let f = match factor {
            Some(f) => {
                self.pattern
                    .refactor(vals, f)
                    .map_err(GraphError::LinearAlgebra)?;
                f
            }
            None => factor.insert(
                self.pattern
                    .factor(vals)
                    .map_err(GraphError::LinearAlgebra)?,
            ),
        };
        f.solve_in_place(rhs);
        Ok(())
    }
}

fn rot(theta: f64) -> Matrix2<f64> {
    let (s, c) = theta.sin_cos();
    Matrix2::new(c, -s, s, c)
}

/// Chordal initialization (Martinec & Pajdla 2007; SE-Sync's `chordal_initialization` in 2D).
///
/// Rotations: each `R_v` is relaxed to the unconstrained pair `u_v = (cos, sin)`, the first column of
/// `R_v`; the weighted linear least-squares problem `sum kappa_ij ||u_j - R(theta_ij) u_i||^2` with the
/// anchor's `u` fixed is solved by sparse Cholesky, and each `u_v` is projected to SO(2) by
/// normalization. Weights: `kappa_ij = I33`, the rotational entry of the edge information (as SE-Sync).
/// From [`ND_MIN_BLOCKS`] free vertices (where the orderings are nested dissection) the same
/// problem is solved with `u_v` as a complex number, `sum kappa_ij |u_j - e^(i theta_ij) u_i|^2`:
/// every block of its 2x2-block normal equations is a scaled rotation, so the Hermitian scalar
/// system is the same one at half the factorization's flops. Below, the 2x2 form is kept: SE-Sync's
/// rounded estimates on the published trials depend on the rounding of this initialization (see
/// [`Ordering::AutoScalarAmd`]).
///
/// Translations: with the rotations fixed, `sum (t_j - t_i - R_i t_ij)^T W_ij (t_j - t_i - R_i t_ij)`
/// with `W_ij = R_i Omega_tt R_i^T`, `Omega_tt` the 2x2 translational block of the information, is
/// solved by sparse Cholesky with the anchor's translation fixed. From [`ND_MIN_BLOCKS`] free
/// vertices the weights are isotropic, `W_ij = tau_ij I` with `tau_ij = tr(Omega_tt) / 2`, the mean
/// of `Omega_tt`'s eigenvalues (SE-Sync's [`crate::isotropic_weights`] takes their harmonic mean,
/// `2 / tr(Omega_tt^-1)`): the system is then a weighted graph Laplacian on the rotation
/// stage's scalar pattern and ordering, one real factorization for both coordinates, instead of a
/// 2x2-block system with its own symbolic analysis. Measured on the 10^6-pose city: the
/// initialization 22.5 -> 15.3 s (the whole PUDQ-RTR process 104.2 -> 97.5 s), and PUDQ-RTR from
/// it takes the same 18 iterations (75 tCG steps against 72); at 10^5 1.57 -> 1.21 s, 11 iterations
/// either way (49 tCG steps against 45).
///
/// The patterns are in [`Ordering::by_vertices`]: faer's AMD of the scalar 2x2 pattern below 10^4
/// vertices, the block graph's ordering (shared with the solvers' patterns) from there.
pub fn chordal_initialization(graph: &PoseGraph) -> Result<Vec<Pose2>, GraphError> {
    let n = graph.num_vertices();
    chordal(graph, n > ND_MIN_BLOCKS, Ordering::by_vertices(n))
}

/// [`chordal_initialization`] in its large-map form (complex rotations, isotropic translations)
/// or not (the 2x2 form), its pattern in `ordering`.
fn chordal(graph: &PoseGraph, large: bool, ordering: Ordering) -> Result<Vec<Pose2>, GraphError> {
    graph.check_solvable("graph")?;
    let n = graph.num_vertices();
    let anchor = graph.anchor();
    let a_pose = graph.vertices[anchor].pose;
    if n == 1 {
        return Ok(vec![a_pose]);
    }
    // Rotations in the gauge where the anchor has angle 0, then translations with the anchor at
    // the origin, as `(x, y)` per free vertex.
    let (theta, t) = if large {
        let blocks = FreeBlocks::<1>::new(graph, ordering)?;
        let theta = complex_rotations(graph, &blocks)?;
        let t = isotropic_translations(graph, &blocks, &theta)?;
        (theta, t)
    } else {
        let blocks = FreeBlocks::<2>::new(graph, ordering)?;
        let mut factor = None;
        let theta = block_rotations(graph, &blocks, &mut factor)?;
        let t = translations(graph, &blocks, &theta, &mut factor)?;
        (theta, t)
    };
    let poses: Vec<Pose2> = (0..n)
        .map(|v| match graph.free_index(v) {
            Some(f) => Pose2::new(t[f].0, t[f].1, wrap_angle(theta[v])),
            None => Pose2::identity(),
        })
        .collect();
    if poses.iter().any(|p| !p.is_finite()) {
        return Err(GraphError::LinearAlgebra(
            "chordal initialization produced non-finite poses".into(),
        ));
    }
    // Move the gauge so that the anchor keeps its input pose.
    Ok(poses.iter().map(|p| a_pose.compose(p)).collect())
}

/// The chordal translations with the information's 2x2 weights, on the rotation stage's pattern
/// and factor.
fn translations(
    graph: &PoseGraph,
    blocks: &FreeBlocks<2>,
    theta: &[f64],
    factor: &mut Option<SpdFactor>,
) -> Result<Vec<(f64, f64)>, GraphError> {
    let mut vals = blocks.pattern.values();
    let mut rhs = vec![0.0; 2 * (graph.num_vertices() - 1)];
    for (k, e) in graph.edges.iter().enumerate() {
        let ri = rot(theta[e.i]);
        let info_t = e.information.fixed_view::<2, 2>(0, 0).into_owned();
        let w = ri * info_t * ri.transpose();
        let d = ri * e.measurement.translation();
        let (fi, fj) = (graph.free_index(e.i), graph.free_index(e.j));
        if let Some(i) = fi {
            vals.add(blocks.pattern.diagonal(i), &w);
            add_rhs(&mut rhs, i, -(w * d));
        }
        if let Some(j) = fj {
            vals.add(blocks.pattern.diagonal(j), &w);
            add_rhs(&mut rhs, j, w * d);
        }
        if fi.is_some() && fj.is_some() {
            blocks.add_edge_block(&mut vals, k, &(-w));
        }
    }
    blocks.solve(&vals, &mut rhs, factor)?;
    Ok(rhs.chunks_exact(2).map(|c| (c[0], c[1])).collect())
}

/// The chordal translations with isotropic weights `tr(Omega_tt) / 2`: a weighted Laplacian of the
/// scalar pattern, solved for the two coordinates as two right-hand sides.
fn isotropic_translations(
    graph: &PoseGraph,
    blocks: &FreeBlocks<1>,
    theta: &[f64],
) -> Result<Vec<(f64, f64)>, GraphError> {
    let m = graph.num_vertices() - 1;
    let mut vals = blocks.pattern.values();
    // Column-major: the x coordinates, then the y coordinates.
    let mut rhs = vec![0.0; 2 * m];
    for (k, e) in graph.edges.iter().enumerate() {
        let tau = 0.5 * (e.information[(0, 0)] + e.information[(1, 1)]);
        let d = tau * (rot(theta[e.i]) * e.measurement.translation());
        let (fi, fj) = (graph.free_index(e.i), graph.free_index(e.j));
        for (f, sign) in [(fi, -1.0), (fj, 1.0)] {
            if let Some(v) = f {
                vals.vals[blocks.pattern.diagonal(v)] += tau;
                rhs[v] += sign * d[0];
                rhs[m + v] += sign * d[1];
            }
        }
        if let Some((slot, _)) = blocks.edge_slots[k] {
            vals.vals[slot] -= tau;
        }
    }
    let factor = blocks
        .pattern
        .factor(&vals)
        .map_err(GraphError::LinearAlgebra)?;
    factor.solve_many_in_place(&mut rhs, 2);
    Ok((0..m).map(|v| (rhs[v], rhs[m + v])).collect())
}

fn add_rhs(rhs: &mut [f64], v: usize, r: Vector2<f64>) {
    rhs[2 * v] += r[0];
    rhs[2 * v + 1] += r[1];
}

/// The chordal rotations (angle per vertex, the anchor's 0) from the 2x2-block system, whose
/// factor is left in `factor` for the translations.
fn block_rotations(
    graph: &PoseGraph,
    blocks: &FreeBlocks<2>,
    factor: &mut Option<SpdFactor>,
) -> Result<Vec<f64>, GraphError> {
    let mut vals = blocks.pattern.values();
    let mut rhs = vec![0.0; 2 * (graph.num_vertices() - 1)];
    let u_a = Vector2::new(1.0, 0.0);
    for (k, e) in graph.edges.iter().enumerate() {
        let kappa = e.information[(2, 2)];
        let r = rot(e.measurement.theta);
        let (fi, fj) = (graph.free_index(e.i), graph.free_index(e.j));
        if let Some(i) = fi {
            vals.add(blocks.pattern.diagonal(i), &(Matrix2::identity() * kappa));
        }
        if let Some(j) = fj {
            vals.add(blocks.pattern.diagonal(j), &(Matrix2::identity() * kappa));
        }
        match (fi, fj) {
            // Normal-equation blocks: H_ji = -kappa R_ij, so H_ij = -kappa R_ij^T.
            (Some(_), Some(_)) => blocks.add_edge_block(&mut vals, k, &(-kappa * r.transpose())),
            (None, Some(j)) => add_rhs(&mut rhs, j, kappa * r * u_a),
            (Some(i), None) => add_rhs(&mut rhs, i, kappa * r.transpose() * u_a),
            (None, None) => {}
        }
    }
    blocks.solve(&vals, &mut rhs, factor)?;
    Ok(rotation_angles(graph, |f| (rhs[2 * f], rhs[2 * f + 1])))
}

/// The chordal rotations from the complex form of the same system (`R_ij` is `e^(i theta_ij)`,
/// `R_ij^T` its conjugate, the anchor's `u` is 1).
fn complex_rotations(graph: &PoseGraph, blocks: &FreeBlocks<1>) -> Result<Vec<f64>, GraphError> {
    let zero = c64::new(0.0, 0.0);
    let mut vals = vec![zero; blocks.pattern.num_slots()];
    let mut rhs = vec![zero; graph.num_vertices() - 1];
    for (k, e) in graph.edges.iter().enumerate() {
        let kappa = e.information[(2, 2)];
        let (s, c) = e.measurement.theta.sin_cos();
        let z = c64::new(c, s);
        let (fi, fj) = (graph.free_index(e.i), graph.free_index(e.j));
        if let Some(i) = fi {
            vals[blocks.pattern.diagonal(i)].re += kappa;
        }
        if let Some(j) = fj {
            vals[blocks.pattern.diagonal(j)].re += kappa;
        }
        match (fi, fj) {
            // H_ij = -kappa conj(z); the slot holds H_ji = -kappa z when transposed.
            (Some(_), Some(_)) => {
                if let Some((slot, transposed)) = blocks.edge_slots[k] {
                    vals[slot] -= kappa * if transposed { z } else { z.conj() };
                }
            }
            (None, Some(j)) => rhs[j] += kappa * z,
            (Some(i), None) => rhs[i] += kappa * z.conj(),
            (None, None) => {}
        }
    }
    blocks
        .pattern
        .solve_hermitian(&vals, &mut rhs)
        .map_err(GraphError::LinearAlgebra)?;
    Ok(rotation_angles(graph, |f| (rhs[f].re, rhs[f].im)))
}

/// The angle of each vertex's relaxed rotation `u = (cos, sin)` (`u(f)` for free index `f`; the
/// anchor's is 0).
fn rotation_angles(graph: &PoseGraph, u: impl Fn(usize) -> (f64, f64)) -> Vec<f64> {
    (0..graph.num_vertices())
        .map(|v| {
            graph.free_index(v).map_or(0.0, |f| {
                let (c, s) = u(f);
                s.atan2(c)
            })
        })
        .collect()
}

/// Odometry initialization: composes measurements outward from the anchor along the spanning tree
/// that uses the fewest loop closures (0-1 BFS: odometry edges cost 0, loop closures 1).
pub fn odometry_initialization(graph: &PoseGraph) -> Vec<Pose2> {
    let n = graph.num_vertices();
    if n == 0 {
        return Vec::new();
    }
    let mut adj: Vec<Vec<(usize, usize, bool)>> = vec![Vec::new(); n]; // (neighbour, edge, forward)
    for (k, e) in graph.edges.iter().enumerate() {
        adj[e.i].push((e.j, k, true));
        adj[e.j].push((e.i, k, false));
    }
    let anchor = graph.anchor();
    let mut poses = graph.poses();
    let mut dist = vec![usize::MAX; n];
    let mut done = vec![false; n];
    let mut deque = VecDeque::new();
    dist[anchor] = 0;
    poses[anchor] = graph.vertices[anchor].pose;
    deque.push_back(anchor);
    while let Some(v) = deque.pop_front() {
        if done[v] {
            continue;
        }
        done[v] = true;
        for &(w, k, forward) in &adj[v] {
            let e = &graph.edges[k];
            let cost = usize::from(graph.is_loop_closure(e));
            if dist[v] + cost < dist[w] && !done[w] {
                dist[w] = dist[v] + cost;
                poses[w] = if forward {
                    poses[v].compose(&e.measurement)
                } else {
                    poses[v].compose(&e.measurement.inverse())
                };
                if cost == 0 {
                    deque.push_front(w);
                } else {
                    deque.push_back(w);
                }
            }
        }
    }
    poses
}

/// Random initialization: headings uniform in `(-pi, pi)`, positions uniform in a square of half-width
/// `L = max(1, sqrt(N) * mean ||t_ij||)` around the anchor, which keeps its input pose. `L` is capped
/// at `f64::MAX / 4` so that the square stays representable for any finite measurements.
pub fn random_initialization(graph: &PoseGraph, seed: u64) -> Vec<Pose2> {
    let n = graph.num_vertices();
    if n == 0 {
        return Vec::new();
    }
    // The mean of the norms, accumulated as norm / M so that it cannot overflow.
    let m = graph.edges.len().max(1) as f64;
    let mean_t: f64 = graph
        .edges
        .iter()
        .map(|e| e.measurement.translation().norm() / m)
        .sum();
    let half = (mean_t * (n as f64).sqrt()).clamp(1.0, f64::MAX / 4.0);
    let mut rng = StdRng::seed_from_u64(seed);
    let anchor = graph.anchor();
    let a = graph.vertices[anchor].pose;
    (0..n)
        .map(|v| {
            let p = Pose2::new(
                rng.random_range(-half..half),
                rng.random_range(-half..half),
                rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
            );
            if v == anchor { a } else { a.compose(&p) }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_large_map_form_and_the_block_ordering_give_the_block_form_estimate() {
        // The same least-squares problems in two forms, on random graphs with and without noise and
        // with parallel edges and edges at the anchor in both directions. The rotations agree to the
        // rounding; so do the translations where the translational information is isotropic (where
        // it is not, the large-map form weights them isotropically, so they differ).
        for (n, extra, noise, seed) in [(2, 0, 0.0, 1), (40, 80, 0.05, 2), (300, 900, 0.3, 3)] {
            let mut g = crate::synthetic::random_graph(n, extra, noise, seed);
            assert!(g.edges.iter().any(|e| e.j == g.anchor()) || n == 2);
            let scalar_amd = Ordering::AutoScalarAmd;
            let (a, b) = (
                chordal(&g, false, scalar_amd).unwrap(),
                chordal(&g, true, scalar_amd).unwrap(),
            );
            for (v, (p, q)) in a.iter().zip(&b).enumerate() {
                let dth = wrap_angle(p.theta - q.theta).abs();
                assert!(dth < 1e-12, "n {n} vertex {v}: {p:?} vs {q:?}");
            }
            // The 2x2 form in the block graph's ordering: the same estimate.
            let c = chordal(&g, false, Ordering::Auto).unwrap();
            for (v, (p, q)) in a.iter().zip(&c).enumerate() {
                let dt = (p.translation() - q.translation()).norm();
                let dth = wrap_angle(p.theta - q.theta).abs();
                assert!(dt < 1e-9 && dth < 1e-12, "n {n} vertex {v}: {p:?} vs {q:?}");
            }
            for e in &mut g.edges {
                let tau = 1.0 + e.information[(0, 0)];
                e.information[(0, 1)] = 0.0;
                e.information[(1, 0)] = 0.0;
                e.information[(0, 0)] = tau;
                e.information[(1, 1)] = tau;
            }
            let (a, b) = (
                chordal(&g, false, scalar_amd).unwrap(),
                chordal(&g, true, scalar_amd).unwrap(),
            );
            for (v, (p, q)) in a.iter().zip(&b).enumerate() {
                let dt = (p.translation() - q.translation()).norm();
                let dth = wrap_angle(p.theta - q.theta).abs();
                assert!(dt < 1e-9 && dth < 1e-12, "n {n} vertex {v}: {p:?} vs {q:?}");
            }
        }
    }
}
