//! `pgo table1`: the Table I sweep command (the sweep itself is in [`crate::table1`]), its markdown
//! report, statistics and figures, the project's default generated datasets, and `pgo table1 merge`,
//! which combines the folders of a sharded sweep into the outputs of one unsharded run.

use crate::solve::SOLVERS;
use crate::table1::Row;
use crate::{CmdResult, plots, report, stats, table1};
use clap::{Args, Subcommand};
use posegraph::ReadOptions;
use serde_json::json;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `pgo table1`.
#[derive(Args)]
#[command(args_conflicts_with_subcommands = true)]
pub(crate) struct Table1Args {
    #[command(subcommand)]
    action: Option<Table1Action>,
    #[command(flatten)]
    sweep: SweepArgs,
}

#[derive(Subcommand)]
enum Table1Action {
    /// Combine the output folders of a sharded sweep (`--shard k/n`) into one: the same CSV (up to
    /// row order and timing columns), statistics, markdown and figures as one unsharded run; missing
    /// and duplicate rows are reported (and missing ones make it fail unless --allow-missing).
    Merge(MergeArgs),
}

#[derive(Args)]
struct MergeArgs {
    /// The shard folders.
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Write the merged outputs even when rows are missing.
    #[arg(long)]
    allow_missing: bool,
}

#[derive(Args)]
struct SweepArgs {
    /// Folder in the published layout (`<name>_ground_truth.g2o`, `<name>_<k>.g2o`), e.g.
    /// ../shared/datasets/planar_pgo. Default: the project's generated datasets.
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// Output folder for table1.csv, table1_stats.csv, table1.md, figures, traces and estimates
    /// (default: results, or results/k<K> with --trials-per-level K > 1).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Comma-separated datasets (Grid1000, M3500, city10000).
    #[arg(long, value_delimiter = ',')]
    datasets: Option<Vec<String>>,
    /// Comma-separated solvers.
    #[arg(long, value_delimiter = ',')]
    solvers: Option<Vec<String>>,
    /// Comma-separated trial numbers.
    #[arg(long, value_delimiter = ',')]
    trials: Option<Vec<usize>>,
    /// Monte-Carlo trials per noise level on the generated data (made on first use in
    /// datasets/generated-k<K>; K = 1 is datasets/generated, the Table I files).
    #[arg(long, default_value_t = 1)]
    trials_per_level: usize,
    /// Grid1000 only.
    #[arg(long)]
    quick: bool,
    /// Recompute rows already in table1.csv.
    #[arg(long)]
    force: bool,
    /// Keep failed rows of an earlier run instead of re-running them.
    #[arg(long)]
    keep_failed: bool,
    /// Per-run timeout in seconds (the run is killed and recorded with status `timeout`).
    #[arg(long, default_value_t = 900.0)]
    timeout: f64,
    /// Child solves run at once (default: the number of cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// Run only shard k of n (1-based: 1/4 .. 4/4) of the jobs, balanced by expected cost.
    #[arg(long, value_parser = table1::parse_shard)]
    shard: Option<(usize, usize)>,
    /// The registry of external solvers for `external:NAME` columns (default: solvers.toml here,
    /// else at the repository root).
    #[arg(long)]
    solvers_file: Option<PathBuf>,
}

/// Runs `pgo table1` (or `pgo table1 merge`).
pub(crate) fn run(a: Table1Args) -> CmdResult {
    match a.action {
        Some(Table1Action::Merge(m)) => merge(m),
        None => sweep(a.sweep),
    }
}

fn sweep(a: SweepArgs) -> CmdResult {
    let start = Instant::now();
    if a.trials_per_level == 0 {
        return Err("--trials-per-level must be at least 1".into());
    }
    let data_dir = match &a.data_dir {
        Some(d) => d.clone(),
        None => default_data_dir_k(a.trials_per_level)?,
    };
    if a.trials_per_level > 1 && a.data_dir.is_some() {
        let per = read_manifest(&data_dir).and_then(|m| {
            table1::DATASETS
                .iter()
                .filter_map(|d| m["datasets"][d]["trials_per_sigma"].as_u64())
                .next()
        });
        if per != Some(a.trials_per_level as u64) {
            return Err(format!(
                "{}: --trials-per-level {} needs data generated with that many trials per level \
                 (drop --data-dir to have it generated)",
                data_dir.display(),
                a.trials_per_level
            )
            .into());
        }
    }
    let out = a.out.clone().unwrap_or_else(|| {
        if a.trials_per_level > 1 {
            PathBuf::from(format!("results/k{}", a.trials_per_level))
        } else {
            PathBuf::from("results")
        }
    });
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
    let mut external = HashMap::new();
    for s in &solvers {
        if let Some(name) = s.strip_prefix("external:") {
            let registry = crate::external::load(a.solvers_file.as_deref())?;
            let entry = registry.get(name)?.clone();
            // The setup runs once here; if it fails, the column's rows fail with the reason.
            let setup_error = crate::external::setup(&registry, name, &entry).err();
            if let Some(e) = &setup_error {
                eprintln!("warning: {e}; the rows of {s} will be failures");
            }
            external.insert(
                s.clone(),
                table1::ExternalColumn {
                    registry: registry.path.clone(),
                    settings: format!("external;command={};init={:?}", entry.command, entry.init),
                    setup_error,
                },
            );
            continue;
        }
        let (base, init) = table1::split_solver(s);
        if !SOLVERS.contains(&base) || !["chordal", "odometry", "random", "file"].contains(&init) {
            return Err(format!(
                "unknown solver '{s}' (expected NAME, NAME:INIT or external:NAME)"
            )
            .into());
        }
    }
    let jobs = a
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if jobs == 0 {
        return Err("--jobs must be at least 1".into());
    }
    println!(
        "table1: {} datasets x {} solvers from {} ({data_label}) -> {}, {jobs} job(s){}",
        datasets.len(),
        solvers.len(),
        data_dir.display(),
        out.display(),
        a.shard
            .map(|(k, n)| format!(", shard {k}/{n}"))
            .unwrap_or_default()
    );
    let sweep = table1::Sweep {
        data_dir: data_dir.clone(),
        data_label: data_label.to_string(),
        out: out.clone(),
        datasets: datasets.clone(),
        solvers: solvers.clone(),
        trials: a.trials.clone(),
        force: a.force,
        keep_failed: a.keep_failed,
        timeout: a.timeout,
        jobs,
        shard: a.shard,
        external,
    };
    let summary = table1::run(&sweep)?;
    let outputs = write_outputs(
        &out,
        &summary.rows,
        data_label,
        &data_dir,
        &solvers,
        &datasets,
    )?;
    print!("{}", outputs.md);
    Ok(json!({
        "rows_run": summary.run,
        "rows_skipped": summary.skipped,
        "failures": summary.failures,
        "wall_time_s": start.elapsed().as_secs_f64(),
        "csv": summary.csv.display().to_string(),
        "stats": outputs.stats.display().to_string(),
        "md": outputs.md_path.display().to_string(),
        "figures": outputs.figures.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "data": data_label,
        "data_dir": data_dir.display().to_string(),
        "jobs": jobs,
        "shard": a.shard.map(|(k, n)| format!("{k}/{n}")),
    }))
}

/// What [`write_outputs`] wrote.
struct Outputs {
    md: String,
    md_path: PathBuf,
    stats: PathBuf,
    figures: Vec<PathBuf>,
}

/// `table1_stats.csv`, `table1.md` and the figures, from the rows (and the traces and estimates in
/// `out`) only.
fn write_outputs(
    out: &Path,
    rows: &[Row],
    data_label: &str,
    data_dir: &Path,
    solvers: &[String],
    datasets: &[String],
) -> Result<Outputs, Box<dyn std::error::Error>> {
    let cell_stats = stats::compute(rows, solvers);
    let stats_path = out.join("table1_stats.csv");
    stats::write(&stats_path, &cell_stats)?;
    let md = report::render(rows, data_label, solvers, &cell_stats);
    let md_path = out.join("table1.md");
    std::fs::write(&md_path, &md).map_err(|e| format!("{}: {e}", md_path.display()))?;
    let mut figures: Vec<PathBuf> = Vec::new();
    match plots::fig4(&cell_stats, data_label, out) {
        Ok(f) => figures.extend(f),
        Err(e) => eprintln!("warning: figure 4: {e}"),
    }
    // Figure 3 and the convergence figure on one representative trial: the first replicate of the
    // second noise level (of the first if there is one level).
    let rep = ["M3500", "Grid1000", "city10000"]
        .iter()
        .find(|d| datasets.iter().any(|x| x == *d))
        .map(|d| d.to_string());
    if let Some(d) = rep {
        let level_of = |r: &Row| r.level.unwrap_or(r.trial);
        let pick = |level: usize| {
            rows.iter()
                .filter(|r| r.dataset == d && level_of(r) == level && r.replicate.unwrap_or(1) == 1)
                .map(|r| r.trial)
                .min()
        };
        if let Some(k) = pick(2).or_else(|| pick(1)) {
            let est = out.join("estimates").join(format!("{d}_{k}_pudq-rtr.g2o"));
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
                    plots::fig3(&g, &e, &t, &format!("{d}_{k}"), out)
                })();
                match r {
                    Ok(f) => figures.extend(f),
                    Err(e) => eprintln!("warning: figure 3: {e}"),
                }
            }
            match plots::convergence(out, &d, k, solvers) {
                Ok(f) => figures.extend(f),
                Err(e) => eprintln!("warning: convergence figure: {e}"),
            }
        }
    }
    Ok(Outputs {
        md,
        md_path,
        stats: stats_path,
        figures,
    })
}

/// `pgo table1 merge`: rows of every shard folder (checked against the jobs their `sweep.json`
/// lists), their traces and estimates, into `out`, then the outputs of an unsharded run.
fn merge(a: MergeArgs) -> CmdResult {
    let start = Instant::now();
    let mut descs = Vec::new();
    for d in &a.dirs {
        let p = d.join("sweep.json");
        let text = std::fs::read_to_string(&p).map_err(|e| format!("{}: {e}", p.display()))?;
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| format!("{}: {e}", p.display()))?;
        descs.push(v);
    }
    let first = &descs[0];
    for (d, v) in a.dirs.iter().zip(&descs) {
        for key in ["data", "data_dir", "datasets", "solvers", "jobs"] {
            if v[key] != first[key] {
                return Err(format!(
                    "{}: its sweep differs from {}'s in `{key}`: these folders are not shards of \
                     one sweep",
                    d.display(),
                    a.dirs[0].display()
                )
                .into());
            }
        }
    }
    let data_label = first["data"].as_str().unwrap_or("published").to_string();
    let data_dir = PathBuf::from(first["data_dir"].as_str().unwrap_or("."));
    let strings = |v: &serde_json::Value| -> Vec<String> {
        v.as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|x| x.as_str().map(str::to_string))
                    .collect()
            })
            .unwrap_or_default()
    };
    let (solvers, datasets) = (strings(&first["solvers"]), strings(&first["datasets"]));
    // Every expected cell, in the unsharded job order.
    type Cell = (String, usize, String);
    let expected: Vec<(Cell, String)> = first["jobs"]
        .as_array()
        .map(|jobs| {
            jobs.iter()
                .map(|j| {
                    (
                        (
                            j["dataset"].as_str().unwrap_or_default().to_string(),
                            j["trial"].as_u64().unwrap_or(0) as usize,
                            j["solver"].as_str().unwrap_or_default().to_string(),
                        ),
                        j["settings"].as_str().unwrap_or_default().to_string(),
                    )
                })
                .collect()
        })
        .unwrap_or_default();
    let mut found: HashMap<Cell, Vec<(Row, PathBuf)>> = HashMap::new();
    for d in &a.dirs {
        for r in table1::load_rows(&d.join("table1.csv"))? {
            let cell = (r.dataset.clone(), r.trial, r.solver.clone());
            found.entry(cell).or_default().push((r, d.clone()));
        }
    }
    std::fs::create_dir_all(a.out.join("traces"))
        .map_err(|e| format!("{}: {e}", a.out.display()))?;
    std::fs::create_dir_all(a.out.join("estimates"))
        .map_err(|e| format!("{}: {e}", a.out.display()))?;
    let (mut rows, mut missing, mut duplicates) = (Vec::new(), Vec::new(), Vec::new());
    for (cell, settings) in &expected {
        let name = format!("{}_{} {}", cell.0, cell.1, cell.2);
        let mut candidates: Vec<&(Row, PathBuf)> = found
            .get(cell)
            .map(|v| {
                v.iter()
                    .filter(|(r, _)| &r.settings == settings && r.data == data_label)
                    .collect()
            })
            .unwrap_or_default();
        if candidates.is_empty() {
            missing.push(name);
            continue;
        }
        if candidates.len() > 1 {
            duplicates.push(format!(
                "{name} (in {})",
                candidates
                    .iter()
                    .map(|(_, d)| d.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
            // Keep a good one: the last ok row, else the last.
            candidates.sort_by_key(|(r, _)| r.status == "ok");
        }
        let (row, dir) = candidates[candidates.len() - 1];
        let tag = format!("{}_{}_{}", cell.0, cell.1, cell.2.replace(':', "-"));
        for (sub, ext) in [("traces", "csv"), ("estimates", "g2o")] {
            let from = dir.join(sub).join(format!("{tag}.{ext}"));
            if from.is_file() {
                let to = a.out.join(sub).join(format!("{tag}.{ext}"));
                std::fs::copy(&from, &to).map_err(|e| format!("{}: {e}", to.display()))?;
            }
        }
        rows.push(row.clone());
    }
    for m in &missing {
        eprintln!("missing: {m}");
    }
    for d in &duplicates {
        eprintln!("duplicate: {d}");
    }
    if !missing.is_empty() && !a.allow_missing {
        return Err(format!(
            "{} of {} rows are missing from the shards (listed above); run the missing shards or \
             pass --allow-missing",
            missing.len(),
            expected.len()
        )
        .into());
    }
    table1::write_rows(&a.out.join("table1.csv"), &rows)?;
    let outputs = write_outputs(&a.out, &rows, &data_label, &data_dir, &solvers, &datasets)?;
    print!("{}", outputs.md);
    Ok(json!({
        "rows": rows.len(),
        "expected": expected.len(),
        "missing": missing,
        "duplicates": duplicates,
        "shards": a.dirs.len(),
        "csv": a.out.join("table1.csv").display().to_string(),
        "stats": outputs.stats.display().to_string(),
        "md": outputs.md_path.display().to_string(),
        "figures": outputs.figures.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "wall_time_s": start.elapsed().as_secs_f64(),
    }))
}

fn read_manifest(dir: &Path) -> Option<serde_json::Value> {
    std::fs::read_to_string(dir.join("manifest.json"))
        .ok()
        .and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok())
}

/// The project's generated datasets, `datasets/generated`, made on first use (deterministic: seed 1,
/// the five published noise levels, one trial each).
pub(crate) fn default_data_dir() -> Result<PathBuf, Box<dyn std::error::Error>> {
    default_data_dir_k(1)
}

/// The generated datasets with `k` trials per noise level: `datasets/generated` for `k = 1`,
/// `datasets/generated-k<k>` otherwise (the first trial of each level is the same file in both).
fn default_data_dir_k(k: usize) -> Result<PathBuf, Box<dyn std::error::Error>> {
    let dir = if k == 1 {
        PathBuf::from("datasets/generated")
    } else {
        PathBuf::from(format!("datasets/generated-k{k}"))
    };
    let complete = read_manifest(&dir).is_some_and(|m| {
        table1::DATASETS.iter().all(|d| {
            m["datasets"][d].is_object()
                && m["datasets"][d]["trials_per_sigma"].as_u64().unwrap_or(1) == k as u64
        })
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
            datagen::generate(&default_spec(name, gw, &dir, k))?;
        }
    }
    Ok(dir)
}

fn default_spec(
    name: &str,
    gw: datagen::truth::GridWorld,
    out: &Path,
    trials: usize,
) -> datagen::GenerateSpec {
    datagen::GenerateSpec {
        source: datagen::GraphSource::Preset(gw),
        name: name.to_string(),
        sigma_w: table1::PUBLISHED_SIGMA_W.to_vec(),
        trials,
        only_trial: None,
        seed: 1,
        scale: datagen::WishartScale::PerDof,
        model: datagen::NoiseModel::Euclidean,
        out: out.to_path_buf(),
    }
}
