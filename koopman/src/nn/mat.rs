//! Views of flat column-major buffers as faer matrices.
//!
//! Every activation buffer holds `dim x n` values, column `j` (one sample) at `j dim ..`. Row
//! blocks of such a buffer are strided views (column stride `dim`), which faer multiplies
//! without copying.

use faer::{Accum, MatMut, MatRef, Par};

use crate::real::Real;

/// `dst = [dst +] alpha lhs rhs` with faer, then [`clean_vector_state`]. Every product of the
/// crate's hot path goes through here.
#[inline]
pub(crate) fn gemm<T: Real>(dst: MatMut<'_, T>, accum: Accum, lhs: MatRef<'_, T>, rhs: MatRef<'_, T>, alpha: T, par: Par) {
    faer::linalg::matmul::matmul(dst, accum, lhs, rhs, alpha, par);
    clean_vector_state();
}

/// Clears the upper halves of the vector registers (`vzeroupper`).
///
/// faer's x86 kernels use 256/512-bit registers and return with their upper halves dirty. The
/// rest of this crate is compiled for baseline x86-64 (legacy SSE encoding), and on recent Intel
/// cores SSE code running with a dirty upper state is penalised: we measured the scalar ELU
/// loop 50 times slower after one matrix product. Clearing the state costs about a cycle.
#[inline]
pub(crate) fn clean_vector_state() {
    #[cfg(target_arch = "x86_64")]
    if let Some(simd) = faer::traits::pulp::x86::V3::try_new() {
        simd.avx._mm256_zeroupper();
    }
}

/// Rows `r0 .. r0 + nr` of the `ld x n` column-major matrix stored in `s`.
#[inline]
pub(crate) fn rows<T>(s: &[T], ld: usize, r0: usize, nr: usize, n: usize) -> MatRef<'_, T> {
    if nr == 0 || n == 0 {
        return MatRef::from_column_major_slice(&s[..0], nr, n);
    }
    debug_assert!(r0 + nr <= ld && s.len() >= ld * (n - 1) + r0 + nr);
    MatRef::from_column_major_slice_with_stride(&s[r0..], nr, n, ld)
}

/// Mutable rows `r0 .. r0 + nr` of the `ld x n` column-major matrix stored in `s`.
#[inline]
pub(crate) fn rows_mut<T>(s: &mut [T], ld: usize, r0: usize, nr: usize, n: usize) -> MatMut<'_, T> {
    if nr == 0 || n == 0 {
        return MatMut::from_column_major_slice_mut(&mut s[..0], nr, n);
    }
    debug_assert!(r0 + nr <= ld && s.len() >= ld * (n - 1) + r0 + nr);
    MatMut::from_column_major_slice_with_stride_mut(&mut s[r0..], nr, n, ld)
}

/// The whole `nr x n` matrix at the start of `s`.
#[inline]
pub(crate) fn mat<T>(s: &[T], nr: usize, n: usize) -> MatRef<'_, T> {
    MatRef::from_column_major_slice(&s[..nr * n], nr, n)
}

/// The whole mutable `nr x n` matrix at the start of `s`.
#[inline]
pub(crate) fn mat_mut<T>(s: &mut [T], nr: usize, n: usize) -> MatMut<'_, T> {
    MatMut::from_column_major_slice_mut(&mut s[..nr * n], nr, n)
}

/// Two distinct elements of a slice of buffers, one shared and one mutable.
#[inline]
pub(crate) fn pair<T>(v: &mut [Vec<T>], a: usize, b: usize) -> (&[T], &mut [T]) {
    assert_ne!(a, b);
    if a < b {
        let (l, r) = v.split_at_mut(b);
        (&l[a], &mut r[0])
    } else {
        let (l, r) = v.split_at_mut(a);
        (&r[0], &mut l[b])
    }
}
