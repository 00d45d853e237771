//! `pgo cayley-study`: tightness, ablation, certification and timing of the planar Cayley-map
//! relaxations (`crates/cayley`), the shapes of the second paper's Figs. 2, 5, 6 and 9, plus the
//! certification of small induced subgraphs of the published Table I data against PUDQ-RTR.
//!
//! Every part writes its CSV row by row (flushed), so an interrupted study keeps what it finished.

use crate::csv_num as num;
use crate::plots;
use cayley::SdpOptions;
use cayley::graph::{CayleyGraph, GraphSdpSolution, trajectory};
use cayley::pose::Redundant;
use clap::Args;
use posegraph::{PoseGraph, ReadOptions};
use pudq::Pose2;
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rand_distr::Distribution;
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::time::Instant;

type Res<T> = Result<T, Box<dyn std::error::Error>>;

/// The study's parts, in order.
const PARTS: [&str; 5] = ["rotation", "pose", "trajectory", "subgraphs", "timing"];

#[derive(Args)]
pub struct CayleyStudyArgs {
    /// A few trials per noise level and small sizes only (under a minute).
    #[arg(long)]
    quick: bool,
    /// Trials per noise level (default: 100 for rotation averaging, 20 for pose averaging and
    /// trajectories; 10, 3 and 3 with --quick).
    #[arg(long)]
    trials: Option<usize>,
    /// Rotations or poses averaged per trial.
    #[arg(long, default_value_t = 10)]
    m: usize,
    /// Poses of the synthetic trajectory (paper Fig. 9: 20).
    #[arg(long, default_value_t = 20)]
    k: usize,
    /// Trajectory part: the random local-solver start moves each true pose by this standard
    /// deviation in x and y (m) and heading (rad).
    #[arg(long, default_value_t = 1.0)]
    init_spread: f64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Parts to run, comma-separated: rotation, pose, trajectory, subgraphs, timing.
    #[arg(long, value_delimiter = ',', default_values_t = PARTS.map(String::from))]
    parts: Vec<String>,
    /// Folder with the published Table I files (default: ../shared/datasets/planar_pgo or
    /// $PGO_PUBLISHED_DATA), for the subgraph and timing parts.
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// Induced-subgraph sizes (first N vertices) to certify (default 10,20,30,50; --quick 10,20).
    #[arg(long, value_delimiter = ',')]
    sizes: Option<Vec<usize>>,
    /// Published files (stems) whose subgraphs are certified (default: all 15; --quick the three
    /// `_1` files).
    #[arg(long, value_delimiter = ',')]
    files: Option<Vec<String>>,
    /// File (stem) whose subgraphs are timed.
    #[arg(long, default_value = "M3500_1")]
    timing_file: String,
    /// Timing: stop growing N once one SDP solve takes longer than this (seconds; --quick 10).
    #[arg(long, default_value_t = 120.0)]
    timing_limit: f64,
    /// Output folder.
    #[arg(long, default_value = "results")]
    out: PathBuf,
}

fn writer(path: &Path) -> Res<csv::Writer<std::fs::File>> {
    csv::Writer::from_path(path).map_err(|e| format!("{}: {e}", path.display()).into())
}

/// Runs the study; returns the JSON summary.
pub fn run(a: CayleyStudyArgs) -> Res<Value> {
    let start = Instant::now();
    if let Some(p) = a.parts.iter().find(|p| !PARTS.contains(&p.as_str())) {
        return Err(format!(
            "--parts: unknown part `{p}` (expected {})",
            PARTS.join(", ")
        )
        .into());
    }
    if a.trials == Some(0) || a.m == 0 || a.k < 2 {
        return Err("--trials and --m must be at least 1 and --k at least 2".into());
    }
    if !(a.init_spread.is_finite() && a.init_spread >= 0.0) {
        return Err("--init-spread must be finite and >= 0".into());
    }
    std::fs::create_dir_all(&a.out).map_err(|e| format!("{}: {e}", a.out.display()))?;
    let has = |p: &str| a.parts.iter().any(|q| q == p);
    let mut summary = serde_json::Map::new();
    let mut figures: Vec<PathBuf> = Vec::new();
    // The first version's flat keys (rotation: csv, sigma, trials_per_sigma, rank1_fraction,
    // local_global_fraction; pose: pose_*) are kept beside the nested per-part objects.
    if has("rotation") {
        let r = rotation_averaging(&a, &mut figures)?;
        for k in [
            "csv",
            "sigma",
            "trials_per_sigma",
            "rank1_fraction",
            "local_global_fraction",
        ] {
            summary.insert(k.into(), r[k].clone());
        }
        summary.insert("rotation".into(), r);
    }
    if has("pose") {
        let p = pose_averaging(&a, &mut figures)?;
        for (flat, k) in [
            ("pose_csv", "csv"),
            ("pose_sigma", "sigma"),
            ("pose_rank1_redundant", "rank1_redundant"),
            ("pose_rank1_plain", "rank1_plain"),
            ("pose_local_global", "local_global"),
        ] {
            summary.insert(flat.into(), p[k].clone());
        }
        summary.insert("pose".into(), p);
    }
    if has("trajectory") {
        summary.insert("trajectory".into(), trajectories(&a, &mut figures)?);
    }
    if has("subgraphs") || has("timing") {
        let dir = a
            .data_dir
            .clone()
            .or_else(posegraph::published_data_dir)
            .ok_or("no published data: pass --data-dir (the folder with M3500_1.g2o etc.)")?;
        if has("subgraphs") {
            summary.insert("subgraphs".into(), subgraphs(&a, &dir)?);
        }
        if has("timing") {
            summary.insert("timing".into(), timing(&a, &dir, &mut figures)?);
        }
    }
    summary.insert(
        "figures".into(),
        json!(
            figures
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
        ),
    );
    summary.insert("wall_time_s".into(), json!(start.elapsed().as_secs_f64()));
    Ok(Value::Object(summary))
}

/// A per-trial yes/no outcome of a tightness sweep: its column in the printed table, its legend in
/// the figure and its key (fractions vs sigma) in the JSON summary.
struct Flag {
    short: &'static str,
    legend: &'static str,
    key: &'static str,
}

/// A tightness sweep over noise levels: CSV `<stem>.csv`, a printed row of fractions per level,
/// and the figure `<stem>.{png,svg}` of the fraction of trials where each [`Flag`] held vs sigma.
struct Sweep<'a> {
    /// Prefix of the printed lines.
    label: String,
    /// File stem of the CSV and the figure in `--out`.
    stem: &'a str,
    /// Figure title and x-axis label.
    title: String,
    xlabel: &'a str,
    sigmas: &'a [f64],
    trials: usize,
    /// CSV header; each trial returns one record in this layout.
    header: &'a [&'a str],
    flags: &'static [Flag],
}

impl Sweep<'_> {
    /// Runs `trial(level, sigma, t)` for every level and trial; it returns the trial's flags (one per
    /// [`Sweep::flags`]) and its CSV record. The CSV is flushed after each level. Returns the part's
    /// JSON summary: `csv`, `trials_per_sigma`, `sigma` and each flag's fractions.
    fn run(
        &self,
        out: &Path,
        figures: &mut Vec<PathBuf>,
        mut trial: impl FnMut(usize, f64, usize) -> Res<(Vec<bool>, Vec<String>)>,
    ) -> Res<serde_json::Map<String, Value>> {
        let csv_path = out.join(format!("{}.csv", self.stem));
        let mut w = writer(&csv_path)?;
        w.write_record(self.header)?;
        let width = |f: &Flag| f.short.len().max(8);
        let head: String = self
            .flags
            .iter()
            .map(|f| format!(" {:>w$}", f.short, w = width(f)))
            .collect();
        println!("{}: {:>6}{head}", self.label, "sigma");
        let mut per_flag = vec![Vec::new(); self.flags.len()];
        for (level, &sigma) in self.sigmas.iter().enumerate() {
            let mut count = vec![0usize; self.flags.len()];
            for t in 0..self.trials {
                let (held, record) = trial(level, sigma, t)?;
                for (c, h) in count.iter_mut().zip(held) {
                    *c += usize::from(h);
                }
                w.write_record(&record)?;
            }
            w.flush()?;
            let mut line = String::new();
            for ((f, c), series) in self.flags.iter().zip(count).zip(&mut per_flag) {
                let frac = c as f64 / self.trials as f64;
                line += &format!(" {frac:>w$.2}", w = width(f));
                series.push((sigma, frac));
            }
            println!("{}: {sigma:>6}{line}", self.label);
        }
        figures.extend(plots::study_chart(
            out,
            self.stem,
            (&self.title, self.xlabel, "fraction of trials"),
            self.flags
                .iter()
                .zip(&per_flag)
                .map(|(f, s)| (f.legend.to_string(), s.clone()))
                .collect(),
            (true, false),
        )?);
        let mut summary = serde_json::Map::new();
        summary.insert("csv".into(), json!(csv_path.display().to_string()));
        summary.insert("trials_per_sigma".into(), json!(self.trials));
        summary.insert("sigma".into(), json!(self.sigmas));
        for (f, s) in self.flags.iter().zip(&per_flag) {
            summary.insert(
                f.key.into(),
                json!(s.iter().map(|p| p.1).collect::<Vec<_>>()),
            );
        }
        Ok(summary)
    }
}

/// Fig. 2 analogue: planar rotation averaging.
fn rotation_averaging(a: &CayleyStudyArgs, figures: &mut Vec<PathBuf>) -> Res<Value> {
    const FLAGS: &[Flag] = &[
        Flag {
            short: "rank-1",
            legend: "SDP rank 1 (log SVR >= 5)",
            key: "rank1_fraction",
        },
        Flag {
            short: "local",
            legend: "local solver reaches global minimum",
            key: "local_global_fraction",
        },
    ];
    let trials = a.trials.unwrap_or(if a.quick { 10 } else { 100 });
    let sigmas = [0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0];
    let header = [
        "sigma",
        "trial",
        "log_svr",
        "rank1",
        "sdp_cost",
        "global_cost",
        "local_cost",
        "local_is_global",
        "det",
    ];
    let sweep = Sweep {
        label: "rotation averaging".to_string(),
        stem: "cayley_rotation_averaging",
        title: format!("Planar rotation averaging (Cayley), {} rotations", a.m),
        xlabel: "sigma [rad]",
        sigmas: &sigmas,
        trials,
        header: &header,
        flags: FLAGS,
    };
    let summary = sweep.run(&a.out, figures, |level, sigma, t| {
        let normal = rand_distr::Normal::new(0.0, sigma)?;
        let mut rng = StdRng::seed_from_u64(a.seed ^ ((level as u64) << 32) ^ t as u64);
        let truth = rng.random_range(-3.0..3.0);
        let angles = (0..a.m)
            .map(|_| pudq::wrap_angle(truth + cayley::cay(normal.sample(&mut rng))))
            .collect();
        let p = cayley::RotationAveraging {
            angles,
            weights: vec![1.0 / (sigma * sigma); a.m],
        };
        let best = p.brute_force(20_000)?;
        let sdp = p.sdp_solve()?;
        let loc = p.local_solve(rng.random_range(-std::f64::consts::PI..std::f64::consts::PI))?;
        let is_r1 = sdp.log_svr >= 5.0;
        let is_glob = loc.cost <= best.cost * (1.0 + 1e-6);
        let record = vec![
            sigma.to_string(),
            t.to_string(),
            num(sdp.log_svr),
            is_r1.to_string(),
            num(sdp.sdp_cost),
            num(best.cost),
            num(loc.cost),
            is_glob.to_string(),
            num(sdp.det),
        ];
        Ok((vec![is_r1, is_glob], record))
    })?;
    Ok(Value::Object(summary))
}

/// Figs. 5 and 6 analogue: planar pose averaging with and without the redundant constraints.
fn pose_averaging(a: &CayleyStudyArgs, figures: &mut Vec<PathBuf>) -> Res<Value> {
    const FLAGS: &[Flag] = &[
        Flag {
            short: "redundant",
            legend: "SDP rank 1, with redundant constraints",
            key: "rank1_redundant",
        },
        Flag {
            short: "plain",
            legend: "SDP rank 1, without",
            key: "rank1_plain",
        },
        Flag {
            short: "local",
            legend: "local solver reaches global minimum",
            key: "local_global",
        },
    ];
    let sigmas = [0.05, 0.1, 0.3, 0.5, 1.0];
    let trials = a.trials.unwrap_or(if a.quick { 3 } else { 20 });
    let header = [
        "sigma",
        "trial",
        "log_svr_redundant",
        "log_svr_plain",
        "sdp_cost",
        "polished_cost",
        "local_cost",
        "local_is_global",
    ];
    let sweep = Sweep {
        label: "pose averaging".to_string(),
        stem: "cayley_pose_averaging",
        title: format!("Planar pose averaging (Cayley), {} poses", a.m),
        xlabel: "sigma",
        sigmas: &sigmas,
        trials,
        header: &header,
        flags: FLAGS,
    };
    let summary = sweep.run(&a.out, figures, |level, sigma, t| {
        let normal = rand_distr::Normal::new(0.0, sigma)?;
        let mut rng = StdRng::seed_from_u64(a.seed ^ 0x5eed ^ ((level as u64) << 32) ^ t as u64);
        let truth = random_pose(&mut rng, 2.0);
        let poses = (0..a.m)
            .map(|_| {
                let xi = nalgebra::Vector3::new(
                    normal.sample(&mut rng),
                    normal.sample(&mut rng),
                    normal.sample(&mut rng),
                );
                cayley::pose::cay_se2(&xi).inverse().compose(&truth)
            })
            .collect();
        let wt = 1.0 / (sigma * sigma);
        let p = cayley::pose::PoseAveraging {
            poses,
            w_rho: vec![wt; a.m],
            w_phi: vec![wt; a.m],
        };
        let all = p.sdp_solve(Redundant::ALL)?;
        let none = p.sdp_solve(Redundant::NONE)?;
        let loc = p.local_solve(&random_pose(&mut rng, 3.0))?;
        let is_glob = all.log_svr >= 5.0 && loc.cost <= all.polished.cost * (1.0 + 1e-6);
        let record = vec![
            sigma.to_string(),
            t.to_string(),
            num(all.log_svr),
            num(none.log_svr),
            num(all.sdp_cost),
            num(all.polished.cost),
            num(loc.cost),
            is_glob.to_string(),
        ];
        Ok((
            vec![all.log_svr >= 5.0, none.log_svr >= 5.0, is_glob],
            record,
        ))
    })?;
    Ok(Value::Object(summary))
}

fn random_pose(rng: &mut StdRng, scale: f64) -> Pose2 {
    Pose2::new(
        rng.random_range(-scale..scale),
        rng.random_range(-scale..scale),
        rng.random_range(-3.1..3.1),
    )
}

/// Fig. 9 analogue: discrete-time trajectory estimation (`k` poses, unary and odometry
/// measurements), tightness with all redundant constraints, with the paper's only and without
/// (ablation), and how often a randomly started local solver converges at all and reaches the
/// global minimum.
fn trajectories(a: &CayleyStudyArgs, figures: &mut Vec<PathBuf>) -> Res<Value> {
    const FLAGS: &[Flag] = &[
        Flag {
            short: "redundant",
            legend: "SDP rank 1, all redundant constraints",
            key: "rank1_redundant",
        },
        Flag {
            short: "paper",
            legend: "SDP rank 1, the paper's (no relative norm)",
            key: "rank1_paper",
        },
        Flag {
            short: "plain",
            legend: "SDP rank 1, none",
            key: "rank1_plain",
        },
        Flag {
            short: "converged",
            legend: "local solver converges",
            key: "local_converged",
        },
        Flag {
            short: "global",
            legend: "local solver reaches global minimum",
            key: "local_global",
        },
    ];
    let sigmas = [0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0];
    let trials = a.trials.unwrap_or(if a.quick { 2 } else { 20 });
    let header = [
        "sigma",
        "trial",
        "poses",
        "log_svr_redundant",
        "log_svr_paper",
        "log_svr_plain",
        "certified",
        "relative_gap",
        "sdp_cost",
        "global_cost",
        "local_cost",
        "local_converged",
        "local_is_global",
        "sdp_time_s",
        "local_time_s",
    ];
    let (mut sdp_times, mut local_times) = (Vec::new(), Vec::new());
    // Fig. 8 analogue: the first certified trial whose local solve is trapped (sigma, truth, unary
    // measurements, local, global).
    type Example = (f64, Vec<Pose2>, Vec<Pose2>, Vec<Pose2>, Vec<Pose2>);
    let mut example: Option<Example> = None;
    let spread = rand_distr::Normal::new(0.0, a.init_spread)?;
    let sweep = Sweep {
        label: format!("trajectory (K = {})", a.k),
        stem: "cayley_trajectory",
        title: format!("Planar trajectory estimation (Cayley), K = {}", a.k),
        xlabel: "sigma",
        sigmas: &sigmas,
        trials,
        header: &header,
        flags: FLAGS,
    };
    let mut summary = sweep.run(&a.out, figures, |level, sigma, t| {
        let mut rng = StdRng::seed_from_u64(a.seed ^ 0x7a1 ^ ((level as u64) << 32) ^ t as u64);
        let (g, truth) = trajectory(a.k, sigma, &mut rng);
        let all = g.sdp_solve(Redundant::ALL, &SdpOptions::default())?;
        let paper = g.sdp_solve(Redundant::PAPER, &SdpOptions::default())?;
        let none = g.sdp_solve(Redundant::NONE, &SdpOptions::default())?;
        // Random start: every true pose moved by N(0, spread^2) in x, y (m) and heading (rad).
        // (Uniform headings trap the local solver on every trial at every sigma.)
        let init: Vec<Pose2> = truth
            .iter()
            .map(|p| {
                Pose2::new(
                    p.x + spread.sample(&mut rng),
                    p.y + spread.sample(&mut rng),
                    p.theta + spread.sample(&mut rng),
                )
            })
            .collect();
        let loc = g.local_solve(&init)?;
        let global = all.polished.solution.cost.min(loc.solution.cost);
        let converged = loc.grad_norm <= 1e-6 * (1.0 + loc.solution.cost);
        let is_glob = loc.solution.cost <= global * (1.0 + 1e-6);
        sdp_times.push(all.sdp_time_s);
        local_times.push(loc.time_s);
        if example.is_none() && all.certified && !is_glob {
            let unary = g
                .factors
                .iter()
                .filter(|f| matches!(f.attach, cayley::graph::Attach::Unary(_)))
                .map(|f| f.measurement)
                .collect();
            example = Some((
                sigma,
                truth.clone(),
                unary,
                loc.solution.poses.clone(),
                all.polished.solution.poses.clone(),
            ));
        }
        let record = vec![
            sigma.to_string(),
            t.to_string(),
            a.k.to_string(),
            num(all.log_svr),
            num(paper.log_svr),
            num(none.log_svr),
            all.certified.to_string(),
            num(all.relative_gap),
            num(all.sdp_cost),
            num(global),
            num(loc.solution.cost),
            converged.to_string(),
            is_glob.to_string(),
            num(all.sdp_time_s),
            num(loc.time_s),
        ];
        let flags = vec![
            all.log_svr >= 5.0,
            paper.log_svr >= 5.0,
            none.log_svr >= 5.0,
            converged,
            is_glob,
        ];
        Ok((flags, record))
    })?;
    if let Some((sigma, truth, unary, local, global)) = &example {
        let xy = |p: &[Pose2]| p.iter().map(|q| (q.x, q.y)).collect::<Vec<_>>();
        figures.extend(plots::study_chart(
            &a.out,
            "cayley_trajectory_example",
            (
                &format!(
                    "Trajectory (K = {}, sigma = {sigma}): local solver trapped",
                    a.k
                ),
                "x [m]",
                "y [m]",
            ),
            vec![
                ("groundtruth".into(), xy(truth)),
                ("noisy pose measurements".into(), xy(unary)),
                ("local solver (trapped)".into(), xy(local)),
                ("SDP, certified global minimum".into(), xy(global)),
            ],
            (false, false),
        )?);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    summary.insert("poses".into(), json!(a.k));
    summary.insert("init_spread".into(), json!(a.init_spread));
    summary.insert("example_sigma".into(), json!(example.as_ref().map(|e| e.0)));
    summary.insert("mean_sdp_time_s".into(), json!(mean(&sdp_times)));
    summary.insert("mean_local_time_s".into(), json!(mean(&local_times)));
    Ok(Value::Object(summary))
}

/// One certified induced subgraph, compared with PUDQ-RTR.
pub struct SubgraphResult {
    /// Edges of the subgraph.
    pub edges: usize,
    /// The SDP with all redundant constraints, anchored at PUDQ-RTR's anchor pose.
    pub sdp: GraphSdpSolution,
    /// log SVR of the SDP with only the paper's redundant families (ablation).
    pub log_svr_paper: f64,
    /// PUDQ-RTR's objective (chordal init, paper settings) at its estimate and at the Cayley
    /// global minimum.
    pub pudq_cost: (f64, f64),
    /// The Cayley objective at PUDQ-RTR's estimate.
    pub cayley_cost_at_pudq: f64,
    /// The Cayley local minimum reached from PUDQ-RTR's estimate.
    pub cayley_local_from_pudq: f64,
    /// RPE-L (eq. 31 of the PUDQ paper) against the ground truth: PUDQ-RTR, Cayley global.
    pub rpe: (f64, f64),
    /// RPE-L between the two estimates.
    pub rpe_between: f64,
    /// PUDQ-RTR's wall time.
    pub pudq_time_s: f64,
}

/// Certifies the Cayley global minimum of the first `n` vertices of `graph` and compares it with
/// PUDQ-RTR on the same subgraph.
pub fn certify_subgraph(
    graph: &PoseGraph,
    truth: &PoseGraph,
    n: usize,
    options: &SdpOptions,
) -> Res<SubgraphResult> {
    let sub = graph.induced_subgraph(n);
    sub.check_solvable(&format!("first {n} vertices"))?;
    let map = sub.match_vertices(truth)?;
    let truth_poses: Vec<Pose2> = map.iter().map(|&k| truth.vertices[k].pose).collect();
    let init = posegraph::chordal_initialization(&sub)?;
    let settings = pudq_pgo::PgoSettings::default();
    let pudq = pudq_pgo::solve(&sub, &init, &settings, &mut rtr::Silent)?;
    let cg = CayleyGraph::from_pose_graph(&sub, pudq.poses[sub.anchor()]);
    let sdp = cg.sdp_solve(Redundant::ALL, options)?;
    let paper = cg.sdp_solve(Redundant::PAPER, options)?;
    let global = &sdp.polished.solution.poses;
    let mut problem =
        pudq_pgo::PudqPgo::new(&sub, settings.information, pudq_pgo::Preconditioner::None)?;
    let as_pudq = |p: &[Pose2]| p.iter().map(pudq::Pudq::from_pose).collect::<Vec<_>>();
    let pudq_at_global = rtr::Problem::cost(&mut problem, &as_pudq(global));
    let rpe = |e: &[Pose2], t: &[Pose2]| posegraph::metrics::evaluate(&sub, e, t).rpe_l;
    Ok(SubgraphResult {
        edges: sub.num_edges(),
        log_svr_paper: paper.log_svr,
        pudq_cost: (pudq.report.cost, pudq_at_global),
        cayley_cost_at_pudq: cg.cost(&pudq.poses),
        cayley_local_from_pudq: cg.local_solve(&pudq.poses)?.solution.cost,
        rpe: (rpe(&pudq.poses, &truth_poses), rpe(global, &truth_poses)),
        rpe_between: rpe(global, &pudq.poses),
        pudq_time_s: pudq.time_s,
        sdp,
    })
}

fn read(dir: &Path, stem: &str) -> Res<PoseGraph> {
    Ok(posegraph::read_g2o(
        dir.join(format!("{stem}.g2o")),
        &ReadOptions::default(),
    )?)
}

/// The dataset name of a published trial stem (`M3500_3` -> `M3500`).
fn dataset_of(stem: &str) -> &str {
    stem.rsplit_once('_').map_or(stem, |(d, _)| d)
}

/// Item 4 of the issue: certified Cayley optima of small published subgraphs vs PUDQ-RTR.
fn subgraphs(a: &CayleyStudyArgs, dir: &Path) -> Res<Value> {
    let files: Vec<String> = match &a.files {
        Some(f) => f.clone(),
        None => ["Grid1000", "M3500", "city10000"]
            .iter()
            .flat_map(|d| {
                let trials: &[usize] = if a.quick { &[1] } else { &[1, 2, 3, 4, 5] };
                trials.iter().map(move |t| format!("{d}_{t}"))
            })
            .collect(),
    };
    let sizes = a.sizes.clone().unwrap_or(if a.quick {
        vec![10, 20]
    } else {
        vec![10, 20, 30, 50]
    });
    let csv_path = a.out.join("cayley_subgraphs.csv");
    let mut w = writer(&csv_path)?;
    w.write_record([
        "file",
        "n",
        "edges",
        "loops",
        "lifted_size",
        "constraints",
        "status",
        "log_svr",
        "certified",
        "relative_gap",
        "sdp_cost",
        "log_svr_paper",
        "cayley_global_cost",
        "cayley_cost_at_pudq",
        "cayley_local_from_pudq",
        "pudq_cost",
        "pudq_cost_at_cayley_global",
        "rpe_l_pudq",
        "rpe_l_cayley",
        "rpe_l_between",
        "sdp_time_s",
        "pudq_time_s",
    ])?;
    println!(
        "subgraphs: {:>12} {:>4} {:>4} {:>7} {:>9} {:>7} {:>10} {:>10} {:>9} {:>7}",
        "file",
        "N",
        "M",
        "log SVR",
        "certified",
        "paper",
        "RPE PUDQ",
        "RPE Cayley",
        "between",
        "SDP s"
    );
    let (mut done, mut certified, mut rank1_paper) = (0usize, 0usize, 0usize);
    let mut truths: std::collections::BTreeMap<String, PoseGraph> = Default::default();
    for f in &files {
        let graph = read(dir, f)?;
        let d = dataset_of(f).to_string();
        if !truths.contains_key(&d) {
            truths.insert(d.clone(), read(dir, &format!("{d}_ground_truth"))?);
        }
        for &n in &sizes {
            let r = certify_subgraph(&graph, &truths[&d], n, &SdpOptions::default())
                .map_err(|e| format!("{f}, first {n} vertices: {e}"))?;
            let s = &r.sdp;
            done += 1;
            certified += usize::from(s.certified);
            rank1_paper += usize::from(r.log_svr_paper >= 5.0);
            println!(
                "subgraphs: {f:>12} {n:>4} {:>4} {:>7.2} {:>9} {:>7.2} {:>10.3e} {:>10.3e} {:>9.1e} {:>7.2}",
                r.edges,
                s.log_svr,
                s.certified,
                r.log_svr_paper,
                r.rpe.0,
                r.rpe.1,
                r.rpe_between,
                s.sdp_time_s
            );
            w.write_record([
                f.clone(),
                n.to_string(),
                r.edges.to_string(),
                (r.edges + 1 - n.min(graph.num_vertices())).to_string(),
                s.lifted_size.to_string(),
                s.num_constraints.to_string(),
                s.status.clone(),
                num(s.log_svr),
                s.certified.to_string(),
                num(s.relative_gap),
                num(s.sdp_cost),
                num(r.log_svr_paper),
                num(s.polished.solution.cost),
                num(r.cayley_cost_at_pudq),
                num(r.cayley_local_from_pudq),
                num(r.pudq_cost.0),
                num(r.pudq_cost.1),
                num(r.rpe.0),
                num(r.rpe.1),
                num(r.rpe_between),
                num(s.sdp_time_s),
                num(r.pudq_time_s),
            ])?;
            w.flush()?;
        }
    }
    Ok(json!({
        "csv": csv_path.display().to_string(),
        "files": files,
        "sizes": sizes,
        "solved": done,
        "certified": certified,
        "rank1_paper_families": rank1_paper,
    }))
}

/// Side of the lifted matrix above which the dense (undecomposed) cone is not attempted: clarabel
/// factors a dense block of `(n (n + 1) / 2)^2` entries for it every iteration, ~30 s at side 67
/// (N = 10) and, extrapolating the cubic growth, about an hour at side 146 (N = 20).
const DENSE_LIMIT: usize = 100;

/// SDP time vs subgraph size, with and without chordal decomposition, up to where clarabel stops
/// being practical (the first solve over `--timing-limit`, or a failure).
fn timing(a: &CayleyStudyArgs, dir: &Path, figures: &mut Vec<PathBuf>) -> Res<Value> {
    let graph = read(dir, &a.timing_file)?;
    let limit = if a.quick {
        a.timing_limit.min(10.0)
    } else {
        a.timing_limit
    };
    // --quick: small sizes only, and no dense cone (it alone takes ~30 s at N = 10).
    let max_n = if a.quick { 50 } else { usize::MAX };
    let sizes: Vec<usize> = [
        10, 20, 30, 50, 75, 100, 150, 200, 300, 400, 600, 800, 1200, 1600,
    ]
    .into_iter()
    .filter(|&n| n <= graph.num_vertices() && n <= max_n)
    .collect();
    let csv_path = a.out.join("cayley_timing.csv");
    let mut w = writer(&csv_path)?;
    w.write_record([
        "file",
        "n",
        "edges",
        "lifted_size",
        "constraints",
        "chordal",
        "status",
        "log_svr",
        "certified",
        "sdp_iterations",
        "sdp_time_s",
        "local_time_s",
    ])?;
    println!(
        "timing ({}): {:>5} {:>5} {:>7} {:>8} {:>8} {:>10} {:>9}",
        a.timing_file, "N", "M", "lifted", "chordal", "log SVR", "status", "time s"
    );
    let mut series: [Vec<(f64, f64)>; 3] = Default::default();
    let mut stopped_at: Option<(usize, String)> = None;
    let mut dense_on = !a.quick;
    for &n in &sizes {
        let sub = graph.induced_subgraph(n);
        if sub.check_solvable("subgraph").is_err() {
            continue;
        }
        let init = posegraph::chordal_initialization(&sub)?;
        let cg = CayleyGraph::from_pose_graph(&sub, init[sub.anchor()]);
        let mut over = false;
        for chordal in [true, false] {
            if !chordal && (!dense_on || cg.lifted_size() > DENSE_LIMIT) {
                continue;
            }
            let opts = SdpOptions {
                chordal,
                time_limit: Some(limit),
            };
            let (ncons, status, svr, cert, iters, secs, lsecs) =
                match cg.sdp_solve(Redundant::ALL, &opts) {
                    Ok(s) => (
                        s.num_constraints.to_string(),
                        s.status.clone(),
                        s.log_svr,
                        s.certified,
                        s.sdp_iterations,
                        s.sdp_time_s,
                        s.polished.time_s,
                    ),
                    Err(e) => (
                        String::new(),
                        format!("error: {e}"),
                        f64::NAN,
                        false,
                        0,
                        f64::NAN,
                        f64::NAN,
                    ),
                };
            println!(
                "timing ({}): {n:>5} {:>5} {:>7} {:>8} {svr:>8.2} {status:>10} {secs:>9.2}",
                a.timing_file,
                sub.num_edges(),
                cg.lifted_size(),
                chordal
            );
            w.write_record([
                a.timing_file.clone(),
                n.to_string(),
                sub.num_edges().to_string(),
                cg.lifted_size().to_string(),
                ncons,
                chordal.to_string(),
                status.clone(),
                num(svr),
                cert.to_string(),
                iters.to_string(),
                num(secs),
                num(lsecs),
            ])?;
            w.flush()?;
            let ok = secs.is_finite() && secs <= limit && status == "Solved";
            if secs.is_finite() {
                series[usize::from(!chordal)].push((n as f64, secs));
                if chordal {
                    series[2].push((n as f64, lsecs.max(1e-6)));
                }
            }
            if !ok {
                if chordal {
                    over = true;
                    stopped_at = Some((n, status));
                } else {
                    dense_on = false;
                }
            }
        }
        if over {
            break;
        }
    }
    figures.extend(plots::study_chart(
        &a.out,
        "cayley_timing",
        (
            &format!(
                "Cayley pose-graph SDP on clarabel: {} subgraphs",
                a.timing_file
            ),
            "poses N",
            "seconds",
        ),
        vec![
            ("SDP, chordal decomposition".into(), series[0].clone()),
            ("SDP, one dense cone".into(), series[1].clone()),
            ("local solver (polish)".into(), series[2].clone()),
        ],
        (true, true),
    )?);
    Ok(json!({
        "csv": csv_path.display().to_string(),
        "file": a.timing_file,
        "limit_s": limit,
        "chordal": series[0],
        "dense": series[1],
        "stopped_at_n": stopped_at.as_ref().map(|s| s.0),
        "stopped_status": stopped_at.map(|s| s.1),
    }))
}
