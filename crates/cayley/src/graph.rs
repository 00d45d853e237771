//! Planar pose graphs and discrete-time trajectories with the Cayley map (Sec. 4, eqs. 37-44,
//! adapted to d = 2 and to arbitrary graphs of relative measurements).
//!
//! # Problem and conventions
//! Poses `X_k` follow the g2o convention (body to world). A unary measurement `z_k ~ X_k` has the
//! residual `cay^-1(z_k^-1 X_k)`, a relative one `z_ij ~ X_i^-1 X_j` the residual
//! `cay^-1(z_ij^-1 X_i^-1 X_j)`, each weighted by a 3x3 `W` on `(rho_x, rho_y, phi)` (for g2o data the
//! file's information matrix). The cost (eq. 37) is `sum r^T W r`.
//!
//! The QCQP is written in the paper's variables `T_k = X_k^-1 = [C_k, r_k]`, with measurements
//! `T~_k = z_k^-1` and `T~_ji = z_ij^-1`: then `cay^-1(T_k T~_k^-1) = -cay^-1(z_k^-1 X_k)` and
//! `cay^-1(T_j T_i^-1 T~_ji^-1) = -cay^-1(z_ij^-1 X_i^-1 X_j)` (since `cay(-a) = cay(a)^-1`), so
//! the paper's residual variables `xi` (eq. 38) give exactly the same cost.
//!
//! # Planar lifting
//! In the plane `C = [u, J u]` with `J = [[0, -1], [1, 0]]`, so each pose needs only its first
//! column `u` and its translation `r`: the lifted vector is
//! `x = [1, (u_k, r_k) for every free pose, eta_f for every factor]`, where `eta_f = L_f^T xi_f`
//! whitens the residual `xi_f = (rho_f, phi_f)` by the Cholesky factor of `W_f = L_f L_f^T`. The paper's
//! `c_i^T c_j = delta_ij` becomes `u^T u = 1`, and `det C = 1` holds by construction (no reflection
//! to check). The rotation constraint of the second column is `J` times that of the first (`J`
//! commutes with rotations and with `I +- phi J / 2`), a linear combination in the lifted space,
//! so only the first column's is kept. A gauge is fixed by an anchored pose (required when there is
//! no unary measurement: otherwise every rotated copy of a solution is optimal and `X` cannot be
//! rank 1).
//!
//! # Constraints (eq. 41, planar)
//! With `phi^ = phi J` and `xi^ = [[phi J, rho], [0, 0]]`:
//! - unary (pose averaging copies, eq. 31): `(I - phi J/2) u = (I + phi J/2) u~` and
//!   `(I - phi J/2) r = (I + phi J/2) r~ + rho`;
//! - relative: `(I - phi J/2) u_j = (I + phi J/2) C~ u_i` and
//!   `(I - phi J/2) r_j = (I + phi J/2) s + rho` with `s = C~ r_i + r~`.
//!
//! # Redundant constraints (derived for d = 2)
//! - `redundant-35` (unary, per column `c in {u, J u}`, as in [`crate::pose`]):
//!   `1/2 (c + c~)^T rho = c^T r - c~^T r~`.
//! - `redundant-32` (unary, as in [`crate::pose`]): `r^T r = r^T r~ + phi/2 r^T J r~ + r^T rho`.
//! - `redundant-44` (relative, per column, the paper's eq. 44): the rotation constraint reads
//!   `c_j - C~ c_i = phi/2 J (c_j + C~ c_i)`, the translation one `r_j - s - rho = phi/2 J (r_j + s)`.
//!   Premultiplying the latter by `w^T = (c_j + C~ c_i)^T` and substituting
//!   `phi/2 w^T J = -(c_j - C~ c_i)^T` gives
//!   `w^T (r_j - s) - w^T rho = -(c_j - C~ c_i)^T (r_j + s)`, i.e.
//!   `1/2 (c_j + C~ c_i)^T rho = c_j^T r_j - c_i^T (r_i + C~^T r~)`.
//! - `redundant-norm` (relative; the planar counterpart of eq. 32, whose relative copy
//!   `r_j^T J s phi` would be cubic): premultiplying the translation constraint by `(r_j + s)^T`
//!   kills its right side (`J` is skew), leaving `|r_j|^2 - |s|^2 = (r_j + s)^T rho`, quadratic
//!   because `s` is affine in `r_i`. Like eq. 32 it bounds the translations' second moments.
//!
//! Every family is tested at the lifted vector of arbitrary poses (`tests.rs`).

use crate::pose::{Redundant, cay_inv_se2};
use crate::{CayleyError, Row, SdpOptions, cay_inv, rank_one_factor, shor_with};
use nalgebra::{DMatrix, DVector, Matrix2, Matrix3, Vector2, Vector3};
use pudq::{Pose2, wrap_angle};

/// Where a factor attaches.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Attach {
    /// A measurement of pose `k`.
    Unary(usize),
    /// A measurement of `X_i^-1 X_j`.
    Relative(usize, usize),
}

/// One measurement.
#[derive(Clone, Debug, PartialEq)]
pub struct Factor {
    /// The pose(s) it measures.
    pub attach: Attach,
    /// The measured pose `z`.
    pub measurement: Pose2,
    /// Symmetric positive definite weight on `(rho_x, rho_y, phi)`.
    pub weight: Matrix3<f64>,
}

/// A planar Cayley pose graph (eq. 37 generalized to any graph).
#[derive(Clone, Debug, PartialEq)]
pub struct CayleyGraph {
    /// Number of poses.
    pub num_poses: usize,
    /// Measurements.
    pub factors: Vec<Factor>,
    /// A pose held fixed (the gauge), if any.
    pub anchor: Option<(usize, Pose2)>,
}

/// A local or extracted solution.
#[derive(Clone, Debug, PartialEq)]
pub struct GraphSolution {
    /// The poses `X_k`.
    pub poses: Vec<Pose2>,
    /// The cost (eq. 37).
    pub cost: f64,
}

/// A local solve.
#[derive(Clone, Debug, PartialEq)]
pub struct LocalReport {
    /// The solution.
    pub solution: GraphSolution,
    /// Final gradient norm.
    pub grad_norm: f64,
    /// Outer (trust-region) iterations.
    pub iterations: usize,
    /// Why it stopped ([`rtr::StopReason::name`]).
    pub stop: &'static str,
    /// Wall time in seconds.
    pub time_s: f64,
}

/// The SDP solution.
#[derive(Clone, Debug)]
pub struct GraphSdpSolution {
    /// Extracted from the top eigenvector of `X`.
    pub extracted: GraphSolution,
    /// The extraction refined by the local solver: the certified global minimum when
    /// [`Self::certified`].
    pub polished: LocalReport,
    /// `<Q, X>`, the relaxation's value: a lower bound on the global minimum.
    pub sdp_cost: f64,
    /// `log10(s1 / s2)` of `X`.
    pub log_svr: f64,
    /// `(polished cost - sdp_cost) / max(polished cost, 1)`: relative, or absolute for costs below
    /// 1 (a tree fits its measurements exactly, cost 0). Slightly negative values are the SDP's
    /// feasibility tolerance.
    pub relative_gap: f64,
    /// Rank 1 (`log_svr >= 5`) and `|relative_gap| <= 1e-6`.
    pub certified: bool,
    /// clarabel's status.
    pub status: String,
    /// Side of the lifted matrix.
    pub lifted_size: usize,
    /// Number of equality constraints.
    pub num_constraints: usize,
    /// clarabel's iterations.
    pub sdp_iterations: u32,
    /// clarabel's wall time (setup and solve), in seconds.
    pub sdp_time_s: f64,
}

/// An affine form `sum a_k x_k` over the lifted vector (`x_0 = 1` carries constants).
type Lin = Vec<(usize, f64)>;

fn constant(v: f64) -> Lin {
    vec![(0, v)]
}

fn scaled(a: &Lin, s: f64) -> Lin {
    a.iter().map(|&(k, v)| (k, v * s)).collect()
}

fn sum(a: &Lin, b: &Lin) -> Lin {
    a.iter().chain(b).copied().collect()
}

/// `M v` for a constant 2x2 `M` and a vector of affine forms.
fn mat_vec(m: &Matrix2<f64>, v: &[Lin; 2]) -> [Lin; 2] {
    [
        sum(&scaled(&v[0], m[(0, 0)]), &scaled(&v[1], m[(0, 1)])),
        sum(&scaled(&v[0], m[(1, 0)]), &scaled(&v[1], m[(1, 1)])),
    ]
}

fn vec_add(a: &[Lin; 2], b: &[Lin; 2]) -> [Lin; 2] {
    [sum(&a[0], &b[0]), sum(&a[1], &b[1])]
}

/// `J v = (-v_y, v_x)`.
fn j_vec(v: &[Lin; 2]) -> [Lin; 2] {
    [scaled(&v[1], -1.0), v[0].clone()]
}

const J: Matrix2<f64> = Matrix2::new(0.0, -1.0, 1.0, 0.0);

/// A quadratic form in the lifted vector, built as a sum of products of affine forms.
#[derive(Default)]
struct Quad(Vec<(usize, usize, f64)>);

impl Quad {
    /// `+= s a b`.
    fn mul(&mut self, a: &Lin, b: &Lin, s: f64) {
        for &(i, u) in a {
            for &(j, v) in b {
                self.0.push((i, j, s * u * v));
            }
        }
    }

    /// `+= s a` (a times `x_0 = 1`).
    fn lin(&mut self, a: &Lin, s: f64) {
        self.mul(a, &constant(1.0), s);
    }

    /// `+= s a^T b` for 2-vectors.
    fn dot(&mut self, a: &[Lin; 2], b: &[Lin; 2], s: f64) {
        self.mul(&a[0], &b[0], s);
        self.mul(&a[1], &b[1], s);
    }

    fn row(self) -> Row {
        (self.0, 0.0)
    }
}

/// A pose's lifted unknowns `u` (first column of `C = R^T`) and `r = -R^T t`, as affine forms.
struct PoseVars {
    u: [Lin; 2],
    r: [Lin; 2],
}

impl CayleyGraph {
    /// Builds the Cayley problem of a g2o pose graph: one relative factor per edge, weighted by the
    /// edge's information matrix, with the graph's anchor vertex held at `anchor_pose`.
    pub fn from_pose_graph(graph: &posegraph::PoseGraph, anchor_pose: Pose2) -> CayleyGraph {
        CayleyGraph {
            num_poses: graph.num_vertices(),
            factors: graph
                .edges
                .iter()
                .map(|e| Factor {
                    attach: Attach::Relative(e.i, e.j),
                    measurement: e.measurement,
                    weight: e.information,
                })
                .collect(),
            anchor: Some((graph.anchor(), anchor_pose)),
        }
    }

    /// Checks indices, finiteness, positive definite weights, a gauge and connectivity.
    pub fn validate(&self) -> Result<(), CayleyError> {
        let bad = |m: String| Err(CayleyError::Invalid(m));
        let n = self.num_poses;
        if n == 0 {
            return bad("the graph has no poses".into());
        }
        let mut has_unary = false;
        let mut parent: Vec<usize> = (0..n).collect();
        fn root(p: &mut [usize], mut k: usize) -> usize {
            while p[k] != k {
                p[k] = p[p[k]];
                k = p[k];
            }
            k
        }
        let mut grounded = vec![false; n];
        for (f, fac) in self.factors.iter().enumerate() {
            let w = &fac.weight;
            let spd = w.iter().all(|v| v.is_finite())
                && (w - w.transpose()).amax() <= 1e-9 * w.amax()
                && nalgebra::Cholesky::new(*w).is_some();
            if !fac.measurement.is_finite() || !spd {
                return bad(format!(
                    "factor {f}: the measurement must be finite and the weight symmetric positive definite"
                ));
            }
            match fac.attach {
                Attach::Unary(k) if k < n => {
                    has_unary = true;
                    grounded[k] = true;
                }
                Attach::Relative(i, j) if i < n && j < n && i != j => {
                    let (a, b) = (root(&mut parent, i), root(&mut parent, j));
                    parent[a] = b;
                }
                _ => {
                    return bad(format!(
                        "factor {f}: pose index out of range or a self-loop"
                    ));
                }
            }
        }
        if let Some((a, p)) = self.anchor {
            if a >= n || !p.is_finite() {
                return bad(format!("anchor {a}: out of range or not finite"));
            }
            grounded[a] = true;
        } else if !has_unary {
            return bad("relative measurements alone leave the gauge free: anchor a pose".into());
        }
        let mut comp_grounded = vec![false; n];
        for (k, _) in grounded.iter().enumerate().filter(|g| *g.1) {
            let r = root(&mut parent, k);
            comp_grounded[r] = true;
        }
        if let Some(k) = (0..n).find(|&k| !comp_grounded[root(&mut parent, k)]) {
            return bad(format!(
                "pose {k} is not connected to an anchor or unary measurement"
            ));
        }
        Ok(())
    }

    fn is_anchor(&self, k: usize) -> bool {
        self.anchor.is_some_and(|(a, _)| a == k)
    }

    /// Lifted index of free pose `k`'s first unknown (`None` for the anchor).
    fn pose_base(&self, k: usize) -> Option<usize> {
        match self.anchor {
            Some((a, _)) if a == k => None,
            Some((a, _)) if k > a => Some(1 + 4 * (k - 1)),
            _ => Some(1 + 4 * k),
        }
    }

    fn num_free(&self) -> usize {
        self.num_poses - usize::from(self.anchor.is_some())
    }

    fn factor_base(&self, f: usize) -> usize {
        1 + 4 * self.num_free() + 3 * f
    }

    /// Side of the lifted matrix.
    pub fn lifted_size(&self) -> usize {
        1 + 4 * self.num_free() + 3 * self.factors.len()
    }

    fn pose_vars(&self, k: usize) -> PoseVars {
        match self.pose_base(k) {
            Some(b) => PoseVars {
                u: [vec![(b, 1.0)], vec![(b + 1, 1.0)]],
                r: [vec![(b + 2, 1.0)], vec![(b + 3, 1.0)]],
            },
            None => {
                let t = self.anchor.expect("anchored").1.inverse();
                let (s, c) = t.theta.sin_cos();
                PoseVars {
                    u: [constant(c), constant(s)],
                    r: [constant(t.x), constant(t.y)],
                }
            }
        }
    }

    /// The cost (eq. 37) at `poses`; infinite where a residual rotation is pi.
    pub fn cost(&self, poses: &[Pose2]) -> f64 {
        self.factors
            .iter()
            .map(|f| {
                let (r, _, _) = residual(f, poses);
                if r.iter().all(|v| v.is_finite()) {
                    (r.transpose() * f.weight * r)[0]
                } else {
                    f64::INFINITY
                }
            })
            .sum()
    }

    /// The QCQP's constraints (eq. 41 and the redundant families), tagged by family:
    /// `"homogenizing"`, `"unit-rotation"`, `"rotation"`, `"translation"`, `"redundant-35"`,
    /// `"redundant-32"` (unary factors) and `"redundant-44"`, `"redundant-norm"` (relative factors).
    /// `redundant.rot_trans` selects eqs. 35/44, `redundant.trans_norm` eq. 32 and
    /// `redundant.relative_norm` the norm family.
    pub fn constraints(&self, redundant: Redundant) -> Vec<(&'static str, Row)> {
        let mut rows: Vec<(&'static str, Row)> = vec![("homogenizing", (vec![(0, 0, 1.0)], 1.0))];
        for k in 0..self.num_poses {
            if let Some(b) = self.pose_base(k) {
                rows.push((
                    "unit-rotation",
                    (vec![(b, b, 1.0), (b + 1, b + 1, 1.0)], 1.0),
                ));
            }
        }
        for (f, fac) in self.factors.iter().enumerate() {
            let fb = self.factor_base(f);
            // xi = L^-T eta (whitened residual variables).
            let m = self
                .whitening(f)
                .try_inverse()
                .unwrap_or_else(Matrix3::identity);
            let xi_row = |c: usize| -> Lin { (c..3).map(|k| (fb + k, m[(c, k)])).collect() };
            let rho: [Lin; 2] = [xi_row(0), xi_row(1)];
            let phi: Lin = xi_row(2);
            // T~ = z^-1 = [C~, r~].
            let tt = fac.measurement.inverse();
            let ct = tt.rotation();
            let rt = [constant(tt.x), constant(tt.y)];
            // (target, source) of the constraint `(I - phi J/2) a = (I + phi J/2) b (+ rho)`:
            // unary: a = (u, r), b = (u~, r~); relative: a = (u_j, r_j), b = (C~ u_i, C~ r_i + r~).
            let (a, bu, bs, from) = match fac.attach {
                Attach::Unary(k) => {
                    let ut = [constant(ct[(0, 0)]), constant(ct[(1, 0)])];
                    (self.pose_vars(k), ut, rt.clone(), None)
                }
                Attach::Relative(i, j) => {
                    let pi = self.pose_vars(i);
                    let bu = mat_vec(&ct, &pi.u);
                    let bs = vec_add(&mat_vec(&ct, &pi.r), &rt);
                    (self.pose_vars(j), bu, bs, Some(pi))
                }
            };
            // Rotation: a_u - b_u - phi/2 J (a_u + b_u) = 0, per component.
            let ju = j_vec(&vec_add(&a.u, &bu));
            for c in 0..2 {
                let mut q = Quad::default();
                q.lin(&a.u[c], 1.0);
                q.lin(&bu[c], -1.0);
                q.mul(&phi, &ju[c], -0.5);
                rows.push(("rotation", q.row()));
            }
            // Translation: a_r - b_s - rho - phi/2 J (a_r + b_s) = 0.
            let jr = j_vec(&vec_add(&a.r, &bs));
            for c in 0..2 {
                let mut q = Quad::default();
                q.lin(&a.r[c], 1.0);
                q.lin(&bs[c], -1.0);
                q.lin(&rho[c], -1.0);
                q.mul(&phi, &jr[c], -0.5);
                rows.push(("translation", q.row()));
            }
            if redundant.rot_trans {
                // Per column c in {u, J u}: 1/2 (c_a + c_b)^T rho - c_a^T r_a + (term of b) = 0.
                for col in 0..2 {
                    let pick = |v: &[Lin; 2]| if col == 0 { v.clone() } else { j_vec(v) };
                    let (ca, cb) = (pick(&a.u), pick(&bu));
                    let mut q = Quad::default();
                    q.dot(&vec_add(&ca, &cb), &rho, 0.5);
                    q.dot(&ca, &a.r, -1.0);
                    let tag = match &from {
                        // + c~^T r~ (eq. 35).
                        None => {
                            q.dot(&cb, &rt, 1.0);
                            "redundant-35"
                        }
                        // + c_i^T (r_i + C~^T r~) (eq. 44).
                        Some(pi) => {
                            let ci = pick(&pi.u);
                            let ctr = ct.transpose() * Vector2::new(tt.x, tt.y);
                            q.dot(
                                &ci,
                                &vec_add(&pi.r, &[constant(ctr[0]), constant(ctr[1])]),
                                1.0,
                            );
                            "redundant-44"
                        }
                    };
                    rows.push((tag, q.row()));
                }
            }
            let wanted = match from {
                None => redundant.trans_norm,
                Some(_) => redundant.relative_norm,
            };
            if wanted {
                let mut q = Quad::default();
                let tag = match from {
                    // r^T r - r^T r~ - phi/2 r^T J r~ - r^T rho = 0 (eq. 32).
                    None => {
                        q.dot(&a.r, &a.r, 1.0);
                        q.dot(&a.r, &rt, -1.0);
                        // r^T J r~ with J r~ = (-r~_y, r~_x).
                        let r_jrt = sum(&scaled(&a.r[0], -tt.y), &scaled(&a.r[1], tt.x));
                        q.mul(&phi, &r_jrt, -0.5);
                        q.dot(&a.r, &rho, -1.0);
                        "redundant-32"
                    }
                    // |r_j|^2 - |s|^2 - (r_j + s)^T rho = 0.
                    Some(_) => {
                        q.dot(&a.r, &a.r, 1.0);
                        q.dot(&bs, &bs, -1.0);
                        q.dot(&vec_add(&a.r, &bs), &rho, -1.0);
                        "redundant-norm"
                    }
                };
                rows.push((tag, q.row()));
            }
        }
        rows
    }

    /// `L_f^T` with `W_f = L_f L_f^T` (Cholesky): the lifted vector stores the whitened residuals
    /// `eta_f = L_f^T xi_f`, so the cost is `sum |eta_f|^2` and every residual variable is O(1) (the
    /// raw `xi` are ~1e-3 under information ~1e6, far below clarabel's resolution relative to the
    /// pose variables). Identity for a weight that is not positive definite (rejected by
    /// [`Self::validate`]).
    fn whitening(&self, f: usize) -> Matrix3<f64> {
        nalgebra::Cholesky::new(self.factors[f].weight)
            .map_or_else(Matrix3::identity, |c| c.l().transpose())
    }

    /// The QCQP's cost terms `sum xi_f^T W_f xi_f = sum |eta_f|^2` on the lifted matrix.
    fn cost_terms(&self) -> Vec<(usize, usize, f64)> {
        (0..self.factors.len())
            .flat_map(|f| {
                let b = self.factor_base(f);
                (b..b + 3).map(|v| (v, v, 1.0))
            })
            .collect()
    }

    /// The lifted vector `x` of `poses` (with the residual variables of eq. 38); `None` where a
    /// residual rotation is pi.
    pub fn lift(&self, poses: &[Pose2]) -> Option<Vec<f64>> {
        let mut x = vec![0.0; self.lifted_size()];
        x[0] = 1.0;
        let t: Vec<Pose2> = poses.iter().map(|p| p.inverse()).collect();
        for (k, tk) in t.iter().enumerate() {
            if let Some(b) = self.pose_base(k) {
                let (s, c) = tk.theta.sin_cos();
                x[b..b + 4].copy_from_slice(&[c, s, tk.x, tk.y]);
            }
        }
        for (f, fac) in self.factors.iter().enumerate() {
            // T~^-1 = z.
            let e = match fac.attach {
                Attach::Unary(k) => t[k].compose(&fac.measurement),
                Attach::Relative(i, j) => t[j].compose(&t[i].inverse()).compose(&fac.measurement),
            };
            let xi = cay_inv_se2(&e)?;
            let b = self.factor_base(f);
            x[b..b + 3].copy_from_slice((self.whitening(f) * xi).as_slice());
        }
        Some(x)
    }

    /// Poses from a lifted vector (rotations re-normalized; the anchor from [`Self::anchor`]).
    fn poses_from_lifted(&self, x: &[f64]) -> Vec<Pose2> {
        (0..self.num_poses)
            .map(|k| match self.pose_base(k) {
                Some(b) => Pose2::new(x[b + 2], x[b + 3], x[b + 1].atan2(x[b])).inverse(),
                None => self.anchor.expect("anchored").1,
            })
            .collect()
    }

    /// Shor's relaxation with the chosen redundant constraints (eq. 41 summary), solved by
    /// clarabel, then the extraction polished by [`Self::local_solve`].
    pub fn sdp_solve(
        &self,
        redundant: Redundant,
        options: &SdpOptions,
    ) -> Result<GraphSdpSolution, CayleyError> {
        self.validate()?;
        let n = self.lifted_size();
        let rows: Vec<Row> = self
            .constraints(redundant)
            .into_iter()
            .map(|(_, r)| r)
            .collect();
        let cost = self.cost_terms();
        let sol = shor_with(n, &rows, &cost, options)?;
        let (u, log_svr) = rank_one_factor(&sol.x);
        let poses = self.poses_from_lifted(&u);
        let extracted = GraphSolution {
            cost: self.cost(&poses),
            poses,
        };
        let polished = self.local_solve(&extracted.poses)?;
        let sdp_cost: f64 = cost.iter().map(|&(r, c, w)| w * sol.x[(r, c)]).sum();
        let pc = polished.solution.cost;
        let relative_gap = (pc - sdp_cost) / pc.max(1.0);
        Ok(GraphSdpSolution {
            certified: log_svr >= 5.0 && relative_gap.abs() <= 1e-6,
            extracted,
            polished,
            sdp_cost,
            log_svr,
            relative_gap,
            status: sol.status,
            lifted_size: n,
            num_constraints: rows.len(),
            sdp_iterations: sol.iterations,
            sdp_time_s: sol.time_s,
        })
    }

    /// Local solver for eq. 37: the workspace's Riemannian trust region ([`rtr`]) on
    /// `(x, y, theta)` per free pose with the Gauss-Newton Hessian of the Cayley residuals and its
    /// Cholesky factor as preconditioner, run to a tight gradient tolerance from `init`.
    pub fn local_solve(&self, init: &[Pose2]) -> Result<LocalReport, CayleyError> {
        self.validate()?;
        if init.len() != self.num_poses || init.iter().any(|p| !p.is_finite()) {
            return Err(CayleyError::Invalid(format!(
                "the initial guess needs {} finite poses",
                self.num_poses
            )));
        }
        let mut x0 = init.to_vec();
        if let Some((a, p)) = self.anchor {
            x0[a] = p;
        }
        let mut problem = LocalProblem::new(self);
        let settings = rtr::Settings {
            grad_tol: 1e-9,
            rel_decrease_tol: Some(1e-15),
            max_iterations: 500,
            ..Default::default()
        };
        let report = rtr::solve(&mut problem, x0, &settings, &mut rtr::Silent)
            .map_err(|e| CayleyError::Invalid(e.to_string()))?;
        Ok(LocalReport {
            solution: GraphSolution {
                cost: report.cost,
                poses: report.x,
            },
            grad_norm: report.grad_norm,
            iterations: report.iterations,
            stop: report.stop.name(),
            time_s: report.time_s,
        })
    }
}

/// The Cayley residual `xi(E) = ((I - phi/2 J) t, phi)`, `phi = 2 tan(theta / 2)`, of
/// `E = (t, theta)` (the vee of `2 (E - I)(E + I)^-1`), and its derivative with respect to
/// `(t_x, t_y, theta)`.
pub fn cayley_residual(t: &Vector2<f64>, theta: f64) -> (Vector3<f64>, Matrix3<f64>) {
    let phi = cay_inv(theta);
    let dphi = 1.0 + 0.25 * phi * phi;
    let h = 0.5 * phi;
    let r = Vector3::new(t[0] + h * t[1], t[1] - h * t[0], phi);
    let d = Matrix3::new(
        1.0,
        h,
        0.5 * dphi * t[1],
        -h,
        1.0,
        -0.5 * dphi * t[0],
        0.0,
        0.0,
        dphi,
    );
    (r, d)
}

/// A factor's residual (the g2o-side `cay^-1(z^-1 X_i^-1 X_j)` or `cay^-1(z^-1 X_k)`) and its
/// Jacobians with respect to `(x, y, theta)` of the measured pose (`X_j` or `X_k`) and of `X_i`.
pub(crate) fn residual(
    f: &Factor,
    poses: &[Pose2],
) -> (Vector3<f64>, Matrix3<f64>, Option<Matrix3<f64>>) {
    let z = &f.measurement;
    let rzt = z.rotation().transpose();
    let block = |m: Matrix2<f64>, th: f64| {
        let mut b = Matrix3::zeros();
        b.fixed_view_mut::<2, 2>(0, 0).copy_from(&m);
        b[(2, 2)] = th;
        b
    };
    match f.attach {
        Attach::Unary(k) => {
            let x = &poses[k];
            let t = rzt * (x.translation() - z.translation());
            let (r, d) = cayley_residual(&t, wrap_angle(x.theta - z.theta));
            (r, d * block(rzt, 1.0), None)
        }
        Attach::Relative(i, j) => {
            let (xi, xj) = (&poses[i], &poses[j]);
            let a = rzt * xi.rotation().transpose();
            let delta = xj.translation() - xi.translation();
            let t = a * delta - rzt * z.translation();
            let (r, d) = cayley_residual(&t, wrap_angle(xj.theta - xi.theta - z.theta));
            let mut di = block(-a, -1.0);
            di.fixed_view_mut::<2, 1>(0, 2).copy_from(&(-a * J * delta));
            (r, d * block(a, 1.0), Some(d * di))
        }
    }
}

/// [`rtr::Problem`] for eq. 37 with dense Gauss-Newton algebra (the graphs certified by the SDP are
/// small).
struct LocalProblem<'a> {
    graph: &'a CayleyGraph,
    /// Tangent offset of each pose (`None` for the anchor).
    slot: Vec<Option<usize>>,
    dim: usize,
    hessian: DMatrix<f64>,
    factor: Option<nalgebra::Cholesky<f64, nalgebra::Dyn>>,
}

impl<'a> LocalProblem<'a> {
    fn new(graph: &'a CayleyGraph) -> Self {
        let mut slot = Vec::with_capacity(graph.num_poses);
        let mut dim = 0;
        for k in 0..graph.num_poses {
            if graph.is_anchor(k) {
                slot.push(None);
            } else {
                slot.push(Some(dim));
                dim += 3;
            }
        }
        LocalProblem {
            graph,
            slot,
            dim,
            hessian: DMatrix::zeros(dim, dim),
            factor: None,
        }
    }
}

impl rtr::Problem for LocalProblem<'_> {
    type Point = Vec<Pose2>;

    fn tangent_len(&self) -> usize {
        self.dim
    }

    fn cost(&mut self, x: &Self::Point) -> f64 {
        self.graph.cost(x)
    }

    fn linearize(&mut self, x: &Self::Point, grad: &mut [f64]) -> f64 {
        grad.fill(0.0);
        self.hessian.fill(0.0);
        self.factor = None;
        let mut f = 0.0;
        for fac in &self.graph.factors {
            let (r, dj, di) = residual(fac, x);
            let wr = fac.weight * r;
            f += r.dot(&wr);
            let (j, i) = match fac.attach {
                Attach::Unary(k) => (k, None),
                Attach::Relative(i, j) => (j, Some(i)),
            };
            let blocks: [(Option<usize>, Option<Matrix3<f64>>); 2] =
                [(self.slot[j], Some(dj)), (i.and_then(|i| self.slot[i]), di)];
            for (sa, ja) in &blocks {
                let (Some(sa), Some(ja)) = (sa, ja) else {
                    continue;
                };
                let g = 2.0 * ja.transpose() * wr;
                for a in 0..3 {
                    grad[sa + a] += g[a];
                }
                for (sb, jb) in &blocks {
                    let (Some(sb), Some(jb)) = (sb, jb) else {
                        continue;
                    };
                    let h = 2.0 * ja.transpose() * fac.weight * jb;
                    let mut v = self.hessian.view_mut((*sa, *sb), (3, 3));
                    v += h;
                }
            }
        }
        if !f.is_finite() {
            return f64::INFINITY;
        }
        f
    }

    fn prepare_model(&mut self) {
        let n = self.dim;
        let shift = 1e-12 * self.hessian.trace().max(f64::MIN_POSITIVE) / n.max(1) as f64;
        let m = &self.hessian + DMatrix::identity(n, n) * shift;
        self.factor = nalgebra::Cholesky::new(m);
    }

    fn hess_vec(&self, v: &[f64], out: &mut [f64]) {
        let r = &self.hessian * DVector::from_column_slice(v);
        out.copy_from_slice(r.as_slice());
    }

    fn precondition(&self, r: &[f64], out: &mut [f64]) {
        match &self.factor {
            Some(c) => out.copy_from_slice(c.solve(&DVector::from_column_slice(r)).as_slice()),
            None => out.copy_from_slice(r),
        }
    }

    fn retract(&self, x: &Self::Point, v: &[f64]) -> Self::Point {
        x.iter()
            .zip(&self.slot)
            .map(|(p, s)| match s {
                Some(o) => Pose2::new(p.x + v[*o], p.y + v[o + 1], wrap_angle(p.theta + v[o + 2])),
                None => *p,
            })
            .collect()
    }
}

/// A synthetic discrete-time trajectory (the setting of the paper's Figs. 8-9): `k` poses along a
/// winding path with 1 m steps, a unary measurement of every pose and a relative one between
/// consecutive poses, all with Cayley noise `xi ~ N(0, sigma^2 I)` (`z = X cay(xi)`, so the residual
/// is `-xi`) and weights `W = I / sigma^2`. Returns the problem and the true poses.
pub fn trajectory<R: rand::Rng>(k: usize, sigma: f64, rng: &mut R) -> (CayleyGraph, Vec<Pose2>) {
    use rand_distr::{Distribution, Normal};
    let normal = Normal::new(0.0, sigma.abs()).expect("finite sigma");
    let noise = |rng: &mut R| {
        crate::pose::cay_se2(&Vector3::new(
            normal.sample(rng),
            normal.sample(rng),
            normal.sample(rng),
        ))
    };
    let mut truth = vec![Pose2::identity()];
    for s in 1..k {
        let step = Pose2::new(1.0, 0.0, 0.6 * (s as f64 / 3.0).sin());
        truth.push(truth[s - 1].compose(&step));
    }
    let weight = Matrix3::identity() / (sigma * sigma);
    let mut factors = Vec::new();
    for (s, x) in truth.iter().enumerate() {
        factors.push(Factor {
            attach: Attach::Unary(s),
            measurement: x.compose(&noise(rng)),
            weight,
        });
        if s + 1 < k {
            factors.push(Factor {
                attach: Attach::Relative(s, s + 1),
                measurement: x.between(&truth[s + 1]).compose(&noise(rng)),
                weight,
            });
        }
    }
    (
        CayleyGraph {
            num_poses: k,
            factors,
            anchor: None,
        },
        truth,
    )
}
