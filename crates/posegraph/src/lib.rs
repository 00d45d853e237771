//! Planar pose graphs: types, g2o / TORO reading and writing with validation, accuracy metrics
//! (RPE-L eq. 31, RPE-E eq. 32, ATE), and initializations (chordal, odometry, random).
//!
//! Equation numbers refer to Warke et al. (`../shared/papers/000_37339885ed749618.txt`).
#![warn(missing_docs)]

pub mod amg;
pub mod error;
pub mod graph;
pub mod init;
pub mod io;
pub mod metrics;
pub mod sparse;
pub mod synthetic;

pub use error::{GraphError, LineError};
pub use graph::{Edge, PoseGraph, Vertex, isotropic_weights};
pub use init::{
    InitMethod, ScaleReference, chordal_initialization, initialize, odometry_initialization,
    random_initialization,
};
pub use io::{ReadOptions, parse_g2o, read_g2o, write_g2o, write_g2o_to, write_g2o_with_poses};
pub use metrics::{Metrics, align_rigid, ate, evaluate, rpe_e, rpe_l};

/// Location of the published Table I datasets (`../shared/datasets/planar_pgo` beside the workspace
/// root), overridable with the environment variable `PGO_PUBLISHED_DATA`. `None` if absent.
pub fn published_data_dir() -> Option<std::path::PathBuf> {
    if let Ok(p) = std::env::var("PGO_PUBLISHED_DATA") {
        let p = std::path::PathBuf::from(p);
        return p.is_dir().then_some(p);
    }
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let p = root.join("../shared/datasets/planar_pgo");
    p.is_dir().then(|| p.canonicalize().unwrap_or(p))
}

/// The published dataset names (`Grid1000`, `M3500`, `city10000`) with their trial suffixes 1..=5.
pub const PUBLISHED_DATASETS: [&str; 3] = ["Grid1000", "M3500", "city10000"];
