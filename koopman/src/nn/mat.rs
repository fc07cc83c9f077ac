//! Views of flat buffers as faer matrices.
//!
//! A batch is *feature-major*: the `d x n` matrix of `n` samples (columns) of a `d`-dimensional
//! space is stored row by row with leading dimension `ld >= n`, element `(f, j)` at `f ld + j`,
//! so one feature of all samples is contiguous. Row blocks (an isotypic component) and column
//! blocks (one time step of a batch of windows) are strided views that faer multiplies without
//! copying. Weights (`Theta`, dense blocks) are column-major.

use faer::{Accum, MatMut, MatRef, Par};

use super::Precision;
use crate::real::Real;

/// A work buffer (a batch of activations, gradients) whose first value starts on a 64-byte
/// boundary, so that the rows of a feature-major batch of `16 j` samples all start on cache lines:
/// AMX tile loads and stores of rows that straddle two lines run at a third of the speed
/// ([`crate::bf16`]), and the allocator only promises 16 bytes.
pub(crate) type Buf<T> = aligned_vec::AVec<T, aligned_vec::ConstAlign<64>>;

/// `len` zeros in a [`Buf`].
pub(crate) fn zeros<T: Real>(len: usize) -> Buf<T> {
    Buf::from_iter(64, std::iter::repeat_n(T::ZERO, len))
}

/// `dst = [dst +] alpha lhs rhs` with faer, then [`clean_vector_state`]. Every product of the
/// crate's hot path goes through here.
#[inline]
pub(crate) fn gemm<T: Real>(
    dst: MatMut<'_, T>,
    accum: Accum,
    lhs: MatRef<'_, T>,
    rhs: MatRef<'_, T>,
    alpha: T,
    par: Par,
) {
    faer::linalg::matmul::matmul(dst, accum, lhs, rhs, alpha, par);
    clean_vector_state();
}

/// How a layer's products run: their parallelism and precision.
#[derive(Clone, Copy, Debug)]
pub(crate) struct How {
    pub par: Par,
    pub precision: Precision,
    /// With bf16: every product in bf16, not only those whose sizes make it pay
    /// ([`crate::bf16::pays`]).
    pub bf16_everywhere: bool,
}

impl How {
    pub fn new(par: Par, precision: Precision) -> How {
        How { par, precision, bf16_everywhere: false }
    }

    /// Whether the `m x n` product over `k` runs in bf16.
    #[inline]
    pub fn bf16(self, m: usize, k: usize, n: usize) -> bool {
        self.precision == Precision::Bf16 && (self.bf16_everywhere || crate::bf16::pays(m, k, n))
    }
}

/// `dst = [dst +] alpha lhs rhs` at `how.precision`: f32 through [`gemm`], bf16 through
/// [`Real::gemm_bf16`] (sequential: the training step's tasks are its parallelism) where bf16
/// pays for the product's sizes, or everywhere when `how` says so.
#[inline]
pub(crate) fn product<T: Real>(
    how: How,
    dst: MatMut<'_, T>,
    accum: Accum,
    lhs: MatRef<'_, T>,
    rhs: MatRef<'_, T>,
    alpha: T,
) {
    if how.bf16(dst.nrows(), lhs.ncols(), dst.ncols()) {
        T::gemm_bf16(dst, accum, lhs, rhs, alpha);
        clean_vector_state();
    } else {
        gemm(dst, accum, lhs, rhs, alpha, how.par);
    }
}

/// [`product`] with a weight as the left operand, `(weight, packed)`: bf16 products take the
/// weight packed beforehand when there is one (the same bits as packing it here).
#[inline]
pub(crate) fn product_w<T: Real>(
    how: How,
    dst: MatMut<'_, T>,
    accum: Accum,
    (lhs, packed): (MatRef<'_, T>, Option<&crate::bf16::PackedLhs>),
    rhs: MatRef<'_, T>,
    alpha: T,
) {
    match packed {
        Some(p) if how.bf16(dst.nrows(), lhs.ncols(), dst.ncols()) => {
            assert_eq!(p.dims(), (lhs.nrows(), lhs.ncols()), "packed weight of another shape");
            T::gemm_bf16_packed(dst, accum, p, rhs, alpha);
            clean_vector_state();
        }
        _ => product(how, dst, accum, lhs, rhs, alpha),
    }
}

/// One small `f32` product on the calling thread, so that faer's thread-local packing buffer
/// exists before the thread's first real product (see [`crate::par::Threads::new`]).
/// Also gives the thread its bf16 packing buffers ([`crate::bf16::reserve_thread`]).
pub(crate) fn warm_up_thread() {
    let a = faer::Mat::<f32>::from_fn(64, 64, |i, j| (i + j) as f32);
    let mut c = faer::Mat::<f32>::zeros(64, 64);
    gemm(c.as_mut(), Accum::Replace, a.as_ref(), a.as_ref(), 1.0, Par::Seq);
    if crate::bf16::isa().is_ok() {
        crate::bf16::reserve_thread(crate::bf16::RESERVED_VALUES);
    }
}

/// Clears the upper halves of the vector registers (`vzeroupper`).
///
/// faer's x86 kernels use 256/512-bit registers and return with their upper halves dirty. The
/// rest of this crate is compiled for baseline x86-64 (legacy SSE encoding), and on recent Intel
/// cores SSE code running with a dirty upper state is penalised: we measured the scalar ELU
/// loop 50 times slower after one matrix product. Clearing the state costs about a cycle. (The
/// crate's own SIMD kernels in [`super::simd`] are compiled code, which clears it on return.)
#[inline]
pub(crate) fn clean_vector_state() {
    #[cfg(target_arch = "x86_64")]
    if let Some(simd) = faer::traits::pulp::x86::V3::try_new() {
        simd.avx._mm256_zeroupper();
    }
}

/// The dense (`ld = n`) feature-major `d x n` matrix at the start of `s`.
#[inline]
pub(crate) fn feature_major<T>(s: &[T], d: usize, n: usize) -> MatRef<'_, T> {
    MatRef::from_row_major_slice(&s[..d * n], d, n)
}

/// The mutable dense feature-major `d x n` matrix at the start of `s`.
#[inline]
pub(crate) fn feature_major_mut<T>(s: &mut [T], d: usize, n: usize) -> MatMut<'_, T> {
    MatMut::from_row_major_slice_mut(&mut s[..d * n], d, n)
}

/// The row length of a network's work buffers for batches of `n` samples: `n` rounded up to
/// 16, so that with a 64-byte-aligned [`Buf`] every row of `f32` starts on a cache line (the
/// padding is never read or written).
#[inline]
pub(crate) fn padded(n: usize) -> usize {
    dha_vocab::sizes::padded(n)
}

/// The feature-major `d x n` matrix at the start of `s` with rows `ld >= n` values apart.
#[inline]
pub(crate) fn rows<T>(s: &[T], d: usize, n: usize, ld: usize) -> MatRef<'_, T> {
    MatRef::from_row_major_slice(&s[..d * ld], d, ld).subcols(0, n)
}

/// The mutable feature-major `d x n` matrix at the start of `s` with rows `ld >= n` values
/// apart. (Not faer's `from_row_major_slice_with_stride_mut`, which in faer 0.24.4 builds a
/// column-major view.)
#[inline]
pub(crate) fn rows_mut<T>(s: &mut [T], d: usize, n: usize, ld: usize) -> MatMut<'_, T> {
    MatMut::from_row_major_slice_mut(&mut s[..d * ld], d, ld).subcols_mut(0, n)
}

/// Row `r` of a feature-major matrix (column stride 1) as a slice.
#[inline]
pub(crate) fn row_of<T>(m: MatRef<'_, T>, r: usize) -> &[T] {
    if m.ncols() == 0 {
        return &[];
    }
    m.row(r).try_as_row_major().expect("a feature-major matrix has contiguous rows").as_slice()
}

/// Row `r` of a mutable feature-major matrix as a slice.
#[inline]
pub(crate) fn row_of_mut<T>(m: MatMut<'_, T>, r: usize) -> &mut [T] {
    if m.ncols() == 0 {
        return &mut [];
    }
    m.row_mut(r).try_as_row_major_mut().expect("a feature-major matrix has contiguous rows").as_slice_mut()
}

/// The whole `nr x nc` column-major matrix at the start of `s` (a weight).
#[inline]
pub(crate) fn mat<T>(s: &[T], nr: usize, nc: usize) -> MatRef<'_, T> {
    MatRef::from_column_major_slice(&s[..nr * nc], nr, nc)
}

/// The whole mutable `nr x nc` column-major matrix at the start of `s`.
#[inline]
pub(crate) fn mat_mut<T>(s: &mut [T], nr: usize, nc: usize) -> MatMut<'_, T> {
    MatMut::from_column_major_slice_mut(&mut s[..nr * nc], nr, nc)
}

/// The feature-major `out` (`d x n`) of the `n` sample-major samples in `x`.
pub(crate) fn to_feature_major<T: Copy>(x: &[T], mut out: MatMut<'_, T>) {
    let (d, n) = (out.nrows(), out.ncols());
    for (j, s) in x[..d * n].chunks_exact(d).enumerate() {
        for (f, &v) in s.iter().enumerate() {
            out[(f, j)] = v;
        }
    }
}
