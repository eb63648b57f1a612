//! Adam's element pass ([`Scalars::apply`], then the flushes of [`super::flush_all`]) in
//! explicit AVX-512F or AVX2 vectors ([`crate::tensor::simd`]'s, shared with the products),
//! one element per lane. The same IEEE operations in the
//! same order, none fused (square root and division are correctly rounded in every lane), so
//! the bits of the scalar loop (tested below). Written out because the compiler's own
//! vectorisation of the flushed step SAC takes ran at 0.94 ns an element, this at 0.53, the
//! divider's pace about 0.49 (54 656 elements in L2, one thread, Zen 4).
#![deny(unsafe_op_in_unsafe_fn)]

use std::arch::x86_64::*;

use super::{Lanes, Scalars};
use crate::nn::TINY;
use crate::tensor::simd::{Vector, V16, V8};

/// The operations of one Adam step beyond the shared ones ([`Vector`]'s splat, load, store,
/// add), one IEEE operation per lane.
///
/// # Safety
/// Every method requires the CPU to support the vector's instruction set.
trait AdamOps: Vector {
    unsafe fn sub(self, o: Self) -> Self;
    unsafe fn mul(self, o: Self) -> Self;
    unsafe fn div(self, o: Self) -> Self;
    unsafe fn sqrt(self) -> Self;
    /// [`crate::nn::flushed`]: a zero of its sign where |x| < [`TINY`] (not for NaN).
    unsafe fn flush_tiny(self) -> Self;
    /// +0 where x is subnormal (`f32::is_subnormal`), x elsewhere.
    unsafe fn zero_subnormal(self) -> Self;
}

/// The bits of |x| (sign cleared).
const ABS: i32 = 0x7fff_ffff;
/// The sign bit.
const SIGN: i32 = i32::MIN;
/// The bits of the smallest normal f32: |x| bits below it and above 0 are subnormal.
const MIN_NORMAL_BITS: i32 = 0x0080_0000;

// SAFETY (every method of both impls): the caller upholds the trait's contract (AVX2 for
// V8, AVX-512F for V16).
impl AdamOps for V8 {
    #[inline(always)]
    unsafe fn sub(self, o: Self) -> Self {
        unsafe { V8(_mm256_sub_ps(self.0, o.0)) }
    }
    #[inline(always)]
    unsafe fn mul(self, o: Self) -> Self {
        unsafe { V8(_mm256_mul_ps(self.0, o.0)) }
    }
    #[inline(always)]
    unsafe fn div(self, o: Self) -> Self {
        unsafe { V8(_mm256_div_ps(self.0, o.0)) }
    }
    #[inline(always)]
    unsafe fn sqrt(self) -> Self {
        unsafe { V8(_mm256_sqrt_ps(self.0)) }
    }
    #[inline(always)]
    unsafe fn flush_tiny(self) -> Self {
        unsafe {
            let bits = _mm256_castps_si256(self.0);
            let abs = _mm256_castsi256_ps(_mm256_and_si256(bits, _mm256_set1_epi32(ABS)));
            // Ordered, quiet: false for NaN, which is kept.
            let tiny = _mm256_cmp_ps::<_CMP_LT_OQ>(abs, _mm256_set1_ps(TINY));
            let zero = _mm256_castsi256_ps(_mm256_and_si256(bits, _mm256_set1_epi32(SIGN)));
            V8(_mm256_blendv_ps(self.0, zero, tiny))
        }
    }
    #[inline(always)]
    unsafe fn zero_subnormal(self) -> Self {
        unsafe {
            let abs = _mm256_and_si256(_mm256_castps_si256(self.0), _mm256_set1_epi32(ABS));
            let nonzero = _mm256_cmpgt_epi32(abs, _mm256_setzero_si256());
            let below = _mm256_cmpgt_epi32(_mm256_set1_epi32(MIN_NORMAL_BITS), abs);
            let sub = _mm256_and_si256(nonzero, below);
            V8(_mm256_castsi256_ps(_mm256_andnot_si256(
                sub,
                _mm256_castps_si256(self.0),
            )))
        }
    }
}

impl AdamOps for V16 {
    #[inline(always)]
    unsafe fn sub(self, o: Self) -> Self {
        unsafe { V16(_mm512_sub_ps(self.0, o.0)) }
    }
    #[inline(always)]
    unsafe fn mul(self, o: Self) -> Self {
        unsafe { V16(_mm512_mul_ps(self.0, o.0)) }
    }
    #[inline(always)]
    unsafe fn div(self, o: Self) -> Self {
        unsafe { V16(_mm512_div_ps(self.0, o.0)) }
    }
    #[inline(always)]
    unsafe fn sqrt(self) -> Self {
        unsafe { V16(_mm512_sqrt_ps(self.0)) }
    }
    #[inline(always)]
    unsafe fn flush_tiny(self) -> Self {
        unsafe {
            let bits = _mm512_castps_si512(self.0);
            let abs = _mm512_castsi512_ps(_mm512_and_si512(bits, _mm512_set1_epi32(ABS)));
            let tiny = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(abs, _mm512_set1_ps(TINY));
            let zero = _mm512_castsi512_ps(_mm512_and_si512(bits, _mm512_set1_epi32(SIGN)));
            V16(_mm512_mask_mov_ps(self.0, tiny, zero))
        }
    }
    #[inline(always)]
    unsafe fn zero_subnormal(self) -> Self {
        unsafe {
            let abs = _mm512_and_si512(_mm512_castps_si512(self.0), _mm512_set1_epi32(ABS));
            // 1 ≤ |x| bits < the smallest normal's: (bits − 1) below MIN_NORMAL_BITS − 1,
            // unsigned (0 wraps to the top).
            let sub = _mm512_cmplt_epu32_mask(
                _mm512_sub_epi32(abs, _mm512_set1_epi32(1)),
                _mm512_set1_epi32(MIN_NORMAL_BITS - 1),
            );
            V16(_mm512_maskz_mov_ps(!sub, self.0))
        }
    }
}

/// The vector part of one parameter's pass: every element below the largest multiple of
/// `L::LANES` of its length, updated as [`Scalars::apply`] (with `g + wd·w` when `WD`) and
/// flushed as [`super::flush_all`] when `FLUSH`. Returns how many elements it did.
///
/// # Safety
/// The CPU supports `L`'s instruction set.
#[inline(always)]
unsafe fn pass<L: AdamOps, const WD: bool, const FLUSH: bool>(
    k: &Scalars,
    x: &mut Lanes,
    wd: f32,
) -> usize {
    let len = x.w.len();
    assert!(x.g.len() == len && x.m.len() == len && x.v.len() == len);
    let done = len / L::LANES * L::LANES;
    let (wp, gp, mp, vp) = (
        x.w.as_mut_ptr(),
        x.g.as_ptr(),
        x.m.as_mut_ptr(),
        x.v.as_mut_ptr(),
    );
    // SAFETY: the instruction set by the caller; i + LANES ≤ done ≤ len, the length of all four
    // slices (asserted), so every load and store is inside them.
    unsafe {
        let b1 = L::splat(k.b1);
        let b2 = L::splat(k.b2);
        let one_minus_b2 = L::splat(k.one_minus_b2);
        let bias2_sqrt = L::splat(k.bias2_sqrt);
        let minus_step = L::splat(-k.step_size);
        let eps = L::splat(k.eps);
        let wd = L::splat(wd);
        for i in (0..done).step_by(L::LANES) {
            let mut w = L::load(wp.add(i));
            let mut g = L::load(gp.add(i));
            let mut m = L::load(mp.add(i));
            let mut v = L::load(vp.add(i));
            if WD {
                g = g.add(wd.mul(w));
            }
            m = m.add(b1.mul(g.sub(m)));
            v = v.mul(b2).add(one_minus_b2.mul(g).mul(g));
            let denom = v.sqrt().div(bias2_sqrt).add(eps);
            w = w.add(minus_step.mul(m.div(denom)));
            if FLUSH {
                w = w.flush_tiny();
                m = m.flush_tiny();
                v = v.zero_subnormal();
            }
            w.store(wp.add(i));
            m.store(mp.add(i));
            v.store(vp.add(i));
        }
    }
    done
}

/// [`pass`] for each setting, compiled with one instruction set.
macro_rules! entry {
    ($name:ident, $lane:ty, $features:literal) => {
        /// # Safety
        /// The CPU supports the target features.
        #[target_feature(enable = $features)]
        unsafe fn $name(k: &Scalars, x: &mut Lanes, wd: f32, flush: bool) -> usize {
            // SAFETY: this function's target features are the lane type's.
            unsafe {
                match (wd != 0.0, flush) {
                    (true, true) => pass::<$lane, true, true>(k, x, wd),
                    (true, false) => pass::<$lane, true, false>(k, x, wd),
                    (false, true) => pass::<$lane, false, true>(k, x, wd),
                    (false, false) => pass::<$lane, false, false>(k, x, wd),
                }
            }
        }
    };
}
entry!(pass_avx512, V16, "avx512f");
entry!(pass_avx2, V8, "avx2,fma");

/// The widest vector pass this CPU has over the head of `x`; returns how many elements it
/// updated (0 without AVX2 and FMA), the rest being the scalar loop's.
pub(super) fn update(k: &Scalars, x: &mut Lanes, wd: f32, flush: bool) -> usize {
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512F, checked just above.
        unsafe { pass_avx512(k, x, wd, flush) }
    } else if std::arch::is_x86_feature_detected!("avx2")
        && std::arch::is_x86_feature_detected!("fma")
    {
        // SAFETY: the CPU has AVX2 and FMA (V8's instruction set), checked just above.
        unsafe { pass_avx2(k, x, wd, flush) }
    } else {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor::wide::awkward_values as values;

    #[test]
    fn the_vector_passes_give_the_bits_of_the_scalar_loop() {
        let k = Scalars {
            b1: 0.1,
            b2: 0.999,
            one_minus_b2: 0.001,
            bias2_sqrt: 0.044_710_33,
            step_size: 1.9e-3,
            eps: 1e-8,
        };
        let n = 16 * 9 + 13;
        type Pass = fn(&Scalars, &mut Lanes, f32, bool) -> usize;
        let mut passes: Vec<(&str, Pass)> = Vec::new();
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F.
            passes.push(("avx512", |k, x, wd, f| unsafe { pass_avx512(k, x, wd, f) }));
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has AVX2 and FMA.
            passes.push(("avx2", |k, x, wd, f| unsafe { pass_avx2(k, x, wd, f) }));
        }
        for (name, pass) in passes {
            for (wd, flush) in [(2e-4, true), (2e-4, false), (0.0, true), (0.0, false)] {
                let (w0, g) = (values(n, 1), values(n, 2));
                // Second moments are never negative; subnormal and tiny ones included.
                let v0: Vec<f32> = values(n, 3).iter().map(|x| x.abs()).collect();
                let m0 = values(n, 4);
                let (mut w, mut m, mut v) = (w0.clone(), m0.clone(), v0.clone());
                let mut x = Lanes {
                    w: &mut w,
                    g: &g,
                    m: &mut m,
                    v: &mut v,
                };
                let done = pass(&k, &mut x, wd, flush);
                assert_eq!(done, n / 16 * 16 + if name == "avx2" { 8 } else { 0 });
                let (mut rw, mut rm, mut rv) = (w0.clone(), m0.clone(), v0.clone());
                k.update_lanes(
                    Lanes {
                        w: &mut rw[..done],
                        g: &g[..done],
                        m: &mut rm[..done],
                        v: &mut rv[..done],
                    },
                    wd,
                    flush,
                );
                let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                for (what, got, want, before) in [
                    ("w", &w, &rw, &w0),
                    ("m", &m, &rm, &m0),
                    ("v", &v, &rv, &v0),
                ] {
                    assert_eq!(
                        bits(&got[..done]),
                        bits(&want[..done]),
                        "{name} {what}, wd {wd}, flush {flush}"
                    );
                    assert_eq!(bits(&got[done..]), bits(&before[done..]), "tail untouched");
                }
            }
        }
    }
}
