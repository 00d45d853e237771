//! PUDQ-RTR: planar pose-graph optimization over planar unit dual quaternions with the Riemannian
//! trust-region method of Algorithm 1 (Warke et al., `../shared/papers/000_37339885ed749618.txt`).
//!
//! # The objective (eqs. 9-12, 76-78)
//! `F(X) = 1/2 sum_(i,j) e_ij^T Omega_ij e_ij` with the tangent residual `e_ij = Log_1(r_ij)` and the
//! manifold residual `r_ij = z_ij^-1 (+) x_i^-1 (+) x_j`. Eq. 9 writes `1/2 sum ||e||^2_Omega` and
//! App. C writes `sum 1/2 e^T Omega e`: the same number. Under the `se2` information reading
//! (`Omega_p = 4 B Omega_s B^T`, eq. 91) it equals `1/2 sum ||Log_SE(2)(z^-1 x_i^-1 x_j)||^2_Omega_s`,
//! GTSAM's `BetweenFactor<Pose2>` error. The anchor vertex is held fixed (Sec. III).
//!
//! # Geometry
//! `M^N` embedded in `R^4N` with the Euclidean metric (App. B). Tangent vectors are stored in the
//! orthonormal basis `E_x` of [`pudq::Pudq::tangent_basis`]: 3 numbers per free vertex, with the same
//! inner product as the embedded vectors, so gradient norms, trust-region radii and tCG iterates are
//! those of the paper. The Riemannian gradient is `P_x dF` (eq. 92) = `E_x E_x^T dF`, stored as
//! `E_x^T dF`; the Jacobians of App. H restricted to the tangent spaces are `A_ij E_i` and `B_ij E_j`,
//! computed by the chain rule through `Q_L`, `Q_R` (eqs. 36-38) and the derivative of `Log_1`; the
//! Riemannian Gauss-Newton Hessian (eqs. 119-121) is `sum J^T Omega J` in that basis. The retraction
//! is `Exp_x` (eq. 62).
#![warn(missing_docs)]

use nalgebra::{Matrix3, Vector3};
use posegraph::amg::{Amg, AmgSettings, EdgeSlots, Slot, SymBsr};
use posegraph::sparse::{BlockPattern, BlockPatternBuilder, BlockValues, SpdFactor};
use posegraph::{GraphError, PoseGraph};
use pudq::{Pose2, Pudq, euclidean_to_pudq_info, se2_to_pudq_info};
use thiserror::Error;

/// How the 3x3 information matrix stored in a g2o file is interpreted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum InformationModel {
    /// The stored matrix is se(2) Lie-algebra information in `(x, y, theta)` order:
    /// `Omega_p = 4 B Omega_s B^T` (eq. 91). The default: it reproduces Table I.
    Se2,
    /// The stored matrix is information of the Euclidean error vector `(t, theta)`, converted by
    /// eq. 86 at the measurement's heading.
    Euclidean,
}

impl InformationModel {
    /// The CLI name.
    pub fn name(&self) -> &'static str {
        match self {
            InformationModel::Se2 => "se2",
            InformationModel::Euclidean => "euclidean",
        }
    }

    /// The PUDQ-tangent information `Omega_p` of an edge.
    pub fn pudq_information(&self, info: &Matrix3<f64>, measurement: &Pose2) -> Matrix3<f64> {
        match self {
            InformationModel::Se2 => se2_to_pudq_info(info),
            // M_p(theta) is invertible for |theta| <= pi, where every wrapped heading lies.
            InformationModel::Euclidean => {
                euclidean_to_pudq_info(info, pudq::wrap_angle(measurement.theta))
                    .unwrap_or_else(|| se2_to_pudq_info(info))
            }
        }
    }
}

/// Flops of one Cholesky factorization above which [`Preconditioner::Auto`] takes the multigrid
/// (shared with LM-SE2's linear solver; the measured crossover is documented there).
pub use posegraph::sparse::AUTO_MAX_FACTOR_FLOPS;

/// Preconditioner of the tCG inner solver.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Preconditioner {
    /// [`Preconditioner::Cholesky`] when one factorization costs at most [`AUTO_MAX_FACTOR_FLOPS`]
    /// and there are fewer than [`posegraph::sparse::ND_MIN_BLOCKS`] free poses, else
    /// [`Preconditioner::Amg`]: the faster of the two on every map measured (see README).
    Auto,
    /// None: the paper's unpreconditioned tCG.
    None,
    /// Inverse of the 3x3 diagonal blocks of the Gauss-Newton matrix.
    Jacobi,
    /// Sparse Cholesky factorization of the Gauss-Newton matrix (faer), refactored each iteration.
    Cholesky,
    /// One smoothed-aggregation multigrid V-cycle ([`posegraph::amg`]) of the Gauss-Newton matrix,
    /// with the map's rigid motions as near-null space; its values are recomputed each iteration,
    /// and [`solve`] renumbers the problem for memory locality ([`PudqPgo::in_bandwidth_order`])
    /// (the fastest choice at 10^6 poses, measured; see README).
    Amg,
}

impl Preconditioner {
    /// The CLI name.
    pub fn name(&self) -> &'static str {
        match self {
            Preconditioner::Auto => "auto",
            Preconditioner::None => "none",
            Preconditioner::Jacobi => "jacobi",
            Preconditioner::Cholesky => "cholesky",
            Preconditioner::Amg => "amg",
        }
    }
}

/// The most tCG steps a subproblem may take with a lagged factor before the next point gets a fresh
/// factorization (see `PudqPgo::build_cholesky`).
pub const LAG_MAX_INNER: usize = 2;

/// The multigrid hierarchy is kept (not recomputed at the new point) while no pose has rotated by
/// more than this (radians) since the point it was computed at: at the end of a solve, where the
/// map no longer moves. (The cost's change does not tell: a bending of the whole map moves poses by
/// 6.5e-4 rad for 4.6e-8 of the cost at 10^6 poses, and a hierarchy kept across it took 15 tCG
/// steps for a step that barely lowered the gradient.) See docs/large-maps.md, session 19.
pub const AMG_KEEP_MAX_ROTATION: f64 = 1e-4;

/// Settings of PUDQ-RTR: the trust-region parameters (paper defaults) and the modelling choices.
#[derive(Clone, Debug, PartialEq)]
pub struct PgoSettings {
    /// RTR / tCG parameters; defaults are the paper's (`eps_g = 1e-2`, `Delta_0 = 100`,
    /// `Delta_bar = 1e6`, `rho' = 1e-2`, `kappa = 0.05`, `theta = 0.25`), with tCG's finishing
    /// target on ([`rtr::Settings::tcg_finish`]; measured in docs/large-maps.md, session 19).
    pub rtr: rtr::Settings,
    /// Information reading. Default: [`InformationModel::Se2`].
    pub information: InformationModel,
    /// tCG preconditioner. Default: [`Preconditioner::Auto`] (the faster of Cholesky and the
    /// multigrid, measured; see README).
    pub preconditioner: Preconditioner,
    /// Scale the absolute RTR settings to the data ([`rtr::DataScale`] from the graph), so that
    /// multiplying every information matrix by a constant gives the same estimate. Default true (a
    /// no-op on every published trial). Ignored when `rtr.data_scale` is set.
    pub scale_tolerances: bool,
    /// Which estimate judges the data's scale. Default [`posegraph::ScaleReference::Chordal`]; pass
    /// `Start` when the initial estimate is the chordal initialization.
    pub scale_reference: posegraph::ScaleReference,
    /// The multigrid hierarchy of [`Preconditioner::Amg`].
    pub amg: AmgSettings,
}

impl Default for PgoSettings {
    fn default() -> Self {
        PgoSettings {
            rtr: rtr::Settings {
                tcg_finish: true,
                ..Default::default()
            },
            information: InformationModel::Se2,
            preconditioner: Preconditioner::Auto,
            scale_tolerances: true,
            scale_reference: posegraph::ScaleReference::Chordal,
            amg: AmgSettings::default(),
        }
    }
}

/// Errors of PUDQ-RTR (not converging is a status in the report, not an error).
#[derive(Debug, Error)]
pub enum PgoError {
    /// The graph cannot be solved (empty, disconnected, ...).
    #[error(transparent)]
    Graph(#[from] GraphError),
    /// Invalid settings.
    #[error(transparent)]
    Settings(#[from] rtr::SettingsError),
    /// An initial estimate of the wrong length or with non-finite poses.
    #[error("invalid initial estimate: {0}")]
    BadInitialEstimate(String),
}

/// One edge's data: endpoints, inverse measurement and PUDQ-tangent information.
#[derive(Clone, Debug)]
struct EdgeData {
    i: usize,
    j: usize,
    z_inv: Pudq,
    omega: Matrix3<f64>,
}

/// The PUDQ PGO problem (cost, gradient, Gauss-Newton Hessian, preconditioners) for [`rtr`].
pub struct PudqPgo {
    /// Position of each graph vertex in the problem's points, when [`PudqPgo::in_bandwidth_order`]
    /// renumbered them.
    order: Option<posegraph::sparse::Renumbering>,
    edges: Vec<EdgeData>,
    /// Optimization-variable index of each vertex (`None` for the anchor).
    free: Vec<Option<usize>>,
    num_free: usize,
    preconditioner: Preconditioner,
    /// The linearization at the current point, or at the last trial point while `displaced`.
    lin: Linearization,
    /// Whether `lin` holds the trial point's linearization ([`rtr::Problem::trial`]), which
    /// replaced the current point's: a rejected step linearizes the current point again (the same
    /// numbers), so one set of edge Jacobians is kept instead of two (at 10^6 poses 290 MB).
    displaced: bool,
    pattern: Option<BlockPattern<3>>,
    edge_slots: Vec<Option<(usize, bool)>>,
    values: Option<BlockValues<3>>,
    factor: Option<SpdFactor>,
    jacobi: Vec<Matrix3<f64>>,
    /// Number of times the Cholesky factorization failed and Jacobi was used instead.
    pub cholesky_failures: usize,
    /// Numeric factorizations done.
    pub factorizations: usize,
    /// Whether the last subproblem ended inside the trust region within
    /// [`LAG_MAX_INNER`] tCG steps (the iterates have settled).
    settled: bool,
    /// Whether the factor (or the multigrid hierarchy) is of the current point's Gauss-Newton
    /// matrix.
    factor_current: bool,
    /// Whether the multigrid's finest matrix is the current point's Gauss-Newton matrix (a fresh
    /// hierarchy, or a kept one refreshed).
    amg_fine_current: bool,
    amg: Option<Amg<3>>,
    /// Settings of the multigrid hierarchy.
    pub amg_settings: AmgSettings,
    /// The slots of the multigrid's finest matrix.
    amg_slots: Option<AmgSlots>,
    /// The rotations `(x0, x1)` of the point the hierarchy was computed at.
    amg_rotations: Vec<[f64; 2]>,
}

/// What the model at one point keeps: the tangent-basis Jacobians of every edge or, for the
/// multigrid, the Gauss-Newton matrix they make, assembled as they are computed, and the near-null
/// space (the global rigid motions in each free vertex's tangent basis).
#[derive(Default)]
struct Linearization {
    jac_i: Vec<Matrix3<f64>>,
    jac_j: Vec<Matrix3<f64>>,
    /// With the multigrid, the Gauss-Newton matrix (eqs. 119-121), on the pattern of
    /// [`PudqPgo::amg_slots`], instead of the Jacobians: at 10^6 poses no 290 MB of Jacobians are
    /// written and read back to assemble it. Once a hierarchy takes it ([`PudqPgo::build_amg`]),
    /// this holds the hierarchy's previous matrix, a buffer for the next point.
    gauss_newton: Option<SymBsr<3>>,
    rigid: Vec<Matrix3<f64>>,
    /// The rotation part `(x0, x1) = (cos, sin)` of each vertex's half angle (multigrid only).
    rotations: Vec<[f64; 2]>,
}

/// Where a block of [`PudqPgo::gauss_newton_blocks`] goes: the diagonal of a free vertex, or the
/// `(i, j)` block of an edge.
#[derive(Clone, Copy)]
enum GaussNewtonBlock {
    Diagonal(usize),
    Edge(usize),
}

/// Where the Gauss-Newton blocks of the edges between free vertices go in the multigrid's finest
/// matrix (a free vertex's diagonal block is its own row's).
struct AmgSlots {
    edge: EdgeSlots,
    /// Per edge, whether it is the first to write its slot (parallel edges share them), so that
    /// the assembly sets it instead of clearing the whole matrix first.
    first: Vec<bool>,
}

impl AmgSlots {
    fn new(lower_blocks: usize, edge: EdgeSlots) -> Self {
        let mut claimed = vec![false; lower_blocks];
        let first = (edge.iter())
            .map(|e| match *e {
                Some(Slot::Lower(k) | Slot::Upper(k)) => !std::mem::replace(&mut claimed[k], true),
                // A self-loop's block adds to the vertex's own, cleared first.
                Some(Slot::Diagonal(_)) | None => false,
            })
            .collect();
        AmgSlots { edge, first }
    }
}

impl PudqPgo {
    /// Builds the problem for `graph` with the given information reading and preconditioner.
    pub fn new(
        graph: &PoseGraph,
        information: InformationModel,
        preconditioner: Preconditioner,
    ) -> Result<Self, PgoError> {
        graph.check_solvable("graph")?;
        let n = graph.num_vertices();
        let free: Vec<Option<usize>> = (0..n).map(|v| graph.free_index(v)).collect();
        let edges: Vec<EdgeData> = graph
            .edges
            .iter()
            .map(|e| EdgeData {
                i: e.i,
                j: e.j,
                z_inv: Pudq::from_pose(&e.measurement).inverse(),
                omega: information.pudq_information(&e.information, &e.measurement),
            })
            .collect();
        let m = edges.len();
        // Auto needs the pattern's symbolic analysis to know a factorization's cost, except from
        // ND_MIN_BLOCKS free poses, where it takes the multigrid without one.
        let wants_pattern = match preconditioner {
            Preconditioner::Cholesky => true,
            Preconditioner::Auto => n <= posegraph::sparse::ND_MIN_BLOCKS,
            _ => false,
        };
        let pattern = if wants_pattern && n > 1 {
            let mut b = BlockPatternBuilder::<3>::new(n - 1);
            let slots: Vec<_> = edges
                .iter()
                .map(|e| match (free[e.i], free[e.j]) {
                    (Some(a), Some(c)) => Some(b.push_off_diagonal(a, c)),
                    _ => None,
                })
                .collect();
            Some((b.build().map_err(GraphError::LinearAlgebra)?, slots))
        } else {
            None
        };
        let preconditioner = match preconditioner {
            Preconditioner::Auto
                if wants_pattern
                    && pattern
                        .as_ref()
                        .is_none_or(|(p, _)| p.factor_flops() <= AUTO_MAX_FACTOR_FLOPS) =>
            {
                Preconditioner::Cholesky
            }
            Preconditioner::Auto => Preconditioner::Amg,
            p => p,
        };
        let (pattern, edge_slots) = match pattern {
            Some((p, slots)) if preconditioner == Preconditioner::Cholesky => (Some(p), slots),
            _ => (None, vec![None; m]),
        };
        let values = pattern.as_ref().map(|p| p.values());
        Ok(PudqPgo {
            order: None,
            edges,
            num_free: n - 1,
            free,
            preconditioner,
            lin: Linearization::default(),
            displaced: false,
            pattern,
            edge_slots,
            values,
            factor: None,
            jacobi: Vec::new(),
            cholesky_failures: 0,
            factorizations: 0,
            settled: false,
            factor_current: false,
            amg_fine_current: false,
            amg: None,
            amg_settings: AmgSettings::default(),
            amg_slots: None,
            amg_rotations: Vec::new(),
        })
    }

    /// The tangent residuals `e_ij = Log_1(z_ij^-1 (+) x_i^-1 (+) x_j)` (eq. 11) at `x`.
    pub fn residuals(&self, x: &[Pudq]) -> Vec<Vector3<f64>> {
        self.edges
            .iter()
            .map(|e| e.z_inv.compose(&x[e.i].inverse()).compose(&x[e.j]).log())
            .collect()
    }

    /// The PUDQ-tangent information matrices of the edges.
    pub fn informations(&self) -> Vec<Matrix3<f64>> {
        self.edges.iter().map(|e| e.omega).collect()
    }

    /// Residual and the tangent-basis Jacobians `(A_ij E_i, B_ij E_j)` of one edge (App. H by the
    /// chain rule): with `a = z^-1 (+) x_i^-1`, `r = Q_L(a) x_j = Q_L(z^-1) Q_R(x_j) D x_i`,
    /// `D = diag(1, -1, -1, -1)` (the inverse), and `d e / d r` = [`Pudq::log_jacobian`].
    fn edge_linearization(e: &EdgeData, x: &[Pudq]) -> (Vector3<f64>, Matrix3<f64>, Matrix3<f64>) {
        let (xi, xj) = (&x[e.i], &x[e.j]);
        let a = e.z_inv.compose(&xi.inverse());
        let r = a.compose(xj);
        let (log, jl) = r.log_with_jacobian();
        // `D` negates columns 1-3; the products with `D` and `E_x` skip only zero terms, so these
        // are the dense products' numbers.
        let mut dr_dxi = e.z_inv.q_left() * xj.q_right();
        for c in 1..4 {
            dr_dxi.column_mut(c).neg_mut();
        }
        let ja = xi.mul_tangent_basis(&(jl * dr_dxi));
        let jb = xj.mul_tangent_basis(&(jl * a.q_left()));
        (log, ja, jb)
    }

    /// The problem with its vertices renumbered in [`posegraph::sparse::bandwidth_ordering`] of the
    /// graph and its edges sorted by their endpoints, so that the per-edge loops and the multigrid's
    /// sweeps read poses and vector blocks near the ones they write (in a map's pose order a loop
    /// closure reaches megabytes away). [`solve`] applies it with the multigrid; measured there at
    /// 10^6 poses: solve 116 s in pose order, 107 s with only the multigrid's rows renumbered, 87.5 s
    /// with the whole problem. Its points are then in that order ([`PudqPgo::to_problem_order`],
    /// [`PudqPgo::to_graph_order`]). Unchanged with the Cholesky preconditioner, whose pattern is
    /// built in the graph's order.
    pub fn in_bandwidth_order(mut self) -> Self {
        if self.pattern.is_some() || self.order.is_some() {
            return self;
        }
        let pairs: Vec<(usize, usize)> = self.edges.iter().map(|e| (e.i, e.j)).collect();
        let order = posegraph::sparse::Renumbering::bandwidth(&self.free, &pairs);
        self.free = order.free.clone();
        self.edges = (order.edge_order(&pairs).into_iter())
            .map(|k| {
                let e = &self.edges[k];
                EdgeData {
                    i: order.at[e.i],
                    j: order.at[e.j],
                    ..e.clone()
                }
            })
            .collect();
        self.order = Some(order);
        self
    }

    /// A point in graph vertex order as this problem's point.
    pub fn to_problem_order(&self, x: &[Pudq]) -> Vec<Pudq> {
        self.order
            .as_ref()
            .map_or_else(|| x.to_vec(), |o| o.to_new(x))
    }

    /// A point of this problem in graph vertex order.
    pub fn to_graph_order(&self, y: &[Pudq]) -> Vec<Pudq> {
        self.order
            .as_ref()
            .map_or_else(|| y.to_vec(), |o| o.to_old(y))
    }

    fn tangent_index(&self, v: usize) -> Option<usize> {
        self.free[v].map(|f| 3 * f)
    }

    /// [`PudqPgo::linearize_into`] the problem's own linearization.
    fn linearize_in_place(&mut self, x: &[Pudq], grad: &mut [f64]) -> f64 {
        if self.preconditioner == Preconditioner::Amg && self.amg_slots.is_none() {
            let (a, edge) = SymBsr::edge_pattern(
                self.num_free,
                (self.edges.iter()).map(|e| Some((self.free[e.i]?, self.free[e.j]?))),
            );
            self.amg_slots = Some(AmgSlots::new(a.lower_blocks(), edge));
            self.lin.gauss_newton = Some(a);
        }
        let mut lin = std::mem::take(&mut self.lin);
        let f = self.linearize_into(x, grad, &mut lin);
        self.lin = lin;
        f
    }

    /// The cost at `x` (the same sum as [`rtr::Problem::cost`], bit for bit), its gradient into
    /// `grad`, and the Jacobians or the multigrid's Gauss-Newton matrix (and rigid motions) into
    /// `lin`, reusing its allocations.
    fn linearize_into(&self, x: &[Pudq], grad: &mut [f64], lin: &mut Linearization) -> f64 {
        grad.iter_mut().for_each(|g| *g = 0.0);
        let m = self.edges.len();
        let mut assembled = lin.gauss_newton.as_mut().zip(self.amg_slots.as_ref());
        if let Some((a, _)) = assembled.as_mut() {
            a.clear_diagonal();
        } else {
            lin.jac_i.resize(m, Matrix3::zeros());
            lin.jac_j.resize(m, Matrix3::zeros());
        }
        let mut f = rtr::CompensatedSum::default();
        for (k, e) in self.edges.iter().enumerate() {
            let (r, ja, jb) = Self::edge_linearization(e, x);
            let w = e.omega * r;
            f.add(0.5 * r.dot(&w));
            // Riemannian gradient (eqs. 92, 94-95) in the tangent basis.
            add3(grad, self.tangent_index(e.i), &(ja.transpose() * w));
            add3(grad, self.tangent_index(e.j), &(jb.transpose() * w));
            match assembled.as_mut() {
                Some((a, slots)) => self.edge_gauss_newton(k, e, &ja, &jb, &mut |at, block| {
                    add_to_amg_matrix(a, slots, at, block)
                }),
                None => {
                    lin.jac_i[k] = ja;
                    lin.jac_j[k] = jb;
                }
            }
        }
        lin.rigid.clear();
        lin.rotations.clear();
        if self.preconditioner == Preconditioner::Amg {
            lin.rotations.extend(x.iter().map(|p| [p.0[0], p.0[1]]));
            // d/de (Exp_1(e) (+) x_v) = Q_R(x_v) E_1: the global left action leaves every residual
            // unchanged, so these are the Gauss-Newton matrix's null vectors (up to the anchor).
            let e1 = Pudq::identity().tangent_basis();
            lin.rigid.extend(
                (0..self.free.len())
                    .filter(|&v| self.free[v].is_some())
                    .map(|v| x[v].tangent_basis().transpose() * x[v].q_right() * e1),
            );
        }
        f.value()
    }
}

/// Adds an edge's Gauss-Newton `block` to the multigrid's matrix `a`, whose diagonal was cleared
/// before the first edge: each edge block is set at its slot's first write (as `0 + block`, what
/// clearing and adding gives), a pass over the matrix fewer than clearing it (at 10^6 poses 150 MB).
fn add_to_amg_matrix(
    a: &mut SymBsr<3>,
    slots: &AmgSlots,
    at: GaussNewtonBlock,
    block: &Matrix3<f64>,
) {
    match at {
        GaussNewtonBlock::Diagonal(f) => a.add_diagonal(f, block),
        GaussNewtonBlock::Edge(k) => {
            let slot = slots.edge[k].expect("an edge between free vertices");
            if slots.first[k] {
                a.set_pair(slot, &(Matrix3::zeros() + block));
            } else {
                a.add_pair(slot, block);
            }
        }
    }
}

fn add3(out: &mut [f64], at: Option<usize>, v: &Vector3<f64>) {
    if let Some(k) = at {
        out[k] += v[0];
        out[k + 1] += v[1];
        out[k + 2] += v[2];
    }
}

fn get3(v: &[f64], at: Option<usize>) -> Vector3<f64> {
    match at {
        Some(k) => Vector3::new(v[k], v[k + 1], v[k + 2]),
        None => Vector3::zeros(),
    }
}

impl rtr::Problem for PudqPgo {
    type Point = Vec<Pudq>;

    fn tangent_len(&self) -> usize {
        3 * self.num_free
    }

    fn cost(&mut self, x: &Vec<Pudq>) -> f64 {
        self.edges
            .iter()
            .map(|e| {
                let r = e.z_inv.compose(&x[e.i].inverse()).compose(&x[e.j]).log();
                0.5 * r.dot(&(e.omega * r))
            })
            .sum::<rtr::CompensatedSum>()
            .value()
    }

    fn linearize(&mut self, x: &Vec<Pudq>, grad: &mut [f64]) -> f64 {
        let f = self.linearize_in_place(x, grad);
        self.displaced = false;
        self.factor_current = false;
        self.amg_fine_current = false;
        f
    }

    fn trial(&mut self, x: &Vec<Pudq>, grad: &mut [f64]) -> (f64, bool) {
        let f = self.linearize_in_place(x, grad);
        self.displaced = true;
        (f, true)
    }

    fn accept_trial(&mut self) {
        self.displaced = false;
        self.factor_current = false;
        self.amg_fine_current = false;
    }

    fn subproblem_solved(&mut self, stop: rtr::TcgStop, inner: usize) {
        self.settled = !stop.on_boundary() && inner <= LAG_MAX_INNER;
    }

    fn step_rejected(&mut self, x: &Vec<Pudq>) {
        if self.displaced {
            // The model at the current point again (its gradient is the solver's already).
            self.linearize_in_place(x, &mut vec![0.0; 3 * self.num_free]);
            self.displaced = false;
        }
        // A lagged factor or kept hierarchy may be why the step failed (near the solution the model
        // decrease is close to the cost's rounding, and an inexact step does not resolve it): factor
        // this point, or compute its hierarchy.
        if self.factor_current {
            return;
        }
        match self.preconditioner {
            Preconditioner::Cholesky => {
                self.settled = false;
                self.build_cholesky();
            }
            Preconditioner::Amg => {
                // No record of the hierarchy's point: `build_amg` computes a fresh one.
                self.amg_rotations.clear();
                self.build_amg();
            }
            _ => {}
        }
    }

    fn prepare_model(&mut self) {
        match self.preconditioner {
            // `new` resolves Auto.
            Preconditioner::None | Preconditioner::Auto => {}
            Preconditioner::Jacobi => self.build_jacobi(),
            Preconditioner::Cholesky => self.build_cholesky(),
            Preconditioner::Amg => self.build_amg(),
        }
    }

    fn hess_vec(&self, v: &[f64], out: &mut [f64]) {
        // With the multigrid the Gauss-Newton matrix (eqs. 119-121) is assembled: one pass over
        // its stored blocks reads 216 MB at 10^6 poses, where the matrix-free product reads every
        // edge's Jacobians and weight, 430 MB (in one process 33.6 against 65.9 ms).
        if let Some(a) = self.amg_model_matrix() {
            return a.mul_vec_symmetric(v, out);
        }
        // Riemannian Gauss-Newton operator (eqs. 119-121), matrix-free.
        out.iter_mut().for_each(|o| *o = 0.0);
        for (k, e) in self.edges.iter().enumerate() {
            let (ti, tj) = (self.tangent_index(e.i), self.tangent_index(e.j));
            let (ja, jb) = (&self.lin.jac_i[k], &self.lin.jac_j[k]);
            let u = ja * get3(v, ti) + jb * get3(v, tj);
            let w = e.omega * u;
            add3(out, ti, &(ja.transpose() * w));
            add3(out, tj, &(jb.transpose() * w));
        }
    }

    fn hess_vec_dot(&self, v: &[f64], out: &mut [f64]) -> f64 {
        match self.amg_model_matrix() {
            Some(a) => a.mul_vec_symmetric_dot(v, out),
            None => {
                self.hess_vec(v, out);
                rtr::dot(v, out)
            }
        }
    }

    fn precondition(&self, r: &[f64], out: &mut [f64]) {
        match (&self.preconditioner, &self.factor, &self.amg) {
            (Preconditioner::Cholesky, Some(f), _) if f.is_valid() => {
                out.copy_from_slice(r);
                f.solve_one_in_place(out);
            }
            (Preconditioner::None, _, _) => out.copy_from_slice(r),
            (Preconditioner::Amg, _, Some(h)) => h.vcycle(r, out),
            // Jacobi, or Cholesky / AMG that failed at this point.
            _ => {
                for (b, m) in self.jacobi.iter().enumerate() {
                    let y = m * Vector3::new(r[3 * b], r[3 * b + 1], r[3 * b + 2]);
                    out[3 * b..3 * b + 3].copy_from_slice(y.as_slice());
                }
            }
        }
    }

    fn retract(&self, x: &Vec<Pudq>, v: &[f64]) -> Vec<Pudq> {
        x.iter()
            .enumerate()
            .map(|(k, xk)| match self.tangent_index(k) {
                Some(t) => xk.retract(&Vector3::new(v[t], v[t + 1], v[t + 2])),
                None => *xk,
            })
            .collect()
    }
}

impl PudqPgo {
    /// The 3x3 diagonal blocks of the Gauss-Newton matrix, per free vertex.
    fn diagonal_blocks(&self) -> Vec<Matrix3<f64>> {
        if let Some(a) = self.amg_model_matrix() {
            return (0..self.num_free).map(|f| *a.diagonal(f)).collect();
        }
        let mut d = vec![Matrix3::zeros(); self.num_free];
        self.gauss_newton_blocks(|at, m| {
            if let GaussNewtonBlock::Diagonal(f) = at {
                d[f] += m;
            }
        });
        d
    }

    fn build_jacobi(&mut self) {
        self.jacobi = self
            .diagonal_blocks()
            .into_iter()
            .map(|m| {
                // Cholesky inverse; a (numerically) singular block falls back to a scaled identity.
                nalgebra::Cholesky::new(m)
                    .map(|c| c.inverse())
                    .unwrap_or_else(|| Matrix3::identity() / m.trace().abs().max(1.0))
            })
            .collect();
    }

    /// Calls `add` with the Gauss-Newton blocks `A^T Omega A`, `B^T Omega B` and `A^T Omega B` of
    /// every edge (eqs. 119-121), in that order; the off-diagonal block only for an edge between
    /// two free vertices.
    fn gauss_newton_blocks(&self, mut add: impl FnMut(GaussNewtonBlock, &Matrix3<f64>)) {
        for (k, e) in self.edges.iter().enumerate() {
            let (ja, jb) = (&self.lin.jac_i[k], &self.lin.jac_j[k]);
            self.edge_gauss_newton(k, e, ja, jb, &mut add);
        }
    }

    /// [`PudqPgo::gauss_newton_blocks`] of edge `k`, `e`, from its Jacobians.
    #[inline(always)]
    fn edge_gauss_newton(
        &self,
        k: usize,
        e: &EdgeData,
        ja: &Matrix3<f64>,
        jb: &Matrix3<f64>,
        add: &mut impl FnMut(GaussNewtonBlock, &Matrix3<f64>),
    ) {
        let oa = e.omega * ja;
        let ob = e.omega * jb;
        let (fi, fj) = (self.free[e.i], self.free[e.j]);
        if let Some(f) = fi {
            add(GaussNewtonBlock::Diagonal(f), &(ja.transpose() * oa));
        }
        if let Some(f) = fj {
            add(GaussNewtonBlock::Diagonal(f), &(jb.transpose() * ob));
        }
        if fi.is_some() && fj.is_some() {
            add(GaussNewtonBlock::Edge(k), &(ja.transpose() * ob));
        }
    }

    /// Recomputes the multigrid hierarchy at the current point (its structure, built at the first
    /// point, is kept: [`Amg::rebuild_in_place`]). A lagged hierarchy is a poor preconditioner,
    /// because the near-null space moves with the poses (measured at 10^5: 172 instead of 60 tCG
    /// steps with the first point's prolongators; at 10^6 stale coarse levels on boundary steps
    /// give rho -1.5 and the radius collapses), except once the map has stopped moving: the
    /// hierarchy is kept while no pose has rotated by more than [`AMG_KEEP_MAX_ROTATION`] since its
    /// point. A kept hierarchy's finest matrix and smoother are made the current point's
    /// ([`Amg::refresh_finest`]: 0.1 s at 10^6), so that the Hessian products are by the assembled
    /// matrix there as well.
    fn build_amg(&mut self) {
        // |sin(half-angle change)| of each pose: the double cover's sign does not matter.
        let half = (0.5 * AMG_KEEP_MAX_ROTATION).sin();
        let unmoved = self.amg_rotations.len() == self.lin.rotations.len()
            && (self.amg_rotations.iter().zip(&self.lin.rotations))
                .all(|(a, b)| (a[0] * b[1] - a[1] * b[0]).abs() <= half);
        // The linearization's matrix is swapped into the hierarchy, whose previous finest matrix
        // becomes the buffer for the next point. After a failure the hierarchy gives it back
        // (a failed refresh leaves a fresh hierarchy to be made below).
        let gauss_newton = self.lin.gauss_newton.as_mut().expect("linearized");
        let take_current = |a: &mut SymBsr<3>| std::mem::swap(a, gauss_newton);
        if unmoved && let Some(mut h) = self.amg.take() {
            if h.refresh_finest(take_current).is_ok() {
                self.amg = Some(h);
                self.amg_fine_current = true;
                return;
            }
            self.lin.gauss_newton = Some(h.into_matrix());
        }
        self.factorizations += 1;
        self.factor_current = true;
        self.amg_fine_current = true;
        self.amg_rotations.clone_from(&self.lin.rotations);
        let rigid = std::mem::take(&mut self.lin.rigid);
        let gauss_newton = self.lin.gauss_newton.as_mut().expect("linearized");
        let built = match self.amg.take() {
            Some(mut h) => match h.rebuild_in_place(|a| std::mem::swap(a, gauss_newton), rigid) {
                Ok(()) => Ok(h),
                Err(e) => {
                    self.lin.gauss_newton = Some(h.into_matrix());
                    Err(e)
                }
            },
            None => Amg::new(gauss_newton.clone(), rigid, self.amg_settings),
        };
        match built {
            Ok(h) => self.amg = Some(h),
            Err(_) => {
                // The hierarchy is made again next time; until then the products are by the
                // linearization's matrix.
                self.amg = None;
                self.cholesky_failures += 1;
                self.build_jacobi();
            }
        }
    }

    /// The current model's Gauss-Newton matrix with the multigrid: the hierarchy's finest while it
    /// is this point's, else the linearization's.
    fn amg_model_matrix(&self) -> Option<&SymBsr<3>> {
        match &self.amg {
            Some(h) if self.amg_fine_current && !self.displaced => Some(h.matrix()),
            _ => self.lin.gauss_newton.as_ref(),
        }
    }

    /// The factorization is lagged once the iterates settle: while the last subproblem ended inside
    /// the trust region within [`LAG_MAX_INNER`] tCG steps (with an exact factor tCG ends after its
    /// first step), the factor of an earlier point stays the preconditioner (still symmetric
    /// positive definite, only less exact); otherwise the Gauss-Newton matrix of the current point is
    /// factored. Far from the solution steps end on the trust-region boundary, measured in the
    /// preconditioner's norm, and a stale factor there distorts the region (measured: 84 instead of
    /// 24 iterations on city10000_5), so the lag is used only near convergence.
    fn build_cholesky(&mut self) {
        if self.settled && self.factor.as_ref().is_some_and(|f| f.is_valid()) {
            return;
        }
        let (Some(pattern), Some(mut values)) = (self.pattern.as_ref(), self.values.take()) else {
            return;
        };
        values.clear();
        self.gauss_newton_blocks(|at, block| match at {
            GaussNewtonBlock::Diagonal(f) => values.add(pattern.diagonal(f), block),
            GaussNewtonBlock::Edge(k) => {
                let (slot, transposed) = self.edge_slots[k].expect("an edge between free vertices");
                values.add(
                    slot,
                    &if transposed {
                        block.transpose()
                    } else {
                        *block
                    },
                );
            }
        });
        let result = match &mut self.factor {
            Some(f) => pattern.refactor(&values, f),
            None => pattern.factor(&values).map(|f| self.factor = Some(f)),
        };
        self.values = Some(values);
        self.factorizations += 1;
        self.factor_current = true;
        if result.is_err() {
            self.cholesky_failures += 1;
            self.build_jacobi();
        }
    }

    /// The preconditioner in use ([`Preconditioner::Auto`] resolved).
    pub fn preconditioner(&self) -> Preconditioner {
        self.preconditioner
    }

    /// Block rows and stored blocks of each level of the last multigrid hierarchy, finest first.
    pub fn amg_levels(&self) -> Option<Vec<(usize, usize)>> {
        self.amg.as_ref().map(Amg::level_sizes)
    }

    /// Entries and flops ([`BlockPattern::factor_flops`]) of the Cholesky factor, when the
    /// preconditioner has one.
    pub fn factor_size(&self) -> Option<(usize, f64)> {
        self.pattern
            .as_ref()
            .map(|p| (p.factor_nnz(), p.factor_flops()))
    }

    /// The Gauss-Newton matrix assembled as a sparse (lower-triangular) matrix in the tangent basis,
    /// at the last linearized point; requires the Cholesky preconditioner's pattern.
    pub fn gauss_newton_matrix(&self) -> Option<faer::sparse::SparseColMat<usize, f64>> {
        Some(self.pattern.as_ref()?.matrix(self.values.as_ref()?))
    }
}

/// Result of a PUDQ-RTR run.
#[derive(Clone, Debug)]
pub struct PgoResult {
    /// The estimate, as planar poses in the graph's vertex order.
    pub poses: Vec<Pose2>,
    /// The trust-region report (iterations, costs, gradient norms, stop reason, timing).
    pub report: rtr::Report<Vec<Pudq>>,
    /// The preconditioner used ([`Preconditioner::Auto`] resolved).
    pub preconditioner: Preconditioner,
    /// Outer iterations at which the Cholesky preconditioner failed and Jacobi was used.
    pub cholesky_failures: usize,
    /// Numeric factorizations of the Gauss-Newton matrix (the preconditioner is lagged); with
    /// [`Preconditioner::Amg`], hierarchies built.
    pub factorizations: usize,
    /// Entries and flops of one factorization ([`PudqPgo::factor_size`]), with the Cholesky
    /// preconditioner.
    pub factor_size: Option<(usize, f64)>,
    /// Block rows and stored blocks per level of the last multigrid hierarchy, with
    /// [`Preconditioner::Amg`].
    pub amg_levels: Option<Vec<(usize, usize)>>,
    /// Seconds spent building the problem (information conversion, sparsity pattern, symbolic
    /// factorization) before the first iteration.
    pub setup_time_s: f64,
    /// Total seconds: setup plus the trust-region iterations.
    pub time_s: f64,
}

/// The PUDQ PGO objective (eq. 10, `1/2 sum e^T Omega_p e`) of `poses` under an information reading:
/// with [`InformationModel::Se2`], GTSAM's `BetweenFactor<Pose2>` cost of the same poses.
pub fn objective(
    graph: &PoseGraph,
    poses: &[Pose2],
    information: InformationModel,
) -> Result<f64, PgoError> {
    let mut p = PudqPgo::new(graph, information, Preconditioner::None)?;
    let x: Vec<Pudq> = poses.iter().map(Pudq::from_pose).collect();
    Ok(rtr::Problem::cost(&mut p, &x))
}

/// Runs PUDQ-RTR (Algorithm 1) on `graph` from the initial poses `init`.
pub fn solve(
    graph: &PoseGraph,
    init: &[Pose2],
    settings: &PgoSettings,
    observer: &mut dyn rtr::Observer,
) -> Result<PgoResult, PgoError> {
    settings.rtr.validate()?;
    if init.len() != graph.num_vertices() {
        return Err(PgoError::BadInitialEstimate(format!(
            "{} poses for {} vertices",
            init.len(),
            graph.num_vertices()
        )));
    }
    if let Some(k) = init.iter().position(|p| !p.is_finite()) {
        return Err(PgoError::BadInitialEstimate(format!(
            "pose of vertex {} is not finite",
            graph.vertices[k].id
        )));
    }
    let start = std::time::Instant::now();
    let mut problem = PudqPgo::new(graph, settings.information, settings.preconditioner)?;
    if problem.preconditioner == Preconditioner::Amg {
        problem = problem.in_bandwidth_order();
    }
    problem.amg_settings = settings.amg;
    let setup_time_s = start.elapsed().as_secs_f64();
    let to_problem = |poses: &[Pose2], p: &PudqPgo| {
        p.to_problem_order(&poses.iter().map(Pudq::from_pose).collect::<Vec<_>>())
    };
    let x0 = to_problem(init, &problem);
    let mut rs = settings.rtr.clone();
    if settings.scale_tolerances && rs.data_scale.is_none() {
        let reference = to_problem(&settings.scale_reference.poses(graph, init), &problem);
        rs.data_scale = Some(graph.data_scale(rtr::Problem::cost(&mut problem, &reference)));
    }
    let mut report = rtr::solve(&mut problem, x0, &rs, observer)?;
    report.x = problem.to_graph_order(&report.x);
    let poses = report.x.iter().map(Pudq::to_pose).collect();
    Ok(PgoResult {
        poses,
        report,
        preconditioner: problem.preconditioner,
        cholesky_failures: problem.cholesky_failures,
        factorizations: problem.factorizations,
        factor_size: problem.factor_size(),
        amg_levels: problem.amg_levels(),
        setup_time_s,
        time_s: start.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests;
