//! g2o 2D (`VERTEX_SE2`, `EDGE_SE2`, `FIX`) and TORO 2D (`VERTEX2`, `EDGE2`) reading and writing.
//!
//! - `VERTEX_SE2 id x y theta`
//! - `EDGE_SE2 i j dx dy dtheta I11 I12 I13 I22 I23 I33` (upper triangle, `(x, y, theta)` order)
//! - `VERTEX2 id x y theta`
//! - `EDGE2 i j dx dy dtheta I11 I12 I22 I33 I13 I23` (TORO's order: xx xy yy tt xt yt)
//! - `FIX id [id ...]`
//!
//! `#` starts a comment; blank lines are ignored; fields are separated by any run of spaces or tabs;
//! CRLF line ends and a leading UTF-8 byte-order mark are accepted. The reader streams the file line
//! by line, never panics, and reports the first problem with file and line. Ids may be
//! non-contiguous or unsorted: vertices are stored sorted by id and written back with their original
//! ids.
//!
//! **Edge-only files** (no `VERTEX` line at all, as CSAIL, manhattan and KITTI in SE-Sync's `data/`):
//! the vertices are implied by the edges, with the ids the edges use, and carry no pose
//! ([`Vertex::declared`] is `false`; initialize them with chordal or odometry). A file that has
//! `VERTEX` lines must declare every vertex its edges use: there a missing one is an error.

use crate::error::{GraphError, LineError};
use crate::graph::{Edge, PoseGraph, Vertex};
use nalgebra::Matrix3;
use pudq::Pose2;
use std::io::{BufRead, Write};
use std::path::Path;

/// Reader options.
#[derive(Clone, Debug)]
pub struct ReadOptions {
    /// Skip lines with unknown tags (counted in [`PoseGraph::skipped_lines`]) instead of failing.
    /// Default: `false`.
    pub skip_unknown: bool,
    /// Require a non-empty, connected graph. Default: `true`.
    pub require_connected: bool,
}

impl Default for ReadOptions {
    fn default() -> Self {
        ReadOptions {
            skip_unknown: false,
            require_connected: true,
        }
    }
}

/// Reads a g2o or TORO 2D file.
pub fn read_g2o(path: impl AsRef<Path>, opts: &ReadOptions) -> Result<PoseGraph, GraphError> {
    let path = path.as_ref();
    let name = path.display().to_string();
    let file = std::fs::File::open(path).map_err(|source| GraphError::Io {
        path: name.clone(),
        source,
    })?;
    parse_g2o(
        std::io::BufReader::with_capacity(1 << 16, file),
        &name,
        opts,
    )
}

/// Fields of the longest line a VERTEX or EDGE tag takes, plus one to tell a longer line.
const MAX_FIELDS: usize = 12;

/// Parses g2o / TORO text from a reader; `name` is used in error messages.
pub fn parse_g2o(
    mut reader: impl BufRead,
    name: &str,
    opts: &ReadOptions,
) -> Result<PoseGraph, GraphError> {
    let line_err = |line: usize, kind: LineError| GraphError::Line {
        file: name.to_string(),
        line,
        kind,
    };
    // (id, pose, line) and (id_i, id_j, measurement, information, line), resolved at the end.
    let mut vertices: Vec<(i64, Pose2, usize)> = Vec::new();
    let mut edges: Vec<(i64, i64, Pose2, Matrix3<f64>, usize)> = Vec::new();
    let mut fixed: Vec<(i64, usize)> = Vec::new();
    let mut graph = PoseGraph::default();
    let mut buf = String::new();
    let mut lineno = 0usize;
    loop {
        buf.clear();
        let n = reader.read_line(&mut buf).map_err(|source| {
            if source.kind() == std::io::ErrorKind::InvalidData {
                line_err(lineno + 1, LineError::NotUtf8)
            } else {
                GraphError::Io {
                    path: name.to_string(),
                    source,
                }
            }
        })?;
        if n == 0 {
            break;
        }
        lineno += 1;
        let line = if lineno == 1 {
            buf.strip_prefix('\u{feff}').unwrap_or(&buf)
        } else {
            &buf
        };
        let content = line.split('#').next().unwrap_or("");
        let mut tokens = content.split_ascii_whitespace();
        let Some(tag) = tokens.next() else { continue };
        // The fields without an allocation per line: a VERTEX or EDGE line has at most 11, and a
        // longer one is reported with its true count; only FIX takes any number.
        let mut short = [""; MAX_FIELDS];
        let mut count = 0;
        for t in tokens {
            if count < MAX_FIELDS {
                short[count] = t;
            }
            count += 1;
        }
        let long: Vec<&str>;
        let fields: &[&str] = if count <= MAX_FIELDS {
            &short[..count]
        } else {
            long = content.split_ascii_whitespace().skip(1).collect();
            &long
        };
        match tag {
            "VERTEX_SE2" | "VERTEX2" => {
                let (id, v) = parse_vertex(tag, fields).map_err(|k| line_err(lineno, k))?;
                vertices.push((id, v, lineno));
            }
            "EDGE_SE2" | "EDGE2" => {
                let (i, j, z, info) = parse_edge(tag, fields).map_err(|k| line_err(lineno, k))?;
                if i == j {
                    return Err(line_err(lineno, LineError::SelfLoop(i)));
                }
                edges.push((i, j, z, info, lineno));
            }
            "FIX" => {
                if fields.is_empty() {
                    return Err(line_err(
                        lineno,
                        LineError::FieldCount {
                            tag: tag.to_string(),
                            expected: 1,
                            found: 0,
                        },
                    ));
                }
                for (k, t) in fields.iter().enumerate() {
                    fixed.push((parse_id(t, k + 1).map_err(|e| line_err(lineno, e))?, lineno));
                }
            }
            other => {
                if opts.skip_unknown {
                    *graph.skipped_lines.entry(other.to_string()).or_insert(0) += 1;
                } else {
                    return Err(line_err(lineno, LineError::UnknownTag(other.to_string())));
                }
            }
        }
    }

    // Vertices sorted by id; a repeated id is reported on its later line.
    vertices.sort_by_key(|&(id, _, line)| (id, line));
    for w in vertices.windows(2) {
        if w[0].0 == w[1].0 {
            return Err(line_err(
                w[1].2,
                LineError::DuplicateVertex {
                    id: w[1].0,
                    first_line: w[0].2,
                },
            ));
        }
    }
    graph.vertices = if vertices.is_empty() {
        // An edge-only file: the vertices are the ids its edges name.
        let mut ids: Vec<i64> = edges.iter().flat_map(|e| [e.0, e.1]).collect();
        ids.sort_unstable();
        ids.dedup();
        ids.into_iter()
            .map(|id| Vertex {
                id,
                pose: Pose2::identity(),
                declared: false,
            })
            .collect()
    } else {
        vertices
            .into_iter()
            .map(|(id, pose, _)| Vertex::new(id, pose))
            .collect()
    };
    graph.edges.reserve(edges.len());
    // Ids numbered without gaps (every published and generated file) are found by subtraction.
    let (first, nv) = (
        graph.vertices.first().map_or(0, |v| v.id),
        graph.vertices.len(),
    );
    let contiguous = graph
        .vertices
        .last()
        .is_some_and(|v| v.id.checked_sub(first) == Some(nv as i64 - 1));
    for (i, j, measurement, information, line) in edges {
        let lookup = |id: i64| {
            let found = if contiguous {
                id.checked_sub(first)
                    .and_then(|k| usize::try_from(k).ok())
                    .filter(|&k| k < nv)
            } else {
                graph.index_of(id)
            };
            found.ok_or_else(|| line_err(line, LineError::MissingVertex(id)))
        };
        let (i, j) = (lookup(i)?, lookup(j)?);
        graph.edges.push(Edge {
            i,
            j,
            measurement,
            information,
        });
    }
    for (id, line) in fixed {
        let v = graph
            .index_of(id)
            .ok_or_else(|| line_err(line, LineError::MissingVertex(id)))?;
        if !graph.fixed.contains(&v) {
            graph.fixed.push(v);
        }
    }
    if opts.require_connected {
        graph.check_solvable(name)?;
    }
    Ok(graph)
}

fn expect_fields(tag: &str, fields: &[&str], expected: usize) -> Result<(), LineError> {
    if fields.len() != expected {
        return Err(LineError::FieldCount {
            tag: tag.to_string(),
            expected,
            found: fields.len(),
        });
    }
    Ok(())
}

fn parse_id(token: &str, field: usize) -> Result<i64, LineError> {
    token.parse::<i64>().map_err(|_| LineError::BadId {
        field,
        token: token.to_string(),
    })
}

fn parse_f64(token: &str, field: usize) -> Result<f64, LineError> {
    let parsed = match parse_short_decimal(token.as_bytes()) {
        Some(v) => Ok(v),
        None => token.parse(),
    };
    let v: f64 = parsed.map_err(|_| LineError::BadNumber {
        field,
        token: token.to_string(),
    })?;
    if !v.is_finite() {
        return Err(LineError::NonFinite {
            field,
            token: token.to_string(),
        });
    }
    Ok(v)
}

/// `10^k` for the fraction digits `k` of [`parse_short_decimal`] (all exact in `f64`).
const POW10: [f64; 16] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15,
];

/// A plain decimal (`[+-]digits[.digits]`, no exponent) of at most 15 digits, as `str::parse`
/// would read it, or `None` for anything else (then `str::parse` reads it). With `m` the digits as
/// an integer (below 2^53, so exact) and `k <= 15` the fraction's digits, `m / 10^k` divides two
/// exact doubles, and IEEE division rounds correctly: the correctly rounded value of the decimal,
/// which `str::parse` returns too (Clinger's fast path). The published files' numbers are all of
/// this form; it takes a fraction of `str::parse`'s general path (city10000_1: 62M instructions
/// for 216,183 numbers).
fn parse_short_decimal(b: &[u8]) -> Option<f64> {
    // At most 16 bytes (15 digits and a point): longer tokens (17-digit coordinates, as ryu writes
    // full-precision numbers) go to `str::parse` without a scan.
    if b.len() > 16 {
        return None;
    }
    let (negative, digits) = match b.first()? {
        b'-' => (true, &b[1..]),
        b'+' => (false, &b[1..]),
        _ => (false, b),
    };
    let (mut m, mut count, mut frac, mut point) = (0u64, 0usize, 0usize, false);
    for &c in digits {
        match c {
            b'0'..=b'9' if count < 15 => {
                m = 10 * m + u64::from(c - b'0');
                count += 1;
                frac += usize::from(point);
            }
            b'.' if !point => point = true,
            _ => return None,
        }
    }
    if count == 0 {
        return None;
    }
    let v = m as f64 / POW10[frac];
    Some(if negative { -v } else { v })
}

fn parse_vertex(tag: &str, f: &[&str]) -> Result<(i64, Pose2), LineError> {
    expect_fields(tag, f, 4)?;
    let id = parse_id(f[0], 1)?;
    let p = Pose2::new(
        parse_f64(f[1], 2)?,
        parse_f64(f[2], 3)?,
        parse_f64(f[3], 4)?,
    );
    Ok((id, p))
}

fn parse_edge(tag: &str, f: &[&str]) -> Result<(i64, i64, Pose2, Matrix3<f64>), LineError> {
    expect_fields(tag, f, 11)?;
    let i = parse_id(f[0], 1)?;
    let j = parse_id(f[1], 2)?;
    let mut v = [0.0; 9];
    for (k, slot) in v.iter_mut().enumerate() {
        *slot = parse_f64(f[k + 2], k + 3)?;
    }
    let z = Pose2::new(v[0], v[1], v[2]);
    // Upper triangle entries (I11, I12, I13, I22, I23, I33) from the tag's field order.
    let [i11, i12, i13, i22, i23, i33] = if tag == "EDGE2" {
        [v[3], v[4], v[7], v[5], v[8], v[6]]
    } else {
        [v[3], v[4], v[5], v[6], v[7], v[8]]
    };
    let info = Matrix3::new(i11, i12, i13, i12, i22, i23, i13, i23, i33);
    check_information(&info)?;
    Ok((i, j, z, info))
}

/// Symmetric positive definiteness by Cholesky, with a readable reason.
pub fn check_information(info: &Matrix3<f64>) -> Result<(), LineError> {
    if (info - info.transpose()).amax() > 0.0 {
        return Err(LineError::NotPositiveDefinite("not symmetric".into()));
    }
    if nalgebra::Cholesky::new(*info).is_none() {
        let eig = info.symmetric_eigenvalues();
        return Err(LineError::NotPositiveDefinite(format!(
            "eigenvalues {:.3e}, {:.3e}, {:.3e}",
            eig[0], eig[1], eig[2]
        )));
    }
    Ok(())
}

/// One g2o line at a time: numbers in their shortest round-trip form (ryu's: plain decimal for
/// ordinary magnitudes, scientific notation otherwise), integers by itoa, into a reused buffer
/// (writing 10^6 poses formats 2.4e7 numbers; `core::fmt` took 7% of a city10000 solve).
struct LineWriter {
    line: Vec<u8>,
    floats: ryu::Buffer,
    ints: itoa::Buffer,
}

impl LineWriter {
    fn new() -> Self {
        LineWriter {
            line: Vec::with_capacity(256),
            floats: ryu::Buffer::new(),
            ints: itoa::Buffer::new(),
        }
    }

    fn tag(&mut self, tag: &str) -> &mut Self {
        self.line.clear();
        self.line.extend_from_slice(tag.as_bytes());
        self
    }

    fn int(&mut self, v: i64) -> &mut Self {
        self.line.push(b' ');
        self.line.extend_from_slice(self.ints.format(v).as_bytes());
        self
    }

    fn float(&mut self, x: f64) -> &mut Self {
        self.line.push(b' ');
        if write_short_decimal(x, &mut self.line) {
            return self;
        }
        let s = self.floats.format(x);
        // Integral values as integers ("1", not ryu's "1.0"), as g2o files usually write them.
        let s = s.strip_suffix(".0").unwrap_or(s);
        self.line.extend_from_slice(s.as_bytes());
        self
    }

    fn finish(&mut self, w: &mut impl Write) -> std::io::Result<()> {
        self.line.push(b'\n');
        w.write_all(&self.line)
    }
}

/// Writes `x` as ryu's shortest round-trip form with a trailing `.0` removed would, when that form
/// is a plain decimal of at most 6 fraction digits and `1e-5 <= |x| < 1e9`, or zero (the
/// published files' measurements and information entries; an estimate's coordinates are not);
/// else writes nothing and returns `false`. The 6-digit decimal `m / 10^6` nearest `x` is checked to round-trip (`m`
/// and `10^6` are exact and the division rounds correctly); below 1e9 the spacing of doubles is
/// under 1.2e-7, so no other decimal of at most 6 fraction digits rounds to `x`, and the digits of
/// `m` with trailing zeros dropped are the shortest that do: ryu's. A test checks both forms agree
/// on every number of the published files and on random ones.
fn write_short_decimal(x: f64, out: &mut Vec<u8>) -> bool {
    let a = x.abs();
    if a == 0.0 {
        out.extend_from_slice(if x.is_sign_negative() { b"-0" } else { b"0" });
        return true;
    }
    if !(1e-5..1e9).contains(&a) {
        return false;
    }
    let m = (a * 1e6).round();
    if m / 1e6 != a {
        return false;
    }
    let m = m as u64;
    let (int, mut frac) = (m / 1_000_000, m % 1_000_000);
    if x < 0.0 {
        out.push(b'-');
    }
    out.extend_from_slice(itoa::Buffer::new().format(int).as_bytes());
    if frac != 0 {
        let mut digits = 6;
        while frac % 10 == 0 {
            frac /= 10;
            digits -= 1;
        }
        out.push(b'.');
        let mut buf = [b'0'; 6];
        for d in buf[..digits].iter_mut().rev() {
            *d = b'0' + (frac % 10) as u8;
            frac /= 10;
        }
        out.extend_from_slice(&buf[..digits]);
    }
    true
}

/// Writes a graph as g2o 2D (`VERTEX_SE2`, `EDGE_SE2`, `FIX`) with the original vertex ids. Implied
/// vertices (no pose) get no `VERTEX_SE2` line, so an edge-only file is written back edge-only.
pub fn write_g2o_to(graph: &PoseGraph, w: impl Write) -> std::io::Result<()> {
    write_lines(graph, None, w)
}

/// [`write_g2o_to`] with `poses` (one per vertex, all written) instead of the graph's own, as
/// `graph.with_poses(poses)` would be written, without copying the graph (at 10^6 poses 256 MB).
fn write_lines(
    graph: &PoseGraph,
    poses: Option<&[Pose2]>,
    mut w: impl Write,
) -> std::io::Result<()> {
    let mut l = LineWriter::new();
    let vertices = graph.vertices.iter().enumerate();
    for (v, p) in vertices.filter_map(|(k, v)| match poses {
        Some(p) => Some((v, &p[k])),
        None => v.declared.then_some((v, &v.pose)),
    }) {
        l.tag("VERTEX_SE2")
            .int(v.id)
            .float(p.x)
            .float(p.y)
            .float(p.theta);
        l.finish(&mut w)?;
    }
    for e in &graph.edges {
        let (z, m) = (&e.measurement, &e.information);
        l.tag("EDGE_SE2")
            .int(graph.vertices[e.i].id)
            .int(graph.vertices[e.j].id)
            .float(z.x)
            .float(z.y)
            .float(z.theta);
        for (r, c) in [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)] {
            l.float(m[(r, c)]);
        }
        l.finish(&mut w)?;
    }
    for &f in &graph.fixed {
        l.tag("FIX").int(graph.vertices[f].id);
        l.finish(&mut w)?;
    }
    Ok(())
}

/// Writes a graph to a g2o file, atomically (temporary file + rename).
pub fn write_g2o(graph: &PoseGraph, path: impl AsRef<Path>) -> Result<(), GraphError> {
    write_file(graph, None, path.as_ref())
}

/// [`write_g2o`] of `graph.with_poses(poses)`, without copying the graph.
pub fn write_g2o_with_poses(
    graph: &PoseGraph,
    poses: &[Pose2],
    path: impl AsRef<Path>,
) -> Result<(), GraphError> {
    if poses.len() != graph.vertices.len() {
        return Err(GraphError::Mismatch(format!(
            "{}: {} poses for {} vertices",
            path.as_ref().display(),
            poses.len(),
            graph.vertices.len()
        )));
    }
    write_file(graph, Some(poses), path.as_ref())
}

fn write_file(graph: &PoseGraph, poses: Option<&[Pose2]>, path: &Path) -> Result<(), GraphError> {
    let io_err = |source| GraphError::Io {
        path: path.display().to_string(),
        source,
    };
    let finite = match poses {
        Some(p) => p.iter().all(Pose2::is_finite),
        None => graph.vertices.iter().all(|v| v.pose.is_finite()),
    };
    if !finite {
        return Err(GraphError::Mismatch(format!(
            "{}: refusing to write non-finite poses",
            path.display()
        )));
    }
    // A per-process temporary name, so that concurrent writers of one path never share it.
    let mut tmp_name = path.file_name().unwrap_or_default().to_os_string();
    tmp_name.push(format!(".{}.tmp", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    {
        let f = std::fs::File::create(&tmp).map_err(io_err)?;
        // 1 MB per system call instead of 8 KB (a 10^6-pose estimate is 470 MB).
        let mut w = std::io::BufWriter::with_capacity(1 << 20, f);
        let written = write_lines(graph, poses, &mut w).and_then(|_| w.flush());
        if let Err(e) = written {
            drop(w);
            let _ = std::fs::remove_file(&tmp);
            return Err(io_err(e));
        }
    }
    std::fs::rename(&tmp, path).map_err(io_err)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::{RngExt, SeedableRng};

    /// ryu's form with a trailing `.0` removed: what [`LineWriter::float`] writes without the
    /// fast path.
    fn ryu_form(x: f64) -> String {
        let mut b = ryu::Buffer::new();
        let s = b.format(x);
        s.strip_suffix(".0").unwrap_or(s).to_string()
    }

    /// The fast paths agree with `str::parse` and ryu on `x`'s shortest form and on `token`.
    fn check(token: &str) -> (bool, bool) {
        let parsed = token.parse::<f64>().ok();
        let fast = parse_short_decimal(token.as_bytes());
        if let Some(v) = fast {
            let std = parsed.expect("the fast path reads only what str::parse reads");
            assert_eq!(v.to_bits(), std.to_bits(), "{token}");
        }
        let mut out = Vec::new();
        let wrote = parsed.is_some_and(|x| x.is_finite() && write_short_decimal(x, &mut out));
        if let (true, Some(x)) = (wrote, parsed) {
            assert_eq!(String::from_utf8(out).unwrap(), ryu_form(x), "{x:e}");
        }
        (fast.is_some(), wrote)
    }

    #[test]
    fn short_decimals_read_and_write_as_str_parse_and_ryu_do() {
        for t in [
            "1.",
            ".5",
            "+2",
            "-0.0",
            "0",
            "-0",
            "007.50",
            "123456789012345",
            "1234567890123456",
            "0.000000000000001",
            "1e5",
            "1.2.3",
            "",
            "-",
            ".",
            "+",
            "nan",
            "inf",
            "--1",
            "1-",
            "0x10",
            "1_000",
            " 1",
            "999999999.999999",
            "0.001",
            "0.0009999",
            "-123.456000",
        ] {
            check(t);
        }
        // Every number of the published files: all take both fast paths but the estimates'.
        let dir = crate::published_data_dir().expect("published datasets");
        let (mut tokens, mut fast_read, mut fast_written) = (0, 0, 0);
        for entry in std::fs::read_dir(dir).unwrap() {
            let text = std::fs::read_to_string(entry.unwrap().path()).unwrap();
            for t in text.split_whitespace().filter(|t| t.contains('.')) {
                let (r, w) = check(t);
                tokens += 1;
                fast_read += usize::from(r);
                fast_written += usize::from(w);
            }
        }
        assert!(
            tokens > 1_000_000 && fast_read == tokens,
            "{fast_read} of {tokens}"
        );
        assert!(
            fast_written * 100 > tokens * 99,
            "{fast_written} of {tokens}"
        );
        // Random 6-digit decimals over the fast path's range and beyond, and random doubles.
        let mut rng = StdRng::seed_from_u64(9);
        for _ in 0..200_000 {
            let m: i64 =
                rng.random_range(-10_i64.pow(16)..10_i64.pow(16)) >> rng.random_range(0..50);
            check(&format!("{:.6}", m as f64 / 1e6));
            let x =
                f64::from_bits(rng.random::<u64>() >> 1) * if rng.random() { 1.0 } else { -1.0 };
            if x.is_finite() {
                check(ryu::Buffer::new().format(x));
            }
            check(ryu::Buffer::new().format(rng.random_range(-1e10..1e10)));
        }
    }
}
