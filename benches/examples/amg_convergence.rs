//! How well the multigrid preconditions PUDQ-RTR's Gauss-Newton systems, as numbers that do not
//! depend on the machine's speed: conjugate gradients on `H s = g` at the given poses, each step
//! preconditioned by one V-cycle (as in tCG, without its truncation), with the relative residual
//! after 1, 2, 5, 10, 20 and 40 steps and the steps to 1e-8; also the times of the first build and
//! of one recomputation of the hierarchy, and of one CG step.
//!
//! `cargo run --release -p pgo-benches --example amg_convergence -- MAP.g2o [POSES.g2o]` (poses:
//! the VERTEX lines of POSES, e.g. a `pgo solve --output`, for the endgame's systems; default the
//! chordal initialization, the first system).

use pudq_pgo::{InformationModel, Preconditioner, PudqPgo};
use rtr::Problem;
use std::time::Instant;

/// Relative residuals reported at these steps.
const REPORT_AT: [usize; 6] = [1, 2, 5, 10, 20, 40];
/// The residual at which CG stops, and its step limit.
const TARGET: f64 = 1e-8;
const MAX_STEPS: usize = 500;

fn dot(x: &[f64], y: &[f64]) -> f64 {
    x.iter().zip(y).map(|(p, q)| p * q).sum()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(map) = args.first() else {
        return Err("usage: amg_convergence MAP.g2o [POSES.g2o]".into());
    };
    let g = posegraph::read_g2o(map, &Default::default())?;
    let poses = match args.get(1) {
        Some(f) => posegraph::read_g2o(f, &Default::default())?.declared_poses(f)?,
        None => posegraph::chordal_initialization(&g)?,
    };
    if poses.len() != g.num_vertices() {
        return Err(format!("{} poses for {} vertices", poses.len(), g.num_vertices()).into());
    }
    let x: Vec<pudq::Pudq> = poses.iter().map(pudq::Pudq::from_pose).collect();
    // In the renumbered order `pudq_pgo::solve` uses with the multigrid.
    let mut p = PudqPgo::new(&g, InformationModel::Se2, Preconditioner::Amg)?.in_bandwidth_order();
    let x = p.to_problem_order(&x);
    let mut g_vec = vec![0.0; p.tangent_len()];
    let mut timed = |p: &mut PudqPgo, x: &Vec<pudq::Pudq>| {
        p.linearize(x, &mut g_vec);
        let t = Instant::now();
        p.prepare_model();
        t.elapsed().as_secs_f64()
    };
    // The hierarchy is kept while no pose has rotated by `AMG_KEEP_MAX_ROTATION`, so a
    // recomputation is timed at `x` after one at the whole map turned by 1e-3 rad.
    let turn = pudq::Pudq::from_pose(&pudq::Pose2::new(0.0, 0.0, 1e-3));
    let turned: Vec<pudq::Pudq> = x.iter().map(|q| turn.compose(q)).collect();
    let build = timed(&mut p, &turned);
    timed(&mut p, &x);
    let rebuild = timed(&mut p, &turned);
    timed(&mut p, &x);
    let n = g_vec.len();
    let (mut r, mut z, mut hd) = (g_vec.clone(), vec![0.0; n], vec![0.0; n]);
    let r0 = dot(&r, &r).sqrt();
    let t = Instant::now();
    p.precondition(&r, &mut z);
    let mut d = z.clone();
    let mut rz = dot(&r, &z);
    let mut report = Vec::new();
    let mut steps = None;
    for k in 1..=MAX_STEPS {
        p.hess_vec(&d, &mut hd);
        let alpha = rz / dot(&d, &hd);
        r.iter_mut().zip(&hd).for_each(|(r, h)| *r -= alpha * h);
        let rel = dot(&r, &r).sqrt() / r0;
        if REPORT_AT.contains(&k) {
            report.push(format!("{k}: {rel:.2e}"));
        }
        if !rel.is_finite() || rel <= TARGET {
            steps = rel.is_finite().then_some(k);
            break;
        }
        p.precondition(&r, &mut z);
        let rz_next = dot(&r, &z);
        d.iter_mut()
            .zip(&z)
            .for_each(|(d, z)| *d = z + rz_next / rz * *d);
        rz = rz_next;
    }
    let per_step = t.elapsed().as_secs_f64() / steps.unwrap_or(MAX_STEPS) as f64;
    println!(
        "{map}: hierarchy built in {build:.3} s, recomputed in {rebuild:.3} s; CG step {per_step:.4} s"
    );
    println!("relative residual after {}", report.join(", "));
    match steps {
        Some(k) => println!("{k} steps to {TARGET:e}"),
        None => println!("not {TARGET:e} within {MAX_STEPS} steps"),
    }
    Ok(())
}
