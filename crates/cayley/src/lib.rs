//! Cayley-map certifiable relaxations in the plane (Barfoot, Holmes, Duembgen,
//! `../shared/papers/001_ddbfe2ab6daffe47.txt`): rotation averaging (Sec. 3.1, this module), pose
//! averaging with its redundant constraints (Sec. 3.2, [`pose`]), and pose graphs / discrete-time
//! trajectories with unary and relative measurements (Sec. 4, [`graph`]). Each QCQP goes to
//! [`shor_with`], which solves Shor's relaxation on clarabel in the dual form so that clarabel's
//! chordal decomposition splits the PSD cone; [`rank_one_factor`] extracts the solution and the log
//! singular-value ratio; each problem has a local solver for the same objective.
//!
//! # Planar Cayley map (eq. 14)
//! For SO(2), `phi^ = phi J` with `J = [[0, -1], [1, 0]]` and
//! `cay(phi^) = (I - phi/2 J)^-1 (I + phi/2 J) = R(theta)` with `phi = 2 tan(theta / 2)`.
//!
//! # Rotation averaging (eqs. 24-26, d = 2)
//! `min sum_m W_m phi_m^2` over `C = [c1 c2]` and the residual variables `phi_m`, subject to
//! `c_i^T c_j = delta_ij` and `(I - phi_m/2 J) c_i = (I + phi_m/2 J) c~_(m,i)` (so `C = cay(phi_m) C~_m`,
//! i.e. `phi_m = cay^-1(C C~_m^T)`). With `x = [1, c1, c2, phi_1..phi_M]` every term is quadratic in `x`,
//! a QCQP; Shor's relaxation replaces `x x^T` by `X >= 0` with `X_00 = 1` (eqs. 18-20). As in the paper,
//! `det(C) = 1` is dropped and checked on the extracted solution. The solution is rank 1 (tight) when
//! the log singular-value ratio `log10(s1 / s2)` of `X` is at least 5.

pub mod graph;
pub mod pose;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, SupportedConeT};
use nalgebra::DMatrix;
use pudq::wrap_angle;
use thiserror::Error;
// Links the system BLAS/LAPACK that clarabel's SDP support calls.
use system_lapack as _;

/// Errors.
#[derive(Debug, Error)]
pub enum CayleyError {
    /// Bad input.
    #[error("{0}")]
    Invalid(String),
    /// The SDP solver failed.
    #[error("SDP solver: {0}")]
    Sdp(String),
}

/// `cay^-1` on SO(2): `phi = 2 tan(theta / 2)`, `theta` wrapped to `(-pi, pi]` (infinite at pi).
pub fn cay_inv(theta: f64) -> f64 {
    2.0 * (0.5 * wrap_angle(theta)).tan()
}

/// `cay` on SO(2): the angle `2 atan(phi / 2)` of `cay(phi^)`.
pub fn cay(phi: f64) -> f64 {
    2.0 * (0.5 * phi).atan()
}

/// A planar rotation-averaging problem: measured angles and scalar weights `W_m > 0`.
#[derive(Clone, Debug, PartialEq)]
pub struct RotationAveraging {
    /// Measured rotations `C~_m`, as angles.
    pub angles: Vec<f64>,
    /// Weights `W_m` (inverse variances of the Cayley residuals).
    pub weights: Vec<f64>,
}

/// A solution.
#[derive(Clone, Debug, PartialEq)]
pub struct Solution {
    /// Estimated rotation angle.
    pub theta: f64,
    /// Cost `sum W_m cay^-1(C C~_m^T)^2` at `theta`.
    pub cost: f64,
}

/// The SDP solution.
#[derive(Clone, Debug, PartialEq)]
pub struct SdpSolution {
    /// The estimate extracted from the top eigenvector of `X`. clarabel resolves the angle only to
    /// about `sqrt(gap / curvature)` (~1e-6 rad at sigma = 0.1), so see also [`Self::polished`].
    pub solution: Solution,
    /// [`Self::solution`] refined by the local solver started at it: when the relaxation is tight this
    /// is the certified global minimum to solver precision.
    pub polished: Solution,
    /// `tr(Q X)`, the relaxation's optimal value (a lower bound on the QCQP's).
    pub sdp_cost: f64,
    /// `log10(s1 / s2)` of `X`.
    pub log_svr: f64,
    /// `det(C)` of the extracted `C` (1 for a rotation, -1 for a reflection).
    pub det: f64,
    /// clarabel's status.
    pub status: String,
}

impl RotationAveraging {
    fn validate(&self) -> Result<(), CayleyError> {
        if self.angles.is_empty() || self.angles.len() != self.weights.len() {
            return Err(CayleyError::Invalid(
                "need as many weights as angles, at least one".into(),
            ));
        }
        if self
            .angles
            .iter()
            .chain(&self.weights)
            .any(|v| !v.is_finite())
            || self.weights.iter().any(|w| *w <= 0.0)
        {
            return Err(CayleyError::Invalid(
                "angles must be finite and weights finite and > 0".into(),
            ));
        }
        Ok(())
    }

    /// The cost (eq. 25) at `theta`; infinite when a residual rotation is exactly pi.
    pub fn cost(&self, theta: f64) -> f64 {
        self.angles
            .iter()
            .zip(&self.weights)
            .map(|(a, w)| w * cay_inv(theta - a).powi(2))
            .sum()
    }

    /// Local solver: Newton's method on the angle with backtracking (gradient steps where the
    /// curvature is not positive), from `theta0`. Converges to a local minimum of eq. 25.
    pub fn local_solve(&self, theta0: f64) -> Result<Solution, CayleyError> {
        self.validate()?;
        let mut th = wrap_angle(theta0);
        let mut f = self.cost(th);
        for _ in 0..200 {
            // phi' = 1 + phi^2 / 4, phi'' = phi/2 phi'.
            let (mut g, mut h) = (0.0, 0.0);
            for (a, w) in self.angles.iter().zip(&self.weights) {
                let p = cay_inv(th - a);
                let dp = 1.0 + 0.25 * p * p;
                g += 2.0 * w * p * dp;
                h += 2.0 * w * (dp * dp + p * 0.5 * p * dp);
            }
            if !g.is_finite() || g.abs() < 1e-12 * (1.0 + f) {
                break;
            }
            let mut step = if h > 0.0 { -g / h } else { -g.signum() * 0.1 };
            step = step.clamp(-0.5, 0.5);
            let mut accepted = false;
            for _ in 0..60 {
                let cand = wrap_angle(th + step);
                let fc = self.cost(cand);
                if fc.is_finite() && fc < f {
                    th = cand;
                    f = fc;
                    accepted = true;
                    break;
                }
                step *= 0.5;
            }
            if !accepted {
                break;
            }
        }
        Ok(Solution { theta: th, cost: f })
    }

    /// The global minimum by exhaustive search over the circle (a dense grid, refined by Newton from
    /// the best points): an independent reference for the SDP on small instances.
    pub fn brute_force(&self, grid: usize) -> Result<Solution, CayleyError> {
        self.validate()?;
        let mut pts: Vec<(f64, f64)> = (0..grid)
            .map(|k| {
                let th = -std::f64::consts::PI
                    + 2.0 * std::f64::consts::PI * (k as f64 + 0.5) / grid as f64;
                (self.cost(th), th)
            })
            .collect();
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut best = Solution {
            theta: pts[0].1,
            cost: pts[0].0,
        };
        for &(_, th) in pts.iter().take(5) {
            let s = self.local_solve(th)?;
            if s.cost < best.cost {
                best = s;
            }
        }
        Ok(best)
    }

    /// Shor's relaxation of the QCQP (eq. 26) solved with clarabel.
    pub fn sdp_solve(&self) -> Result<SdpSolution, CayleyError> {
        self.validate()?;
        let m = self.angles.len();
        let n = 5 + m; // [1, c1x, c1y, c2x, c2y, phi_1..phi_M]
        // Equality constraints sum_k a_k X_(r_k c_k) = b, X entries counted once (symmetric).
        // (terms (row, col, coefficient), right-hand side); orthonormality of C first.
        let mut rows: Vec<Row> = vec![
            (vec![(0, 0, 1.0)], 1.0),
            (vec![(1, 1, 1.0), (2, 2, 1.0)], 1.0),
            (vec![(3, 3, 1.0), (4, 4, 1.0)], 1.0),
            (vec![(1, 3, 1.0), (2, 4, 1.0)], 0.0),
        ];
        for (k, &a) in self.angles.iter().enumerate() {
            let p = 5 + k;
            let (s, c) = a.sin_cos();
            // Columns of C~_m = R(a): c~1 = (c, s), c~2 = (-s, c); J v = (-v_y, v_x).
            for (col, ct) in [(1usize, [c, s]), (3usize, [-s, c])] {
                let jct = [-ct[1], ct[0]];
                // Row x: c_x - phi/2 (J c)_x - c~_x - phi/2 (J c~)_x = 0, (J c)_x = -c_y.
                rows.push((
                    vec![
                        (0, col, 1.0),
                        (p, col + 1, 0.5),
                        (0, 0, -ct[0]),
                        (0, p, -0.5 * jct[0]),
                    ],
                    0.0,
                ));
                // Row y: c_y - phi/2 (J c)_y - c~_y - phi/2 (J c~)_y = 0, (J c)_y = c_x.
                rows.push((
                    vec![
                        (0, col + 1, 1.0),
                        (p, col, -0.5),
                        (0, 0, -ct[1]),
                        (0, p, -0.5 * jct[1]),
                    ],
                    0.0,
                ));
            }
        }
        let mut cost = Vec::new();
        for (k, w) in self.weights.iter().enumerate() {
            cost.push((5 + k, 5 + k, *w));
        }
        let (x, status) = shor(n, &rows, &cost)?;
        let (u, log_svr) = rank_one_factor(&x);
        let (c1x, c1y, c2x, c2y) = (u[1], u[2], u[3], u[4]);
        let theta = c1y.atan2(c1x);
        let polished = self.local_solve(theta)?;
        Ok(SdpSolution {
            solution: Solution {
                theta,
                cost: self.cost(theta),
            },
            polished,
            sdp_cost: (0..m).map(|k| self.weights[k] * x[(5 + k, 5 + k)]).sum(),
            log_svr,
            det: c1x * c2y - c1y * c2x,
            status,
        })
    }
}

/// The rank-one factor of a lifted solution `X`: its top eigenvector scaled so that the homogenizing
/// entry `x_0` is 1, and the log singular-value ratio `log10(s1 / s2)` (rank 1 when at least 5).
pub fn rank_one_factor(x: &DMatrix<f64>) -> (Vec<f64>, f64) {
    let n = x.nrows();
    let eig = x.clone().symmetric_eigen();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &c| eig.eigenvalues[c].total_cmp(&eig.eigenvalues[a]));
    let l1 = eig.eigenvalues[order[0]];
    let l2 = if n > 1 {
        eig.eigenvalues[order[1]].abs().max(f64::MIN_POSITIVE)
    } else {
        f64::MIN_POSITIVE
    };
    let u = eig.eigenvectors.column(order[0]);
    let s = if u[0] != 0.0 { 1.0 / u[0] } else { 1.0 };
    (u.iter().map(|v| v * s).collect(), (l1 / l2).log10())
}

/// An equality constraint `sum_k a_k X_(r_k, c_k) = b` on the symmetric lifted matrix (each
/// off-diagonal entry named once, for either order).
pub type Row = (Vec<(usize, usize, f64)>, f64);

/// Options of [`shor_with`].
#[derive(Clone, Debug, PartialEq)]
pub struct SdpOptions {
    /// Solve the dual form and let clarabel split its PSD cone along a chordal extension of the
    /// data's sparsity pattern. Default `true`; `false` solves the textbook primal form with one
    /// dense cone of side `n` (for timing comparisons).
    pub chordal: bool,
    /// clarabel's iteration-loop time limit in seconds (its setup is not covered). Default `None`.
    pub time_limit: Option<f64>,
}

impl Default for SdpOptions {
    fn default() -> Self {
        SdpOptions {
            chordal: true,
            time_limit: None,
        }
    }
}

/// What [`shor_with`] returns.
#[derive(Clone, Debug)]
pub struct ShorSolution {
    /// The lifted solution `X` (clarabel's PSD completion outside the sparsity pattern).
    pub x: DMatrix<f64>,
    /// clarabel's status.
    pub status: String,
    /// clarabel's interior-point iterations.
    pub iterations: u32,
    /// Wall time of setup and solve, in seconds.
    pub time_s: f64,
}

/// Index of `X_(r, c)` in clarabel's scaled upper-triangle vectorization (column by column).
fn svec_index(r: usize, c: usize) -> usize {
    let (r, c) = (r.min(c), r.max(c));
    c * (c + 1) / 2 + r
}

/// Coefficient of `X_rc` on its scaled svec entry (off-diagonals are stored times sqrt 2, and a
/// linear form naming `X_rc` once stands for `X_rc = X_cr`).
fn svec_coef(r: usize, c: usize) -> f64 {
    if r == c {
        1.0
    } else {
        std::f64::consts::FRAC_1_SQRT_2
    }
}

/// Shor's relaxation with the default [`SdpOptions`]; returns `X` and clarabel's status.
pub fn shor(
    n: usize,
    rows: &[Row],
    cost: &[(usize, usize, f64)],
) -> Result<(DMatrix<f64>, String), CayleyError> {
    let s = shor_with(n, rows, cost, &SdpOptions::default())?;
    Ok((s.x, s.status))
}

/// Shor's relaxation (eqs. 20-21): `min <Q, X>` over `X >= 0` (side `n`) subject to
/// `<A_i, X> = b_i` (`rows`), with `Q` given by `cost` terms. It is solved in the dual form
/// `max b^T y s.t. Q - sum_i y_i A_i >= 0`: clarabel's `s = b - A x` with `b = svec(Q)` and the
/// columns of `A` the `svec(A_i)`, so the cone's data is exactly the (sparse) aggregate pattern
/// of the problem and clarabel's chordal decomposition can split it into small cones. The primal `X`
/// is the cone's dual variable, completed by clarabel. `Q` is scaled to unit mean diagonal for the
/// interior point (the optimal `X` is unchanged).
pub fn shor_with(
    n: usize,
    rows: &[Row],
    cost: &[(usize, usize, f64)],
    options: &SdpOptions,
) -> Result<ShorSolution, CayleyError> {
    let start = std::time::Instant::now();
    let nv = n * (n + 1) / 2;
    let in_range = |&(a, c, v): &(usize, usize, f64)| a < n && c < n && v.is_finite();
    if !rows
        .iter()
        .all(|(t, b)| t.iter().all(in_range) && b.is_finite())
        || !cost.iter().all(in_range)
    {
        return Err(CayleyError::Invalid(format!(
            "SDP data must be finite and index a lifted matrix of side {n}"
        )));
    }
    // Constraint coefficients on svec(X): (constraint, svec index, value).
    let mut coefs: Vec<(usize, usize, f64)> = Vec::new();
    for (row, (terms, _)) in rows.iter().enumerate() {
        // Merge terms on the same entry (e.g. several constants on X_00).
        let mut merged: std::collections::BTreeMap<usize, f64> = Default::default();
        for &(a, c, v) in terms {
            *merged.entry(svec_index(a, c)).or_insert(0.0) += v * svec_coef(a, c);
        }
        coefs.extend(
            merged
                .into_iter()
                .filter(|e| e.1 != 0.0)
                .map(|(k, v)| (row, k, v)),
        );
    }
    let mut q = vec![0.0; nv];
    for &(r, c, w) in cost {
        q[svec_index(r, c)] += w * svec_coef(r, c);
    }
    let diag: Vec<f64> = (0..n)
        .map(|k| q[svec_index(k, k)])
        .filter(|v| *v > 0.0)
        .collect();
    let scale = if diag.is_empty() {
        1.0
    } else {
        diag.iter().sum::<f64>() / diag.len() as f64
    };
    q.iter_mut().for_each(|v| *v /= scale);
    let ne = rows.len();
    let (mut ii, mut jj, mut vv) = (Vec::new(), Vec::new(), Vec::new());
    // Primal form (one dense cone): variables svec(X), `A_i . svec(X) = b_i` and `svec(X) = s`
    // in the cone. Dual form (decomposable): variables y, `s = svec(Q) - sum y_i svec(A_i)`.
    let (a_mat, b, c, cones) = if options.chordal {
        for &(row, k, v) in &coefs {
            ii.push(k);
            jj.push(row);
            vv.push(v);
        }
        let c: Vec<f64> = rows.iter().map(|(_, rhs)| -rhs).collect();
        (
            CscMatrix::new_from_triplets(nv, ne, ii, jj, vv),
            q,
            c,
            vec![SupportedConeT::PSDTriangleConeT(n)],
        )
    } else {
        for &(row, k, v) in &coefs {
            ii.push(row);
            jj.push(k);
            vv.push(v);
        }
        for k in 0..nv {
            ii.push(ne + k);
            jj.push(k);
            vv.push(-1.0);
        }
        let mut b: Vec<f64> = rows.iter().map(|(_, rhs)| *rhs).collect();
        b.resize(ne + nv, 0.0);
        (
            CscMatrix::new_from_triplets(ne + nv, nv, ii, jj, vv),
            b,
            q,
            vec![
                SupportedConeT::ZeroConeT(ne),
                SupportedConeT::PSDTriangleConeT(n),
            ],
        )
    };
    let p_mat = CscMatrix::<f64>::zeros((c.len(), c.len()));
    let mut builder = DefaultSettingsBuilder::default();
    builder
        .verbose(false)
        .chordal_decomposition_enable(options.chordal)
        .chordal_decomposition_merge_method("parent_child".to_string())
        .max_iter(500)
        .tol_gap_abs(1e-10)
        .tol_gap_rel(1e-10)
        .tol_feas(1e-10);
    if let Some(t) = options.time_limit {
        builder.time_limit(t);
    }
    let settings = builder
        .build()
        .map_err(|e| CayleyError::Sdp(format!("{e:?}")))?;
    let mut solver = DefaultSolver::new(&p_mat, &c, &a_mat, &b, &cones, settings)
        .map_err(|e| CayleyError::Sdp(format!("{e:?}")))?;
    solver.solve();
    // The dual form's X is the cone's dual variable; the primal form's is the variable itself.
    let z = if options.chordal {
        &solver.solution.z
    } else {
        &solver.solution.x
    };
    if z.len() != nv || z.iter().any(|v| !v.is_finite()) {
        return Err(CayleyError::Sdp(format!(
            "clarabel returned no usable solution ({:?})",
            solver.solution.status
        )));
    }
    let x = DMatrix::from_fn(n, n, |r, c| z[svec_index(r, c)] * svec_coef(r, c));
    Ok(ShorSolution {
        x,
        status: format!("{:?}", solver.solution.status),
        iterations: solver.solution.iterations,
        time_s: start.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests;
