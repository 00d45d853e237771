//! `pgo scaling`: how each solver's cost grows with the map. For each size N (default 1e3, 1e4,
//! 1e5, 1e6) a constant-density city (`pgo generate --graph city --n N`, one trial at sigma_w =
//! 3.2e-4) is generated on first use, and each solver runs as a child process, one at a time (the
//! timings are single-threaded and uncontended): whole-process wall time, the solver's own
//! initialization / setup / solve split, iterations, stop, peak resident memory (the child's
//! `ru_maxrss` from `wait4`; maps are generated in a child too, so no child inherits a large
//! high-water mark from this process) and RPE-L against the truth. `chordal` is the chordal initialization
//! alone (`pgo init`). Rows go to `scaling.csv` one at a time, fsynced, and a re-run skips the rows
//! of the same code version (failed rows are re-run); `scaling.{svg,png}` plots time and memory
//! against N on log-log axes with each solver's fitted slope (least squares from N = 1e4 up).

use crate::table1::{
    FolderLock, append_row, code_version, failure_status, finite, last_json, read_csv, self_exe,
    write_csv,
};
use crate::{CmdResult, plots};
use clap::Args;
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The scaling study's name for `pgo solve --solver pudq-rtr --preconditioner amg`.
const PUDQ_AMG: &str = "pudq-rtr-amg";
/// The scaling study's name for `pgo solve --solver lm-se2 --lm-linear-solver amg`.
const LM_AMG: &str = "lm-se2-amg";
/// The study's lines that pin a linear solver: name, `--solver`, and the flag with its value.
const PINNED: [(&str, &str, &str, &str); 4] = [
    ("pudq-rtr", "pudq-rtr", "--preconditioner", "cholesky"),
    (PUDQ_AMG, "pudq-rtr", "--preconditioner", "amg"),
    ("lm-se2", "lm-se2", "--lm-linear-solver", "cholesky"),
    (LM_AMG, "lm-se2", "--lm-linear-solver", "amg"),
];

/// Arguments of `pgo scaling`.
#[derive(Args)]
pub(crate) struct ScalingArgs {
    /// Comma-separated sizes (poses).
    #[arg(long, value_delimiter = ',', default_values_t = [1_000usize, 10_000, 100_000, 1_000_000])]
    sizes: Vec<usize>,
    /// Comma-separated solvers (`chordal`: the initialization alone; `pudq-rtr`: PUDQ-RTR with the
    /// Cholesky preconditioner; `pudq-rtr-amg`: with the multigrid; `lm-se2`: LM-SE2 with sparse
    /// Cholesky; `lm-se2-amg`: with multigrid-preconditioned CG; the default `auto` of each takes
    /// the faster of its two).
    #[arg(long, value_delimiter = ',', default_values_t = ["chordal".to_string(), "pudq-rtr".to_string(), PUDQ_AMG.to_string(), "lm-se2".to_string(), LM_AMG.to_string(), "sesync".to_string(), "cpl-sync".to_string()])]
    solvers: Vec<String>,
    /// Noise level of the generated trials.
    #[arg(long, default_value_t = 3.2e-4)]
    sigma_w: f64,
    /// Seed of the generated maps.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Where the generated maps live.
    #[arg(long, default_value = "datasets/scaling")]
    data_dir: PathBuf,
    /// Output folder (scaling.csv, scaling.svg/png).
    #[arg(long, default_value = "results/scaling")]
    out: PathBuf,
    /// Per-run timeout in seconds (the run is killed and recorded as `timeout`; larger sizes of the
    /// same solver are then skipped as impractical).
    #[arg(long, default_value_t = 900.0)]
    timeout: f64,
    /// Threads of each child's sparse Cholesky (`pgo solve --threads`); recorded per row.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Recompute rows already present.
    #[arg(long)]
    force: bool,
}

/// One row of `scaling.csv`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub(crate) struct ScalingRow {
    /// Poses.
    pub n: usize,
    /// Edges.
    pub m: usize,
    /// Solver (`chordal`: the initialization alone).
    pub solver: String,
    /// Threads of the sparse Cholesky (absent in tables written before the option: 1).
    #[serde(default = "one")]
    pub threads: usize,
    /// Whole-process wall time (read, initialize, solve, write), seconds.
    pub wall_s: Option<f64>,
    /// The initialization's time as the solver reports it.
    pub init_s: Option<f64>,
    /// Problem setup (patterns, symbolic factorization) as the solver reports it.
    pub setup_s: Option<f64>,
    /// The solve as the solver reports it.
    pub solve_s: Option<f64>,
    /// Outer iterations.
    pub iterations: Option<u64>,
    /// Numeric factorizations (pudq-rtr).
    pub factorizations: Option<u64>,
    /// Stop reason.
    pub stop: String,
    /// Peak resident memory of the process, MiB.
    pub peak_rss_mib: Option<f64>,
    /// RPE-L against the truth.
    pub rpe_l: Option<f64>,
    /// `ok`, `timeout`, `skipped: ...` or `failed: ...`.
    pub status: String,
    /// Code version.
    pub code_version: String,
}

fn one() -> usize {
    1
}

/// A finished child: status, output, wall time and peak RSS (KiB).
struct Measured {
    status: Option<std::process::ExitStatus>,
    stdout: String,
    stderr: String,
    wall_s: f64,
    maxrss_kib: Option<f64>,
    timed_out: bool,
}

/// Runs `cmd`, reaping it with `wait4` for its own resource usage; kills it after `timeout`.
fn run_measured(mut cmd: Command, timeout: f64) -> std::io::Result<Measured> {
    let start = Instant::now();
    let crate::external::Captured {
        mut child,
        out,
        err,
    } = crate::external::Captured::spawn(&mut cmd)?;
    let mut timed_out = false;
    #[cfg(unix)]
    let (status, maxrss) = {
        use std::os::unix::process::ExitStatusExt;
        let pid = child.id() as libc::pid_t;
        loop {
            let mut st: libc::c_int = 0;
            // SAFETY: rusage is plain data that wait4 fills; pid is our child's.
            let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
            // SAFETY: valid pointers to st and ru; WNOHANG polls.
            let r = unsafe { libc::wait4(pid, &mut st, libc::WNOHANG, &mut ru) };
            if r == pid {
                // ru_maxrss is in KiB on Linux.
                break (
                    Some(std::process::ExitStatus::from_raw(st)),
                    Some(ru.ru_maxrss as f64),
                );
            }
            if r < 0 {
                break (child.try_wait().ok().flatten(), None);
            }
            if !timed_out && start.elapsed().as_secs_f64() > timeout {
                crate::external::kill_group(&mut child);
                timed_out = true;
            }
            // Poll at 2% of the elapsed time (0.1-5 ms), so short runs are timed closely.
            let nap =
                (start.elapsed() / 50).clamp(Duration::from_micros(100), Duration::from_millis(5));
            std::thread::sleep(nap);
        }
    };
    #[cfg(not(unix))]
    let (status, maxrss) = (Some(child.wait()?), None);
    Ok(Measured {
        status,
        stdout: out.join().unwrap_or_default(),
        stderr: err.join().unwrap_or_default(),
        wall_s: start.elapsed().as_secs_f64(),
        maxrss_kib: maxrss,
        timed_out,
    })
}

/// The map of `n` poses (generated on first use): (noisy trial, truth, edges).
fn ensure_map(
    a: &ScalingArgs,
    exe: &std::path::Path,
    n: usize,
) -> Result<(PathBuf, PathBuf, usize), Box<dyn std::error::Error>> {
    let dir = a.data_dir.join(format!("city{n}-s{}", a.seed));
    let name = format!("city{n}");
    let trial = dir.join(format!("{name}_1.g2o"));
    let truth = dir.join(format!("{name}_ground_truth.g2o"));
    if !(trial.is_file() && truth.is_file()) {
        // Generated in a child so this process stays small: a child's `ru_maxrss` starts from the
        // high-water mark of the memory image it replaced at exec, i.e. this process's.
        println!("generating {} ...", trial.display());
        let out = Command::new(exe)
            .args([
                "generate", "--graph", "city", "--world", "scaled", "--trials", "1",
            ])
            .arg("--n")
            .arg(n.to_string())
            .arg("--sigma-w")
            .arg(a.sigma_w.to_string())
            .arg("--seed")
            .arg(a.seed.to_string())
            .arg("--name")
            .arg(&name)
            .arg("--out")
            .arg(&dir)
            .stdin(Stdio::null())
            .output()?;
        if !out.status.success() {
            let err = String::from_utf8_lossy(&out.stderr);
            let err = err.trim();
            let err = err.strip_prefix("error: ").unwrap_or(err);
            return Err(format!("generating {}: {err}", dir.display()).into());
        }
    }
    let m = std::fs::read_to_string(trial.with_file_name("manifest.json"))
        .ok()
        .and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok())
        .and_then(|v| v["datasets"][format!("city{n}")]["edges"].as_u64())
        .unwrap_or(0) as usize;
    Ok((trial, truth, m))
}

/// The least-squares slope of `log t` against `log n` over the points with `n >= 1e4` (all points
/// if fewer than two qualify).
pub(crate) fn loglog_slope(points: &[(f64, f64)]) -> Option<f64> {
    let big: Vec<(f64, f64)> = points.iter().copied().filter(|p| p.0 >= 1e4).collect();
    let pts = if big.len() >= 2 { big } else { points.to_vec() };
    if pts.len() < 2 {
        return None;
    }
    let l: Vec<(f64, f64)> = pts.iter().map(|(x, y)| (x.ln(), y.ln())).collect();
    let k = l.len() as f64;
    let (mx, my) = (
        l.iter().map(|p| p.0).sum::<f64>() / k,
        l.iter().map(|p| p.1).sum::<f64>() / k,
    );
    let sxy: f64 = l.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let sxx: f64 = l.iter().map(|p| (p.0 - mx).powi(2)).sum();
    (sxx > 0.0).then(|| sxy / sxx)
}

/// Runs `pgo scaling`.
pub(crate) fn run(a: ScalingArgs) -> CmdResult {
    let start = Instant::now();
    if let Some(n) = a.sizes.iter().find(|&&n| n < 2) {
        return Err(format!("--sizes {n}: a pose graph needs at least 2 poses").into());
    }
    for s in &a.solvers {
        if s != "chordal" && !PINNED.iter().any(|p| p.0 == s) {
            crate::solve::parse_solver(s)?;
        }
    }
    std::fs::create_dir_all(&a.out).map_err(|e| format!("{}: {e}", a.out.display()))?;
    let _lock = FolderLock::acquire(&a.out)?;
    let csv = a.out.join("scaling.csv");
    let version = code_version();
    let (mut rows, _) = if csv.exists() {
        read_csv::<ScalingRow>(&csv)?
    } else {
        (Vec::new(), 0)
    };
    let mut sizes = a.sizes.clone();
    sizes.sort_unstable();
    // Rows of this configuration that stand: same version, ok / timeout / skipped.
    let stands =
        |r: &ScalingRow| !a.force && r.code_version == version && !r.status.starts_with("failed");
    let before = rows.len();
    rows.retain(|r| {
        !(sizes.contains(&r.n) && a.solvers.contains(&r.solver) && r.threads == a.threads)
            || stands(r)
    });
    if rows.len() != before {
        write_csv(&csv, &rows)?;
    }
    let exe = self_exe()?;
    let (mut run, mut skipped) = (0, 0);
    for solver in &a.solvers {
        let mut impractical: Option<String> = None;
        for &n in &sizes {
            if let Some(r) = rows
                .iter()
                .find(|r| r.n == n && &r.solver == solver && r.threads == a.threads)
            {
                if r.status == "timeout" {
                    impractical = Some(format!("skipped: timed out at N = {n}"));
                }
                skipped += 1;
                continue;
            }
            let (trial, truth, m) = ensure_map(&a, &exe, n)?;
            let mut row = ScalingRow {
                n,
                m,
                solver: solver.clone(),
                threads: a.threads,
                wall_s: None,
                init_s: None,
                setup_s: None,
                solve_s: None,
                iterations: None,
                factorizations: None,
                stop: String::new(),
                peak_rss_mib: None,
                rpe_l: None,
                status: String::new(),
                code_version: version.clone(),
            };
            if let Some(why) = &impractical {
                row.status = why.clone();
            } else {
                let out_file = a.out.join(format!("estimate-{}.g2o", std::process::id()));
                let mut cmd = Command::new(&exe);
                if solver == "chordal" {
                    cmd.args(["init", "--method", "chordal", "--input"])
                        .arg(&trial)
                        .arg("--output")
                        .arg(&out_file);
                } else {
                    match PINNED.iter().find(|p| p.0 == solver) {
                        Some(&(_, name, flag, value)) => {
                            cmd.args(["solve", "--solver", name, flag, value])
                        }
                        None => cmd.args(["solve", "--solver", solver]),
                    };
                    cmd.arg("--input")
                        .arg(&trial)
                        .arg("--truth")
                        .arg(&truth)
                        .arg("--output")
                        .arg(&out_file);
                }
                cmd.arg("--threads").arg(a.threads.to_string());
                println!("N = {n}: {solver} ...");
                let r = run_measured(cmd, a.timeout)?;
                let _ = std::fs::remove_file(&out_file);
                row.wall_s = Some(r.wall_s);
                row.peak_rss_mib = r.maxrss_kib.map(|k| k / 1024.0);
                let j = last_json(&r.stdout).unwrap_or(serde_json::Value::Null);
                if solver == "chordal" {
                    row.init_s = finite(&j["time_s"]);
                } else {
                    row.init_s =
                        finite(&j["init_time_s"]).or_else(|| finite(&j["time_split"]["init"]));
                    row.setup_s =
                        finite(&j["setup_time_s"]).or_else(|| finite(&j["time_split"]["data"]));
                    row.solve_s = finite(&j["time_s"]);
                    row.iterations = j["iterations"].as_u64();
                    row.factorizations = j["factorizations"].as_u64();
                    row.rpe_l = finite(&j["rpe_l"]);
                    row.stop = j["stop"].as_str().unwrap_or("").to_string();
                }
                row.status = if r.timed_out {
                    impractical = Some(format!("skipped: timed out at N = {n}"));
                    "timeout".to_string()
                } else if r.status.is_some_and(|s| s.success()) {
                    "ok".into()
                } else {
                    failure_status(r.status.as_ref(), &r.stderr)
                };
                println!(
                    "  {} {:.3} s, {:.0} MiB, {}",
                    row.status,
                    r.wall_s,
                    row.peak_rss_mib.unwrap_or(0.0),
                    row.stop
                );
                run += 1;
            }
            append_row(&csv, &row)?;
            rows.push(row);
        }
    }
    rows.sort_by(|x, y| {
        (x.solver.as_str(), x.threads, x.n).cmp(&(y.solver.as_str(), y.threads, y.n))
    });
    write_csv(&csv, &rows)?;
    // One series per solver and thread count in the table (this run's and earlier ones').
    let mut series: Vec<(String, usize)> =
        rows.iter().map(|r| (r.solver.clone(), r.threads)).collect();
    series.dedup();
    let mut slopes = serde_json::Map::new();
    let mut time_series = Vec::new();
    let mut mem_series = Vec::new();
    for (solver, threads) in &series {
        let s = &if *threads == 1 {
            solver.clone()
        } else {
            format!("{solver} ({threads} threads)")
        };
        let ok: Vec<&ScalingRow> = rows
            .iter()
            .filter(|r| &r.solver == solver && r.threads == *threads && r.status == "ok")
            .collect();
        let t: Vec<(f64, f64)> = ok
            .iter()
            .filter_map(|r| Some((r.n as f64, r.wall_s?)))
            .collect();
        let m: Vec<(f64, f64)> = ok
            .iter()
            .filter_map(|r| Some((r.n as f64, r.peak_rss_mib?)))
            .collect();
        let (st, sm) = (loglog_slope(&t), loglog_slope(&m));
        slopes.insert(s.clone(), json!({"time": st, "memory": sm}));
        let label = |name: &str, v: Option<f64>| match v {
            Some(v) => format!("{name} (slope {v:.2})"),
            None => name.to_string(),
        };
        time_series.push((label(s, st), t));
        mem_series.push((label(s, sm), m));
    }
    let figures = plots::scaling_chart(&a.out, time_series, mem_series)?;
    Ok(json!({
        "rows_run": run,
        "rows_skipped": skipped,
        "csv": csv.display().to_string(),
        "figures": figures.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "slopes": slopes,
        "wall_time_s": start.elapsed().as_secs_f64(),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slope_of_a_power_law() {
        let pts: Vec<(f64, f64)> = [1e3, 1e4, 1e5, 1e6]
            .iter()
            .map(|&n: &f64| (n, 3e-6 * n.powf(1.25)))
            .collect();
        assert!((loglog_slope(&pts).unwrap() - 1.25).abs() < 1e-12);
        assert_eq!(loglog_slope(&pts[..1]), None);
    }
}
