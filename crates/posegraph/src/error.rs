//! The typed errors of the pose-graph crate: every problem names the file, the line and what is wrong.

use thiserror::Error;

/// The hint for a 3D tag (`VERTEX_SE3:QUAT`, `EDGE3`, ...): this reader is planar.
fn three_d_hint(tag: &str) -> &'static str {
    if tag.contains("SE3") || tag == "VERTEX3" || tag == "EDGE3" {
        "; this is a 3D tag, and pgo-bench reads planar (2D) pose graphs only"
    } else {
        ""
    }
}

/// What is wrong with one line of a g2o / TORO file.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum LineError {
    /// A tag this reader does not know (pass `skip_unknown` to skip such lines).
    /// Shown with escapes (`"\u{feff}VERTEX_SE2"`), so an invisible character is visible.
    #[error("unknown tag {0:?} (supported: VERTEX_SE2, EDGE_SE2, VERTEX2, EDGE2, FIX){hint}", hint = three_d_hint(.0))]
    UnknownTag(String),
    /// Fewer or more fields than the tag requires.
    #[error("{tag} needs {expected} fields after the tag, found {found}")]
    FieldCount {
        /// The line's tag.
        tag: String,
        /// Number of fields required.
        expected: usize,
        /// Number of fields present.
        found: usize,
    },
    /// A field that is not a number.
    #[error("field {field} ('{token}') is not a number")]
    BadNumber {
        /// 1-based field index after the tag.
        field: usize,
        /// The offending token.
        token: String,
    },
    /// A field that parses to NaN or infinity.
    #[error("field {field} ('{token}') is not finite")]
    NonFinite {
        /// 1-based field index after the tag.
        field: usize,
        /// The offending token.
        token: String,
    },
    /// A vertex id that is not an integer.
    #[error("field {field} ('{token}') is not an integer vertex id")]
    BadId {
        /// 1-based field index after the tag.
        field: usize,
        /// The offending token.
        token: String,
    },
    /// A vertex id defined twice.
    #[error("vertex {id} is defined again (first defined on line {first_line})")]
    DuplicateVertex {
        /// The vertex id.
        id: i64,
        /// Line of the first definition.
        first_line: usize,
    },
    /// An edge or FIX naming a vertex that the file does not define (in a file with VERTEX lines;
    /// a file without any has its vertices implied by the edges).
    #[error(
        "vertex {0} is not defined in the file (a file with VERTEX lines must declare every vertex \
         its edges and FIX lines use; only a file with none has them implied)"
    )]
    MissingVertex(i64),
    /// An edge from a vertex to itself.
    #[error("edge from vertex {0} to itself (self-loop)")]
    SelfLoop(i64),
    /// A line that is not valid UTF-8 text.
    #[error("the line is not valid UTF-8 text")]
    NotUtf8,
    /// An information matrix that is not symmetric positive definite.
    #[error("information matrix is not positive definite: {0}")]
    NotPositiveDefinite(String),
}

/// Errors of reading, validating and writing pose graphs.
#[derive(Debug, Error)]
pub enum GraphError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A line of the file is invalid.
    #[error("{file}:{line}: {kind}")]
    Line {
        /// The file.
        file: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        kind: LineError,
    },
    /// The file holds no vertices or no edges.
    #[error("{file}: the graph is empty ({vertices} vertices, {edges} edges)")]
    Empty {
        /// The file.
        file: String,
        /// Vertex count.
        vertices: usize,
        /// Edge count.
        edges: usize,
    },
    /// The graph has more than one connected component.
    #[error("{file}: the graph is disconnected: {} components ({summary})", sizes.len())]
    Disconnected {
        /// The file.
        file: String,
        /// Sizes of the components, largest first.
        sizes: Vec<usize>,
        /// Human-readable description of the components (sizes and a vertex id of each).
        summary: String,
    },
    /// An initial guess or a ground truth was asked of a file whose vertices only edges name.
    #[error(
        "{file}: {implied} vertices (e.g. id {example}) have no VERTEX line, so the file holds no poses \
         for them (an edge-only file): start a solve from chordal or odometry initialization instead \
         of --init file; a ground truth or an estimate must declare every vertex"
    )]
    NoPoses {
        /// The file.
        file: String,
        /// Number of implied vertices.
        implied: usize,
        /// One of them.
        example: i64,
    },
    /// Two graphs that should describe the same vertices do not.
    #[error("{0}")]
    Mismatch(String),
    /// A linear system of an initializer or solver could not be factored.
    #[error("linear algebra failure: {0}")]
    LinearAlgebra(String),
}
