//! Links the system reference BLAS/LAPACK that clarabel's SDP support calls (its `blas-src` and
//! `lapack-src` features leave the choice of library to the final binary).
//!
//! The build script checks that the libraries exist before anything else compiles, so a machine
//! without them fails in seconds with the packages to install (Debian/Ubuntu: `libblas-dev
//! liblapack-dev`) instead of in the linker after minutes. Set `PGO_SKIP_LAPACK_CHECK=1` when they
//! are installed where the check does not look (the directories of `LIBRARY_PATH` and the system's
//! library folders).
#![warn(missing_docs)]
