//! Times the phases of a PUDQ-RTR solve one at a time on one file, for profiling at sizes where a
//! criterion bench would take too long: read, chordal initialization, problem setup (pattern and
//! symbolic factorization, with the factor's entries and flops), first and repeated numeric
//! factorization, one triangular solve, one Hessian-vector product and one cost evaluation.
//!
//! `cargo run --release -p pgo-benches --example phases -- [NAME | FILE.g2o]` (default city10000_1).

use pgo_benches::load;
use pudq_pgo::{InformationModel, Preconditioner, PudqPgo};
use rtr::Problem;
use std::time::Instant;

/// Mean seconds of `runs` calls of `f`.
fn mean_s(runs: usize, mut f: impl FnMut()) -> f64 {
    let t = Instant::now();
    for _ in 0..runs {
        f();
    }
    t.elapsed().as_secs_f64() / runs as f64
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let name = std::env::args().nth(1).unwrap_or("city10000_1".into());
    let t = Instant::now();
    let g = if name.ends_with(".g2o") {
        posegraph::read_g2o(&name, &Default::default())?
    } else {
        load(&name)
    };
    println!("read {:.4} s", t.elapsed().as_secs_f64());
    let t = Instant::now();
    let init = posegraph::chordal_initialization(&g)?;
    println!("chordal initialization {:.4} s", t.elapsed().as_secs_f64());
    let x: Vec<pudq::Pudq> = init.iter().map(pudq::Pudq::from_pose).collect();
    let t = Instant::now();
    let mut p = PudqPgo::new(&g, InformationModel::Se2, Preconditioner::Cholesky)?;
    let (entries, flops) = p.factor_size().unwrap_or_default();
    println!(
        "setup (pattern, symbolic) {:.4} s; factor {entries} entries, {flops:.3e} flops",
        t.elapsed().as_secs_f64()
    );
    let mut grad = vec![0.0; p.tangent_len()];
    for which in ["first", "repeated"] {
        let t = Instant::now();
        p.linearize(&x, &mut grad);
        let lin = t.elapsed().as_secs_f64();
        p.prepare_model();
        let fact = t.elapsed().as_secs_f64() - lin;
        println!(
            "linearize {lin:.4} s; {which} factorization {fact:.4} s ({:.1} GFlop/s)",
            flops / fact / 1e9
        );
    }
    let mut z = vec![0.0; grad.len()];
    let solve = mean_s(5, || p.precondition(&grad, &mut z));
    let hv = mean_s(5, || p.hess_vec(&grad, &mut z));
    let cost = mean_s(5, || {
        p.cost(&x);
    });
    println!("triangular solve {solve:.5} s; hessian-vector {hv:.5} s; cost {cost:.5} s");
    Ok(())
}
