use super::*;

fn published(name: &str) -> PoseGraph {
    let dir = posegraph::published_data_dir().expect("published datasets in ../shared");
    posegraph::read_g2o(dir.join(format!("{name}.g2o")), &Default::default()).unwrap()
}

#[test]
fn wishart_mean_and_whitened_noise_statistics() {
    let mut r = rng(7);
    let n = 20_000;
    let sigma_w = 3.2e-4;
    let mut mean = Matrix3::zeros();
    let (mut chi_lie, mut chi_euc) = (0.0, 0.0);
    for _ in 0..n {
        let c = sample_covariance(&mut r, sigma_w, WishartScale::PerDof).unwrap();
        mean += c;
        let eta = sample_gaussian(&mut r, &c).unwrap();
        chi_lie += (eta.transpose() * c.try_inverse().unwrap() * eta)[0];
        let b = b_matrix();
        let cs = 4.0 * b.transpose() * c * b;
        let v = sample_gaussian(&mut r, &cs).unwrap();
        chi_euc += (v.transpose() * cs.try_inverse().unwrap() * v)[0];
    }
    mean /= n as f64;
    // E[Sigma] = sigma_w E[Sigma_w] = sigma_w (J_3 + I/2) for the per-dof convention.
    let expected = (Matrix3::from_element(1.0) + Matrix3::identity() * 0.5) * sigma_w;
    for k in 0..9 {
        assert!(
            (mean[k] - expected[k]).abs() <= 0.03 * expected[k],
            "entry {k}: {} vs {}",
            mean[k],
            expected[k]
        );
    }
    assert!(
        (chi_lie / n as f64 - 3.0).abs() <= 0.03 * 3.0,
        "{}",
        chi_lie / n as f64
    );
    assert!(
        (chi_euc / n as f64 - 3.0).abs() <= 0.03 * 3.0,
        "{}",
        chi_euc / n as f64
    );
    // The raw convention is 10x larger.
    let mut raw = Matrix3::zeros();
    for _ in 0..n {
        raw += sample_covariance(&mut r, sigma_w, WishartScale::Raw).unwrap();
    }
    raw /= n as f64;
    assert!((raw[(0, 0)] / expected[(0, 0)] - 10.0).abs() < 0.3);
}

#[test]
fn generated_trials_match_published_statistics() {
    // M3500 and City10000: with 5598 and 20687 edges the chi-square means are resolved to 0.6% and 0.3%
    // (one standard deviation), so the 5% comparison is meaningful; Grid1000's 1250 edges give 1.4%.
    let sig = [1.0e-5, 5.6e-5, 3.2e-4, 1.8e-3, 1.0e-2];
    for d in ["M3500", "city10000"] {
        let truth = published(&format!("{d}_ground_truth"));
        for (k, &sw) in sig.iter().enumerate() {
            let pubg = published(&format!("{d}_{}", k + 1));
            let ps = trial_stats(&pubg, &truth);
            let opts = NoiseOptions {
                sigma_w: sw,
                scale: WishartScale::PerDof,
                model: NoiseModel::Euclidean,
            };
            let gen_g = noisy_trial(&truth, &opts, &mut rng(100 + k as u64)).unwrap();
            let gs = trial_stats(&gen_g, &truth);
            let rel = (gs.mean_cov_p - ps.mean_cov_p).norm() / ps.mean_cov_p.norm();
            println!(
                "{d}_{}: mean cov rel diff {rel:.3}; chi2 euclidean {:.3} vs {:.3}; lie {:.3} vs {:.3}",
                k + 1,
                gs.chi2_euclidean,
                ps.chi2_euclidean,
                gs.chi2_lie,
                ps.chi2_lie
            );
            assert!(
                rel <= 0.05,
                "{d}_{}: mean covariance differs by {rel:.3}",
                k + 1
            );
            assert!((gs.chi2_euclidean / ps.chi2_euclidean - 1.0).abs() <= 0.05);
            assert!((gs.chi2_lie / ps.chi2_lie - 1.0).abs() <= 0.05);
        }
    }
}

#[test]
fn presets_have_the_target_sizes_and_no_duplicate_edges() {
    for (gw, n, m) in [
        (truth::GridWorld::grid1000(), 1000, 1250),
        (truth::GridWorld::manhattan(3500), 3500, 5598),
        (truth::GridWorld::city(10000), 10000, 20687),
    ] {
        let g = gw.generate(&mut rng(1));
        assert_eq!(g.num_vertices(), n);
        let rel = (g.num_edges() as f64 - m as f64).abs() / m as f64;
        assert!(rel <= 0.05, "M = {} vs {m}", g.num_edges());
        assert_eq!(g.components().len(), 1);
        assert_eq!(g.num_parallel_edges(), 0);
        assert!(g.edges.iter().all(|e| e.i != e.j));
        // Measurements are exact relative poses.
        let p = g.poses();
        assert!(g.edges.iter().all(|e| {
            let z = p[e.i].between(&p[e.j]);
            (z.x - e.measurement.x).abs() < 1e-12 && (z.theta - e.measurement.theta).abs() < 1e-12
        }));
    }
}

#[test]
fn same_seed_same_bytes_different_seed_different_bytes() {
    let base = std::env::temp_dir().join(format!("datagen-test-{}", std::process::id()));
    let run = |dir: &str, seed: u64| {
        let out = base.join(dir);
        let _ = std::fs::remove_dir_all(&out);
        let spec = GenerateSpec {
            source: GraphSource::Preset(truth::GridWorld::grid1000()),
            name: "Grid1000".into(),
            sigma_w: vec![1e-5, 1e-2],
            trials: 1,
            only_trial: None,
            seed,
            scale: WishartScale::PerDof,
            model: NoiseModel::Euclidean,
            out: out.clone(),
        };
        generate(&spec).unwrap();
        [
            "Grid1000_ground_truth.g2o",
            "Grid1000_1.g2o",
            "Grid1000_2.g2o",
            "manifest.json",
        ]
        .map(|f| std::fs::read(out.join(f)).unwrap())
    };
    let (a, b, c) = (run("a", 5), run("b", 5), run("c", 6));
    assert_eq!(a, b);
    assert_ne!(a[1], c[1]);
    assert_ne!(a[0], c[0]);
    // The generated files read back as valid graphs with the right noise levels in the manifest.
    let m: serde_json::Value = serde_json::from_slice(&a[3]).unwrap();
    assert_eq!(m["trials"]["Grid1000_2"]["sigma_w"].as_f64(), Some(1e-2));
    let g = posegraph::parse_g2o(&a[1][..], "g", &Default::default()).unwrap();
    assert_eq!(g.num_vertices(), 1000);
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn the_lie_noise_model_does_not_reproduce_the_published_files_at_high_noise() {
    // Why Euclidean is the default: with eq. 8 literally, the Lie residual is exactly chi-square(3),
    // but the published sigma_w = 1e-2 trials show 3.4-3.6.
    let truth = published("M3500_ground_truth");
    let ps = trial_stats(&published("M3500_5"), &truth);
    let opts = NoiseOptions {
        sigma_w: 1e-2,
        scale: WishartScale::PerDof,
        model: NoiseModel::Lie,
    };
    let gs = trial_stats(&noisy_trial(&truth, &opts, &mut rng(3)).unwrap(), &truth);
    println!(
        "Lie model: chi2 lie {:.3} (published {:.3}), euclidean {:.3} (published {:.3})",
        gs.chi2_lie, ps.chi2_lie, gs.chi2_euclidean, ps.chi2_euclidean
    );
    assert!((gs.chi2_lie - 3.0).abs() < 0.15);
    assert!(ps.chi2_lie / gs.chi2_lie > 1.08);
}

/// Several trials per level: the first replicate of each level is the one-trial-per-level file, and
/// any trial regenerated alone (`only_trial`) is byte-identical to the full run's.
#[test]
fn replicates_are_seeded_by_level_and_replicate_and_regenerate_alone() {
    let base = std::env::temp_dir().join(format!("datagen-rep-{}", std::process::id()));
    let run = |dir: &str, trials: usize, only: Option<usize>| {
        let out = base.join(dir);
        let _ = std::fs::remove_dir_all(&out);
        let spec = GenerateSpec {
            source: GraphSource::Preset(truth::GridWorld::grid1000()),
            name: "Grid1000".into(),
            sigma_w: vec![1e-5, 1e-2],
            trials,
            only_trial: only,
            seed: 3,
            scale: WishartScale::PerDof,
            model: NoiseModel::Euclidean,
            out: out.clone(),
        };
        generate(&spec).unwrap();
        out
    };
    let read =
        |d: &std::path::Path, k: usize| std::fs::read(d.join(format!("Grid1000_{k}.g2o"))).unwrap();
    let one = run("one", 1, None);
    let three = run("three", 3, None);
    // Level 1 replicate 1 is trial 1 in both; level 2 replicate 1 is trial 2 of one, trial 4 of three.
    assert_eq!(read(&one, 1), read(&three, 1));
    assert_eq!(read(&one, 2), read(&three, 4));
    assert_ne!(read(&three, 1), read(&three, 2));
    let alone = run("alone", 3, Some(5));
    assert_eq!(read(&alone, 5), read(&three, 5));
    assert!(!alone.join("Grid1000_4.g2o").exists());
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(three.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["trials"]["Grid1000_5"]["level"].as_u64(), Some(2));
    assert_eq!(m["trials"]["Grid1000_5"]["replicate"].as_u64(), Some(2));
    assert_eq!(
        m["trials"]["Grid1000_5"]["seed"].as_u64(),
        Some(trial_seed(3, "Grid1000", 2, 2))
    );
    let _ = std::fs::remove_dir_all(&base);
}

/// Edges per pose and the mean length of the loop closures (`|i - j| > 1`) of a ground truth.
fn density(g: &PoseGraph) -> (f64, f64) {
    let loops: Vec<f64> = g
        .edges
        .iter()
        .filter(|e| e.i.abs_diff(e.j) > 1)
        .map(|e| {
            let (a, b) = (&g.vertices[e.i].pose, &g.vertices[e.j].pose);
            (a.x - b.x).hypot(a.y - b.y)
        })
        .collect();
    (
        g.num_edges() as f64 / g.num_vertices() as f64,
        loops.iter().sum::<f64>() / loops.len().max(1) as f64,
    )
}

#[test]
fn scaled_presets_keep_the_published_density() {
    type Preset = fn(usize) -> truth::GridWorld;
    let presets: [(Preset, usize, &str); 3] = [
        (truth::GridWorld::grid, 1000, "Grid1000_ground_truth"),
        (
            truth::GridWorld::manhattan_scaled,
            3500,
            "M3500_ground_truth",
        ),
        (
            truth::GridWorld::city_scaled,
            10_000,
            "city10000_ground_truth",
        ),
    ];
    for (preset, n_ref, file) in presets {
        let (published_density, _) = density(&published(file));
        let at_ref = preset(n_ref).generate(&mut rng(3));
        let (_, ref_length) = density(&at_ref);
        for n in [n_ref, 4 * n_ref] {
            let g = preset(n).generate(&mut rng(3));
            assert_eq!(g.num_vertices(), n);
            let (d, length) = density(&g);
            assert!(
                (d / published_density - 1.0).abs() <= 0.10,
                "{file} x{}: {d} edges per pose, published {published_density}",
                n / n_ref
            );
            assert!(
                (length / ref_length - 1.0).abs() <= 0.10,
                "{file} x{}: loop closures {length} m long, {ref_length} m at n_ref",
                n / n_ref
            );
        }
    }
    // At the reference size the scaled preset is the preset itself.
    assert_eq!(
        truth::GridWorld::city_scaled(10_000).generate(&mut rng(5)),
        truth::GridWorld::city(10_000).generate(&mut rng(5))
    );
}
