//! The `pgo` binary end to end: one-line JSON summaries, files written, errors on stderr.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn data(name: &str) -> String {
    let dir = posegraph::published_data_dir().expect("published datasets in ../shared");
    dir.join(format!("{name}.g2o")).display().to_string()
}

fn pgo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pgo"))
        .args(args)
        .output()
        .unwrap()
}

fn summary(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout.clone()).unwrap();
    let last = stdout.lines().last().expect("some output");
    serde_json::from_str(last).unwrap_or_else(|e| panic!("last line is not JSON ({e}): {last}"))
}

/// A path in this test process's scratch folder, under cargo's `target/tmp` (not the system's
/// temporary folder, which would collect one folder per run); the folders of earlier runs whose
/// process is gone are removed on first use.
fn tmp(name: &str) -> PathBuf {
    static DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    let d = DIR.get_or_init(|| {
        let root = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
        if let Ok(entries) = std::fs::read_dir(&root) {
            for e in entries.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                let pid = name
                    .strip_prefix("pgo-cli-test-")
                    .and_then(|p| p.parse::<u32>().ok());
                if pid.is_some_and(|p| !Path::new(&format!("/proc/{p}")).exists()) {
                    let _ = std::fs::remove_dir_all(e.path());
                }
            }
        }
        let d = root.join(format!("pgo-cli-test-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    });
    d.join(name)
}

#[test]
fn info_reports_sizes_and_components() {
    let j = summary(&pgo(&["info", &data("M3500_1")]));
    assert_eq!(j["vertices"], 3500);
    assert_eq!(j["edges"], 5598);
    assert_eq!(j["components"], 1);
    assert_eq!(j["parallel_edges"], 145);
    assert!(j["loop_closures"].as_u64().unwrap() > 2000);
}

#[test]
fn eval_of_ground_truth_against_itself_is_zero() {
    let gt = data("Grid1000_ground_truth");
    let out = pgo(&["eval", "--estimate", &gt, "--truth", &gt]);
    let line = String::from_utf8(out.stdout.clone()).unwrap();
    assert!(
        line.lines().last().unwrap().contains("\"rpe_l\":0"),
        "{line}"
    );
    let j = summary(&out);
    assert_eq!(j["rpe_l"].as_f64(), Some(0.0));
    assert_eq!(j["rpe_e"].as_f64(), Some(0.0));
    assert_eq!(j["ate"].as_f64(), Some(0.0));
}

#[test]
fn init_writes_a_readable_estimate() {
    let out_file = tmp("init.g2o");
    let o = out_file.display().to_string();
    let j = summary(&pgo(&[
        "init",
        "--method",
        "chordal",
        "--input",
        &data("Grid1000_3"),
        "--output",
        &o,
    ]));
    assert!(j["time_s"].as_f64().unwrap() >= 0.0);
    let e = summary(&pgo(&[
        "eval",
        "--estimate",
        &o,
        "--truth",
        &data("Grid1000_ground_truth"),
    ]));
    assert!(e["rpe_l"].as_f64().unwrap() < 0.05);
}

#[test]
fn solve_prints_the_documented_summary_and_writes_g2o() {
    let out_file = tmp("solve.g2o");
    let o = out_file.display().to_string();
    let trace = tmp("trace.csv").display().to_string();
    let j = summary(&pgo(&[
        "solve",
        "--solver",
        "pudq-rtr",
        "--input",
        &data("Grid1000_1"),
        "--output",
        &o,
        "--truth",
        &data("Grid1000_ground_truth"),
        "--trace",
        &trace,
        "--verbose",
    ]));
    for key in [
        "solver",
        "iterations",
        "inner_iterations",
        "cost",
        "grad_norm",
        "time_s",
        "stop",
    ] {
        assert!(j.get(key).is_some(), "missing {key}: {j}");
    }
    assert_eq!(j["solver"], "pudq-rtr");
    assert_eq!(j["stop"], "grad_tol");
    assert!(j["grad_norm"].as_f64().unwrap() <= 1e-2);
    let e = summary(&pgo(&[
        "eval",
        "--estimate",
        &o,
        "--truth",
        &data("Grid1000_ground_truth"),
    ]));
    assert!((e["rpe_l"].as_f64().unwrap() - j["rpe_l"].as_f64().unwrap()).abs() < 1e-9);
    let csv = std::fs::read_to_string(&trace).unwrap();
    assert!(csv.starts_with("k,time_s,cost,grad_norm"));
    assert_eq!(
        csv.lines().count(),
        j["iterations"].as_u64().unwrap() as usize + 2
    );
}

#[test]
fn bad_input_fails_with_file_and_line_on_stderr() {
    let bad = tmp("bad.g2o");
    std::fs::write(
        &bad,
        "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0\n",
    )
    .unwrap();
    let b = bad.display().to_string();
    let out = pgo(&["solve", "--input", &b]);
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains(&format!("{b}:3:")) && err.contains("EDGE_SE2 needs 11 fields"),
        "{err}"
    );
    let out = pgo(&[
        "solve",
        "--input",
        &data("Grid1000_1"),
        "--preconditioner",
        "magic",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8(out.stderr).unwrap().contains("magic"));
    let out = pgo(&["info", "/nonexistent.g2o"]);
    assert!(!out.status.success());
}

fn data_dir() -> String {
    posegraph::published_data_dir()
        .unwrap()
        .display()
        .to_string()
}

/// A CSV file read whole: its header and rows.
struct Table {
    header: csv::StringRecord,
    rows: Vec<csv::StringRecord>,
}

impl Table {
    fn read(path: &std::path::Path) -> Table {
        let mut rdr =
            csv::Reader::from_path(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let header = rdr.headers().unwrap().clone();
        let rows = rdr.records().map(|r| r.unwrap()).collect();
        Table { header, rows }
    }

    /// The index of the column named `name`.
    fn col(&self, name: &str) -> usize {
        self.header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name}"))
    }
}

fn csv_rows(path: &std::path::Path) -> Vec<csv::StringRecord> {
    Table::read(path).rows
}

#[test]
fn table1_quick_writes_csv_markdown_and_figures() {
    let out = tmp("t1quick");
    let _ = std::fs::remove_dir_all(&out);
    let o = out.display().to_string();
    let j = summary(&pgo(&[
        "table1",
        "--quick",
        "--data-dir",
        &data_dir(),
        "--out",
        &o,
        "--solvers",
        "pudq-rtr,sesync",
    ]));
    assert_eq!(j["rows_run"], 10);
    assert_eq!(j["failures"], 0);
    let rows = csv_rows(&out.join("table1.csv"));
    assert_eq!(rows.len(), 10);
    let md = std::fs::read_to_string(out.join("table1.md")).unwrap();
    assert!(
        md.contains("| Grid1000 | 1.0e-5 |") && md.contains("Against the paper"),
        "{md}"
    );
    for f in ["fig4_rpe_reduction", "fig3_trajectory", "convergence"] {
        let png = std::fs::read(out.join(format!("{f}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{f}.png");
        let svg = std::fs::read_to_string(out.join(format!("{f}.svg"))).unwrap();
        assert!(svg.contains("<svg"), "{f}.svg");
    }
    // A second run skips everything.
    let j = summary(&pgo(&[
        "table1",
        "--quick",
        "--data-dir",
        &data_dir(),
        "--out",
        &o,
        "--solvers",
        "pudq-rtr,sesync",
    ]));
    assert_eq!(
        (j["rows_run"].as_u64(), j["rows_skipped"].as_u64()),
        (Some(0), Some(10))
    );
}

#[test]
fn killed_sweep_resumes_without_losing_or_duplicating_rows() {
    let out = tmp("t1kill");
    let _ = std::fs::remove_dir_all(&out);
    let o = out.display().to_string();
    // Two child solves at a time: rows still appended one by one, resumed without loss.
    let args = [
        "table1",
        "--data-dir",
        &data_dir(),
        "--out",
        &o,
        "--datasets",
        "M3500",
        "--solvers",
        "pudq-rtr,sesync,cartan-sync",
        "--jobs",
        "2",
    ];
    let csv_path = out.join("table1.csv");
    let mut child = Command::new(env!("CARGO_BIN_EXE_pgo"))
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let start = std::time::Instant::now();
    loop {
        let n = std::fs::read_to_string(&csv_path)
            .map(|s| s.lines().count())
            .unwrap_or(0);
        if n >= 3 || start.elapsed().as_secs() > 120 {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let before = csv_rows(&csv_path);
    assert!(
        !before.is_empty() && before.len() < 15,
        "killed midway: {} rows",
        before.len()
    );
    // Simulate a row cut by the kill: a partial line at the end must be dropped, not kept.
    let mut text = std::fs::read_to_string(&csv_path).unwrap();
    text.push_str("published,M3500,9,1e-2,pudq-rtr,0.1");
    std::fs::write(&csv_path, text).unwrap();
    let j = summary(&pgo(&args));
    let after = csv_rows(&csv_path);
    assert_eq!(after.len(), 15, "all rows, none duplicated");
    assert_eq!(j["rows_skipped"].as_u64().unwrap() as usize, before.len());
    let mut keys: Vec<String> = after
        .iter()
        .map(|r| format!("{}|{}|{}", &r[1], &r[2], &r[4]))
        .collect();
    keys.sort();
    keys.dedup();
    assert_eq!(keys.len(), 15);
    // Finished rows were not recomputed: identical records (timings included).
    for b in &before {
        assert!(
            after.iter().any(|a| a == b),
            "row {b:?} was recomputed or lost"
        );
    }
}

#[test]
fn cayley_study_quick_writes_csv_and_figure() {
    let out = tmp("cayley");
    let o = out.display().to_string();
    let j = summary(&pgo(&[
        "cayley-study",
        "--quick",
        "--trials",
        "3",
        "--out",
        &o,
    ]));
    let r1 = j["rank1_fraction"].as_array().unwrap();
    assert_eq!(r1.len(), 10);
    // Low noise: every relaxation is rank 1.
    assert_eq!(r1[0].as_f64(), Some(1.0));
    let rows = csv_rows(&out.join("cayley_rotation_averaging.csv"));
    assert_eq!(rows.len(), 30);
    let png = std::fs::read(out.join("cayley_rotation_averaging.png")).unwrap();
    assert_eq!(&png[..4], b"\x89PNG");
    // Pose averaging: tight with the redundant constraints at the lowest noise, never without.
    assert_eq!(j["pose_rank1_redundant"][0].as_f64(), Some(1.0));
    assert_eq!(j["pose_rank1_plain"][0].as_f64(), Some(0.0));
    assert_eq!(csv_rows(&out.join("cayley_pose_averaging.csv")).len(), 15);
    assert!(out.join("cayley_pose_averaging.png").is_file());
}

#[test]
fn cayley_study_parts_trajectory_and_subgraphs() {
    let out = tmp("cayley-parts");
    let o = out.display().to_string();
    let j = summary(&pgo(&[
        "cayley-study",
        "--parts",
        "trajectory,subgraphs",
        "--trials",
        "1",
        "--k",
        "8",
        "--files",
        "M3500_1,Grid1000_4",
        "--sizes",
        "10,20",
        "--out",
        &o,
    ]));
    let t = &j["trajectory"];
    assert_eq!(t["rank1_redundant"][0].as_f64(), Some(1.0));
    assert_eq!(t["rank1_plain"][0].as_f64(), Some(0.0));
    assert_eq!(csv_rows(&out.join("cayley_trajectory.csv")).len(), 10);
    assert!(out.join("cayley_trajectory.png").is_file());
    // Low-noise published subgraphs: certified, and PUDQ-RTR lands within 1% RPE of the optimum.
    assert_eq!(j["subgraphs"]["certified"].as_u64(), Some(4));
    let path = out.join("cayley_subgraphs.csv");
    let table = Table::read(&path);
    let (col, rows) = (|name: &str| table.col(name), &table.rows);
    assert_eq!(rows.len(), 4);
    for r in rows {
        let p: f64 = r[col("rpe_l_pudq")].parse().unwrap();
        let c: f64 = r[col("rpe_l_cayley")].parse().unwrap();
        assert!((p - c).abs() <= 0.01 * c, "{r:?}");
        assert_eq!(&r[col("certified")], "true", "{r:?}");
    }
    // Without the derived relative norm family the loops of a 20-vertex subgraph are not tight.
    assert!(j["subgraphs"]["rank1_paper_families"].as_u64().unwrap() < 4);
    // The rotation part did not run: its flat keys are absent.
    assert!(j.get("rank1_fraction").is_none());
    let bad = pgo(&["cayley-study", "--parts", "rotations", "--out", &o]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("unknown part `rotations`"));
}

#[test]
fn solve_with_the_cayley_sdp_certifies_a_small_graph() {
    // The first 20 vertices of M3500_1 and the edges among them.
    let text = std::fs::read_to_string(data("M3500_1")).unwrap();
    let small: String = text
        .lines()
        .filter(|l| {
            let t: Vec<&str> = l.split_whitespace().collect();
            let id = |k: usize| t.get(k).and_then(|v| v.parse::<i64>().ok());
            match t.first() {
                Some(&"VERTEX_SE2") => id(1).is_some_and(|i| i < 20),
                Some(&"EDGE_SE2") => id(1).is_some_and(|i| i < 20) && id(2).is_some_and(|j| j < 20),
                _ => false,
            }
        })
        .map(|l| format!("{l}\n"))
        .collect();
    let input = tmp("m3500_first20.g2o");
    std::fs::write(&input, small).unwrap();
    let (inp, truth) = (input.display().to_string(), data("M3500_ground_truth"));
    let est = tmp("m3500_first20_cayley.g2o").display().to_string();
    let j = summary(&pgo(&[
        "solve",
        "--solver",
        "cayley-sdp",
        "--input",
        &inp,
        "--truth",
        &truth,
        "--output",
        &est,
    ]));
    assert_eq!(j["solver"], "cayley-sdp");
    assert_eq!(j["certified"], true);
    assert!(j["log_svr"].as_f64().unwrap() >= 5.0);
    let rel = (j["cost"].as_f64().unwrap() - j["sdp_value"].as_f64().unwrap()).abs()
        / j["cost"].as_f64().unwrap();
    assert!(rel < 1e-6, "{j}");
    let p = summary(&pgo(&["solve", "--input", &inp, "--truth", &truth]));
    let (rc, rp) = (j["rpe_l"].as_f64().unwrap(), p["rpe_l"].as_f64().unwrap());
    assert!((rc - rp).abs() < 0.01 * rp, "cayley {rc} vs pudq-rtr {rp}");
    // The written estimate scores the same against the full ground truth.
    let e = summary(&pgo(&["eval", "--estimate", &est, "--truth", &truth]));
    assert!((e["rpe_l"].as_f64().unwrap() - rc).abs() < 1e-9);
    assert_eq!(e["edges"].as_u64(), Some(23));
    // Too large a graph is refused with a pointer to the scalable solver.
    let big = pgo(&[
        "solve",
        "--solver",
        "cayley-sdp",
        "--input",
        &data("M3500_1"),
    ]);
    assert!(!big.status.success());
    assert!(String::from_utf8_lossy(&big.stderr).contains("use --solver pudq-rtr"));
}

/// A file of a graph the tests write themselves (never a copy of a public dataset).
fn write_tmp(name: &str, text: &str) -> String {
    let p = tmp(name);
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// An edge-only file (vertices implied, as SE-Sync's CSAIL or KITTI) with CRLF, tabs, blank lines and
/// a byte-order mark: a square with a diagonal, read and solved by every solver.
#[test]
fn edge_only_files_load_and_solve() {
    let f = write_tmp(
        "edge_only.g2o",
        "\u{feff}EDGE_SE2 0 1 1 0 1.5707963267948966 100 0 0 100 0 400\r\n\r\n\
         EDGE_SE2\t1 2  1 0 1.5707963267948966 100 0 0 100 0 400\r\n\
         EDGE_SE2 2 3 1 0 1.5707963267948966 100 0 0 100 0 400\r\n \t \r\n\
         EDGE_SE2 3 0 1.01 0 1.58 100 0 0 100 0 400\r\n\
         EDGE_SE2 0 2 1 1 3.1 100 0 0 100 0 400\r\n",
    );
    let j = summary(&pgo(&["info", "--input", &f]));
    assert_eq!(
        (
            j["vertices"].as_u64(),
            j["declared_vertices"].as_u64(),
            j["implied_vertices"].as_u64()
        ),
        (Some(4), Some(0), Some(4))
    );
    for s in ["pudq-rtr", "sesync", "cartan-sync", "lm-se2"] {
        let out = tmp(&format!("edge_only_{s}.g2o")).display().to_string();
        let j = summary(&pgo(&[
            "solve", "--solver", s, "--input", &f, "--output", &out,
        ]));
        assert_eq!(j["status"], "ok", "{s}: {j}");
        let back = summary(&pgo(&["info", &out]));
        assert_eq!(back["declared_vertices"].as_u64(), Some(4), "{s}");
    }
    // --init file has no poses to start from: a clear error, no output.
    for cmd in [
        &["solve", "--init", "file", "--input", &f][..],
        &[
            "init",
            "--method",
            "file",
            "--input",
            &f,
            "--output",
            &tmp("edge_only_init.g2o").display().to_string(),
        ],
    ] {
        let out = pgo(cmd);
        assert!(!out.status.success());
        let err = stderr(&out);
        assert!(
            err.contains("no VERTEX line") && err.contains(&format!("{f}:")),
            "{err}"
        );
    }
}

/// Several FIX lines: the solvers hold only the first as the gauge, and say so rather than silently
/// moving the others.
#[test]
fn several_fixed_vertices_are_a_warning() {
    let f = write_tmp(
        "two_fixed.g2o",
        "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nVERTEX_SE2 2 3 0 0\n\
         EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nEDGE_SE2 1 2 1 0 0 1 0 0 1 0 1\nFIX 0\nFIX 2\n",
    );
    let out = pgo(&[
        "solve",
        "--input",
        &f,
        "--output",
        &tmp("two_fixed_out.g2o").display().to_string(),
    ]);
    assert!(out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("2 vertices are fixed (FIX 0 2)") && err.contains("id 0"),
        "{err}"
    );
}

/// Every case of issue 13 that used to panic or pass silently: each is a clear error with exit status
/// 1 (clap's usage errors are 2), never a panic.
#[test]
fn hostile_inputs_are_clear_errors() {
    let huge = write_tmp(
        "huge_translation.g2o",
        "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1e308 0 0 1 0 0 1 0 1\n",
    );
    let far = write_tmp(
        "far_vertex.g2o",
        "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1e300 0 0\nVERTEX_SE2 2 2 0 0\n\
         EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nEDGE_SE2 1 2 1 0 0 1 0 0 1 0 1\n",
    );
    let one = write_tmp("one_vertex.g2o", "VERTEX_SE2 0 0 0 0\n");
    let gt = data("Grid1000_ground_truth");
    let gen_out = tmp("gen-hostile").display().to_string();
    let est = tmp("hostile_est.g2o");
    let est_s = est.display().to_string();
    type Case<'a> = (Vec<&'a str>, &'a str);
    let cases: Vec<Case> = vec![
        (
            vec![
                "solve", "--init", "random", "--input", &huge, "--output", &est_s,
            ],
            "no estimate written",
        ),
        (
            vec![
                "solve", "--init", "file", "--input", &far, "--output", &est_s,
            ],
            "no estimate written",
        ),
        (
            vec![
                "generate", "--graph", "grid1000", "--n", "0", "--out", &gen_out,
            ],
            "at least 2 poses",
        ),
        (
            vec!["generate", "--graph", "city", "--n", "1", "--out", &gen_out],
            "at least 2 poses",
        ),
        (
            vec![
                "generate",
                "--graph",
                "grid1000",
                "--sigma-w=5e-324",
                "--out",
                &gen_out,
            ],
            "outside the supported range",
        ),
        (
            vec![
                "generate",
                "--graph",
                "grid1000",
                "--sigma-w",
                "1e-200",
                "--out",
                &gen_out,
            ],
            "outside the supported range",
        ),
        (
            vec![
                "generate",
                "--graph",
                "grid1000",
                "--sigma-w",
                "1e154",
                "--out",
                &gen_out,
            ],
            "outside the supported range",
        ),
        (
            vec!["eval", "--estimate", "/dev/null", "--truth", &gt],
            "shares 0 vertices",
        ),
        (
            vec!["eval", "--estimate", &one, "--truth", &gt],
            "shares 1 vertices",
        ),
        (vec!["bench", "--runs", "0"], "--runs must be at least 1"),
        (
            vec!["scaling", "--sizes", "100,1", "--out", &gen_out],
            "--sizes 1: a pose graph needs at least 2 poses",
        ),
    ];
    for (args, msg) in cases {
        let out = pgo(&args);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(
            err.contains(msg) && !err.contains("panicked"),
            "{args:?}: {err}"
        );
    }
    assert!(!est.exists(), "a failed solve wrote its estimate");
    // The failed solve still prints its summary for scripts, marked failed.
    let out = pgo(&["solve", "--init", "random", "--input", &huge]);
    let last = String::from_utf8_lossy(&out.stdout)
        .lines()
        .last()
        .unwrap()
        .to_string();
    let j: serde_json::Value = serde_json::from_str(&last).unwrap();
    assert_eq!(
        (j["status"].as_str(), j["stop"].as_str()),
        (Some("failed"), Some("non_finite"))
    );
    // pgo init --method random on the same file is a finite (if useless) start, not a panic.
    let init_out = tmp("huge_init.g2o").display().to_string();
    summary(&pgo(&[
        "init", "--method", "random", "--input", &huge, "--output", &init_out,
    ]));
    // A partial estimate is scored with a warning.
    let part = write_tmp(
        "partial.g2o",
        &std::fs::read_to_string(&gt)
            .unwrap()
            .lines()
            .take(3)
            .map(|l| format!("{l}\n"))
            .collect::<String>(),
    );
    let out = pgo(&["eval", "--estimate", &part, "--truth", &gt]);
    let j = summary(&out);
    assert_eq!(j["vertices"].as_u64(), Some(3));
    assert!(
        stderr(&out).contains("covers 3 of the 1000 vertices"),
        "{}",
        stderr(&out)
    );
}

fn table1_args<'a>(o: &'a str, dd: &'a str) -> Vec<&'a str> {
    vec![
        "table1",
        "--quick",
        "--data-dir",
        dd,
        "--out",
        o,
        "--solvers",
        "pudq-rtr",
        "--trials",
        "1,2",
    ]
}

/// A child killed by a signal (as the OOM killer would) is a failed row, which a plain re-run
/// recomputes; a table with repeated keys is repaired; `--keep-failed` keeps failures.
#[test]
fn sweeps_rerun_failed_rows_and_repair_repeated_keys() {
    let out = tmp("t1repair");
    let _ = std::fs::remove_dir_all(&out);
    let (o, dd) = (out.display().to_string(), data_dir());
    let args = table1_args(&o, &dd);
    summary(&pgo(&args));
    let csv_path = out.join("table1.csv");
    let text = std::fs::read_to_string(&csv_path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 3);
    // Row 1 becomes a failure; row 2 gets a failed duplicate.
    let failed1 = lines[1].replace(",ok,", ",failed: killed by signal 9,");
    let failed2 = lines[2].replace(",ok,", ",failed: killed by signal 9,");
    std::fs::write(
        &csv_path,
        format!("{}\n{failed1}\n{}\n{failed2}\n", lines[0], lines[2]),
    )
    .unwrap();
    let mut keep = args.clone();
    keep.push("--keep-failed");
    let j = summary(&pgo(&keep));
    assert_eq!(
        (j["rows_run"].as_u64(), j["rows_skipped"].as_u64()),
        (Some(0), Some(2))
    );
    let rows = csv_rows(&csv_path);
    assert_eq!(rows.len(), 2, "the repeated key was repaired");
    assert!(
        rows.iter()
            .any(|r| r.iter().any(|f| f.starts_with("failed: killed")))
    );
    let j = summary(&pgo(&args));
    assert_eq!(
        (j["rows_run"].as_u64(), j["rows_skipped"].as_u64()),
        (Some(1), Some(1))
    );
    let rows = csv_rows(&csv_path);
    assert_eq!(rows.len(), 2);
    assert!(rows.iter().all(|r| r.iter().any(|f| f == "ok")), "{rows:?}");
}

/// A real child killed mid-sweep (SIGKILL to the `pgo solve` process) is recorded as such.
#[cfg(target_os = "linux")]
#[test]
fn a_killed_child_is_a_failed_row() {
    let out = tmp("t1child");
    let _ = std::fs::remove_dir_all(&out);
    let (o, dd) = (out.display().to_string(), data_dir());
    let mut child = Command::new(env!("CARGO_BIN_EXE_pgo"))
        .args([
            "table1",
            "--data-dir",
            &dd,
            "--out",
            &o,
            "--datasets",
            "city10000",
            "--trials",
            "1",
            "--solvers",
            "sesync,cartan-sync",
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Children are spawned by the sweep's worker threads: each thread's task lists its own.
    let tasks = format!("/proc/{}/task", child.id());
    let start = std::time::Instant::now();
    let mut killed = false;
    while !killed && start.elapsed().as_secs() < 60 {
        let pids: String = std::fs::read_dir(&tasks)
            .map(|d| {
                d.flatten()
                    .map(|t| std::fs::read_to_string(t.path().join("children")).unwrap_or_default())
                    .collect::<Vec<_>>()
                    .join(" ")
            })
            .unwrap_or_default();
        // Only a `pgo solve` child (the sweep also runs git for its code version).
        for pid in pids.split_whitespace() {
            let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
            // After exec: argv[1] is the subcommand (a fork before exec still shows `table1`).
            if cmd.split(|&b| b == 0).nth(1) == Some(b"solve".as_slice()) {
                killed = Command::new("kill")
                    .args(["-9", pid])
                    .status()
                    .unwrap()
                    .success();
                if killed {
                    break;
                }
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    assert!(killed, "no child to kill");
    child.wait().unwrap();
    let rows = csv_rows(&out.join("table1.csv"));
    assert!(
        rows.iter()
            .any(|r| r.iter().any(|f| f == "failed: killed by signal 9")),
        "{rows:?}"
    );
}

/// One sweep per output folder: a second one stops at once and names the holder.
#[test]
fn a_second_sweep_on_the_same_folder_is_refused() {
    let out = tmp("t1lock");
    std::fs::create_dir_all(&out).unwrap();
    let lock = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(out.join(".table1.lock"))
        .unwrap();
    lock.lock().unwrap();
    std::fs::write(out.join(".table1.lock"), "pid 4242 on testhost").unwrap();
    let (o, dd) = (out.display().to_string(), data_dir());
    let res = pgo(&table1_args(&o, &dd));
    assert_eq!(res.status.code(), Some(1));
    let err = stderr(&res);
    assert!(
        err.contains("another sweep") && err.contains("pid 4242"),
        "{err}"
    );
    drop(lock);
    summary(&pgo(&table1_args(&o, &dd)));
}

/// The names the JSON summaries print are the names the CLI parses (clap derives the parsers).
#[test]
fn enum_names_in_summaries_are_the_cli_names() {
    use clap::ValueEnum;
    fn check<T: ValueEnum>(name: impl Fn(&T) -> &'static str) {
        for v in T::value_variants() {
            let pv = v.to_possible_value().unwrap();
            assert_eq!(pv.get_name(), name(v));
            assert!(T::from_str(name(v), false).is_ok());
        }
    }
    check(posegraph::InitMethod::name);
    check(pudq_pgo::InformationModel::name);
    check(pudq_pgo::Preconditioner::name);
    check(lm::Weights::name);
    check(lm::Method::name);
}

/// Multiplying every information matrix by s in {1e-12, 1e-6, 1e6, 1e12} gives the same estimate (RPE-L
/// within 1e-6 of the s = 1 run) and the same certified decision, for every solver of issue 12.
#[test]
fn solvers_are_invariant_to_the_scale_of_the_information() {
    let text = std::fs::read_to_string(data("Grid1000_1")).unwrap();
    let scaled = |s: f64| -> String {
        let body: String = text
            .lines()
            .map(|l| {
                let mut t: Vec<String> = l.split_whitespace().map(str::to_string).collect();
                if t.first().map(String::as_str) == Some("EDGE_SE2") {
                    for v in t.iter_mut().skip(6) {
                        *v = format!("{:e}", v.parse::<f64>().unwrap() * s);
                    }
                }
                t.join(" ") + "\n"
            })
            .collect();
        write_tmp(&format!("grid1000_1_scaled_{s:e}.g2o"), &body)
    };
    let truth = data("Grid1000_ground_truth");
    for solver in ["pudq-rtr", "lm-se2", "sesync", "cartan-sync", "cpl-sync"] {
        let run = |f: &str| {
            summary(&pgo(&[
                "solve", "--solver", solver, "--input", f, "--truth", &truth,
            ]))
        };
        let base = run(&scaled(1.0));
        for s in [1e-12, 1e-6, 1e6, 1e12] {
            let j = run(&scaled(s));
            let (a, b) = (
                base["rpe_l"].as_f64().unwrap(),
                j["rpe_l"].as_f64().unwrap(),
            );
            assert!(
                (a - b).abs() <= 1e-6,
                "{solver} at scale {s:e}: RPE-L {b} vs {a}"
            );
            assert_eq!(j["certified"], base["certified"], "{solver} at scale {s:e}");
            let rel = (j["cost"].as_f64().unwrap() / s - base["cost"].as_f64().unwrap()).abs();
            assert!(
                rel <= 1e-6 * base["cost"].as_f64().unwrap(),
                "{solver} at {s:e}: cost"
            );
        }
    }
}

/// Canonical content of a table1.csv: every row without its timing and version columns, sorted.
fn canonical_rows(path: &std::path::Path) -> Vec<Vec<String>> {
    let table = Table::read(path);
    let keep: Vec<usize> = table
        .header
        .iter()
        .enumerate()
        .filter(|(_, h)| !matches!(*h, "time_s" | "init_time_s" | "code_version"))
        .map(|(i, _)| i)
        .collect();
    let mut rows: Vec<Vec<String>> = table
        .rows
        .iter()
        .map(|r| keep.iter().map(|&i| r[i].to_string()).collect())
        .collect();
    rows.sort();
    rows
}

/// Three shards merged give the unsharded table (up to row order and timing); a shard given twice
/// is reported as duplicate rows, a missing shard makes the merge fail.
#[test]
fn sharded_sweeps_merge_into_the_unsharded_table() {
    let base = tmp("t1shards");
    let _ = std::fs::remove_dir_all(&base);
    let dd = data_dir();
    let sweep = |dir: &str, extra: &[&str]| {
        let o = base.join(dir).display().to_string();
        let mut args = vec![
            "table1",
            "--quick",
            "--data-dir",
            &dd,
            "--out",
            &o,
            "--solvers",
            "pudq-rtr,sesync,cpl-sync",
        ];
        args.extend_from_slice(extra);
        summary(&pgo(&args))
    };
    let whole = sweep("whole", &["--jobs", "1"]);
    assert_eq!(whole["rows_run"].as_u64(), Some(15));
    let mut run = 0;
    for k in 1..=3 {
        let j = sweep(&format!("s{k}"), &["--shard", &format!("{k}/3")]);
        run += j["rows_run"].as_u64().unwrap();
        assert!(j["rows_run"].as_u64().unwrap() >= 4, "shard {k}: {j}");
    }
    assert_eq!(run, 15, "the shards partition the jobs");
    let shards: Vec<String> = (1..=3)
        .map(|k| base.join(format!("s{k}")).display().to_string())
        .collect();
    let out = base.join("merged").display().to_string();
    let mut args = vec!["table1", "merge"];
    args.extend(shards.iter().map(String::as_str));
    args.extend(["--out", &out]);
    let j = summary(&pgo(&args));
    assert_eq!(
        (j["rows"].as_u64(), j["expected"].as_u64()),
        (Some(15), Some(15))
    );
    assert_eq!(
        canonical_rows(&base.join("merged/table1.csv")),
        canonical_rows(&base.join("whole/table1.csv"))
    );
    for f in [
        "table1.md",
        "table1_stats.csv",
        "fig4_rpe_reduction.png",
        "fig3_trajectory.png",
        "convergence.png",
    ] {
        assert!(base.join("merged").join(f).is_file(), "{f}");
    }
    // The markdown's tables equal the unsharded run's (the Runs table has timings: cut there).
    let cut = |p: std::path::PathBuf| {
        let t = std::fs::read_to_string(p).unwrap();
        t[..t.find("## Runs").unwrap()].to_string()
    };
    assert_eq!(
        cut(base.join("merged/table1.md")),
        cut(base.join("whole/table1.md"))
    );
    // A duplicated shard is reported; a missing one fails.
    let mut dup = args.clone();
    dup.insert(3, &shards[0]);
    let out2 = base.join("merged2").display().to_string();
    let n = dup.len();
    dup[n - 1] = &out2;
    let j = summary(&pgo(&dup));
    assert!(!j["duplicates"].as_array().unwrap().is_empty());
    let out3 = base.join("merged3").display().to_string();
    let res = pgo(&["table1", "merge", &shards[0], &shards[1], "--out", &out3]);
    assert!(!res.status.success());
    assert!(stderr(&res).contains("missing"), "{}", stderr(&res));
    // Bad shard specifications are refused by the parser.
    for bad in ["0/3", "4/3", "1-3", "x/2"] {
        let o = base.join("bad").display().to_string();
        let res = pgo(&[
            "table1",
            "--quick",
            "--data-dir",
            &dd,
            "--out",
            &o,
            "--shard",
            bad,
        ]);
        assert_eq!(res.status.code(), Some(2), "{bad}");
    }
}

/// `--trials-per-level K` generates K trials per noise level (the first of each is the K = 1 file)
/// and writes per-level statistics with confidence intervals.
#[test]
fn monte_carlo_sweeps_write_statistics() {
    let base = tmp("t1mc");
    let _ = std::fs::remove_dir_all(&base);
    std::fs::create_dir_all(&base).unwrap();
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_pgo"))
            .args(args)
            .current_dir(&base)
            .output()
            .unwrap()
    };
    let j = summary(&run(&[
        "table1",
        "--quick",
        "--trials-per-level",
        "3",
        "--solvers",
        "pudq-rtr,sesync",
        "--trials",
        "1,2,3,13,14,15",
    ]));
    assert_eq!(j["rows_run"].as_u64(), Some(12));
    assert!(base.join("results/k3/table1_stats.csv").is_file());
    let k1 = base.join("datasets/generated-k3/Grid1000_1.g2o");
    assert!(k1.is_file() && base.join("datasets/generated-k3/Grid1000_15.g2o").is_file());
    let table = Table::read(&base.join("results/k3/table1_stats.csv"));
    let (col, rows) = (|n: &str| table.col(n), &table.rows);
    // Two levels (1 and 5) x two solvers, three trials each.
    assert_eq!(rows.len(), 4);
    for r in rows {
        assert_eq!(&r[col("n")], "3");
        let (lo, m, hi): (f64, f64, f64) = (
            r[col("rpe_l_ci_lo")].parse().unwrap(),
            r[col("rpe_l_mean")].parse().unwrap(),
            r[col("rpe_l_ci_hi")].parse().unwrap(),
        );
        assert!(lo <= m && m <= hi && lo < hi, "{r:?}");
        if &r[col("solver")] == "sesync" {
            let w: f64 = r[col("pudq_win_fraction")].parse().unwrap();
            assert!(w > 0.5, "PUDQ-RTR beats SE-Sync on most trials: {r:?}");
        }
    }
    let md = std::fs::read_to_string(base.join("results/k3/table1.md")).unwrap();
    assert!(
        md.contains("## Statistics over trials") && md.contains("Grid1000 #2"),
        "{md}"
    );
}

/// A broken external solver of each kind (failing, missing, too slow, writing garbage or nothing,
/// a failing setup) becomes failed rows with the reason; the sweep finishes.
#[test]
fn failing_external_solvers_are_failed_rows() {
    let base = tmp("t1ext-fail");
    let _ = std::fs::remove_dir_all(&base);
    std::fs::create_dir_all(&base).unwrap();
    let registry = base.join("solvers.toml");
    std::fs::write(
        &registry,
        r#"
[solvers.crash]
command = "echo boom >&2; exit 3; : {input} {output}"
[solvers.missing]
command = "./no-such-solver {input} {output}"
[solvers.slow]
command = "sleep 60; : {output}"
[solvers.garbage]
command = "echo 'VERTEX_SE2 0 nope' > {output}"
[solvers.partial]
command = "echo 'VERTEX_SE2 0 0 0 0' > {output}"
[solvers.silent]
command = "true {input} {output}"
[solvers.nosetup]
command = "cp {init} {output}"
init = "chordal"
setup = "exit 7"
[solvers.copy]
command = "cp {init} {output}"
init = "odometry"
"#,
    )
    .unwrap();
    let (o, dd, reg) = (
        base.join("out").display().to_string(),
        data_dir(),
        registry.display().to_string(),
    );
    let cols = "external:crash,external:missing,external:slow,external:garbage,external:partial,external:silent,external:nosetup,external:copy";
    let j = summary(&pgo(&[
        "table1",
        "--quick",
        "--trials",
        "1",
        "--data-dir",
        &dd,
        "--out",
        &o,
        "--solvers",
        cols,
        "--solvers-file",
        &reg,
        "--timeout",
        "2",
    ]));
    assert_eq!(j["rows_run"].as_u64(), Some(8));
    assert_eq!(j["failures"].as_u64(), Some(7));
    let table = Table::read(&base.join("out/table1.csv"));
    let col = |n: &str| table.col(n);
    let status: std::collections::HashMap<String, String> = table
        .rows
        .iter()
        .map(|r| (r[col("solver")].to_string(), r[col("status")].to_string()))
        .collect();
    for (solver, reason) in [
        ("crash", "exited with status 3: boom"),
        ("missing", "command not found"),
        ("slow", "timeout"),
        ("garbage", "unreadable estimate"),
        ("partial", "does not cover the input"),
        ("silent", "wrote no estimate"),
        ("nosetup", "setup of \"nosetup\""),
    ] {
        let s = &status[&format!("external:{solver}")];
        assert!(s.contains(reason), "{solver}: {s}");
    }
    // An external solver that returns the harness's odometry start is scored like any other.
    assert_eq!(status["external:copy"], "ok");
    // No process of the slow solver outlives its timeout.
    let ps = Command::new("pgrep")
        .args(["-f", "sleep 60; :"])
        .output()
        .unwrap();
    assert!(
        ps.stdout.is_empty(),
        "an external solver survived its timeout"
    );
}

/// GTSAM (PyPI wheel, adapters/gtsam) as two sweep columns: from the harness's chordal start it
/// reaches lm-se2's minimum to 1e-6 relative on every Grid1000 trial. Skips with a printed reason
/// only where Python's venv is missing and PGO_REQUIRE_GTSAM is unset (CI sets it).
#[test]
fn gtsam_columns_reach_the_lm_se2_minimum() {
    let venv = Command::new("python3")
        .args(["-m", "venv", "--help"])
        .output();
    if !venv.map(|o| o.status.success()).unwrap_or(false) {
        assert!(
            std::env::var_os("PGO_REQUIRE_GTSAM").is_none(),
            "PGO_REQUIRE_GTSAM is set but python3 -m venv is unavailable"
        );
        println!("skipped: python3 with the venv module is not available on this machine");
        return;
    }
    let base = tmp("t1gtsam");
    let _ = std::fs::remove_dir_all(&base);
    let (o, dd) = (base.display().to_string(), data_dir());
    let j = summary(&pgo(&[
        "table1",
        "--quick",
        "--data-dir",
        &dd,
        "--out",
        &o,
        "--solvers",
        "lm-se2,external:gtsam-lm:chordal,external:gtsam-lm:lago",
    ]));
    assert_eq!(j["failures"].as_u64(), Some(0), "{j}");
    let table = Table::read(&base.join("table1.csv"));
    let (col, rows) = (|n: &str| table.col(n), &table.rows);
    let cost = |trial: &str, solver: &str| -> f64 {
        rows.iter()
            .find(|r| &r[col("trial")] == trial && &r[col("solver")] == solver)
            .map(|r| r[col("cost_se2")].parse().unwrap())
            .unwrap()
    };
    for k in ["1", "2", "3", "4", "5"] {
        let (lm, gt) = (cost(k, "lm-se2"), cost(k, "external:gtsam-lm:chordal"));
        assert!(
            (lm - gt).abs() <= 1e-6 * lm,
            "Grid1000_{k}: lm-se2 {lm} vs GTSAM {gt}"
        );
    }
    // From LAGO, GTSAM stalls in a worse minimum on the noisiest trial (as measured in issue 16).
    assert!(cost("5", "external:gtsam-lm:lago") > cost("5", "lm-se2") * 1.01);
}

#[test]
fn scaling_measures_each_solver_and_resumes() {
    let (dd, out) = (tmp("scaling-data"), tmp("scaling-out"));
    let (dd, out) = (dd.to_str().unwrap(), out.to_str().unwrap());
    let args = [
        "scaling",
        "--sizes",
        "300,600",
        "--solvers",
        "chordal,pudq-rtr,sesync,lm-se2-amg",
        "--data-dir",
        dd,
        "--out",
        out,
    ];
    let j = summary(&pgo(&args));
    assert_eq!(j["rows_run"], 8);
    let path = std::path::Path::new(out).join("scaling.csv");
    let table = Table::read(&path);
    let col = |r: &csv::StringRecord, k: &str| r[table.col(k)].to_string();
    let rows = &table.rows;
    assert_eq!(rows.len(), 8);
    for r in rows {
        assert_eq!(col(r, "status"), "ok", "{r:?}");
        assert!(col(r, "m").parse::<usize>().unwrap() > col(r, "n").parse::<usize>().unwrap());
        let rss: f64 = col(r, "peak_rss_mib").parse().unwrap();
        // The child's own peak, not this harness's: a 600-pose solve needs well under 200 MiB.
        assert!(rss > 0.0 && rss < 200.0, "{r:?}");
        if col(r, "solver") != "chordal" {
            let rpe: f64 = col(r, "rpe_l").parse().unwrap();
            assert!(rpe.is_finite() && rpe > 0.0, "{r:?}");
        }
    }
    for f in ["scaling.svg", "scaling.png"] {
        assert!(std::path::Path::new(out).join(f).is_file());
    }
    // A re-run of the same code version keeps every row.
    let again = summary(&pgo(&args));
    assert_eq!(
        (again["rows_run"].clone(), again["rows_skipped"].clone()),
        (0.into(), 8.into())
    );
    // A run that times out is recorded, and the larger sizes of that solver are skipped.
    let out2 = tmp("scaling-timeout");
    let out2 = out2.to_str().unwrap();
    let j = summary(&pgo(&[
        "scaling",
        "--sizes",
        "300,600",
        "--solvers",
        "pudq-rtr",
        "--data-dir",
        dd,
        "--out",
        out2,
        "--timeout",
        "0",
    ]));
    assert_eq!(j["rows_run"], 1);
    let text = std::fs::read_to_string(std::path::Path::new(out2).join("scaling.csv")).unwrap();
    assert!(
        text.contains(",timeout,") && text.contains("skipped: timed out at N = 300"),
        "{text}"
    );
}

#[test]
fn threaded_factorizations_reach_the_sequential_estimate() {
    let input = data("M3500_3");
    for solver in ["pudq-rtr", "lm-se2", "sesync"] {
        let cost = |threads: &str| {
            let j = summary(&pgo(&[
                "solve",
                "--solver",
                solver,
                "--input",
                &input,
                "--threads",
                threads,
            ]));
            j["cost"].as_f64().unwrap()
        };
        let (one, two) = (cost("1"), cost("2"));
        assert!(
            (one - two).abs() <= 1e-9 * one.abs(),
            "{solver}: {one} vs {two}"
        );
    }
}

/// The default preconditioner, `auto`, reports what it chose: Cholesky on the published files
/// (small factorizations, Table I unchanged), the multigrid on a constant-density city of 10^4
/// poses (8.9e8 flops per factorization), and both reach the same minimum as the explicit choice.
#[test]
fn auto_preconditioner_picks_cholesky_or_multigrid_by_factor_cost() {
    let j = summary(&pgo(&["solve", "--input", &data("M3500_1")]));
    assert_eq!(j["preconditioner"], "cholesky");
    assert!(j["factor_flops"].as_f64().unwrap() < pudq_pgo::AUTO_MAX_FACTOR_FLOPS);
    let explicit = summary(&pgo(&[
        "solve",
        "--input",
        &data("M3500_1"),
        "--preconditioner",
        "cholesky",
    ]));
    assert_eq!(j["cost"], explicit["cost"]);

    let out = tmp("auto-city");
    let o = out.display().to_string();
    summary(&pgo(&[
        "generate",
        "--graph",
        "city",
        "--n",
        "10000",
        "--sigma-w",
        "0.00032",
        "--seed",
        "7",
        "--out",
        &o,
    ]));
    let city = out.join("city10000_1.g2o").display().to_string();
    let auto = summary(&pgo(&["solve", "--input", &city]));
    assert_eq!(auto["preconditioner"], "amg");
    assert_eq!(auto["stop"], "grad_tol");
    assert!(auto["amg_levels"].as_array().is_some_and(|l| l.len() >= 2));
    let chol = summary(&pgo(&[
        "solve",
        "--input",
        &city,
        "--preconditioner",
        "cholesky",
    ]));
    assert!(chol["factor_flops"].as_f64().unwrap() > pudq_pgo::AUTO_MAX_FACTOR_FLOPS);
    let (a, c) = (
        auto["cost"].as_f64().unwrap(),
        chol["cost"].as_f64().unwrap(),
    );
    assert!((a - c).abs() <= 1e-9 * c, "{a} vs {c}");
    // LM-SE2's linear solver follows the same rule: CG with the multigrid on the city, reaching
    // the factorization's minimum.
    let lm = |input: &str, linear: &str| {
        summary(&pgo(&[
            "solve",
            "--solver",
            "lm-se2",
            "--input",
            input,
            "--lm-linear-solver",
            linear,
        ]))
    };
    let (auto, chol) = (lm(&city, "auto"), lm(&city, "cholesky"));
    assert_eq!(auto["linear_solver"], "amg");
    assert!(auto["cg_iterations"].as_u64().unwrap() >= auto["iterations"].as_u64().unwrap());
    assert_eq!(chol["linear_solver"], "cholesky");
    assert!(chol["cg_iterations"].is_null());
    let (a, c) = (
        auto["cost"].as_f64().unwrap(),
        chol["cost"].as_f64().unwrap(),
    );
    assert!((a - c).abs() <= 1e-9 * c, "{a} vs {c}");
    assert_eq!(lm(&data("M3500_1"), "auto")["linear_solver"], "cholesky");
}

/// `--verbose` prints one line per iteration for every local solver (LM-SE2 has no tCG stop).
#[test]
fn verbose_solves_print_each_iteration() {
    for solver in ["pudq-rtr", "lm-se2"] {
        let out = pgo(&[
            "solve",
            "--solver",
            solver,
            "--input",
            &data("M3500_1"),
            "--verbose",
        ]);
        assert!(out.status.success(), "{solver}: {}", stderr(&out));
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("iter    1  cost"), "{solver}: {text}");
        assert!(
            text.lines().all(|l| l == l.trim_end()),
            "{solver}: trailing spaces"
        );
    }
    // `--initial-radius` is Delta_0 (the paper's 100 by default; M3500's data scale leaves it).
    for (flag, shown) in [(None, "radius 1.000e2"), (Some("1600"), "radius 1.600e3")] {
        let input = data("M3500_1");
        let mut args = vec!["solve", "--input", &input, "--verbose"];
        args.extend(flag.iter().flat_map(|r| ["--initial-radius", r]));
        let out = pgo(&args);
        let text = String::from_utf8_lossy(&out.stdout);
        let first = text.lines().next().unwrap_or_default();
        assert!(
            first.starts_with("iter    0") && first.ends_with(shown),
            "{first}"
        );
    }
    let out = pgo(&[
        "solve",
        "--input",
        &data("M3500_1"),
        "--initial-radius",
        "0",
    ]);
    assert!(
        !out.status.success() && stderr(&out).contains("delta0 = 0"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn a_captured_run_draws_no_progress_line() {
    // The progress line is for terminals: with stderr captured (a script, a sweep), the solvers
    // and the initialization write nothing there on a clean input.
    for solver in ["pudq-rtr", "lm-se2", "sesync"] {
        let out = pgo(&["solve", "--solver", solver, "--input", &data("Grid1000_1")]);
        summary(&out);
        assert_eq!(stderr(&out), "", "{solver}");
    }
    let out = pgo(&[
        "init",
        "--input",
        &data("Grid1000_1"),
        "--output",
        tmp("progress-init.g2o").to_str().unwrap(),
    ]);
    summary(&out);
    assert_eq!(stderr(&out), "");
}

#[cfg(target_os = "linux")]
#[test]
fn on_a_terminal_the_progress_line_is_drawn_and_the_output_is_unchanged() {
    use std::io::Read;
    use std::os::fd::{FromRawFd, OwnedFd};
    // stderr on the slave side of a pseudo-terminal: the child sees a terminal there.
    let (mut master, mut slave) = (0, 0);
    // SAFETY: openpty writes two new file descriptors into the given integers; the name, the
    // termios and the window size may be null.
    let rc = unsafe {
        libc::openpty(
            &mut master,
            &mut slave,
            std::ptr::null_mut(),
            std::ptr::null(),
            std::ptr::null(),
        )
    };
    assert_eq!(rc, 0, "openpty: {}", std::io::Error::last_os_error());
    // SAFETY: both descriptors were just opened and are owned here alone.
    let (master, slave) = unsafe { (OwnedFd::from_raw_fd(master), OwnedFd::from_raw_fd(slave)) };
    let child = Command::new(env!("CARGO_BIN_EXE_pgo"))
        .args(["solve", "--input", &data("M3500_1")])
        .env("TERM", "xterm")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::from(slave))
        .spawn()
        .unwrap();
    // The temporary command, and with it this process's copy of the slave, is gone: the reader
    // sees the end (EIO) once the child exits.
    let mut terminal = std::fs::File::from(master);
    let reader = std::thread::spawn(move || {
        let (mut seen, mut chunk) = (Vec::new(), [0u8; 4096]);
        while let Ok(n) = terminal.read(&mut chunk) {
            if n == 0 {
                break;
            }
            seen.extend_from_slice(&chunk[..n]);
        }
        String::from_utf8_lossy(&seen).into_owned()
    });
    let out = child.wait_with_output().unwrap();
    let drawn = reader.join().unwrap();
    assert!(drawn.contains("pudq-rtr: "), "terminal showed: {drawn:?}");
    // Cleared at the end: the last thing on the terminal is the erase of the line.
    assert!(
        drawn.trim_end_matches(['\r', '\n']).ends_with("\x1b[2K"),
        "{drawn:?}"
    );
    let j = summary(&out);
    assert_eq!(j["status"], "ok");
    assert_eq!(j["solver"], "pudq-rtr");
}

/// Ctrl-C during an iterative solve stops it after the current iteration with the estimate reached
/// written: from a random start M3500_1 takes 1000 PUDQ-RTR and 219 LM-SE2 iterations, and the
/// signal is sent once the third has been printed.
#[test]
fn an_interrupted_solve_writes_the_estimate_it_reached() {
    use std::io::BufRead;
    for (solver, full) in [("pudq-rtr", 1000), ("lm-se2", 219)] {
        let est = tmp(&format!("interrupted-{solver}.g2o"));
        let (input, o) = (data("M3500_1"), est.display().to_string());
        let mut child = Command::new(env!("CARGO_BIN_EXE_pgo"))
            .args([
                "solve", "--solver", solver, "--init", "random", "--seed", "7",
            ])
            .args(["--verbose", "--input", &input, "--output", &o])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let mut lines = std::io::BufReader::new(child.stdout.take().unwrap()).lines();
        let mut last = String::new();
        for line in lines.by_ref() {
            let line = line.unwrap();
            let third = line.starts_with("iter    3");
            last = line;
            if third {
                break;
            }
        }
        assert!(last.starts_with("iter    3"), "{solver}: {last}");
        // SAFETY: signalling our own child, which has not been waited for.
        assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
        for line in lines {
            last = line.unwrap();
        }
        let out = child.wait_with_output().unwrap();
        assert_eq!(
            out.status.code(),
            Some(1),
            "{solver}: interrupted is not success"
        );
        let s: serde_json::Value = serde_json::from_str(&last).unwrap();
        assert_eq!(s["status"], "interrupted", "{solver}");
        assert_eq!(s["stop"], "interrupted", "{solver}");
        let k = s["iterations"].as_u64().unwrap();
        assert!((3..full).contains(&k), "{solver}: {k} iterations");
        let err = stderr(&out);
        assert!(
            err.contains("interrupted after") && err.contains(&o),
            "{err}"
        );
        // The estimate is the one the summary scores.
        let e = summary(&pgo(&["info", &o]));
        assert_eq!(e["vertices"], 3500);
        let g = posegraph::read_g2o(&est, &Default::default()).unwrap();
        let poses: Vec<_> = g.vertices.iter().map(|v| v.pose).collect();
        let cost = pudq_pgo::objective(&g, &poses, pudq_pgo::InformationModel::Se2).unwrap();
        let reported = s["cost_se2"].as_f64().unwrap();
        assert!(
            (cost - reported).abs() <= 1e-9 * reported,
            "{cost} against {reported}"
        );
    }
}

/// A sweep's children lead process groups of their own (for the timeouts), which a Ctrl-C at the
/// terminal does not reach: they must die with the sweep instead of running on. Here `pgo scaling`
/// is killed once its 10^5-pose solve (4-10 s) has started, and the solve must be gone within 2 s.
#[test]
fn a_sweeps_child_dies_with_the_sweep() {
    let dir = tmp("orphan");
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.display().to_string();
    let mut parent = Command::new(env!("CARGO_BIN_EXE_pgo"))
        .args(["scaling", "--sizes", "100000", "--solvers", "pudq-rtr-amg"])
        .args(["--data-dir", &d, "--out", &d])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let children = format!("/proc/{}/task/{}/children", parent.id(), parent.id());
    let is_solve = |pid: &str| {
        let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
        cmd.split(|&b| b == 0).nth(1) == Some(b"solve".as_slice())
    };
    let start = std::time::Instant::now();
    let solve = loop {
        let pids = std::fs::read_to_string(&children).unwrap_or_default();
        if let Some(pid) = pids.split_whitespace().find(|p| is_solve(p)) {
            break pid.to_string();
        }
        assert!(start.elapsed().as_secs() < 120, "no solve started");
        std::thread::sleep(std::time::Duration::from_millis(1));
    };
    parent.kill().unwrap();
    parent.wait().unwrap();
    let killed = std::time::Instant::now();
    // Gone, or a zombie waiting for init to reap it.
    let alive = || {
        std::fs::read_to_string(format!("/proc/{solve}/stat")).is_ok_and(|s| {
            s.rsplit(')')
                .next()
                .is_some_and(|r| !r.trim_start().starts_with('Z'))
        })
    };
    while alive() && killed.elapsed().as_secs_f64() < 2.0 {
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    assert!(!alive(), "the solve outlived its sweep by 2 s");
    let _ = std::fs::remove_dir_all(&dir);
}
