//! `pgo eval`: RPE-L (eq. 31), RPE-E (eq. 32) and ATE of an estimate over the truth's edges.

use crate::{CmdResult, ReadArgs, read};
use clap::Args;
use posegraph::PoseGraph;
use serde_json::json;
use std::path::PathBuf;

/// Arguments of `pgo eval`.
#[derive(Args)]
pub(crate) struct EvalArgs {
    /// The estimate (g2o) with declared poses. It may cover part of the truth's vertices (it is then
    /// scored over the truth's edges among them, with a warning) but must share at least 2 vertices
    /// and 1 edge with the truth, and must not name a vertex the truth lacks.
    #[arg(long)]
    estimate: PathBuf,
    /// The ground truth (g2o); its edges are the pairs over which RPE is computed.
    #[arg(long)]
    truth: PathBuf,
    #[command(flatten)]
    read: ReadArgs,
}

/// Metrics of `estimate` over the truth's edges, with the number of edges scored. An estimate of
/// part of the truth's vertices (e.g. an induced subgraph) is scored over the truth's edges among
/// those vertices. Errors: an estimate or truth without poses (edge-only), a vertex the truth lacks,
/// fewer than 2 shared vertices or no shared edge (nothing to score is not a perfect score).
pub(crate) fn metrics(
    estimate: &PoseGraph,
    truth: &PoseGraph,
) -> Result<(posegraph::Metrics, usize), posegraph::GraphError> {
    estimate.declared_poses("the estimate")?;
    truth.declared_poses("the ground truth")?;
    estimate.match_vertices(truth)?;
    if estimate.num_vertices() < 2 {
        return Err(posegraph::GraphError::Mismatch(format!(
            "the estimate shares {} vertices with the ground truth; at least 2 are needed to score it",
            estimate.num_vertices()
        )));
    }
    let sub;
    let truth = if estimate.num_vertices() < truth.num_vertices() {
        sub = truth.restrict(|id| estimate.index_of(id).is_some());
        &sub
    } else {
        truth
    };
    if truth.num_edges() == 0 {
        return Err(posegraph::GraphError::Mismatch(format!(
            "the estimate's {} vertices share no edge of the ground truth: nothing to score",
            estimate.num_vertices()
        )));
    }
    let map = truth.match_vertices(estimate)?;
    let est: Vec<_> = map.iter().map(|&k| estimate.vertices[k].pose).collect();
    Ok((
        posegraph::evaluate(truth, &est, &truth.poses()),
        truth.num_edges(),
    ))
}

/// Runs `pgo eval`.
pub(crate) fn run(a: EvalArgs) -> CmdResult {
    let est = read(&a.estimate, &a.read, false)?;
    let truth = read(&a.truth, &a.read, false)?;
    let (m, edges) = metrics(&est, &truth)
        .map_err(|e| format!("{} vs {}: {e}", a.estimate.display(), a.truth.display()))?;
    if est.num_vertices() < truth.num_vertices() {
        eprintln!(
            "warning: {} covers {} of the {} vertices of {}; scored over the {edges} of its {} edges among them",
            a.estimate.display(),
            est.num_vertices(),
            truth.num_vertices(),
            a.truth.display(),
            truth.num_edges()
        );
    }
    println!(
        "{} vs {} over {} edges: RPE-L {:.6e}, RPE-E {:.6e}, ATE {:.6e}",
        a.estimate.display(),
        a.truth.display(),
        edges,
        m.rpe_l,
        m.rpe_e,
        m.ate
    );
    Ok(
        json!({"rpe_l": m.rpe_l, "rpe_e": m.rpe_e, "ate": m.ate, "edges": edges,
        "vertices": est.num_vertices(), "truth_vertices": truth.num_vertices()}),
    )
}
