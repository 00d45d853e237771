//! `pgo table1`: the Table I sweep command (the sweep itself is in [`crate::table1`]), its markdown
//! report and figures, and the project's default generated datasets.

use crate::solve::SOLVERS;
use crate::{CmdResult, plots, report, table1};
use clap::Args;
use posegraph::ReadOptions;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `pgo table1`.
#[derive(Args)]
pub(crate) struct Table1Args {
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
    /// Keep failed rows of an earlier run instead of re-running them.
    #[arg(long)]
    keep_failed: bool,
    /// Per-run timeout in seconds (the run is killed and recorded with status `timeout`).
    #[arg(long, default_value_t = 900.0)]
    timeout: f64,
}
pub(crate) fn run(a: Table1Args) -> CmdResult {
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
        keep_failed: a.keep_failed,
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
pub(crate) fn default_data_dir() -> Result<PathBuf, Box<dyn std::error::Error>> {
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
        only_trial: None,
        seed: 1,
        scale: datagen::WishartScale::PerDof,
        model: datagen::NoiseModel::Euclidean,
        out: out.to_path_buf(),
    }
}
