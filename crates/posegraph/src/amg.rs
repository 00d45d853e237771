//! Smoothed-aggregation algebraic multigrid for block-sparse symmetric positive definite systems.
//!
//! The preconditioner whose cost grows linearly with the graph (Vanek, Mandel & Brezina 1996): the
//! block graph is split into aggregates of neighbouring blocks, a tentative prolongator maps each
//! aggregate's coarse unknowns onto its blocks through the near-null space (for pose graphs the
//! rigid motions of the whole map), a damped block-Jacobi step smooths it, and the coarse operator
//! is the Galerkin product `P^T A P`, recursively, down to a dense Cholesky solve. One symmetric
//! V-cycle (forward block Gauss-Seidel sweeps before the coarse correction, as many backward after)
//! is the preconditioner: symmetric and positive definite, as preconditioned CG requires.
//! [`Amg::rebuild`] recomputes the values for a new matrix of the same pattern on the kept structure.
//! Every level's matrix is a [`SymBsr`], its diagonal and strict lower triangle alone.
//! Measured as PUDQ-RTR's tCG preconditioner: docs/large-maps.md.

use nalgebra::{DMatrix, SMatrix, SVector};

mod symmetric;
pub use symmetric::{EdgeSlots, Slot, SymBsr};

type Block<const B: usize> = SMatrix<f64, B, B>;
type BlockVector<const B: usize> = SVector<f64, B>;

/// A block column index, stored in 32 bits: at 64 bits the indices are a tenth of the matrix
/// traffic of a V-cycle and a Galerkin product (a 3x3 block is 72 bytes). Block rows stay far
/// below 2^32 (a 10^6-pose map has 10^6; 2^32 would need terabytes), which [`col_index`] asserts.
type Col = u32;

/// The pattern of a block-sparse matrix without its values: row pointers and sorted columns.
#[derive(Clone, Debug, Default, PartialEq)]
struct Structure {
    ptr: Vec<usize>,
    col: Vec<Col>,
}

/// Row pointers and columns of a pattern, borrowed.
type PatternRef<'a> = (&'a [usize], &'a [Col]);

impl Structure {
    fn as_ref(&self) -> PatternRef<'_> {
        (&self.ptr, &self.col)
    }

    /// The structure of the product of `a` by `b` (`b_cols` columns), each row's columns sorted.
    fn product(
        (a_ptr, a_col): PatternRef<'_>,
        (b_ptr, b_col): PatternRef<'_>,
        b_cols: usize,
    ) -> Self {
        let mut ptr = Vec::with_capacity(a_ptr.len());
        ptr.push(0);
        let mut col = Vec::new();
        let mut seen = vec![false; b_cols];
        let mut touched = Vec::new();
        for i in 0..a_ptr.len() - 1 {
            touched.clear();
            for &k in &a_col[a_ptr[i]..a_ptr[i + 1]] {
                let k = k as usize;
                for &j in &b_col[b_ptr[k]..b_ptr[k + 1]] {
                    if !seen[j as usize] {
                        seen[j as usize] = true;
                        touched.push(j);
                    }
                }
            }
            touched.sort_unstable();
            for &j in &touched {
                col.push(j);
                seen[j as usize] = false;
            }
            ptr.push(col.len());
        }
        Structure { ptr, col }
    }

    /// The pattern of the symmetric matrix with every diagonal block and the blocks `(i, j)`,
    /// `(j, i)` of each pair, rows sorted (repeated pairs counted once).
    fn symmetric(n: usize, pairs: &[(usize, usize)]) -> Self {
        // The pattern from the index pairs alone: the columns bucketed by row (a counting sort;
        // sorting all (i, j) pairs took 0.35 s at 10^6 poses), then each row's few sorted and
        // deduplicated in place (a row's compacted start never passes its bucket's).
        let mut start = vec![0; n + 1];
        for i in 0..n {
            start[i + 1] += 1;
        }
        for &(i, j) in pairs {
            start[i + 1] += 1;
            start[j + 1] += 1;
        }
        for i in 0..n {
            start[i + 1] += start[i];
        }
        let mut col = vec![0; start[n]];
        let mut next = start.clone();
        let mut put = |i: usize, j: usize| {
            col[next[i]] = col_index(j);
            next[i] += 1;
        };
        for i in 0..n {
            put(i, i);
        }
        for &(i, j) in pairs {
            put(i, j);
            put(j, i);
        }
        let mut ptr = vec![0; n + 1];
        let mut len = 0;
        for i in 0..n {
            col[start[i]..start[i + 1]].sort_unstable();
            for k in start[i]..start[i + 1] {
                if k == start[i] || col[k] != col[k - 1] {
                    col[len] = col[k];
                    len += 1;
                }
            }
            ptr[i + 1] = len;
        }
        col.truncate(len);
        Structure { ptr, col }
    }
}

/// `j` as a stored column index.
#[inline]
fn col_index(j: usize) -> Col {
    Col::try_from(j).expect("block indices below 2^32 (checked by the pattern's constructor)")
}

/// A block-sparse matrix (block CSR) of `B x B` blocks.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Bsr<const B: usize> {
    rows: usize,
    cols: usize,
    ptr: Vec<usize>,
    col: Vec<Col>,
    val: Vec<Block<B>>,
}

impl<const B: usize> Bsr<B> {
    /// The symmetric matrix with diagonal blocks `diag` and off-diagonal blocks `(i, j, M)`, each
    /// meaning block `(i, j) = M` and block `(j, i) = M^T`; repeated pairs are summed.
    pub fn symmetric(diag: &[Block<B>], off: &[(usize, usize, Block<B>)]) -> Self {
        let n = diag.len();
        let mut triplets: Vec<(usize, usize, Block<B>)> = Vec::with_capacity(n + 2 * off.len());
        triplets.extend(diag.iter().enumerate().map(|(i, d)| (i, i, *d)));
        for &(i, j, m) in off {
            triplets.push((i, j, m));
            triplets.push((j, i, m.transpose()));
        }
        Self::from_triplets(n, n, triplets)
    }

    fn from_triplets(rows: usize, cols: usize, mut t: Vec<(usize, usize, Block<B>)>) -> Self {
        t.sort_unstable_by_key(|&(i, j, _)| (i, j));
        let mut ptr = vec![0; rows + 1];
        let mut col = Vec::with_capacity(t.len());
        let mut val: Vec<Block<B>> = Vec::with_capacity(t.len());
        let mut last = None;
        for (i, j, m) in t {
            if last == Some((i, j)) {
                *val.last_mut().expect("a previous block") += m;
            } else {
                col.push(col_index(j));
                val.push(m);
                ptr[i + 1] += 1;
                last = Some((i, j));
            }
        }
        for i in 0..rows {
            ptr[i + 1] += ptr[i];
        }
        Bsr {
            rows,
            cols,
            ptr,
            col,
            val,
        }
    }

    /// Block rows.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Stored blocks.
    pub fn nnz_blocks(&self) -> usize {
        self.col.len()
    }

    #[inline(always)]
    fn row(&self, i: usize) -> impl Iterator<Item = (usize, &Block<B>)> {
        let r = self.ptr[i]..self.ptr[i + 1];
        self.col[r.clone()]
            .iter()
            .map(|&j| j as usize)
            .zip(&self.val[r])
    }

    /// Block row `i` of `self x`.
    #[inline(always)]
    fn row_product(&self, i: usize, x: &[f64]) -> [f64; B] {
        let mut s = [0.0; B];
        for (j, m) in self.row(i) {
            mul_add(&mut s, m, &x[B * j..B * j + B], 1.0);
        }
        s
    }

    /// `y = self x`.
    #[cfg(test)]
    fn mul_vec(&self, x: &[f64], y: &mut [f64]) {
        for i in 0..self.rows {
            y[B * i..B * i + B].copy_from_slice(&self.row_product(i, x));
        }
    }

    /// Prefetches block row `i` (nothing past the last row).
    #[inline(always)]
    fn prefetch_row(&self, i: usize) {
        if i < self.rows {
            prefetch(&self.val[self.ptr[i]..self.ptr[i + 1]]);
        }
    }

    /// `y += self x`, each row's product summed first (as a product into a vector that is
    /// then added).
    pub fn mul_vec_add(&self, x: &[f64], y: &mut [f64]) {
        for i in 0..self.rows {
            self.prefetch_row(i + PREFETCH_AHEAD);
            let s = self.row_product(i, x);
            for (yc, sc) in y[B * i..B * i + B].iter_mut().zip(s) {
                *yc += sc;
            }
        }
    }

    /// `y = self^T x` (a restriction by the prolongator: the scatter reads `x` in order and
    /// writes `y`, the smaller vector; the terms are summed in the order of the row-by-row
    /// product of the transpose, so the result is that product's bit for bit).
    pub fn mul_transpose_vec(&self, x: &[f64], y: &mut [f64]) {
        y.iter_mut().for_each(|v| *v = 0.0);
        for i in 0..self.rows {
            self.prefetch_row(i + PREFETCH_AHEAD);
            let xi = &x[B * i..B * i + B];
            for (c, m) in self.row(i) {
                let (m, yc) = (m.as_slice(), &mut y[B * c..B * c + B]);
                // (m^T)[r][k] = m[k][r], stored at r * B + k.
                for (k, &xk) in xi.iter().enumerate() {
                    for (r, yr) in yc.iter_mut().enumerate() {
                        *yr += m[r * B + k] * xk;
                    }
                }
            }
        }
    }

    /// The pattern of the transpose (a counting sort by column keeps each row's columns sorted):
    /// its row pointers and columns, and the position in it of each stored block of `self`.
    fn transpose_pattern(&self) -> (Vec<usize>, Vec<Col>, Vec<usize>) {
        let mut ptr = vec![0; self.cols + 1];
        for &j in &self.col {
            ptr[j as usize + 1] += 1;
        }
        for j in 0..self.cols {
            ptr[j + 1] += ptr[j];
        }
        let mut next = ptr.clone();
        let mut col = vec![0; self.col.len()];
        let mut map = Vec::with_capacity(self.col.len());
        for i in 0..self.rows {
            for &j in &self.col[self.ptr[i]..self.ptr[i + 1]] {
                let j = j as usize;
                col[next[j]] = col_index(i);
                map.push(next[j]);
                next[j] += 1;
            }
        }
        (ptr, col, map)
    }

    /// The transpose, and the position in it of each stored block of `self`.
    #[cfg(test)]
    fn transpose(&self) -> (Self, Vec<usize>) {
        let (ptr, col, map) = self.transpose_pattern();
        let mut val = vec![Block::<B>::zeros(); col.len()];
        for (m, &t) in self.val.iter().zip(&map) {
            val[t] = m.transpose();
        }
        let t = Bsr {
            rows: self.cols,
            cols: self.rows,
            ptr,
            col,
            val,
        };
        (t, map)
    }

    /// The zero matrix on `pattern` (`cols` block columns).
    fn with_pattern(Structure { ptr, col }: Structure, cols: usize) -> Self {
        Bsr {
            rows: ptr.len() - 1,
            cols,
            val: vec![Block::<B>::zeros(); col.len()],
            ptr,
            col,
        }
    }

    fn pattern(&self) -> PatternRef<'_> {
        (&self.ptr, &self.col)
    }

    /// `self * other` (Gustavson's row-by-row product).
    #[cfg(test)]
    fn matmul(&self, other: &Self) -> Self {
        let pattern = Structure::product(self.pattern(), other.pattern(), other.cols);
        let mut out = Bsr::with_pattern(pattern, other.cols);
        matmul_values(self, other, &mut out, &mut Vec::new(), |_, _, _| {});
        out
    }
}

/// A matrix whose block rows can be visited in column order.
trait BlockRows<const B: usize> {
    #[cfg(test)]
    fn num_rows(&self) -> usize;
    fn visit_row(&self, i: usize, f: impl FnMut(usize, &Block<B>));
}

impl<const B: usize> BlockRows<B> for Bsr<B> {
    #[cfg(test)]
    fn num_rows(&self) -> usize {
        self.rows
    }

    #[inline(always)]
    fn visit_row(&self, i: usize, mut f: impl FnMut(usize, &Block<B>)) {
        for (j, m) in self.row(i) {
            f(j, m);
        }
    }
}

impl<const B: usize> BlockRows<B> for SymBsr<B> {
    #[cfg(test)]
    fn num_rows(&self) -> usize {
        self.rows()
    }

    #[inline(always)]
    fn visit_row(&self, i: usize, f: impl FnMut(usize, &Block<B>)) {
        self.for_each_in_row(i, f);
    }
}

/// The values of `a * other` into `out`, which holds the pattern of that product (from
/// [`Structure::product`]); `slot` is scratch, all `usize::MAX` between calls. `finish(i, cols,
/// vals)` is called on each row of the product once it is summed, while it is in cache.
#[cfg(test)]
fn matmul_values<const B: usize>(
    a: &impl BlockRows<B>,
    other: &Bsr<B>,
    out: &mut Bsr<B>,
    slot: &mut Vec<usize>,
    mut finish: impl FnMut(usize, &[Col], &mut [Block<B>]),
) {
    slot.resize(other.cols.max(slot.len()), usize::MAX);
    for i in 0..a.num_rows() {
        matmul_row(a, other, out, slot, i, &mut finish);
    }
}

/// Row `i` of [`matmul_values`] (`slot` sized to `other`'s columns).
#[inline(always)]
fn matmul_row<const B: usize>(
    a: &impl BlockRows<B>,
    other: &Bsr<B>,
    out: &mut Bsr<B>,
    slot: &mut [usize],
    i: usize,
    finish: &mut impl FnMut(usize, &[Col], &mut [Block<B>]),
) {
    let r = out.ptr[i]..out.ptr[i + 1];
    for k in r.clone() {
        slot[out.col[k] as usize] = k;
        out.val[k] = Block::<B>::zeros();
    }
    let val = &mut out.val;
    a.visit_row(i, |k, m| {
        for (j, b) in other.row(k) {
            mul_add_block(&mut val[slot[j]], m, b);
        }
    });
    for k in r.clone() {
        slot[out.col[k] as usize] = usize::MAX;
    }
    finish(i, &out.col[r.clone()], &mut out.val[r]);
}

/// Where the Galerkin product's blocks go ([`galerkin_row`]): per block of `P` (row `i`, column
/// `c`, in storage order), the positions in the coarse matrix's strict lower triangle of the
/// blocks `(c, d)` for the columns `d < c` of row `i` of `A P` (pattern `ap`), in column order.
/// The next column of that row is `c` itself (`A_ii P_ic`), whose block is the coarse diagonal's.
/// Made once per structure, so that no recomputation searches the coarse rows: at 10^6 poses
/// 12.6 million positions (50 MB) on the finest level.
fn galerkin_targets<const B: usize>(p: &Bsr<B>, ap: &Structure, out: &SymBsr<B>) -> Vec<Col> {
    let lower = &out.lower;
    let mut targets = Vec::new();
    for i in 0..p.rows {
        let cols = &ap.col[ap.ptr[i]..ap.ptr[i + 1]];
        for (c, _) in p.row(i) {
            let coarse_row = &lower.col[lower.ptr[c]..lower.ptr[c + 1]];
            for &d in cols.iter().take_while(|&&d| (d as usize) < c) {
                let q = coarse_row
                    .binary_search(&d)
                    .expect("P^T A P's pattern holds every (c, d) of P_ic^T (A P)_id");
                targets.push(col_index(lower.ptr[c] + q));
            }
        }
    }
    targets
}

/// Scratch for [`prolongator_and_galerkin`]: per coarse column, its position in the prolongator's
/// row and in the row of `A P` being summed (all `usize::MAX` between rows), and that row.
#[derive(Default)]
struct GalerkinScratch<const B: usize> {
    p_slot: Vec<usize>,
    ap_slot: Vec<usize>,
    ap_row: Vec<Block<B>>,
}

/// The smoothed prolongator `P = (I - w D^-1 A) P_t` into `p` and the Galerkin product `P^T A P`
/// into `out` (both holding their patterns), in one pass over `a`:
/// - row `i` of `P` is made from row `i` of `A P_t` as soon as that is summed;
/// - row `k` of `A P` needs the rows of `P` of all of row `k`'s columns, so it follows at the
///   matrix's bandwidth ([`Lag`]), and finds the rows of `a` and `P` that it reads in cache. It is
///   summed into scratch, and each block `P_kc^T (A P)_kd` with `d <= c` is added to the coarse
///   block `(c, d)` at the position kept in `targets` ([`galerkin_targets`]);
/// - only the lower triangle and the diagonal are stored, and the diagonal blocks are then
///   symmetrized, so the result is exactly symmetric, as the symmetric V-cycle assumes.
///
/// The sums run in the order of the row-by-row products `A P_t` and `P^T (A P)`. At 10^6 poses (in
/// one process, best of three each, over five recomputations) the finest level takes 0.41-0.64 s
/// against 0.50-0.73 s for two passes that each read its matrix from memory, the second
/// searching the coarse rows for each block.
#[allow(clippy::too_many_arguments)]
fn prolongator_and_galerkin<const B: usize>(
    a: &SymBsr<B>,
    lag: &Lag,
    (pt, dinv, w): (&Bsr<B>, &InverseDiagonal<B>, f64),
    p: &mut Bsr<B>,
    ap: &Structure,
    targets: &[Col],
    out: &mut SymBsr<B>,
    scratch: &mut GalerkinScratch<B>,
) {
    let GalerkinScratch {
        p_slot,
        ap_slot,
        ap_row,
    } = scratch;
    p_slot.resize(p.cols.max(p_slot.len()), usize::MAX);
    ap_slot.resize(p.cols.max(ap_slot.len()), usize::MAX);
    out.clear();
    // Row i of A P_t into row i of P: the pattern of A P_t contains P_t's (one block per row, in
    // the aggregate's column c0).
    let mut smooth = |i: usize, cols: &[Col], vals: &mut [Block<B>]| {
        let (c0, t, d) = (pt.col[i], pt.val[i], dinv.block(i));
        for (&c, v) in cols.iter().zip(vals) {
            let m = (d * *v) * (-w);
            *v = if c == c0 { t + m } else { m };
        }
    };
    let (n, mut k, mut targets) = (a.rows(), 0, targets);
    for i in 0..n {
        a.prefetch_mirrors(i + PREFETCH_AHEAD);
        matmul_row(a, pt, p, p_slot, i, &mut smooth);
        while k < n && lag.forward[k] as usize <= i {
            galerkin_row(a, p, ap, &mut targets, out, ap_slot, ap_row, k);
            k += 1;
        }
    }
    debug_assert!(k == n && targets.is_empty());
    for d in out.diag.iter_mut() {
        *d = 0.5 * (*d + d.transpose());
    }
}

/// Row `k` of `A P` summed into `row`, and its products `P_kc^T (A P)_kd`, `d <= c`, added to
/// `out` at the positions that `targets` starts with (consumed).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn galerkin_row<const B: usize>(
    a: &SymBsr<B>,
    p: &Bsr<B>,
    ap: &Structure,
    targets: &mut &[Col],
    out: &mut SymBsr<B>,
    slot: &mut [usize],
    row: &mut Vec<Block<B>>,
    k: usize,
) {
    let cols = &ap.col[ap.ptr[k]..ap.ptr[k + 1]];
    for (t, &d) in cols.iter().enumerate() {
        slot[d as usize] = t;
    }
    row.clear();
    row.resize(cols.len(), Block::<B>::zeros());
    a.for_each_in_row(k, |j, m| {
        for (d, b) in p.row(j) {
            mul_add_block(&mut row[slot[d]], m, b);
        }
    });
    let mut n = 0;
    for (c, pkc) in p.row(k) {
        // Columns below c go to the lower triangle; column c is there (A_kk P_kc).
        while (cols[n] as usize) < c {
            n += 1;
        }
        let pt = pkc.transpose();
        let (here, rest) = targets.split_at(n);
        for (&q, m) in here.iter().zip(&row[..n]) {
            mul_add_block(&mut out.lower.val[q as usize], &pt, m);
        }
        *targets = rest;
        mul_add_block(&mut out.diag[c], &pt, &row[n]);
    }
    for &d in cols {
        slot[d as usize] = usize::MAX;
    }
}

/// `s += sign * m x` for one block (column-major loops the compiler unrolls for a constant `B`).
#[inline(always)]
fn mul_add<const B: usize>(s: &mut [f64; B], m: &Block<B>, x: &[f64], sign: f64) {
    let m = m.as_slice();
    for c in 0..B {
        let xc = sign * x[c];
        for r in 0..B {
            s[r] += m[c * B + r] * xc;
        }
    }
}

/// `s += sign * m^T y` for one block: `(m^T y)_c` is column `c` of `m` dotted with `y` (`sign` is
/// +-1, so `s - m^T y` rounds as a subtraction).
#[inline(always)]
fn mul_add_transpose<const B: usize>(s: &mut [f64], m: &Block<B>, y: &[f64; B], sign: f64) {
    let m = m.as_slice();
    for (c, sc) in s.iter_mut().enumerate() {
        *sc += sign * (0..B).map(|k| m[c * B + k] * y[k]).sum::<f64>();
    }
}

/// `c += a b` for blocks (column-major loops, unrolled for a constant `B`).
#[inline(always)]
fn mul_add_block<const B: usize>(c: &mut Block<B>, a: &Block<B>, b: &Block<B>) {
    let (a, b, c) = (a.as_slice(), b.as_slice(), c.as_mut_slice());
    for j in 0..B {
        for k in 0..B {
            let bkj = b[j * B + k];
            for i in 0..B {
                c[j * B + i] += a[k * B + i] * bkj;
            }
        }
    }
}

#[cfg(test)]
fn get<const B: usize>(x: &[f64], i: usize) -> BlockVector<B> {
    BlockVector::<B>::from_column_slice(&x[B * i..B * i + B])
}

#[inline]
fn set<const B: usize>(x: &mut [f64], i: usize, v: &BlockVector<B>) {
    x[B * i..B * i + B].copy_from_slice(v.as_slice());
}

/// How many rows ahead the sweeps and products prefetch the blocks they will read out of the
/// hardware prefetcher's reach: the backward sweep's rows (a descending stream), the transposed
/// mirror blocks a full row gathers, and the prolongator's rows. At 10^6 poses (one thread,
/// interleaved in one process) a V-cycle 0.344-0.357 -> 0.296-0.306 s and a recomputation of the
/// hierarchy 0.887-0.892 -> 0.807-0.821 s, with 12 or 24 rows alike; prefetching the forward
/// sweeps' own rows as well measured slower (0.313 s). Hints only: every value is unchanged.
const PREFETCH_AHEAD: usize = 12;

/// Asks the processor to bring the cache lines of `blocks` into its caches (a no-op off x86-64).
#[inline(always)]
fn prefetch<T>(blocks: &[T]) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        const LINE: usize = 64;
        let start = blocks.as_ptr().cast::<i8>();
        let bytes = std::mem::size_of_val(blocks);
        if bytes == 0 {
            return;
        }
        let mut line = start.wrapping_sub(start as usize % LINE);
        while (line as usize) < start as usize + bytes {
            // SAFETY: a prefetch is a hint that never faults, whatever the address; `line`
            // only ever points into (the cache lines of) `blocks`.
            unsafe { _mm_prefetch::<_MM_HINT_T0>(line) };
            line = line.wrapping_add(LINE);
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = blocks;
}

/// Settings of the hierarchy.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AmgSettings {
    /// Block rows from which the coarsest level is solved densely.
    pub coarse_blocks: usize,
    /// Gauss-Seidel sweeps before and after each coarse correction (2: measured at 10^6, solve
    /// 147-152 s with 1, 131.6 s with 2, 144.7 s with 3; with the renumbered, degree-first
    /// hierarchy 83.7 s, 73.6 s and 86.6 s).
    pub sweeps: usize,
    /// Damping `omega / rho(D^-1 A)` of the prolongator smoothing; `omega = 4/3` is the classic.
    pub omega: f64,
}

impl Default for AmgSettings {
    fn default() -> Self {
        AmgSettings {
            coarse_blocks: 100,
            sweeps: 2,
            omega: 4.0 / 3.0,
        }
    }
}

struct Level<const B: usize> {
    a: SymBsr<B>,
    dinv: InverseDiagonal<B>,
    /// The prolongator; the restriction is its transpose, applied without being stored
    /// ([`Bsr::mul_transpose_vec`]).
    p: Bsr<B>,
    /// What [`Amg::rebuild`] keeps: the aggregates, the tentative prolongator (its pattern; the
    /// values are recomputed), the estimate of `rho(D^-1 A)` and the pattern of `A P`.
    aggregates: Aggregates,
    pt: Bsr<B>,
    rho: f64,
    ap: Structure,
    /// When each row's second sweep may follow the first ([`Lag`]), and each row of `A P` the
    /// prolongator's rows.
    lag: Lag,
    /// Where the Galerkin product's blocks go in the coarse matrix ([`galerkin_targets`]).
    targets: Vec<Col>,
}

impl<const B: usize> Level<B> {
    /// The values of this level for the matrix `a` with near-null space `null`, on the kept
    /// structure: the inverse diagonal, the tentative and smoothed prolongators, the restriction,
    /// and the coarse matrix `P^T A P` into `coarse` (which holds its pattern). Returns the coarse
    /// near-null space.
    fn compute(
        &mut self,
        a: &SymBsr<B>,
        null: &[Block<B>],
        omega: f64,
        coarse: &mut SymBsr<B>,
        scratch: &mut GalerkinScratch<B>,
    ) -> Result<Vec<Block<B>>, String> {
        inverse_diagonal(a, &mut self.dinv)?;
        let coarse_null = tentative(&self.aggregates, null, &mut self.pt)?;
        let smoothing = (&self.pt, &self.dinv, omega / self.rho);
        prolongator_and_galerkin(
            a,
            &self.lag,
            smoothing,
            &mut self.p,
            &self.ap,
            &self.targets,
            coarse,
            scratch,
        );
        Ok(coarse_null)
    }
}

/// A smoothed-aggregation hierarchy: apply it with [`Amg::vcycle`].
pub struct Amg<const B: usize> {
    levels: Vec<Level<B>>,
    coarse: nalgebra::Cholesky<f64, nalgebra::Dyn>,
    coarse_a: SymBsr<B>,
    settings: AmgSettings,
    /// One set of vectors per level, reused by every V-cycle.
    work: std::sync::Mutex<Vec<Work>>,
}

impl<const B: usize> Amg<B> {
    /// Builds the hierarchy of `a` with near-null space `null` (per block row, `B` columns).
    /// Errors when a diagonal block or the coarsest matrix is not positive definite.
    pub fn new(a: SymBsr<B>, null: Vec<Block<B>>, settings: AmgSettings) -> Result<Self, String> {
        if settings.sweeps == 0 || !(settings.omega > 0.0 && settings.omega < 2.0) {
            return Err(format!(
                "AMG settings: sweeps must be >= 1 and omega in (0, 2), got {} and {}",
                settings.sweeps, settings.omega
            ));
        }
        if null.len() != a.rows() {
            return Err("AMG: one near-null-space block per row of the matrix".into());
        }
        let mut levels = Vec::new();
        let mut a = a;
        let mut null = null;
        let mut scratch = GalerkinScratch::default();
        while a.rows() > settings.coarse_blocks {
            let (agg, naggs) = aggregate(&a);
            if naggs * 10 > a.rows() * 9 {
                break;
            }
            // The structure: every product's pattern and the damping's rho; then the values.
            let aggregates = Aggregates::new(agg, naggs);
            let pt = aggregates.pattern();
            let full = a.full_structure();
            let p = Structure::product(full.as_ref(), pt.pattern(), pt.cols);
            let p = Bsr::with_pattern(p, pt.cols);
            let (ptr, col, _) = p.transpose_pattern();
            let r = Structure { ptr, col };
            let ap = Structure::product(full.as_ref(), p.pattern(), p.cols);
            drop(full);
            let coarse = Structure::product(r.as_ref(), ap.as_ref(), p.cols);
            let mut coarse = SymBsr::from_pattern(coarse.as_ref())
                .map_err(|e| format!("AMG: the Galerkin product's pattern: {e}"))?;
            let mut dinv = InverseDiagonal::default();
            inverse_diagonal(&a, &mut dinv)?;
            let lag = Lag::new(&a);
            let rho = spectral_radius(&a, &lag, &dinv);
            let targets = galerkin_targets(&p, &ap, &coarse);
            let mut level = Level {
                a: SymBsr::default(),
                dinv,
                p,
                aggregates,
                pt,
                rho,
                ap,
                lag,
                targets,
            };
            null = level.compute(&a, &null, settings.omega, &mut coarse, &mut scratch)?;
            level.a = a;
            levels.push(level);
            a = coarse;
        }
        let coarse = dense_cholesky(&a)?;
        let work = levels
            .iter()
            .map(|l| &l.a)
            .chain(std::iter::once(&a))
            .enumerate()
            .map(|(l, a)| Work::new(B * a.rows(), l == 0 && !levels.is_empty()))
            .collect();
        Ok(Amg {
            levels,
            coarse,
            coarse_a: a,
            settings,
            work: std::sync::Mutex::new(work),
        })
    }

    /// Recomputes the hierarchy for a new matrix `a` with the pattern of the one it was built for,
    /// and a new near-null space: the aggregates, the patterns of every product and the
    /// spectral-radius estimates are kept, so only values are computed (no allocation of the
    /// large products, no power iteration).
    ///
    /// Returns the previous finest matrix (a buffer of the same pattern for the next call). After
    /// an error the hierarchy must not be used.
    pub fn rebuild(&mut self, a: SymBsr<B>, null: Vec<Block<B>>) -> Result<SymBsr<B>, String> {
        if !a.same_pattern(self.matrix()) || null.len() != a.rows() {
            return Err("the matrix pattern differs from the hierarchy's".into());
        }
        self.recompute(a, null)
    }

    /// [`Amg::rebuild`] with the finest matrix's new values written by `fill` into the hierarchy's
    /// own (which `fill` finds holding the previous values; it may also swap in a matrix of the
    /// same pattern). After an error the hierarchy must not be used, but the finest matrix is
    /// still the one `fill` left ([`Amg::into_matrix`]).
    pub fn rebuild_in_place(
        &mut self,
        fill: impl FnOnce(&mut SymBsr<B>),
        null: Vec<Block<B>>,
    ) -> Result<(), String> {
        let fine = self.finest_mut();
        let mut a = std::mem::take(fine);
        fill(&mut a);
        if null.len() != a.rows() {
            *fine = a;
            return Err("one near-null-space block per row of the matrix".into());
        }
        self.recompute(a, null).map(drop)
    }

    fn finest_mut(&mut self) -> &mut SymBsr<B> {
        match self.levels.first_mut() {
            Some(l) => &mut l.a,
            None => &mut self.coarse_a,
        }
    }

    /// The finest matrix, taking the hierarchy apart: after a failed [`Amg::rebuild_in_place`] or
    /// [`Amg::refresh_finest`], the one their `fill` left.
    pub fn into_matrix(mut self) -> SymBsr<B> {
        std::mem::take(self.finest_mut())
    }

    /// Refills the finest matrix by `fill` (as [`Amg::rebuild_in_place`]) and recomputes only its
    /// smoother's inverse diagonal blocks, keeping the prolongators and coarse levels of the
    /// matrix the hierarchy was computed for: for a matrix close to that one, at a small part of a
    /// recomputation's cost. The V-cycle stays symmetric positive definite: it is
    /// `M^-T (M + M^T - A) M^-1 + W B_c W^T`, with `M` the Gauss-Seidel splitting of the current
    /// `A` (`M + M^T - A` its block diagonal), `W = (I - M^-T A) P` and `B_c` the coarse levels'
    /// cycle, positive definite for any positive definite coarse matrices. Without levels (a
    /// matrix solved densely) the dense factor is recomputed. After an error the hierarchy must
    /// not be used.
    pub fn refresh_finest(&mut self, fill: impl FnOnce(&mut SymBsr<B>)) -> Result<(), String> {
        match self.levels.first_mut() {
            Some(l) => {
                fill(&mut l.a);
                inverse_diagonal(&l.a, &mut l.dinv)
            }
            None => {
                fill(&mut self.coarse_a);
                self.coarse = dense_cholesky(&self.coarse_a)?;
                Ok(())
            }
        }
    }

    /// The values of every level for the finest matrix `a` (of the hierarchy's pattern); returns
    /// the previous finest matrix. On an error `a` is the finest matrix.
    fn recompute(&mut self, a: SymBsr<B>, null: Vec<Block<B>>) -> Result<SymBsr<B>, String> {
        let (mut a, mut null) = (a, null);
        let mut given = None;
        let mut scratch = GalerkinScratch::default();
        for l in 0..self.levels.len() {
            let mut next = match self.levels.get_mut(l + 1) {
                Some(below) => std::mem::take(&mut below.a),
                None => std::mem::take(&mut self.coarse_a),
            };
            let lev = &mut self.levels[l];
            let computed = lev.compute(&a, &null, self.settings.omega, &mut next, &mut scratch);
            let previous = std::mem::replace(&mut lev.a, a);
            null = computed?;
            if l == 0 {
                given = Some(previous);
            }
            a = next;
        }
        let coarse = dense_cholesky(&a);
        let previous = std::mem::replace(&mut self.coarse_a, a);
        self.coarse = coarse?;
        Ok(given.unwrap_or(previous))
    }

    /// The finest matrix, the one the hierarchy preconditions.
    pub fn matrix(&self) -> &SymBsr<B> {
        self.levels.first().map_or(&self.coarse_a, |l| &l.a)
    }

    /// Block rows and stored blocks of each level, finest first (the coarsest is solved densely).
    pub fn level_sizes(&self) -> Vec<(usize, usize)> {
        self.levels
            .iter()
            .map(|l| &l.a)
            .chain(std::iter::once(&self.coarse_a))
            .map(|a| (a.rows(), a.nnz_blocks()))
            .collect()
    }

    /// Levels (including the dense coarsest one).
    pub fn num_levels(&self) -> usize {
        self.levels.len() + 1
    }

    /// Stored blocks of all levels over those of the finest (the operator complexity).
    pub fn operator_complexity(&self) -> f64 {
        let fine = self
            .levels
            .first()
            .map_or(self.coarse_a.nnz_blocks(), |l| l.a.nnz_blocks());
        let total: usize = self.levels.iter().map(|l| l.a.nnz_blocks()).sum::<usize>()
            + self.coarse_a.nnz_blocks();
        total as f64 / fine as f64
    }

    /// `x = V(b)`: one symmetric V-cycle from a zero guess. The finest level works in `b` and `x`
    /// themselves (at 10^6 poses two 24 MB copies fewer per cycle).
    pub fn vcycle(&self, b: &[f64], x: &mut [f64]) {
        let solve_coarsest = |x: &mut [f64]| {
            let n = x.len();
            self.coarse
                .solve_mut(&mut nalgebra::DVectorViewMut::from_slice(x, n));
        };
        if self.levels.is_empty() {
            x.copy_from_slice(b);
            return solve_coarsest(x);
        }
        let mut guard = self.work.lock().unwrap_or_else(|e| e.into_inner());
        let work = &mut *guard;
        for (l, lev) in self.levels.iter().enumerate() {
            let (here, below) = work.split_at_mut(l + 1);
            let (b, x, r, u) = here[l].vectors((l == 0).then_some((b, &mut *x)));
            // From x = 0 the first sweep needs only the lower triangle (the rest multiplies zeros).
            // Two sweeps run in one pass, the first leaving the rows' upper parts for the second;
            // with more, the later ones read whole rows. The last also returns the residual.
            let sweeps = self.settings.sweeps;
            if sweeps == 2 {
                forward_sweep_pair(&lev.a, &lev.lag, &lev.dinv, b, x, u, r);
            } else {
                let mut upper = Upper::Zero;
                for k in 1..sweeps {
                    if k == 1 {
                        lower_sweep_from_zero(&lev.a.lower, &lev.dinv, b, x, None);
                    } else {
                        gauss_seidel(&lev.a, &lev.dinv, b, x, Sweep::Forward);
                    }
                    upper = Upper::Mirrors;
                }
                forward_sweep_with_residual(&lev.a, &lev.dinv, b, x, r, upper);
            }
            lev.p.mul_transpose_vec(r, &mut below[0].b);
        }
        let last = work.last_mut().expect("one work set per level");
        last.x.copy_from_slice(&last.b);
        solve_coarsest(&mut last.x);
        for (l, lev) in self.levels.iter().enumerate().rev() {
            let (here, below) = work.split_at_mut(l + 1);
            let (b, x, r, u) = here[l].vectors((l == 0).then_some((b, &mut *x)));
            lev.p.mul_vec_add(&below[0].x, x);
            // `r` is free again: the backward sweeps' accumulator (and `u` the second's in a pair).
            r.iter_mut().for_each(|v| *v = 0.0);
            if self.settings.sweeps == 2 {
                backward_sweep_pair(&lev.a.lower, &lev.lag, &lev.dinv, b, x, r, u);
            } else {
                for _ in 0..self.settings.sweeps {
                    backward_sweep(&lev.a.lower, &lev.dinv, b, x, r);
                }
            }
        }
    }
}

/// Why [`pcg`] stopped short.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CgError {
    /// The matrix or the preconditioner is not positive definite along the search direction of
    /// this step (`x` holds the previous iterate).
    Indefinite(usize),
    /// `max_iter` steps did not reach the tolerance (`x` holds the last iterate).
    NotConverged(usize),
}

impl std::fmt::Display for CgError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CgError::Indefinite(k) => {
                write!(f, "CG: the matrix is not positive definite (step {k})")
            }
            CgError::NotConverged(k) => write!(f, "CG did not reach its tolerance in {k} steps"),
        }
    }
}

impl std::error::Error for CgError {}

/// Preconditioned conjugate gradients on the SPD system `a x = b` from `x = 0`, until
/// `||b - a x|| <= rel_tol ||b||`; returns the iterations. Every iterate decreases
/// `1/2 x^T a x - b^T x`, so on [`CgError::NotConverged`] `x` is still a descent step. On return
/// `r` (of `b`'s length) holds the recurred residual `b - a x` of the last iterate, so that
/// `x^T a x = x^T (b - r)` needs no product with `a`.
pub fn pcg<const B: usize>(
    a: &SymBsr<B>,
    precondition: impl Fn(&[f64], &mut [f64]),
    b: &[f64],
    x: &mut [f64],
    r: &mut [f64],
    rel_tol: f64,
    max_iter: usize,
) -> Result<usize, CgError> {
    let n = b.len();
    let dot = |x: &[f64], y: &[f64]| x.iter().zip(y).map(|(p, q)| p * q).sum::<f64>();
    x.iter_mut().for_each(|v| *v = 0.0);
    let target = rel_tol * dot(b, b).sqrt();
    r.copy_from_slice(b);
    let (mut z, mut q) = (vec![0.0; n], vec![0.0; n]);
    if dot(r, r).sqrt() <= target {
        return Ok(0);
    }
    precondition(r, &mut z);
    let mut p = z.clone();
    let mut rz = dot(r, &z);
    for k in 1..=max_iter {
        // `q = A p` and `p . q` in one pass, then `x`, `r` and `r . r` in another (the sums in
        // the order of separate loops).
        let pq = a.mul_vec_dot(&p, &mut q);
        if !(pq > 0.0 && rz > 0.0 && pq.is_finite()) {
            return Err(CgError::Indefinite(k));
        }
        let alpha = rz / pq;
        let mut rr = -0.0;
        for ((x, r), (p, q)) in x.iter_mut().zip(r.iter_mut()).zip(p.iter().zip(&q)) {
            *x += alpha * p;
            *r -= alpha * q;
            rr += *r * *r;
        }
        if f64::sqrt(rr) <= target {
            return Ok(k);
        }
        precondition(r, &mut z);
        let rz_new = dot(r, &z);
        let beta = rz_new / rz;
        p.iter_mut().zip(&z).for_each(|(p, z)| *p = z + beta * *p);
        rz = rz_new;
    }
    Err(CgError::NotConverged(max_iter))
}

/// Vectors of one level of a V-cycle: right-hand side, iterate, residual and the rows' parts right
/// of the diagonal ([`Upper::Products`]; the finest level's right-hand side and iterate are the
/// caller's, and left empty here).
struct Work {
    b: Vec<f64>,
    x: Vec<f64>,
    r: Vec<f64>,
    upper: Vec<f64>,
}

impl Work {
    fn new(n: usize, finest: bool) -> Self {
        let own = if finest { 0 } else { n };
        Work {
            b: vec![0.0; own],
            x: vec![0.0; own],
            r: vec![0.0; n],
            upper: vec![0.0; n],
        }
    }

    /// This level's right-hand side, iterate, residual and upper parts; at the finest level
    /// `caller`'s `b` and `x`.
    fn vectors<'a>(
        &'a mut self,
        caller: Option<(&'a [f64], &'a mut [f64])>,
    ) -> (&'a [f64], &'a mut [f64], &'a mut [f64], &'a mut [f64]) {
        match caller {
            Some((b, x)) => (b, x, &mut self.r, &mut self.upper),
            None => (&self.b, &mut self.x, &mut self.r, &mut self.upper),
        }
    }
}

/// The inverses of the diagonal blocks, into `out` (its allocation is reused).
fn inverse_diagonal<const B: usize>(
    a: &SymBsr<B>,
    out: &mut InverseDiagonal<B>,
) -> Result<(), String> {
    out.packed.clear();
    for d in &a.diag {
        out.push(&spd_inverse(d).ok_or("a diagonal block is not positive definite")?);
    }
    Ok(())
}

/// The smoother's inverse diagonal blocks, each stored by its lower triangle column by column:
/// every sweep reads them, and at `B = 3` six values instead of nine are a third less of that
/// traffic (at 10^6 poses 24 MB per read, four reads per V-cycle). The inverse of a symmetric block
/// is symmetric up to rounding (nalgebra's closed form up to 3x3 bit for bit, every cofactor
/// pair being the same products): the upper triangle is read as the lower's mirror.
#[derive(Clone, Debug, Default)]
struct InverseDiagonal<const B: usize> {
    packed: Vec<f64>,
}

impl<const B: usize> InverseDiagonal<B> {
    const LEN: usize = B * (B + 1) / 2;

    /// The position of entry `(r, c)`, `r >= c`, in a block's packed lower triangle.
    #[inline(always)]
    const fn index(r: usize, c: usize) -> usize {
        c * B - (c * c - c) / 2 + (r - c)
    }

    fn push(&mut self, m: &Block<B>) {
        for c in 0..B {
            self.packed.extend((c..B).map(|r| m[(r, c)]));
        }
    }

    #[cfg(test)]
    fn len(&self) -> usize {
        self.packed.len() / Self::LEN
    }

    #[inline(always)]
    fn entries(&self, i: usize) -> &[f64] {
        &self.packed[Self::LEN * i..Self::LEN * (i + 1)]
    }

    /// Block `i`, both triangles.
    fn block(&self, i: usize) -> Block<B> {
        let p = self.entries(i);
        Block::<B>::from_fn(|r, c| p[Self::index(r.max(c), r.min(c))])
    }

    /// `D_i^-1 s`, column by column as [`mul_add`] into zeros.
    #[inline(always)]
    fn apply(&self, i: usize, s: &[f64; B]) -> [f64; B] {
        let p = self.entries(i);
        let mut y = [0.0; B];
        for (c, &sc) in s.iter().enumerate() {
            for (r, yr) in y.iter_mut().enumerate() {
                *yr += p[Self::index(r.max(c), r.min(c))] * sc;
            }
        }
        y
    }

    /// Asks for block `i`'s cache lines (see [`prefetch`]).
    #[inline(always)]
    fn prefetch(&self, i: usize) {
        prefetch(self.entries(i));
    }
}

/// The inverse of a symmetric block, `None` unless it is positive definite. Up to 3x3: Sylvester's
/// criterion (every leading minor positive) and nalgebra's closed-form inverse, 10x faster than the
/// Cholesky factor's inverse (15 against 150 ns per 3x3 block), which larger blocks use. At 10^6
/// poses the hierarchy inverts 1.1e6 blocks per recomputation.
fn spd_inverse<const B: usize>(m: &Block<B>) -> Option<Block<B>> {
    if B <= 3 {
        let definite = (1..=B).all(|k| m.view((0, 0), (k, k)).determinant() > 0.0);
        definite.then(|| m.try_inverse()).flatten()
    } else {
        m.cholesky().map(|c| c.inverse())
    }
}

/// The dense Cholesky factorization of a (small) block matrix.
fn dense_cholesky<const B: usize>(
    a: &SymBsr<B>,
) -> Result<nalgebra::Cholesky<f64, nalgebra::Dyn>, String> {
    let n = B * a.rows();
    let mut dense = DMatrix::<f64>::zeros(n, n);
    for i in 0..a.rows() {
        a.for_each_in_row(i, |j, m| {
            dense.view_mut((B * i, B * j), (B, B)).copy_from(m)
        });
    }
    dense
        .cholesky()
        .ok_or_else(|| "the coarsest matrix is not positive definite".to_string())
}

/// A block Gauss-Seidel sweep's direction.
#[derive(Clone, Copy, PartialEq)]
enum Sweep {
    Forward,
    /// Forward from `x = 0`: the blocks right of the diagonal multiply zeros and are skipped (the
    /// same result, reading half the matrix). Rows are sorted by column.
    FromZero,
    /// The reference the backward triangle sweeps are tested against.
    #[cfg_attr(not(test), allow(dead_code))]
    Backward,
}

/// Where a forward sweep finds the part of each row right of the diagonal, `sum_(j > i) A_ij x_j`
/// at the iterate it starts from.
#[derive(Clone, Copy)]
enum Upper<'a> {
    /// The sweep starts from `x = 0`: the part is zero, nothing is read.
    Zero,
    /// Read from the mirror blocks (gathered through the transposed index).
    Mirrors,
    /// Given, as left by [`lower_sweep_from_zero`]: no block right of the diagonal is read.
    Products(&'a [f64]),
}

/// Block `i` of one Gauss-Seidel step, `D_i^-1 (b_i - sum_(j != i) A_ij x_j)`, the part right of
/// the diagonal from `upper` (rows are sorted by column).
#[inline(always)]
fn relax_row<const B: usize>(
    a: &SymBsr<B>,
    dinv: &InverseDiagonal<B>,
    b: &[f64],
    x: &[f64],
    i: usize,
    upper: Upper,
) -> [f64; B] {
    let mut s = [0.0; B];
    s.copy_from_slice(&b[B * i..B * i + B]);
    for (j, m) in a.lower.row(i) {
        mul_add(&mut s, m, &x[B * j..B * j + B], -1.0);
    }
    match upper {
        Upper::Zero => {}
        Upper::Mirrors => {
            a.for_each_upper(i, |j, m| mul_add(&mut s, m, &x[B * j..B * j + B], -1.0));
        }
        Upper::Products(u) => {
            for c in 0..B {
                s[c] -= u[B * i + c];
            }
        }
    }
    dinv.apply(i, &s)
}

/// One block Gauss-Seidel sweep on `A x = b`, reading whole rows (the V-cycle's from a third sweep
/// per side on, and the reference its triangle sweeps are tested against).
fn gauss_seidel<const B: usize>(
    a: &SymBsr<B>,
    dinv: &InverseDiagonal<B>,
    b: &[f64],
    x: &mut [f64],
    sweep: Sweep,
) {
    let upper = if sweep == Sweep::FromZero {
        Upper::Zero
    } else {
        Upper::Mirrors
    };
    let mut visit = |i: usize| {
        let y = relax_row(a, dinv, b, x, i, upper);
        x[B * i..B * i + B].copy_from_slice(&y);
    };
    match sweep {
        Sweep::Backward => (0..a.rows()).rev().for_each(&mut visit),
        Sweep::Forward | Sweep::FromZero => (0..a.rows()).for_each(&mut visit),
    }
}

/// A forward block Gauss-Seidel sweep from `x = 0`: row `i` reads only its blocks left of the
/// diagonal, from the strict lower triangle `l`. With `upper`, it also leaves there the part right
/// of the diagonal of every row at its result, `sum_(j > i) A_ij x_j`, for the next forward sweep
/// ([`Upper::Products`]): each row pushes `l_ij^T x_i` (the mirror block `A_ji`) to the earlier
/// rows `j` through its own blocks, so the next sweep gathers no mirror block (at 10^6 poses
/// 160 MB of scattered reads per V-cycle, for 72 MB of the vector's traffic).
fn lower_sweep_from_zero<const B: usize>(
    l: &Bsr<B>,
    dinv: &InverseDiagonal<B>,
    b: &[f64],
    x: &mut [f64],
    mut upper: Option<&mut [f64]>,
) {
    for i in 0..l.rows {
        sweep_row_from_zero(l, dinv, b, x, i, upper.as_deref_mut());
    }
}

/// Row `i` of [`lower_sweep_from_zero`].
#[inline(always)]
fn sweep_row_from_zero<const B: usize>(
    l: &Bsr<B>,
    dinv: &InverseDiagonal<B>,
    b: &[f64],
    x: &mut [f64],
    i: usize,
    upper: Option<&mut [f64]>,
) {
    let mut s = [0.0; B];
    s.copy_from_slice(&b[B * i..B * i + B]);
    for (j, m) in l.row(i) {
        mul_add(&mut s, m, &x[B * j..B * j + B], -1.0);
    }
    let y = dinv.apply(i, &s);
    x[B * i..B * i + B].copy_from_slice(&y);
    if let Some(u) = upper {
        // Only later rows add to row i's part.
        u[B * i..B * i + B].fill(0.0);
        for (j, m) in l.row(i) {
            mul_add_transpose(&mut u[B * j..B * j + B], m, &y, 1.0);
        }
    }
}

/// When the second of two sweeps in one pass may visit each row ([`forward_sweep_pair`],
/// [`backward_sweep_pair`]): once the first has visited every row the second's step there reads.
/// Forward, row `k` needs the first sweep past its last column; backward, past its first. Each row
/// then waits on the matrix's bandwidth: at 10^6 poses in bandwidth order at most 1,829 rows
/// (level 1: 1,681), so the second sweep finds the rows the first just read in cache, and a pair
/// of sweeps reads the matrix once.
#[derive(Clone, Debug, Default)]
struct Lag {
    /// Per row `k`, the last row the forward pair's first sweep must have visited before the second
    /// visits `k`: the largest column in rows `0..=k` (a running maximum, as the second sweep
    /// visits rows in order).
    forward: Vec<Col>,
    /// Per row `k`, the row down to which the backward pair's first sweep must have visited: the
    /// smallest column in rows `k..`.
    backward: Vec<Col>,
}

impl Lag {
    fn new<const B: usize>(a: &SymBsr<B>) -> Self {
        let n = a.rows();
        let (mut forward, mut backward) = (vec![0; n], vec![0; n]);
        let mut reach = 0;
        for (k, f) in forward.iter_mut().enumerate() {
            reach = a.row_columns(k).fold(reach, usize::max);
            *f = col_index(reach);
        }
        let mut low = n;
        for (k, b) in backward.iter_mut().enumerate().rev() {
            low = a.row_columns(k).fold(low, usize::min);
            *b = col_index(low);
        }
        Lag { forward, backward }
    }
}

/// Two forward sweeps from `x = 0`, the second returning the residual ([`lower_sweep_from_zero`]
/// leaving the upper parts in `u`, then [`forward_sweep_with_residual`] with [`Upper::Products`]),
/// in one pass: the second visits each row as soon as the first has visited all the rows whose
/// values it reads ([`Lag`]). Bit for bit the two sweeps one after the other: the first reads
/// `x_j` only of rows whose second visit is still to come (they are its rows' neighbours), and the
/// second the first's `u_k` once every row adding to it has been visited.
fn forward_sweep_pair<const B: usize>(
    a: &SymBsr<B>,
    lag: &Lag,
    dinv: &InverseDiagonal<B>,
    b: &[f64],
    x: &mut [f64],
    u: &mut [f64],
    r: &mut [f64],
) {
    let n = a.rows();
    let mut k = 0;
    for i in 0..n {
        sweep_row_from_zero(&a.lower, dinv, b, x, i, Some(&mut *u));
        while k < n && lag.forward[k] as usize <= i {
            residual_sweep_row(a, dinv, b, x, r, k, Upper::Products(u));
            k += 1;
        }
    }
}

/// Two [`backward_sweep`]s in one pass, as [`forward_sweep_pair`]: the second, with its own
/// accumulator `acc2` (any values on entry, all zero on return; the first clears each row's
/// entry before the second can push to it), visits each row once the first has visited every row
/// left of it in its pattern. Bit for bit the two sweeps one after the other.
fn backward_sweep_pair<const B: usize>(
    l: &Bsr<B>,
    lag: &Lag,
    dinv: &InverseDiagonal<B>,
    b: &[f64],
    x: &mut [f64],
    acc: &mut [f64],
    acc2: &mut [f64],
) {
    let n = l.rows;
    let mut k = n;
    for i in (0..n).rev() {
        // Only the first sweep prefetches: the second finds its rows in cache.
        prefetch_backward(l, dinv, i);
        backward_row(l, dinv, b, x, acc, i);
        acc2[B * i..B * i + B].fill(0.0);
        while k > 0 && lag.backward[k - 1] as usize >= i {
            k -= 1;
            backward_row(l, dinv, b, x, acc2, k);
        }
    }
}

/// One backward block Gauss-Seidel sweep of the symmetric `A` that reads only its strict lower
/// triangle `l`. Row `i` pulls the not yet relaxed `x_j`, `j < i`, through its own blocks, and
/// takes the relaxed ones from `acc`, into which every relaxed row pushes `l_ij^T x_i` (the mirror
/// block `A_ji`): half the matrix traffic of a sweep over whole rows, the same iterate up to
/// rounding. `acc` is workspace, all zero on entry; each row clears its entries once it has read
/// them (no row pushes to it after its visit), so `acc` is all zero again on return and the next
/// sweep needs no pass to clear it.
fn backward_sweep<const B: usize>(
    l: &Bsr<B>,
    dinv: &InverseDiagonal<B>,
    b: &[f64],
    x: &mut [f64],
    acc: &mut [f64],
) {
    for i in (0..l.rows).rev() {
        prefetch_backward(l, dinv, i);
        backward_row(l, dinv, b, x, acc, i);
    }
}

/// Prefetches what a descending sweep at row `i` reads `PREFETCH_AHEAD` rows later.
#[inline(always)]
fn prefetch_backward<const B: usize>(l: &Bsr<B>, dinv: &InverseDiagonal<B>, i: usize) {
    if let Some(ahead) = i.checked_sub(PREFETCH_AHEAD) {
        l.prefetch_row(ahead);
        dinv.prefetch(ahead);
    }
}

/// Row `i` of [`backward_sweep`].
#[inline(always)]
fn backward_row<const B: usize>(
    l: &Bsr<B>,
    dinv: &InverseDiagonal<B>,
    b: &[f64],
    x: &mut [f64],
    acc: &mut [f64],
    i: usize,
) {
    let mut s = [0.0; B];
    for c in 0..B {
        s[c] = b[B * i + c] - std::mem::take(&mut acc[B * i + c]);
    }
    for (j, m) in l.row(i) {
        mul_add(&mut s, m, &x[B * j..B * j + B], -1.0);
    }
    let y = dinv.apply(i, &s);
    x[B * i..B * i + B].copy_from_slice(&y);
    for (j, m) in l.row(i) {
        mul_add_transpose(&mut acc[B * j..B * j + B], m, &y, 1.0);
    }
}

/// A forward sweep that also returns the residual `r = b - A x` of its result without another pass
/// over `A`, which must be exactly symmetric (as every level is): once row `i` moves `x_i` by `d_i`,
/// the residuals of the rows `j < i`, which saw the old `x_i`, change by `-A_ji d_i = -A_ij^T d_i`,
/// read from row `i`'s blocks left of the diagonal. Row `i`'s own residual starts at
/// `s_i - A_ii x_i = 0`, `s_i` being what the step solved against: it is taken as zero (its
/// rounding is not worth reading the diagonal blocks, 72 MB at 10^6 poses). With [`Upper::Zero`]
/// the sweep starts from `x = 0`, whatever `x` holds.
fn forward_sweep_with_residual<const B: usize>(
    a: &SymBsr<B>,
    dinv: &InverseDiagonal<B>,
    b: &[f64],
    x: &mut [f64],
    r: &mut [f64],
    upper: Upper,
) {
    for i in 0..a.rows() {
        if let Upper::Mirrors = upper {
            a.prefetch_mirrors(i + PREFETCH_AHEAD);
        }
        residual_sweep_row(a, dinv, b, x, r, i, upper);
    }
}

/// Row `i` of [`forward_sweep_with_residual`].
#[inline(always)]
fn residual_sweep_row<const B: usize>(
    a: &SymBsr<B>,
    dinv: &InverseDiagonal<B>,
    b: &[f64],
    x: &mut [f64],
    r: &mut [f64],
    i: usize,
    upper: Upper,
) {
    let y = relax_row(a, dinv, b, x, i, upper);
    let mut d = y;
    if !matches!(upper, Upper::Zero) {
        for c in 0..B {
            d[c] -= x[B * i + c];
        }
    }
    x[B * i..B * i + B].copy_from_slice(&y);
    for (j, m) in a.lower.row(i) {
        mul_add_transpose(&mut r[B * j..B * j + B], m, &d, -1.0);
    }
    r[B * i..B * i + B].fill(0.0);
}

/// Greedy aggregation of the block graph (Vanek et al.'s three passes; every connection counts as
/// strong): roots whose neighbours are all free take them; the rest join a neighbouring aggregate;
/// leftovers form aggregates with their free neighbours. Roots are tried by decreasing degree (ties
/// in row order), so each covers as many rows as it can; the aggregates are then numbered in the
/// order of their first row, so the coarse levels keep the fine level's locality. On the 10^5-pose
/// city level 1 has 12,509 rows and 3.0e5 blocks instead of 18,729 and 5.9e5 in row order (45 tCG
/// steps instead of 42, solve 3.9-4.1 s instead of 5.2-5.4 s); at 10^6 126,573 rows and 3.0e6
/// blocks instead of 188,763 and 5.9e6 (solve 87.5 -> 73.6 s).
fn aggregate<const B: usize>(a: &SymBsr<B>) -> (Vec<usize>, usize) {
    const FREE: usize = usize::MAX;
    let n = a.rows();
    let mut agg = vec![FREE; n];
    let mut count = 0;
    let mut by_degree: Vec<usize> = (0..n).collect();
    by_degree.sort_by_key(|&i| std::cmp::Reverse(a.row_len(i)));
    for i in by_degree {
        if agg[i] == FREE && a.row_columns(i).all(|j| agg[j] == FREE) {
            for j in a.row_columns(i) {
                agg[j] = count;
            }
            agg[i] = count;
            count += 1;
        }
    }
    let first = agg.clone();
    for (i, g) in agg.iter_mut().enumerate() {
        if *g == FREE
            && let Some(j) = a.row_columns(i).find(|&j| first[j] != FREE)
        {
            *g = first[j];
        }
    }
    for i in 0..n {
        if agg[i] == FREE {
            agg[i] = count;
            for j in a.row_columns(i) {
                if agg[j] == FREE {
                    agg[j] = count;
                }
            }
            count += 1;
        }
    }
    let mut label = vec![FREE; count];
    let mut next = 0;
    for g in agg.iter_mut() {
        if label[*g] == FREE {
            label[*g] = next;
            next += 1;
        }
        *g = label[*g];
    }
    (agg, count)
}

/// The tentative prolongator and the coarse near-null space: per aggregate, the thin QR of its
/// members' stacked near-null blocks, `N_g = Q_g R_g`; `Q_g`'s blocks become the prolongator's and
/// `R_g` the coarse near-null block. Classical Gram-Schmidt applied twice ("twice is enough":
/// orthogonal to working precision, as Householder's) in place on the blocks, with no allocation
/// per aggregate (a `DMatrix` QR per aggregate took 16 ms of a 10^5-pose recomputation; this 8).
fn tentative<const B: usize>(
    aggregates: &Aggregates,
    null: &[Block<B>],
    pt: &mut Bsr<B>,
) -> Result<Vec<Block<B>>, String> {
    pt.val.copy_from_slice(null);
    let mut coarse = Vec::with_capacity(aggregates.count());
    for g in 0..aggregates.count() {
        let m = aggregates.members(g);
        let mut r = Block::<B>::zeros();
        // Column c of the stacked matrix is column c of every member block.
        let dot = |pt: &Bsr<B>, a: usize, b: usize| -> f64 {
            m.iter()
                .map(|&i| pt.val[i].column(a).dot(&pt.val[i].column(b)))
                .sum()
        };
        for c in 0..B {
            for _ in 0..2 {
                for p in 0..c {
                    let h = dot(pt, p, c);
                    r[(p, c)] += h;
                    for &i in m {
                        let qp = pt.val[i].column(p).into_owned();
                        let mut col = pt.val[i].column_mut(c);
                        col -= h * qp;
                    }
                }
            }
            let norm = dot(pt, c, c).sqrt();
            // Relative to the column's size before orthogonalization: a dependent column leaves
            // rounding-level noise.
            let scale = m
                .iter()
                .map(|&i| null[i].column(c).norm_squared())
                .sum::<f64>()
                .sqrt();
            if norm.is_nan() || norm <= 1e-12 * scale {
                return Err("the near-null space is rank deficient on an aggregate".into());
            }
            r[(c, c)] = norm;
            for &i in m {
                let mut col = pt.val[i].column_mut(c);
                col /= norm;
            }
        }
        coarse.push(r);
    }
    Ok(coarse)
}

/// The aggregate of each block row, and the members of each aggregate (a counting sort).
struct Aggregates {
    agg: Vec<usize>,
    start: Vec<usize>,
    members: Vec<usize>,
}

impl Aggregates {
    fn new(agg: Vec<usize>, count: usize) -> Self {
        let mut start = vec![0usize; count + 1];
        for &g in &agg {
            start[g + 1] += 1;
        }
        for g in 0..count {
            start[g + 1] += start[g];
        }
        let mut next = start.clone();
        let mut members = vec![0usize; agg.len()];
        for (i, &g) in agg.iter().enumerate() {
            members[next[g]] = i;
            next[g] += 1;
        }
        Aggregates {
            agg,
            start,
            members,
        }
    }

    fn count(&self) -> usize {
        self.start.len() - 1
    }

    fn members(&self, g: usize) -> &[usize] {
        &self.members[self.start[g]..self.start[g + 1]]
    }

    /// The pattern of a tentative prolongator: one block per row, in its aggregate's column.
    fn pattern<const B: usize>(&self) -> Bsr<B> {
        Bsr {
            rows: self.agg.len(),
            cols: self.count(),
            ptr: (0..=self.agg.len()).collect(),
            col: self.agg.iter().map(|&g| col_index(g)).collect(),
            val: vec![Block::<B>::zeros(); self.agg.len()],
        }
    }
}

/// An estimate of the spectral radius of `D^-1 A` by power iteration, from above by a margin.
fn spectral_radius<const B: usize>(a: &SymBsr<B>, lag: &Lag, dinv: &InverseDiagonal<B>) -> f64 {
    let n = B * a.rows();
    let mut v: Vec<f64> = (0..n)
        .map(|k| 1.0 + ((k * 7919) % 13) as f64 / 13.0)
        .collect();
    let (mut w, mut sums) = (vec![0.0; n], vec![0.0; n]);
    let mut lambda = 1.0;
    // `||v||`; after the first step the norm of the last product, summed in its pass.
    let mut norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    for _ in 0..15 {
        if !(norm > 0.0 && norm.is_finite()) {
            break;
        }
        v.iter_mut().for_each(|x| *x /= norm);
        lambda = f64::sqrt(scaled_product(a, lag, dinv, &v, &mut sums, &mut w));
        norm = lambda;
        std::mem::swap(&mut v, &mut w);
    }
    // Power iteration approaches rho from below; the margin keeps the smoother's damping safe.
    if lambda.is_finite() && lambda > 0.0 {
        1.1 * lambda
    } else {
        1.0
    }
}

/// `w = D^-1 A v`, returning `||w||^2` (the squares summed in row order), in one pass over the
/// lower triangle (`sums` is scratch): row `i` sums its blocks left of and on the diagonal and
/// pushes the mirror terms `A_ji v_i = A_ij^T v_i` to the earlier rows `j`, each of which is
/// finished once every row pushing to it has passed ([`Lag`]). Bit for bit the row-by-row product
/// [`SymBsr::row_product`], which gathers the mirror blocks: the same terms in the same order. At
/// 10^6 poses the first build's 15 products take 0.68 s on the finest level and 0.31 s on level 1,
/// against about 1.04 s and 0.39 s that way.
fn scaled_product<const B: usize>(
    a: &SymBsr<B>,
    lag: &Lag,
    dinv: &InverseDiagonal<B>,
    v: &[f64],
    sums: &mut [f64],
    w: &mut [f64],
) -> f64 {
    let (n, mut k, mut sq) = (a.rows(), 0, -0.0);
    for i in 0..n {
        let vi: [f64; B] = std::array::from_fn(|c| v[B * i + c]);
        let mut own = [0.0; B];
        for (j, m) in a.lower.row(i) {
            mul_add(&mut own, m, &v[B * j..B * j + B], 1.0);
        }
        mul_add(&mut own, &a.diag[i], &vi, 1.0);
        sums[B * i..B * i + B].copy_from_slice(&own);
        for (j, m) in a.lower.row(i) {
            // The mirror block as `row_product` applies it (`SymBsr::for_each_upper`).
            let s: &mut [f64; B] = (&mut sums[B * j..B * j + B])
                .try_into()
                .expect("B values per row");
            mul_add(s, &m.transpose(), &vi, 1.0);
        }
        while k < n && lag.forward[k] as usize <= i {
            let y = dinv.block(k) * BlockVector::<B>::from_column_slice(&sums[B * k..B * k + B]);
            set::<B>(w, k, &y);
            sq = y.iter().fold(sq, |s, x| s + x * x);
            k += 1;
        }
    }
    sq
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;
    use rand::rngs::StdRng;
    use rand::{RngExt, SeedableRng};

    fn dense_rows(a: &impl BlockRows<3>, cols: usize) -> DMatrix<f64> {
        let mut d = DMatrix::zeros(3 * a.num_rows(), 3 * cols);
        for i in 0..a.num_rows() {
            a.visit_row(i, |j, m| {
                let mut v = d.view_mut((3 * i, 3 * j), (3, 3));
                v += m;
            });
        }
        d
    }

    fn dense(a: &Bsr<3>) -> DMatrix<f64> {
        dense_rows(a, a.cols)
    }

    fn dense_sym(a: &SymBsr<3>) -> DMatrix<f64> {
        dense_rows(a, a.rows())
    }

    /// `a` with each diagonal block scaled by `diag(i)` and each strict-lower block `(i, j)` by
    /// `off(i, j)` (its mirror with it).
    fn scaled(
        a: &SymBsr<3>,
        diag: impl Fn(usize) -> f64,
        off: impl Fn(usize, usize) -> f64,
    ) -> SymBsr<3> {
        let mut s = a.clone();
        for i in 0..s.rows() {
            s.diag[i] *= diag(i);
            for k in s.lower.ptr[i]..s.lower.ptr[i + 1] {
                s.lower.val[k] *= off(i, s.lower.col[k] as usize);
            }
        }
        s
    }

    /// Whether two matrices of one pattern hold the same values bit for bit.
    fn same_values(a: &SymBsr<3>, b: &SymBsr<3>) -> bool {
        a.diag == b.diag && a.lower.val == b.lower.val
    }

    fn random_block(rng: &mut StdRng) -> Matrix3<f64> {
        Matrix3::from_fn(|_, _| rng.random_range(-1.0..1.0))
    }

    /// `spd_inverse` against the Cholesky factor's inverse on SPD blocks of 1x1 to 4x4 (4x4 takes
    /// the Cholesky path itself) with diagonal scales from 1 to 1e8, and `None` for indefinite and
    /// exactly singular blocks.
    fn check_spd_inverse<const B: usize>(rng: &mut StdRng) {
        type M<const B: usize> = nalgebra::SMatrix<f64, B, B>;
        for trial in 0..200 {
            let a = M::<B>::from_fn(|_, _| rng.random_range(-1.0..1.0));
            let scale = M::<B>::from_fn(|r, c| {
                if r == c {
                    10f64.powi(8 * r as i32 / B as i32)
                } else {
                    0.0
                }
            });
            let m = scale * (a * a.transpose() + M::<B>::identity() * 1e-3) * scale;
            let inv = spd_inverse(&m).expect("an SPD block");
            let reference = m.cholesky().unwrap().inverse();
            assert!(
                (inv - reference).norm() <= 1e-6 * reference.norm(),
                "trial {trial}"
            );
            // Indefinite: one negative eigenvalue.
            let mut d = M::<B>::identity();
            d[(B - 1, B - 1)] = -1.0;
            assert!(
                spd_inverse(&(a * d * a.transpose())).is_none(),
                "trial {trial}"
            );
            // Singular: the last row and column zero.
            let mut z = m;
            z.row_mut(B - 1).fill(0.0);
            z.column_mut(B - 1).fill(0.0);
            assert!(spd_inverse(&z).is_none(), "trial {trial}");
        }
    }

    #[test]
    fn the_packed_inverse_diagonal_is_the_inverses_and_applies_them_as_the_full_blocks() {
        // The closed-form inverse of an exactly symmetric block is exactly symmetric, so the packed
        // lower triangle is the whole inverse, and `apply` is the full block's product bit for bit.
        let mut rng = StdRng::seed_from_u64(21);
        let a = grid(6, &mut rng);
        let mut d = InverseDiagonal::default();
        inverse_diagonal(&a, &mut d).unwrap();
        assert_eq!(d.len(), a.rows());
        for (i, m) in a.diag.iter().enumerate() {
            let sym = 0.5 * (m + m.transpose());
            let inv = spd_inverse(&sym).unwrap();
            assert_eq!(inv, inv.transpose(), "block {i}");
            let mut one = InverseDiagonal::default();
            one.push(&inv);
            assert_eq!(one.block(0), inv);
            let s = [
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                0.3,
            ];
            let mut y = [0.0; 3];
            mul_add(&mut y, &inv, &s, 1.0);
            assert_eq!(one.apply(0, &s), y);
            // And the grid's own blocks: within rounding of their inverses.
            let err = (d.block(i) * m - Matrix3::identity()).abs().max();
            assert!(err < 1e-12, "block {i}: {err}");
        }
        assert_eq!(InverseDiagonal::<3>::index(2, 2), 5);
        assert_eq!(InverseDiagonal::<2>::index(1, 0), 1);
    }

    #[test]
    fn spd_inverse_agrees_with_cholesky_and_rejects_indefinite_blocks() {
        let mut rng = StdRng::seed_from_u64(5);
        check_spd_inverse::<1>(&mut rng);
        check_spd_inverse::<2>(&mut rng);
        check_spd_inverse::<3>(&mut rng);
        check_spd_inverse::<4>(&mut rng);
    }

    /// A `side x side` grid of poses with 3x3 SPD edge weights, connected like a Laplacian
    /// (`W` on both diagonals, `-W` off the diagonal) and pinned at block 0: SPD, and the
    /// block-constant vectors span its near-null space.
    fn grid(side: usize, rng: &mut StdRng) -> SymBsr<3> {
        let n = side * side;
        let mut diag = vec![Matrix3::zeros(); n];
        let mut off = Vec::new();
        for r in 0..side {
            for c in 0..side {
                let i = r * side + c;
                for j in [
                    (c + 1 < side).then(|| i + 1),
                    (r + 1 < side).then(|| i + side),
                ]
                .into_iter()
                .flatten()
                {
                    let l = random_block(rng);
                    let w = l * l.transpose() + Matrix3::identity();
                    diag[i] += w;
                    diag[j] += w;
                    off.push((i, j, -w));
                }
            }
        }
        diag[0] += Matrix3::identity();
        SymBsr::symmetric(&diag, &off)
    }

    /// [`grid`] from a seed, with its inverse diagonal blocks (the smoother's).
    fn grid_and_inverse_diagonal(side: usize, seed: u64) -> (SymBsr<3>, InverseDiagonal<3>) {
        let a = grid(side, &mut StdRng::seed_from_u64(seed));
        let mut dinv = InverseDiagonal::default();
        inverse_diagonal(&a, &mut dinv).unwrap();
        (a, dinv)
    }

    #[test]
    fn block_products_match_dense_ones() {
        let mut rng = StdRng::seed_from_u64(1);
        let mut sparse = |rows: usize, cols: usize| {
            let t = (0..3 * rows)
                .map(|_| {
                    let (i, j) = (rng.random_range(0..rows), rng.random_range(0..cols));
                    (i, j, random_block(&mut rng))
                })
                .collect();
            Bsr::from_triplets(rows, cols, t)
        };
        let (a, b) = (sparse(7, 5), sparse(5, 4));
        let err = |x: DMatrix<f64>, y: DMatrix<f64>| (x - y).abs().max();
        assert!(err(dense(&a.matmul(&b)), dense(&a) * dense(&b)) < 1e-12);
        assert!(err(dense(&a.transpose().0), dense(&a).transpose()) < 1e-15);
        let x: Vec<f64> = (0..15).map(|k| (k as f64).sin()).collect();
        let mut y = vec![0.0; 21];
        a.mul_vec(&x, &mut y);
        let yd = dense(&a) * nalgebra::DVector::from_vec(x);
        assert!(y.iter().zip(yd.iter()).all(|(p, q)| (p - q).abs() < 1e-12));
        // A symmetric matrix stored as its diagonal and lower triangle, times a sparse one and a
        // vector: its rows read the upper blocks through their mirrors.
        let s = grid(4, &mut StdRng::seed_from_u64(11));
        let c = sparse(16, 5);
        let pattern = Structure::product(s.full_structure().as_ref(), c.pattern(), c.cols);
        let mut sc = Bsr::with_pattern(pattern, c.cols);
        matmul_values(&s, &c, &mut sc, &mut Vec::new(), |_, _, _| {});
        assert!(err(dense(&sc), dense_sym(&s) * dense(&c)) < 1e-12);
        assert_eq!(dense_sym(&s), dense_sym(&s).transpose());
        let x: Vec<f64> = (0..48).map(|k| (0.5 * k as f64).cos()).collect();
        let mut y = vec![0.0; 48];
        let xy = s.mul_vec_dot(&x, &mut y);
        let yd = dense_sym(&s) * nalgebra::DVector::from_vec(x.clone());
        assert!(y.iter().zip(yd.iter()).all(|(p, q)| (p - q).abs() < 1e-12));
        assert!((xy - yd.dot(&nalgebra::DVector::from_vec(x.clone()))).abs() < 1e-10);
        // The one-pass product, into a vector holding garbage (it writes every row).
        let mut y1 = vec![f64::NAN; 48];
        s.mul_vec_symmetric(&x, &mut y1);
        assert!(y1.iter().zip(yd.iter()).all(|(p, q)| (p - q).abs() < 1e-12));
    }

    #[test]
    fn galerkin_products_are_p_transpose_a_p_and_exactly_symmetric() {
        let mut rng = StdRng::seed_from_u64(5);
        let a = grid(12, &mut rng);
        let null: Vec<Block<3>> = (0..a.rows())
            .map(|_| random_block(&mut rng) + 3.0 * Matrix3::identity())
            .collect();
        let amg = Amg::new(a.clone(), null, AmgSettings::default()).unwrap();
        assert!(amg.num_levels() >= 2);
        let (fine, p) = (&amg.levels[0].a, &amg.levels[0].p);
        let coarse = amg.levels.get(1).map_or(&amg.coarse_a, |l| &l.a);
        let galerkin = dense(p).transpose() * dense_sym(fine) * dense(p);
        let c = dense_sym(coarse);
        assert!((&c - &galerkin).abs().max() < 1e-10 * galerkin.abs().max());
        assert_eq!((&c - c.transpose()).abs().max(), 0.0);
    }

    #[test]
    fn tentative_prolongator_is_an_orthonormal_qr_of_each_aggregate() {
        let mut rng = StdRng::seed_from_u64(6);
        // Rigid-motion-like blocks far from the origin (a rotation moves a pose at t by ~|t|):
        // columns of very different size, cond ~1e6 per aggregate.
        let n = 40;
        let null: Vec<Block<3>> = (0..n)
            .map(|_| {
                let mut b = Matrix3::identity() + 0.1 * random_block(&mut rng);
                b[(0, 2)] = 1e6 + rng.random_range(-1.0..1.0);
                b[(1, 2)] = -2e6 + rng.random_range(-1.0..1.0);
                b
            })
            .collect();
        let agg: Vec<usize> = (0..n).map(|i| i % 7).collect();
        let aggregates = Aggregates::new(agg.clone(), 7);
        let mut pt = aggregates.pattern();
        let coarse = tentative(&aggregates, &null, &mut pt).unwrap();
        for (g, r) in coarse.iter().enumerate() {
            let members: Vec<usize> = (0..n).filter(|&i| agg[i] == g).collect();
            let mut gram = Matrix3::zeros();
            for &i in &members {
                gram += pt.val[i].transpose() * pt.val[i];
                let back = pt.val[i] * r;
                assert!(
                    (back - null[i]).abs().max() < 1e-9 * 2e6,
                    "{back} vs {}",
                    null[i]
                );
            }
            assert!((gram - Matrix3::identity()).abs().max() < 1e-12, "{gram}");
            assert!(
                coarse[g][(1, 0)] == 0.0 && coarse[g][(2, 0)] == 0.0 && coarse[g][(2, 1)] == 0.0
            );
        }
        // A near-null space of rank 2 on an aggregate is an error, not a division by zero.
        let mut flat = null.clone();
        for b in flat.iter_mut() {
            let c0 = b.column(0).into_owned();
            b.set_column(1, &(2.0 * c0));
        }
        assert!(tentative(&aggregates, &flat, &mut pt).is_err());
    }

    #[test]
    fn a_sweep_from_zero_reading_the_lower_triangle_is_the_full_forward_sweep() {
        let (a, dinv) = grid_and_inverse_diagonal(9, 7);
        let b: Vec<f64> = (0..3 * a.rows()).map(|k| (k as f64).cos()).collect();
        // `lower` starts stale: a sweep from zero must not read it.
        let (mut full, mut lower) = (vec![0.0; b.len()], vec![7.0; b.len()]);
        gauss_seidel(&a, &dinv, &b, &mut full, Sweep::Forward);
        gauss_seidel(&a, &dinv, &b, &mut lower, Sweep::FromZero);
        assert_eq!(full, lower);
        assert!(full.iter().all(|v| v.is_finite() && *v != 0.0));
        // The same from the strict lower triangle alone.
        let mut split = vec![7.0; b.len()];
        lower_sweep_from_zero(&a.lower, &dinv, &b, &mut split, None);
        assert_eq!(full, split);
        // Leaving the upper parts changes nothing of the sweep, and they are `U x` of its result
        // (the vector starts stale: every entry must be written).
        let mut upper = vec![f64::NAN; b.len()];
        let mut with_upper = vec![7.0; b.len()];
        lower_sweep_from_zero(&a.lower, &dinv, &b, &mut with_upper, Some(&mut upper));
        assert_eq!(full, with_upper);
        let mut ux = vec![0.0; b.len()];
        for i in 0..a.rows() {
            let mut s = [0.0; 3];
            a.for_each_upper(i, |j, m| mul_add(&mut s, m, &full[3 * j..3 * j + 3], 1.0));
            ux[3 * i..3 * i + 3].copy_from_slice(&s);
        }
        let scale = ux.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(scale > 0.0);
        for (k, (p, q)) in upper.iter().zip(&ux).enumerate() {
            assert!((p - q).abs() <= 1e-14 * scale, "{k}: {p} vs {q}");
        }
        // A V-cycle reuses its vectors: with one to three sweeps per side, the same right-hand
        // side gives the same result after another one.
        for sweeps in [1, 2, 3] {
            let settings = AmgSettings {
                sweeps,
                ..AmgSettings::default()
            };
            let null = vec![Matrix3::identity(); a.rows()];
            let amg = Amg::new(a.clone(), null, settings).unwrap();
            let other: Vec<f64> = b.iter().map(|v| 3.0 - v).collect();
            let (mut first, mut between, mut again) = (vec![0.0; b.len()], b.clone(), b.clone());
            amg.vcycle(&b, &mut first);
            amg.vcycle(&other, &mut between);
            amg.vcycle(&b, &mut again);
            assert_eq!(first, again, "{sweeps} sweeps");
        }
    }

    #[test]
    fn backward_sweeps_reading_the_lower_triangle_are_the_full_row_sweeps() {
        let (a, dinv) = grid_and_inverse_diagonal(9, 8);
        let n = 3 * a.rows();
        let b: Vec<f64> = (0..n).map(|k| (0.3 * k as f64).sin()).collect();
        let x0: Vec<f64> = (0..n).map(|k| (0.7 * k as f64).cos()).collect();
        assert!(a.lower.row(0).next().is_none());
        // Two consecutive sweeps, as the V-cycle's: the accumulator starts zero and each sweep
        // leaves it zero for the next.
        let (mut full, mut one) = (x0.clone(), x0.clone());
        let mut acc = vec![0.0; n];
        for sweep in 0..2 {
            let before = full.clone();
            gauss_seidel(&a, &dinv, &b, &mut full, Sweep::Backward);
            backward_sweep(&a.lower, &dinv, &b, &mut one, &mut acc);
            assert!(
                acc.iter().all(|&v| v == 0.0),
                "sweep {sweep} left acc dirty"
            );
            let scale = full.iter().map(|v| v.abs()).fold(0.0, f64::max);
            let err = full
                .iter()
                .zip(&one)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0, f64::max);
            assert!(err <= 1e-13 * scale, "sweep {sweep}: {err:e}");
            assert!(full.iter().zip(&before).any(|(p, q)| (p - q).abs() > 1e-6));
        }
    }

    #[test]
    fn the_fused_forward_sweep_returns_the_residual_of_its_result() {
        let (a, dinv) = grid_and_inverse_diagonal(9, 8);
        let n = 3 * a.rows();
        let b: Vec<f64> = (0..n).map(|k| (k as f64).sin()).collect();
        let x0: Vec<f64> = (0..n).map(|k| (0.3 * k as f64).cos()).collect();
        // The upper parts at `x0`, as a sweep from zero leaves them for its result.
        let mut ux0 = vec![0.0; n];
        for i in 0..a.rows() {
            let mut s = [0.0; 3];
            a.for_each_upper(i, |j, m| mul_add(&mut s, m, &x0[3 * j..3 * j + 3], 1.0));
            ux0[3 * i..3 * i + 3].copy_from_slice(&s);
        }
        let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for (sweep, upper) in [
            (Sweep::FromZero, Upper::Zero),
            (Sweep::Forward, Upper::Mirrors),
            (Sweep::Forward, Upper::Products(&ux0)),
        ] {
            // From zero the sweeps must not read what `x` held before (a V-cycle's stale vector).
            let (start, stale): (Vec<f64>, Vec<f64>) = match upper {
                Upper::Zero => (vec![0.0; n], (0..n).map(|k| k as f64).collect()),
                _ => (x0.clone(), x0.clone()),
            };
            let (mut x, mut fused) = (start, stale);
            let mut r = vec![f64::NAN; n];
            gauss_seidel(&a, &dinv, &b, &mut x, sweep);
            forward_sweep_with_residual(&a, &dinv, &b, &mut fused, &mut r, upper);
            for (p, q) in x.iter().zip(&fused) {
                // The given upper parts are summed before they are subtracted: rounding.
                assert!((p - q).abs() <= 1e-14 * scale, "{p} vs {q}");
            }
            if !matches!(upper, Upper::Products(_)) {
                assert_eq!(x, fused);
            }
            let mut ax = vec![0.0; n];
            a.mul_vec(&fused, &mut ax);
            for k in 0..n {
                assert!(
                    (r[k] - (b[k] - ax[k])).abs() < 1e-12 * scale,
                    "{k}: {}",
                    r[k]
                );
            }
        }
    }

    /// `a` with 40 random long-range SPD couplings added, so that some rows wait long for the
    /// rows they need in the one-pass sweeps and products ([`Lag`]).
    fn long_range(a: SymBsr<3>, rng: &mut StdRng) -> SymBsr<3> {
        let n = a.rows();
        let mut diag = a.diag.clone();
        let mut off: Vec<(usize, usize, Matrix3<f64>)> = (0..n)
            .flat_map(|i| {
                let lower = &a.lower;
                (lower.ptr[i]..lower.ptr[i + 1])
                    .map(move |k| (i, lower.col[k] as usize, lower.val[k]))
            })
            .collect();
        for _ in 0..40 {
            let (i, j) = (rng.random_range(0..n), rng.random_range(0..n));
            if i != j && !off.iter().any(|&(p, q, _)| (p, q) == (i.max(j), i.min(j))) {
                let l = random_block(rng);
                let w = l * l.transpose() + Matrix3::identity();
                diag[i] += w;
                diag[j] += w;
                off.push((i.max(j), i.min(j), -w));
            }
        }
        SymBsr::symmetric(&diag, &off)
    }

    #[test]
    fn the_one_pass_product_returns_the_dot_product_bit_for_bit() {
        // Rows complete at their last column right of the diagonal, long after their visit when
        // a block reaches far: each is added then, in index order, as the separate dot product.
        let mut rng = StdRng::seed_from_u64(33);
        let a = long_range(grid(9, &mut rng), &mut rng);
        let n = 3 * a.rows();
        let x: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let (mut y, mut y_dot) = (vec![0.0; n], vec![f64::NAN; n]);
        a.mul_vec_symmetric(&x, &mut y);
        let xy = a.mul_vec_symmetric_dot(&x, &mut y_dot);
        assert_eq!(y, y_dot);
        let separate: f64 = x.iter().zip(&y).map(|(p, q)| p * q).sum();
        assert_eq!(xy.to_bits(), separate.to_bits());
    }

    #[test]
    fn power_iteration_product_in_one_pass_is_the_row_product_bit_for_bit() {
        let mut rng = StdRng::seed_from_u64(32);
        for a in [grid(12, &mut rng), long_range(grid(9, &mut rng), &mut rng)] {
            let mut dinv = InverseDiagonal::default();
            inverse_diagonal(&a, &mut dinv).unwrap();
            let m = 3 * a.rows();
            let v: Vec<f64> = (0..m).map(|k| (0.3 * k as f64).cos()).collect();
            let (mut w, mut sums) = (vec![f64::NAN; m], vec![f64::NAN; m]);
            let sq = scaled_product(&a, &Lag::new(&a), &dinv, &v, &mut sums, &mut w);
            let mut sq_rows = -0.0;
            for i in 0..a.rows() {
                let y = dinv.block(i) * BlockVector::<3>::from(a.row_product(i, &v));
                assert_eq!(get::<3>(&w, i), y, "row {i}");
                sq_rows = y.iter().fold(sq_rows, |s, x| s + x * x);
            }
            assert_eq!(sq, sq_rows);
        }
    }

    #[test]
    fn sweep_pairs_in_one_pass_are_the_two_sweeps_bit_for_bit() {
        // A grid (bandwidth: one row of the grid) and the same with random long-range blocks, so
        // that some rows wait long for the first sweep.
        let mut rng = StdRng::seed_from_u64(31);
        let grid_a = grid(12, &mut rng);
        let long = long_range(grid_a.clone(), &mut rng);
        for a in [grid_a, long] {
            let mut dinv = InverseDiagonal::default();
            inverse_diagonal(&a, &mut dinv).unwrap();
            let lag = Lag::new(&a);
            let m = 3 * a.rows();
            let b: Vec<f64> = (0..m).map(|k| (0.7 * k as f64).sin()).collect();
            // Forward: stale vectors, as a V-cycle hands them over.
            let (mut x1, mut u1, mut r1) = (vec![5.0; m], vec![f64::NAN; m], vec![f64::NAN; m]);
            lower_sweep_from_zero(&a.lower, &dinv, &b, &mut x1, Some(&mut u1));
            forward_sweep_with_residual(&a, &dinv, &b, &mut x1, &mut r1, Upper::Products(&u1));
            let (mut x2, mut u2, mut r2) = (vec![5.0; m], vec![f64::NAN; m], vec![f64::NAN; m]);
            forward_sweep_pair(&a, &lag, &dinv, &b, &mut x2, &mut u2, &mut r2);
            assert_eq!(x1, x2);
            assert_eq!(r1, r2);
            // Backward, from the forward pair's iterate.
            let (mut y1, mut acc1) = (x1.clone(), vec![0.0; m]);
            backward_sweep(&a.lower, &dinv, &b, &mut y1, &mut acc1);
            backward_sweep(&a.lower, &dinv, &b, &mut y1, &mut acc1);
            let (mut y2, mut acc, mut acc2) = (x1.clone(), vec![0.0; m], vec![f64::NAN; m]);
            backward_sweep_pair(&a.lower, &lag, &dinv, &b, &mut y2, &mut acc, &mut acc2);
            assert_eq!(y1, y2);
            assert!(acc.iter().chain(&acc2).all(|&v| v == 0.0));
            assert_ne!(y1, x1);
        }
    }

    #[test]
    fn aggregates_cover_every_row_connected_and_numbered_by_first_row() {
        let mut rng = StdRng::seed_from_u64(9);
        let side = 20;
        let a = grid(side, &mut rng);
        let (agg, count) = aggregate(&a);
        assert!(count > 0 && count * 3 < a.rows(), "{count} aggregates");
        // Numbered in the order of their first row: 0, then each new label is the next one.
        let mut seen = 0;
        for &g in &agg {
            assert!(g <= seen && g < count, "label {g} after {seen} labels");
            if g == seen {
                seen += 1;
            }
        }
        assert_eq!(seen, count);
        // Each aggregate is connected in the matrix graph.
        for g in 0..count {
            let members: Vec<usize> = (0..a.rows()).filter(|&i| agg[i] == g).collect();
            let mut reached = vec![members[0]];
            let mut k = 0;
            while k < reached.len() {
                let i = reached[k];
                k += 1;
                for j in a.row_columns(i) {
                    if agg[j] == g && !reached.contains(&j) {
                        reached.push(j);
                    }
                }
            }
            assert_eq!(reached.len(), members.len(), "aggregate {g}");
        }
    }

    #[test]
    fn a_symmetric_matrix_needs_a_symmetric_pattern_with_every_diagonal_block() {
        let pattern = |rows: &[&[Col]]| {
            let mut ptr = vec![0];
            let mut col = Vec::new();
            for r in rows {
                col.extend_from_slice(r);
                ptr.push(col.len());
            }
            Structure { ptr, col }
        };
        let good = pattern(&[&[0, 2], &[1], &[0, 2]]);
        let m = SymBsr::<3>::from_pattern(good.as_ref()).unwrap();
        assert_eq!((m.rows(), m.nnz_blocks(), m.lower_blocks()), (3, 5, 1));
        let full = m.full_structure();
        assert_eq!((&full.ptr, &full.col), (&good.ptr, &good.col));
        let no_diagonal = pattern(&[&[0, 2], &[0], &[0, 2]]);
        let err = SymBsr::<3>::from_pattern(no_diagonal.as_ref()).unwrap_err();
        assert!(err.contains("row 1 has no diagonal"), "{err}");
        let asymmetric = pattern(&[&[0, 2], &[1], &[1, 2]]);
        let err = SymBsr::<3>::from_pattern(asymmetric.as_ref()).unwrap_err();
        assert!(err.contains("not symmetric"), "{err}");
    }

    #[test]
    fn edge_pattern_slots_address_the_right_blocks() {
        let ends = [Some((0, 2)), None, Some((2, 1)), Some((0, 2)), Some((1, 1))];
        let (mut a, s) = SymBsr::<3>::edge_pattern(3, ends);
        assert!(matches!(
            s[..],
            [
                Some(Slot::Upper(_)),
                None,
                Some(Slot::Lower(_)),
                Some(Slot::Upper(_)),
                Some(Slot::Diagonal(1))
            ]
        ));
        assert_eq!(s[0], s[3], "parallel edges share their slot");
        let m = Matrix3::from_fn(|i, j| (3 * i + j) as f64);
        for &slot in s.iter().flatten() {
            a.add_pair(slot, &m);
        }
        a.add_diagonal(1, &Matrix3::identity());
        let full = dense_sym(&a);
        assert_eq!(full.view((0, 6), (3, 3)), 2.0 * m);
        assert_eq!(full.view((6, 0), (3, 3)), 2.0 * m.transpose());
        assert_eq!(full.view((6, 3), (3, 3)), m);
        assert_eq!(full.view((3, 6), (3, 3)), m.transpose());
        // The self-loop's block and its mirror both land on the diagonal.
        assert_eq!(
            full.view((3, 3), (3, 3)),
            Matrix3::identity() + m + m.transpose()
        );
        assert_eq!((a.nnz_blocks(), a.lower_blocks()), (3 + 4, 2));
        // Setting a slot writes the block and its mirror, over what they held.
        a.set_pair(s[0].unwrap(), &Matrix3::identity());
        assert_eq!(dense_sym(&a).view((0, 6), (3, 3)), Matrix3::identity());
    }

    #[test]
    fn edge_pattern_is_the_sorted_pattern_of_the_symmetric_matrix() {
        let mut rng = StdRng::seed_from_u64(9);
        let n = 50;
        let mut pairs: Vec<(usize, usize)> = (0..200)
            .map(|_| (rng.random_range(0..n), rng.random_range(0..n)))
            .filter(|(i, j)| i != j)
            .collect();
        pairs.extend_from_within(..20);
        let (a, _) = SymBsr::<3>::edge_pattern(n, pairs.iter().copied().map(Some));
        let off: Vec<_> = pairs
            .iter()
            .map(|&(i, j)| (i, j, Matrix3::zeros()))
            .collect();
        let b = Bsr::<3>::symmetric(&vec![Matrix3::zeros(); n], &off);
        let full = a.full_structure();
        assert_eq!((&full.ptr, &full.col), (&b.ptr, &b.col));
    }

    #[test]
    fn vcycle_is_a_symmetric_positive_definite_preconditioner_that_makes_cg_fast() {
        let mut rng = StdRng::seed_from_u64(2);
        let a = grid(40, &mut rng);
        let n = 3 * a.rows();
        let null = vec![Matrix3::identity(); a.rows()];
        let amg = Amg::new(a.clone(), null, AmgSettings::default()).unwrap();
        assert!(amg.num_levels() >= 3, "{:?}", amg.level_sizes());
        assert!(amg.operator_complexity() < 3.0);
        let dot = |x: &[f64], y: &[f64]| x.iter().zip(y).map(|(p, q)| p * q).sum::<f64>();
        let (b1, b2): (Vec<f64>, Vec<f64>) = (0..n)
            .map(|_| (rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)))
            .unzip();
        let (mut v1, mut v2) = (vec![0.0; n], vec![0.0; n]);
        amg.vcycle(&b1, &mut v1);
        amg.vcycle(&b2, &mut v2);
        let (s12, s21) = (dot(&v1, &b2), dot(&b1, &v2));
        assert!(
            (s12 - s21).abs() <= 1e-10 * s12.abs().max(1.0),
            "{s12} vs {s21}"
        );
        assert!(dot(&v1, &b1) > 0.0 && dot(&v2, &b2) > 0.0);
        // Preconditioned CG to a relative residual of 1e-8: the V-cycle against block Jacobi.
        let mut jacobi = InverseDiagonal::default();
        inverse_diagonal(&a, &mut jacobi).unwrap();
        let (mut x, mut r) = (vec![0.0; n], vec![f64::NAN; n]);
        let with_amg = pcg(&a, |r, z| amg.vcycle(r, z), &b1, &mut x, &mut r, 1e-8, 2000).unwrap();
        let mut ax = vec![0.0; n];
        a.mul_vec(&x, &mut ax);
        let res = ax
            .iter()
            .zip(&b1)
            .map(|(p, q)| (p - q).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(res <= 1e-8 * dot(&b1, &b1).sqrt() * (1.0 + 1e-6));
        // The recurred residual is the true one up to rounding.
        let norm_b = dot(&b1, &b1).sqrt();
        for ((ri, bi), axi) in r.iter().zip(&b1).zip(&ax) {
            assert!(
                (ri - (bi - axi)).abs() <= 1e-12 * norm_b,
                "{ri} vs {}",
                bi - axi
            );
        }
        let with_jacobi = pcg(
            &a,
            |r, z| {
                for i in 0..jacobi.len() {
                    set::<3>(z, i, &(jacobi.block(i) * get::<3>(r, i)));
                }
            },
            &b1,
            &mut x,
            &mut r,
            1e-8,
            2000,
        )
        .unwrap();
        assert!(
            pcg(
                &a,
                |r, z| z.copy_from_slice(r),
                &b1,
                &mut x,
                &mut r,
                1e-8,
                3
            )
            .is_err()
        );
        assert!(
            with_amg <= 30 && 4 * with_amg < with_jacobi,
            "{with_amg} vs {with_jacobi}"
        );
    }

    #[test]
    fn rebuild_reuses_the_structure_and_matches_a_fresh_hierarchy() {
        let mut rng = StdRng::seed_from_u64(4);
        let a = grid(30, &mut rng);
        let null = vec![Matrix3::identity(); a.rows()];
        let mut h = Amg::new(a.clone(), null.clone(), AmgSettings::default()).unwrap();
        let n = 3 * a.rows();
        let b: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let (mut v1, mut v2) = (vec![0.0; n], vec![0.0; n]);
        h.vcycle(&b, &mut v1);
        // Twice the matrix (same D^-1 A, so the same prolongators): half the V-cycle.
        let a2 = scaled(&a, |_| 2.0, |_, _| 2.0);
        let old = h.rebuild(a2, null.clone()).unwrap();
        h.vcycle(&b, &mut v2);
        assert!(same_values(&old, &a), "the old matrix comes back");
        let worst = v1
            .iter()
            .zip(&v2)
            .map(|(p, q)| (p - 2.0 * q).abs())
            .fold(0.0, f64::max);
        let scale = v1.iter().map(|p| p.abs()).fold(0.0, f64::max);
        assert!(worst <= 1e-12 * scale, "{worst} vs {scale}");
        let other = grid(31, &mut rng);
        let err = h.rebuild(other, vec![Matrix3::identity(); 31 * 31]);
        assert!(err.is_err());
    }

    #[test]
    fn a_rebuild_in_place_equals_a_rebuild_bit_for_bit() {
        let mut rng = StdRng::seed_from_u64(6);
        let a = grid(25, &mut rng);
        let null = vec![Matrix3::identity(); a.rows()];
        let (mut moved, mut in_place) = (
            Amg::new(a.clone(), null.clone(), AmgSettings::default()).unwrap(),
            Amg::new(a.clone(), null.clone(), AmgSettings::default()).unwrap(),
        );
        // New values on the same pattern, still SPD: each edge's blocks scaled by 1/2 to 1 (the
        // same for both), each diagonal block by 1 to 1.6.
        let a2 = scaled(
            &a,
            |i| 1.0 + 0.1 * (i % 7) as f64,
            |i, j| 0.5 + 0.25 * ((j * 31 + i * 17) % 3) as f64,
        );
        moved.rebuild(a2.clone(), null.clone()).unwrap();
        in_place
            .rebuild_in_place(|m| m.copy_values_from(&a2), null.clone())
            .unwrap();
        assert!(same_values(in_place.matrix(), &a2));
        let n = 3 * a.rows();
        let b: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let (mut v1, mut v2) = (vec![0.0; n], vec![0.0; n]);
        moved.vcycle(&b, &mut v1);
        in_place.vcycle(&b, &mut v2);
        assert!(v1 == v2);
        // A near-null space of the wrong length is an error.
        assert!(
            in_place
                .rebuild_in_place(|_| {}, null[1..].to_vec())
                .is_err()
        );
    }

    #[test]
    fn a_failed_refill_leaves_the_filled_matrix() {
        // The caller swaps its matrix in and takes it back after a failure ([`Amg::into_matrix`]).
        // An indefinite diagonal block fails the finest level (side 20) or the dense coarsest
        // matrix of a grid too small for levels (side 3); stronger couplings (off-diagonal blocks
        // times 4, diagonal blocks still SPD) make the matrix indefinite, which fails below the
        // finest level.
        let mut rng = StdRng::seed_from_u64(9);
        for (side, coupling) in [(3, 1.0), (20, 1.0), (20, 4.0)] {
            let a = grid(side, &mut rng);
            let null = vec![Matrix3::identity(); a.rows()];
            let mut bad = scaled(&a, |_| 1.0, |_, _| coupling);
            if coupling == 1.0 {
                bad.diag[side + 1] = -Matrix3::identity();
            }
            let fresh = || Amg::new(a.clone(), null.clone(), AmgSettings::default()).unwrap();
            let swap_in = |m: &mut SymBsr<3>| *m = bad.clone();
            let mut h = fresh();
            assert!(h.rebuild_in_place(swap_in, null.clone()).is_err());
            assert!(same_values(&h.into_matrix(), &bad), "rebuild, {side}");
            let mut h = fresh();
            assert!(h.rebuild_in_place(swap_in, null[1..].to_vec()).is_err());
            assert!(same_values(&h.into_matrix(), &bad), "null space, {side}");
            if coupling == 1.0 {
                // A refresh recomputes only the finest smoother (or the dense factor).
                let mut h = fresh();
                assert!(h.refresh_finest(swap_in).is_err());
                assert!(same_values(&h.into_matrix(), &bad), "refresh, {side}");
            }
        }
    }

    #[test]
    fn indefinite_input_is_an_error_not_a_panic() {
        let mut rng = StdRng::seed_from_u64(3);
        let mut a = grid(20, &mut rng);
        let null = vec![Matrix3::identity(); a.rows()];
        a.diag[5] = -Matrix3::identity();
        assert!(Amg::new(a, null.clone(), AmgSettings::default()).is_err());
        let bad = AmgSettings {
            sweeps: 0,
            ..Default::default()
        };
        assert!(Amg::new(grid(3, &mut rng), null[..9].to_vec(), bad).is_err());
        assert!(
            Amg::new(
                grid(3, &mut rng),
                null[..8].to_vec(),
                AmgSettings::default()
            )
            .is_err()
        );
        let small = grid(3, &mut rng);
        let flipped = scaled(&small, |_| -1.0, |_, _| -1.0);
        assert!(Amg::new(flipped, null[..9].to_vec(), AmgSettings::default()).is_err());
        assert!(Amg::new(small, null[..9].to_vec(), AmgSettings::default()).is_ok());
    }
}
