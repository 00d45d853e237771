//! Dataset generation for the Table I sweeps (Warke et al., Sec. VI-A and footnote 4): Wishart
//! covariances, noise on ground-truth measurements, and synthetic ground truths (Grid1000-, M3500- and
//! City10000-like), deterministic from a seed.
//!
//! # Covariances (Sec. VI-A)
//! `Sigma_ij ~ W_3(sigma_w Sigma_w, 10)` with `Sigma_w = J_3 + diag(u)`, `u_k ~ U(0, 1]` per edge, drawn
//! by the Bartlett decomposition. The paper's text gives `E[Sigma] = 10 sigma_w Sigma_w`; the published
//! files behave like that Wishart divided by its 10 degrees of freedom (their mean PUDQ-tangent
//! covariance is `sigma_w (J_3 + I/2)`, measured). [`WishartScale::PerDof`] (the default) matches the
//! files; [`WishartScale::Raw`] is the text's convention.
//!
//! # Noise
//! The covariance is a PUDQ-tangent covariance `Sigma_p`; the file stores the se(2) information
//! `(4 B^T Sigma_p B)^-1` (eq. 90 inverted), which is the representation of the published files.
//! - [`NoiseModel::Lie`]: `z = z_true (+) Exp_1(eta)`, `eta ~ N(0, Sigma_p)` (eq. 8, the paper's text).
//! - [`NoiseModel::Euclidean`]: `z = z_true * (t, theta)` with `(t, theta) ~ N(0, 4 B^T Sigma_p B)`, the
//!   Euclidean error vector (what g2o perturbs). On the published files the stored information whitens
//!   the Euclidean error vector to a chi-square mean of 3.0 at every noise level while the Lie residual
//!   reaches 3.4-3.6 at sigma_w = 1e-2 (../shared/datasets/README.md), which is what this model produces;
//!   it is the default for reproducing the published data, and `Lie` is selectable.
//!
//! The VERTEX values of a noisy file are the odometry composition of its noisy measurements, as in the
//! published files.
#![warn(missing_docs)]

pub mod truth;

use nalgebra::{Matrix3, Vector3};
use posegraph::{Edge, PoseGraph};
use pudq::{Pose2, Pudq, b_matrix};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use rand_distr::{ChiSquared, Distribution, StandardNormal};

/// Version of the generator, recorded in manifests (bump when outputs change for a given seed).
/// Version 2: trials after the first of a noise level are seeded from (dataset, level, replicate)
/// alone (version 1 numbered them through; the first trial of each level is unchanged).
pub const GENERATOR_VERSION: &str = "2";

/// The random generator used everywhere (a named algorithm, so outputs are stable across releases).
pub type Rng = Xoshiro256PlusPlus;

/// A seeded generator.
pub fn rng(seed: u64) -> Rng {
    Rng::seed_from_u64(seed)
}

/// Scale convention of the Wishart covariances.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum WishartScale {
    /// `W_3(sigma_w Sigma_w, 10) / 10`: mean `sigma_w Sigma_w` (matches the published files; default).
    PerDof,
    /// `W_3(sigma_w Sigma_w, 10)`: mean `10 sigma_w Sigma_w` (the paper's text).
    Raw,
}

/// How measurements are perturbed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum NoiseModel {
    /// Euclidean error vector `(t, theta)` composed on the right (matches the published files; default).
    Euclidean,
    /// `Exp_1` of PUDQ-tangent Gaussian noise on the right (eq. 8).
    Lie,
}

/// Largest graph the generator makes (10^8 poses take tens of GiB to solve).
pub const MAX_POSES: usize = 100_000_000;

/// Degrees of freedom of the Wishart distribution (Sec. VI-A).
pub const WISHART_DOF: usize = 10;

/// One draw of `Sigma_w = J_3 + diag(u)`, `u_k ~ U(0, 1]`.
pub fn sample_sigma_w(rng: &mut Rng) -> Matrix3<f64> {
    let mut m = Matrix3::from_element(1.0);
    for k in 0..3 {
        // U(0, 1]: 1 - U[0, 1).
        m[(k, k)] += 1.0 - rng.random::<f64>();
    }
    m
}

/// `W_3(scale, n)` by the Bartlett decomposition: `L A A^T L^T` with `L = chol(scale)`, `A` lower
/// triangular, `A_kk = sqrt(chi^2(n - k))` (k = 0, 1, 2), `A_kl ~ N(0, 1)` below the diagonal.
/// `None` if `scale` is not positive definite in floating point or `n < 3`.
pub fn sample_wishart(rng: &mut Rng, scale: &Matrix3<f64>, n: usize) -> Option<Matrix3<f64>> {
    let l = nalgebra::Cholesky::new(*scale)?.l();
    let mut a = Matrix3::zeros();
    for k in 0..3 {
        let chi = ChiSquared::new(n.checked_sub(k).filter(|&d| d > 0)? as f64).ok()?;
        a[(k, k)] = chi.sample(rng).sqrt();
        for c in 0..k {
            a[(k, c)] = StandardNormal.sample(rng);
        }
    }
    let la = l * a;
    Some(la * la.transpose())
}

/// One edge covariance (PUDQ tangent) for noise level `sigma_w`; `None` if it is not representable
/// (see [`SIGMA_W_RANGE`]).
pub fn sample_covariance(rng: &mut Rng, sigma_w: f64, scale: WishartScale) -> Option<Matrix3<f64>> {
    let sw = sample_sigma_w(rng);
    let w = sample_wishart(rng, &(sw * sigma_w), WISHART_DOF)?;
    Some(match scale {
        WishartScale::PerDof => w / WISHART_DOF as f64,
        WishartScale::Raw => w,
    })
}

/// A standard normal 3-vector mapped by `chol(cov)`; `None` if `cov` is not positive definite.
pub fn sample_gaussian(rng: &mut Rng, cov: &Matrix3<f64>) -> Option<Vector3<f64>> {
    let l = nalgebra::Cholesky::new(*cov)?.l();
    let z = Vector3::new(
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
    );
    Some(l * z)
}

/// The noise levels `sigma_w` the generator accepts. Covariances scale with `sigma_w` and
/// information with `1 / sigma_w`; far outside this range their products under- or overflow double
/// precision (the Wishart Cholesky fails below ~1e-160, the information overflows above ~1e150).
pub const SIGMA_W_RANGE: (f64, f64) = (1e-100, 1e100);

/// Noise options.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NoiseOptions {
    /// Variance tuning parameter `sigma_w`.
    pub sigma_w: f64,
    /// Wishart scale convention.
    pub scale: WishartScale,
    /// Perturbation model.
    pub model: NoiseModel,
}

/// A noisy trial of a ground-truth graph: perturbed measurements, their se(2) information, and the
/// odometry-composed vertex values. Edges keep the ground truth's order. An error (never a panic or a
/// non-finite number in the output) when a covariance or information of this `sigma_w` is not
/// representable, or the truth's poses are not finite.
pub fn noisy_trial(
    truth: &PoseGraph,
    opts: &NoiseOptions,
    rng: &mut Rng,
) -> Result<PoseGraph, GenError> {
    let b = b_matrix();
    let poses = truth.poses();
    let unrepresentable = |k: usize, what: &str| {
        GenError::Invalid(format!(
            "sigma_w = {:e}: edge {k}'s {what} is not representable in double precision (use \
             sigma_w in [{:e}, {:e}])",
            opts.sigma_w, SIGMA_W_RANGE.0, SIGMA_W_RANGE.1
        ))
    };
    let mut edges = Vec::with_capacity(truth.edges.len());
    for (k, e) in truth.edges.iter().enumerate() {
        let z_true = poses[e.i].between(&poses[e.j]);
        let sigma_p = sample_covariance(rng, opts.sigma_w, opts.scale)
            .ok_or_else(|| unrepresentable(k, "Wishart covariance"))?;
        let sigma_s = 4.0 * b.transpose() * sigma_p * b;
        let measurement = match opts.model {
            NoiseModel::Lie => {
                let eta = sample_gaussian(rng, &sigma_p)
                    .ok_or_else(|| unrepresentable(k, "covariance"))?;
                Pudq::from_pose(&z_true).compose(&Pudq::exp(&eta)).to_pose()
            }
            NoiseModel::Euclidean => {
                let v = sample_gaussian(rng, &sigma_s)
                    .ok_or_else(|| unrepresentable(k, "covariance"))?;
                z_true.compose(&Pose2::new(v[0], v[1], v[2]))
            }
        };
        let info = sigma_s
            .try_inverse()
            .map(|i| 0.5 * (i + i.transpose()))
            .filter(|i| {
                posegraph::io::check_information(i).is_ok() && i.iter().all(|x| x.is_finite())
            })
            .ok_or_else(|| unrepresentable(k, "information"))?;
        if !measurement.is_finite() {
            return Err(unrepresentable(k, "measurement"));
        }
        edges.push(Edge {
            i: e.i,
            j: e.j,
            measurement,
            information: info,
        });
    }
    let mut g = PoseGraph {
        vertices: truth.vertices.clone(),
        edges,
        fixed: truth.fixed.clone(),
        ..Default::default()
    };
    let odo = posegraph::odometry_initialization(&g);
    for (v, p) in g.vertices.iter_mut().zip(odo) {
        v.pose = p;
    }
    Ok(g)
}

/// Statistics used to compare generated and published trials.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrialStats {
    /// Mean over edges of the PUDQ-tangent covariance `1/4 B Sigma B^T`, `Sigma` = inverse information.
    pub mean_cov_p: Matrix3<f64>,
    /// Mean of `r^T Omega r`, `r` the Euclidean error vector `(t, theta)` of `z_true^-1 z`.
    pub chi2_euclidean: f64,
    /// Mean of `r^T Omega r`, `r` the se(2) logarithm of `z_true^-1 z`.
    pub chi2_lie: f64,
}

/// Computes [`TrialStats`] of a noisy graph against its ground truth (same edge order).
pub fn trial_stats(noisy: &PoseGraph, truth: &PoseGraph) -> TrialStats {
    let b = b_matrix();
    let tp = truth.poses();
    let m = noisy.edges.len().max(1) as f64;
    let (mut cov, mut ce, mut cl) = (Matrix3::zeros(), 0.0, 0.0);
    for e in &noisy.edges {
        let sigma = e.information.try_inverse().unwrap_or_else(Matrix3::zeros);
        cov += 0.25 * b * sigma * b.transpose();
        let err = tp[e.i].between(&tp[e.j]).inverse().compose(&e.measurement);
        let re = Vector3::new(err.x, err.y, err.theta);
        let rl = err.log();
        ce += (re.transpose() * e.information * re)[0];
        cl += (rl.transpose() * e.information * rl)[0];
    }
    TrialStats {
        mean_cov_p: cov / m,
        chi2_euclidean: ce / m,
        chi2_lie: cl / m,
    }
}

#[cfg(test)]
mod tests;

/// Where a ground truth comes from.
#[derive(Clone, Debug)]
pub enum GraphSource {
    /// A synthetic preset.
    Preset(truth::GridWorld),
    /// A g2o file whose vertices are the ground truth (its edges give the graph; their measurements
    /// are replaced by the exact relative poses).
    File(std::path::PathBuf),
}

/// What to generate.
#[derive(Clone, Debug)]
pub struct GenerateSpec {
    /// The ground truth.
    pub source: GraphSource,
    /// Dataset name used in file names (`<name>_ground_truth.g2o`, `<name>_<k>.g2o`).
    pub name: String,
    /// Noise levels; trials are numbered sigma-major from 1: trial `(level - 1) trials + replicate`.
    pub sigma_w: Vec<f64>,
    /// Trials per noise level.
    pub trials: usize,
    /// Write only this trial (and the ground truth): any single trial can be regenerated alone, its
    /// seed depending on (dataset, level, replicate) only ([`trial_seed`]). Default: all.
    pub only_trial: Option<usize>,
    /// Seed of everything.
    pub seed: u64,
    /// Wishart convention.
    pub scale: WishartScale,
    /// Noise model.
    pub model: NoiseModel,
    /// Output folder.
    pub out: std::path::PathBuf,
}

/// Errors of generation.
#[derive(Debug, thiserror::Error)]
pub enum GenError {
    /// Reading or writing a graph.
    #[error(transparent)]
    Graph(#[from] posegraph::GraphError),
    /// File system.
    #[error("{0}")]
    Io(String),
    /// Bad parameters.
    #[error("{0}")]
    Invalid(String),
}

/// The seed of trial `replicate` (1-based) of noise level `level` (1-based) of dataset `name`. The
/// first replicate of each level keeps the seed of generator version 1 (`seed * phi + level + 1`), so
/// one trial per level reproduces the earlier files byte for byte; later replicates mix the dataset
/// name, the level and the replicate (splitmix64), so a trial's noise does not depend on how many
/// trials per level a sweep asks for.
pub fn trial_seed(seed: u64, name: &str, level: usize, replicate: usize) -> u64 {
    let legacy = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(level as u64 + 1);
    if replicate <= 1 {
        return legacy;
    }
    let mix = |mut z: u64| {
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    // FNV-1a of the name: stable across platforms and releases.
    let h = name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01B3)
    });
    mix(mix(mix(legacy ^ h).wrapping_add(level as u64)).wrapping_add(replicate as u64))
}

/// Generates the ground truth and the noisy trials; merges their entries into `manifest.json`.
/// Returns the paths written.
pub fn generate(spec: &GenerateSpec) -> Result<Vec<std::path::PathBuf>, GenError> {
    let (lo, hi) = SIGMA_W_RANGE;
    if let Some(s) = spec.sigma_w.iter().find(|s| !(lo..=hi).contains(*s)) {
        return Err(GenError::Invalid(format!(
            "sigma_w = {s:e} is outside the supported range [{lo:e}, {hi:e}]"
        )));
    }
    if spec.sigma_w.is_empty() {
        return Err(GenError::Invalid("give at least one sigma_w".into()));
    }
    if spec.trials == 0 {
        return Err(GenError::Invalid("--trials must be at least 1".into()));
    }
    let total = spec.trials * spec.sigma_w.len();
    if let Some(t) = spec.only_trial.filter(|t| *t == 0 || *t > total) {
        return Err(GenError::Invalid(format!(
            "--only-trial {t}: the trials are numbered 1 to {total} ({} levels x {} per level)",
            spec.sigma_w.len(),
            spec.trials
        )));
    }
    std::fs::create_dir_all(&spec.out)
        .map_err(|e| GenError::Io(format!("{}: {e}", spec.out.display())))?;
    let truth = match &spec.source {
        GraphSource::Preset(p) => {
            if p.n < 2 || p.n > MAX_POSES {
                return Err(GenError::Invalid(format!(
                    "--n {}: a pose graph needs at least 2 poses, and the generator makes at most \
                     {MAX_POSES:e}",
                    p.n
                )));
            }
            p.generate(&mut rng(spec.seed))
        }
        GraphSource::File(path) => {
            let mut g = posegraph::read_g2o(path, &Default::default())?;
            let poses = g.declared_poses(&path.display().to_string())?;
            for e in g.edges.iter_mut() {
                e.measurement = poses[e.i].between(&poses[e.j]);
            }
            g
        }
    };
    let mut written = Vec::new();
    let gt_path = spec.out.join(format!("{}_ground_truth.g2o", spec.name));
    posegraph::write_g2o(&truth, &gt_path)?;
    written.push(gt_path);
    let manifest_path = spec.out.join("manifest.json");
    let mut manifest: serde_json::Value = std::fs::read_to_string(&manifest_path)
        .ok()
        .and_then(|s| serde_json::from_str(&s).ok())
        .unwrap_or_else(|| serde_json::json!({"generator_version": GENERATOR_VERSION, "datasets": {}, "trials": {}}));
    let mut k = 0;
    for (level, &sw) in spec.sigma_w.iter().enumerate() {
        for replicate in 1..=spec.trials {
            k += 1;
            if spec.only_trial.is_some_and(|t| t != k) {
                continue;
            }
            let seed = trial_seed(spec.seed, &spec.name, level + 1, replicate);
            let opts = NoiseOptions {
                sigma_w: sw,
                scale: spec.scale,
                model: spec.model,
            };
            let g = noisy_trial(&truth, &opts, &mut rng(seed))?;
            let path = spec.out.join(format!("{}_{k}.g2o", spec.name));
            posegraph::write_g2o(&g, &path)?;
            written.push(path);
            manifest["trials"][format!("{}_{k}", spec.name)] = serde_json::json!({
                "sigma_w": sw, "seed": seed, "level": level + 1, "replicate": replicate
            });
        }
    }
    let source = match &spec.source {
        GraphSource::Preset(p) => format!("{p:?}"),
        GraphSource::File(f) => f.display().to_string(),
    };
    manifest["generator_version"] = serde_json::json!(GENERATOR_VERSION);
    manifest["datasets"][&spec.name] = serde_json::json!({
        "source": source,
        "seed": spec.seed,
        "vertices": truth.num_vertices(),
        "edges": truth.num_edges(),
        "noise_model": format!("{:?}", spec.model),
        "wishart_scale": format!("{:?}", spec.scale),
        "sigma_w": spec.sigma_w,
        "trials_per_sigma": spec.trials,
    });
    let text = serde_json::to_string_pretty(&manifest).map_err(|e| GenError::Io(e.to_string()))?;
    let tmp = manifest_path.with_extension("json.tmp");
    std::fs::write(&tmp, text + "\n")
        .map_err(|e| GenError::Io(format!("{}: {e}", tmp.display())))?;
    std::fs::rename(&tmp, &manifest_path)
        .map_err(|e| GenError::Io(format!("{}: {e}", manifest_path.display())))?;
    written.push(manifest_path);
    Ok(written)
}
