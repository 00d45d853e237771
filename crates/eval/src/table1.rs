//! `pgo table1`: the Table I sweep (dataset x trial x solver), resumable, row by row into a tidy CSV.
//!
//! Each run is a child `pgo solve` process (isolation from crashes, a hard `--timeout`, and the same
//! JSON interface users script against). Rows are appended and synced one at a time, so an
//! interrupted sweep (Ctrl-C, kill -9) loses at most the run in flight; a re-run skips rows whose key
//! `(data, dataset, trial, solver, settings)` is already present from the same code version, unless
//! `--force`; rows from another code version are recomputed and replaced. Failed rows are re-run
//! (unless `--keep-failed`), timed-out rows when the new `--timeout` is longer, and a table with
//! repeated keys is repaired (one row per key, a good one where there is one). One sweep at a time
//! owns an output folder (an advisory lock on `<out>/.table1.lock`, released by the OS when the
//! holder dies).

use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The datasets of Table I, in its order.
pub const DATASETS: [&str; 3] = ["Grid1000", "M3500", "city10000"];
/// sigma_w of the published trials `_1` .. `_5` (../shared/datasets/README.md).
pub const PUBLISHED_SIGMA_W: [f64; 5] = [1.0e-5, 5.6e-5, 3.2e-4, 1.8e-3, 1.0e-2];
/// The solvers of the sweep, in column order. `name:init` runs `name` from another initialization
/// (chordal otherwise): the odometry runs show where each local solver stalls in a worse minimum.
pub const SOLVERS: [&str; 7] = [
    "pudq-rtr",
    "sesync",
    "cartan-sync",
    "cpl-sync",
    "lm-se2",
    "pudq-rtr:odometry",
    "lm-se2:odometry",
];

/// Splits `name[:init]`; an external solver `external:NAME` is one name (its registry entry says
/// how it starts).
pub fn split_solver(s: &str) -> (&str, &str) {
    if s.starts_with("external:") {
        return (s, "chordal");
    }
    s.split_once(':').unwrap_or((s, "chordal"))
}

/// One row of `table1.csv`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Row {
    /// Data source: `published` or `generated`.
    pub data: String,
    /// Dataset name (`Grid1000`, `M3500`, `city10000`).
    pub dataset: String,
    /// Trial index (1-based).
    pub trial: usize,
    /// Noise level of the trial.
    pub sigma_w: f64,
    /// Solver name.
    pub solver: String,
    /// RPE-L (eq. 31) against ground truth.
    pub rpe_l: Option<f64>,
    /// RPE-E (eq. 32).
    pub rpe_e: Option<f64>,
    /// ATE after rigid alignment.
    pub ate: Option<f64>,
    /// Outer iterations.
    pub iterations: Option<u64>,
    /// Inner (tCG) iterations.
    pub inner_iterations: Option<u64>,
    /// Solve time, seconds (excluding initialization for pudq-rtr; end to end for the staircase).
    pub time_s: Option<f64>,
    /// Initialization time, seconds.
    pub init_time_s: Option<f64>,
    /// Final cost in the solver's own objective.
    pub cost: Option<f64>,
    /// Certified (staircase solvers).
    pub certified: Option<bool>,
    /// Final rank (staircase solvers).
    pub rank: Option<u64>,
    /// Solver stop reason.
    pub stop: String,
    /// `ok`, `timeout` or `failed: <reason>`.
    pub status: String,
    /// Solver settings, `key=value;...`.
    pub settings: String,
    /// Code version (git commit, else crate version).
    pub code_version: String,
    /// RPE-L of the rounded estimate before the polish (sesync, cartan-sync, cpl-sync; SE-Sync C++'s
    /// output). Absent from rows of earlier versions.
    #[serde(default)]
    pub rpe_l_unpolished: Option<f64>,
    /// Noise level index (1-based) of the trial. Absent from rows of earlier versions.
    #[serde(default)]
    pub level: Option<usize>,
    /// Replicate of the trial within its noise level (1-based).
    #[serde(default)]
    pub replicate: Option<usize>,
    /// The estimate's cost in the se2 objective (PUDQ-RTR's and GTSAM's, `1/2 sum`), whatever
    /// objective the solver minimized.
    #[serde(default)]
    pub cost_se2: Option<f64>,
    /// The estimate's cost in SE-Sync's isotropic objective `F`.
    #[serde(default)]
    pub cost_isotropic: Option<f64>,
}

impl Row {
    fn key(&self) -> (String, String, usize, String, String) {
        (
            self.data.clone(),
            self.dataset.clone(),
            self.trial,
            self.solver.clone(),
            self.settings.clone(),
        )
    }
}

/// One sweep input: a noisy trial and its ground truth.
#[derive(Clone, Debug)]
pub struct Trial {
    /// Dataset name.
    pub dataset: String,
    /// 1-based trial index.
    pub trial: usize,
    /// Noise level.
    pub sigma_w: f64,
    /// Noise level index (1-based).
    pub level: usize,
    /// Replicate within the level (1-based).
    pub replicate: usize,
    /// The noisy g2o file.
    pub file: PathBuf,
    /// The ground-truth g2o file.
    pub truth: PathBuf,
}

/// Finds the trials of a folder in the published layout (`<name>_ground_truth.g2o`, `<name>_<k>.g2o`).
/// sigma_w comes from `manifest.json` when present (generated data), else from the published table.
pub fn discover(
    dir: &Path,
    datasets: &[String],
    trials: Option<&[usize]>,
) -> Result<Vec<Trial>, String> {
    let manifest: Option<serde_json::Value> = std::fs::read_to_string(dir.join("manifest.json"))
        .ok()
        .and_then(|s| serde_json::from_str(&s).ok());
    let mut out = Vec::new();
    for d in datasets {
        let truth = dir.join(format!("{d}_ground_truth.g2o"));
        if !truth.is_file() {
            return Err(format!(
                "{}: missing (expected the published layout)",
                truth.display()
            ));
        }
        for k in 1..=100_000usize {
            let file = dir.join(format!("{d}_{k}.g2o"));
            if !file.is_file() {
                break;
            }
            if trials.is_some_and(|t| !t.contains(&k)) {
                continue;
            }
            let entry = manifest.as_ref().map(|m| &m["trials"][format!("{d}_{k}")]);
            let level = entry
                .and_then(|e| e["level"].as_u64())
                .map_or(k, |v| v as usize);
            let replicate = entry
                .and_then(|e| e["replicate"].as_u64())
                .map_or(1, |v| v as usize);
            let sigma_w = entry
                .and_then(|e| e["sigma_w"].as_f64())
                .or_else(|| PUBLISHED_SIGMA_W.get(k - 1).copied())
                .ok_or_else(|| {
                    format!(
                        "{}: unknown sigma_w (no manifest.json entry)",
                        file.display()
                    )
                })?;
            out.push(Trial {
                dataset: d.clone(),
                trial: k,
                sigma_w,
                level,
                replicate,
                file,
                truth: truth.clone(),
            });
        }
    }
    Ok(out)
}

/// The settings string of a solver (part of the resume key).
pub fn settings_of(solver: &str) -> String {
    match solver {
        "pudq-rtr" => "init=chordal;information=se2;preconditioner=cholesky;grad_tol=0.01".into(),
        "sesync" | "cartan-sync" => {
            "init=chordal;r0=5;rmax=10;grad_tol=0.01;rel_decrease=1e-6;eta=1e-3;polish".into()
        }
        "cpl-sync" => {
            "init=chordal;r0=2;rmax=10;grad_tol=0.01;rel_decrease=1e-6;eta=1e-3;polish".into()
        }
        "lm-se2" => "init=chordal;information=se2".into(),
        other => format!("solver={other}"),
    }
}

/// The git commit of the working tree, else the crate version.
pub fn code_version() -> String {
    Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| env!("CARGO_PKG_VERSION").to_string())
}

/// Reads the rows of a CSV; malformed records (a row cut by a kill) are dropped, repeated keys are
/// reduced to one row (the last `ok` one, else the last), and the file is rewritten if either
/// happened.
pub fn load_rows(path: &Path) -> Result<Vec<Row>, String> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let (rows, bad) = read_csv::<Row>(path)?;
    if bad > 0 {
        eprintln!(
            "warning: {}: dropped {bad} incomplete row(s) left by an interrupted run",
            path.display()
        );
    }
    let before = rows.len();
    let rows = dedup_rows(rows);
    if rows.len() < before {
        eprintln!(
            "warning: {}: removed {} row(s) that repeated another row's key",
            path.display(),
            before - rows.len()
        );
    }
    if bad > 0 || rows.len() < before {
        write_rows(path, &rows)?;
    }
    Ok(rows)
}

/// One row per key, in first-appearance order: the last `ok` row of the key, else its last row.
fn dedup_rows(rows: Vec<Row>) -> Vec<Row> {
    let mut index: HashMap<_, usize> = HashMap::new();
    let mut out: Vec<Row> = Vec::with_capacity(rows.len());
    for r in rows {
        match index.get(&r.key()) {
            Some(&k) => {
                if r.status == "ok" || out[k].status != "ok" {
                    out[k] = r;
                }
            }
            None => {
                index.insert(r.key(), out.len());
                out.push(r);
            }
        }
    }
    out
}

/// The records of a CSV with a header, and how many were malformed (skipped).
pub(crate) fn read_csv<T: serde::de::DeserializeOwned>(
    path: &Path,
) -> Result<(Vec<T>, usize), String> {
    let mut rdr = csv::ReaderBuilder::new()
        .flexible(true)
        .from_path(path)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    let (mut rows, mut bad) = (Vec::new(), 0);
    for rec in rdr.deserialize::<T>() {
        match rec {
            Ok(r) => rows.push(r),
            Err(_) => bad += 1,
        }
    }
    Ok((rows, bad))
}

/// Writes all rows (with header) atomically.
pub fn write_rows(path: &Path, rows: &[Row]) -> Result<(), String> {
    write_csv(path, rows)
}

/// Writes records (with header) atomically: a temporary file of this process, then a rename.
pub(crate) fn write_csv<T: Serialize>(path: &Path, rows: &[T]) -> Result<(), String> {
    let tmp = path.with_extension(format!("csv.{}.tmp", std::process::id()));
    {
        let mut w = csv::Writer::from_path(&tmp).map_err(|e| format!("{}: {e}", tmp.display()))?;
        for r in rows {
            w.serialize(r).map_err(|e| e.to_string())?;
        }
        w.flush().map_err(|e| e.to_string())?;
    }
    std::fs::rename(&tmp, path).map_err(|e| format!("{}: {e}", path.display()))
}

/// Appends one record with a single write and an fsync (writing the header if the file is new).
pub(crate) fn append_row<T: Serialize>(path: &Path, row: &T) -> Result<(), String> {
    let new = !path.exists()
        || std::fs::metadata(path)
            .map(|m| m.len() == 0)
            .unwrap_or(true);
    let mut buf = Vec::new();
    {
        let mut w = csv::WriterBuilder::new()
            .has_headers(new)
            .from_writer(&mut buf);
        w.serialize(row).map_err(|e| e.to_string())?;
        w.flush().map_err(|e| e.to_string())?;
    }
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    f.write_all(&buf)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    f.sync_data()
        .map_err(|e| format!("{}: {e}", path.display()))
}

/// The running `pgo` binary for the child solves. On Linux `/proc/self/exe`, which stays the same
/// program even when the file is rebuilt during a sweep (`current_exe` then names the new file, or
/// fails once the old one is unlinked).
pub(crate) fn self_exe() -> std::io::Result<PathBuf> {
    let proc_exe = Path::new("/proc/self/exe");
    if proc_exe.exists() {
        return Ok(proc_exe.to_path_buf());
    }
    std::env::current_exe()
}

/// The signal that ended a child, if one did (the OOM killer's SIGKILL, a user's Ctrl-C).
pub(crate) fn killed_by(status: &std::process::ExitStatus) -> Option<i32> {
    #[cfg(unix)]
    {
        std::os::unix::process::ExitStatusExt::signal(status)
    }
    #[cfg(not(unix))]
    {
        let _ = status;
        None
    }
}

/// The `stop` of a failed run's summary line, if it printed one.
fn summary_stop(stdout: &str) -> String {
    last_json(stdout)
        .and_then(|j| j["stop"].as_str().map(str::to_string))
        .unwrap_or_default()
}

/// The one-line JSON summary a `pgo` command prints last, if it parses.
pub(crate) fn last_json(stdout: &str) -> Option<serde_json::Value> {
    serde_json::from_str(stdout.lines().last()?).ok()
}

/// A JSON number that is finite.
pub(crate) fn finite(v: &serde_json::Value) -> Option<f64> {
    v.as_f64().filter(|x| x.is_finite())
}

/// Runs one solve as a child process with a hard timeout; returns the row.
fn run_one(t: &Trial, solver: &str, s: &Sweep, version: &str) -> Row {
    let (data, out, timeout) = (s.data_label.as_str(), s.out.as_path(), s.timeout);
    let tag = solver.replace(':', "-");
    let trace = out
        .join("traces")
        .join(format!("{}_{}_{}.csv", t.dataset, t.trial, tag));
    let estimate = out
        .join("estimates")
        .join(format!("{}_{}_{}.g2o", t.dataset, t.trial, tag));
    let (base, init) = split_solver(solver);
    let mut row = Row {
        data: data.to_string(),
        dataset: t.dataset.clone(),
        trial: t.trial,
        sigma_w: t.sigma_w,
        solver: solver.to_string(),
        rpe_l: None,
        rpe_e: None,
        ate: None,
        iterations: None,
        inner_iterations: None,
        time_s: None,
        init_time_s: None,
        cost: None,
        certified: None,
        rank: None,
        stop: String::new(),
        status: String::new(),
        settings: s.settings(solver),
        code_version: version.to_string(),
        rpe_l_unpolished: None,
        level: Some(t.level),
        replicate: Some(t.replicate),
        cost_se2: None,
        cost_isotropic: None,
    };
    if let Some(why) = s.external.get(solver).and_then(|x| x.setup_error.as_ref()) {
        row.status = format!("failed: {why}");
        return row;
    }
    let exe = match self_exe() {
        Ok(e) => e,
        Err(e) => {
            row.status = format!("failed: {e}");
            return row;
        }
    };
    let mut cmd = Command::new(exe);
    // An external solver runs in a process group of its own, which its `pgo solve` kills at the
    // timeout (a kill of `pgo solve`'s group would not reach it); the hard kill below comes later.
    let mut hard_timeout = timeout;
    if let Some(x) = s.external.get(solver) {
        cmd.args(["solve", "--solver", base, "--skip-setup", "--solvers-file"])
            .arg(&x.registry)
            .arg("--time-limit")
            .arg(timeout.to_string());
        hard_timeout = timeout + 10.0;
    } else {
        cmd.args(["solve", "--solver", base, "--init", init]);
        if base == "pudq-rtr" {
            // The setup the settings column records (`auto` would be the same on the published
            // sizes, but not on larger generated maps).
            cmd.args(["--preconditioner", "cholesky"]);
        }
    }
    // Its own process group, so that a timeout also ends what it started (an external solver),
    // and killed if the sweep dies.
    crate::external::own_group_dying_with_parent(&mut cmd);
    let child = cmd
        .arg("--input")
        .arg(&t.file)
        .arg("--truth")
        .arg(&t.truth)
        .arg("--output")
        .arg(&estimate)
        .arg("--trace")
        .arg(&trace)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn();
    let mut child = match child {
        Ok(c) => c,
        Err(e) => {
            row.status = format!("failed: {e}");
            return row;
        }
    };
    let start = Instant::now();
    loop {
        match child.try_wait() {
            Ok(Some(_)) => break,
            Ok(None) if start.elapsed().as_secs_f64() > hard_timeout => {
                crate::external::kill_group(&mut child);
                let _ = child.wait();
                row.status = "timeout".into();
                row.stop = format!("timeout after {timeout} s");
                return row;
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(5)),
            Err(e) => {
                row.status = format!("failed: {e}");
                return row;
            }
        }
    }
    let output = match child.wait_with_output() {
        Ok(o) => o,
        Err(e) => {
            row.status = format!("failed: {e}");
            return row;
        }
    };
    let stdout = String::from_utf8_lossy(&output.stdout);
    let summary = last_json(&stdout);
    match (output.status.success(), summary) {
        (true, Some(j)) => {
            row.rpe_l = finite(&j["rpe_l"]);
            row.rpe_l_unpolished = finite(&j["rpe_l_unpolished"]);
            row.cost_se2 = finite(&j["cost_se2"]);
            row.cost_isotropic = finite(&j["cost_isotropic"]);
            row.rpe_e = finite(&j["rpe_e"]);
            row.ate = finite(&j["ate"]);
            row.iterations = j["iterations"].as_u64();
            row.inner_iterations = j["inner_iterations"].as_u64();
            row.time_s = finite(&j["time_s"]);
            row.init_time_s =
                finite(&j["init_time_s"]).or_else(|| finite(&j["time_split"]["init"]));
            row.cost = finite(&j["cost"]);
            row.certified = j["certified"].as_bool();
            row.rank = j["rank"].as_u64();
            row.stop = j["stop"].as_str().unwrap_or("").to_string();
            row.status = if row.rpe_l.is_some() {
                "ok".into()
            } else {
                "failed: no metrics".into()
            };
        }
        _ => {
            row.status = failure_status(
                Some(&output.status),
                &String::from_utf8_lossy(&output.stderr),
            );
            row.stop = summary_stop(&stdout);
        }
    }
    row
}

/// The status of a row whose child failed: the signal that killed it, else its last stderr line.
pub(crate) fn failure_status(status: Option<&std::process::ExitStatus>, stderr: &str) -> String {
    let last = stderr.lines().rev().find(|l| !l.trim().is_empty());
    match (last, status.and_then(killed_by), status) {
        (_, Some(sig), _) => format!("failed: killed by signal {sig}"),
        (Some(l), None, _) => format!("failed: {}", l.trim()),
        (None, None, Some(st)) => format!("failed: no output (exit status {st})"),
        (None, None, None) => "failed: no output".into(),
    }
}

/// Options of a sweep.
pub struct Sweep {
    /// Where the inputs are.
    pub data_dir: PathBuf,
    /// `published` or `generated`.
    pub data_label: String,
    /// Output folder.
    pub out: PathBuf,
    /// Datasets to run.
    pub datasets: Vec<String>,
    /// Solvers to run.
    pub solvers: Vec<String>,
    /// Trials to run (all when `None`).
    pub trials: Option<Vec<usize>>,
    /// Recompute rows already present.
    pub force: bool,
    /// Keep failed rows instead of re-running them.
    pub keep_failed: bool,
    /// Per-run timeout, seconds.
    pub timeout: f64,
    /// Child solves run at once.
    pub jobs: usize,
    /// Run only shard `k` of `n` (1-based `k`) of the jobs, balanced by expected cost.
    pub shard: Option<(usize, usize)>,
    /// The external solver columns (`external:NAME`), by column name.
    pub external: std::collections::HashMap<String, ExternalColumn>,
}

/// An external solver column of a sweep.
pub struct ExternalColumn {
    /// The registry file (passed to each child).
    pub registry: PathBuf,
    /// The resume key's settings: the entry's command and initialization.
    pub settings: String,
    /// Why its setup command failed (then every row of the column fails with this reason).
    pub setup_error: Option<String>,
}

impl Sweep {
    /// The settings string of a column (part of the resume key).
    pub fn settings(&self, solver: &str) -> String {
        match self.external.get(solver) {
            Some(x) => x.settings.clone(),
            None => settings_of(solver),
        }
    }
}

/// Relative cost of a solver column (measured on the published sweep: seconds per trial of the
/// same size, rounded), for balancing shards and ordering parallel runs.
fn solver_weight(solver: &str) -> f64 {
    match solver {
        "cartan-sync" => 8.0,
        s if s.ends_with(":odometry") => 5.0,
        "sesync" => 3.0,
        "cpl-sync" | "pudq-rtr" | "lm-se2" => 1.0,
        _ => 2.0,
    }
}

/// The expected cost of a job: the trial file's size (a proxy for its number of poses and edges)
/// times the solver's weight.
fn expected_cost(t: &Trial, solver: &str) -> f64 {
    let bytes = std::fs::metadata(&t.file).map(|m| m.len()).unwrap_or(1) as f64;
    bytes * solver_weight(solver)
}

/// Longest-processing-time order of job indices (largest expected cost first, ties by index) and,
/// for `n` shards, the shard (0-based) each job is assigned to: each job in that order goes to the
/// currently least loaded shard (ties to the lowest). Deterministic for a given job list.
pub fn schedule(costs: &[f64], n: usize) -> (Vec<usize>, Vec<usize>) {
    let mut order: Vec<usize> = (0..costs.len()).collect();
    order.sort_by(|&a, &b| costs[b].total_cmp(&costs[a]).then(a.cmp(&b)));
    let mut load = vec![0.0f64; n.max(1)];
    let mut shard = vec![0; costs.len()];
    for &j in &order {
        let (best, _) = load
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1).then(a.0.cmp(&b.0)))
            .unwrap_or((0, &0.0));
        shard[j] = best;
        load[best] += costs[j];
    }
    (order, shard)
}

/// Parses `k/n` with `1 <= k <= n`.
pub fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let bad = || format!("--shard {s}: expected k/n with 1 <= k <= n (e.g. 1/4)");
    let (k, n) = s.split_once('/').ok_or_else(bad)?;
    let (k, n): (usize, usize) = (
        k.trim().parse().map_err(|_| bad())?,
        n.trim().parse().map_err(|_| bad())?,
    );
    if k == 0 || n == 0 || k > n {
        return Err(bad());
    }
    Ok((k, n))
}

/// Whether a finished row of this code version stands (is skipped by a re-run): `ok` rows do; failed
/// rows only with `keep_failed`; timed-out rows unless the new timeout is longer than theirs.
fn row_stands(r: &Row, keep_failed: bool, timeout: f64) -> bool {
    if r.status == "ok" || keep_failed {
        return true;
    }
    if r.status == "timeout" {
        let theirs = r
            .stop
            .strip_prefix("timeout after ")
            .and_then(|t| t.trim_end_matches(" s").parse::<f64>().ok());
        return theirs.is_some_and(|t| t >= timeout);
    }
    false
}

/// An advisory lock on an output folder, held for the life of a sweep (the OS drops it when the
/// process ends, however it ends).
pub struct FolderLock {
    _file: std::fs::File,
}

impl FolderLock {
    /// Takes the lock on `<dir>/.table1.lock` or says who holds it.
    pub fn acquire(dir: &Path) -> Result<FolderLock, String> {
        let path = dir.join(".table1.lock");
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .read(true)
            .write(true)
            .open(&path)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let holder = std::fs::read_to_string(&path).unwrap_or_default();
                return Err(format!(
                    "{}: another sweep is writing to this folder ({}); wait for it to finish or \
                     use another --out",
                    dir.display(),
                    holder.trim()
                ));
            }
            Err(std::fs::TryLockError::Error(e)) => {
                return Err(format!("{}: cannot lock: {e}", path.display()));
            }
        }
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
        let since = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let holder = format!(
            "pid {} on {}, started at unix time {since}",
            std::process::id(),
            host.trim()
        );
        file.set_len(0)
            .and_then(|_| file.write_all(holder.as_bytes()))
            .map_err(|e| format!("{}: {e}", path.display()))?;
        Ok(FolderLock { _file: file })
    }
}

/// Records the sweep's configuration in `<out>/sweep.json`: every job of the unsharded sweep with
/// the shard it belongs to, so that `pgo table1 merge` can tell missing and duplicate rows.
fn write_sweep_description(
    s: &Sweep,
    all_jobs: &[(&Trial, &String)],
    n_shards: usize,
    k_shard: usize,
    shard_of: &[usize],
) -> Result<(), String> {
    let jobs: Vec<serde_json::Value> = all_jobs
        .iter()
        .zip(shard_of)
        .map(|((t, sv), sh)| {
            serde_json::json!({"dataset": t.dataset, "trial": t.trial, "solver": sv,
                "settings": s.settings(sv), "shard": sh + 1})
        })
        .collect();
    let desc = serde_json::json!({
        "data": s.data_label,
        "data_dir": s.data_dir.display().to_string(),
        "datasets": s.datasets,
        "solvers": s.solvers,
        "shard": format!("{}/{}", k_shard + 1, n_shards),
        "jobs": jobs,
    });
    let path = s.out.join("sweep.json");
    let tmp = path.with_extension(format!("json.{}.tmp", std::process::id()));
    let text = serde_json::to_string_pretty(&desc).map_err(|e| e.to_string())?;
    std::fs::write(&tmp, text + "\n").map_err(|e| format!("{}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, &path).map_err(|e| format!("{}: {e}", path.display()))
}

/// What a sweep did.
pub struct SweepSummary {
    /// Rows computed now.
    pub run: usize,
    /// Rows already present and skipped.
    pub skipped: usize,
    /// Rows whose status is not `ok` among those computed now.
    pub failures: usize,
    /// All rows of the CSV after the sweep.
    pub rows: Vec<Row>,
    /// Path of the CSV.
    pub csv: PathBuf,
}

/// Runs the sweep.
pub fn run(s: &Sweep) -> Result<SweepSummary, String> {
    for sub in ["traces", "estimates"] {
        std::fs::create_dir_all(s.out.join(sub))
            .map_err(|e| format!("{}: {e}", s.out.display()))?;
    }
    let _lock = FolderLock::acquire(&s.out)?;
    let csv_path = s.out.join("table1.csv");
    let mut rows = load_rows(&csv_path)?;
    let trials = discover(&s.data_dir, &s.datasets, s.trials.as_deref())?;
    if trials.is_empty() {
        return Err(format!("{}: no trials found", s.data_dir.display()));
    }
    let version = code_version();
    let all_jobs: Vec<(&Trial, &String)> = trials
        .iter()
        .flat_map(|t| s.solvers.iter().map(move |sv| (t, sv)))
        .collect();
    let costs: Vec<f64> = all_jobs
        .iter()
        .map(|(t, sv)| expected_cost(t, sv))
        .collect();
    let (n_shards, k_shard) = s.shard.map_or((1, 0), |(k, n)| (n, k - 1));
    let (order, shard_of) = schedule(&costs, n_shards);
    write_sweep_description(s, &all_jobs, n_shards, k_shard, &shard_of)?;
    // This shard's jobs, longest first (the order that shortens a parallel run).
    let jobs: Vec<(&Trial, &String)> = order
        .iter()
        .filter(|&&j| shard_of[j] == k_shard)
        .map(|&j| all_jobs[j])
        .collect();
    // Rows of these jobs are recomputed when forced, when another code version or other settings
    // produced them (a result belongs to the code and configuration that computed it), or when they
    // do not stand (failed, timed out under a shorter timeout); the other finished rows of this
    // version are kept.
    let jobs_cells: HashSet<_> = jobs
        .iter()
        .map(|(t, sv)| {
            (
                s.data_label.clone(),
                t.dataset.clone(),
                t.trial,
                (*sv).clone(),
            )
        })
        .collect();
    let before = rows.len();
    rows.retain(|r| {
        let cell = (r.data.clone(), r.dataset.clone(), r.trial, r.solver.clone());
        !(jobs_cells.contains(&cell)
            && (s.force
                || r.code_version != version
                || r.settings != s.settings(&r.solver)
                || !row_stands(r, s.keep_failed, s.timeout)))
    });
    if rows.len() != before {
        write_rows(&csv_path, &rows)?;
    }
    let done: HashSet<_> = rows.iter().map(Row::key).collect();
    let bar = indicatif::ProgressBar::new(jobs.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} [{elapsed_precise}] {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut skipped = 0;
    let pending: std::collections::VecDeque<(&Trial, &String)> = jobs
        .into_iter()
        .filter(|(t, sv)| {
            let key = (
                s.data_label.clone(),
                t.dataset.clone(),
                t.trial,
                (*sv).clone(),
                s.settings(sv),
            );
            let d = done.contains(&key);
            if d {
                skipped += 1;
                bar.inc(1);
            }
            !d
        })
        .collect();
    let (mut run, mut failures) = (0, 0);
    // `jobs` workers take jobs from the queue and run them as child processes; this thread alone
    // appends the rows, one at a time, as they finish.
    let queue = std::sync::Mutex::new(pending);
    let (tx, rx) = std::sync::mpsc::channel::<Row>();
    let mut append_error = None;
    std::thread::scope(|scope| {
        for _ in 0..s.jobs.max(1) {
            let tx = tx.clone();
            let (queue, version) = (&queue, &version);
            scope.spawn(move || {
                loop {
                    let next = queue.lock().map(|mut q| q.pop_front()).unwrap_or(None);
                    let Some((t, sv)) = next else { break };
                    let row = run_one(t, sv, s, version);
                    if tx.send(row).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for row in rx {
            if row.status != "ok" {
                failures += 1;
                bar.println(format!(
                    "{}_{} {}: {}",
                    row.dataset, row.trial, row.solver, row.status
                ));
            }
            bar.set_message(format!("{}_{} {}", row.dataset, row.trial, row.solver));
            if let Err(e) = append_row(&csv_path, &row) {
                append_error = Some(e);
                // Stop handing out work; the runs in flight finish and are dropped.
                if let Ok(mut q) = queue.lock() {
                    q.clear();
                }
            }
            rows.push(row);
            run += 1;
            bar.inc(1);
        }
    });
    bar.finish_and_clear();
    if let Some(e) = append_error {
        return Err(e);
    }
    Ok(SweepSummary {
        run,
        skipped,
        failures,
        rows,
        csv: csv_path,
    })
}
