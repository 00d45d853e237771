//! Block-sparse symmetric positive definite systems on faer's sparse Cholesky.
//!
//! The sparsity pattern (and faer's symbolic factorization with its fill-reducing ordering) is built
//! once from the block pairs; each numeric factorization then only refills values, as faer intends
//! (`SymbolicLlt` once, `Llt::try_new_with_symbolic` per iteration).

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::cholesky::{LltRef, SymbolicCholesky, factorize_symbolic_cholesky};
use faer::sparse::{Argsort, Pair, SparseColMat, SymbolicSparseColMat};
use faer::{Conj, MatMut, Par, Side};
use nalgebra::SMatrix;
use std::sync::Arc;

/// Pattern of a symmetric matrix made of `B x B` blocks; only the lower triangle is stored.
///
/// Blocks are addressed by the slot returned from [`BlockPattern::diagonal`] /
/// [`BlockPattern::push_off_diagonal`]; values are accumulated in a [`BlockValues`] and summed by
/// faer (duplicates, e.g. parallel edges, are allowed).
#[derive(Clone)]
pub struct BlockPattern<const B: usize> {
    nblocks: usize,
    /// Block pairs `(row_block, col_block)` with `row_block >= col_block`, in slot order.
    pairs: Vec<(usize, usize)>,
    symbolic: SymbolicSparseColMat<usize>,
    argsort: Argsort<usize>,
    llt: Arc<SymbolicCholesky<usize>>,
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

/// Builder of a [`BlockPattern`].
pub struct BlockPatternBuilder<const B: usize> {
    nblocks: usize,
    pairs: Vec<(usize, usize)>,
}

impl<const B: usize> BlockPatternBuilder<B> {
    /// A pattern over `nblocks` block rows, with every diagonal block present (slots `0..nblocks`).
    pub fn new(nblocks: usize) -> Self {
        BlockPatternBuilder {
            nblocks,
            pairs: (0..nblocks).map(|b| (b, b)).collect(),
        }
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
        let mut idx = Vec::new();
        for &(rb, cb) in &self.pairs {
            for c in 0..B {
                let r0 = if rb == cb { c } else { 0 };
                for r in r0..B {
                    idx.push(Pair::new(rb * B + r, cb * B + c));
                }
            }
        }
        let (symbolic, argsort) =
            SymbolicSparseColMat::try_new_from_indices(n, n, &idx).map_err(|e| format!("{e:?}"))?;
        let llt = factorize_symbolic_cholesky(
            symbolic.as_ref(),
            Side::Lower,
            Default::default(),
            Default::default(),
        )
        .map_err(|e| format!("{e:?}"))?;
        Ok(BlockPattern {
            nblocks: self.nblocks,
            pairs: self.pairs,
            symbolic,
            argsort,
            llt: Arc::new(llt),
        })
    }
}

impl<const B: usize> BlockPattern<B> {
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
        let mut offsets = Vec::with_capacity(self.pairs.len());
        let mut diag = Vec::with_capacity(self.pairs.len());
        let mut o = 0;
        for &(r, c) in &self.pairs {
            offsets.push(o);
            diag.push(r == c);
            o += if r == c { B * (B + 1) / 2 } else { B * B };
        }
        BlockValues {
            vals: vec![0.0; o],
            offsets,
            diag,
        }
    }

    /// The assembled (lower-triangular) sparse matrix.
    pub fn matrix(&self, values: &BlockValues<B>) -> SparseColMat<usize, f64> {
        SparseColMat::new_from_argsort(self.symbolic.clone(), &self.argsort, &values.vals)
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
        f.valid = false;
        let m = self.matrix(values);
        let stack = MemStack::new(&mut f.scratch);
        f.symbolic
            .factorize_numeric_llt::<f64>(
                &mut f.numeric,
                m.as_ref(),
                Side::Lower,
                Default::default(),
                Par::Seq,
                stack,
                Default::default(),
            )
            .map_err(|e| {
                format!("sparse Cholesky failed (matrix not positive definite?): {e:?}")
            })?;
        f.valid = true;
        Ok(())
    }
}

/// A numeric sparse Cholesky factorization, with its buffers kept for refactorization.
pub struct SpdFactor {
    symbolic: Arc<SymbolicCholesky<usize>>,
    numeric: Vec<f64>,
    scratch: MemBuffer,
    valid: bool,
}

impl SpdFactor {
    fn new(symbolic: Arc<SymbolicCholesky<usize>>) -> Self {
        let numeric = vec![0.0; symbolic.len_val()];
        let req = symbolic.factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default());
        SpdFactor {
            symbolic,
            numeric,
            scratch: MemBuffer::new(req),
            valid: false,
        }
    }

    /// `true` when the last factorization succeeded.
    pub fn is_valid(&self) -> bool {
        self.valid
    }

    /// Solves `A x = b` in place (the factorization must be valid).
    pub fn solve_in_place(&self, rhs: &mut [f64]) {
        self.solve_many_in_place(rhs, 1);
    }

    /// Solves `A X = B` in place for `ncols` right-hand sides stored column-major (`rhs.len()` is
    /// `dim * ncols`): one pass over the factor for all of them.
    pub fn solve_many_in_place(&self, rhs: &mut [f64], ncols: usize) {
        debug_assert!(self.valid);
        if ncols == 0 {
            return;
        }
        let n = rhs.len() / ncols;
        let llt = LltRef::new(&self.symbolic, &self.numeric);
        let mut buf = MemBuffer::new(self.symbolic.solve_in_place_scratch::<f64>(ncols, Par::Seq));
        llt.solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(rhs, n, ncols),
            Par::Seq,
            MemStack::new(&mut buf),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix2;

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
    fn indefinite_matrix_is_an_error_not_a_panic() {
        let b = BlockPatternBuilder::<2>::new(1);
        let pat = b.build().unwrap();
        let mut v = pat.values();
        v.add(0, &Matrix2::new(1.0, 0.0, 0.0, -1.0));
        assert!(pat.factor(&v).is_err());
    }
}
