//! Monte-Carlo statistics of a sweep, from the rows of `table1.csv` only: per (dataset, sigma_w,
//! solver) the mean, median and 95% bootstrap confidence interval of RPE-L and RPE-E, certified and
//! converged counts, and per baseline the paired percent change of PUDQ-RTR's RPE-L with its 95% CI
//! and the fraction of trials PUDQ-RTR wins. Written to `table1_stats.csv`.
//!
//! Intervals are percentile bootstraps of the mean (2000 resamples, a generator seeded from the
//! cell, so the file is deterministic); medians and percentiles are statrs' order statistics.

use crate::table1::{DATASETS, Row};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use serde::Serialize;
use statrs::statistics::{Data, OrderStatistics};
use std::path::Path;

/// Bootstrap resamples per interval.
pub const BOOTSTRAP_RESAMPLES: usize = 2000;

/// Mean, median and the 95% percentile-bootstrap interval of the mean of a sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Summary {
    /// Sample mean.
    pub mean: f64,
    /// Sample median.
    pub median: f64,
    /// 2.5% point of the bootstrap distribution of the mean.
    pub ci_lo: f64,
    /// 97.5% point of the bootstrap distribution of the mean.
    pub ci_hi: f64,
}

fn fnv(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01B3)
    })
}

/// [`Summary`] of `x` (non-empty), bootstrapped with a generator seeded by `seed`.
pub fn summarize(x: &[f64], seed: u64) -> Summary {
    let n = x.len();
    let mean = x.iter().sum::<f64>() / n as f64;
    let median = Data::new(x.to_vec()).median();
    if n == 1 {
        return Summary {
            mean,
            median,
            ci_lo: mean,
            ci_hi: mean,
        };
    }
    let mut rng = StdRng::seed_from_u64(seed);
    let means: Vec<f64> = (0..BOOTSTRAP_RESAMPLES)
        .map(|_| (0..n).map(|_| x[rng.random_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    let mut d = Data::new(means);
    Summary {
        mean,
        median,
        ci_lo: d.quantile(0.025),
        ci_hi: d.quantile(0.975),
    }
}

/// One row of `table1_stats.csv`.
#[derive(Clone, Debug, Serialize)]
pub struct CellStats {
    /// `published` or `generated`.
    pub data: String,
    /// Dataset.
    pub dataset: String,
    /// Noise level.
    pub sigma_w: f64,
    /// Solver column.
    pub solver: String,
    /// Trials with an RPE (status ok).
    pub n: usize,
    /// RPE-L mean.
    pub rpe_l_mean: f64,
    /// RPE-L median.
    pub rpe_l_median: f64,
    /// RPE-L mean, 95% CI low.
    pub rpe_l_ci_lo: f64,
    /// RPE-L mean, 95% CI high.
    pub rpe_l_ci_hi: f64,
    /// RPE-E mean.
    pub rpe_e_mean: f64,
    /// RPE-E median.
    pub rpe_e_median: f64,
    /// RPE-E mean, 95% CI low.
    pub rpe_e_ci_lo: f64,
    /// RPE-E mean, 95% CI high.
    pub rpe_e_ci_hi: f64,
    /// Trials certified (certifiable solvers; empty otherwise).
    pub certified: Option<usize>,
    /// Trials that stopped on a convergence test (not an iteration, rank or time limit).
    pub converged: usize,
    /// Paired trials against PUDQ-RTR (0 for PUDQ-RTR itself).
    pub paired: usize,
    /// Mean over paired trials of `100 (PUDQ-RTR - this) / this` in RPE-L.
    pub pudq_change_pct_mean: Option<f64>,
    /// Its 95% CI, low.
    pub pudq_change_pct_ci_lo: Option<f64>,
    /// Its 95% CI, high.
    pub pudq_change_pct_ci_hi: Option<f64>,
    /// Fraction of paired trials where PUDQ-RTR's RPE-L is lower.
    pub pudq_win_fraction: Option<f64>,
}

/// Whether a row's stop is a convergence test rather than a limit.
fn converged(r: &Row) -> bool {
    r.status == "ok"
        && !matches!(
            r.stop.as_str(),
            "max_iterations"
                | "time_limit"
                | "max_rank"
                | "eig_imprecision"
                | "elapsed_time"
                | "non_finite"
                | "interrupted"
        )
}

/// The statistics of every (data, dataset, sigma_w, solver) cell of `rows`, in Table I order
/// (dataset, noise level, then `solvers`' order).
pub fn compute(rows: &[Row], solvers: &[String]) -> Vec<CellStats> {
    let mut cells: Vec<(String, String, f64)> = rows
        .iter()
        .map(|r| (r.data.clone(), r.dataset.clone(), r.sigma_w))
        .collect();
    let order = |d: &str| DATASETS.iter().position(|x| *x == d).unwrap_or(99);
    cells.sort_by(|a, b| {
        (a.0.as_str(), order(&a.1), a.1.as_str())
            .cmp(&(b.0.as_str(), order(&b.1), b.1.as_str()))
            .then(a.2.total_cmp(&b.2))
    });
    cells.dedup();
    let mut out = Vec::new();
    for (data, dataset, sigma_w) in cells {
        let in_cell = |s: &str| -> Vec<&Row> {
            rows.iter()
                .filter(|r| {
                    r.data == data && r.dataset == dataset && r.sigma_w == sigma_w && r.solver == s
                })
                .collect()
        };
        let pudq = in_cell("pudq-rtr");
        for solver in solvers {
            let rs = in_cell(solver);
            let ok: Vec<&&Row> = rs
                .iter()
                .filter(|r| r.rpe_l.is_some() && r.rpe_e.is_some())
                .collect();
            if ok.is_empty() {
                continue;
            }
            let seed = fnv(&format!("{data}/{dataset}/{sigma_w:e}/{solver}"));
            let l: Vec<f64> = ok.iter().filter_map(|r| r.rpe_l).collect();
            let e: Vec<f64> = ok.iter().filter_map(|r| r.rpe_e).collect();
            let (sl, se) = (summarize(&l, seed), summarize(&e, seed ^ 1));
            // Paired with PUDQ-RTR on the same trial.
            let pct: Vec<f64> = if solver == "pudq-rtr" {
                Vec::new()
            } else {
                ok.iter()
                    .filter_map(|r| {
                        let p = pudq.iter().find(|p| p.trial == r.trial)?.rpe_l?;
                        let b = r.rpe_l?;
                        (b > 0.0).then(|| 100.0 * (p - b) / b)
                    })
                    .collect()
            };
            let paired = (!pct.is_empty()).then(|| summarize(&pct, seed ^ 2));
            let certifiable = rs.iter().any(|r| r.certified.is_some());
            out.push(CellStats {
                data: data.clone(),
                dataset: dataset.clone(),
                sigma_w,
                solver: solver.clone(),
                n: ok.len(),
                rpe_l_mean: sl.mean,
                rpe_l_median: sl.median,
                rpe_l_ci_lo: sl.ci_lo,
                rpe_l_ci_hi: sl.ci_hi,
                rpe_e_mean: se.mean,
                rpe_e_median: se.median,
                rpe_e_ci_lo: se.ci_lo,
                rpe_e_ci_hi: se.ci_hi,
                certified: certifiable
                    .then(|| rs.iter().filter(|r| r.certified == Some(true)).count()),
                converged: rs.iter().filter(|r| converged(r)).count(),
                paired: pct.len(),
                pudq_change_pct_mean: paired.map(|p| p.mean),
                pudq_change_pct_ci_lo: paired.map(|p| p.ci_lo),
                pudq_change_pct_ci_hi: paired.map(|p| p.ci_hi),
                pudq_win_fraction: (!pct.is_empty())
                    .then(|| pct.iter().filter(|&&v| v < 0.0).count() as f64 / pct.len() as f64),
            });
        }
    }
    out
}

/// Writes `table1_stats.csv` (atomically).
pub fn write(path: &Path, stats: &[CellStats]) -> Result<(), String> {
    let tmp = path.with_extension(format!("csv.{}.tmp", std::process::id()));
    {
        let mut w = csv::Writer::from_path(&tmp).map_err(|e| format!("{}: {e}", tmp.display()))?;
        for s in stats {
            w.serialize(s).map_err(|e| e.to_string())?;
        }
        w.flush().map_err(|e| e.to_string())?;
    }
    std::fs::rename(&tmp, path).map_err(|e| format!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bootstrap_interval_covers_the_mean_and_shrinks_with_n() {
        let mut rng = StdRng::seed_from_u64(9);
        let sample = |n: usize, rng: &mut StdRng| -> Vec<f64> {
            (0..n).map(|_| 1.0 + rng.random_range(-0.5..0.5)).collect()
        };
        let small = summarize(&sample(10, &mut rng), 1);
        let large = summarize(&sample(1000, &mut rng), 1);
        for s in [small, large] {
            assert!(s.ci_lo <= s.mean && s.mean <= s.ci_hi);
        }
        // Half-width ~ 1.96 sd / sqrt(n), sd of U(-0.5, 0.5) = 0.289.
        let hw = (large.ci_hi - large.ci_lo) / 2.0;
        assert!(
            (hw - 1.96 * 0.2887 / 1000f64.sqrt()).abs() < 0.3 * hw,
            "{hw}"
        );
        assert!(small.ci_hi - small.ci_lo > 3.0 * (large.ci_hi - large.ci_lo));
        // Deterministic, and degenerate for one value.
        assert_eq!(
            summarize(&[1.0, 2.0, 4.0], 3),
            summarize(&[1.0, 2.0, 4.0], 3)
        );
        let one = summarize(&[2.5], 0);
        assert_eq!(
            (one.mean, one.median, one.ci_lo, one.ci_hi),
            (2.5, 2.5, 2.5, 2.5)
        );
        assert_eq!(summarize(&[1.0, 2.0, 10.0], 0).median, 2.0);
    }
}
