//! `pgo eval`: RPE-L (eq. 31), RPE-E (eq. 32) and ATE of an estimate over the truth's edges.

use crate::{CmdResult, ReadArgs, read};
use clap::Args;
use posegraph::PoseGraph;
use serde_json::json;
use std::path::PathBuf;

/// Arguments of `pgo eval`.
#[derive(Args)]
pub(crate) struct EvalArgs {
    /// The estimate (g2o); must contain every vertex id of the truth file.
    #[arg(long)]
    estimate: PathBuf,
    /// The ground truth (g2o); its edges are the pairs over which RPE is computed.
    #[arg(long)]
    truth: PathBuf,
    #[command(flatten)]
    read: ReadArgs,
}
/// Metrics of `estimate` (a graph with the same vertex ids) against `truth`.
/// Metrics of `estimate` over the truth's edges. An estimate of part of the truth's vertices (e.g.
/// an induced subgraph) is scored over the truth's edges among those vertices; an estimate with a
/// vertex the truth lacks is an error.
pub(crate) fn metrics(
    estimate: &PoseGraph,
    truth: &PoseGraph,
) -> Result<(posegraph::Metrics, usize), posegraph::GraphError> {
    estimate.match_vertices(truth)?;
    let sub;
    let truth = if estimate.num_vertices() < truth.num_vertices() {
        sub = truth.restrict(|id| estimate.index_of(id).is_some());
        &sub
    } else {
        truth
    };
    let map = truth.match_vertices(estimate)?;
    let est: Vec<_> = map.iter().map(|&k| estimate.vertices[k].pose).collect();
    Ok((
        posegraph::evaluate(truth, &est, &truth.poses()),
        truth.num_edges(),
    ))
}

pub(crate) fn run(a: EvalArgs) -> CmdResult {
    let est = read(&a.estimate, &a.read, false)?;
    let truth = read(&a.truth, &a.read, false)?;
    let (m, edges) = metrics(&est, &truth)
        .map_err(|e| format!("{} vs {}: {e}", a.estimate.display(), a.truth.display()))?;
    println!(
        "{} vs {} over {} edges: RPE-L {:.6e}, RPE-E {:.6e}, ATE {:.6e}",
        a.estimate.display(),
        a.truth.display(),
        edges,
        m.rpe_l,
        m.rpe_e,
        m.ate
    );
    Ok(json!({"rpe_l": m.rpe_l, "rpe_e": m.rpe_e, "ate": m.ate, "edges": edges}))
}
