//! Block-sparse symmetric positive definite systems on faer's sparse Cholesky.
//!
//! The sparsity pattern (and faer's symbolic factorization with its fill-reducing ordering) is built
//! once from the block pairs, with the matrix's layout in the factor's ordering (`Assembly`); each
//! numeric factorization then only fills values into it and runs faer's numeric kernel.
//!
//! The fill-reducing ordering ([`Ordering`]): faer's approximate minimum degree or METIS's nested
//! dissection (`NodeND`, built from source by `metis-sys`, after the blocks of low degree are
//! eliminated), either of the block graph (one node per block row, one edge per off-diagonal
//! block), expanded to the scalar rows with each block's rows together. Ordering the block graph rather than the scalar pattern gives the same fill (city10000:
//! 1,452,276 factor entries against 1,453,527) and takes 13 ms less of city10000's setup. Pose
//! graphs are near-planar, where nested dissection's fill grows like `N log N` and its flops like
//! `N^1.5`; measured on the constant-density city with 3x3 blocks
//! (refactorization, one thread): 10^4 poses AMD 21 ms / ND 62 ms, 3e4 AMD 352 / ND 156 ms, 10^5
//! 1.9 s / 0.75 s, 3e5 6.9 s / 2.5 s. [`Ordering::Auto`] (the default) takes AMD below
//! [`ND_MIN_BLOCKS`] blocks and nested dissection from there.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::cholesky::{LltRef, SymbolicCholesky, factorize_symbolic_cholesky};
use faer::sparse::{Argsort, Pair, SparseColMat, SparseColMatRef, SymbolicSparseColMat};
use faer::traits::ComplexField;
use faer::{Conj, MatMut, Par, Side, c64};
use nalgebra::SMatrix;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering as AtomicOrdering};

/// Threads of the numeric factorizations and triangular solves made from now on (faer's rayon
/// parallelism on its global pool); 1, the default, is sequential.
static THREADS: AtomicUsize = AtomicUsize::new(1);

/// Sets the threads of the factorizations made from now on (0 or 1: sequential).
pub fn set_threads(n: usize) {
    THREADS.store(n.max(1), AtomicOrdering::Relaxed);
}

/// The parallelism of a factorization made now.
fn parallelism() -> Par {
    match std::num::NonZeroUsize::new(THREADS.load(AtomicOrdering::Relaxed)) {
        Some(n) if n.get() > 1 => Par::Rayon(n),
        _ => Par::Seq,
    }
}

/// Pattern of a symmetric matrix made of `B x B` blocks; only the lower triangle is stored.
///
/// Blocks are addressed by the slot returned from [`BlockPattern::diagonal`] /
/// [`BlockPatternBuilder::push_off_diagonal`]; values are accumulated in a [`BlockValues`], and a
/// pair pushed more than once (e.g. parallel edges) has its slots summed at each factorization.
#[derive(Clone)]
pub struct BlockPattern<const B: usize> {
    nblocks: usize,
    /// Block pairs `(row_block, col_block)` with `row_block >= col_block`, in slot order.
    pairs: Vec<(usize, usize)>,
    llt: Arc<SymbolicCholesky<usize>>,
    assembly: Assembly,
}

/// Values of the blocks of a [`BlockPattern`], in slot order.
#[derive(Clone, Debug)]
pub struct BlockValues<const B: usize> {
    /// Flat values, `B(B+1)/2` per diagonal slot and `B*B` per off-diagonal slot.
    pub vals: Vec<f64>,
    offsets: Vec<usize>,
    diag: Vec<bool>,
}

impl<const B: usize> BlockValues<B> {
    /// Sets all values to zero.
    pub fn clear(&mut self) {
        self.vals.iter_mut().for_each(|v| *v = 0.0);
    }

    /// Adds `m` to the block in `slot` (for a diagonal slot only the lower triangle of `m` is read).
    #[inline]
    pub fn add(&mut self, slot: usize, m: &SMatrix<f64, B, B>) {
        let mut o = self.offsets[slot];
        if self.diag[slot] {
            for c in 0..B {
                for r in c..B {
                    self.vals[o] += m[(r, c)];
                    o += 1;
                }
            }
        } else {
            for c in 0..B {
                for r in 0..B {
                    self.vals[o] += m[(r, c)];
                    o += 1;
                }
            }
        }
    }
}

/// The fill-reducing ordering of a [`BlockPattern`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Ordering {
    /// AMD below [`ND_MIN_BLOCKS`] blocks, nested dissection from there (default).
    #[default]
    Auto,
    /// Nested dissection of the block graph: its blocks of low degree first, then METIS.
    NestedDissection,
    /// faer's approximate minimum degree of the block graph.
    Amd,
    /// As [`Ordering::Auto`], but faer's approximate minimum degree of the scalar pattern below
    /// [`ND_MIN_BLOCKS`]: slower to compute, about the same fill. The chordal initialization and
    /// SE-Sync's systems keep it below 10^4 vertices ([`Ordering::by_vertices`]): on Grid1000_5
    /// and M3500_5, whose relaxations are not tight, the rounded estimates match SE-Sync C++'s
    /// (2829.322, 23285.555) with this ordering's rounding and move by 2e-3 and 0.05 with the
    /// block ordering's.
    AutoScalarAmd,
}

impl Ordering {
    /// The ordering of the chordal initialization's and SE-Sync's patterns over a graph of
    /// `vertices` vertices: [`Ordering::AutoScalarAmd`] below [`SCALAR_AMD_MAX_VERTICES`], for the
    /// published Grid1000 and M3500 trials' rounding, and [`Ordering::Auto`] from there, so that
    /// the patterns of one graph (the chordal system's and PUDQ-RTR's or LM-SE2's; SE-Sync's
    /// simplicial, supernodal and certificate patterns) share one cached block ordering. On
    /// city10000 (10^4 vertices, the smallest published map at it) the chordal system's scalar AMD
    /// took 37.7M of PUDQ-RTR's 1.68e9 instructions, and SE-Sync ran two. (The large-map form's
    /// complex rotations for the chordal initialization from 10^4 vertices as well saved another
    /// 21M instructions, but on the noise-free city10000_ground_truth SE-Sync then took 9
    /// iterations and 933 tCG steps instead of 2 and 92, rejecting steps at its gradient floor:
    /// the same problem, another rounding.)
    pub fn by_vertices(vertices: usize) -> Self {
        if vertices < SCALAR_AMD_MAX_VERTICES {
            Ordering::AutoScalarAmd
        } else {
            Ordering::Auto
        }
    }
}

/// The vertices from which [`Ordering::by_vertices`] takes the block graph's ordering.
pub const SCALAR_AMD_MAX_VERTICES: usize = 10_000;

/// The size (in blocks) from which [`Ordering::Auto`] takes nested dissection: the measured
/// crossover lies between 10^4 and 3e4 poses.
pub const ND_MIN_BLOCKS: usize = 20_000;

/// Flops of one Cholesky factorization ([`BlockPattern::factor_flops`]) above which the solvers'
/// `auto` choices (PUDQ-RTR's tCG preconditioner, LM-SE2's linear solver) take the multigrid
/// ([`crate::amg`]) instead. Measured crossover: the published city10000_1 (9.4e7 flops) solves 2x
/// faster with Cholesky; the constant-density city of 10^4 poses (8.9e8) 1.6x faster with the
/// multigrid, as every larger map measured.
pub const AUTO_MAX_FACTOR_FLOPS: f64 = 3e8;

/// Builder of a [`BlockPattern`].
pub struct BlockPatternBuilder<const B: usize> {
    nblocks: usize,
    pairs: Vec<(usize, usize)>,
    ordering: Ordering,
    simplicial: bool,
}

impl<const B: usize> BlockPatternBuilder<B> {
    /// A pattern over `nblocks` block rows, with every diagonal block present (slots `0..nblocks`).
    pub fn new(nblocks: usize) -> Self {
        BlockPatternBuilder {
            nblocks,
            pairs: (0..nblocks).map(|b| (b, b)).collect(),
            ordering: Ordering::default(),
            simplicial: false,
        }
    }

    /// Chooses the fill-reducing ordering (default: nested dissection).
    pub fn ordering(mut self, ordering: Ordering) -> Self {
        self.ordering = ordering;
        self
    }

    /// Forces a simplicial factor (default: faer's choice by flops per entry). For a factor solved
    /// against many more times than it is factored, with few right-hand sides per solve.
    pub fn simplicial(mut self, simplicial: bool) -> Self {
        self.simplicial = simplicial;
        self
    }

    /// Adds an off-diagonal block `(a, b)`, `a != b`; returns its slot and whether it is stored
    /// transposed (the pattern keeps `(max, min)`).
    pub fn push_off_diagonal(&mut self, a: usize, b: usize) -> (usize, bool) {
        debug_assert!(a != b && a < self.nblocks && b < self.nblocks);
        self.pairs.push((a.max(b), a.min(b)));
        (self.pairs.len() - 1, a < b)
    }

    /// Builds the pattern and its symbolic Cholesky factorization.
    pub fn build(self) -> Result<BlockPattern<B>, String> {
        let n = self.nblocks * B;
        if let Some(&(r, c)) = self.pairs.iter().find(|p| p.0 >= self.nblocks) {
            return Err(format!(
                "block ({r}, {c}) outside a pattern of {} block rows",
                self.nblocks
            ));
        }
        let sorted = slots_by_column(self.nblocks, &self.pairs);
        let symbolic = lower_pattern::<B>(self.nblocks, &self.pairs, &sorted);
        let params = faer::sparse::linalg::cholesky::CholeskySymbolicParams {
            // Supernodal from half faer's default flop-per-entry ratio: city10000's chordal system
            // (2x2 blocks) factors in 11 ms less; Grid1000 and M3500 stay simplicial, where
            // supernodal measured slower.
            supernodal_flop_ratio_threshold: if self.simplicial {
                faer::sparse::linalg::SupernodalThreshold::FORCE_SIMPLICIAL
            } else {
                faer::sparse::linalg::SupernodalThreshold(0.5)
            },
            ..Default::default()
        };
        let nd = match self.ordering {
            Ordering::Auto | Ordering::AutoScalarAmd => self.nblocks >= ND_MIN_BLOCKS,
            Ordering::NestedDissection => true,
            Ordering::Amd => false,
        };
        let llt = if self.ordering == Ordering::AutoScalarAmd && !nd {
            factorize_symbolic_cholesky(symbolic.as_ref(), Side::Lower, Default::default(), params)
        } else {
            // Order the block graph (9x fewer entries than the scalar pattern for 3x3 blocks),
            // expand the block permutation to scalar rows with each block's rows together, and
            // invert it.
            let block_perm = cached_block_ordering(self.nblocks, &self.pairs, nd)?;
            let fwd: Vec<usize> = block_perm
                .iter()
                .flat_map(|&b| (0..B).map(move |r| b * B + r))
                .collect();
            let inv = inverse_permutation(&fwd);
            let perm = faer::perm::PermRef::new_checked(&fwd, &inv, n);
            factorize_symbolic_cholesky(
                symbolic.as_ref(),
                Side::Lower,
                faer::sparse::linalg::cholesky::SymmetricOrdering::Custom(perm),
                params,
            )
        }
        .map_err(|e| format!("{e:?}"))?;
        let assembly = Assembly::new::<B>(self.nblocks, &self.pairs, &sorted, &llt);
        Ok(BlockPattern {
            nblocks: self.nblocks,
            pairs: self.pairs,
            llt: Arc::new(llt),
            assembly,
        })
    }
}

/// The lower triangle of a [`BlockPattern`] as faer's numeric kernels read it: permuted into the
/// factor's ordering, on the side the kernel takes (lower for a supernodal factor, upper for a
/// simplicial one), each column's entries in the order faer's `permute_self_adjoint_to_unsorted`
/// writes them. Each factorization then fills the kernel's input from the [`BlockValues`] in one
/// pass, where `factorize_numeric_llt` first gathers the values into a new unpermuted matrix (an
/// allocation and a copy of its pattern) and then permutes it. The same values into the same
/// layout, so the factor is faer's bit for bit; a pair repeated three or more times is summed in
/// slot order, which may differ from faer's in the rounding.
#[derive(Clone)]
struct Assembly {
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    /// Per entry of the permuted matrix, the index into [`BlockValues::vals`] of its (first)
    /// value, with [`Assembly::MIRRORED`] when the entry moved to the other triangle (and is
    /// conjugated).
    src: Vec<usize>,
    /// The values of repeated pairs after the first, `(entry, src)`, in summation order.
    repeated: Vec<(usize, usize)>,
}

impl Assembly {
    const MIRRORED: usize = 1 << (usize::BITS - 1);

    /// The plan for a pattern of `B x B` blocks `pairs` (in slot order, `(row, col)` with `row >=
    /// col`; values laid out by [`slot_offsets`]) under `llt`'s ordering; `sorted` is
    /// [`slots_by_column`]: within each scalar column faer's unpermuted order is the slots' rows
    /// in turn.
    fn new<const B: usize>(
        nblocks: usize,
        pairs: &[(usize, usize)],
        sorted: &[usize],
        llt: &SymbolicCholesky<usize>,
    ) -> Self {
        use faer::sparse::linalg::cholesky::SymbolicCholeskyRaw;
        let (offsets, _) = slot_offsets::<B>(pairs);
        // Runs of one pair (repeated pairs share a run), in that order.
        let mut runs: Vec<(usize, usize)> = Vec::with_capacity(sorted.len());
        for (k, &s) in sorted.iter().enumerate() {
            match runs.last_mut() {
                Some(run) if pairs[sorted[run.0]] == pairs[s] => run.1 = k + 1,
                _ => runs.push((k, k + 1)),
            }
        }
        // The unique entries in faer's order, each as (new row, new col, first value), and the
        // repeated pairs' further values as (entry, value).
        let lower = matches!(llt.raw(), SymbolicCholeskyRaw::Supernodal(_));
        let perm_inv = llt.perm().map(|p| p.arrays().1);
        let new = |i: usize| perm_inv.map_or(i, |inv| inv[i]);
        let mut entries: Vec<(usize, usize, usize)> = Vec::with_capacity(pairs.len() * B * B);
        let mut further = Vec::new();
        let mut first_run = 0;
        while first_run < runs.len() {
            let cb = pairs[sorted[runs[first_run].0]].1;
            let column = first_run
                ..first_run
                    + runs[first_run..]
                        .iter()
                        .take_while(|run| pairs[sorted[run.0]].1 == cb)
                        .count();
            for c in 0..B {
                let j = new(cb * B + c);
                for &(start, end) in &runs[column.clone()] {
                    let rb = pairs[sorted[start]].0;
                    for r in if rb == cb { c } else { 0 }..B {
                        let i = new(rb * B + r);
                        let kept = if lower { i >= j } else { i <= j };
                        let mirrored = if kept { 0 } else { Self::MIRRORED };
                        let (row, col) = if kept { (i, j) } else { (j, i) };
                        let local = slot_entry::<B>(rb == cb, r, c);
                        for &s in &sorted[start + 1..end] {
                            further.push((entries.len(), (offsets[s] + local) | mirrored));
                        }
                        entries.push((row, col, (offsets[sorted[start]] + local) | mirrored));
                    }
                }
            }
            first_run = column.end;
        }
        let n = nblocks * B;
        let mut col_ptr = vec![0usize; n + 1];
        entries.iter().for_each(|e| col_ptr[e.1 + 1] += 1);
        (0..n).for_each(|j| col_ptr[j + 1] += col_ptr[j]);
        let mut next = col_ptr.clone();
        let mut row_idx = vec![0usize; entries.len()];
        let mut src = vec![0usize; entries.len()];
        let mut at = vec![0usize; if further.is_empty() { 0 } else { entries.len() }];
        for (u, &(row, col, first)) in entries.iter().enumerate() {
            let p = next[col];
            next[col] += 1;
            row_idx[p] = row;
            src[p] = first;
            if let Some(a) = at.get_mut(u) {
                *a = p;
            }
        }
        let mut repeated: Vec<(usize, usize)> =
            further.into_iter().map(|(u, v)| (at[u], v)).collect();
        repeated.sort_by_key(|&(p, _)| p);
        Assembly {
            col_ptr,
            row_idx,
            src,
            repeated,
        }
    }

    /// The permuted matrix's values from the blocks' values `vals`, into `out`.
    fn fill<T: ComplexField>(&self, vals: &[T], out: &mut Vec<T>) {
        use faer::traits::math_utils::{add, conj, copy};
        // conj(a) + conj(b) is conj(a + b) exactly: the sum's rounding is symmetric.
        let value = |s: usize| {
            let v = &vals[s & !Self::MIRRORED];
            if s & Self::MIRRORED != 0 {
                conj(v)
            } else {
                copy(v)
            }
        };
        out.clear();
        out.extend(self.src.iter().map(|&s| value(s)));
        for &(p, s) in &self.repeated {
            out[p] = add(&out[p], &value(s));
        }
    }

    /// The number of values the blocks hold.
    fn values(&self) -> usize {
        self.src.len() + self.repeated.len()
    }
}

/// The unpermuted pattern of the lower triangle of `B x B` blocks `pairs` (value `k` of the slots'
/// layout at entry `k` of the argsort), as faer's symbolic analysis takes it.
fn unpermuted_pattern<const B: usize>(
    nblocks: usize,
    pairs: &[(usize, usize)],
) -> Result<(SymbolicSparseColMat<usize>, Argsort<usize>), String> {
    let n = nblocks * B;
    let mut idx = Vec::new();
    for &(rb, cb) in pairs {
        for c in 0..B {
            let r0 = if rb == cb { c } else { 0 };
            for r in r0..B {
                idx.push(Pair::new(rb * B + r, cb * B + c));
            }
        }
    }
    SymbolicSparseColMat::try_new_from_indices(n, n, &idx).map_err(|e| format!("{e:?}"))
}

/// The pattern of [`unpermuted_pattern`] (rows sorted, repeated pairs once), made by two counting
/// sorts of the block pairs in linear time where faer's `try_new_from_indices` sorts every scalar
/// index pair (about 2.8 ms of a 0.15 s city10000_1 process). The pairs' rows are below `nblocks`
/// (checked by the caller) and not below their columns; `sorted` is [`slots_by_column`].
fn lower_pattern<const B: usize>(
    nblocks: usize,
    pairs: &[(usize, usize)],
    sorted: &[usize],
) -> SymbolicSparseColMat<usize> {
    // Each block column's distinct block rows, ascending (its diagonal block first, as row >= col).
    let mut block_ptr = vec![0usize; nblocks + 1];
    let mut block_rows: Vec<usize> = Vec::with_capacity(sorted.len());
    let mut last = None;
    for &s in sorted {
        if last != Some(pairs[s]) {
            last = Some(pairs[s]);
            block_rows.push(pairs[s].0);
            block_ptr[pairs[s].1 + 1] += 1;
        }
    }
    (0..nblocks).for_each(|b| block_ptr[b + 1] += block_ptr[b]);
    let n = nblocks * B;
    let mut col_ptr = Vec::with_capacity(n + 1);
    let mut row_idx = Vec::with_capacity(block_rows.len() * B * B);
    col_ptr.push(0);
    for cb in 0..nblocks {
        for c in 0..B {
            for &rb in &block_rows[block_ptr[cb]..block_ptr[cb + 1]] {
                let r0 = if rb == cb { c } else { 0 };
                row_idx.extend((r0..B).map(|r| rb * B + r));
            }
            col_ptr.push(row_idx.len());
        }
    }
    SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx)
}

/// The slots of `pairs` by block column, then block row, repeated pairs in slot order (two stable
/// counting sorts).
fn slots_by_column(nblocks: usize, pairs: &[(usize, usize)]) -> Vec<usize> {
    let all: Vec<usize> = (0..pairs.len()).collect();
    let by_row = counting_sort(&all, nblocks, |s| pairs[s].0);
    counting_sort(&by_row, nblocks, |s| pairs[s].1)
}

/// `items` stably sorted by `key` (below `buckets`).
fn counting_sort(items: &[usize], buckets: usize, key: impl Fn(usize) -> usize) -> Vec<usize> {
    let mut start = vec![0usize; buckets + 1];
    items.iter().for_each(|&s| start[key(s) + 1] += 1);
    (0..buckets).for_each(|b| start[b + 1] += start[b]);
    let mut out = vec![0usize; items.len()];
    for &s in items {
        let k = key(s);
        out[start[k]] = s;
        start[k] += 1;
    }
    out
}

/// Where each slot's values start in [`BlockValues::vals`] (`B(B+1)/2` for a diagonal block's lower
/// triangle, `B*B` for another), followed by the total, and whether each slot is diagonal.
fn slot_offsets<const B: usize>(pairs: &[(usize, usize)]) -> (Vec<usize>, Vec<bool>) {
    let mut offsets = Vec::with_capacity(pairs.len() + 1);
    let mut diag = Vec::with_capacity(pairs.len());
    let mut o = 0;
    for &(r, c) in pairs {
        offsets.push(o);
        diag.push(r == c);
        o += if r == c { B * (B + 1) / 2 } else { B * B };
    }
    offsets.push(o);
    (offsets, diag)
}

/// The position of entry `(r, c)` of a block among its values: a diagonal block's lower triangle
/// column by column, another block column-major ([`BlockValues::add`]'s layout).
fn slot_entry<const B: usize>(diagonal: bool, r: usize, c: usize) -> usize {
    if diagonal {
        // The columns before c hold B, B - 1, ... values.
        c * B - c * c.saturating_sub(1) / 2 + r - c
    } else {
        c * B + r
    }
}

/// A bandwidth-reducing order of the block graph of `pairs` (reverse Cuthill-McKee; `perm[k]` =
/// the block placed k-th): neighbours get nearby indices, so sweeps over a matrix in this order read
/// the vector near where they write. PUDQ-RTR renumbers the poses of a multigrid solve in it
/// (`pudq_pgo::PudqPgo::in_bandwidth_order`: 10^6 poses 116 -> 87.5 s; in the poses' order a loop
/// closure reads a block megabytes away).
///
/// Each connected component starts from a pseudo-peripheral block (the last one reached by a
/// breadth-first search from the last one reached from its first block) and is searched breadth
/// first, neighbours by increasing degree.
pub fn bandwidth_ordering(nblocks: usize, pairs: &[(usize, usize)]) -> Vec<usize> {
    let (xadj, adj) = block_graph(nblocks, pairs);
    let neighbours = |v: usize| &adj[xadj[v]..xadj[v + 1]];
    let degree = |v: usize| xadj[v + 1] - xadj[v];
    let mut order = Vec::with_capacity(nblocks);
    let mut placed = vec![false; nblocks];
    // Breadth-first search from `s` over unplaced blocks into `order[from..]`, neighbours by
    // increasing degree; returns the last block reached.
    let search = |s: usize, order: &mut Vec<usize>, placed: &mut [bool]| {
        let from = order.len();
        order.push(s);
        placed[s] = true;
        let mut head = from;
        let mut next = Vec::new();
        while head < order.len() {
            let v = order[head];
            head += 1;
            next.clear();
            next.extend(neighbours(v).iter().copied().filter(|&w| !placed[w]));
            next.sort_by_key(|&w| degree(w));
            for &w in &next {
                placed[w] = true;
                order.push(w);
            }
        }
        order[order.len() - 1]
    };
    for first in 0..nblocks {
        if placed[first] {
            continue;
        }
        let from = order.len();
        let mut start = first;
        for _ in 0..2 {
            start = search(start, &mut order, &mut placed);
            for &v in &order[from..] {
                placed[v] = false;
            }
            order.truncate(from);
        }
        search(start, &mut order, &mut placed);
    }
    order.reverse();
    order
}

/// The inverse of a permutation: `at[perm[k]] = k` (where each element went).
pub fn inverse_permutation(perm: &[usize]) -> Vec<usize> {
    let mut at = vec![0; perm.len()];
    for (k, &v) in perm.iter().enumerate() {
        at[v] = k;
    }
    at
}

/// A pose graph's vertices renumbered in [`bandwidth_ordering`]: `at[v]` is the new index of vertex
/// `v`, and `free[k]` the block row of the vertex at new index `k` (`None` for the anchor), the
/// free vertices numbered in the new order.
pub struct Renumbering {
    /// New index per vertex.
    pub at: Vec<usize>,
    /// Block row per new index.
    pub free: Vec<Option<usize>>,
}

impl Renumbering {
    /// The renumbering of the graph with `free[v]` (`None` for the anchor) and edges `pairs`.
    pub fn bandwidth(free: &[Option<usize>], pairs: &[(usize, usize)]) -> Self {
        let perm = bandwidth_ordering(free.len(), pairs);
        let mut next = 0;
        let new_free = perm
            .iter()
            .map(|&v| {
                free[v].map(|_| {
                    next += 1;
                    next - 1
                })
            })
            .collect();
        Renumbering {
            at: inverse_permutation(&perm),
            free: new_free,
        }
    }

    /// The order of the edges `pairs` (ends in the old numbering) by their new ends `(min, max)`,
    /// edges with equal ends in their given order: the order a stable sort by that key gives, in
    /// two counting passes over indices (sorting the edges themselves, 120 bytes each, took 0.4 s
    /// for 2e6 edges at 10^6 poses).
    pub fn edge_order(&self, pairs: &[(usize, usize)]) -> Vec<usize> {
        let n = self.at.len();
        let ends: Vec<(usize, usize)> = pairs
            .iter()
            .map(|&(i, j)| {
                let (a, b) = (self.at[i], self.at[j]);
                (a.min(b), a.max(b))
            })
            .collect();
        // A stable counting sort of `order` by `key`.
        let pass = |order: &[usize], key: &dyn Fn(usize) -> usize| {
            let mut start = vec![0; n + 1];
            for &k in order {
                start[key(k) + 1] += 1;
            }
            for v in 0..n {
                start[v + 1] += start[v];
            }
            let mut out = vec![0; order.len()];
            for &k in order {
                let s = &mut start[key(k)];
                out[*s] = k;
                *s += 1;
            }
            out
        };
        // Least significant key first: by the larger end, then stably by the smaller.
        let by_max = pass(&(0..pairs.len()).collect::<Vec<_>>(), &|k| ends[k].1);
        pass(&by_max, &|k| ends[k].0)
    }

    /// Per-vertex values in the new order.
    pub fn to_new<T: Copy>(&self, x: &[T]) -> Vec<T> {
        let mut y = x.to_vec();
        for (v, &k) in self.at.iter().enumerate() {
            y[k] = x[v];
        }
        y
    }

    /// Per-vertex values in the new order, back in the original one.
    pub fn to_old<T: Copy>(&self, y: &[T]) -> Vec<T> {
        self.at.iter().map(|&k| y[k]).collect()
    }
}

/// The block graph (CSR, no self loops, no repeated neighbours) of a pattern's block pairs.
fn block_graph(nblocks: usize, pairs: &[(usize, usize)]) -> (Vec<usize>, Vec<usize>) {
    let mut deg = vec![0usize; nblocks + 1];
    for &(a, b) in pairs {
        if a != b {
            deg[a + 1] += 1;
            deg[b + 1] += 1;
        }
    }
    for k in 0..nblocks {
        deg[k + 1] += deg[k];
    }
    let mut fill = deg.clone();
    let mut adj = vec![0usize; deg[nblocks]];
    for &(a, b) in pairs {
        if a != b {
            adj[fill[a]] = b;
            fill[a] += 1;
            adj[fill[b]] = a;
            fill[b] += 1;
        }
    }
    // Sort and deduplicate each list (parallel edges), compacting in place.
    let mut xadj = vec![0usize; nblocks + 1];
    let mut w = 0;
    for k in 0..nblocks {
        let (s, e) = (deg[k], deg[k + 1]);
        adj[s..e].sort_unstable();
        let mut last = usize::MAX;
        for r in s..e {
            if adj[r] != last {
                last = adj[r];
                adj[w] = last;
                w += 1;
            }
        }
        xadj[k + 1] = w;
    }
    adj.truncate(w);
    (xadj, adj)
}

/// The fill-reducing ordering of the block graph of `pairs` (`perm[k]` = the block eliminated k-th):
/// nested dissection when `nd` ([`low_degree_then_metis`]), else faer's AMD. Remembered for the
/// last [`ORDERINGS_KEPT`] block graphs ordered in this process: the chordal initialization and
/// the solver (3x3 blocks) order the same graph of free vertices, and METIS takes 5.9 s of it at
/// 10^6 poses; SE-Sync's scalar, 2x2 and 3x3 patterns of all vertices share one graph, ordered
/// between them the chordal initialization's.
fn cached_block_ordering(
    nblocks: usize,
    pairs: &[(usize, usize)],
    nd: bool,
) -> Result<Vec<usize>, String> {
    type Kept = Vec<(u64, usize, bool, Vec<usize>)>;
    static KEPT: std::sync::Mutex<Kept> = std::sync::Mutex::new(Vec::new());
    let key = (pairs_key(pairs), nblocks, nd);
    if let Ok(kept) = KEPT.lock()
        && let Some((.., perm)) = kept.iter().find(|(k, n, d, _)| (*k, *n, *d) == key)
    {
        return Ok(perm.clone());
    }
    let perm = if nblocks <= 2 {
        (0..nblocks).collect()
    } else {
        let (xadj, adj) = block_graph(nblocks, pairs);
        if nd {
            low_degree_then_metis(nblocks, &xadj, &adj)?
        } else {
            amd_order(nblocks, &xadj, &adj)?
        }
    };
    if let Ok(mut kept) = KEPT.lock() {
        kept.insert(0, (key.0, nblocks, nd, perm.clone()));
        kept.truncate(ORDERINGS_KEPT);
    }
    Ok(perm)
}

/// Block graphs whose orderings [`cached_block_ordering`] keeps (at 10^6 poses 8 MB each).
const ORDERINGS_KEPT: usize = 4;

/// A 64-bit key of `pairs` for [`cached_block_ordering`] (multiply-rotate mixing of each index,
/// as FxHash does: a keyed SipHash of city10000's 30,687 pairs took 4.8M instructions per call,
/// and the key only has to tell apart the graphs one process orders; a collision would cost fill,
/// not correctness: any permutation of the blocks is a valid ordering).
fn pairs_key(pairs: &[(usize, usize)]) -> u64 {
    const K: u64 = 0x51_7c_c1_b7_27_22_0a_95;
    let mix = |h: u64, v: usize| (h.rotate_left(5) ^ v as u64).wrapping_mul(K);
    pairs
        .iter()
        .fold(pairs.len() as u64, |h, &(a, b)| mix(mix(h, a), b))
}

/// faer's approximate minimum degree ordering of a CSR graph (symmetric, sorted, no self loops).
fn amd_order(n: usize, xadj: &[usize], adj: &[usize]) -> Result<Vec<usize>, String> {
    let graph = faer::sparse::SymbolicSparseColMatRef::new_checked(n, n, xadj, None, adj);
    let mut perm = vec![0usize; n];
    let mut inv = vec![0usize; n];
    let mut mem = MemBuffer::new(faer::sparse::linalg::amd::order_scratch::<usize>(
        n,
        adj.len(),
    ));
    faer::sparse::linalg::amd::order(
        &mut perm,
        &mut inv,
        graph,
        Default::default(),
        MemStack::new(&mut mem),
    )
    .map_err(|e| format!("AMD ordering failed: {e:?}"))?;
    Ok(perm)
}

/// A nested-dissection order that first eliminates the vertices of low degree, whose elimination
/// fills little, then orders by METIS the (smaller) graph that remains:
/// 1. the vertices of degree 2, chain by chain (odometry without loop closures: 19% of the
///    10^6-pose city). Eliminating a chain `a - v_1 - ... - v_k - b` in order fills only
///    `a - v_2, ..., a - b`: in the graph that remains it is the edge `a - b`;
/// 2. then an independent set of the vertices of degree at most 3 in that graph (22% of what is
///    left at 10^6), each one's neighbours joined into a clique (mostly edges already there).
///
/// Measured (one more such pass, or degree 4 or 5, gave no fewer flops): at 10^6 METIS orders
/// 629,711 vertices instead of 10^6 in 5.9 s instead of 9.3 (7.2 s after the chains alone), and
/// the chordal process takes 19.1-20.3 s before, 15.3-17.5 s with the chains, 14.2-16.8 s with
/// both (medians of 5 interleaved runs: 16.7 and 16.1 s); at 10^5 the Gauss-Newton factor's flops
/// 1.423e10 -> 1.386e10 (chains) -> 1.345e10, entries 36.74 -> 36.51 -> 35.79 million.
fn low_degree_then_metis(n: usize, xadj: &[usize], adj: &[usize]) -> Result<Vec<usize>, String> {
    let (mut order, eliminated, fill) = chains(n, xadj, adj);
    let (kept1, x1, a1) = remaining_graph(xadj, adj, &eliminated, &fill);
    let (order2, eliminated, fill) = independent_low_degree(kept1.len(), &x1, &a1, 3);
    let (kept2, x2, a2) = remaining_graph(&x1, &a1, &eliminated, &fill);
    let rest = metis_nd(kept2.len(), &x2, &a2)?;
    order.extend(order2.iter().map(|&v| kept1[v]));
    order.extend(rest.iter().map(|&v| kept1[kept2[v]]));
    Ok(order)
}

/// The chains of degree-2 vertices of a CSR graph, eliminated in order: the order, the eliminated
/// flags, and the edges `a - b` between each chain's ends (cycles of degree-2 vertices alone are
/// eliminated whole, adding none).
fn chains(n: usize, xadj: &[usize], adj: &[usize]) -> (Vec<usize>, Vec<bool>, Vec<(usize, usize)>) {
    let deg = |v: usize| xadj[v + 1] - xadj[v];
    let nbrs = |v: usize| &adj[xadj[v]..xadj[v + 1]];
    let mut order = Vec::new();
    let mut eliminated = vec![false; n];
    let mut fill = Vec::new();
    for v in 0..n {
        if deg(v) != 2 || eliminated[v] {
            continue;
        }
        // Walk to one end of v's chain, then along it to the other end, eliminating as we go.
        let (mut prev, mut cur) = (v, nbrs(v)[0]);
        while deg(cur) == 2 && cur != v {
            let next = next_in_chain(nbrs(cur), prev);
            (prev, cur) = (cur, next);
        }
        let a = cur;
        let (mut prev, mut cur) = (a, prev);
        if a == v {
            (prev, cur) = (v, nbrs(v)[0]);
            order.push(v);
            eliminated[v] = true;
        }
        while deg(cur) == 2 && !eliminated[cur] {
            order.push(cur);
            eliminated[cur] = true;
            let next = next_in_chain(nbrs(cur), prev);
            (prev, cur) = (cur, next);
        }
        if a != v && a != cur {
            fill.push((a, cur));
        }
    }
    (order, eliminated, fill)
}

/// A greedy independent set of the vertices of degree at most `max_degree` (in vertex order),
/// eliminated: the order, the eliminated flags, and the fill edges (each one's neighbours pairwise).
fn independent_low_degree(
    n: usize,
    xadj: &[usize],
    adj: &[usize],
    max_degree: usize,
) -> (Vec<usize>, Vec<bool>, Vec<(usize, usize)>) {
    let mut order = Vec::new();
    let mut eliminated = vec![false; n];
    let mut blocked = vec![false; n];
    let mut fill = Vec::new();
    for v in 0..n {
        let nbrs = &adj[xadj[v]..xadj[v + 1]];
        if nbrs.len() > max_degree || blocked[v] {
            continue;
        }
        order.push(v);
        eliminated[v] = true;
        for (k, &a) in nbrs.iter().enumerate() {
            blocked[a] = true;
            fill.extend(nbrs[k + 1..].iter().map(|&b| (a, b)));
        }
    }
    (order, eliminated, fill)
}

/// The graph left by eliminating the flagged vertices of a CSR graph, with the `fill` edges among
/// the others: its vertices (in order, as old indices) and its CSR arrays over their new indices.
fn remaining_graph(
    xadj: &[usize],
    adj: &[usize],
    eliminated: &[bool],
    fill: &[(usize, usize)],
) -> (Vec<usize>, Vec<usize>, Vec<usize>) {
    let kept: Vec<usize> = (0..eliminated.len()).filter(|&v| !eliminated[v]).collect();
    let mut index = vec![usize::MAX; eliminated.len()];
    for (k, &v) in kept.iter().enumerate() {
        index[v] = k;
    }
    let mut pairs: Vec<(usize, usize)> = fill.iter().map(|&(a, b)| (index[a], index[b])).collect();
    for &v in &kept {
        pairs.extend(
            adj[xadj[v]..xadj[v + 1]]
                .iter()
                .filter(|&&w| w < v && !eliminated[w])
                .map(|&w| (index[v], index[w])),
        );
    }
    let (x, a) = block_graph(kept.len(), &pairs);
    (kept, x, a)
}

/// The neighbour of a degree-2 vertex other than `prev` (either one if both are `prev`).
fn next_in_chain(nbrs: &[usize], prev: usize) -> usize {
    if nbrs[0] == prev { nbrs[1] } else { nbrs[0] }
}

/// METIS nested dissection (`METIS_NodeND`) of a CSR graph.
fn metis_nd(n: usize, xadj: &[usize], adj: &[usize]) -> Result<Vec<usize>, String> {
    let to_idx = |v: usize| {
        metis_sys::idx_t::try_from(v).map_err(|_| format!("graph too large for METIS ({v})"))
    };
    let mut nvtxs = to_idx(n)?;
    let mut x: Vec<metis_sys::idx_t> = xadj.iter().map(|&v| to_idx(v)).collect::<Result<_, _>>()?;
    let mut a: Vec<metis_sys::idx_t> = adj.iter().map(|&v| to_idx(v)).collect::<Result<_, _>>()?;
    if a.is_empty() {
        return Ok((0..n).collect());
    }
    let mut perm = vec![0 as metis_sys::idx_t; n];
    let mut iperm = vec![0 as metis_sys::idx_t; n];
    let mut options = [0 as metis_sys::idx_t; metis_sys::METIS_NOPTIONS as usize];
    // SAFETY: METIS_SetDefaultOptions fills the options array of the documented length.
    unsafe { metis_sys::METIS_SetDefaultOptions(options.as_mut_ptr()) };
    options[metis_sys::moptions_et_METIS_OPTION_NUMBERING as usize] = 0;
    // SAFETY: the CSR arrays are consistent (xadj has n + 1 entries ending at adj.len(), entries
    // are in range, no self loops), perm and iperm have n entries, and vwgt may be null.
    let status = unsafe {
        metis_sys::METIS_NodeND(
            &mut nvtxs,
            x.as_mut_ptr(),
            a.as_mut_ptr(),
            std::ptr::null_mut(),
            options.as_mut_ptr(),
            perm.as_mut_ptr(),
            iperm.as_mut_ptr(),
        )
    };
    if status != metis_sys::rstatus_et_METIS_OK {
        return Err(format!("METIS_NodeND failed (status {status})"));
    }
    // METIS's manual: row k of the permuted matrix is row perm[k] of the original.
    Ok(perm.iter().map(|&v| v as usize).collect())
}

impl<const B: usize> BlockPattern<B> {
    /// Number of entries of the Cholesky factor (the fill of the ordering).
    pub fn factor_nnz(&self) -> usize {
        self.llt.len_val()
    }

    /// Floating-point operations of one numeric factorization, `sum_j c_j^2` over the columns of
    /// the factor (`c_j` its entries below the diagonal): the measure of an ordering's cost.
    pub fn factor_flops(&self) -> f64 {
        use faer::sparse::linalg::cholesky::SymbolicCholeskyRaw;
        let sq = |c: usize| (c * c) as f64;
        match self.llt.raw() {
            SymbolicCholeskyRaw::Simplicial(s) => {
                s.col_ptr().windows(2).map(|w| sq(w[1] - w[0] - 1)).sum()
            }
            SymbolicCholeskyRaw::Supernodal(s) => {
                let rows = s.col_ptr_for_row_idx();
                (0..s.n_supernodes())
                    .map(|k| {
                        let (b, e) = (s.supernode_begin()[k], s.supernode_end()[k]);
                        let below = rows[k + 1] - rows[k];
                        (b..e).map(|j| sq(e - j - 1 + below)).sum::<f64>()
                    })
                    .sum()
            }
        }
    }

    /// Number of slots (diagonal and off-diagonal blocks, in slot order).
    pub fn num_slots(&self) -> usize {
        self.pairs.len()
    }

    /// Dimension of the matrix.
    pub fn dim(&self) -> usize {
        self.nblocks * B
    }

    /// Slot of the diagonal block `b`.
    pub fn diagonal(&self, b: usize) -> usize {
        b
    }

    /// Zeroed values for this pattern.
    pub fn values(&self) -> BlockValues<B> {
        let (mut offsets, diag) = slot_offsets::<B>(&self.pairs);
        let total = offsets.pop().unwrap_or(0);
        BlockValues {
            vals: vec![0.0; total],
            offsets,
            diag,
        }
    }

    /// The assembled (lower-triangular) sparse matrix.
    pub fn matrix(&self, values: &BlockValues<B>) -> SparseColMat<usize, f64> {
        self.unpermuted(&values.vals)
    }

    /// The unpermuted lower triangle with the slots' values `vals` (its pattern made again: for
    /// inspection and tests, not the factorizations).
    fn unpermuted<T: ComplexField>(&self, vals: &[T]) -> SparseColMat<usize, T> {
        let (symbolic, argsort) = unpermuted_pattern::<B>(self.nblocks, &self.pairs)
            .expect("the pattern was built from these pairs");
        SparseColMat::new_from_argsort(symbolic, &argsort, vals)
            .expect("values match the pattern by construction")
    }

    /// Numeric Cholesky factorization with the stored symbolic analysis (a new factor).
    pub fn factor(&self, values: &BlockValues<B>) -> Result<SpdFactor, String> {
        let mut f = SpdFactor::new(self.llt.clone());
        self.refactor(values, &mut f)?;
        Ok(f)
    }

    /// Numeric Cholesky factorization into an existing factor, reusing its buffers.
    pub fn refactor(&self, values: &BlockValues<B>, f: &mut SpdFactor) -> Result<(), String> {
        if !Arc::ptr_eq(&self.llt, &f.symbolic) {
            *f = SpdFactor::new(self.llt.clone());
        }
        f.factor_assembled(&self.assembly, &values.vals)
    }
}

impl BlockPattern<1> {
    /// Solves the Hermitian positive definite system of this (scalar) pattern with complex values
    /// `vals` (one per slot: the entry `(max, min)` of its pair, so a diagonal slot's must be real)
    /// into `rhs`, by one sparse Cholesky factorization. A complex unknown replaces a 2x2 block whose
    /// blocks are all scaled rotations (e.g. the chordal initialization's rotation system): the
    /// factor of the same ordering has a quarter of the entries and half the flops.
    pub fn solve_hermitian(&self, vals: &[c64], rhs: &mut [c64]) -> Result<(), String> {
        self.factor_hermitian(vals)?.solve_in_place(rhs);
        Ok(())
    }

    /// The Cholesky factor of the Hermitian positive definite matrix of this (scalar) pattern with
    /// complex values `vals` (as in [`BlockPattern::solve_hermitian`]).
    pub fn factor_hermitian(&self, vals: &[c64]) -> Result<SpdFactor<c64>, String> {
        if vals.len() != self.assembly.values() {
            return Err(format!(
                "{} values for a pattern of {} entries",
                vals.len(),
                self.assembly.values()
            ));
        }
        let mut f = SpdFactor::<c64>::new(self.llt.clone());
        f.factor_assembled(&self.assembly, vals)?;
        Ok(f)
    }
}

/// A numeric sparse Cholesky factorization (real symmetric, or complex Hermitian for `c64`), with
/// its buffers kept for refactorization.
pub struct SpdFactor<T = f64> {
    symbolic: Arc<SymbolicCholesky<usize>>,
    numeric: Vec<T>,
    /// The permuted matrix's values, the numeric kernel's input ([`Assembly::fill`]).
    input: Vec<T>,
    scratch: MemBuffer,
    valid: bool,
    /// Fixed at creation, so the scratch always fits.
    par: Par,
}

impl<T: ComplexField + Default + Clone> SpdFactor<T> {
    fn new(symbolic: Arc<SymbolicCholesky<usize>>) -> Self {
        use faer::sparse::linalg::cholesky::{SymbolicCholeskyRaw, simplicial, supernodal};
        let numeric = vec![T::default(); symbolic.len_val()];
        let par = parallelism();
        let req = match symbolic.raw() {
            SymbolicCholeskyRaw::Simplicial(_) => {
                simplicial::factorize_simplicial_numeric_llt_scratch::<usize, T>(symbolic.nrows())
            }
            SymbolicCholeskyRaw::Supernodal(s) => {
                supernodal::factorize_supernodal_numeric_llt_scratch::<usize, T>(
                    s,
                    par,
                    Default::default(),
                )
            }
        };
        SpdFactor {
            symbolic,
            numeric,
            input: Vec::new(),
            scratch: MemBuffer::new(req),
            valid: false,
            par,
        }
    }

    /// Factors the matrix whose blocks' values are `vals` (in `assembly`'s pattern, which the
    /// symbolic analysis was made for) into this factor's buffers: faer's numeric kernel on the
    /// matrix permuted by [`Assembly::fill`], as `factorize_numeric_llt` would call it.
    fn factor_assembled(&mut self, assembly: &Assembly, vals: &[T]) -> Result<(), String> {
        use faer::sparse::linalg::cholesky::{SymbolicCholeskyRaw, simplicial, supernodal};
        self.valid = false;
        assembly.fill(vals, &mut self.input);
        let n = self.symbolic.nrows();
        // SAFETY: `Assembly::new` built the pattern for this symbolic analysis: row indices below
        // `n`, column pointers non-decreasing up to the number of entries, no entry twice.
        let pattern = unsafe {
            faer::sparse::SymbolicSparseColMatRef::new_unchecked(
                n,
                n,
                &assembly.col_ptr,
                None,
                &assembly.row_idx,
            )
        };
        let a = SparseColMatRef::new(pattern, &self.input);
        let stack = MemStack::new(&mut self.scratch);
        match self.symbolic.raw() {
            SymbolicCholeskyRaw::Simplicial(s) => simplicial::factorize_simplicial_numeric_llt(
                &mut self.numeric,
                a,
                Default::default(),
                s,
                stack,
            )
            .map(|_| ()),
            SymbolicCholeskyRaw::Supernodal(s) => supernodal::factorize_supernodal_numeric_llt(
                &mut self.numeric,
                a,
                Default::default(),
                s,
                self.par,
                stack,
                Default::default(),
            )
            .map(|_| ()),
        }
        .map_err(|e| format!("sparse Cholesky failed (matrix not positive definite?): {e:?}"))?;
        self.valid = true;
        Ok(())
    }

    /// `true` when the last factorization succeeded.
    pub fn is_valid(&self) -> bool {
        self.valid
    }

    /// Solves `A x = b` in place (the factorization must be valid).
    pub fn solve_in_place(&self, rhs: &mut [T]) {
        self.solve_many_in_place(rhs, 1);
    }

    /// Solves `A X = B` in place for `ncols` right-hand sides stored column-major (`rhs.len()` is
    /// `dim * ncols`): one pass over the factor for all of them.
    pub fn solve_many_in_place(&self, rhs: &mut [T], ncols: usize) {
        debug_assert!(self.valid);
        if ncols == 0 {
            return;
        }
        let n = rhs.len() / ncols;
        let llt = LltRef::new(&self.symbolic, &self.numeric);
        let mut buf = MemBuffer::new(self.symbolic.solve_in_place_scratch::<T>(ncols, self.par));
        llt.solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(rhs, n, ncols),
            self.par,
            MemStack::new(&mut buf),
        );
    }
}

impl SpdFactor<f64> {
    /// [`SpdFactor::solve_many_in_place`] with the right-hand sides stored row by row: row `i` of
    /// all of them together (`rhs[i * ncols + c]`), as the columns of a column-major `ncols x dim`
    /// matrix are. On a simplicial factor (see [`BlockPatternBuilder::simplicial`]) each entry of
    /// the factor updates up to 8 contiguous values of a row at once (faer's solve updates them one
    /// column at a time, strided by the dimension: SE-Sync's rank-5 preconditioner on city10000
    /// 3.2 -> 1.8 ms per solve, min of 200), with faer's operations in faer's order, so the result
    /// is bit for bit that of `solve_many_in_place` on the transposed layout; on a supernodal
    /// factor faer's solve on a row-major view.
    pub fn solve_rows_in_place(&self, rhs: &mut [f64], ncols: usize) {
        use faer::sparse::linalg::cholesky::SymbolicCholeskyRaw;
        debug_assert!(self.valid);
        if ncols == 0 {
            return;
        }
        let n = rhs.len() / ncols;
        let SymbolicCholeskyRaw::Simplicial(l) = self.symbolic.raw() else {
            let llt = LltRef::new(&self.symbolic, &self.numeric);
            let req = self.symbolic.solve_in_place_scratch::<f64>(ncols, self.par);
            llt.solve_in_place_with_conj(
                Conj::No,
                MatMut::from_row_major_slice_mut(rhs, n, ncols),
                self.par,
                MemStack::new(&mut MemBuffer::new(req)),
            );
            return;
        };
        simplicial_rows_solve::<f64, 1>(l, &self.numeric, self.symbolic.perm(), rhs, ncols);
    }

    /// [`SpdFactor::solve_in_place`] for one right-hand side. On a supernodal factor by plain loops
    /// over each supernode (its dense triangle column by column, its rows below as one product
    /// summed into a contiguous buffer, then scattered forward or gathered backward), without
    /// faer's dispatch to small dense kernels per supernode: city10000_1's Gauss-Newton factor has
    /// 3,821 supernodes of 7.9 columns on average. The same sums in another order, so the result
    /// differs from faer's in the rounding. A simplicial factor takes faer's solve.
    pub fn solve_one_in_place(&self, rhs: &mut [f64]) {
        use faer::sparse::linalg::cholesky::SymbolicCholeskyRaw;
        debug_assert!(self.valid);
        let SymbolicCholeskyRaw::Supernodal(l) = self.symbolic.raw() else {
            return self.solve_in_place(rhs);
        };
        let perm = self.symbolic.perm().map(|p| p.arrays());
        let mut x: Vec<f64> = match perm {
            Some((fwd, _)) => fwd.iter().map(|&i| rhs[i]).collect(),
            None => rhs.to_vec(),
        };
        supernodal_solve(l, &self.numeric, &mut x);
        match perm {
            Some((_, inv)) => rhs.iter_mut().zip(inv).for_each(|(r, &k)| *r = x[k]),
            None => rhs.copy_from_slice(&x),
        }
    }
}

/// `L L^T x = b` in place for one right-hand side, `L` supernodal with values `vals` (each
/// supernode column-major: its columns' diagonal block, then the rows of its pattern).
fn supernodal_solve(
    l: &faer::sparse::linalg::cholesky::supernodal::SymbolicSupernodalCholesky<usize>,
    vals: &[f64],
    x: &mut [f64],
) {
    let (begin, end) = (l.supernode_begin(), l.supernode_end());
    let (row_ptr, rows, val_ptr) = (l.col_ptr_for_row_idx(), l.row_idx(), l.col_ptr_for_val());
    let widest = (0..l.n_supernodes())
        .map(|s| row_ptr[s + 1] - row_ptr[s])
        .max()
        .unwrap_or(0);
    let mut tmp = vec![0.0; widest];
    // Supernode s: columns begin..end, `below` its pattern, `ls` its (w + r) x w values.
    let node = |s: usize| {
        let (b, w) = (begin[s], end[s] - begin[s]);
        let below = &rows[row_ptr[s]..row_ptr[s + 1]];
        (b, w, below, &vals[val_ptr[s]..val_ptr[s + 1]])
    };
    for s in 0..l.n_supernodes() {
        let (b, w, below, ls) = node(s);
        let h = w + below.len();
        let (top, tmp) = (&mut x[b..b + w], &mut tmp[..below.len()]);
        tmp.iter_mut().for_each(|t| *t = 0.0);
        for j in 0..w {
            let col = &ls[j * h..(j + 1) * h];
            let xj = top[j] / col[j];
            top[j] = xj;
            for i in j + 1..w {
                top[i] -= col[i] * xj;
            }
            for (t, &v) in tmp.iter_mut().zip(&col[w..]) {
                *t += v * xj;
            }
        }
        for (&i, &t) in below.iter().zip(tmp.iter()) {
            x[i] -= t;
        }
    }
    for s in (0..l.n_supernodes()).rev() {
        let (b, w, below, ls) = node(s);
        let h = w + below.len();
        let tmp = &mut tmp[..below.len()];
        for (t, &i) in tmp.iter_mut().zip(below) {
            *t = x[i];
        }
        let top = &mut x[b..b + w];
        for j in (0..w).rev() {
            let col = &ls[j * h..(j + 1) * h];
            let mut sum = top[j];
            for (&v, &t) in col[w..].iter().zip(tmp.iter()) {
                sum -= v * t;
            }
            for i in j + 1..w {
                sum -= col[i] * top[i];
            }
            top[j] = sum / col[j];
        }
    }
}

impl SpdFactor<c64> {
    /// Solves the real form of this complex Hermitian system (each entry `a + ib` the 2x2 block
    /// `[[a, -b], [b, a]]`, each unknown `x + iy` the pair of real rows `2v, 2v + 1`) for `ncols`
    /// right-hand sides stored row by row, as [`SpdFactor::solve_rows_in_place`] does on the real
    /// form's own factor: `rhs[(2v + k) * ncols + c]` is part `k` of unknown `v` of right-hand side
    /// `c`. The real form's factor is the realified complex one, so this is the same solve with
    /// half the factor's memory (one row index and two values per complex entry, against four of
    /// each) and half the factorization's flops. On a simplicial factor each entry updates a row's
    /// real and imaginary parts of up to 8 right-hand sides at once; on a supernodal one the
    /// right-hand sides are gathered for faer's solve.
    pub fn solve_real_form_rows_in_place(&self, rhs: &mut [f64], ncols: usize) {
        use faer::sparse::linalg::cholesky::SymbolicCholeskyRaw;
        debug_assert!(self.valid);
        if ncols == 0 {
            return;
        }
        let n = rhs.len() / (2 * ncols);
        let SymbolicCholeskyRaw::Simplicial(l) = self.symbolic.raw() else {
            let mut z: Vec<c64> = (0..n * ncols)
                .map(|k| {
                    let (c, v) = (k / n, k % n);
                    c64::new(rhs[2 * v * ncols + c], rhs[(2 * v + 1) * ncols + c])
                })
                .collect();
            self.solve_many_in_place(&mut z, ncols);
            for (k, zk) in z.iter().enumerate() {
                let (c, v) = (k / n, k % n);
                rhs[2 * v * ncols + c] = zk.re;
                rhs[(2 * v + 1) * ncols + c] = zk.im;
            }
            return;
        };
        simplicial_rows_solve::<c64, 2>(l, &self.numeric, self.symbolic.perm(), rhs, ncols);
    }
}

/// An entry of a simplicial factor in the row-wise solve: real, or complex acting on the real form
/// (a row's `P = 2` parts hold the real and the imaginary parts of its `R` values).
trait RowEntry: Copy {
    /// The (real) diagonal entry's value.
    fn diagonal(self) -> f64;
    /// `x_i -= l x_j`.
    fn sub_mul<const R: usize, const P: usize>(self, xi: &mut [[f64; R]; P], xj: &[[f64; R]; P]);
    /// `acc += conj(l) x_i`.
    fn add_conj_mul<const R: usize, const P: usize>(
        self,
        acc: &mut [[f64; R]; P],
        xi: &[[f64; R]; P],
    );
}

impl RowEntry for f64 {
    fn diagonal(self) -> f64 {
        self
    }

    fn sub_mul<const R: usize, const P: usize>(self, xi: &mut [[f64; R]; P], xj: &[[f64; R]; P]) {
        for c in 0..R {
            xi[0][c] -= self * xj[0][c];
        }
    }

    fn add_conj_mul<const R: usize, const P: usize>(
        self,
        acc: &mut [[f64; R]; P],
        xi: &[[f64; R]; P],
    ) {
        for c in 0..R {
            acc[0][c] += self * xi[0][c];
        }
    }
}

impl RowEntry for c64 {
    fn diagonal(self) -> f64 {
        self.re
    }

    fn sub_mul<const R: usize, const P: usize>(self, xi: &mut [[f64; R]; P], xj: &[[f64; R]; P]) {
        for c in 0..R {
            let (re, im) = (xj[0][c], xj[1][c]);
            xi[0][c] -= self.re * re - self.im * im;
            xi[1][c] -= self.im * re + self.re * im;
        }
    }

    fn add_conj_mul<const R: usize, const P: usize>(
        self,
        acc: &mut [[f64; R]; P],
        xi: &[[f64; R]; P],
    ) {
        for c in 0..R {
            let (re, im) = (xi[0][c], xi[1][c]);
            acc[0][c] += self.re * re + self.im * im;
            acc[1][c] += self.re * im - self.im * re;
        }
    }
}

/// The row-wise solve on a simplicial factor (values `val`, fill-reducing permutation `perm`) of
/// `ncols` right-hand sides stored row by row, `P` real rows per unknown, in groups of up to 8.
fn simplicial_rows_solve<T: RowEntry, const P: usize>(
    l: &faer::sparse::linalg::cholesky::simplicial::SymbolicSimplicialCholesky<usize>,
    val: &[T],
    perm: Option<faer::perm::PermRef<'_, usize>>,
    rhs: &mut [f64],
    ncols: usize,
) {
    let factor = (l.col_ptr(), l.row_idx(), val);
    let perm = perm.map(|p| p.arrays());
    let mut first = 0;
    while first < ncols {
        let cols = Columns {
            rhs: &mut *rhs,
            width: ncols,
            first,
            perm,
        };
        first += match ncols - first {
            1 => simplicial_rows_kernel::<T, 1, P>(factor, cols),
            2 => simplicial_rows_kernel::<T, 2, P>(factor, cols),
            3 => simplicial_rows_kernel::<T, 3, P>(factor, cols),
            4 => simplicial_rows_kernel::<T, 4, P>(factor, cols),
            5 => simplicial_rows_kernel::<T, 5, P>(factor, cols),
            6 => simplicial_rows_kernel::<T, 6, P>(factor, cols),
            7 => simplicial_rows_kernel::<T, 7, P>(factor, cols),
            _ => simplicial_rows_kernel::<T, 8, P>(factor, cols),
        };
    }
}

/// Columns `first..` of a row-major right-hand side with `width` columns, and the factor's
/// fill-reducing permutation (forward, inverse).
struct Columns<'a> {
    rhs: &'a mut [f64],
    width: usize,
    first: usize,
    perm: Option<(&'a [usize], &'a [usize])>,
}

/// `L L^H X = B` in place on `R` columns of a row-major right-hand side (`P` real rows per
/// unknown), `L` a simplicial factor in CSC (`col_ptr`, `row_idx`, `val`; each column's diagonal
/// entry first), the columns gathered in the factor's order and scattered back; returns `R`. The
/// operations are faer's (`faer::sparse::linalg::triangular_solve`): forward, `x_j *= 1 / l_jj`
/// then `x_i -= l_ij x_j` down column `j`; backward, `x_j = (x_j - sum conj(l_ij) x_i) / l_jj`,
/// the sum taken from the column's last entry up.
fn simplicial_rows_kernel<T: RowEntry, const R: usize, const P: usize>(
    (col_ptr, row_idx, val): (&[usize], &[usize], &[T]),
    cols: Columns<'_>,
) -> usize {
    let Columns {
        rhs,
        width,
        first,
        perm,
    } = cols;
    let n = col_ptr.len() - 1;
    let at = |i: usize, k: usize| {
        let row = (P * i + k) * width + first;
        row..row + R
    };
    let mut x: Vec<[[f64; R]; P]> = (0..n)
        .map(|k| {
            let i = perm.map_or(k, |(fwd, _)| fwd[k]);
            std::array::from_fn(|p| std::array::from_fn(|c| rhs[at(i, p)][c]))
        })
        .collect();
    for j in 0..n {
        let (s, e) = (col_ptr[j], col_ptr[j + 1]);
        let d = val[s].diagonal().recip();
        let xj = x[j].map(|part| part.map(|v| v * d));
        x[j] = xj;
        for (&i, &l) in row_idx[s + 1..e].iter().zip(&val[s + 1..e]) {
            l.sub_mul(&mut x[i], &xj);
        }
    }
    for j in (0..n).rev() {
        let (s, e) = (col_ptr[j], col_ptr[j + 1]);
        let mut acc = [[0.0; R]; P];
        for (&i, &l) in row_idx[s + 1..e].iter().zip(&val[s + 1..e]).rev() {
            l.add_conj_mul(&mut acc, &x[i]);
        }
        let d = val[s].diagonal().recip();
        for (xp, ap) in x[j].iter_mut().zip(&acc) {
            for c in 0..R {
                xp[c] = (xp[c] - ap[c]) * d;
            }
        }
    }
    for i in 0..n {
        let k = perm.map_or(i, |(_, inv)| inv[i]);
        for p in 0..P {
            rhs[at(i, p)].copy_from_slice(&x[k][p]);
        }
    }
    R
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix2;

    /// The edges of a `side x side` grid, cell by cell: right, down and (with `diagonal`) down-right.
    fn grid_pairs(side: usize, diagonal: bool) -> Vec<(usize, usize)> {
        let mut pairs = Vec::new();
        for r in 0..side {
            for c in 0..side {
                let k = r * side + c;
                if c + 1 < side {
                    pairs.push((k, k + 1));
                }
                if r + 1 < side {
                    pairs.push((k, k + side));
                    if diagonal && c + 1 < side {
                        pairs.push((k, k + side + 1));
                    }
                }
            }
        }
        pairs
    }

    /// Entry `k` of the test connection Laplacians (one per pair of [`grid_pairs`], diagonal
    /// links included): `-(1 + 0.1 (k mod 7)) e^(0.3 k i)`, with [`grid_diagonal`] added at
    /// both of its ends.
    fn grid_entry(k: usize) -> c64 {
        let (sn, cs) = (0.3 * k as f64).sin_cos();
        c64::new(cs, sn) * -(1.0 + 0.1 * (k % 7) as f64)
    }

    fn grid_diagonal(k: usize) -> f64 {
        1.2 + 0.1 * (k % 7) as f64
    }

    fn is_simplicial<const B: usize>(pat: &BlockPattern<B>) -> bool {
        matches!(
            pat.llt.raw(),
            faer::sparse::linalg::cholesky::SymbolicCholeskyRaw::Simplicial(_)
        )
    }

    /// Pairs, their pattern, and each pair's slot.
    type GridPattern<const B: usize> = (Vec<(usize, usize)>, BlockPattern<B>, Vec<(usize, bool)>);

    /// The pattern of `pairs` over `n` blocks of `B x B` in `ordering`, and each pair's slot.
    fn pattern_of<const B: usize>(
        n: usize,
        pairs: &[(usize, usize)],
        ordering: Ordering,
        simplicial: bool,
    ) -> (BlockPattern<B>, Vec<(usize, bool)>) {
        let mut b = BlockPatternBuilder::<B>::new(n)
            .ordering(ordering)
            .simplicial(simplicial);
        let slots = pairs
            .iter()
            .map(|&(a, c)| b.push_off_diagonal(a, c))
            .collect();
        (b.build().unwrap(), slots)
    }

    /// The AMD-ordered pattern of [`grid_pairs`] (diagonal links included) with `B x B` blocks.
    fn grid_pattern<const B: usize>(side: usize, simplicial: bool) -> GridPattern<B> {
        let pairs = grid_pairs(side, true);
        let (pat, slots) = pattern_of::<B>(side * side, &pairs, Ordering::Amd, simplicial);
        (pairs, pat, slots)
    }

    /// The real form (2x2 blocks `[[a, -b], [b, a]]`) of the connection Laplacian of a
    /// `side x side` grid with diagonal links ([`grid_entry`]), factored (forced simplicial, or
    /// faer's choice), and whether the factor is simplicial.
    fn grid_connection_laplacian(side: usize, simplicial: bool) -> (SpdFactor, bool) {
        let (pairs, pat, slots) = grid_pattern::<2>(side, simplicial);
        let mut v = pat.values();
        for (k, (&(a, c), &(slot, t))) in pairs.iter().zip(&slots).enumerate() {
            let z = grid_entry(k);
            let m = Matrix2::new(z.re, -z.im, z.im, z.re);
            v.add(slot, &if t { m.transpose() } else { m });
            for i in [a, c] {
                v.add(pat.diagonal(i), &(Matrix2::identity() * grid_diagonal(k)));
            }
        }
        (pat.factor(&v).unwrap(), is_simplicial(&pat))
    }

    /// faer's own numeric factorization of `pat`'s matrix with values `vals` (its
    /// `factorize_numeric_llt`, which gathers and permutes the matrix itself).
    fn faer_factor<T: ComplexField + Default + Clone, const B: usize>(
        pat: &BlockPattern<B>,
        vals: &[T],
    ) -> Vec<T> {
        let m = pat.unpermuted(vals);
        let mut numeric = vec![T::default(); pat.llt.len_val()];
        let req = pat
            .llt
            .factorize_numeric_llt_scratch::<T>(Par::Seq, Default::default());
        pat.llt
            .factorize_numeric_llt(
                &mut numeric,
                m.as_ref(),
                Side::Lower,
                Default::default(),
                Par::Seq,
                MemStack::new(&mut MemBuffer::new(req)),
                Default::default(),
            )
            .unwrap();
        numeric
    }

    #[test]
    fn the_assembled_matrix_factors_as_faers_own_permutation_does_bit_for_bit() {
        // A 30x30 grid with diagonal links, every tenth pair pushed twice (once reversed), under
        // each ordering path (the block AMD expanded, faer's scalar AMD) and both kinds of factor
        // (faer's choice is supernodal here).
        for (simplicial, ordering) in [
            (true, Ordering::Amd),
            (false, Ordering::Amd),
            (true, Ordering::AutoScalarAmd),
            (false, Ordering::AutoScalarAmd),
        ] {
            let side = 30;
            let mut pairs = grid_pairs(side, true);
            let repeated: Vec<_> = pairs.iter().step_by(10).map(|&(a, c)| (c, a)).collect();
            pairs.extend(repeated);
            let (pat, slots) = pattern_of::<3>(side * side, &pairs, ordering, simplicial);
            assert_eq!(is_simplicial(&pat), simplicial);
            let mut v = pat.values();
            for (k, (&(a, c), &(slot, t))) in pairs.iter().zip(&slots).enumerate() {
                let m = SMatrix::<f64, 3, 3>::from_fn(|r, q| {
                    -0.1 - 0.01 * ((k + 3 * r + 7 * q) % 11) as f64
                });
                v.add(slot, &if t { m.transpose() } else { m });
                for i in [a, c] {
                    let d = SMatrix::<f64, 3, 3>::from_fn(|r, q| if r == q { 2.0 } else { 0.05 });
                    v.add(pat.diagonal(i), &(d * grid_diagonal(k)));
                }
            }
            let f = pat.factor(&v).unwrap();
            assert!(
                f.numeric == faer_factor(&pat, &v.vals),
                "{simplicial} {ordering:?}"
            );
            // Complex Hermitian values on the scalar pattern: mirrored entries are conjugated.
            let (pat, slots) = pattern_of::<1>(side * side, &pairs, ordering, simplicial);
            let mut vals = vec![c64::new(0.0, 0.0); pat.num_slots()];
            for (k, (&(a, c), &(slot, t))) in pairs.iter().zip(&slots).enumerate() {
                let z = grid_entry(k);
                vals[slot] += if t { z.conj() } else { z };
                for i in [a, c] {
                    vals[pat.diagonal(i)] += c64::new(grid_diagonal(k), 0.0);
                }
            }
            let f = pat.factor_hermitian(&vals).unwrap();
            assert!(
                f.numeric == faer_factor(&pat, &vals),
                "{simplicial} {ordering:?}"
            );
        }
    }

    /// The linear-time pattern is faer's own from the scalar index pairs: every diagonal block,
    /// pairs in a scrambled order, some pushed twice (once reversed), for 1x1 to 3x3 blocks.
    fn lower_pattern_case<const B: usize>() {
        let side = 12;
        let mut builder = BlockPatternBuilder::<B>::new(side * side);
        let mut pairs = grid_pairs(side, true);
        pairs.reverse();
        pairs.rotate_left(37);
        let repeated: Vec<_> = pairs.iter().step_by(7).map(|&(a, c)| (c, a)).collect();
        pairs.extend(repeated);
        for &(a, c) in &pairs {
            builder.push_off_diagonal(a, c);
        }
        let sorted_slots = slots_by_column(builder.nblocks, &builder.pairs);
        let fast = lower_pattern::<B>(builder.nblocks, &builder.pairs, &sorted_slots);
        let (sorted, _) = unpermuted_pattern::<B>(builder.nblocks, &builder.pairs).unwrap();
        assert_eq!(
            fast.as_ref().col_ptr(),
            sorted.as_ref().col_ptr(),
            "B = {B}"
        );
        assert_eq!(
            fast.as_ref().row_idx(),
            sorted.as_ref().row_idx(),
            "B = {B}"
        );
        assert_eq!(fast.as_ref().col_nnz(), None);
    }

    #[test]
    fn the_counting_sort_pattern_is_faers_sorted_pattern() {
        lower_pattern_case::<1>();
        lower_pattern_case::<2>();
        lower_pattern_case::<3>();
    }

    #[test]
    fn edge_order_is_the_stable_sort_by_the_new_ends() {
        // Parallel and reversed edges (equal keys) must keep their given order.
        let side = 12;
        let mut pairs = grid_pairs(side, false);
        pairs.extend_from_within(..40);
        pairs.extend(
            pairs[40..80]
                .iter()
                .map(|&(a, b)| (b, a))
                .collect::<Vec<_>>(),
        );
        let free: Vec<Option<usize>> = (0..side * side).map(Some).collect();
        let order = Renumbering::bandwidth(&free, &pairs);
        let key = |k: usize| {
            let (a, b) = (order.at[pairs[k].0], order.at[pairs[k].1]);
            (a.min(b), a.max(b))
        };
        let mut expected: Vec<usize> = (0..pairs.len()).collect();
        expected.sort_by_key(|&k| key(k));
        assert_eq!(order.edge_order(&pairs), expected);
    }

    #[test]
    fn bandwidth_ordering_is_a_permutation_that_narrows_a_shuffled_grid() {
        // A 30x30 grid under a scrambled numbering, plus a separate 3-block path and an isolated
        // block: the order covers every block once, and the grid's bandwidth falls to its side.
        let side = 30;
        let n = side * side + 4;
        let label = |k: usize| (k * 7919) % (side * side);
        let mut pairs: Vec<(usize, usize)> = grid_pairs(side, false)
            .into_iter()
            .map(|(a, b)| (label(a), label(b)))
            .collect();
        let base = side * side;
        pairs.extend([(base, base + 1), (base + 2, base + 1), (base, base)]);
        let perm = bandwidth_ordering(n, &pairs);
        let mut sorted = perm.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..n).collect::<Vec<_>>());
        let at = inverse_permutation(&perm);
        let width = |at: &dyn Fn(usize) -> usize| {
            pairs
                .iter()
                .map(|&(a, b)| at(a).abs_diff(at(b)))
                .max()
                .unwrap()
        };
        assert!(width(&|v| v) > 10 * side);
        assert!(width(&|v| at[v]) <= 2 * side, "{}", width(&|v| at[v]));
    }

    #[test]
    fn block_system_matches_dense_solve() {
        // A 3-block chain plus a closure, block size 2.
        let mut b = BlockPatternBuilder::<2>::new(3);
        let (s01, t01) = b.push_off_diagonal(0, 1);
        let (s12, t12) = b.push_off_diagonal(2, 1);
        let (s02, t02) = b.push_off_diagonal(0, 2);
        let pat = b.build().unwrap();
        let mut v = pat.values();
        let d = Matrix2::new(4.0, 0.5, 0.5, 3.0);
        for k in 0..3 {
            v.add(pat.diagonal(k), &(d * (k as f64 + 1.0)));
        }
        let o = Matrix2::new(-0.3, 0.2, 0.1, -0.4);
        // The block (a, b) = o; stored transposed when a < b.
        for (s, t) in [(s01, t01), (s12, t12), (s02, t02)] {
            v.add(s, &if t { o.transpose() } else { o });
        }
        let mut dense = nalgebra::DMatrix::<f64>::zeros(6, 6);
        for k in 0..3 {
            dense
                .view_mut((2 * k, 2 * k), (2, 2))
                .copy_from(&(d * (k as f64 + 1.0)));
        }
        for (a, bb) in [(0, 1), (2, 1), (0, 2)] {
            dense.view_mut((2 * a, 2 * bb), (2, 2)).copy_from(&o);
            dense
                .view_mut((2 * bb, 2 * a), (2, 2))
                .copy_from(&o.transpose());
        }
        let rhs: Vec<f64> = (0..6).map(|k| k as f64 - 2.5).collect();
        let mut x = rhs.clone();
        pat.factor(&v).unwrap().solve_in_place(&mut x);
        let xd = dense
            .lu()
            .solve(&nalgebra::DVector::from_vec(rhs.clone()))
            .unwrap();
        for k in 0..6 {
            assert!((x[k] - xd[k]).abs() < 1e-12, "{k}: {} vs {}", x[k], xd[k]);
        }
        // Several right-hand sides at once give the same columns.
        let mut many: Vec<f64> = rhs
            .iter()
            .copied()
            .chain(rhs.iter().map(|v| 2.0 * v))
            .collect();
        pat.factor(&v).unwrap().solve_many_in_place(&mut many, 2);
        for k in 0..6 {
            assert!((many[k] - xd[k]).abs() < 1e-12 && (many[6 + k] - 2.0 * xd[k]).abs() < 1e-12);
        }
    }

    #[test]
    fn a_row_wise_solve_is_the_column_wise_solve_bit_for_bit_on_a_simplicial_factor() {
        // A 30x30 grid's connection Laplacian, factored simplicial (the row-wise kernel) and by
        // faer's choice (supernodal here).
        let side = 30;
        let n = side * side;
        let (simp, is_simp) = grid_connection_laplacian(side, true);
        let (auto, auto_simp) = grid_connection_laplacian(side, false);
        assert!(
            is_simp && !auto_simp,
            "one simplicial and one supernodal factor"
        );
        let dim = 2 * n;
        for ncols in [1, 2, 3, 5, 8, 11, 17] {
            // Column c of the right-hand side, column-major, and the same row by row.
            let col: Vec<f64> = (0..dim * ncols)
                .map(|k| ((k * 7919) % 1013) as f64 / 1013.0 - 0.5)
                .collect();
            let rows_of = |col: &[f64]| -> Vec<f64> {
                (0..dim * ncols)
                    .map(|k| col[(k % ncols) * dim + k / ncols])
                    .collect()
            };
            for (f, exact) in [(&simp, true), (&auto, false)] {
                let mut want = col.clone();
                f.solve_many_in_place(&mut want, ncols);
                let mut got = rows_of(&col);
                f.solve_rows_in_place(&mut got, ncols);
                let want = rows_of(&want);
                for (k, (g, w)) in got.iter().zip(&want).enumerate() {
                    if exact {
                        assert_eq!(g.to_bits(), w.to_bits(), "ncols {ncols}, entry {k}");
                    } else {
                        assert!(
                            (g - w).abs() <= 1e-12 * w.abs().max(1.0),
                            "ncols {ncols}, {k}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn the_one_right_hand_side_supernodal_solve_is_the_factor_solve() {
        // A 40x40 grid's connection Laplacian (faer's choice of factor: supernodal, AMD-permuted)
        // and a forced simplicial one, which takes faer's solve.
        for simplicial in [false, true] {
            let (f, is_simp) = grid_connection_laplacian(40, simplicial);
            assert_eq!(is_simp, simplicial);
            let n = 2 * 40 * 40;
            let b: Vec<f64> = (0..n).map(|k| (0.37 * k as f64).sin() + 0.1).collect();
            let (mut faer_x, mut ours) = (b.clone(), b.clone());
            f.solve_in_place(&mut faer_x);
            f.solve_one_in_place(&mut ours);
            let scale = faer_x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let err = faer_x
                .iter()
                .zip(&ours)
                .fold(0.0f64, |m, (p, q)| m.max((p - q).abs()));
            assert!(scale > 0.0 && err <= 1e-12 * scale, "{err:e} of {scale:e}");
            if simplicial {
                assert_eq!(faer_x, ours);
            }
        }
    }

    #[test]
    fn the_complex_real_form_solve_is_the_real_solve_of_the_realified_matrix() {
        // A Hermitian connection-Laplacian-like matrix on a 60x60 grid with diagonal links, as a
        // complex scalar pattern (simplicial, and faer's choice: supernodal) and as its real form
        // with 2x2 blocks [[a, -b], [b, a]].
        let side = 60;
        let n = side * side;
        let complex = |simplicial: bool| {
            let (pairs, pat, slots) = grid_pattern::<1>(side, simplicial);
            let mut vals = vec![c64::new(0.0, 0.0); pat.num_slots()];
            for (k, (&(a, c), &(slot, t))) in pairs.iter().zip(&slots).enumerate() {
                // Entry (a, c) is `grid_entry(k)`; the slot holds (max, min).
                let z = grid_entry(k);
                vals[slot] += if t { z.conj() } else { z };
                vals[pat.diagonal(a)].re += grid_diagonal(k);
                vals[pat.diagonal(c)].re += grid_diagonal(k);
            }
            (pat.factor_hermitian(&vals).unwrap(), is_simplicial(&pat))
        };
        let (simp, is_simp) = complex(true);
        let (auto, auto_simp) = complex(false);
        assert!(
            is_simp && !auto_simp,
            "one simplicial and one supernodal factor"
        );
        let (real, _) = grid_connection_laplacian(side, false);
        for ncols in [1, 2, 5, 8, 11] {
            let rhs: Vec<f64> = (0..2 * n * ncols)
                .map(|k| ((k * 7919) % 1013) as f64 / 1013.0 - 0.5)
                .collect();
            let mut want = rhs.clone();
            real.solve_rows_in_place(&mut want, ncols);
            for f in [&simp, &auto] {
                let mut got = rhs.clone();
                f.solve_real_form_rows_in_place(&mut got, ncols);
                for (k, (g, w)) in got.iter().zip(&want).enumerate() {
                    assert!(
                        (g - w).abs() <= 1e-11 * w.abs().max(1.0),
                        "ncols {ncols}, entry {k}: {g} against {w}"
                    );
                }
            }
        }
    }

    #[test]
    fn low_degree_vertices_are_eliminated_first_and_the_order_solves() {
        // A 12x12 grid (its corners have degree 2), a chain between two grid vertices, a chain
        // from a grid vertex back to itself, a dangling chain ending in a leaf, a separate cycle
        // of four and an isolated vertex.
        let side = 12;
        let mut pairs = grid_pairs(side, false);
        let mut n = side * side;
        let mut path = |from: usize, len: usize, to: Option<usize>, pairs: &mut Vec<_>| {
            let mut prev = from;
            for _ in 0..len {
                pairs.push((prev, n));
                prev = n;
                n += 1;
            }
            if let Some(t) = to {
                pairs.push((prev, t));
            }
        };
        path(13, 5, Some(100), &mut pairs);
        path(50, 3, Some(50), &mut pairs);
        path(70, 4, None, &mut pairs);
        let cycle = n;
        pairs.extend([
            (cycle, cycle + 1),
            (cycle + 1, cycle + 2),
            (cycle + 2, cycle + 3),
        ]);
        pairs.push((cycle + 3, cycle));
        n += 5;
        let (xadj, adj) = block_graph(n, &pairs);
        let deg = |v: usize| xadj[v + 1] - xadj[v];
        // The chains are the degree-2 vertices (the corners, 5 + 3 + 3 chain vertices, the cycle);
        // each joins its ends: the corners' neighbours, 13 - 100 and 70 - the leaf.
        let (first, eliminated, fill) = chains(n, &xadj, &adj);
        let deg2: Vec<usize> = (0..n).filter(|&v| deg(v) == 2).collect();
        let mut sorted = first.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, deg2);
        assert_eq!(deg2.len(), 4 + 5 + 3 + 3 + 4);
        assert_eq!(fill.len(), 4 + 1 + 1);
        assert!(fill.contains(&(13, 100)) || fill.contains(&(100, 13)));
        // Then vertices of degree at most 3 in what remains, no two of them adjacent.
        let (kept, x1, a1) = remaining_graph(&xadj, &adj, &eliminated, &fill);
        assert_eq!(kept.len(), n - deg2.len());
        let (second, _, _) = independent_low_degree(kept.len(), &x1, &a1, 3);
        assert!(!second.is_empty());
        for &v in &second {
            let nbrs = &a1[x1[v]..x1[v + 1]];
            assert!(nbrs.len() <= 3 && second.iter().all(|w| !nbrs.contains(w)));
        }
        let perm = low_degree_then_metis(n, &xadj, &adj).unwrap();
        let mut sorted = perm.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..n).collect::<Vec<_>>());
        assert_eq!(perm[..first.len()], first[..]);
        let at_second: Vec<usize> = second.iter().map(|&v| kept[v]).collect();
        assert_eq!(perm[first.len()..first.len() + second.len()], at_second[..]);
        // The order factors the graph's Laplacian plus the identity, and the solve is exact.
        let mut b = BlockPatternBuilder::<1>::new(n).ordering(Ordering::NestedDissection);
        let slots: Vec<_> = pairs
            .iter()
            .map(|&(i, j)| b.push_off_diagonal(i, j).0)
            .collect();
        let pat = b.build().unwrap();
        let mut v = pat.values();
        let mut dense = nalgebra::DMatrix::<f64>::identity(n, n);
        for k in 0..n {
            v.vals[pat.diagonal(k)] = 1.0;
        }
        for (&(i, j), &slot) in pairs.iter().zip(&slots) {
            v.vals[pat.diagonal(i)] += 1.0;
            v.vals[pat.diagonal(j)] += 1.0;
            v.vals[slot] -= 1.0;
            dense[(i, i)] += 1.0;
            dense[(j, j)] += 1.0;
            dense[(i, j)] -= 1.0;
            dense[(j, i)] -= 1.0;
        }
        let rhs: Vec<f64> = (0..n).map(|k| (k as f64 * 0.37).sin()).collect();
        let mut x = rhs.clone();
        pat.factor(&v).unwrap().solve_in_place(&mut x);
        let r = &dense * nalgebra::DVector::from_vec(x) - nalgebra::DVector::from_vec(rhs);
        assert!(r.amax() < 1e-12, "{}", r.amax());
    }

    #[test]
    fn a_block_outside_the_pattern_is_an_error_not_a_panic() {
        let mut b = BlockPatternBuilder::<3>::new(2);
        b.pairs.push((2, 0));
        let e = b.build().err().expect("a block row past the pattern");
        assert!(
            e.contains("block (2, 0) outside a pattern of 2 block rows"),
            "{e}"
        );
    }

    #[test]
    fn indefinite_matrix_is_an_error_not_a_panic() {
        let b = BlockPatternBuilder::<2>::new(1);
        let pat = b.build().unwrap();
        let mut v = pat.values();
        v.add(0, &Matrix2::new(1.0, 0.0, 0.0, -1.0));
        assert!(pat.factor(&v).is_err());
    }
}
