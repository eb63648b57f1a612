//! The x86 vectors the SIMD loops are written over ([`Vector`]: 8-lane AVX2 + FMA, 16-lane
//! AVX-512F), one IEEE operation per lane per method, so a loop over them does each element's
//! operations in its source order. The products' kernels (`gemm/x86.rs`) and Adam's pass
//! (`nn/adam/x86.rs`) are written over them.
#![deny(unsafe_op_in_unsafe_fn)]

use std::arch::x86_64::*;

/// The operations the SIMD loops need.
///
/// # Safety
/// Every method requires the CPU to support the vector's instruction set. `load` reads and
/// `store` writes `LANES` consecutive f32 at `p`, which must be valid for that (no
/// alignment needed).
pub(crate) trait Vector: Copy {
    const LANES: usize;
    unsafe fn zero() -> Self;
    unsafe fn splat(x: f32) -> Self;
    unsafe fn load(p: *const f32) -> Self;
    unsafe fn store(self, p: *mut f32);
    /// `self·b + c`, rounded once per lane (IEEE fusedMultiplyAdd).
    unsafe fn fma(self, b: Self, c: Self) -> Self;
    /// `self + b` per lane (IEEE addition).
    unsafe fn add(self, b: Self) -> Self;
    /// `self` where `self > 0`, else +0 (NaN and −0 too): `max(self, 0)` with the
    /// instruction's rule that the second operand wins unless the first is greater.
    unsafe fn relu(self) -> Self;
    /// `self` where `gate > 0`, else +0 (a NaN gate too).
    unsafe fn gated(self, gate: Self) -> Self;
}

#[derive(Clone, Copy)]
pub(crate) struct V8(pub(crate) __m256);
#[derive(Clone, Copy)]
pub(crate) struct V16(pub(crate) __m512);

impl Vector for V8 {
    const LANES: usize = 8;
    #[inline(always)]
    unsafe fn zero() -> Self {
        // SAFETY: the caller upholds the trait's contract (instruction set).
        unsafe { V8(_mm256_setzero_ps()) }
    }
    #[inline(always)]
    unsafe fn splat(x: f32) -> Self {
        // SAFETY: as for `zero`.
        unsafe { V8(_mm256_set1_ps(x)) }
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> Self {
        // SAFETY: the caller vouches for 8 readable f32 at `p` and the instruction set.
        unsafe { V8(_mm256_loadu_ps(p)) }
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f32) {
        // SAFETY: the caller vouches for 8 writable f32 at `p` and the instruction set.
        unsafe { _mm256_storeu_ps(p, self.0) }
    }
    #[inline(always)]
    unsafe fn fma(self, b: Self, c: Self) -> Self {
        // SAFETY: the caller upholds the trait's contract (AVX2 and FMA).
        unsafe { V8(_mm256_fmadd_ps(self.0, b.0, c.0)) }
    }
    #[inline(always)]
    unsafe fn add(self, b: Self) -> Self {
        // SAFETY: the caller upholds the trait's contract (AVX2).
        unsafe { V8(_mm256_add_ps(self.0, b.0)) }
    }
    #[inline(always)]
    unsafe fn relu(self) -> Self {
        // SAFETY: the caller upholds the trait's contract (AVX2).
        unsafe { V8(_mm256_max_ps(self.0, _mm256_setzero_ps())) }
    }
    #[inline(always)]
    unsafe fn gated(self, gate: Self) -> Self {
        // SAFETY: the caller upholds the trait's contract (AVX2). The ordered, quiet
        // comparison is all ones where gate > 0 (false for NaN); the AND keeps those lanes
        // and leaves +0 in the others.
        unsafe {
            let keep = _mm256_cmp_ps::<_CMP_GT_OQ>(gate.0, _mm256_setzero_ps());
            V8(_mm256_and_ps(self.0, keep))
        }
    }
}

impl Vector for V16 {
    const LANES: usize = 16;
    #[inline(always)]
    unsafe fn zero() -> Self {
        // SAFETY: the caller upholds the trait's contract (instruction set).
        unsafe { V16(_mm512_setzero_ps()) }
    }
    #[inline(always)]
    unsafe fn splat(x: f32) -> Self {
        // SAFETY: as for `zero`.
        unsafe { V16(_mm512_set1_ps(x)) }
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> Self {
        // SAFETY: the caller vouches for 16 readable f32 at `p` and the instruction set.
        unsafe { V16(_mm512_loadu_ps(p)) }
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f32) {
        // SAFETY: the caller vouches for 16 writable f32 at `p` and the instruction set.
        unsafe { _mm512_storeu_ps(p, self.0) }
    }
    #[inline(always)]
    unsafe fn fma(self, b: Self, c: Self) -> Self {
        // SAFETY: the caller upholds the trait's contract (AVX-512F).
        unsafe { V16(_mm512_fmadd_ps(self.0, b.0, c.0)) }
    }
    #[inline(always)]
    unsafe fn add(self, b: Self) -> Self {
        // SAFETY: the caller upholds the trait's contract (AVX-512F).
        unsafe { V16(_mm512_add_ps(self.0, b.0)) }
    }
    #[inline(always)]
    unsafe fn relu(self) -> Self {
        // SAFETY: the caller upholds the trait's contract (AVX-512F).
        unsafe { V16(_mm512_max_ps(self.0, _mm512_setzero_ps())) }
    }
    #[inline(always)]
    unsafe fn gated(self, gate: Self) -> Self {
        // SAFETY: the caller upholds the trait's contract (AVX-512F). The mask has the
        // lanes where gate > 0 (ordered, quiet: false for NaN); the others become +0.
        unsafe {
            let keep = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(gate.0, _mm512_setzero_ps());
            V16(_mm512_maskz_mov_ps(keep, self.0))
        }
    }
}
