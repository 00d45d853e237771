//! The isotropic problem data of SE-Sync for d = 2 (Rosen et al., IJRR 2019, Sec. 4).
//!
//! Cost of poses `(R_i, t_i)`:
//! `sum_(i,j) kappa_ij ||R_j - R_i R~_ij||_F^2 + tau_ij ||t_j - t_i - R_i t~_ij||^2`.
//! With `X = [t | R]` this is `tr(X M X^T)`; eliminating the translations gives the rotation-only
//! `tr(R Q R^T)` with `Q = L(G~rho) + Sigma~ - V~^T L(W~tau)^+ V~` (eqs. 20-24 of the SE-Sync paper),
//! where `L(G~rho)` is the rotational connection Laplacian, `L(W~tau)` the translation-weighted graph
//! Laplacian, `V~ = sum tau a_e b_e^T` and `Sigma~ = sum tau b_e b_e^T`, `a_e = e_j - e_i`, `b_e` holding
//! `t~_ij` in block `i`. No matrix is formed: products with `Q` and `M` are edge sums, and
//! `L(W~tau)^+` is applied through a sparse Cholesky factor of `L + w e_0 e_0^T` (the Laplacian pinned
//! at vertex 0, which on the range of `V~` gives `L^+` up to a constant that `V~^T` annihilates).

use faer::c64;
use nalgebra::{Matrix2, Vector2};
use posegraph::sparse::{BlockPattern, BlockPatternBuilder, Ordering, SpdFactor};
use posegraph::{GraphError, PoseGraph};
use std::sync::OnceLock;

/// One isotropic measurement.
#[derive(Clone, Debug)]
pub struct IsoEdge {
    /// Source vertex index.
    pub i: usize,
    /// Target vertex index.
    pub j: usize,
    /// Rotational weight `kappa`.
    pub kappa: f64,
    /// Translational weight `tau`.
    pub tau: f64,
    /// Measured rotation `R~_ij`.
    pub rot: Matrix2<f64>,
    /// Measured translation `t~_ij`.
    pub t: Vector2<f64>,
}

pub use posegraph::isotropic_weights;

fn rot(theta: f64) -> Matrix2<f64> {
    let (s, c) = theta.sin_cos();
    Matrix2::new(c, -s, s, c)
}

/// A `B x B` block pattern with one diagonal block per vertex and one off-diagonal block per edge,
/// with its symbolic Cholesky factorization.
pub struct EdgePattern<const B: usize> {
    /// The pattern.
    pub pattern: BlockPattern<B>,
    /// Slot and transposition flag of each edge's `(i, j)` block.
    pub slots: Vec<(usize, bool)>,
}

impl<const B: usize> EdgePattern<B> {
    /// The pattern of `edges` over `n` vertices (`simplicial`: see
    /// [`BlockPatternBuilder::simplicial`]), in [`Ordering::by_vertices`].
    pub fn new(n: usize, edges: &[IsoEdge], simplicial: bool) -> Result<Self, GraphError> {
        let mut b = BlockPatternBuilder::<B>::new(n)
            .ordering(Ordering::by_vertices(n))
            .simplicial(simplicial);
        let slots = edges
            .iter()
            .map(|e| b.push_off_diagonal(e.i, e.j))
            .collect();
        let pattern = b.build().map_err(GraphError::LinearAlgebra)?;
        Ok(EdgePattern { pattern, slots })
    }
}

/// SE-Sync's objective `F` of poses as given (no translation re-optimization), with its isotropic
/// weights: `sum kappa ||R_j - R_i R~||_F^2 + tau ||t_j - t_i - R_i t~||^2`. O(edges), no
/// factorization.
pub fn isotropic_cost(graph: &PoseGraph, poses: &[pudq::Pose2]) -> Result<f64, GraphError> {
    let mut f = 0.0;
    for (k, e) in graph.edges.iter().enumerate() {
        let (kappa, tau) = isotropic_weights(&e.information).ok_or_else(|| {
            GraphError::LinearAlgebra(format!("edge {k}: singular translational information"))
        })?;
        let (ri, rj) = (rot(poses[e.i].theta), rot(poses[e.j].theta));
        let dr = rj - ri * rot(e.measurement.theta);
        let dt =
            poses[e.j].translation() - poses[e.i].translation() - ri * e.measurement.translation();
        f += kappa * dr.norm_squared() + tau * dt.norm_squared();
    }
    Ok(f)
}

/// Vertices from which SE-Sync factors its rotation preconditioner in complex form
/// ([`SyncData::connection_laplacian_preconditioner`]). Below, the real form: on the published
/// Grid1000 and M3500 trials the rounded estimates of the two whose relaxations are not tight
/// (Grid1000_5, M3500_5) depend on the staircase's rounding, and match SE-Sync C++'s (2829.322,
/// 23285.555) with the real form's; with the complex form's M3500_5 rounds to 23285.569, while
/// the other noisy trials' costs move by at most 2e-12 relative. CPL-Sync takes the complex form
/// at every size.
pub const COMPLEX_PRECONDITIONER_MIN_VERTICES: usize = 10_000;

/// A preconditioner factor of the staircase's trust-region subproblems.
pub enum Preconditioner {
    /// Of a real matrix (Cartan-Sync's `M + delta I`, per-vertex 3x3 blocks).
    Real(SpdFactor),
    /// Of a complex Hermitian matrix whose real form is the preconditioner (the rotational
    /// connection Laplacians of SE-Sync and CPL-Sync,
    /// [`SyncData::connection_laplacian_preconditioner`]).
    Complex(SpdFactor<c64>),
}

impl Preconditioner {
    /// Solves with the (real form of the) matrix for `ncols` right-hand sides stored row by row
    /// (`rhs[row * ncols + c]`; see [`SpdFactor::solve_rows_in_place`]).
    pub fn solve_rows_in_place(&self, rhs: &mut [f64], ncols: usize) {
        match self {
            Preconditioner::Real(f) => f.solve_rows_in_place(rhs, ncols),
            Preconditioner::Complex(f) => f.solve_real_form_rows_in_place(rhs, ncols),
        }
    }
}

/// The problem data and the cached Laplacian factorization.
pub struct SyncData {
    /// Number of poses.
    pub n: usize,
    /// The isotropic measurements.
    pub edges: Vec<IsoEdge>,
    /// The scalar pattern of the graph (one entry per vertex and per edge), on which the
    /// translation Laplacian and the complex connection Laplacians are factored.
    pattern1: EdgePattern<1>,
    /// Pinned translation Laplacian `L(W~tau) + w e_0 e_0^T`, factored.
    lap_factor: SpdFactor,
    /// Per-vertex 3x3 block pattern `(t_i, R_i)` of `M`-based matrices, built on first use.
    pattern3: OnceLock<Result<EdgePattern<3>, String>>,
    /// Per-vertex 2x2 block pattern of the rotational connection Laplacian in real form, built on
    /// first use.
    pattern2: OnceLock<Result<EdgePattern<2>, String>>,
    /// Weight `w` pinning vertex 0's translation.
    pub pin: f64,
}

impl SyncData {
    /// Builds the data from a graph with SE-Sync's isotropic weights.
    pub fn new(graph: &PoseGraph) -> Result<Self, GraphError> {
        graph.check_solvable("graph")?;
        let n = graph.num_vertices();
        let mut edges = Vec::with_capacity(graph.num_edges());
        for (k, e) in graph.edges.iter().enumerate() {
            let (kappa, tau) = isotropic_weights(&e.information).ok_or_else(|| {
                GraphError::LinearAlgebra(format!("edge {k}: singular translational information"))
            })?;
            edges.push(IsoEdge {
                i: e.i,
                j: e.j,
                kappa,
                tau,
                rot: rot(e.measurement.theta),
                t: e.measurement.translation(),
            });
        }
        let pin = edges.iter().map(|e| e.tau).sum::<f64>() / edges.len() as f64;
        // Translation Laplacian pinned at vertex 0.
        let pattern1 = EdgePattern::<1>::new(n, &edges, false)?;
        let mut v1 = pattern1.pattern.values();
        v1.add(0, &nalgebra::Matrix1::new(pin));
        for (e, &(slot, _)) in edges.iter().zip(&pattern1.slots) {
            v1.add(e.i, &nalgebra::Matrix1::new(e.tau));
            v1.add(e.j, &nalgebra::Matrix1::new(e.tau));
            v1.add(slot, &nalgebra::Matrix1::new(-e.tau));
        }
        let lap_factor = pattern1
            .pattern
            .factor(&v1)
            .map_err(GraphError::LinearAlgebra)?;
        Ok(SyncData {
            n,
            edges,
            pattern1,
            lap_factor,
            pattern3: OnceLock::new(),
            pattern2: OnceLock::new(),
            pin,
        })
    }

    /// The 3x3-block pattern over `(t_i, R_i)` (built, with its symbolic factorization, on first use).
    pub fn pattern3(&self) -> Result<&EdgePattern<3>, GraphError> {
        self.pattern3
            .get_or_init(|| EdgePattern::new(self.n, &self.edges, false).map_err(|e| e.to_string()))
            .as_ref()
            .map_err(|e| GraphError::LinearAlgebra(e.clone()))
    }

    /// The 2x2-block pattern over the rotations (built on first use), simplicial: the real-form
    /// preconditioners factored on it (below [`COMPLEX_PRECONDITIONER_MIN_VERTICES`], so below
    /// `ND_MIN_BLOCKS`) are solved at every tCG step, which a simplicial factor does faster
    /// ([`SpdFactor::solve_rows_in_place`]; SE-Sync on city10000_1 1.19 -> 1.04 s, medians of 6
    /// interleaved runs).
    pub fn pattern2(&self) -> Result<&EdgePattern<2>, GraphError> {
        self.pattern2
            .get_or_init(|| EdgePattern::new(self.n, &self.edges, true).map_err(|e| e.to_string()))
            .as_ref()
            .map_err(|e| GraphError::LinearAlgebra(e.clone()))
    }

    /// The factor of the rotational connection Laplacian with 2x2 blocks `w kappa I` (diagonal,
    /// per edge at both ends) and `-w kappa R~` at `(i, j)` (`-w kappa R~^T` with `conj`), plus
    /// `delta I` with SE-Sync's `delta = lambda_max / 1e6` ([`SyncData::lambda_max_bound`]): the
    /// preconditioner of SE-Sync (`w = 1`) and CPL-Sync (`w = 2`, `conj`).
    ///
    /// With `complex`, it is factored as the complex Hermitian matrix whose real form it is
    /// (`R~ = e^(i theta)`, each entry `a + ib` the block `[[a, -b], [b, a]]`), on the graph's
    /// scalar pattern: the real form's Cholesky factor is the realified complex one, so the same
    /// preconditioner with half the factorization's flops and a factor of 24 instead of 64 bytes
    /// per block (SE-Sync on city10000_1: 5.26e9 -> 4.57e9 instructions). Otherwise on the real
    /// 2x2-block pattern ([`SyncData::pattern2`]).
    pub fn connection_laplacian_preconditioner(
        &self,
        w: f64,
        conj: bool,
        complex: bool,
    ) -> Result<Preconditioner, GraphError> {
        let delta = self.lambda_max_bound(true) / 1e6;
        if complex {
            let p = &self.pattern1;
            let mut vals = vec![c64::new(0.0, 0.0); p.pattern.num_slots()];
            for i in 0..self.n {
                vals[p.pattern.diagonal(i)].re += delta;
            }
            for (e, &(slot, transposed)) in self.edges.iter().zip(&p.slots) {
                let k = w * e.kappa;
                vals[p.pattern.diagonal(e.i)].re += k;
                vals[p.pattern.diagonal(e.j)].re += k;
                // Entry (i, j) is -k c (c = e^(i theta) or its conjugate); the slot holds entry
                // (j, i), the conjugate, when transposed.
                let c = c64::new(e.rot[(0, 0)], e.rot[(1, 0)]);
                let c = if conj { c.conj() } else { c };
                vals[slot] -= k * if transposed { c.conj() } else { c };
            }
            let f = p.pattern.factor_hermitian(&vals);
            return Ok(Preconditioner::Complex(
                f.map_err(GraphError::LinearAlgebra)?,
            ));
        }
        let p2 = self.pattern2()?;
        let mut v = p2.pattern.values();
        for (e, &(slot, transposed)) in self.edges.iter().zip(&p2.slots) {
            let k = w * e.kappa;
            v.add(e.i, &(Matrix2::identity() * k));
            v.add(e.j, &(Matrix2::identity() * k));
            let b = -k * if conj { e.rot.transpose() } else { e.rot };
            v.add(slot, &if transposed { b.transpose() } else { b });
        }
        for i in 0..self.n {
            v.add(i, &(Matrix2::identity() * delta));
        }
        let f = p2.pattern.factor(&v).map_err(GraphError::LinearAlgebra)?;
        Ok(Preconditioner::Real(f))
    }

    /// Solves `(L(W~tau) + w e_0 e_0^T) s = b` in place.
    pub fn laplacian_solve(&self, b: &mut [f64]) {
        self.lap_factor.solve_in_place(b);
    }

    /// [`SyncData::laplacian_solve`] for `ncols` right-hand sides of length `n` stored row by row
    /// (`b[v * ncols + c]`, see [`SpdFactor::solve_rows_in_place`]).
    pub fn laplacian_solve_rows(&self, b: &mut [f64], ncols: usize) {
        self.lap_factor.solve_rows_in_place(b, ncols);
    }

    /// `out = Y Q` for `Y` an `r x 2n` matrix stored column-major (vertex `i` in columns `2i, 2i+1`).
    pub fn q_product(&self, y: &[f64], r: usize, out: &mut [f64]) {
        by_rank!(r, self.q_product_rank(y, r, out))
    }

    /// [`SyncData::q_product`] with the rank `R` fixed at compile time (`R = 0`: `r` as given).
    fn q_product_rank<const R: usize>(&self, y: &[f64], r: usize, out: &mut [f64]) {
        let r = if R > 0 { R } else { r };
        out.iter_mut().for_each(|o| *o = 0.0);
        // Vertex `v`'s two columns of an `r x 2n` matrix, `2r` values.
        let cols = |v: usize| 2 * v * r..2 * (v + 1) * r;
        // T = Y V~^T (r x n), with column `v` (its `r` values) at `t[v * r..]`: the layout the
        // row-wise Laplacian solve takes.
        let mut t = vec![0.0; r * self.n];
        for e in &self.edges {
            let (yi, yj) = (&y[cols(e.i)], &y[cols(e.j)]);
            let (rr, k, tau) = (&e.rot, e.kappa, e.tau);
            let yit = |c: usize| yi[c] * e.t[0] + yi[r + c] * e.t[1];
            for (c, tj) in t[e.j * r..(e.j + 1) * r].iter_mut().enumerate() {
                *tj += tau * yit(c);
            }
            for (c, ti) in t[e.i * r..(e.i + 1) * r].iter_mut().enumerate() {
                *ti -= tau * yit(c);
            }
            // Y L(G~rho): block i += k (Y_i - Y_j R~^T), block j += k (Y_j - Y_i R~).
            let (oi0, oi1) = out[cols(e.i)].split_at_mut(r);
            for c in 0..r {
                let (a0, a1, b0, b1) = (yi[c], yi[r + c], yj[c], yj[r + c]);
                oi0[c] += k * (a0 - (b0 * rr[(0, 0)] + b1 * rr[(0, 1)])) + tau * yit(c) * e.t[0];
                oi1[c] += k * (a1 - (b0 * rr[(1, 0)] + b1 * rr[(1, 1)])) + tau * yit(c) * e.t[1];
            }
            let (oj0, oj1) = out[cols(e.j)].split_at_mut(r);
            for c in 0..r {
                let (a0, a1, b0, b1) = (yi[c], yi[r + c], yj[c], yj[r + c]);
                oj0[c] += k * (b0 - (a0 * rr[(0, 0)] + a1 * rr[(1, 0)]));
                oj1[c] += k * (b1 - (a0 * rr[(0, 1)] + a1 * rr[(1, 1)]));
            }
        }
        self.laplacian_solve_rows(&mut t, r);
        // - S V~ with S = T L^+: block i -= tau (S_j - S_i) t~^T.
        for e in &self.edges {
            let (ti, tj) = (&t[e.i * r..(e.i + 1) * r], &t[e.j * r..(e.j + 1) * r]);
            let (oi0, oi1) = out[cols(e.i)].split_at_mut(r);
            for c in 0..r {
                let d = tj[c] - ti[c];
                oi0[c] -= e.tau * d * e.t[0];
                oi1[c] -= e.tau * d * e.t[1];
            }
        }
    }

    /// `out = X M` for `X = [t_i | Y_i]_i`, an `r x 3n` matrix stored column-major (vertex `i` in
    /// columns `3i` (translation), `3i+1, 3i+2` (rotation)); returns `tr(X M X^T)`.
    pub fn m_product(&self, x: &[f64], r: usize, out: &mut [f64]) -> f64 {
        out.iter_mut().for_each(|o| *o = 0.0);
        let mut cost = 0.0;
        let at = |v: usize, k: usize, c: usize| (3 * v + k) * r + c;
        for e in &self.edges {
            let (rr, kap, tau) = (&e.rot, e.kappa, e.tau);
            for c in 0..r {
                let (ti, tj) = (x[at(e.i, 0, c)], x[at(e.j, 0, c)]);
                let (a0, a1) = (x[at(e.i, 1, c)], x[at(e.i, 2, c)]);
                let (b0, b1) = (x[at(e.j, 1, c)], x[at(e.j, 2, c)]);
                // Residual rows: res_R = y_j - y_i R~, res_t = t_j - t_i - y_i t~.
                let r0 = b0 - (a0 * rr[(0, 0)] + a1 * rr[(1, 0)]);
                let r1 = b1 - (a0 * rr[(0, 1)] + a1 * rr[(1, 1)]);
                let rt = tj - ti - (a0 * e.t[0] + a1 * e.t[1]);
                cost += kap * (r0 * r0 + r1 * r1) + tau * rt * rt;
                out[at(e.j, 1, c)] += kap * r0;
                out[at(e.j, 2, c)] += kap * r1;
                out[at(e.i, 1, c)] -= kap * (r0 * rr[(0, 0)] + r1 * rr[(0, 1)]) + tau * rt * e.t[0];
                out[at(e.i, 2, c)] -= kap * (r0 * rr[(1, 0)] + r1 * rr[(1, 1)]) + tau * rt * e.t[1];
                out[at(e.j, 0, c)] += tau * rt;
                out[at(e.i, 0, c)] -= tau * rt;
            }
        }
        cost
    }

    /// The per-edge 6x6 quadratic form of `M` in the variables `(t_i, y_i, t_j, y_j)`, split into the
    /// 3x3 blocks `(ii, ij, jj)`.
    pub fn m_blocks(
        e: &IsoEdge,
    ) -> (
        nalgebra::Matrix3<f64>,
        nalgebra::Matrix3<f64>,
        nalgebra::Matrix3<f64>,
    ) {
        use nalgebra::{SMatrix, Vector6};
        // J_R = [0, -R~^T, 0, I2] (2x6), J_t = [-1, -t~^T, 1, 0, 0] (1x6).
        let mut jr = SMatrix::<f64, 2, 6>::zeros();
        let rt = e.rot.transpose();
        for a in 0..2 {
            for b in 0..2 {
                jr[(a, 1 + b)] = -rt[(a, b)];
            }
            jr[(a, 4 + a)] = 1.0;
        }
        let jt = Vector6::new(-1.0, -e.t[0], -e.t[1], 1.0, 0.0, 0.0);
        let m = e.kappa * jr.transpose() * jr + e.tau * jt * jt.transpose();
        (
            m.fixed_view::<3, 3>(0, 0).into_owned(),
            m.fixed_view::<3, 3>(0, 3).into_owned(),
            m.fixed_view::<3, 3>(3, 3).into_owned(),
        )
    }

    /// Optimal translations for fixed rotations (SE-Sync's `recover_translations`), vertex 0 at the
    /// origin: solves `L(W~tau) t_c = [V~ R^T]_c` for both coordinates.
    pub fn recover_translations(&self, rotations: &[Matrix2<f64>]) -> Vec<Vector2<f64>> {
        let n = self.n;
        let mut rhs = vec![vec![0.0; n]; 2];
        for e in &self.edges {
            let d = rotations[e.i] * e.t;
            for c in 0..2 {
                rhs[c][e.j] += e.tau * d[c];
                rhs[c][e.i] -= e.tau * d[c];
            }
        }
        for r in rhs.iter_mut() {
            self.laplacian_solve(r);
        }
        (0..n)
            .map(|v| Vector2::new(rhs[0][v] - rhs[0][0], rhs[1][v] - rhs[1][0]))
            .collect()
    }

    /// SE-Sync's objective of poses (rotations, translations).
    pub fn pose_cost(&self, rotations: &[Matrix2<f64>], translations: &[Vector2<f64>]) -> f64 {
        self.edges
            .iter()
            .map(|e| {
                let (ri, rj) = (rotations[e.i], rotations[e.j]);
                let dr = rj - ri * e.rot;
                let dt = translations[e.j] - translations[e.i] - ri * e.t;
                e.kappa * dr.norm_squared() + e.tau * dt.norm_squared()
            })
            .sum()
    }

    /// A Gershgorin-type upper bound on the largest eigenvalue of `L(G~rho)` (`rot_only`) or `M`.
    pub fn lambda_max_bound(&self, rot_only: bool) -> f64 {
        let mut row = vec![0.0; self.n];
        for e in &self.edges {
            let w = if rot_only {
                2.0 * e.kappa
            } else {
                2.0 * e.kappa + e.tau * (1.0 + e.t.norm()).powi(2)
            };
            row[e.i] += w;
            row[e.j] += w;
        }
        2.0 * row.iter().cloned().fold(0.0, f64::max)
    }
}
