//! `pgo generate`: a ground truth and noisy trials with Wishart covariances, plus `manifest.json`.

use crate::CmdResult;
use clap::Args;
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

/// How `--n` sizes a preset's world.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum World {
    /// The side grows with sqrt(n / n_ref): constant density.
    Scaled,
    /// The preset's world: density grows with n.
    Fixed,
}

/// Arguments of `pgo generate`.
#[derive(Args)]
pub(crate) struct GenerateArgs {
    /// Ground truth: a preset (grid1000, manhattan, city) or a g2o file whose vertices are the truth.
    #[arg(long)]
    graph: String,
    /// Number of poses (defaults: 1000, 3500, 10000 for grid1000, manhattan, city).
    #[arg(long)]
    n: Option<usize>,
    /// How --n sizes the world: scaled (default) keeps the preset's density (edges per pose,
    /// revisit rate), fixed keeps the preset's world and packs more poses into it (denser).
    #[arg(long, value_enum, default_value_t = World::Scaled)]
    world: World,
    /// Comma-separated noise levels sigma_w.
    #[arg(long, value_delimiter = ',', default_values_t = [1.0e-5, 5.6e-5, 3.2e-4, 1.8e-3, 1.0e-2])]
    sigma_w: Vec<f64>,
    /// Trials per noise level (numbered level-major: trial (level - 1) T + replicate).
    #[arg(long, default_value_t = 1)]
    trials: usize,
    /// Write only this trial number (and the ground truth); its seed depends on the dataset, the
    /// level and the replicate only, so it is the same file a full run writes.
    #[arg(long)]
    only_trial: Option<usize>,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Noise model: euclidean (matches the published files) or lie (eq. 8).
    #[arg(long, value_enum, default_value_t = datagen::NoiseModel::Euclidean)]
    noise: datagen::NoiseModel,
    /// Wishart scale: per-dof (matches the published files) or raw (the paper's text).
    #[arg(long, value_enum, default_value_t = datagen::WishartScale::PerDof)]
    wishart: datagen::WishartScale,
    /// Dataset name in the file names (default: Grid1000, M3500, city10000, or the file's stem).
    #[arg(long)]
    name: Option<String>,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
}

pub(crate) fn run(a: GenerateArgs) -> CmdResult {
    let t = Instant::now();
    let n_or = |default: usize| a.n.unwrap_or(default);
    let preset = |gw: datagen::truth::GridWorld, n_ref: usize| match a.world {
        World::Scaled => gw.at_constant_density(n_or(n_ref), n_ref),
        World::Fixed => datagen::truth::GridWorld {
            n: n_or(n_ref),
            ..gw
        },
    };
    let (source, default_name) = match a.graph.as_str() {
        "grid1000" | "grid" => (
            datagen::GraphSource::Preset(preset(datagen::truth::GridWorld::grid1000(), 1000)),
            format!("Grid{}", n_or(1000)),
        ),
        "manhattan" => (
            datagen::GraphSource::Preset(preset(datagen::truth::GridWorld::manhattan(3500), 3500)),
            format!("M{}", n_or(3500)),
        ),
        "city" => (
            datagen::GraphSource::Preset(preset(datagen::truth::GridWorld::city(10000), 10000)),
            format!("city{}", n_or(10000)),
        ),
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
        only_trial: a.only_trial,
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
