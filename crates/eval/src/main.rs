//! `pgo`: the command-line interface of pgo-bench.
//!
//! Every command prints human-readable text first and a one-line JSON summary as its last stdout line;
//! errors go to stderr with a non-zero exit status.

mod cayley_study;
mod plots;
mod report;
mod table1;

use clap::{Args, Parser, Subcommand};
use posegraph::{InitMethod, PoseGraph, ReadOptions};
use pudq_pgo::{InformationModel, PgoSettings, Preconditioner};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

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
    Info(InfoArgs),
    /// Accuracy of an estimate against ground truth: RPE-L (eq. 31), RPE-E (eq. 32), ATE.
    Eval(EvalArgs),
    /// Compute an initial estimate and write it as g2o.
    Init(InitArgs),
    /// Solve a pose graph and write the estimate as g2o.
    Solve(SolveArgs),
    /// Reproduce Table I: every dataset x trial x solver, with CSV, markdown table and figures.
    Table1(Table1Args),
    /// Generate a dataset: ground truth and noisy trials with Wishart covariances.
    Generate(GenerateArgs),
    /// Compact speed table: median solve time per solver and dataset over repeated runs.
    Bench(BenchArgs),
    /// Cayley-map relaxations: tightness vs noise (rotation and pose averaging, trajectories; paper
    /// Figs. 2, 5, 6, 9), certification of published subgraphs against PUDQ-RTR, and SDP timing.
    CayleyStudy(cayley_study::CayleyStudyArgs),
}

#[derive(Args)]
struct BenchArgs {
    /// Folder in the published layout (default: the generated datasets).
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// Comma-separated files (stems) to time.
    #[arg(long, value_delimiter = ',', default_values_t = ["Grid1000_1".to_string(), "M3500_1".to_string(), "city10000_1".to_string()])]
    files: Vec<String>,
    /// Comma-separated solvers.
    #[arg(long, value_delimiter = ',', default_values_t = ["pudq-rtr".to_string(), "lm-se2".to_string(), "sesync".to_string(), "cartan-sync".to_string()])]
    solvers: Vec<String>,
    /// Runs per cell (the median is reported).
    #[arg(long, default_value_t = 5)]
    runs: usize,
}

#[derive(Args)]
struct GenerateArgs {
    /// Ground truth: a preset (grid1000, manhattan, city) or a g2o file whose vertices are the truth.
    #[arg(long)]
    graph: String,
    /// Number of poses for the manhattan and city presets (defaults: 3500 and 10000).
    #[arg(long)]
    n: Option<usize>,
    /// Comma-separated noise levels sigma_w.
    #[arg(long, value_delimiter = ',', default_values_t = [1.0e-5, 5.6e-5, 3.2e-4, 1.8e-3, 1.0e-2])]
    sigma_w: Vec<f64>,
    /// Trials per noise level.
    #[arg(long, default_value_t = 1)]
    trials: usize,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Noise model: euclidean (matches the published files) or lie (eq. 8).
    #[arg(long, default_value = "euclidean", value_parser = parse_noise)]
    noise: datagen::NoiseModel,
    /// Wishart scale: per-dof (matches the published files) or raw (the paper's text).
    #[arg(long, default_value = "per-dof", value_parser = parse_scale)]
    wishart: datagen::WishartScale,
    /// Dataset name in the file names (default: Grid1000, M3500, city10000, or the file's stem).
    #[arg(long)]
    name: Option<String>,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
}

fn parse_noise(s: &str) -> Result<datagen::NoiseModel, String> {
    s.parse()
}
fn parse_scale(s: &str) -> Result<datagen::WishartScale, String> {
    s.parse()
}

#[derive(Args)]
struct Table1Args {
    /// Folder in the published layout (`<name>_ground_truth.g2o`, `<name>_<k>.g2o`), e.g.
    /// ../shared/datasets/planar_pgo. Default: the project's generated datasets.
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// Output folder for table1.csv, table1.md, figures, traces and estimates.
    #[arg(long, default_value = "results")]
    out: PathBuf,
    /// Comma-separated datasets (Grid1000, M3500, city10000).
    #[arg(long, value_delimiter = ',')]
    datasets: Option<Vec<String>>,
    /// Comma-separated solvers.
    #[arg(long, value_delimiter = ',')]
    solvers: Option<Vec<String>>,
    /// Comma-separated trial numbers.
    #[arg(long, value_delimiter = ',')]
    trials: Option<Vec<usize>>,
    /// Grid1000 only.
    #[arg(long)]
    quick: bool,
    /// Recompute rows already in table1.csv.
    #[arg(long)]
    force: bool,
    /// Per-run timeout in seconds (the run is killed and recorded with status `timeout`).
    #[arg(long, default_value_t = 900.0)]
    timeout: f64,
}

#[derive(Args)]
struct ReadArgs {
    /// Skip lines with unknown tags instead of failing on them.
    #[arg(long)]
    skip_unknown: bool,
}

#[derive(Args)]
struct InfoArgs {
    /// The g2o / TORO file.
    file: PathBuf,
    #[command(flatten)]
    read: ReadArgs,
}

#[derive(Args)]
struct EvalArgs {
    /// The estimate (g2o); must contain every vertex id of the truth file.
    #[arg(long)]
    estimate: PathBuf,
    /// The ground truth (g2o); its edges are the pairs over which RPE is computed.
    #[arg(long)]
    truth: PathBuf,
    #[command(flatten)]
    read: ReadArgs,
}

#[derive(Args)]
struct InitArgs {
    /// Initialization method.
    #[arg(long, default_value = "chordal", value_parser = parse_init)]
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
    #[command(flatten)]
    read: ReadArgs,
}

#[derive(Args)]
struct SolveArgs {
    /// Solver.
    #[arg(long, default_value = "pudq-rtr", value_parser = clap::builder::PossibleValuesParser::new(SOLVERS))]
    solver: String,
    /// Input pose graph (g2o / TORO).
    #[arg(long)]
    input: PathBuf,
    /// Output g2o file with the estimate.
    #[arg(long)]
    output: Option<PathBuf>,
    /// Initialization (`file` = the VERTEX poses of the input).
    #[arg(long, default_value = "chordal", value_parser = parse_init)]
    init: InitMethod,
    /// Seed of the random initialization.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// How the stored information matrices are read: se2 or euclidean (pudq-rtr, lm-se2), isotropic
    /// (lm-se2: SE-Sync's weights).
    #[arg(long, default_value = "se2")]
    information: String,
    /// lm-se2 only: lm (Levenberg-Marquardt) or gn (Gauss-Newton).
    #[arg(long, default_value = "lm")]
    lm_method: String,
    /// tCG preconditioner (`none` is the paper's unpreconditioned method).
    #[arg(long, default_value = "cholesky", value_parser = parse_preconditioner)]
    preconditioner: Preconditioner,
    /// Gradient-norm tolerance eps_g.
    #[arg(long, default_value_t = 1e-2)]
    grad_tol: f64,
    /// Maximum outer iterations.
    #[arg(long, default_value_t = 1000)]
    max_iterations: usize,
    /// Wall-clock limit of the solve, in seconds.
    #[arg(long)]
    time_limit: Option<f64>,
    /// Ground truth (g2o): adds rpe_l, rpe_e and ate of the estimate to the summary.
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Write the per-iteration trace (CSV) here.
    #[arg(long)]
    trace: Option<PathBuf>,
    /// Print one line per outer iteration.
    #[arg(long)]
    verbose: bool,
    #[command(flatten)]
    read: ReadArgs,
}

/// The `pgo solve --solver` names. `cayley-sdp` (the Cayley-map relaxation of `crates/cayley`)
/// minimizes a different objective and is practical only up to ~100-150 poses.
const SOLVERS: [&str; 6] = [
    "pudq-rtr",
    "sesync",
    "cartan-sync",
    "sdp-exact",
    "lm-se2",
    "cayley-sdp",
];

/// Largest graph `cayley-sdp` accepts (clarabel needs minutes beyond ~150 poses).
const CAYLEY_MAX_POSES: usize = 1000;

fn parse_init(s: &str) -> Result<InitMethod, String> {
    s.parse()
}
fn parse_preconditioner(s: &str) -> Result<Preconditioner, String> {
    s.parse()
}

type CmdResult = Result<serde_json::Value, Box<dyn std::error::Error>>;

fn main() -> ExitCode {
    // Die quietly on a closed pipe (`pgo ... | head`) like other command-line tools.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Info(a) => info(a),
        Command::Eval(a) => eval(a),
        Command::Init(a) => init(a),
        Command::Solve(a) => solve(a),
        Command::Table1(a) => table1_cmd(a),
        Command::Generate(a) => generate_cmd(a),
        Command::Bench(a) => bench_cmd(a),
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

fn read(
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
    Ok(g)
}

fn info(a: InfoArgs) -> CmdResult {
    let t = Instant::now();
    let g = read(&a.file, &a.read, false)?;
    let read_s = t.elapsed().as_secs_f64();
    let comps = g.components();
    println!(
        "{}: {} vertices, {} edges",
        a.file.display(),
        g.num_vertices(),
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
        "file": a.file.display().to_string(),
        "vertices": g.num_vertices(),
        "edges": g.num_edges(),
        "loop_closures": g.num_loop_closures(),
        "parallel_edges": g.num_parallel_edges(),
        "components": comps.len(),
        "component_sizes": comps.iter().map(|c| c.len()).collect::<Vec<_>>(),
        "fixed": g.fixed.iter().map(|&v| g.vertices[v].id).collect::<Vec<_>>(),
        "read_time_s": read_s,
    }))
}

/// Metrics of `estimate` (a graph with the same vertex ids) against `truth`.
/// Metrics of `estimate` over the truth's edges. An estimate of part of the truth's vertices (e.g.
/// an induced subgraph) is scored over the truth's edges among those vertices; an estimate with a
/// vertex the truth lacks is an error.
fn metrics(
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

fn eval(a: EvalArgs) -> CmdResult {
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

fn init(a: InitArgs) -> CmdResult {
    let g = read(&a.input, &a.read, true)?;
    let t = Instant::now();
    let poses = posegraph::initialize(&g, a.method, a.seed)?;
    let time_s = t.elapsed().as_secs_f64();
    posegraph::write_g2o(&g.with_poses(&poses), &a.output)?;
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

/// Prints one manopt-style line per outer iteration.
fn print_iteration(i: &rtr::IterInfo) -> bool {
    if i.k == 0 {
        println!(
            "iter {:>4}  cost {:.10e}  |grad| {:.4e}  radius {:.3e}",
            0, i.cost, i.grad_norm, i.radius
        );
    } else {
        println!(
            "iter {:>4}  cost {:.10e}  |grad| {:.4e}  {}  rho {:+.3e}  radius {:.3e}  inner {:>4}  {:?}",
            i.k,
            i.cost,
            i.grad_norm,
            if i.accepted { "acc" } else { "REJ" },
            i.rho,
            i.radius,
            i.inner_iterations,
            i.tcg_stop.expect("set after iteration 0")
        );
    }
    true
}

/// A number for a CSV field: non-finite values are written as empty fields, so no NaN reaches a file.
pub(crate) fn csv_num(v: f64) -> String {
    if v.is_finite() {
        v.to_string()
    } else {
        String::new()
    }
}

fn write_trace(path: &Path, history: &[rtr::IterInfo]) -> std::io::Result<()> {
    use std::io::Write;
    let num = csv_num;
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(
        w,
        "k,time_s,cost,grad_norm,radius,rho,accepted,inner_iterations,tcg_stop"
    )?;
    for h in history {
        let stop = h.tcg_stop.map(|s| format!("{s:?}")).unwrap_or_default();
        writeln!(
            w,
            "{},{},{},{},{},{},{},{},{}",
            h.k,
            h.time_s,
            num(h.cost),
            num(h.grad_norm),
            num(h.radius),
            num(h.rho),
            h.accepted,
            h.inner_iterations,
            stop
        )?;
    }
    w.flush()
}

fn add_truth_metrics(
    a: &SolveArgs,
    g: &PoseGraph,
    poses: &[pudq::Pose2],
    summary: &mut serde_json::Value,
) -> Result<(), Box<dyn std::error::Error>> {
    if let Some(tp) = &a.truth {
        let truth = read(tp, &a.read, false)?;
        let (m, _) = metrics(&g.with_poses(poses), &truth)?;
        println!(
            "  vs {}: RPE-L {:.6e}, RPE-E {:.6e}, ATE {:.6e}",
            tp.display(),
            m.rpe_l,
            m.rpe_e,
            m.ate
        );
        summary["rpe_l"] = json!(m.rpe_l);
        summary["rpe_e"] = json!(m.rpe_e);
        summary["ate"] = json!(m.ate);
    }
    Ok(())
}

fn solve_sync(a: &SolveArgs, g: &PoseGraph) -> CmdResult {
    let (poses, mut summary) = if a.solver == "sdp-exact" {
        let r = sesync::sdp::solve_sdp(g)?;
        println!(
            "{}: exact SDP (clarabel): status {}, value {:.10e}, rounded cost {:.10e}, eigenvalues of Z: {:.3e} {:.3e} {:.3e}, {:.3} s",
            a.input.display(),
            r.status,
            r.value,
            r.rounded_cost,
            r.z_eigenvalues[0],
            r.z_eigenvalues[1],
            r.z_eigenvalues.get(2).copied().unwrap_or(0.0),
            r.time_s
        );
        let summary = json!({
            "solver": "sdp-exact", "iterations": r.iterations, "inner_iterations": 0,
            "cost": r.rounded_cost, "sdp_value": r.value, "grad_norm": null, "time_s": r.time_s,
            "stop": r.status, "certified": r.rank_two && (r.solved || r.status == "AlmostSolved"),
            "raw_sdp_value": r.raw_value, "dual_value": r.dual_value,
            "lambda_min": null, "rank": 2,
        });
        (r.poses, summary)
    } else {
        let form = if a.solver == "sesync" {
            sesync::Formulation::Simplified
        } else {
            sesync::Formulation::Explicit
        };
        let mut s = sesync::SyncSettings::default();
        s.rtr.grad_tol = a.grad_tol;
        s.time_limit = a.time_limit;
        let r = sesync::solve(g, form, &s)?;
        if a.verbose {
            for (rank, h) in &r.histories {
                println!("rank {rank}:");
                for i in h {
                    print_iteration(i);
                }
            }
        }
        let t = &r.time;
        println!(
            "{}: {} staircase: {} at rank {}, lambda_min {:.3e}, SDP value {:.10e}, rounded cost {:.10e}, relative gap bound {:.3e}; {} iterations, {} inner; {:.3} s (data {:.3}, init {:.3}, staircase {:.3}, certification {:.3}, rounding {:.3})",
            a.input.display(),
            a.solver,
            r.outcome.name(),
            r.rank,
            r.lambda_min,
            r.sdp_value,
            r.rounded_cost,
            r.relative_gap,
            r.iterations,
            r.inner_iterations,
            t.total,
            t.data,
            t.init,
            t.staircase,
            t.certification,
            t.rounding
        );
        if let Some(trace) = &a.trace {
            // One trace over all ranks, iterations numbered consecutively.
            let mut all = Vec::new();
            for (_, h) in &r.histories {
                let base = all.len();
                all.extend(h.iter().map(|i| rtr::IterInfo {
                    k: base + i.k,
                    ..i.clone()
                }));
            }
            write_trace(trace, &all).map_err(|e| format!("{}: {e}", trace.display()))?;
        }
        let last = r.histories.last().and_then(|(_, h)| h.last());
        let summary = json!({
            "solver": a.solver, "iterations": r.iterations, "inner_iterations": r.inner_iterations,
            "cost": r.rounded_cost, "sdp_value": r.sdp_value, "grad_norm": last.map(|i| i.grad_norm),
            "time_s": t.total, "stop": r.outcome.name(), "certified": r.certified,
            "lambda_min": r.lambda_min, "rank": r.rank, "relative_gap": r.relative_gap,
            "lower_bound": r.lower_bound,
            "time_split": {"data": t.data, "init": t.init, "staircase": t.staircase, "certification": t.certification, "rounding": t.rounding},
        });
        (r.poses, summary)
    };
    if let Some(out) = &a.output {
        posegraph::write_g2o(&g.with_poses(&poses), out)?;
    }
    add_truth_metrics(a, g, &poses, &mut summary)?;
    Ok(summary)
}

/// The Cayley-map SDP (Sec. 4 of the second paper, planar): certified global minimum of the Cayley
/// objective with the file's information matrices, anchored at the initialization's anchor pose.
fn solve_cayley(a: &SolveArgs, g: &PoseGraph) -> CmdResult {
    if g.num_vertices() > CAYLEY_MAX_POSES {
        return Err(format!(
            "{}: {} poses; cayley-sdp is practical up to ~100-150 poses (results/cayley_timing.csv) and refuses more than {CAYLEY_MAX_POSES}: use --solver pudq-rtr",
            a.input.display(),
            g.num_vertices()
        )
        .into());
    }
    let t = Instant::now();
    let init = posegraph::initialize(g, a.init, a.seed)?;
    let init_s = t.elapsed().as_secs_f64();
    let cg = cayley::graph::CayleyGraph::from_pose_graph(g, init[g.anchor()]);
    let opts = cayley::SdpOptions {
        time_limit: a.time_limit,
        ..Default::default()
    };
    let r = cg.sdp_solve(cayley::pose::Redundant::ALL, &opts)?;
    let time_s = t.elapsed().as_secs_f64();
    let p = &r.polished;
    println!(
        "{}: Cayley SDP (clarabel): status {}, log SVR {:.2}, SDP value {:.10e}, polished cost {:.10e}, gap {:.2e}, {}; lifted side {}, {} constraints; {:.3} s (init {:.3}, SDP {:.3}, polish {:.3})",
        a.input.display(),
        r.status,
        r.log_svr,
        r.sdp_cost,
        p.solution.cost,
        r.relative_gap,
        if r.certified {
            "certified global minimum"
        } else {
            "NOT certified"
        },
        r.lifted_size,
        r.num_constraints,
        time_s,
        init_s,
        r.sdp_time_s,
        p.time_s
    );
    // serde_json writes a non-finite number as null.
    let mut summary = json!({
        "solver": "cayley-sdp", "objective": "cayley", "iterations": r.sdp_iterations,
        "inner_iterations": p.iterations, "cost": p.solution.cost, "sdp_value": r.sdp_cost,
        "grad_norm": p.grad_norm, "time_s": time_s, "init_s": init_s, "stop": r.status,
        "certified": r.certified, "log_svr": r.log_svr, "relative_gap": r.relative_gap,
        "lifted_size": r.lifted_size, "constraints": r.num_constraints,
    });
    let poses = &p.solution.poses;
    if let Some(out) = &a.output {
        posegraph::write_g2o(&g.with_poses(poses), out)?;
    }
    add_truth_metrics(a, g, poses, &mut summary)?;
    Ok(summary)
}

fn solve_lm(a: &SolveArgs, g: &PoseGraph) -> CmdResult {
    let t = Instant::now();
    let init = posegraph::initialize(g, a.init, a.seed)?;
    let init_s = t.elapsed().as_secs_f64();
    let method = match a.lm_method.as_str() {
        "lm" => lm::Method::LevenbergMarquardt,
        "gn" => lm::Method::GaussNewton,
        other => return Err(format!("unknown --lm-method '{other}' (expected lm or gn)").into()),
    };
    let s = lm::LmSettings {
        method,
        weights: a.information.parse()?,
        grad_tol: a.grad_tol,
        max_iterations: a.max_iterations.min(100_000),
        ..Default::default()
    };
    let mut printer = print_iteration;
    let mut silent = rtr::Silent;
    let observer: &mut dyn rtr::Observer = if a.verbose { &mut printer } else { &mut silent };
    let r = lm::solve(g, &init, &s, observer)?;
    let p = &r.profile;
    println!(
        "{}: {} init {:.4} s; lm-se2 ({} information, {}): {} iterations, {} factorizations, cost {:.10e}, |grad| {:.3e}, {:.4} s (symbolic {:.4}, linearize {:.4}, factor {:.4}, solve {:.4}, evaluate {:.4}), stop: {}",
        a.input.display(),
        a.init.name(),
        init_s,
        a.information,
        a.lm_method,
        r.report.iterations,
        r.factorizations,
        r.report.cost,
        r.report.grad_norm,
        p.total,
        p.symbolic,
        p.linearize,
        p.factor,
        p.solve,
        p.evaluate,
        r.report.stop.name()
    );
    if let Some(out) = &a.output {
        posegraph::write_g2o(&g.with_poses(&r.poses), out)?;
    }
    if let Some(trace) = &a.trace {
        write_trace(trace, &r.report.history).map_err(|e| format!("{}: {e}", trace.display()))?;
    }
    let mut summary = json!({
        "solver": "lm-se2", "iterations": r.report.iterations, "inner_iterations": r.factorizations,
        "cost": r.report.cost, "grad_norm": r.report.grad_norm, "time_s": p.total, "stop": r.report.stop.name(),
        "init": a.init.name(), "init_time_s": init_s, "information": a.information, "method": a.lm_method,
        "profile": {"symbolic": p.symbolic, "linearize": p.linearize, "factor": p.factor, "solve": p.solve, "evaluate": p.evaluate},
    });
    add_truth_metrics(a, g, &r.poses, &mut summary)?;
    Ok(summary)
}

fn solve(a: SolveArgs) -> CmdResult {
    let g = read(&a.input, &a.read, true)?;
    if a.solver == "lm-se2" {
        return solve_lm(&a, &g);
    }
    if a.solver == "cayley-sdp" {
        return solve_cayley(&a, &g);
    }
    if a.solver != "pudq-rtr" {
        return solve_sync(&a, &g);
    }
    let information: InformationModel = a.information.parse()?;
    let t = Instant::now();
    let init = posegraph::initialize(&g, a.init, a.seed)?;
    let init_s = t.elapsed().as_secs_f64();
    let settings = PgoSettings {
        rtr: rtr::Settings {
            grad_tol: a.grad_tol,
            max_iterations: a.max_iterations,
            time_limit: a.time_limit,
            ..Default::default()
        },
        information,
        preconditioner: a.preconditioner,
    };
    let mut printer = print_iteration;
    let mut silent = rtr::Silent;
    let observer: &mut dyn rtr::Observer = if a.verbose { &mut printer } else { &mut silent };
    let result = pudq_pgo::solve(&g, &init, &settings, observer)?;
    let r = &result.report;
    if let Some(out) = &a.output {
        posegraph::write_g2o(&g.with_poses(&result.poses), out)?;
    }
    if let Some(trace) = &a.trace {
        write_trace(trace, &r.history).map_err(|e| format!("{}: {e}", trace.display()))?;
    }
    println!(
        "{}: {} init {:.4} s; pudq-rtr ({} information, {} preconditioner): {} iterations, {} inner, cost {:.10e}, |grad| {:.3e}, {:.4} s, stop: {}",
        a.input.display(),
        a.init.name(),
        init_s,
        information.name(),
        a.preconditioner.name(),
        r.iterations,
        r.inner_iterations,
        r.cost,
        r.grad_norm,
        result.time_s,
        r.stop.name()
    );
    if result.cholesky_failures > 0 {
        eprintln!(
            "warning: the Cholesky preconditioner failed {} time(s); Jacobi was used there",
            result.cholesky_failures
        );
    }
    let mut summary = json!({
        "solver": "pudq-rtr",
        "iterations": r.iterations,
        "inner_iterations": r.inner_iterations,
        "cost": r.cost,
        "grad_norm": r.grad_norm,
        "time_s": result.time_s,
        "setup_time_s": result.setup_time_s,
        "stop": r.stop.name(),
        "init": a.init.name(),
        "init_time_s": init_s,
        "information": information.name(),
        "preconditioner": a.preconditioner.name(),
    });
    add_truth_metrics(&a, &g, &result.poses, &mut summary)?;
    Ok(summary)
}

fn table1_cmd(a: Table1Args) -> CmdResult {
    let start = Instant::now();
    let data_dir = match &a.data_dir {
        Some(d) => d.clone(),
        None => default_data_dir()?,
    };
    let data_label = if data_dir.join("manifest.json").is_file() {
        "generated"
    } else {
        "published"
    };
    let datasets: Vec<String> = if a.quick {
        vec!["Grid1000".to_string()]
    } else {
        a.datasets
            .clone()
            .unwrap_or_else(|| table1::DATASETS.iter().map(|s| s.to_string()).collect())
    };
    let solvers: Vec<String> = a
        .solvers
        .clone()
        .unwrap_or_else(|| table1::SOLVERS.iter().map(|s| s.to_string()).collect());
    for s in &solvers {
        let (base, init) = table1::split_solver(s);
        if !SOLVERS.contains(&base) || !["chordal", "odometry", "random", "file"].contains(&init) {
            return Err(format!("unknown solver '{s}' (expected NAME or NAME:INIT)").into());
        }
    }
    println!(
        "table1: {} datasets x {} solvers from {} ({data_label}) -> {}",
        datasets.len(),
        solvers.len(),
        data_dir.display(),
        a.out.display()
    );
    let sweep = table1::Sweep {
        data_dir: data_dir.clone(),
        data_label: data_label.to_string(),
        out: a.out.clone(),
        datasets: datasets.clone(),
        solvers: solvers.clone(),
        trials: a.trials.clone(),
        force: a.force,
        timeout: a.timeout,
    };
    let summary = table1::run(&sweep)?;
    let md = report::render(&summary.rows, data_label, &solvers);
    let md_path = a.out.join("table1.md");
    std::fs::write(&md_path, &md).map_err(|e| format!("{}: {e}", md_path.display()))?;
    let mut figures: Vec<PathBuf> = Vec::new();
    match plots::fig4(&summary.rows, data_label, &a.out) {
        Ok(f) => figures.extend(f),
        Err(e) => eprintln!("warning: figure 4: {e}"),
    }
    // Figure 3 and the convergence figure on one representative trial.
    let rep = ["M3500", "Grid1000", "city10000"]
        .iter()
        .find(|d| datasets.iter().any(|x| x == *d))
        .map(|d| d.to_string());
    if let Some(d) = rep {
        let k = if summary.rows.iter().any(|r| r.dataset == d && r.trial == 2) {
            2
        } else {
            1
        };
        let est = a
            .out
            .join("estimates")
            .join(format!("{d}_{k}_pudq-rtr.g2o"));
        let noisy = data_dir.join(format!("{d}_{k}.g2o"));
        let truth = data_dir.join(format!("{d}_ground_truth.g2o"));
        if est.is_file() {
            let ro = ReadOptions::default();
            let r = (|| -> Result<Vec<PathBuf>, Box<dyn std::error::Error>> {
                let (g, e, t) = (
                    posegraph::read_g2o(&noisy, &ro)?,
                    posegraph::read_g2o(&est, &ro)?,
                    posegraph::read_g2o(&truth, &ro)?,
                );
                plots::fig3(&g, &e, &t, &format!("{d}_{k}"), &a.out)
            })();
            match r {
                Ok(f) => figures.extend(f),
                Err(e) => eprintln!("warning: figure 3: {e}"),
            }
        }
        match plots::convergence(&a.out, &d, k, &solvers) {
            Ok(f) => figures.extend(f),
            Err(e) => eprintln!("warning: convergence figure: {e}"),
        }
    }
    print!("{md}");
    Ok(json!({
        "rows_run": summary.run,
        "rows_skipped": summary.skipped,
        "failures": summary.failures,
        "wall_time_s": start.elapsed().as_secs_f64(),
        "csv": summary.csv.display().to_string(),
        "md": md_path.display().to_string(),
        "figures": figures.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "data": data_label,
        "data_dir": data_dir.display().to_string(),
    }))
}

/// The project's generated datasets, `datasets/generated`, made on first use (deterministic: seed 1,
/// the five published noise levels, one trial each).
fn default_data_dir() -> Result<PathBuf, Box<dyn std::error::Error>> {
    let dir = PathBuf::from("datasets/generated");
    let manifest = dir.join("manifest.json");
    let complete = std::fs::read_to_string(&manifest)
        .ok()
        .and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok())
        .is_some_and(|m| {
            table1::DATASETS
                .iter()
                .all(|d| m["datasets"][d].is_object())
        });
    if !complete {
        println!(
            "generating the default datasets into {} (first use) ...",
            dir.display()
        );
        for (name, gw) in [
            ("Grid1000", datagen::truth::GridWorld::grid1000()),
            ("M3500", datagen::truth::GridWorld::manhattan(3500)),
            ("city10000", datagen::truth::GridWorld::city(10000)),
        ] {
            datagen::generate(&default_spec(name, gw, &dir))?;
        }
    }
    Ok(dir)
}

fn default_spec(name: &str, gw: datagen::truth::GridWorld, out: &Path) -> datagen::GenerateSpec {
    datagen::GenerateSpec {
        source: datagen::GraphSource::Preset(gw),
        name: name.to_string(),
        sigma_w: table1::PUBLISHED_SIGMA_W.to_vec(),
        trials: 1,
        seed: 1,
        scale: datagen::WishartScale::PerDof,
        model: datagen::NoiseModel::Euclidean,
        out: out.to_path_buf(),
    }
}

fn generate_cmd(a: GenerateArgs) -> CmdResult {
    let t = Instant::now();
    let (source, default_name) = match a.graph.as_str() {
        "grid1000" => {
            let mut g = datagen::truth::GridWorld::grid1000();
            g.n = a.n.unwrap_or(1000);
            (
                datagen::GraphSource::Preset(g),
                if a.n.is_none() {
                    "Grid1000".to_string()
                } else {
                    format!("Grid{}", a.n.unwrap_or(1000))
                },
            )
        }
        "manhattan" => {
            let n = a.n.unwrap_or(3500);
            (
                datagen::GraphSource::Preset(datagen::truth::GridWorld::manhattan(n)),
                format!("M{n}"),
            )
        }
        "city" => {
            let n = a.n.unwrap_or(10000);
            (
                datagen::GraphSource::Preset(datagen::truth::GridWorld::city(n)),
                format!("city{n}"),
            )
        }
        file => {
            let p = PathBuf::from(file);
            if !p.is_file() {
                return Err(format!(
                    "--graph {file}: not a preset (grid1000, manhattan, city) nor a file"
                )
                .into());
            }
            let stem = p
                .file_stem()
                .map(|s| s.to_string_lossy().replace("_ground_truth", ""))
                .unwrap_or_default();
            (datagen::GraphSource::File(p), stem)
        }
    };
    let spec = datagen::GenerateSpec {
        source,
        name: a.name.clone().unwrap_or(default_name),
        sigma_w: a.sigma_w.clone(),
        trials: a.trials,
        seed: a.seed,
        scale: a.wishart,
        model: a.noise,
        out: a.out.clone(),
    };
    let written = datagen::generate(&spec)?;
    for w in &written {
        println!("wrote {}", w.display());
    }
    Ok(json!({
        "name": spec.name,
        "files": written.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "trials": written.len().saturating_sub(2),
        "seed": a.seed,
        "generator_version": datagen::GENERATOR_VERSION,
        "time_s": t.elapsed().as_secs_f64(),
    }))
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn bench_cmd(a: BenchArgs) -> CmdResult {
    let dir = match &a.data_dir {
        Some(d) => d.clone(),
        None => default_data_dir()?,
    };
    let exe = std::env::current_exe()?;
    let runs = a.runs.max(1);
    let mut cells = Vec::new();
    println!(
        "median of {runs} runs, seconds (solve; initialization separately where the solver reports it)"
    );
    println!(
        "{:<14} {:<12} {:>10} {:>10} {:>6}",
        "file", "solver", "solve_s", "init_s", "iters"
    );
    for f in &a.files {
        let input = dir.join(format!("{f}.g2o"));
        if !input.is_file() {
            return Err(format!("{}: not found", input.display()).into());
        }
        for s in &a.solvers {
            let (mut times, mut inits, mut iters) = (Vec::new(), Vec::new(), 0);
            for _ in 0..runs {
                let out = std::process::Command::new(&exe)
                    .args(["solve", "--solver", s])
                    .arg("--input")
                    .arg(&input)
                    .output()?;
                if !out.status.success() {
                    return Err(format!(
                        "{f} {s}: {}",
                        String::from_utf8_lossy(&out.stderr).trim()
                    )
                    .into());
                }
                let text = String::from_utf8_lossy(&out.stdout);
                let j: serde_json::Value =
                    serde_json::from_str(text.lines().last().unwrap_or("{}"))?;
                times.push(j["time_s"].as_f64().unwrap_or(f64::NAN));
                if let Some(i) = j["init_time_s"]
                    .as_f64()
                    .or(j["time_split"]["init"].as_f64())
                {
                    inits.push(i);
                }
                iters = j["iterations"].as_u64().unwrap_or(0);
            }
            let (t, i) = (median(&mut times), median(&mut inits));
            println!("{f:<14} {s:<12} {t:>10.4} {i:>10.4} {iters:>6}");
            cells.push(json!({"file": f, "solver": s, "solve_s": t, "init_s": if i.is_finite() { json!(i) } else { json!(null) }, "iterations": iters}));
        }
    }
    Ok(json!({"runs": runs, "data_dir": dir.display().to_string(), "cells": cells}))
}
