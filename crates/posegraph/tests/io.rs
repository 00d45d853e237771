mod common;
use common::*;
use posegraph::{GraphError, LineError, ReadOptions, parse_g2o, write_g2o_to};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};

fn parse(text: &str) -> Result<posegraph::PoseGraph, GraphError> {
    parse_g2o(text.as_bytes(), "test.g2o", &ReadOptions::default())
}

fn line_error(text: &str) -> (usize, LineError) {
    match parse(text) {
        Err(GraphError::Line { file, line, kind }) => {
            assert_eq!(file, "test.g2o");
            (line, kind)
        }
        other => panic!("expected a line error, got {other:?}"),
    }
}

const TRIANGLE: &str = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nVERTEX_SE2 2 1 1 1.5\n\
EDGE_SE2 0 1 1 0 0 10 0 0 10 0 100\nEDGE_SE2 1 2 0 1 1.5 10 0 0 10 0 100\n\
EDGE_SE2 2 0 -1 1 -1.5 10 1 2 10 3 100\n";

#[test]
fn published_files_round_trip_exactly_and_have_the_documented_sizes() {
    for name in all_files() {
        let g = load(&name);
        let expected = match &name[..name.find('_').unwrap()] {
            "Grid1000" => (1000, 1250),
            "M3500" => (3500, 5598),
            _ => (10000, 20687),
        };
        assert_eq!((g.num_vertices(), g.num_edges()), expected, "{name}");
        let mut out = Vec::new();
        write_g2o_to(&g, &mut out).unwrap();
        let back = parse_g2o(&out[..], &name, &ReadOptions::default()).unwrap();
        assert_eq!(back, g, "{name}: read -> write -> read changed the numbers");
    }
    // Parallel edges are legitimate and kept: 145 in M3500.
    assert_eq!(load("M3500_1").num_parallel_edges(), 145);
}

#[test]
fn comments_blank_lines_and_unsorted_noncontiguous_ids() {
    let text = "# header\n\nVERTEX_SE2 30 1 2 0.5 # trailing comment\nVERTEX_SE2 -4 0 0 0\n\
                VERTEX_SE2 7 3 3 3\nEDGE_SE2 30 -4 1 0 0 1 0 0 1 0 1\n   \n\
                EDGE_SE2 -4 7 1 0 0 1 0 0 1 0 1\nFIX 7\n";
    let g = parse(text).unwrap();
    let ids: Vec<i64> = g.vertices.iter().map(|v| v.id).collect();
    assert_eq!(ids, vec![-4, 7, 30]);
    assert_eq!((g.edges[0].i, g.edges[0].j), (2, 0));
    assert_eq!(g.fixed, vec![1]);
    assert_eq!(g.anchor(), 1);
    let mut out = Vec::new();
    write_g2o_to(&g, &mut out).unwrap();
    let s = String::from_utf8(out).unwrap();
    assert!(s.contains("VERTEX_SE2 30 1 2 0.5"));
    assert!(s.contains("EDGE_SE2 30 -4 "));
    assert!(s.contains("FIX 7"));
    assert_eq!(parse(&s).unwrap(), g);
}

#[test]
fn a_fix_line_takes_any_number_of_ids() {
    let mut text: String = (0..20)
        .map(|k| format!("VERTEX_SE2 {k} {k} 0 0\n"))
        .collect();
    text += &(0..19)
        .map(|k| format!("EDGE_SE2 {k} {} 1 0 0 1 0 0 1 0 1\n", k + 1))
        .collect::<String>();
    let ids: Vec<String> = (3..17).rev().map(|k| k.to_string()).collect();
    text += &format!("FIX {}\n", ids.join(" "));
    let g = parse(&text).unwrap();
    assert_eq!(g.fixed.len(), 14);
    assert_eq!(g.anchor(), 16);
    assert_eq!((g.edges[18].i, g.edges[18].j), (18, 19));
}

#[test]
fn toro_lines_use_their_own_information_order() {
    // TORO EDGE2: xx xy yy tt xt yt.
    let text = "VERTEX2 0 0 0 0\nVERTEX2 1 1 0 0\nEDGE2 0 1 1 0 0 10 1 20 30 2 3\n";
    let g = parse(text).unwrap();
    let m = g.edges[0].information;
    assert_eq!(
        [
            m[(0, 0)],
            m[(0, 1)],
            m[(1, 1)],
            m[(2, 2)],
            m[(0, 2)],
            m[(1, 2)]
        ],
        [10.0, 1.0, 20.0, 30.0, 2.0, 3.0]
    );
    assert_eq!(m, m.transpose());
    // Same graph in g2o order gives the same matrix.
    let g2 = parse("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 10 1 2 20 3 30\n")
        .unwrap();
    assert_eq!(g2.edges[0].information, m);
}

#[test]
fn malformed_lines_are_reported_with_line_and_reason() {
    let base = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\n";
    type Case = (String, usize, fn(&LineError) -> bool);
    let cases: Vec<Case> = vec![
        (format!("{base}EDGE_SE2 0 1 1 0 0 1 0 0 1 0\n"), 3, |k| {
            matches!(
                k,
                LineError::FieldCount {
                    expected: 11,
                    found: 10,
                    ..
                }
            )
        }),
        (
            format!("{base}EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1 5\n"),
            3,
            |k| matches!(k, LineError::FieldCount { found: 12, .. }),
        ),
        ("VERTEX_SE2 0 0 0\n".to_string(), 1, |k| {
            matches!(k, LineError::FieldCount { .. })
        }),
        (
            format!("{base}EDGE_SE2 0 1 1 zero 0 1 0 0 1 0 1\n"),
            3,
            |k| matches!(k, LineError::BadNumber { field: 4, .. }),
        ),
        (
            format!("{base}EDGE_SE2 0 1 1 nan 0 1 0 0 1 0 1\n"),
            3,
            |k| matches!(k, LineError::NonFinite { field: 4, .. }),
        ),
        ("VERTEX_SE2 0 inf 0 0\n".to_string(), 1, |k| {
            matches!(k, LineError::NonFinite { .. })
        }),
        ("VERTEX_SE2 0.5 0 0 0\n".to_string(), 1, |k| {
            matches!(k, LineError::BadId { .. })
        }),
        (
            format!("{base}VERTEX_SE3:QUAT 2 0 0 0 0 0 0 1\n"),
            3,
            |k| matches!(k, LineError::UnknownTag(t) if t == "VERTEX_SE3:QUAT"),
        ),
        (format!("{base}VERTEX_SE2 0 5 5 5\n"), 3, |k| {
            matches!(
                k,
                LineError::DuplicateVertex {
                    id: 0,
                    first_line: 1
                }
            )
        }),
        (format!("{base}EDGE_SE2 0 9 1 0 0 1 0 0 1 0 1\n"), 3, |k| {
            matches!(k, LineError::MissingVertex(9))
        }),
        (format!("{base}EDGE_SE2 1 1 1 0 0 1 0 0 1 0 1\n"), 3, |k| {
            matches!(k, LineError::SelfLoop(1))
        }),
        (format!("{base}EDGE_SE2 0 1 1 0 0 1 0 0 1 0 0\n"), 3, |k| {
            matches!(k, LineError::NotPositiveDefinite(_))
        }),
        (format!("{base}EDGE_SE2 0 1 1 0 0 1 2 0 1 0 1\n"), 3, |k| {
            matches!(k, LineError::NotPositiveDefinite(_))
        }),
        (format!("{base}EDGE_SE2 0 1 1 0 0 -1 0 0 1 0 1\n"), 3, |k| {
            matches!(k, LineError::NotPositiveDefinite(_))
        }),
        (
            format!("{base}FIX 4\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n"),
            3,
            |k| matches!(k, LineError::MissingVertex(4)),
        ),
        (format!("{base}FIX\n"), 3, |k| {
            matches!(k, LineError::FieldCount { .. })
        }),
        // Longer than any tag's line: the true count.
        (
            format!("{base}EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1 5 6 7 8 9 10 11 12 13\n"),
            3,
            |k| matches!(k, LineError::FieldCount { found: 20, .. }),
        ),
        // Ids 0..=1 without gaps are found by subtraction: below and above the range.
        (format!("{base}EDGE_SE2 -1 1 1 0 0 1 0 0 1 0 1\n"), 3, |k| {
            matches!(k, LineError::MissingVertex(-1))
        }),
        (format!("{base}EDGE_SE2 0 2 1 0 0 1 0 0 1 0 1\n"), 3, |k| {
            matches!(k, LineError::MissingVertex(2))
        }),
        (
            format!("{base}EDGE_SE2 0 {} 1 0 0 1 0 0 1 0 1\n", i64::MIN),
            3,
            |k| matches!(k, LineError::MissingVertex(i64::MIN)),
        ),
    ];
    for (text, line, check) in cases {
        let (l, kind) = line_error(&text);
        assert_eq!(l, line, "{text:?}: {kind}");
        assert!(check(&kind), "{text:?}: unexpected {kind:?}");
        // The message names the file and the line.
        let msg = parse(&text).unwrap_err().to_string();
        assert!(msg.starts_with(&format!("test.g2o:{line}: ")), "{msg}");
    }
}

#[test]
fn binary_garbage_names_the_line() {
    let bytes = b"VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 \xff\xfe 0\n".to_vec();
    match parse_g2o(&bytes[..], "bin.g2o", &ReadOptions::default()) {
        Err(GraphError::Line {
            line: 2,
            kind: LineError::NotUtf8,
            ..
        }) => {}
        other => panic!("{other:?}"),
    }
}

#[test]
fn unknown_tags_can_be_skipped_explicitly() {
    let text = format!("{TRIANGLE}VERTEX_XY 9 1 1\nEDGE_SE2_XY 0 9 1 1 1 0 1\nVERTEX_XY 10 1 1\n");
    assert!(parse(&text).is_err());
    let g = parse_g2o(
        text.as_bytes(),
        "t",
        &ReadOptions {
            skip_unknown: true,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(g.num_vertices(), 3);
    assert_eq!(g.skipped_lines.get("VERTEX_XY"), Some(&2));
    assert_eq!(g.skipped_lines.get("EDGE_SE2_XY"), Some(&1));
}

#[test]
fn empty_and_disconnected_graphs_are_errors() {
    assert!(matches!(
        parse(""),
        Err(GraphError::Empty {
            vertices: 0,
            edges: 0,
            ..
        })
    ));
    assert!(matches!(
        parse("# nothing\n\n"),
        Err(GraphError::Empty { .. })
    ));
    assert!(matches!(
        parse("VERTEX_SE2 0 0 0 0\n"),
        Err(GraphError::Empty {
            vertices: 1,
            edges: 0,
            ..
        })
    ));
    let text = format!(
        "{TRIANGLE}VERTEX_SE2 5 0 0 0\nVERTEX_SE2 6 0 0 0\nVERTEX_SE2 8 0 0 0\nEDGE_SE2 5 6 1 0 0 1 0 0 1 0 1\n"
    );
    match parse(&text) {
        Err(GraphError::Disconnected { sizes, summary, .. }) => {
            assert_eq!(sizes, vec![3, 2, 1]);
            assert!(summary.contains("id 8"), "{summary}");
        }
        other => panic!("{other:?}"),
    }
    // Without the connectivity requirement the components are reported by the graph.
    let g = parse_g2o(
        text.as_bytes(),
        "t",
        &ReadOptions {
            require_connected: false,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(g.components().len(), 3);
}

#[test]
fn missing_file_names_the_path() {
    let err = posegraph::read_g2o("/nonexistent/dir/x.g2o", &ReadOptions::default()).unwrap_err();
    assert!(err.to_string().contains("/nonexistent/dir/x.g2o"), "{err}");
}

/// Random mutations of a real file: the reader returns Ok or a clean error, never panics.
#[test]
fn mutated_real_file_never_panics() {
    let text = std::fs::read_to_string(data_dir().join("Grid1000_1.g2o")).unwrap();
    // An induced subgraph (vertices 0..100 and the edges among them) keeps each parse cheap.
    let lines: Vec<&str> = text
        .lines()
        .filter(|l| {
            let t: Vec<&str> = l.split(' ').collect();
            let small = |s: &str| s.parse::<i64>().map(|v| v < 100).unwrap_or(false);
            match t[0] {
                "VERTEX_SE2" => small(t[1]),
                _ => small(t[1]) && small(t[2]),
            }
        })
        .collect();
    let garbage = [
        "nan",
        "-inf",
        "1e400",
        "",
        "#",
        "VERTEX_SE2",
        "EDGE_SE2",
        "FIX",
        "0x10",
        "999999999999999999999",
        "-0",
        "1.5",
        "\u{feff}",
        "é",
        "\t",
        "EDGE2",
        "VERTEX2",
    ];
    let mut rng = StdRng::seed_from_u64(42);
    let (mut ok, mut err) = (0, 0);
    for _ in 0..3000 {
        let mut ls: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
        for _ in 0..rng.random_range(1..6) {
            let k = rng.random_range(0..ls.len());
            let mut toks: Vec<String> = ls[k].split(' ').map(str::to_string).collect();
            match rng.random_range(0..8) {
                0 => {
                    let t = rng.random_range(0..toks.len());
                    toks.remove(t);
                }
                1 => {
                    let t = rng.random_range(0..toks.len());
                    toks[t] = garbage[rng.random_range(0..garbage.len())].to_string();
                }
                2 => {
                    toks.push(garbage[rng.random_range(0..garbage.len())].to_string());
                }
                3 => {
                    let cut = rng.random_range(0..ls[k].len().max(1));
                    let s: String = ls[k].chars().take(cut).collect();
                    toks = vec![s];
                }
                4 => {
                    let j = rng.random_range(0..ls.len());
                    let dup = ls[j].clone();
                    ls.insert(k, dup);
                }
                5 => {
                    ls.remove(k);
                    if ls.is_empty() {
                        ls.push(String::new());
                    }
                }
                6 => {
                    let t = rng.random_range(0..toks.len());
                    toks[t] = format!("{}", rng.random_range(-5i64..2000));
                }
                _ => {
                    let t = rng.random_range(0..toks.len());
                    toks[t] = format!("{:e}", rng.random_range(-1e3..1e3));
                }
            }
            if k < ls.len() {
                ls[k] = toks.join(" ");
            }
        }
        let mutated = ls.join("\n");
        match parse_g2o(mutated.as_bytes(), "m", &ReadOptions::default()) {
            Ok(g) => {
                ok += 1;
                assert!(g.vertices.iter().all(|v| v.pose.is_finite()));
            }
            Err(e) => {
                err += 1;
                assert!(!e.to_string().is_empty());
            }
        }
        // Arbitrary bytes too.
        let bytes: Vec<u8> = mutated
            .bytes()
            .map(|b| {
                if rng.random_range(0..200) == 0 {
                    rng.random()
                } else {
                    b
                }
            })
            .collect();
        let _ = parse_g2o(&bytes[..], "b", &ReadOptions::default());
    }
    assert!(
        ok > 0 && err > 0,
        "mutations should produce both outcomes: ok {ok}, err {err}"
    );
}

#[test]
fn restrict_keeps_the_chosen_vertices_and_the_edges_among_them() {
    let g = parse(
        "VERTEX_SE2 3 0 0 0\nVERTEX_SE2 7 1 0 0\nVERTEX_SE2 9 2 0 0\nVERTEX_SE2 12 3 0 0\n\
         EDGE_SE2 3 7 1 0 0 1 0 0 1 0 1\nEDGE_SE2 7 9 1 0 0 1 0 0 1 0 1\n\
         EDGE_SE2 9 12 1 0 0 1 0 0 1 0 1\nEDGE_SE2 12 7 2 0 0 1 0 0 1 0 1\nFIX 7\n",
    )
    .unwrap();
    let r = g.restrict(|id| id != 9);
    let ids: Vec<i64> = r.vertices.iter().map(|v| v.id).collect();
    assert_eq!(ids, vec![3, 7, 12]);
    // Edges 3-7 and 12-7 survive, re-indexed; the two through vertex 9 are dropped.
    let pairs: Vec<(usize, usize)> = r.edges.iter().map(|e| (e.i, e.j)).collect();
    assert_eq!(pairs, vec![(0, 1), (2, 1)]);
    assert_eq!(r.edges[1].measurement.x, 2.0);
    assert_eq!(r.fixed, vec![1]);
    assert_eq!(g.restrict(|_| true), g);
}

/// Edge-only files (SE-Sync's CSAIL, manhattan, KITTI): vertices implied by the edges with the ids the
/// edges use; blank lines, tabs, repeated spaces and CRLF on the way.
#[test]
fn edge_only_files_imply_their_vertices() {
    let text = "\u{feff}EDGE_SE2 0 1 1 0 0 10 0 0 10 0 100\r\n\r\n\
                EDGE_SE2\t1  2\t0 1 1.5   10 0 0 10 0 100\r\n   \t\r\n\
                EDGE_SE2 2 0 -1 1 -1.5 10 1 2 10 3 100\r\nEDGE_SE2 2 7 1 0 0 1 0 0 1 0 1\r\nFIX 7\r\n";
    let g = parse(text).unwrap();
    let ids: Vec<i64> = g.vertices.iter().map(|v| v.id).collect();
    assert_eq!(ids, vec![0, 1, 2, 7]);
    assert_eq!(g.num_implied(), 4);
    assert_eq!(g.num_edges(), 4);
    assert_eq!(g.fixed, vec![3]);
    assert_eq!(g.edges[1].measurement.theta, 1.5);
    // No poses: --init file is an error that says why; the other initializations work.
    let err = posegraph::initialize(&g, posegraph::InitMethod::File, 0).unwrap_err();
    assert!(err.to_string().contains("no VERTEX line"), "{err}");
    for m in [
        posegraph::InitMethod::Chordal,
        posegraph::InitMethod::Odometry,
    ] {
        let p = posegraph::initialize(&g, m, 0).unwrap();
        assert!(p.iter().all(|p| p.is_finite()));
        // The anchor (FIX 7) is at its placeholder pose, the identity.
        assert_eq!(p[3], pudq::Pose2::identity());
    }
    // Written back edge-only, and read back to the same graph.
    let mut out = Vec::new();
    write_g2o_to(&g, &mut out).unwrap();
    let s = String::from_utf8(out).unwrap();
    assert!(!s.contains("VERTEX"), "{s}");
    assert_eq!(parse(&s).unwrap(), g);
    // With poses (an estimate), every vertex is declared; written without the copy, the file is
    // the copy's byte for byte.
    let poses = posegraph::odometry_initialization(&g);
    let est = g.with_poses(&poses);
    assert_eq!(est.num_implied(), 0);
    let dir = std::env::temp_dir().join(format!("pgo-io-poses-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (copied, direct) = (dir.join("copied.g2o"), dir.join("direct.g2o"));
    posegraph::write_g2o(&est, &copied).unwrap();
    posegraph::write_g2o_with_poses(&g, &poses, &direct).unwrap();
    let written = std::fs::read(&direct).unwrap();
    assert_eq!(written, std::fs::read(&copied).unwrap());
    assert!(
        String::from_utf8(written)
            .unwrap()
            .contains("VERTEX_SE2 7 0 0 0")
    );
    let err = posegraph::write_g2o_with_poses(&g, &poses[1..], &direct).unwrap_err();
    assert!(err.to_string().contains("3 poses for 4 vertices"), "{err}");
    let mut bad = poses.clone();
    bad[1].x = f64::NAN;
    let err = posegraph::write_g2o_with_poses(&g, &bad, &direct).unwrap_err();
    assert!(err.to_string().contains("non-finite"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
    // TORO too.
    let toro = parse("EDGE2 4 5 1 0 0 10 1 20 30 2 3\n").unwrap();
    assert_eq!(toro.num_vertices(), 2);
    assert_eq!(toro.num_implied(), 2);
    // A file that has VERTEX lines must still declare every vertex its edges use.
    let (line, kind) = line_error("VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n");
    assert_eq!((line, kind), (2, LineError::MissingVertex(1)));
}

#[test]
fn a_byte_order_mark_is_accepted_only_at_the_start() {
    let g = parse(&format!("\u{feff}{TRIANGLE}")).unwrap();
    assert_eq!(g, parse(TRIANGLE).unwrap());
    let (line, kind) = line_error(&format!("{TRIANGLE}\u{feff}VERTEX_SE2 9 0 0 0\n"));
    assert_eq!(line, 7);
    assert!(matches!(kind, LineError::UnknownTag(_)));
}

#[test]
fn extreme_ids_do_not_overflow() {
    let g = parse(&format!(
        "VERTEX_SE2 {min} 0 0 0\nVERTEX_SE2 {max} 1 0 0\nVERTEX_SE2 {m1} 1 0 0\n\
         EDGE_SE2 {min} {max} 1 0 0 1 0 0 1 0 1\nEDGE_SE2 {m1} {max} 1 0 0 1 0 0 1 0 1\n",
        min = i64::MIN,
        max = i64::MAX,
        m1 = i64::MAX - 1
    ))
    .unwrap();
    // i64::MIN -> i64::MAX is a loop closure; MAX - 1 -> MAX is odometry.
    assert!(g.is_loop_closure(&g.edges[0]));
    assert!(!g.is_loop_closure(&g.edges[1]));
    assert_eq!(g.num_loop_closures(), 1);
}

#[test]
fn writing_leaves_no_temporary_file_behind() {
    let dir = std::env::temp_dir().join(format!("pgo-io-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("t.g2o");
    posegraph::write_g2o(&parse(TRIANGLE).unwrap(), &path).unwrap();
    let names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, vec!["t.g2o".to_string()]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_3d_tag_says_the_reader_is_planar() {
    let (_, kind) = line_error("VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\n");
    assert!(kind.to_string().contains("3D tag"), "{kind}");
    let (_, kind) = line_error("VERTEX_XY 0 0 0\n");
    assert!(!kind.to_string().contains("3D"), "{kind}");
}

#[test]
fn written_numbers_parse_back_to_the_same_bits() {
    let values = [
        0.0,
        -0.0,
        1.0,
        -2.5,
        0.1 + 0.2,
        1e-5,
        1e-300,
        5e-324,
        123456789.12345679,
        1e15,
        1e16,
        -1.7976931348623157e308,
    ];
    let mut text = String::new();
    for (k, pair) in values.chunks(2).enumerate() {
        text += &format!("VERTEX_SE2 {k} {:e} {:e} 0.25\n", pair[0], pair[1]);
        if k > 0 {
            text += &format!("EDGE_SE2 {} {k} 1 0 0 1 0 0 1 0 1\n", k - 1);
        }
    }
    let g = parse(&text).unwrap();
    let mut out = Vec::new();
    write_g2o_to(&g, &mut out).unwrap();
    let back = parse(std::str::from_utf8(&out).unwrap()).unwrap();
    let bits = |g: &posegraph::PoseGraph| -> Vec<u64> {
        g.vertices
            .iter()
            .flat_map(|v| [v.pose.x.to_bits(), v.pose.y.to_bits()])
            .collect()
    };
    assert_eq!(bits(&back), bits(&g));
    assert_eq!(bits(&g), values.map(f64::to_bits).to_vec());
    let s = String::from_utf8(out).unwrap();
    assert!(s.starts_with("VERTEX_SE2 0 0 -0 0.25\n"), "{s}");
}
