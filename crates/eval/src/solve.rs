//! `pgo solve`: one solver on one graph, the estimate as g2o, a per-iteration trace, and the truth's
//! metrics.

use crate::evaluate::metrics;
use crate::interrupt;
use crate::progress::Progress;
use crate::{CmdResult, ReadArgs, csv_num, read};
use clap::Args;
use posegraph::{InitMethod, PoseGraph};
use pudq_pgo::{InformationModel, PgoSettings, Preconditioner};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `pgo solve`.
#[derive(Args)]
pub(crate) struct SolveArgs {
    /// Solver: one of the built-in ones, or `external:NAME` from the solver registry.
    #[arg(long, default_value = "pudq-rtr", value_parser = parse_solver)]
    solver: String,
    /// The registry of external solvers (default: solvers.toml here, else at the repository root).
    #[arg(long)]
    solvers_file: Option<PathBuf>,
    /// External solvers: do not run the registry's setup command (a sweep runs it once).
    #[arg(long)]
    skip_setup: bool,
    /// Threads: built-in solvers, of the sparse Cholesky factorizations (faer's rayon parallelism;
    /// 1 is sequential); external solvers, the value of `{threads}`.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Input pose graph (g2o / TORO).
    #[arg(long)]
    input: PathBuf,
    /// Output g2o file with the estimate.
    #[arg(long)]
    output: Option<PathBuf>,
    /// Initialization (`file` = the VERTEX poses of the input).
    #[arg(long, value_enum, default_value_t = InitMethod::Chordal)]
    init: InitMethod,
    /// Seed of the random initialization.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// How the stored information matrices are read: se2 or euclidean (pudq-rtr, lm-se2), isotropic
    /// (lm-se2: SE-Sync's weights).
    #[arg(long, value_enum, default_value_t = lm::Weights::Se2)]
    information: lm::Weights,
    /// lm-se2 only: lm (Levenberg-Marquardt) or gn (Gauss-Newton).
    #[arg(long, value_enum, default_value_t = lm::Method::LevenbergMarquardt)]
    lm_method: lm::Method,
    /// lm-se2 only: how the damped normal equations are solved (`auto`: cholesky for small
    /// factorizations, amg-preconditioned CG for large maps).
    #[arg(long, value_enum, default_value_t = lm::LinearSolver::Auto)]
    lm_linear_solver: lm::LinearSolver,
    /// tCG preconditioner (`auto`: cholesky for small factorizations, amg for large maps; `none` is
    /// the paper's unpreconditioned method).
    #[arg(long, value_enum, default_value_t = Preconditioner::Auto)]
    preconditioner: Preconditioner,
    /// pudq-rtr only: the initial trust-region radius Delta_0 (the paper's 100; scaled to the data
    /// like the other absolute settings). The radius is measured in the preconditioner's norm, about
    /// the square root of the cost decrease a step may make, so a map of 10^6 poses spends its first
    /// iterations doubling it.
    #[arg(long, default_value_t = 100.0)]
    initial_radius: f64,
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
    /// sesync, cartan-sync, cpl-sync: return the rounded estimate without the local polish (SE-Sync
    /// C++'s output).
    #[arg(long)]
    no_polish: bool,
    #[command(flatten)]
    read: ReadArgs,
}

/// The `pgo solve --solver` names. `cayley-sdp` (the Cayley-map relaxation of `crates/cayley`)
/// minimizes a different objective and is practical only up to ~100-150 poses.
pub(crate) const SOLVERS: [&str; 7] = [
    "pudq-rtr",
    "sesync",
    "cartan-sync",
    "cpl-sync",
    "sdp-exact",
    "lm-se2",
    "cayley-sdp",
];

/// A built-in solver name or `external:NAME`.
pub(crate) fn parse_solver(s: &str) -> Result<String, String> {
    if SOLVERS.contains(&s) || s.strip_prefix("external:").is_some_and(|n| !n.is_empty()) {
        Ok(s.to_string())
    } else {
        Err(format!(
            "unknown solver '{s}' (expected {}, or external:NAME from the solver registry)",
            SOLVERS.join(", ")
        ))
    }
}

/// Largest graph `cayley-sdp` accepts (clarabel needs minutes beyond ~150 poses).
const CAYLEY_MAX_POSES: usize = 1000;

/// Prints one manopt-style line per outer iteration.
pub(crate) fn print_iteration(i: &rtr::IterInfo) -> bool {
    if i.k == 0 {
        println!(
            "iter {:>4}  cost {:.10e}  |grad| {:.4e}  radius {:.3e}",
            0, i.cost, i.grad_norm, i.radius
        );
    } else {
        println!(
            "iter {:>4}  cost {:.10e}  |grad| {:.4e}  {}  rho {:+.3e}  radius {:.3e}  inner {:>4}{}",
            i.k,
            i.cost,
            i.grad_norm,
            if i.accepted { "acc" } else { "REJ" },
            i.rho,
            i.radius,
            i.inner_iterations,
            // LM-SE2 has no tCG.
            i.tcg_stop.map_or(String::new(), |s| format!("  {s:?}"))
        );
    }
    true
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

/// With `--truth`: adds `rpe_l`, `rpe_e`, `ate` (each with `suffix`) of `poses` to the summary.
fn add_truth_metrics(
    a: &SolveArgs,
    g: &PoseGraph,
    poses: &[pudq::Pose2],
    summary: &mut serde_json::Value,
    suffix: &str,
) -> Result<(), Box<dyn std::error::Error>> {
    if let Some(tp) = &a.truth {
        let truth = read(tp, &a.read, false)?;
        let (m, _) = metrics(&g.with_poses(poses), &truth)?;
        println!(
            "  {}vs {}: RPE-L {:.6e}, RPE-E {:.6e}, ATE {:.6e}",
            if suffix.is_empty() {
                ""
            } else {
                "before polish "
            },
            tp.display(),
            m.rpe_l,
            m.rpe_e,
            m.ate
        );
        summary[format!("rpe_l{suffix}")] = json!(m.rpe_l);
        summary[format!("rpe_e{suffix}")] = json!(m.rpe_e);
        summary[format!("ate{suffix}")] = json!(m.ate);
    }
    Ok(())
}

fn solve_sync(a: &SolveArgs, g: &PoseGraph, progress: &Progress) -> Solved {
    let (poses, summary) = if a.solver == "sdp-exact" {
        let r = sesync::sdp::solve_sdp(g)?;
        progress.done();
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
        s.polish = !a.no_polish;
        let r = if a.solver == "cpl-sync" {
            sesync::complex::solve(g, &s)?
        } else {
            sesync::solve(g, form, &s)?
        };
        progress.done();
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
            "{}: {} staircase: {} at rank {}, lambda_min {:.3e} (>= {:.3e}), SDP value {:.10e}, rounded cost {:.10e}, polished {}, lower bound {:.10e}, relative gap {:.3e}, {}; {} iterations, {} inner; {:.3} s (data {:.3}, init {:.3}, staircase {:.3}, certification {:.3}, rounding and polish {:.3})",
            a.input.display(),
            a.solver,
            r.outcome.name(),
            r.rank,
            r.lambda_min,
            r.lambda_min_lower,
            r.sdp_value,
            r.rounded_cost,
            r.polished_cost
                .map_or("off".to_string(), |c| format!("{c:.10e}")),
            r.lower_bound,
            r.relative_gap,
            if r.certified {
                "certified global minimum"
            } else {
                "NOT certified"
            },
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
        let mut summary = json!({
            "solver": a.solver, "iterations": r.iterations, "inner_iterations": r.inner_iterations,
            "cost": r.cost, "rounded_cost": r.rounded_cost, "polished_cost": r.polished_cost,
            "sdp_value": r.sdp_value, "grad_norm": last.map(|i| i.grad_norm),
            "time_s": t.total, "stop": r.outcome.name(), "certified": r.certified,
            "relaxation_solved": r.relaxation_solved, "relaxation_exact": r.relaxation_exact,
            "lambda_min": r.lambda_min, "lambda_min_lower": r.lambda_min_lower, "rank": r.rank,
            "relative_gap": r.relative_gap, "lower_bound": r.lower_bound,
            "time_split": {"data": t.data, "init": t.init, "staircase": t.staircase, "certification": t.certification, "rounding": t.rounding},
        });
        if r.polished_cost.is_some() {
            add_truth_metrics(a, g, &r.rounded_poses, &mut summary, "_unpolished")?;
        }
        (r.poses, summary)
    };
    Ok((poses, summary))
}

/// The Cayley-map SDP (Sec. 4 of the second paper, planar): certified global minimum of the Cayley
/// objective with the file's information matrices, anchored at the initialization's anchor pose.
fn solve_cayley(a: &SolveArgs, g: &PoseGraph, progress: &Progress) -> Solved {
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
    progress.done();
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
    let summary = json!({
        "solver": "cayley-sdp", "objective": "cayley", "iterations": r.sdp_iterations,
        "inner_iterations": p.iterations, "cost": p.solution.cost, "sdp_value": r.sdp_cost,
        "grad_norm": p.grad_norm, "time_s": time_s, "init_s": init_s, "stop": r.status,
        "certified": r.certified, "log_svr": r.log_svr, "relative_gap": r.relative_gap,
        "lifted_size": r.lifted_size, "constraints": r.num_constraints,
    });
    Ok((p.solution.poses.clone(), summary))
}

fn solve_lm(a: &SolveArgs, g: &PoseGraph, progress: &Progress) -> Solved {
    let t = Instant::now();
    let init = posegraph::initialize(g, a.init, a.seed)?;
    let init_s = t.elapsed().as_secs_f64();
    let method = a.lm_method;
    let s = lm::LmSettings {
        method,
        weights: a.information,
        grad_tol: a.grad_tol,
        max_iterations: a.max_iterations.min(100_000),
        scale_reference: scale_reference(a.init),
        linear_solver: a.lm_linear_solver,
        ..Default::default()
    };
    progress.phase("lm-se2: setup");
    let mut printer = print_iteration;
    let mut shown = progress.iterations("lm-se2");
    let observer: &mut dyn rtr::Observer = if a.verbose { &mut printer } else { &mut shown };
    let r = lm::solve(g, &init, &s, observer)?;
    progress.done();
    let p = &r.profile;
    println!(
        "{}: {} init {:.4} s; lm-se2 ({} information, {}, {}): {} iterations, {} factorizations{}, cost {:.10e}, |grad| {:.3e}, {:.4} s (symbolic {:.4}, linearize {:.4}, factor {:.4}, solve {:.4}, evaluate {:.4}), stop: {}",
        a.input.display(),
        a.init.name(),
        init_s,
        a.information.name(),
        a.lm_method.name(),
        r.linear_solver.name(),
        r.report.iterations,
        r.factorizations,
        r.cg_iterations
            .map(|c| format!(" ({c} CG steps)"))
            .unwrap_or_default(),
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
    if let Some(trace) = &a.trace {
        write_trace(trace, &r.report.history).map_err(|e| format!("{}: {e}", trace.display()))?;
    }
    let summary = json!({
        "solver": "lm-se2", "iterations": r.report.iterations, "inner_iterations": r.factorizations,
        "cost": r.report.cost, "grad_norm": r.report.grad_norm, "time_s": p.total, "stop": r.report.stop.name(),
        "init": a.init.name(), "init_time_s": init_s, "information": a.information.name(), "method": a.lm_method.name(),
        "linear_solver": r.linear_solver.name(), "cg_iterations": r.cg_iterations,
        "profile": {"symbolic": p.symbolic, "linearize": p.linearize, "factor": p.factor, "solve": p.solve, "evaluate": p.evaluate},
    });
    Ok((r.poses, summary))
}

/// The chordal start judges the data's scale itself; any other start has it computed.
fn scale_reference(init: InitMethod) -> posegraph::ScaleReference {
    match init {
        InitMethod::Chordal => posegraph::ScaleReference::Start,
        _ => posegraph::ScaleReference::Chordal,
    }
}

/// An estimate and the solver's JSON summary.
type Solved = Result<(Vec<pudq::Pose2>, serde_json::Value), Box<dyn std::error::Error>>;

/// Runs `pgo solve`. A run whose estimate is unusable (non-finite poses or cost, or the solver's
/// stop `non_finite`) is a failure: no estimate is written, the summary is still printed with
/// `"status": "failed"`, and the exit status is non-zero. An iterative solve stopped by Ctrl-C
/// ([`interrupt`]) writes the estimate it reached, prints its summary with
/// `"status": "interrupted"` (stop `interrupted`), and exits non-zero as well.
pub(crate) fn run(a: SolveArgs) -> CmdResult {
    posegraph::sparse::set_threads(a.threads);
    let g = read(&a.input, &a.read, true)?;
    if a.init == InitMethod::File {
        // An edge-only file holds no poses: say so naming the file, before any solver starts.
        g.declared_poses(&a.input.display().to_string())?;
    }
    // After reading, so that the reader's warnings are not drawn over; `--verbose` prints its own.
    let progress = Progress::on_terminal(!a.verbose);
    progress.phase(match a.solver.as_str() {
        s if s.starts_with("external:") => format!("{s}: running"),
        "pudq-rtr" | "lm-se2" => format!("{}: {} initialization", a.solver, a.init.name()),
        s => format!("{s}: solving"),
    });
    if matches!(
        a.solver.as_str(),
        "pudq-rtr" | "lm-se2" | "sesync" | "cartan-sync" | "cpl-sync"
    ) {
        interrupt::install();
    }
    let (poses, mut summary) = match a.solver.as_str() {
        s if s.starts_with("external:") => solve_external(&a, &g, &progress)?,
        "lm-se2" => solve_lm(&a, &g, &progress)?,
        "cayley-sdp" => solve_cayley(&a, &g, &progress)?,
        "pudq-rtr" => solve_pudq(&a, &g, &progress)?,
        _ => solve_sync(&a, &g, &progress)?,
    };
    let cost_finite = summary["cost"].as_f64().is_some_and(f64::is_finite);
    let poses_finite = poses.iter().all(|p| p.is_finite());
    if summary["stop"] == "non_finite" || !cost_finite || !poses_finite {
        let why = format!(
            "{}: {} failed: {} (stop {}); no estimate written",
            a.input.display(),
            a.solver,
            if poses_finite {
                "the cost is not finite"
            } else {
                "the estimate has non-finite poses"
            },
            summary["stop"].as_str().unwrap_or("?")
        );
        return not_ok(summary, "failed", why);
    }
    if let Some(out) = &a.output {
        posegraph::write_g2o_with_poses(&g, &poses, out)?;
    }
    // Every solver's estimate in both objectives, so solvers compare on them too.
    summary["cost_se2"] = json!(pudq_pgo::objective(&g, &poses, InformationModel::Se2)?);
    summary["cost_isotropic"] = json!(sesync::isotropic_cost(&g, &poses)?);
    add_truth_metrics(&a, &g, &poses, &mut summary, "")?;
    if summary["stop"] == "interrupted" {
        let why = format!(
            "{}: {} interrupted after {} iteration(s){}",
            a.input.display(),
            a.solver,
            summary["iterations"],
            match &a.output {
                Some(out) => format!("; the estimate reached was written to {}", out.display()),
                None => String::new(),
            }
        );
        return not_ok(summary, "interrupted", why);
    }
    summary["status"] = json!("ok");
    Ok(summary)
}

/// Ends `pgo solve` short of `"status": "ok"`: the summary is still printed, with `status`, and
/// `why` goes to stderr with a non-zero exit status.
fn not_ok(mut summary: serde_json::Value, status: &str, why: String) -> CmdResult {
    summary["status"] = json!(status);
    println!("{summary}");
    Err(why.into())
}

/// An external solver from the registry (`crate::external`): whole-process time, its own reported
/// numbers when it prints a JSON line.
fn solve_external(a: &SolveArgs, g: &PoseGraph, progress: &Progress) -> Solved {
    let name = a.solver.trim_start_matches("external:");
    let registry = crate::external::load(a.solvers_file.as_deref())?;
    let r = crate::external::run(
        &registry,
        name,
        g,
        &a.input,
        a.threads,
        a.time_limit,
        a.skip_setup,
    )?;
    progress.done();
    let rep = r.reported.clone().unwrap_or(serde_json::Value::Null);
    let cost = pudq_pgo::objective(g, &r.poses, InformationModel::Se2)?;
    println!(
        "{}: external solver {name} ({}): {:.4} s whole process{}, se2 cost {:.10e}",
        a.input.display(),
        registry.path.display(),
        r.wall_s,
        rep["time_s"]
            .as_f64()
            .map(|t| format!(" ({t:.4} s reported)"))
            .unwrap_or_default(),
        cost
    );
    let summary = json!({
        "solver": a.solver,
        "iterations": rep["iterations"].as_u64(),
        "inner_iterations": null,
        "cost": cost,
        "grad_norm": null,
        "time_s": r.wall_s,
        "reported_time_s": rep["time_s"].as_f64(),
        "init_time_s": r.init_s,
        "stop": rep["stop"].as_str().unwrap_or("external"),
        "reported": rep,
        "registry": registry.path.display().to_string(),
    });
    Ok((r.poses, summary))
}

/// PUDQ-RTR (Algorithm 1).
fn solve_pudq(a: &SolveArgs, g: &PoseGraph, progress: &Progress) -> Solved {
    let information = match a.information {
        lm::Weights::Se2 => InformationModel::Se2,
        lm::Weights::Euclidean => InformationModel::Euclidean,
        lm::Weights::Isotropic => {
            return Err(
                "pudq-rtr reads --information se2 or euclidean (isotropic is lm-se2's)".into(),
            );
        }
    };
    let t = Instant::now();
    let init = posegraph::initialize(g, a.init, a.seed)?;
    let init_s = t.elapsed().as_secs_f64();
    let settings = PgoSettings {
        rtr: rtr::Settings {
            grad_tol: a.grad_tol,
            max_iterations: a.max_iterations,
            time_limit: a.time_limit,
            delta0: a.initial_radius,
            ..PgoSettings::default().rtr
        },
        information,
        preconditioner: a.preconditioner,
        scale_reference: scale_reference(a.init),
        ..Default::default()
    };
    progress.phase("pudq-rtr: setup");
    let mut printer = print_iteration;
    let mut shown = progress.iterations("pudq-rtr");
    let observer: &mut dyn rtr::Observer = if a.verbose { &mut printer } else { &mut shown };
    let result = pudq_pgo::solve(g, &init, &settings, observer)?;
    progress.done();
    let r = &result.report;
    if let Some(trace) = &a.trace {
        write_trace(trace, &r.history).map_err(|e| format!("{}: {e}", trace.display()))?;
    }
    println!(
        "{}: {} init {:.4} s; pudq-rtr ({} information, {} preconditioner): {} iterations, {} inner, cost {:.10e}, |grad| {:.3e}, {:.4} s, stop: {}",
        a.input.display(),
        a.init.name(),
        init_s,
        information.name(),
        result.preconditioner.name(),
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
        "preconditioner": result.preconditioner.name(),
        "factorizations": result.factorizations,
    });
    if let (Some((entries, flops)), Some(m)) = (result.factor_size, summary.as_object_mut()) {
        m.insert("factor_entries".into(), entries.into());
        m.insert("factor_flops".into(), flops.into());
    }
    if let (Some(levels), Some(m)) = (&result.amg_levels, summary.as_object_mut()) {
        // Per level, finest first: [block rows, stored 3x3 blocks].
        m.insert("amg_levels".into(), serde_json::json!(levels));
    }
    Ok((result.poses, summary))
}
