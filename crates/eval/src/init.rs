//! `pgo init`: an initial estimate (chordal, odometry, random) written as g2o.

use crate::{CmdResult, ReadArgs, read};
use clap::Args;
use posegraph::InitMethod;
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `pgo init`.
#[derive(Args)]
pub(crate) struct InitArgs {
    /// Initialization method.
    #[arg(long, value_enum, default_value_t = InitMethod::Chordal)]
    method: InitMethod,
    /// Seed of the random initialization.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Input pose graph (g2o / TORO).
    #[arg(long)]
    input: PathBuf,
    /// Output g2o file with the initial poses.
    #[arg(long)]
    output: PathBuf,
    /// Threads of the chordal initialization's sparse Cholesky (1: sequential).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    #[command(flatten)]
    read: ReadArgs,
}
pub(crate) fn run(a: InitArgs) -> CmdResult {
    posegraph::sparse::set_threads(a.threads);
    let g = read(&a.input, &a.read, true)?;
    if a.method == InitMethod::File {
        g.declared_poses(&a.input.display().to_string())?;
    }
    let progress = crate::progress::Progress::on_terminal(true);
    progress.phase(format!("{} initialization", a.method.name()));
    let t = Instant::now();
    let poses = posegraph::initialize(&g, a.method, a.seed)?;
    let time_s = t.elapsed().as_secs_f64();
    progress.done();
    posegraph::write_g2o_with_poses(&g, &poses, &a.output)?;
    println!(
        "{} initialization of {} ({} vertices) in {:.4} s -> {}",
        a.method.name(),
        a.input.display(),
        g.num_vertices(),
        time_s,
        a.output.display()
    );
    Ok(json!({
        "method": a.method.name(),
        "vertices": g.num_vertices(),
        "edges": g.num_edges(),
        "time_s": time_s,
        "output": a.output.display().to_string(),
    }))
}
