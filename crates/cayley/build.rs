// clarabel's SDP support calls BLAS/LAPACK; link the system reference libraries
// (Debian/Ubuntu: libblas-dev liblapack-dev, installed by .ci/run).
fn main() {
    println!("cargo:rustc-link-lib=dylib=lapack");
    println!("cargo:rustc-link-lib=dylib=blas");
}
