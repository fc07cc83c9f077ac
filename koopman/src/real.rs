//! The floating-point types the numerics run in: `f32` for training, `f64` for gradient checks.

use std::fmt::Debug;

use faer::{Accum, Mat, MatMut, MatRef};
use std::iter::Sum;
use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

/// A real scalar the layers are generic over. Implemented for `f32` and `f64` only.
pub trait Real:
    faer::traits::RealField
    + Copy
    + Default
    + Debug
    + Send
    + Sync
    + PartialOrd
    + Sum
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + 'static
{
    const ZERO: Self;
    const ONE: Self;
    /// `"f32"` or `"f64"`.
    const NAME: &'static str;
    fn of(x: f64) -> Self;
    fn f64(self) -> f64;
    fn root(self) -> Self;
    fn expo(self) -> Self;
    fn finite(self) -> bool;
    /// The slice as `f32`, for the SIMD kernels (`None` for `f64`, which takes the scalar path).
    fn as_f32(s: &[Self]) -> Option<&[f32]>;
    fn as_f32_mut(s: &mut [Self]) -> Option<&mut [f32]>;
    /// `dst = [dst +] alpha lhs rhs` with both operands rounded to bf16: for `f32` the bf16
    /// kernels (f32 sums, [`crate::bf16`]); for `f64` the exact products of the rounded
    /// operands summed in f64, the reference the kernels are tested against.
    fn gemm_bf16(dst: MatMut<'_, Self>, accum: Accum, lhs: MatRef<'_, Self>, rhs: MatRef<'_, Self>, alpha: Self);
    /// [`Real::gemm_bf16`] with the left operand packed beforehand (f32 only: packed operands
    /// are made from f32 weights).
    fn gemm_bf16_packed(
        dst: MatMut<'_, Self>,
        accum: Accum,
        lhs: &crate::bf16::PackedLhs,
        rhs: MatRef<'_, Self>,
        alpha: Self,
    );
}

impl Real for f32 {
    const ZERO: f32 = 0.0;
    const ONE: f32 = 1.0;
    const NAME: &'static str = "f32";
    #[inline(always)]
    fn of(x: f64) -> f32 {
        x as f32
    }
    #[inline(always)]
    fn f64(self) -> f64 {
        self as f64
    }
    #[inline(always)]
    fn root(self) -> f32 {
        self.sqrt()
    }
    #[inline(always)]
    fn expo(self) -> f32 {
        self.exp()
    }
    #[inline(always)]
    fn finite(self) -> bool {
        self.is_finite()
    }
    #[inline(always)]
    fn as_f32(s: &[f32]) -> Option<&[f32]> {
        Some(s)
    }
    #[inline(always)]
    fn as_f32_mut(s: &mut [f32]) -> Option<&mut [f32]> {
        Some(s)
    }
    fn gemm_bf16(dst: MatMut<'_, f32>, accum: Accum, lhs: MatRef<'_, f32>, rhs: MatRef<'_, f32>, alpha: f32) {
        let isa = crate::bf16::isa().unwrap_or_else(|e| panic!("{e}"));
        crate::bf16::gemm(isa, dst, accum, lhs, rhs, alpha);
    }
    fn gemm_bf16_packed(
        dst: MatMut<'_, f32>,
        accum: Accum,
        lhs: &crate::bf16::PackedLhs,
        rhs: MatRef<'_, f32>,
        alpha: f32,
    ) {
        let isa = crate::bf16::isa().unwrap_or_else(|e| panic!("{e}"));
        crate::bf16::gemm_packed(isa, dst, accum, lhs, rhs, alpha);
    }
}

impl Real for f64 {
    const ZERO: f64 = 0.0;
    const ONE: f64 = 1.0;
    const NAME: &'static str = "f64";
    #[inline(always)]
    fn of(x: f64) -> f64 {
        x
    }
    #[inline(always)]
    fn f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn root(self) -> f64 {
        self.sqrt()
    }
    #[inline(always)]
    fn expo(self) -> f64 {
        self.exp()
    }
    #[inline(always)]
    fn finite(self) -> bool {
        self.is_finite()
    }
    #[inline(always)]
    fn as_f32(_: &[f64]) -> Option<&[f32]> {
        None
    }
    #[inline(always)]
    fn as_f32_mut(_: &mut [f64]) -> Option<&mut [f32]> {
        None
    }
    /// The reference of the bf16 kernels: every product of two operands rounded to bf16 is exact
    /// in f64 (8-bit significands), summed in f64 in the order of `k`. Written out rather than
    /// handed to faer: every faer product of the crate goes through `nn::mat::gemm` (which this
    /// module, below `nn`, cannot call), and a reference had better not share the code it checks.
    fn gemm_bf16(mut dst: MatMut<'_, f64>, accum: Accum, lhs: MatRef<'_, f64>, rhs: MatRef<'_, f64>, alpha: f64) {
        let r = |x: f64| crate::bf16::round(x as f32) as f64;
        let (m, n, k) = (dst.nrows(), dst.ncols(), lhs.ncols());
        assert_eq!((lhs.nrows(), rhs.nrows(), rhs.ncols()), (m, k, n), "dimensions");
        let l = Mat::from_fn(m, k, |i, p| r(lhs[(i, p)]));
        let t = Mat::from_fn(n, k, |j, p| r(rhs[(p, j)]));
        for j in 0..n {
            for i in 0..m {
                let sum: f64 = (0..k).map(|p| l[(i, p)] * t[(j, p)]).sum();
                dst[(i, j)] = match accum {
                    Accum::Replace => alpha * sum,
                    Accum::Add => dst[(i, j)] + alpha * sum,
                };
            }
        }
    }
    fn gemm_bf16_packed(_: MatMut<'_, f64>, _: Accum, _: &crate::bf16::PackedLhs, _: MatRef<'_, f64>, _: f64) {
        unreachable!("packed bf16 operands are made from f32 weights only");
    }
}
