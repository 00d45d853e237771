//! `pgo`: the command-line interface of pgo-bench.
//!
//! Every command prints human-readable text first and a one-line JSON summary as its last stdout line;
//! errors go to stderr with a non-zero exit status.

mod bench;
mod cayley_study;
mod evaluate;
mod external;
mod generate;
mod info;
mod init;
mod interrupt;
mod plots;
mod progress;
mod report;
mod scaling;
mod solve;
mod stats;
mod table1;
mod table1_cmd;

use clap::{Args, Parser, Subcommand};
use posegraph::{PoseGraph, ReadOptions};
use std::path::Path;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "pgo",
    version,
    about = "Planar pose-graph optimization benchmarks (PUDQ-RTR and baselines)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Summarize a g2o / TORO file: sizes, loop closures, parallel edges, connected components.
    Info(info::InfoArgs),
    /// Accuracy of an estimate against ground truth: RPE-L (eq. 31), RPE-E (eq. 32), ATE.
    Eval(evaluate::EvalArgs),
    /// Compute an initial estimate and write it as g2o.
    Init(init::InitArgs),
    /// Solve a pose graph and write the estimate as g2o.
    Solve(solve::SolveArgs),
    /// Reproduce Table I: every dataset x trial x solver, with CSV, markdown table and figures.
    Table1(table1_cmd::Table1Args),
    /// Generate a dataset: ground truth and noisy trials with Wishart covariances.
    Generate(generate::GenerateArgs),
    /// Compact speed table: median solve time per solver and dataset over repeated runs.
    Bench(bench::BenchArgs),
    /// How solvers scale with the map: time, memory and RPE-L on constant-density cities of 10^3 to
    /// 10^6 poses, with a log-log plot and fitted slopes.
    Scaling(scaling::ScalingArgs),
    /// Cayley-map relaxations: tightness vs noise (rotation and pose averaging, trajectories; paper
    /// Figs. 2, 5, 6, 9), certification of published subgraphs against PUDQ-RTR, and SDP timing.
    CayleyStudy(cayley_study::CayleyStudyArgs),
}

/// Reader options shared by every command that reads a graph.
#[derive(Args)]
pub(crate) struct ReadArgs {
    /// Skip lines with unknown tags instead of failing on them.
    #[arg(long)]
    pub(crate) skip_unknown: bool,
}

/// What a command returns: its JSON summary, or the error printed on stderr.
pub(crate) type CmdResult = Result<serde_json::Value, Box<dyn std::error::Error>>;

fn main() -> ExitCode {
    // Die quietly on a closed pipe (`pgo ... | head`) like other command-line tools.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // Built for x86-64-v3 (`.cargo/config.toml`): refuse, with the fix, on a CPU without it rather
    // than die of an illegal instruction somewhere later.
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    if !(std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma"))
    {
        eprintln!(
            "error: this pgo was built for x86-64-v3 (AVX2 and FMA), which this CPU lacks; rebuild \
             with RUSTFLAGS=\"-C target-cpu=x86-64\" cargo build --release"
        );
        return ExitCode::from(2);
    }
    keep_freed_memory();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Info(a) => info::run(a),
        Command::Eval(a) => evaluate::run(a),
        Command::Init(a) => init::run(a),
        Command::Solve(a) => solve::run(a),
        Command::Table1(a) => table1_cmd::run(a),
        Command::Generate(a) => generate::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Scaling(a) => scaling::run(a),
        Command::CayleyStudy(a) => cayley_study::run(a),
    };
    match result {
        Ok(summary) => {
            println!("{summary}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// Makes glibc's allocator keep freed memory for the process's next allocations instead of
/// returning it to the kernel, unless `GLIBC_TUNABLES` says otherwise. By default large blocks
/// are mapped and unmapped one by one and the heap's top is trimmed, so every phase of a solve
/// (reading, the chordal initialization, the multigrid's first build) faults in fresh zeroed
/// pages where the previous phase's were just given back: 2.0e6 page faults for a 3.7 GB peak at
/// 10^6 poses, 22,000 for a 64 MB peak in SE-Sync on city10000_1. Where first touching memory is
/// slow (the virtual machines measured in docs/large-maps.md) that is seconds of wall time.
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    if std::env::var_os("GLIBC_TUNABLES").is_none() {
        // SAFETY: mallopt only changes the allocator's parameters; called before any thread exists.
        unsafe {
            libc::mallopt(libc::M_MMAP_MAX, 0);
            libc::mallopt(libc::M_TRIM_THRESHOLD, libc::c_int::MAX);
        }
    }
}

/// Reads a graph with the command's reader options, warning about skipped lines.
pub(crate) fn read(
    path: &Path,
    read: &ReadArgs,
    require_connected: bool,
) -> Result<PoseGraph, posegraph::GraphError> {
    let g = posegraph::read_g2o(
        path,
        &ReadOptions {
            skip_unknown: read.skip_unknown,
            require_connected,
        },
    )?;
    for (tag, n) in &g.skipped_lines {
        eprintln!(
            "warning: {}: skipped {n} line(s) with unknown tag {tag}",
            path.display()
        );
    }
    if g.fixed.len() > 1 {
        let ids: Vec<String> = g
            .fixed
            .iter()
            .map(|&k| g.vertices[k].id.to_string())
            .collect();
        eprintln!(
            "warning: {}: {} vertices are fixed (FIX {}); the solvers hold only the first, id {}, \
             as the gauge and optimize the others",
            path.display(),
            ids.len(),
            ids.join(" "),
            ids[0]
        );
    }
    Ok(g)
}

/// A number for a CSV field: non-finite values are written as empty fields, so no NaN reaches a file.
pub(crate) fn csv_num(v: f64) -> String {
    if v.is_finite() {
        v.to_string()
    } else {
        String::new()
    }
}
