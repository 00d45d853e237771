//! Planar pose averaging with the Cayley map (Sec. 3.2, eqs. 28-35, adapted to d = 2).
//!
//! For SE(2), `xi = (rho, phi)`, `xi^ = [[phi J, rho], [0, 0]]`, and the constraint
//! `(I - xi^/2) T = (I + xi^/2) T~_m` splits into the rotation part
//! `(I - phi J/2) c_i = (I + phi J/2) c~_i` and the translation part
//! `(I - phi J/2) r = (I + phi J/2) r~ + rho` (eq. 31). The variables are
//! `x = [1, c1, c2, r, (rho_m, phi_m)_m]`.
//!
//! Redundant constraints, derived for d = 2 (the paper's eqs. 32-35):
//! - (35): from the rotation part, `c_i - c~_i = phi/2 J (c_i + c~_i)`; from the translation part,
//!   `r - r~ - rho = phi/2 J (r + r~)`. Premultiplying the latter by `(c_i + c~_i)^T` and substituting
//!   `phi/2 (c_i + c~_i)^T J = -(c_i - c~_i)^T` gives `1/2 (c_i + c~_i)^T rho = c_i^T r - c~_i^T r~`,
//!   quadratic in `x` (one per `i` and `m`).
//! - (32): premultiplying the translation part by `r^T` and using `r^T J r = 0` (J is skew) gives
//!   `r^T r = r^T r~ + phi/2 r^T J r~ + r^T rho`, quadratic in `x` (one per `m`).

use crate::graph::{Attach, CayleyGraph, Factor};
use crate::{CayleyError, Row, shor};
use nalgebra::{Matrix3, Vector3};
use pudq::Pose2;

/// `cay^-1` on SE(2): `xi = (rho_x, rho_y, phi)` with `xi^ = 2 (T - I)(T + I)^-1`; `None` at a
/// rotation of pi, where `T + I` is singular.
pub fn cay_inv_se2(t: &Pose2) -> Option<Vector3<f64>> {
    let m = t.to_matrix();
    let a = 2.0 * (m - Matrix3::identity()) * (m + Matrix3::identity()).try_inverse()?;
    Some(Vector3::new(a[(0, 2)], a[(1, 2)], a[(1, 0)]))
}

/// `cay` on SE(2): the pose `cay(xi^)` of `xi = (rho_x, rho_y, phi)`: rotation `cay(phi)`, translation
/// `(I - phi J/2)^-1 rho`.
pub fn cay_se2(xi: &Vector3<f64>) -> Pose2 {
    let (rx, ry, phi) = (xi[0], xi[1], xi[2]);
    let d = 1.0 + 0.25 * phi * phi;
    Pose2::new(
        (rx - 0.5 * phi * ry) / d,
        (ry + 0.5 * phi * rx) / d,
        crate::cay(phi),
    )
}

/// A planar pose-averaging problem: measured poses `T~_m` and per-measurement weights on
/// `(rho, phi)`.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseAveraging {
    /// Measured poses.
    pub poses: Vec<Pose2>,
    /// Weight of the translational residual `rho_m` (isotropic).
    pub w_rho: Vec<f64>,
    /// Weight of the rotational residual `phi_m`.
    pub w_phi: Vec<f64>,
}

/// A pose-averaging solution.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseSolution {
    /// The estimate.
    pub pose: Pose2,
    /// Cost `sum xi^T W xi` (eq. 28).
    pub cost: f64,
}

/// The SDP solution of pose averaging.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseSdpSolution {
    /// Extracted from the top eigenvector of `X`.
    pub solution: PoseSolution,
    /// The extraction refined by the local solver.
    pub polished: PoseSolution,
    /// The relaxation's value.
    pub sdp_cost: f64,
    /// `log10(s1 / s2)` of `X`.
    pub log_svr: f64,
    /// clarabel's status.
    pub status: String,
}

/// Which redundant constraint families to include.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Redundant {
    /// Eq. 35 (unary / pose averaging) and eq. 44 (relative measurements).
    pub rot_trans: bool,
    /// Eq. 32 (unary / pose averaging).
    pub trans_norm: bool,
    /// The planar norm family of relative measurements derived in [`crate::graph`] (not in the
    /// paper; pose averaging has no relative measurements and ignores it).
    pub relative_norm: bool,
}

impl Redundant {
    /// Every family.
    pub const ALL: Redundant = Redundant {
        rot_trans: true,
        trans_norm: true,
        relative_norm: true,
    };
    /// The paper's families only (eqs. 32, 35, 44).
    pub const PAPER: Redundant = Redundant {
        rot_trans: true,
        trans_norm: true,
        relative_norm: false,
    };
    /// None (plain Shor relaxation of eq. 31 / eq. 41).
    pub const NONE: Redundant = Redundant {
        rot_trans: false,
        trans_norm: false,
        relative_norm: false,
    };
}

impl PoseAveraging {
    fn validate(&self) -> Result<(), CayleyError> {
        let m = self.poses.len();
        if m == 0 || self.w_rho.len() != m || self.w_phi.len() != m {
            return Err(CayleyError::Invalid(
                "need one weight pair per pose, at least one pose".into(),
            ));
        }
        if self.poses.iter().any(|p| !p.is_finite())
            || self
                .w_rho
                .iter()
                .chain(&self.w_phi)
                .any(|w| !(w.is_finite() && *w > 0.0))
        {
            return Err(CayleyError::Invalid(
                "poses must be finite and weights finite and > 0".into(),
            ));
        }
        Ok(())
    }

    /// The cost (eq. 28) at `t`; infinite when a residual rotation is pi.
    pub fn cost(&self, t: &Pose2) -> f64 {
        self.poses
            .iter()
            .enumerate()
            .map(|(k, z)| match cay_inv_se2(&t.compose(&z.inverse())) {
                Some(xi) => {
                    self.w_rho[k] * (xi[0] * xi[0] + xi[1] * xi[1]) + self.w_phi[k] * xi[2] * xi[2]
                }
                None => f64::INFINITY,
            })
            .sum()
    }

    /// The same problem as a one-pose [`CayleyGraph`] with unary factors: pose `X = T^-1` and
    /// measurements `z_m = T~_m^-1`, since `cay^-1(z^-1 X) = cay^-1(T~ T^-1) = -cay^-1(T T~^-1)`
    /// (the same cost; a test checks it).
    pub fn as_graph(&self) -> CayleyGraph {
        CayleyGraph {
            num_poses: 1,
            factors: self
                .poses
                .iter()
                .zip(self.w_rho.iter().zip(&self.w_phi))
                .map(|(z, (&wr, &wp))| Factor {
                    attach: Attach::Unary(0),
                    measurement: z.inverse(),
                    weight: Matrix3::from_diagonal(&Vector3::new(wr, wr, wp)),
                })
                .collect(),
            anchor: None,
        }
    }

    /// Local solver: the trust-region Gauss-Newton of [`CayleyGraph::local_solve`] on
    /// [`Self::as_graph`], from `t0`.
    pub fn local_solve(&self, t0: &Pose2) -> Result<PoseSolution, CayleyError> {
        self.validate()?;
        let r = self.as_graph().local_solve(&[t0.inverse()])?;
        let pose = r.solution.poses[0].inverse();
        Ok(PoseSolution {
            cost: self.cost(&pose),
            pose,
        })
    }

    /// Index layout: `[1, c1x, c1y, c2x, c2y, rx, ry, (rho_x, rho_y, phi)_m]`.
    fn var(m: usize, k: usize) -> usize {
        7 + 3 * m + k
    }

    /// `sqrt(W)` of the lifted entry `idx` when it is a residual (the lifted vector stores the
    /// whitened `eta = sqrt(W) xi`, as in [`crate::graph`]), else 1.
    fn whitening(&self, idx: usize) -> f64 {
        if idx < 7 {
            return 1.0;
        }
        let (m, k) = ((idx - 7) / 3, (idx - 7) % 3);
        if k < 2 { self.w_rho[m] } else { self.w_phi[m] }.sqrt()
    }

    /// The QCQP constraint rows, tagged by family: `"orthonormal"`, `"rotation"`, `"translation"`,
    /// `"redundant-35"`, `"redundant-32"`, in the whitened residual variables.
    pub fn constraints(&self, redundant: Redundant) -> Vec<(&'static str, Row)> {
        let mut rows = self.raw_constraints(redundant);
        for (_, (terms, _)) in rows.iter_mut() {
            for (a, c, v) in terms.iter_mut() {
                *v /= self.whitening(*a) * self.whitening(*c);
            }
        }
        rows
    }

    /// [`Self::constraints`] in the raw residuals `xi`.
    fn raw_constraints(&self, redundant: Redundant) -> Vec<(&'static str, Row)> {
        let mut rows: Vec<(&'static str, Row)> = vec![
            ("orthonormal", (vec![(0, 0, 1.0)], 1.0)),
            ("orthonormal", (vec![(1, 1, 1.0), (2, 2, 1.0)], 1.0)),
            ("orthonormal", (vec![(3, 3, 1.0), (4, 4, 1.0)], 1.0)),
            ("orthonormal", (vec![(1, 3, 1.0), (2, 4, 1.0)], 0.0)),
        ];
        for (m, z) in self.poses.iter().enumerate() {
            let (rx, ry, phi) = (Self::var(m, 0), Self::var(m, 1), Self::var(m, 2));
            let (s, c) = z.theta.sin_cos();
            let rt = [z.x, z.y];
            let jrt = [-rt[1], rt[0]];
            for (col, ct) in [(1usize, [c, s]), (3usize, [-s, c])] {
                let jct = [-ct[1], ct[0]];
                rows.push((
                    "rotation",
                    (
                        vec![
                            (0, col, 1.0),
                            (phi, col + 1, 0.5),
                            (0, 0, -ct[0]),
                            (0, phi, -0.5 * jct[0]),
                        ],
                        0.0,
                    ),
                ));
                rows.push((
                    "rotation",
                    (
                        vec![
                            (0, col + 1, 1.0),
                            (phi, col, -0.5),
                            (0, 0, -ct[1]),
                            (0, phi, -0.5 * jct[1]),
                        ],
                        0.0,
                    ),
                ));
                if redundant.rot_trans {
                    // 1/2 (c + c~)^T rho - c^T r + c~^T r~ = 0.
                    rows.push((
                        "redundant-35",
                        (
                            vec![
                                (col, rx, 0.5),
                                (col + 1, ry, 0.5),
                                (0, rx, 0.5 * ct[0]),
                                (0, ry, 0.5 * ct[1]),
                                (col, 5, -1.0),
                                (col + 1, 6, -1.0),
                                (0, 0, ct[0] * rt[0] + ct[1] * rt[1]),
                            ],
                            0.0,
                        ),
                    ));
                }
            }
            // (I - phi J/2) r - (I + phi J/2) r~ - rho = 0, components x and y.
            rows.push((
                "translation",
                (
                    vec![
                        (0, 5, 1.0),
                        (phi, 6, 0.5),
                        (0, 0, -rt[0]),
                        (0, phi, -0.5 * jrt[0]),
                        (0, rx, -1.0),
                    ],
                    0.0,
                ),
            ));
            rows.push((
                "translation",
                (
                    vec![
                        (0, 6, 1.0),
                        (phi, 5, -0.5),
                        (0, 0, -rt[1]),
                        (0, phi, -0.5 * jrt[1]),
                        (0, ry, -1.0),
                    ],
                    0.0,
                ),
            ));
            if redundant.trans_norm {
                // r^T r - r^T r~ - phi/2 r^T J r~ - r^T rho = 0.
                rows.push((
                    "redundant-32",
                    (
                        vec![
                            (5, 5, 1.0),
                            (6, 6, 1.0),
                            (0, 5, -rt[0]),
                            (0, 6, -rt[1]),
                            (phi, 5, -0.5 * jrt[0]),
                            (phi, 6, -0.5 * jrt[1]),
                            (5, rx, -1.0),
                            (6, ry, -1.0),
                        ],
                        0.0,
                    ),
                ));
            }
        }
        rows
    }

    /// The lifted vector `x` of a pose (with its whitened residuals `sqrt(W) xi_m`,
    /// `xi_m = cay^-1(T T~_m^-1)`).
    pub fn lift(&self, t: &Pose2) -> Option<Vec<f64>> {
        let (s, c) = t.theta.sin_cos();
        let mut x = vec![1.0, c, s, -s, c, t.x, t.y];
        for z in &self.poses {
            let xi = cay_inv_se2(&t.compose(&z.inverse()))?;
            x.extend([xi[0], xi[1], xi[2]]);
        }
        for (k, v) in x.iter_mut().enumerate() {
            *v *= self.whitening(k);
        }
        Some(x)
    }

    /// Shor's relaxation with the chosen redundant constraints, solved by clarabel.
    pub fn sdp_solve(&self, redundant: Redundant) -> Result<PoseSdpSolution, CayleyError> {
        self.validate()?;
        let m = self.poses.len();
        let n = 7 + 3 * m;
        let rows: Vec<Row> = self
            .constraints(redundant)
            .into_iter()
            .map(|(_, r)| r)
            .collect();
        // sum xi^T W xi = sum |eta|^2.
        let cost: Vec<(usize, usize, f64)> = (7..n).map(|v| (v, v, 1.0)).collect();
        let (x, status) = shor(n, &rows, &cost)?;
        let (u, log_svr) = crate::rank_one_factor(&x);
        let pose = Pose2::new(u[5], u[6], u[2].atan2(u[1]));
        let polished = self.local_solve(&pose)?;
        Ok(PoseSdpSolution {
            solution: PoseSolution {
                pose,
                cost: self.cost(&pose),
            },
            polished,
            sdp_cost: cost.iter().map(|&(r, c, w)| w * x[(r, c)]).sum(),
            log_svr,
            status,
        })
    }
}
