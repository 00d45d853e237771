//! `pgo info`: sizes, loop closures, parallel edges, connected components of a g2o / TORO file.

use crate::{CmdResult, ReadArgs, read};
use clap::Args;
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `pgo info`.
#[derive(Args)]
pub(crate) struct InfoArgs {
    /// The g2o / TORO file (or give it with --input).
    #[arg(required_unless_present = "input", conflicts_with = "input")]
    file: Option<PathBuf>,
    /// The g2o / TORO file, as every other command takes it.
    #[arg(long)]
    input: Option<PathBuf>,
    #[command(flatten)]
    read: ReadArgs,
}

/// Runs `pgo info`.
pub(crate) fn run(a: InfoArgs) -> CmdResult {
    let Some(file) = a.file.or(a.input) else {
        return Err("give the file: pgo info FILE or pgo info --input FILE".into());
    };
    let t = Instant::now();
    let g = read(&file, &a.read, false)?;
    let read_s = t.elapsed().as_secs_f64();
    let comps = g.components();
    let implied = g.num_implied();
    println!(
        "{}: {} vertices ({} declared, {implied} implied by edges), {} edges",
        file.display(),
        g.num_vertices(),
        g.num_vertices() - implied,
        g.num_edges()
    );
    println!(
        "  {} loop closures, {} parallel edges, {} connected component(s), read in {:.3} s",
        g.num_loop_closures(),
        g.num_parallel_edges(),
        comps.len(),
        read_s
    );
    if comps.len() > 1 {
        for c in comps.iter().take(10) {
            println!(
                "  component of {} vertices, e.g. id {}",
                c.len(),
                g.vertices[c[0]].id
            );
        }
    }
    Ok(json!({
        "file": file.display().to_string(),
        "vertices": g.num_vertices(),
        "declared_vertices": g.num_vertices() - implied,
        "implied_vertices": implied,
        "edges": g.num_edges(),
        "loop_closures": g.num_loop_closures(),
        "parallel_edges": g.num_parallel_edges(),
        "components": comps.len(),
        "component_sizes": comps.iter().map(|c| c.len()).collect::<Vec<_>>(),
        "fixed": g.fixed.iter().map(|&v| g.vertices[v].id).collect::<Vec<_>>(),
        "read_time_s": read_s,
    }))
}
