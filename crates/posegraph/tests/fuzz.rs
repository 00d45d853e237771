//! Property test of the reader and the cheap graph operations on mutated real lines: never a panic,
//! and every accepted graph satisfies the reader's invariants (finite poses, edge indices in range,
//! symmetric positive definite information, an exact write/read round trip, finite initializations).
//!
//! The normal suite runs 10^5 inputs (a few seconds in release); the long run does 10^6 or more:
//! `PGO_FUZZ_CASES=2000000 cargo test --release -p posegraph --test fuzz -- --ignored`.

use posegraph::{ReadOptions, parse_g2o, write_g2o_to};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};

/// Lines taken from the published files' formats, plus edge-only, TORO and FIX lines.
const SEED_LINES: [&str; 14] = [
    "VERTEX_SE2 0 0 0 0",
    "VERTEX_SE2 1 1.0001 -0.0002 0.0003",
    "VERTEX_SE2 2 2.0 1.0 1.5707963",
    "VERTEX_SE2 3 1.0 1.0 3.14159",
    "EDGE_SE2 0 1 1.0001 -0.0002 0.0003 1000.5 -2.25 0.5 998.0 1.125 4000.0",
    "EDGE_SE2 1 2 1.0 1.0 1.57 500 0 0 500 0 2000",
    "EDGE_SE2 2 3 -1.0 0 1.57 100 1 2 100 3 400",
    "EDGE_SE2 3 0 -1 -1 -3.14 10 0 0 10 0 100",
    "EDGE_SE2 0 2 2 1 1.5 10 0 0 10 0 100",
    "VERTEX2 4 0.5 0.5 0",
    "EDGE2 3 4 0.1 0.2 0.3 10 1 20 30 2 3",
    "FIX 0",
    "# a comment",
    "",
];

const GARBAGE: [&str; 24] = [
    "nan",
    "-inf",
    "1e400",
    "1e308",
    "-1e308",
    "5e-324",
    "",
    "#",
    "VERTEX_SE2",
    "EDGE_SE2",
    "FIX",
    "EDGE2",
    "VERTEX2",
    "0x10",
    "9223372036854775807",
    "-9223372036854775808",
    "99999999999999999999",
    "-0",
    "1.5",
    "\u{feff}",
    "\r",
    "\t",
    "é",
    "0",
];

fn mutate(rng: &mut StdRng) -> Vec<u8> {
    // A valid graph (or its edge-only form), then up to four mutations, line reorderings included.
    let edge_only = rng.random_range(0..4) == 0;
    let mut lines: Vec<String> = SEED_LINES
        .iter()
        .filter(|l| !(edge_only && l.starts_with("VERTEX")))
        .map(|l| l.to_string())
        .collect();
    if rng.random_range(0..4) == 0 {
        let (a, b) = (
            rng.random_range(0..lines.len()),
            rng.random_range(0..lines.len()),
        );
        lines.swap(a, b);
    }
    for _ in 0..rng.random_range(0..5) {
        let k = rng.random_range(0..lines.len());
        let mut toks: Vec<String> = lines[k].split(' ').map(str::to_string).collect();
        let t = rng.random_range(0..toks.len());
        match rng.random_range(0..7) {
            0 => {
                toks.remove(t);
            }
            1 => toks[t] = GARBAGE[rng.random_range(0..GARBAGE.len())].to_string(),
            2 => toks.insert(t, GARBAGE[rng.random_range(0..GARBAGE.len())].to_string()),
            3 => toks[t] = rng.random_range(-3i64..8).to_string(),
            4 => toks[t] = format!("{:e}", rng.random_range(-1e3..1e3)),
            5 => toks[t] = format!("{:e}", 10f64.powi(rng.random_range(-320..310))),
            _ => toks.truncate(t),
        }
        lines[k] = toks.join(if rng.random_range(0..4) == 0 {
            "\t "
        } else {
            " "
        });
    }
    let sep = if rng.random_range(0..4) == 0 {
        "\r\n"
    } else {
        "\n"
    };
    let mut bytes = lines.join(sep).into_bytes();
    // Occasionally flip bytes (invalid UTF-8, control characters).
    if rng.random_range(0..8) == 0 {
        for _ in 0..rng.random_range(1..4) {
            let k = rng.random_range(0..bytes.len().max(1));
            if k < bytes.len() {
                bytes[k] = rng.random();
            }
        }
    }
    bytes
}

/// Runs `cases` mutated inputs; returns (accepted, rejected).
fn run(cases: usize, seed: u64) -> (usize, usize) {
    let mut rng = StdRng::seed_from_u64(seed);
    let (mut ok, mut err) = (0, 0);
    for case in 0..cases {
        let bytes = mutate(&mut rng);
        let connected = case % 2 == 0;
        let opts = ReadOptions {
            skip_unknown: case % 3 == 0,
            require_connected: connected,
        };
        let g = match parse_g2o(&bytes[..], "fuzz.g2o", &opts) {
            Ok(g) => g,
            Err(e) => {
                err += 1;
                let msg = e.to_string();
                assert!(msg.starts_with("fuzz.g2o"), "{msg}");
                continue;
            }
        };
        ok += 1;
        let n = g.num_vertices();
        assert!(g.vertices.windows(2).all(|w| w[0].id < w[1].id));
        assert!(g.vertices.iter().all(|v| v.pose.is_finite()));
        for e in &g.edges {
            assert!(e.i < n && e.j < n && e.i != e.j);
            assert!(e.measurement.is_finite());
            assert!(posegraph::io::check_information(&e.information).is_ok());
        }
        assert!(g.fixed.iter().all(|&f| f < n));
        // Cheap graph operations.
        let comps = g.components();
        assert_eq!(comps.iter().map(Vec::len).sum::<usize>(), n);
        assert!(g.num_loop_closures() <= g.num_edges());
        assert!(g.num_parallel_edges() <= g.num_edges());
        let _ = g.check_solvable("fuzz.g2o");
        let _ = g.restrict(|id| id % 2 == 0);
        // Exact round trip.
        let mut out = Vec::new();
        write_g2o_to(&g, &mut out).expect("writing to memory");
        let mut back = parse_g2o(&out[..], "back.g2o", &opts).expect("a written graph reads back");
        back.skipped_lines = g.skipped_lines.clone(); // skipped lines are not written
        assert_eq!(back, g);
        // Initializations of solvable graphs: finite poses or a clean error.
        if connected {
            for p in [
                posegraph::odometry_initialization(&g),
                posegraph::random_initialization(&g, case as u64),
            ] {
                assert_eq!(p.len(), n);
                assert!(p.iter().all(|p| p.is_finite()));
            }
            if let Ok(p) = posegraph::chordal_initialization(&g) {
                assert!(p.iter().all(|p| p.is_finite()));
            }
        }
    }
    (ok, err)
}

#[test]
fn hundred_thousand_mutated_inputs_never_panic() {
    let (ok, err) = run(100_000, 7);
    assert!(ok > 10_000 && err > 10_000, "ok {ok}, err {err}");
}

#[test]
#[ignore = "long run: PGO_FUZZ_CASES (default 10^6) inputs"]
fn long_fuzz_run() {
    let cases = std::env::var("PGO_FUZZ_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1_000_000);
    let (ok, err) = run(cases, 11);
    println!("{cases} inputs: {ok} accepted, {err} rejected");
}
