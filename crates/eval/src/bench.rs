//! `pgo bench`: median solve time per solver and file over repeated child runs.

use crate::CmdResult;
use crate::table1_cmd::default_data_dir;
use clap::Args;
use serde_json::json;
use std::path::PathBuf;

/// Arguments of `pgo bench`.
#[derive(Args)]
pub(crate) struct BenchArgs {
    /// Folder in the published layout (default: the generated datasets).
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// Comma-separated files (stems) to time.
    #[arg(long, value_delimiter = ',', default_values_t = ["Grid1000_1".to_string(), "M3500_1".to_string(), "city10000_1".to_string()])]
    files: Vec<String>,
    /// Comma-separated solvers.
    #[arg(long, value_delimiter = ',', default_values_t = ["pudq-rtr".to_string(), "lm-se2".to_string(), "sesync".to_string(), "cartan-sync".to_string(), "cpl-sync".to_string()])]
    solvers: Vec<String>,
    /// Runs per cell (the median is reported).
    #[arg(long, default_value_t = 5)]
    runs: usize,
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

pub(crate) fn run(a: BenchArgs) -> CmdResult {
    // Arguments first: the default data folder is generated on first use.
    if a.runs == 0 {
        return Err("--runs must be at least 1".into());
    }
    for s in &a.solvers {
        crate::solve::parse_solver(s)?;
    }
    let dir = match &a.data_dir {
        Some(d) => d.clone(),
        None => default_data_dir()?,
    };
    let exe = std::env::current_exe()?;
    let runs = a.runs;
    let mut cells = Vec::new();
    println!(
        "median of {runs} runs, seconds: whole process (read, initialize, solve, write), the solve as \
         the solver reports it, its initialization where it reports one"
    );
    println!(
        "{:<14} {:<26} {:>10} {:>10} {:>10} {:>6}",
        "file", "solver", "process_s", "solve_s", "init_s", "iters"
    );
    for f in &a.files {
        let input = dir.join(format!("{f}.g2o"));
        if !input.is_file() {
            return Err(format!("{}: not found", input.display()).into());
        }
        for s in &a.solvers {
            let (mut times, mut inits, mut walls, mut iters) =
                (Vec::new(), Vec::new(), Vec::new(), 0);
            let estimate =
                std::env::temp_dir().join(format!("pgo-bench-{}.g2o", std::process::id()));
            for _ in 0..runs {
                let t = std::time::Instant::now();
                let out = std::process::Command::new(&exe)
                    .args(["solve", "--solver", s])
                    .arg("--input")
                    .arg(&input)
                    .arg("--output")
                    .arg(&estimate)
                    .output()?;
                walls.push(t.elapsed().as_secs_f64());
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
                times.push(
                    j["reported_time_s"]
                        .as_f64()
                        .or(j["time_s"].as_f64())
                        .unwrap_or(f64::NAN),
                );
                if let Some(i) = j["init_time_s"]
                    .as_f64()
                    .or(j["time_split"]["init"].as_f64())
                {
                    inits.push(i);
                }
                iters = j["iterations"].as_u64().unwrap_or(0);
            }
            let _ = std::fs::remove_file(&estimate);
            let (t, i, w) = (median(&mut times), median(&mut inits), median(&mut walls));
            println!("{f:<14} {s:<26} {w:>10.4} {t:>10.4} {i:>10.4} {iters:>6}");
            cells.push(json!({"file": f, "solver": s, "process_s": w, "solve_s": t,
                "init_s": if i.is_finite() { json!(i) } else { json!(null) }, "iterations": iters}));
        }
    }
    Ok(json!({"runs": runs, "data_dir": dir.display().to_string(), "cells": cells}))
}
