//! Pose-graph types: vertices with ids and poses, edges with relative measurements and 3x3 information.

use crate::error::GraphError;
use nalgebra::Matrix3;
use pudq::Pose2;
use std::collections::BTreeMap;

/// A vertex: its id in the file and its pose.
#[derive(Clone, Debug, PartialEq)]
pub struct Vertex {
    /// The id as written in the file (ids may be non-contiguous).
    pub id: i64,
    /// The pose (for a noisy input file: the initial guess it carries).
    pub pose: Pose2,
    /// `true` when a `VERTEX` line declared the vertex; `false` when only edges name it (an edge-only
    /// file, as CSAIL or KITTI in SE-Sync's data). An implied vertex's `pose` is a placeholder
    /// (identity): it is not an initial guess and is not written back.
    pub declared: bool,
}

impl Vertex {
    /// A declared vertex.
    pub fn new(id: i64, pose: Pose2) -> Self {
        Vertex {
            id,
            pose,
            declared: true,
        }
    }
}

/// An edge `(i, j)`: the measurement of `x_j` in the frame of `x_i`, `z_ij = x_i^-1 x_j`.
#[derive(Clone, Debug, PartialEq)]
pub struct Edge {
    /// Index (not id) of the source vertex.
    pub i: usize,
    /// Index (not id) of the target vertex.
    pub j: usize,
    /// The measured relative pose.
    pub measurement: Pose2,
    /// Information matrix in `(x, y, theta)` order, symmetric positive definite.
    pub information: Matrix3<f64>,
}

/// A planar pose graph. Vertices are sorted by id; edges refer to vertex indices.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PoseGraph {
    /// Vertices, sorted by id.
    pub vertices: Vec<Vertex>,
    /// Edges in file order (parallel edges, i.e. several measurements of one pair, are kept).
    pub edges: Vec<Edge>,
    /// Indices of vertices named by `FIX` lines.
    pub fixed: Vec<usize>,
    /// Lines skipped because of unknown tags (only with `skip_unknown`), counted per tag.
    pub skipped_lines: BTreeMap<String, usize>,
}

impl PoseGraph {
    /// Number of vertices `N`.
    pub fn num_vertices(&self) -> usize {
        self.vertices.len()
    }

    /// Number of edges `M`.
    pub fn num_edges(&self) -> usize {
        self.edges.len()
    }

    /// The vertex poses in index order.
    pub fn poses(&self) -> Vec<Pose2> {
        self.vertices.iter().map(|v| v.pose).collect()
    }

    /// A copy of this graph with the vertex poses replaced (e.g. an estimate, to be written as g2o);
    /// every vertex is then declared.
    pub fn with_poses(&self, poses: &[Pose2]) -> PoseGraph {
        assert_eq!(poses.len(), self.vertices.len(), "one pose per vertex");
        let mut g = self.clone();
        for (v, p) in g.vertices.iter_mut().zip(poses) {
            v.pose = *p;
            v.declared = true;
        }
        g
    }

    /// Number of vertices that only edges name (see [`Vertex::declared`]).
    pub fn num_implied(&self) -> usize {
        self.vertices.iter().filter(|v| !v.declared).count()
    }

    /// The declared poses, or an error naming `file` when some vertex has none (an edge-only file
    /// carries no initial guess).
    pub fn declared_poses(&self, file: &str) -> Result<Vec<Pose2>, GraphError> {
        match self.vertices.iter().find(|v| !v.declared) {
            None => Ok(self.poses()),
            Some(v) => Err(GraphError::NoPoses {
                file: file.to_string(),
                implied: self.num_implied(),
                example: v.id,
            }),
        }
    }

    /// Index of the vertex with this id.
    pub fn index_of(&self, id: i64) -> Option<usize> {
        self.vertices.binary_search_by_key(&id, |v| v.id).ok()
    }

    /// The gauge vertex: the first `FIX` vertex, else index 0 (the smallest id).
    pub fn anchor(&self) -> usize {
        self.fixed.first().copied().unwrap_or(0)
    }

    /// `true` for a loop closure: an edge between vertices whose ids differ by more than one
    /// (paper, Fig. 1: odometry edges connect neighbours, `|j - i| = 1`).
    pub fn is_loop_closure(&self, e: &Edge) -> bool {
        self.vertices[e.j].id.abs_diff(self.vertices[e.i].id) != 1
    }

    /// A typical information entry: the median over edges of the largest diagonal entry of the
    /// information (1e2-1e5 on the published trials; 0 for a graph without edges). It scales with
    /// the information, so solvers can state absolute tolerances relative to it.
    pub fn information_scale(&self) -> f64 {
        let mut d: Vec<f64> = self
            .edges
            .iter()
            .map(|e| e.information.diagonal().max())
            .collect();
        if d.is_empty() {
            return 0.0;
        }
        let mid = d.len() / 2;
        *d.select_nth_unstable_by(mid, f64::total_cmp).1
    }

    /// The data scale of this graph for the trust region's scale-free tolerances, judged at an
    /// estimate of cost `reference_cost` (a good one: the chordal initialization).
    pub fn data_scale(&self, reference_cost: f64) -> rtr::DataScale {
        rtr::DataScale {
            measurements: self.num_edges(),
            information_scale: self.information_scale(),
            tolerance_factor: rtr::tolerance_factor(reference_cost, self.num_edges()),
        }
    }

    /// Number of loop-closure edges.
    pub fn num_loop_closures(&self) -> usize {
        self.edges
            .iter()
            .filter(|e| self.is_loop_closure(e))
            .count()
    }

    /// Number of edges that repeat an earlier edge's unordered vertex pair.
    pub fn num_parallel_edges(&self) -> usize {
        let mut pairs: Vec<(usize, usize)> = self
            .edges
            .iter()
            .map(|e| (e.i.min(e.j), e.i.max(e.j)))
            .collect();
        pairs.sort_unstable();
        pairs.windows(2).filter(|w| w[0] == w[1]).count()
    }

    /// Connected components (vertex indices), largest first.
    pub fn components(&self) -> Vec<Vec<usize>> {
        let root = self.component_roots();
        let mut groups: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        for (v, &r) in root.iter().enumerate() {
            groups.entry(r).or_default().push(v);
        }
        let mut comps: Vec<Vec<usize>> = groups.into_values().collect();
        comps.sort_by_key(|c| std::cmp::Reverse(c.len()));
        comps
    }

    /// Per vertex, the smallest vertex index of its component (union-find over the edges).
    fn component_roots(&self) -> Vec<usize> {
        let n = self.vertices.len();
        let mut parent: Vec<usize> = (0..n).collect();
        fn find(parent: &mut [usize], mut a: usize) -> usize {
            while parent[a] != a {
                parent[a] = parent[parent[a]];
                a = parent[a];
            }
            a
        }
        for e in &self.edges {
            let (a, b) = (find(&mut parent, e.i), find(&mut parent, e.j));
            if a != b {
                parent[a.max(b)] = a.min(b);
            }
        }
        for v in 0..n {
            parent[v] = find(&mut parent, v);
        }
        parent
    }

    /// Checks that the graph is non-empty and connected; `file` names it in the error.
    pub fn check_solvable(&self, file: &str) -> Result<(), GraphError> {
        if self.vertices.is_empty() || self.edges.is_empty() {
            return Err(GraphError::Empty {
                file: file.to_string(),
                vertices: self.vertices.len(),
                edges: self.edges.len(),
            });
        }
        // Connected when every vertex's root is vertex 0's (the components are listed only when
        // not: at 10^6 poses that takes 0.1 s, and every solver checks).
        if self.component_roots().iter().any(|&r| r != 0) {
            let comps = self.components();
            let shown: Vec<String> = comps
                .iter()
                .take(5)
                .map(|c| format!("{} vertices incl. id {}", c.len(), self.vertices[c[0]].id))
                .collect();
            let more = if comps.len() > 5 { ", ..." } else { "" };
            return Err(GraphError::Disconnected {
                file: file.to_string(),
                sizes: comps.iter().map(|c| c.len()).collect(),
                summary: format!("{}{more}", shown.join("; ")),
            });
        }
        Ok(())
    }

    /// Maps vertex index to optimization-variable index, with the anchor removed (`None`).
    pub fn free_index(&self, v: usize) -> Option<usize> {
        let a = self.anchor();
        match v.cmp(&a) {
            std::cmp::Ordering::Less => Some(v),
            std::cmp::Ordering::Equal => None,
            std::cmp::Ordering::Greater => Some(v - 1),
        }
    }

    /// The subgraph induced by the first `n` vertices (in index order): those vertices and the edges
    /// among them. `FIX` marks on kept vertices are kept.
    pub fn induced_subgraph(&self, n: usize) -> PoseGraph {
        let n = n.min(self.vertices.len());
        PoseGraph {
            vertices: self.vertices[..n].to_vec(),
            edges: self
                .edges
                .iter()
                .filter(|e| e.i < n && e.j < n)
                .cloned()
                .collect(),
            fixed: self.fixed.iter().copied().filter(|&f| f < n).collect(),
            skipped_lines: self.skipped_lines.clone(),
        }
    }

    /// The subgraph induced by the vertices whose ids `keep` accepts: those vertices (in order) and
    /// the edges among them, re-indexed. `FIX` marks on kept vertices are kept.
    pub fn restrict(&self, keep: impl Fn(i64) -> bool) -> PoseGraph {
        let mut index = vec![None; self.vertices.len()];
        let mut vertices = Vec::new();
        for (k, v) in self.vertices.iter().enumerate() {
            if keep(v.id) {
                index[k] = Some(vertices.len());
                vertices.push(v.clone());
            }
        }
        PoseGraph {
            vertices,
            edges: self
                .edges
                .iter()
                .filter_map(|e| {
                    Some(Edge {
                        i: index[e.i]?,
                        j: index[e.j]?,
                        ..e.clone()
                    })
                })
                .collect(),
            fixed: self.fixed.iter().filter_map(|&f| index[f]).collect(),
            skipped_lines: self.skipped_lines.clone(),
        }
    }

    /// Matches `other`'s vertices to this graph's by id: `result[k]` = index in `other` of vertex `k`.
    pub fn match_vertices(&self, other: &PoseGraph) -> Result<Vec<usize>, GraphError> {
        self.vertices
            .iter()
            .map(|v| {
                other.index_of(v.id).ok_or_else(|| {
                    GraphError::Mismatch(format!("vertex {} is missing from the other graph", v.id))
                })
            })
            .collect()
    }
}

/// SE-Sync's isotropic weights from a g2o information matrix, exactly as SE-Sync's `read_g2o_file`
/// computes them for 2D: `tau = 2 / tr((I_tt)^-1)` with `I_tt = [[I11, I12], [I12, I22]]`, and
/// `kappa = I33` (the information-divergence-minimizing isotropic approximations; the cross terms
/// `I13`, `I23` are dropped). Returns `None` if the translational block is singular.
pub fn isotropic_weights(info: &nalgebra::Matrix3<f64>) -> Option<(f64, f64)> {
    let itt = nalgebra::Matrix2::new(info[(0, 0)], info[(0, 1)], info[(0, 1)], info[(1, 1)]);
    let cov = itt.try_inverse()?;
    let tau = 2.0 / cov.trace();
    let kappa = info[(2, 2)];
    (tau.is_finite() && tau > 0.0 && kappa > 0.0).then_some((kappa, tau))
}
