//! The hierarchy's symmetric matrices, stored as their diagonal blocks and their strict lower
//! triangle: the strict upper triangle is the lower one's transpose, reached through a map of
//! 32-bit positions (8 bytes per block instead of 76). At 10^6 poses the finest matrix takes 228
//! instead of 532 MB with its separate lower triangle, and level 1 similarly.

use super::{Block, Bsr, Col, PatternRef, Structure, col_index};

/// Where an edge's block `(i, j)` goes in a [`SymBsr`]; its mirror `(j, i)` goes with it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Slot {
    /// `i > j`: at this position of the strict lower triangle, as is.
    Lower(usize),
    /// `i < j`: the mirror `(j, i)` is stored, at this position, as the transpose.
    Upper(usize),
    /// `i == j` (a self-loop): diagonal block `i`, which takes `M + M^T`.
    Diagonal(usize),
}

/// Per edge of a pose graph, the slot of its block ([`SymBsr::edge_pattern`]); `None` for an edge
/// with an end that has no block row.
pub type EdgeSlots = Vec<Option<Slot>>;

/// A symmetric block-sparse matrix of `B x B` blocks: every diagonal block, and the strict lower
/// triangle in block CSR (rows sorted by column).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SymBsr<const B: usize> {
    pub(super) diag: Vec<Block<B>>,
    pub(super) lower: Bsr<B>,
    /// Per row, the columns right of the diagonal (sorted), and for each the position in `lower`
    /// of its mirror block.
    upper: Structure,
    mirror: Vec<Col>,
}

impl<const B: usize> SymBsr<B> {
    /// The matrix with diagonal blocks `diag` and off-diagonal blocks `(i, j, M)`, each meaning
    /// block `(i, j) = M` and block `(j, i) = M^T`; repeated pairs are summed.
    pub fn symmetric(diag: &[Block<B>], off: &[(usize, usize, Block<B>)]) -> Self {
        Self::from_full(&Bsr::symmetric(diag, off)).expect("a symmetric pattern with its diagonal")
    }

    /// The diagonal and strict lower triangle of `a`, a symmetric matrix stored whole.
    pub(super) fn from_full(a: &Bsr<B>) -> Result<Self, String> {
        let mut m = Self::from_pattern(a.pattern())?;
        for i in 0..a.rows() {
            let mut k = m.lower.ptr[i];
            for (j, v) in a.row(i) {
                if j < i {
                    m.lower.val[k] = *v;
                    k += 1;
                } else if j == i {
                    m.diag[i] = *v;
                }
            }
        }
        Ok(m)
    }

    /// Zero values on a symmetric pattern in which every row holds its diagonal block (rows
    /// sorted by column). Errors if the pattern is not that.
    pub(super) fn from_pattern((ptr, col): PatternRef<'_>) -> Result<Self, String> {
        let n = ptr.len() - 1;
        let mut lower_ptr = Vec::with_capacity(n + 1);
        lower_ptr.push(0);
        let mut lower_col = Vec::with_capacity(col.len().saturating_sub(n) / 2);
        for i in 0..n {
            let row = &col[ptr[i]..ptr[i + 1]];
            let below = row.partition_point(|&j| (j as usize) < i);
            if row.get(below) != Some(&col_index(i)) {
                return Err(format!("block row {i} has no diagonal block"));
            }
            lower_col.extend_from_slice(&row[..below]);
            lower_ptr.push(lower_col.len());
        }
        let lower = Bsr {
            rows: n,
            cols: n,
            ptr: lower_ptr,
            val: vec![Block::<B>::zeros(); lower_col.len()],
            col: lower_col,
        };
        let (upper_ptr, upper_col, at) = lower.transpose_pattern();
        for i in 0..n {
            let row = &col[ptr[i]..ptr[i + 1]];
            let below = row.partition_point(|&j| (j as usize) <= i);
            if row[below..] != upper_col[upper_ptr[i]..upper_ptr[i + 1]] {
                return Err(format!("the pattern is not symmetric in block row {i}"));
            }
        }
        let mut mirror = vec![0; at.len()];
        for (k, &t) in at.iter().enumerate() {
            mirror[t] = col_index(k);
        }
        Ok(SymBsr {
            diag: vec![Block::<B>::zeros(); n],
            lower,
            upper: Structure {
                ptr: upper_ptr,
                col: upper_col,
            },
            mirror,
        })
    }

    /// The pattern of a pose graph's matrix: every diagonal block, and per edge `k` with block
    /// rows `ends[k] = Some((i, j))` the blocks `(i, j)` and `(j, i)`. Returns it with zero values
    /// and per edge its block's slot (parallel edges share theirs).
    pub fn edge_pattern(
        n: usize,
        ends: impl IntoIterator<Item = Option<(usize, usize)>>,
    ) -> (Self, EdgeSlots) {
        let ends: Vec<Option<(usize, usize)>> = ends.into_iter().collect();
        let pairs: Vec<(usize, usize)> = ends.iter().flatten().copied().collect();
        let full = Structure::symmetric(n, &pairs);
        let m = Self::from_pattern(full.as_ref()).expect("a symmetric pattern with its diagonal");
        let find = |i: usize, j: usize| {
            let r = m.lower.ptr[i]..m.lower.ptr[i + 1];
            m.lower.ptr[i]
                + m.lower.col[r]
                    .binary_search(&col_index(j))
                    .expect("in the pattern")
        };
        let slots = (ends.into_iter())
            .map(|e| {
                let (i, j) = e?;
                Some(match i.cmp(&j) {
                    std::cmp::Ordering::Greater => Slot::Lower(find(i, j)),
                    std::cmp::Ordering::Less => Slot::Upper(find(j, i)),
                    std::cmp::Ordering::Equal => Slot::Diagonal(i),
                })
            })
            .collect();
        (m, slots)
    }

    /// Block rows (and columns).
    pub fn rows(&self) -> usize {
        self.diag.len()
    }

    /// Nonzero blocks of the matrix: the diagonal and both strict triangles (each stored block of
    /// the lower one stands for its mirror too).
    pub fn nnz_blocks(&self) -> usize {
        self.diag.len() + 2 * self.lower.nnz_blocks()
    }

    /// Stored blocks of the strict lower triangle (the positions of [`Slot::Lower`] and
    /// [`Slot::Upper`]).
    pub fn lower_blocks(&self) -> usize {
        self.lower.nnz_blocks()
    }

    /// Sets every block to zero.
    pub fn clear(&mut self) {
        self.clear_diagonal();
        self.lower
            .val
            .iter_mut()
            .for_each(|v| *v = Block::<B>::zeros());
    }

    /// Sets the diagonal blocks to zero.
    pub fn clear_diagonal(&mut self) {
        self.diag.iter_mut().for_each(|v| *v = Block::<B>::zeros());
    }

    /// Diagonal block `i`.
    #[inline]
    pub fn diagonal(&self, i: usize) -> &Block<B> {
        &self.diag[i]
    }

    /// Adds `m` to diagonal block `i`.
    #[inline]
    pub fn add_diagonal(&mut self, i: usize, m: &Block<B>) {
        self.diag[i] += m;
    }

    /// Sets diagonal block `i` to `m`.
    #[inline]
    pub fn set_diagonal(&mut self, i: usize, m: &Block<B>) {
        self.diag[i] = *m;
    }

    /// Adds `m` to the edge block in `slot` (and `m^T` to its mirror).
    #[inline]
    pub fn add_pair(&mut self, slot: Slot, m: &Block<B>) {
        match slot {
            Slot::Lower(k) => self.lower.val[k] += m,
            Slot::Upper(k) => self.lower.val[k] += m.transpose(),
            Slot::Diagonal(i) => self.diag[i] += m + m.transpose(),
        }
    }

    /// Sets the edge block in `slot` to `m` (and its mirror to `m^T`); a diagonal slot, which a
    /// self-loop shares with the vertex's own block, is added to.
    #[inline]
    pub fn set_pair(&mut self, slot: Slot, m: &Block<B>) {
        match slot {
            Slot::Lower(k) => self.lower.val[k] = *m,
            Slot::Upper(k) => self.lower.val[k] = m.transpose(),
            Slot::Diagonal(_) => self.add_pair(slot, m),
        }
    }

    /// Copies the values of `other`, a matrix of the same pattern.
    pub fn copy_values_from(&mut self, other: &SymBsr<B>) {
        assert!(
            self.same_pattern(other),
            "copy_values_from: the patterns differ"
        );
        self.diag.copy_from_slice(&other.diag);
        self.lower.val.copy_from_slice(&other.lower.val);
    }

    /// Whether `other` has this matrix's pattern.
    pub(super) fn same_pattern(&self, other: &SymBsr<B>) -> bool {
        self.rows() == other.rows()
            && self.lower.ptr == other.lower.ptr
            && self.lower.col == other.lower.col
    }

    /// Calls `f(j, A_ij)` on the blocks of row `i` in column order, the strict upper ones as the
    /// transposes of their mirrors.
    #[inline(always)]
    pub(super) fn for_each_in_row(&self, i: usize, mut f: impl FnMut(usize, &Block<B>)) {
        for (j, m) in self.lower.row(i) {
            f(j, m);
        }
        f(i, &self.diag[i]);
        self.for_each_upper(i, f);
    }

    /// Calls `f(j, A_ij)` on the blocks of row `i` right of the diagonal, in column order.
    #[inline(always)]
    pub(super) fn for_each_upper(&self, i: usize, mut f: impl FnMut(usize, &Block<B>)) {
        let r = self.upper.ptr[i]..self.upper.ptr[i + 1];
        for (&j, &k) in self.upper.col[r.clone()].iter().zip(&self.mirror[r]) {
            f(j as usize, &self.lower.val[k as usize].transpose());
        }
    }

    /// Prefetches the mirror blocks that row `i` reads transposed (nothing past the last row).
    #[inline(always)]
    pub(super) fn prefetch_mirrors(&self, i: usize) {
        if i < self.rows() {
            for &k in &self.mirror[self.upper.ptr[i]..self.upper.ptr[i + 1]] {
                super::prefetch(std::slice::from_ref(&self.lower.val[k as usize]));
            }
        }
    }

    /// The columns of row `i`, in order.
    pub(super) fn row_columns(&self, i: usize) -> impl Iterator<Item = usize> + '_ {
        let (l, u) = (
            self.lower.ptr[i]..self.lower.ptr[i + 1],
            self.upper.ptr[i]..self.upper.ptr[i + 1],
        );
        let wide = |&j: &Col| j as usize;
        (self.lower.col[l].iter().map(wide))
            .chain(std::iter::once(i))
            .chain(self.upper.col[u].iter().map(wide))
    }

    /// Blocks in row `i`.
    pub(super) fn row_len(&self, i: usize) -> usize {
        self.lower.ptr[i + 1] - self.lower.ptr[i] + 1 + self.upper.ptr[i + 1] - self.upper.ptr[i]
    }

    /// The whole pattern, both triangles.
    pub(super) fn full_structure(&self) -> Structure {
        let mut ptr = Vec::with_capacity(self.rows() + 1);
        ptr.push(0);
        let mut col = Vec::with_capacity(self.nnz_blocks());
        for i in 0..self.rows() {
            col.extend(self.row_columns(i).map(col_index));
            ptr.push(col.len());
        }
        Structure { ptr, col }
    }

    /// Block row `i` of `self x`.
    #[inline(always)]
    pub(super) fn row_product(&self, i: usize, x: &[f64]) -> [f64; B] {
        let mut s = [0.0; B];
        self.for_each_in_row(i, |j, m| {
            super::mul_add(&mut s, m, &x[B * j..B * j + B], 1.0)
        });
        s
    }

    /// `y = self x`.
    pub fn mul_vec(&self, x: &[f64], y: &mut [f64]) {
        for i in 0..self.rows() {
            self.prefetch_mirrors(i + super::PREFETCH_AHEAD);
            y[B * i..B * i + B].copy_from_slice(&self.row_product(i, x));
        }
    }

    /// `y = self x` in one pass over the stored blocks: row `i` takes its diagonal block and its
    /// strict lower ones (`A_ij x_j`), and each of those also adds its mirror's term `A_ij^T x_i`
    /// to the earlier row `j`. The matrix is read once, where [`SymBsr::mul_vec`] also gathers
    /// the mirrors (at 10^6 poses 216 against 360 MB per product); the sums are in another order.
    pub fn mul_vec_symmetric(&self, x: &[f64], y: &mut [f64]) {
        self.mul_vec_symmetric_visiting(x, y, |_, _| {});
    }

    /// [`SymBsr::mul_vec_symmetric`], returning `x . y` summed in index order, as a separate dot
    /// product would, without its pass over both vectors: row `k` of `y` is complete once the
    /// last row with a block in column `k` (its last column right of the diagonal) has been
    /// visited, and is added then, still in cache.
    pub fn mul_vec_symmetric_dot(&self, x: &[f64], y: &mut [f64]) -> f64 {
        let (mut xy, mut next) = (-0.0, 0);
        let mut add_complete = |upto: usize, y: &[f64]| {
            while next < self.rows() && self.last_column(next) <= upto {
                for c in B * next..B * next + B {
                    xy += x[c] * y[c];
                }
                next += 1;
            }
        };
        self.mul_vec_symmetric_visiting(x, y, &mut add_complete);
        xy
    }

    /// The largest column of row `i`.
    #[inline(always)]
    fn last_column(&self, i: usize) -> usize {
        let end = self.upper.ptr[i + 1];
        if end > self.upper.ptr[i] {
            self.upper.col[end - 1] as usize
        } else {
            i
        }
    }

    /// The pass of [`SymBsr::mul_vec_symmetric`], calling `visited(i, y)` after row `i`.
    #[inline(always)]
    fn mul_vec_symmetric_visiting(
        &self,
        x: &[f64],
        y: &mut [f64],
        mut visited: impl FnMut(usize, &[f64]),
    ) {
        let l = &self.lower;
        for i in 0..self.rows() {
            let xi: [f64; B] = std::array::from_fn(|c| x[B * i + c]);
            let mut s = [0.0; B];
            super::mul_add(&mut s, &self.diag[i], &xi, 1.0);
            for k in l.ptr[i]..l.ptr[i + 1] {
                let j = l.col[k] as usize;
                super::mul_add(&mut s, &l.val[k], &x[B * j..B * j + B], 1.0);
                super::mul_add_transpose(&mut y[B * j..B * j + B], &l.val[k], &xi, 1.0);
            }
            // Rows after `i` add their mirrors' terms to it later.
            y[B * i..B * i + B].copy_from_slice(&s);
            visited(i, y);
        }
    }

    /// `y = self x`, returning `x . y` (summed in index order, as a separate dot product would).
    pub fn mul_vec_dot(&self, x: &[f64], y: &mut [f64]) -> f64 {
        let mut xy = -0.0;
        for i in 0..self.rows() {
            self.prefetch_mirrors(i + super::PREFETCH_AHEAD);
            let s = self.row_product(i, x);
            y[B * i..B * i + B].copy_from_slice(&s);
            for (xc, sc) in x[B * i..B * i + B].iter().zip(s) {
                xy += xc * sc;
            }
        }
        xy
    }
}
