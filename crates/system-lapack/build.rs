//! Finds the reference BLAS/LAPACK or stops the build with a message naming what to install.

use std::path::{Path, PathBuf};

/// Folders where a linker finds system libraries on Linux, plus `LIBRARY_PATH`.
fn search_dirs() -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::env::var("LIBRARY_PATH")
        .unwrap_or_default()
        .split(':')
        .filter(|s| !s.is_empty())
        .map(PathBuf::from)
        .collect();
    for d in ["/usr/local/lib", "/usr/lib", "/lib", "/usr/lib64", "/lib64"] {
        dirs.push(PathBuf::from(d));
        // Debian's multiarch folders (/usr/lib/x86_64-linux-gnu, ...).
        if let Ok(entries) = std::fs::read_dir(d) {
            dirs.extend(
                entries
                    .flatten()
                    .map(|e| e.path())
                    .filter(|p| p.is_dir() && p.to_string_lossy().ends_with("-linux-gnu")),
            );
        }
    }
    dirs
}

fn found(dirs: &[PathBuf], lib: &str) -> bool {
    let has = |d: &Path| {
        ["so", "a"]
            .iter()
            .any(|ext| d.join(format!("lib{lib}.{ext}")).exists())
    };
    dirs.iter().any(|d| has(d))
}

fn main() {
    println!("cargo:rerun-if-env-changed=PGO_SKIP_LAPACK_CHECK");
    println!("cargo:rerun-if-env-changed=LIBRARY_PATH");
    let linux = std::env::var("CARGO_CFG_TARGET_OS").is_ok_and(|os| os == "linux");
    if linux && std::env::var_os("PGO_SKIP_LAPACK_CHECK").is_none() {
        let dirs = search_dirs();
        let missing: Vec<&str> = ["blas", "lapack"]
            .into_iter()
            .filter(|l| !found(&dirs, l))
            .collect();
        if !missing.is_empty() {
            let names: Vec<String> = missing.iter().map(|l| format!("lib{l}.so")).collect();
            eprintln!(
                "error: {} not found: clarabel's SDP support (sesync, cayley) links the system \
                 reference BLAS/LAPACK.\n  Debian/Ubuntu: sudo apt-get install libblas-dev \
                 liblapack-dev\n  Fedora/RHEL:   sudo dnf install blas-devel lapack-devel\n  \
                 Installed elsewhere? Add its folder to LIBRARY_PATH, or set \
                 PGO_SKIP_LAPACK_CHECK=1.",
                names.join(" and ")
            );
            std::process::exit(1);
        }
    }
    println!("cargo:rustc-link-lib=dylib=lapack");
    println!("cargo:rustc-link-lib=dylib=blas");
}
