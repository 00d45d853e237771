//! `table1.md`: Table I laid out like the paper's, from the rows of `table1.csv` only.

use crate::stats::CellStats;
use crate::table1::{DATASETS, Row};
use std::fmt::Write;

/// Table I of the paper (RPE-L, RPE-E) per dataset and trial: SE-Sync (= Cartan-Sync) and
/// Algorithm 1. For display beside our numbers when the sweep ran on the published data.
pub const PAPER: [(&str, [[f64; 4]; 5]); 3] = [
    (
        "Grid1000",
        [
            [6.2e-3, 1.2e-2, 5.4e-3, 1.1e-2],
            [1.5e-2, 2.9e-2, 1.3e-2, 2.6e-2],
            [3.5e-2, 7.1e-2, 3.1e-2, 6.2e-2],
            [7.9e-2, 1.6e-1, 7.0e-2, 1.4e-1],
            [1.9e-1, 3.9e-1, 1.7e-1, 3.4e-1],
        ],
    ),
    (
        "M3500",
        [
            [5.4e-3, 1.1e-2, 4.4e-3, 8.7e-3],
            [1.3e-2, 2.6e-2, 1.0e-2, 2.1e-2],
            [3.1e-2, 6.2e-2, 2.5e-2, 5.0e-2],
            [7.4e-2, 1.5e-1, 6.0e-2, 1.2e-1],
            [1.7e-1, 3.4e-1, 1.4e-1, 2.9e-1],
        ],
    ),
    (
        "city10000",
        [
            [4.9e-3, 9.7e-3, 3.6e-3, 7.1e-3],
            [1.2e-2, 2.3e-2, 8.5e-3, 1.7e-2],
            [2.8e-2, 5.5e-2, 2.0e-2, 4.0e-2],
            [6.6e-2, 1.3e-1, 4.8e-2, 9.5e-2],
            [1.6e-1, 3.1e-1, 1.2e-1, 2.3e-1],
        ],
    ),
];

/// The paper's cell `(rpe_l, rpe_e)` for a solver, if it has one.
pub fn paper_cell(dataset: &str, trial: usize, solver: &str) -> Option<(f64, f64)> {
    let (_, t) = PAPER.iter().find(|(d, _)| *d == dataset)?;
    let c = t.get(trial.checked_sub(1)?)?;
    match solver {
        "sesync" | "cartan-sync" | "cpl-sync" => Some((c[0], c[1])),
        "pudq-rtr" => Some((c[2], c[3])),
        _ => None,
    }
}

fn display_name(d: &str) -> &str {
    if d == "city10000" { "City10k" } else { d }
}

fn sci(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.2e}")).unwrap_or_else(|| "—".into())
}

/// `100 (a - b) / b`, the percent change of `a` relative to `b`.
pub fn percent(a: Option<f64>, b: Option<f64>) -> Option<f64> {
    match (a, b) {
        (Some(a), Some(b)) if b != 0.0 => Some(100.0 * (a - b) / b),
        _ => None,
    }
}

fn pct(v: Option<f64>) -> String {
    v.map(|x| format!("{x:+.1}%")).unwrap_or_else(|| "—".into())
}

/// Renders the markdown report (`stats`: the Monte-Carlo statistics of the same rows).
pub fn render(rows: &[Row], data_label: &str, solvers: &[String], stats: &[CellStats]) -> String {
    let find = |d: &str, k: usize, s: &str| {
        rows.iter()
            .rev()
            .find(|r| r.data == data_label && r.dataset == d && r.trial == k && r.solver == s)
    };
    let mut trials: Vec<(String, usize, f64)> = rows
        .iter()
        .filter(|r| r.data == data_label)
        .map(|r| (r.dataset.clone(), r.trial, r.sigma_w))
        .collect();
    trials.sort_by(|a, b| {
        let ia = DATASETS.iter().position(|d| *d == a.0).unwrap_or(99);
        let ib = DATASETS.iter().position(|d| *d == b.0).unwrap_or(99);
        (ia, a.1).cmp(&(ib, b.1))
    });
    trials.dedup_by(|a, b| a.0 == b.0 && a.1 == b.1);
    // With several trials per noise level the rows are told apart by their trial number.
    let replicated = trials
        .windows(2)
        .any(|w| w[0].0 == w[1].0 && w[0].2 == w[1].2);
    let display_name = |d: &str| -> String { display_name(d).to_string() };
    let label = |d: &str, k: usize| -> String {
        if replicated {
            format!("{} #{k}", display_name(d))
        } else {
            display_name(d)
        }
    };
    let baselines: Vec<&String> = solvers.iter().filter(|s| *s != "pudq-rtr").collect();
    let mut md = String::new();
    let _ = writeln!(md, "# Table I ({data_label} data)\n");
    let _ = writeln!(
        md,
        "RPE-L (eq. 31) and RPE-E (eq. 32) per solver; PUDQ-RTR's percent change relative to SE-Sync in \
         parentheses. Generated from `table1.csv` by `pgo table1`.\n"
    );
    let mut header = String::from("| Dataset | sigma_w |");
    let mut rule = String::from("|---|---|");
    for b in &baselines {
        let _ = write!(header, " {b} RPE-L | {b} RPE-E |");
        rule.push_str("---|---|");
    }
    header.push_str(" PUDQ-RTR RPE-L | PUDQ-RTR RPE-E |");
    rule.push_str("---|---|");
    let _ = writeln!(md, "{header}\n{rule}");
    for (d, k, sw) in &trials {
        let mut line = format!("| {} | {:.1e} |", label(d, *k), sw);
        for b in &baselines {
            let r = find(d, *k, b);
            let _ = write!(
                line,
                " {} | {} |",
                sci(r.and_then(|r| r.rpe_l)),
                sci(r.and_then(|r| r.rpe_e))
            );
        }
        let p = find(d, *k, "pudq-rtr");
        let s = find(d, *k, "sesync");
        let (pl, pe) = (p.and_then(|r| r.rpe_l), p.and_then(|r| r.rpe_e));
        let (sl, se) = (s.and_then(|r| r.rpe_l), s.and_then(|r| r.rpe_e));
        let _ = write!(
            line,
            " {} ({}) | {} ({}) |",
            sci(pl),
            pct(percent(pl, sl)),
            sci(pe),
            pct(percent(pe, se))
        );
        let _ = writeln!(md, "{line}");
    }

    let _ = writeln!(
        md,
        "\n## Percent change of PUDQ-RTR's RPE-L relative to each other solver column\n\n\
         (sesync and cartan-sync minimize the isotropic objective; lm-se2 the same anisotropic \
         objective as PUDQ-RTR; `:odometry` columns start from the odometry composition.)\n"
    );
    let mut h = String::from("| Dataset | sigma_w |");
    let mut r2 = String::from("|---|---|");
    for b in &baselines {
        let _ = write!(h, " vs {b} |");
        r2.push_str("---|");
    }
    let _ = writeln!(md, "{h}\n{r2}");
    for (d, k, sw) in &trials {
        let mut line = format!("| {} | {:.1e} |", label(d, *k), sw);
        let pl = find(d, *k, "pudq-rtr").and_then(|r| r.rpe_l);
        for b in &baselines {
            let _ = write!(
                line,
                " {} |",
                pct(percent(pl, find(d, *k, b).and_then(|r| r.rpe_l)))
            );
        }
        let _ = writeln!(md, "{line}");
    }

    // The certifiable solvers: the polish, and the certificates.
    let certifiable: Vec<&String> = solvers
        .iter()
        .filter(|s| matches!(s.as_str(), "sesync" | "cartan-sync" | "cpl-sync"))
        .collect();
    if !certifiable.is_empty() {
        let _ = writeln!(
            md,
            "\n## Certifiable solvers: before and after the polish, and the certificate\n\n\
             RPE-L of the rounded estimate (SE-Sync C++'s output) and of the returned, polished one \
             (a local solve of the isotropic objective from the rounded estimate, kept when it \
             lowers it); `certified`: the estimate's cost is within 1e-6 of a rigorous lower bound.\n"
        );
        let mut h = String::from("| Dataset | sigma_w |");
        let mut r2 = String::from("|---|---|");
        for s in &certifiable {
            let _ = write!(h, " {s} rounded | {s} polished | {s} certified |");
            r2.push_str("---|---|---|");
        }
        let _ = writeln!(md, "{h}\n{r2}");
        for (d, k, sw) in &trials {
            let mut line = format!("| {} | {:.1e} |", label(d, *k), sw);
            for s in &certifiable {
                let r = find(d, *k, s);
                let _ = write!(
                    line,
                    " {} | {} | {} |",
                    sci(r.and_then(|r| r.rpe_l_unpolished.or(r.rpe_l))),
                    sci(r.and_then(|r| r.rpe_l)),
                    r.and_then(|r| r.certified)
                        .map_or("—".to_string(), |c| c.to_string())
                );
            }
            let _ = writeln!(md, "{line}");
        }
        let mut counts = String::from("\nCertified:");
        for s in &certifiable {
            let rs: Vec<&Row> = trials
                .iter()
                .filter_map(|(d, k, _)| find(d, *k, s))
                .collect();
            let c = rs.iter().filter(|r| r.certified == Some(true)).count();
            let _ = write!(counts, " {s} {c} of {};", rs.len());
        }
        let _ = writeln!(md, "{}", counts.trim_end_matches(';'));
    }

    render_stats(&mut md, stats, data_label, &display_name);

    let _ = writeln!(md, "\n## Runs\n");
    let _ = writeln!(
        md,
        "| Dataset | sigma_w | solver | iterations | time (s) | se2 cost | isotropic cost | certified | stop | status |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|");
    for (d, k, sw) in &trials {
        for s in solvers {
            if let Some(r) = find(d, *k, s) {
                let _ = writeln!(
                    md,
                    "| {} | {:.1e} | {} | {} | {} | {} | {} | {} | {} | {} |",
                    label(d, *k),
                    sw,
                    s,
                    r.iterations
                        .map(|v| v.to_string())
                        .unwrap_or_else(|| "—".into()),
                    r.time_s
                        .map(|v| format!("{v:.3}"))
                        .unwrap_or_else(|| "—".into()),
                    r.cost_se2
                        .map(|v| format!("{v:.6e}"))
                        .unwrap_or_else(|| "—".into()),
                    r.cost_isotropic
                        .map(|v| format!("{v:.6e}"))
                        .unwrap_or_else(|| "—".into()),
                    r.certified
                        .map(|v| v.to_string())
                        .unwrap_or_else(|| "—".into()),
                    r.stop,
                    r.status
                );
            }
        }
    }

    if data_label == "published" {
        let _ = writeln!(md, "\n## Against the paper's Table I (published trials)\n");
        let _ = writeln!(
            md,
            "Relative difference of each of our cells from the paper's (RPE-L / RPE-E).\n"
        );
        let _ = writeln!(
            md,
            "| Dataset | sigma_w | solver | RPE-L ours | RPE-L paper | diff | RPE-E ours | RPE-E paper | diff |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|");
        for (d, k, sw) in &trials {
            for s in solvers {
                let (Some(r), Some((pl, pe))) = (find(d, *k, s), paper_cell(d, *k, s)) else {
                    continue;
                };
                let _ = writeln!(
                    md,
                    "| {} | {:.1e} | {} | {} | {:.1e} | {} | {} | {:.1e} | {} |",
                    label(d, *k),
                    sw,
                    s,
                    sci(r.rpe_l),
                    pl,
                    pct(percent(r.rpe_l, Some(pl))),
                    sci(r.rpe_e),
                    pe,
                    pct(percent(r.rpe_e, Some(pe)))
                );
            }
        }
    }
    md
}

/// The statistics section: one line per (dataset, noise level, solver).
fn render_stats(
    md: &mut String,
    stats: &[CellStats],
    data_label: &str,
    display_name: &dyn Fn(&str) -> String,
) {
    let cells: Vec<&CellStats> = stats.iter().filter(|c| c.data == data_label).collect();
    if cells.is_empty() {
        return;
    }
    let max_n = cells.iter().map(|c| c.n).max().unwrap_or(0);
    let _ = writeln!(
        md,
        "\n## Statistics over trials (`table1_stats.csv`)\n\n\
         Per noise level: mean [95% percentile-bootstrap CI of the mean, 2000 resamples] and median \
         over its trials (up to {max_n} here); PUDQ-RTR's paired percent change in RPE-L against each \
         column, `100 (PUDQ-RTR - column) / column` per trial, with its CI, and the fraction of trials \
         PUDQ-RTR wins; certified and converged counts.\n"
    );
    let _ = writeln!(
        md,
        "| Dataset | sigma_w | solver | n | RPE-L mean [95% CI] | RPE-L median | RPE-E mean [95% CI] | PUDQ-RTR change [95% CI] | PUDQ-RTR wins | certified | converged |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|");
    for c in cells {
        let change = match (
            c.pudq_change_pct_mean,
            c.pudq_change_pct_ci_lo,
            c.pudq_change_pct_ci_hi,
        ) {
            (Some(m), Some(lo), Some(hi)) => format!("{m:+.1}% [{lo:+.1}, {hi:+.1}]"),
            _ => "—".into(),
        };
        let _ = writeln!(
            md,
            "| {} | {:.1e} | {} | {} | {:.3e} [{:.3e}, {:.3e}] | {:.3e} | {:.3e} [{:.3e}, {:.3e}] | {} | {} | {} | {} |",
            display_name(&c.dataset),
            c.sigma_w,
            c.solver,
            c.n,
            c.rpe_l_mean,
            c.rpe_l_ci_lo,
            c.rpe_l_ci_hi,
            c.rpe_l_median,
            c.rpe_e_mean,
            c.rpe_e_ci_lo,
            c.rpe_e_ci_hi,
            change,
            c.pudq_win_fraction
                .map_or("—".to_string(), |w| format!("{:.0}%", 100.0 * w)),
            c.certified.map_or("—".to_string(), |v| v.to_string()),
            c.converged
        );
    }
}
