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
