//! The `pgo` binary end to end: one-line JSON summaries, files written, errors on stderr.

use std::path::PathBuf;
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

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pgo-cli-test-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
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

fn csv_rows(path: &std::path::Path) -> Vec<csv::StringRecord> {
    let mut rdr = csv::Reader::from_path(path).unwrap();
    rdr.records().map(|r| r.unwrap()).collect()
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
    let header = csv::Reader::from_path(&path)
        .unwrap()
        .headers()
        .unwrap()
        .clone();
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let rows = csv_rows(&path);
    assert_eq!(rows.len(), 4);
    for r in &rows {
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
