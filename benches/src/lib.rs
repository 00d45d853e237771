//! Shared inputs of the criterion benchmarks: the published trials when `../shared` is there,
//! otherwise the same-named generated datasets (deterministic, seed 1).

use posegraph::{PoseGraph, ReadOptions};

/// Loads `<name>.g2o` (e.g. `M3500_1`) from the published data, else generates the preset trial.
pub fn load(name: &str) -> PoseGraph {
    if let Some(dir) = posegraph::published_data_dir() {
        let p = dir.join(format!("{name}.g2o"));
        if p.is_file() {
            return posegraph::read_g2o(p, &ReadOptions::default()).expect("published file reads");
        }
    }
    let (dataset, trial) = name.rsplit_once('_').expect("name_trial");
    let trial: usize = trial.parse().expect("trial number");
    let gw = match dataset {
        "Grid1000" => datagen::truth::GridWorld::grid1000(),
        "M3500" => datagen::truth::GridWorld::manhattan(3500),
        _ => datagen::truth::GridWorld::city(10000),
    };
    let truth = gw.generate(&mut datagen::rng(1));
    let sigma = [1.0e-5, 5.6e-5, 3.2e-4, 1.8e-3, 1.0e-2][trial - 1];
    let opts = datagen::NoiseOptions {
        sigma_w: sigma,
        scale: datagen::WishartScale::PerDof,
        model: datagen::NoiseModel::Euclidean,
    };
    datagen::noisy_trial(&truth, &opts, &mut datagen::rng(trial as u64))
        .expect("representable noise")
}
