//! The exact SDP relaxation of SE-Sync on clarabel, the reference for the staircase on small graphs.
//!
//! SE-Sync's SDP `min tr(Q Z) s.t. Z >= 0, Z_ii = I_2` has a dense `Q` (it contains `L(W~tau)^+`),
//! which clarabel's dense PSD cone cannot take beyond a few dozen poses (its cost grows as
//! `(m(m+1)/2)^2`). The same relaxation with the translations kept, over `X = [t_i, R_i]_i`,
//! `min tr(M Z) s.t. Z >= 0 (3n x 3n), Z_{R_i R_i} = I_2`, has the sparse data matrix `M` and the same
//! optimal value (its translation block is eliminated exactly by a Schur complement), so clarabel's
//! chordal decomposition applies. It is solved in the dual form
//! `max sum_i tr(Lambda_i) s.t. M - blockdiag(0, Lambda_i) >= 0`, 3 variables per vertex
//! (`Lambda_i = [[a, b], [b, c]]`): clarabel's `s = b - A x` with `b = svec(M)` (sparse) and
//! `A x = svec(blockdiag(0, Lambda(x)))`. `PSDTriangleConeT` uses the upper triangle column by column
//! (index `c(c+1)/2 + r`) with off-diagonal entries scaled by `sqrt(2)`. The primal `Z` is the cone's
//! dual variable (completed by clarabel); its rotation block gives the estimate.

use crate::data::SyncData;
use crate::problem::{Formulation, StiefelProblem};
use crate::{SyncError, round_solution, to_poses};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::DMatrix;
use posegraph::PoseGraph;
use pudq::Pose2;

/// Index of `(r, c)`, `r <= c`, in clarabel's scaled upper-triangle vectorization.
pub fn svec_index(r: usize, c: usize) -> usize {
    debug_assert!(r <= c);
    c * (c + 1) / 2 + r
}

/// Scaled vectorization of a symmetric matrix (upper triangle by columns, off-diagonals times sqrt 2).
pub fn svec(m: &DMatrix<f64>) -> Vec<f64> {
    let n = m.nrows();
    let mut v = vec![0.0; n * (n + 1) / 2];
    for c in 0..n {
        for r in 0..=c {
            let s = if r == c {
                1.0
            } else {
                std::f64::consts::SQRT_2
            };
            v[svec_index(r, c)] = s * m[(r, c)];
        }
    }
    v
}

/// Inverse of [`svec`].
pub fn smat(v: &[f64], n: usize) -> DMatrix<f64> {
    let mut m = DMatrix::zeros(n, n);
    for c in 0..n {
        for r in 0..=c {
            let s = if r == c {
                1.0
            } else {
                std::f64::consts::FRAC_1_SQRT_2
            };
            m[(r, c)] = s * v[svec_index(r, c)];
            m[(c, r)] = m[(r, c)];
        }
    }
    m
}

/// The dense data matrix `Q` (`2n x 2n`), row by row from the edge-sum product.
pub fn dense_q(data: &SyncData) -> DMatrix<f64> {
    let m = 2 * data.n;
    let mut q = DMatrix::zeros(m, m);
    let mut e = vec![0.0; m];
    let mut row = vec![0.0; m];
    for k in 0..m {
        e.iter_mut().for_each(|x| *x = 0.0);
        e[k] = 1.0;
        data.q_product(&e, 1, &mut row);
        for c in 0..m {
            q[(k, c)] = row[c];
        }
    }
    // Symmetrize away rounding.
    (&q + q.transpose()) * 0.5
}

/// Result of the exact SDP.
#[derive(Clone, Debug)]
pub struct SdpResult {
    /// clarabel's status.
    pub status: String,
    /// `true` for `Solved` (`AlmostSolved` is reported as such, not as solved).
    pub solved: bool,
    /// The SDP optimal value: when `Z*` is numerically rank 2 (`lambda_3 <= 1e-4 lambda_2`), the cost of
    /// its rank-2 projection (the rounded estimate, a feasible point of the SDP whose cost is within
    /// clarabel's accuracy of `tr(Q Z*)`, and far less sensitive to it); otherwise [`Self::raw_value`].
    pub value: f64,
    /// `tr(Q Z*_RR)` at the rotation block of clarabel's primal solution.
    pub raw_value: f64,
    /// `true` when `Z*` is numerically rank 2 (the relaxation is tight on this instance).
    pub rank_two: bool,
    /// clarabel's objective `sum tr(Lambda_i)`, the dual value.
    pub dual_value: f64,
    /// Eigenvalues of the rotation block of `Z*`, descending.
    pub z_eigenvalues: Vec<f64>,
    /// The rounded estimate.
    pub poses: Vec<Pose2>,
    /// SE-Sync cost of the rounded estimate.
    pub rounded_cost: f64,
    /// clarabel iterations.
    pub iterations: u32,
    /// Wall time including setup, seconds.
    pub time_s: f64,
}

/// Solves the SDP relaxation of `graph` exactly with clarabel (chordal decomposition,
/// `parent_child` merging: the default `clique_graph` merge was measured to hang in setup).
pub fn solve_sdp(graph: &PoseGraph) -> Result<SdpResult, SyncError> {
    let start = std::time::Instant::now();
    let data = SyncData::new(graph)?;
    let n = data.n;
    // Variables (t_i, R_i) interleaved; vertex 0's translation is removed (fixed at 0), which fixes
    // the translation gauge: with it, M's constant-translation null vector would leave the dual
    // without a strictly feasible point and clarabel stalls. Index k >= 1 of [t, R] maps to k - 1.
    let m = 3 * n - 1;
    let map = |k: usize| k - 1;
    // svec(M) from the per-edge blocks (upper triangle), summed.
    let mut bmap = std::collections::BTreeMap::<usize, f64>::new();
    let mut add = |r: usize, c: usize, v: f64| {
        if r == 0 || c == 0 {
            return;
        }
        let (r, c) = (map(r.min(c)), map(r.max(c)));
        let s = if r == c {
            1.0
        } else {
            std::f64::consts::SQRT_2
        };
        *bmap.entry(svec_index(r, c)).or_insert(0.0) += s * v;
    };
    for e in &data.edges {
        let (ii, ij, jj) = SyncData::m_blocks(e);
        for a in 0..3 {
            for b in 0..3 {
                if a <= b {
                    add(3 * e.i + a, 3 * e.i + b, ii[(a, b)]);
                    add(3 * e.j + a, 3 * e.j + b, jj[(a, b)]);
                }
                // Each unordered off-diagonal pair once: (i, a) with (j, b).
                add(3 * e.i + a, 3 * e.j + b, ij[(a, b)]);
            }
        }
    }
    // Scale M to unit mean diagonal: the information reaches 1e5-1e9 and clarabel's interior point
    // stalls on the raw scale (NumericalError on M3500 subgraphs); the optimal Z is unchanged.
    let diag_mean = (0..m)
        .map(|k| bmap.get(&svec_index(k, k)).copied().unwrap_or(0.0))
        .sum::<f64>()
        / m as f64;
    let scale = if diag_mean > 0.0 { diag_mean } else { 1.0 };
    let mut b = vec![0.0; m * (m + 1) / 2];
    for (k, v) in bmap {
        b[k] = v / scale;
    }
    let (mut ii, mut jj, mut vv) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..n {
        let (r0, r1) = (map(3 * i + 1), map(3 * i + 2));
        ii.extend([svec_index(r0, r0), svec_index(r0, r1), svec_index(r1, r1)]);
        jj.extend([3 * i, 3 * i + 1, 3 * i + 2]);
        vv.extend([1.0, std::f64::consts::SQRT_2, 1.0]);
    }
    let a = CscMatrix::new_from_triplets(b.len(), 3 * n, ii, jj, vv);
    let p = CscMatrix::<f64>::zeros((3 * n, 3 * n));
    let qv: Vec<f64> = (0..3 * n)
        .map(|k| if k % 3 == 1 { 0.0 } else { -1.0 })
        .collect();
    let cones = [SupportedConeT::PSDTriangleConeT(m)];
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .chordal_decomposition_enable(true)
        .chordal_decomposition_merge_method("parent_child".to_string())
        .max_iter(500)
        // The objective is a small number made of large entries (information up to 1e9, residuals
        // down to 1e-3): the default 1e-8 tolerances leave ~1e-3 relative error in tr(Q Z).
        .tol_gap_abs(1e-12)
        .tol_gap_rel(1e-12)
        .tol_feas(1e-12)
        .tol_ktratio(1e-10)
        .build()
        .map_err(|e| SyncError::Sdp(format!("{e:?}")))?;
    let mut solver = DefaultSolver::new(&p, &qv, &a, &b, &cones, settings)
        .map_err(|e| SyncError::Sdp(format!("{e:?}")))?;
    solver.solve();
    let sol = &solver.solution;
    let status = format!("{:?}", sol.status);
    let z = smat(&sol.z, m);
    // Rotation block of Z (2n x 2n).
    let zr = DMatrix::from_fn(2 * n, 2 * n, |a, b| {
        z[(map(3 * (a / 2) + 1 + a % 2), map(3 * (b / 2) + 1 + b % 2))]
    });
    // The SDP value at the rotation block: tr(Q Z_RR) minimizes tr(M Z) over the translation blocks of
    // Z, which clarabel resolves less accurately (tr(M Z) and sum tr(Lambda) were ~1e-3 too high on
    // M3500 subgraphs while Z_RR rounded to the staircase optimum).
    let value = (dense_q(&data) * &zr).trace();
    let eig = zr.symmetric_eigen();
    let mut idx: Vec<usize> = (0..2 * n).collect();
    idx.sort_by(|&x, &y| eig.eigenvalues[y].total_cmp(&eig.eigenvalues[x]));
    let z_eigenvalues: Vec<f64> = idx.iter().map(|&k| eig.eigenvalues[k]).collect();
    // Rank-2 factor Y = sqrt(Lambda_2) U_2^T, rounded like a staircase iterate.
    let mut y = vec![0.0; 4 * n];
    for (row, &k) in idx.iter().take(2).enumerate() {
        let s = eig.eigenvalues[k].max(0.0).sqrt();
        for c in 0..2 * n {
            y[c * 2 + row] = s * eig.eigenvectors[(c, k)];
        }
    }
    let problem = StiefelProblem::new(&data, Formulation::Simplified, 2, None);
    let rotations = round_solution(&problem, &y);
    let translations = data.recover_translations(&rotations);
    let rounded_cost = data.pose_cost(&rotations, &translations);
    let rank_two = z_eigenvalues
        .get(2)
        .is_none_or(|l| *l <= 1e-4 * z_eigenvalues[1]);
    Ok(SdpResult {
        solved: sol.status == SolverStatus::Solved,
        status,
        value: if rank_two { rounded_cost } else { value },
        raw_value: value,
        rank_two,
        dual_value: -sol.obj_val * scale,
        z_eigenvalues,
        poses: to_poses(graph, &rotations, &translations),
        rounded_cost,
        iterations: sol.iterations,
        time_s: start.elapsed().as_secs_f64(),
    })
}
