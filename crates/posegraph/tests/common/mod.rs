#![allow(dead_code)]
use posegraph::{PoseGraph, ReadOptions, published_data_dir, read_g2o};
use std::path::PathBuf;

pub fn data_dir() -> PathBuf {
    published_data_dir().expect(
        "published datasets not found: expected ../shared/datasets/planar_pgo beside the workspace \
         (or set PGO_PUBLISHED_DATA)",
    )
}

pub fn load(name: &str) -> PoseGraph {
    read_g2o(
        data_dir().join(format!("{name}.g2o")),
        &ReadOptions::default(),
    )
    .unwrap()
}

pub fn all_files() -> Vec<String> {
    let mut v = Vec::new();
    for d in posegraph::PUBLISHED_DATASETS {
        v.push(format!("{d}_ground_truth"));
        for k in 1..=5 {
            v.push(format!("{d}_{k}"));
        }
    }
    v
}
