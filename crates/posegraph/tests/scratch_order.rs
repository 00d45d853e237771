use posegraph::sparse::{BlockPatternBuilder, Ordering};
#[test]
#[ignore]
fn fill() {
    let g = posegraph::read_g2o(std::env::var("G").unwrap(), &Default::default()).unwrap();
    for ord in [Ordering::NestedDissection, Ordering::Amd] {
        let t = std::time::Instant::now();
        let mut b = BlockPatternBuilder::<3>::new(g.num_vertices()).ordering(ord);
        for e in &g.edges {
            b.push_off_diagonal(e.i, e.j);
        }
        let p = b.build().unwrap();
        let t_sym = t.elapsed().as_secs_f64();
        let mut v = p.values();
        for e in &g.edges {
            let _ = e;
        }
        for k in 0..g.num_vertices() {
            v.add(k, &(nalgebra::Matrix3::identity() * 10.0));
        }
        let t = std::time::Instant::now();
        let mut f = p.factor(&v).unwrap();
        let first = t.elapsed().as_secs_f64();
        let t = std::time::Instant::now();
        for _ in 0..5 {
            p.refactor(&v, &mut f).unwrap();
        }
        let re = t.elapsed().as_secs_f64() / 5.0;
        let mut x = vec![1.0; p.dim()];
        let t = std::time::Instant::now();
        for _ in 0..5 {
            f.solve_in_place(&mut x);
        }
        println!(
            "{ord:?}: nnz(L) {} symbolic {t_sym:.3}s first numeric {first:.3}s refactor {re:.4}s solve {:.4}s",
            p.factor_nnz(),
            t.elapsed().as_secs_f64() / 5.0
        );
    }
}
