//! libm's f32 functions (the `libm` crate 0.2.16, FreeBSD's algorithms) written without
//! branches, so that a loop over them vectorises: each element computes every path libm
//! might take for it and keeps the one libm takes, with that path's operations in libm's
//! order (plain multiplies and adds: Rust neither fuses nor reassociates them). So each
//! function returns libm's bits for every input — tested on every one of the 2³² f32 values
//! (`cargo test --release -- --ignored every_f32`) and on a sample of them in the suite —
//! while a loop of them, compiled by [`super::wide::widest!`], runs 8 or 16 elements at once.
//!
//! A change of the `libm` version in Cargo.lock must be checked against these: the
//! exhaustive tests say whether the bits still agree.

// The constants are libm's literals, digit for digit (more than f32 holds).
#![allow(clippy::excessive_precision)]
// `(x - x) / 0.` is libm's NaN: a NaN input keeps its payload (quieted), any other gives the
// default NaN, so it stays as libm writes it.
#![allow(clippy::eq_op)]

/// 2¹²⁷.
const X1P127: f32 = f32::from_bits(0x7f00_0000);

/// `libm::expm1f`, e^x − 1.
#[inline(always)]
pub fn expm1f(x0: f32) -> f32 {
    // libm's constants, as libm writes them.
    const LN2_HI: f32 = 6.9313812256e-01;
    const LN2_LO: f32 = 9.0580006145e-06;
    const INV_LN2: f32 = 1.4426950216e+00;
    const Q1: f32 = -3.3333212137e-2;
    const Q2: f32 = 1.5807170421e-3;
    let bits = x0.to_bits();
    let sign = bits >> 31 != 0;
    let hx = bits & 0x7fff_ffff;

    // Argument reduction: |x| ≤ ln2/2 keeps x (k = 0); |x| < 1.5 ln2 takes k = ±1 with the
    // split constant; beyond, k = x/ln2 rounded, x − k·ln2 in two parts.
    let reduce = hx > 0x3eb1_7218;
    let near = hx < 0x3f85_1592;
    let k_far = (INV_LN2 * x0 + if sign { -0.5 } else { 0.5 }) as i32;
    let t_far = k_far as f32;
    let (hi, lo) = match (near, sign) {
        (true, false) => (x0 - LN2_HI, LN2_LO),
        (true, true) => (x0 + LN2_HI, -LN2_LO),
        (false, _) => (x0 - t_far * LN2_HI, t_far * LN2_LO),
    };
    let k_reduced = match (near, sign) {
        (true, false) => 1,
        (true, true) => -1,
        (false, _) => k_far,
    };
    let k = if reduce { k_reduced } else { 0 };
    let x_reduced = hi - lo;
    let x = if reduce { x_reduced } else { x0 };
    let c = if reduce { (hi - x_reduced) - lo } else { 0.0 };

    // x in the primary range.
    let hfx = 0.5 * x;
    let hxs = x * hfx;
    let r1 = 1. + hxs * (Q1 + hxs * Q2);
    let t = 3. - r1 * hfx;
    let e0 = hxs * ((r1 - t) / (6. - x * t));
    let when_k0 = x - (x * e0 - hxs);
    let e = x * (e0 - c) - c;
    let e = e - hxs;
    let when_minus1 = 0.5 * (x - e) - 0.5;
    let when_1 = if x < -0.25 {
        -2. * (e - (x + 0.5))
    } else {
        1. + 2. * (x - e)
    };
    // 2^k and 2^-k as libm builds them (the bits are garbage where that path is not taken).
    let twopk = f32::from_bits(((0x7f + k) << 23) as u32);
    let y = x - e + 1.;
    let when_far = if k == 128 { y * 2. * X1P127 } else { y * twopk } - 1.;
    let uf = f32::from_bits(((0x7f - k) << 23) as u32);
    let when_below23 = (x - e + (1. - uf)) * twopk;
    let when_from23 = (x - (e + uf) + 1.) * twopk;
    let reduced = if k == 0 {
        when_k0
    } else if k == -1 {
        when_minus1
    } else if k == 1 {
        when_1
    } else if !(0..=56).contains(&k) {
        when_far
    } else if k < 23 {
        when_below23
    } else {
        when_from23
    };

    if hx >= 0x4195_b844 {
        // |x| ≥ 27 ln2: NaN, −1, overflow, or the reduced path for 27 ln2 ≤ x ≤ ln(FLT_MAX).
        if hx > 0x7f80_0000 {
            x0
        } else if sign {
            -1.
        } else if hx > 0x42b1_7217 {
            x0 * X1P127
        } else {
            reduced
        }
    } else if !reduce && hx < 0x3300_0000 {
        // |x| < 2⁻²⁵: x itself.
        x0
    } else {
        reduced
    }
}

/// `libm::tanhf`.
#[inline(always)]
pub fn tanhf(x0: f32) -> f32 {
    let ix = x0.to_bits();
    let sign = ix >> 31 != 0;
    let w = ix & 0x7fff_ffff;
    let x = f32::from_bits(w);
    // The one expm1f libm calls, by range of |x|: 2|x| above log(5/3)/2, −2|x| below.
    let t = expm1f(if w > 0x3e82_c578 { 2. * x } else { -2. * x });
    let tt = if w > 0x3f0c_9f54 {
        // |x| > log(3)/2, or NaN.
        if w > 0x4120_0000 {
            1. + 0. / x
        } else {
            1. - 2. / (t + 2.)
        }
    } else if w > 0x3e82_c578 {
        t / (t + 2.)
    } else if w >= 0x0080_0000 {
        -t / (t + 2.)
    } else {
        x
    };
    if sign {
        -tt
    } else {
        tt
    }
}

/// `libm::expf`, e^x.
#[inline(always)]
pub fn expf(x0: f32) -> f32 {
    const LN2_HI: f32 = 6.9314575195e-01;
    const LN2_LO: f32 = 1.4286067653e-06;
    const INV_LN2: f32 = 1.4426950216e+00;
    const P1: f32 = 1.6666625440e-1;
    const P2: f32 = -2.7667332906e-3;
    let bits = x0.to_bits();
    let sign = (bits >> 31) as i32;
    let hx = bits & 0x7fff_ffff;

    // Argument reduction: |x| > ln2/2 takes k = x/ln2 rounded (±1 below 1.5 ln2).
    let reduce = hx > 0x3eb1_7218;
    let k_far = (INV_LN2 * x0 + if sign != 0 { -0.5 } else { 0.5 }) as i32;
    let k_reduced = if hx > 0x3f85_1592 {
        k_far
    } else {
        1 - sign - sign
    };
    let kf = k_reduced as f32;
    let hi_reduced = x0 - kf * LN2_HI;
    let lo_reduced = kf * LN2_LO;
    let (k, hi, lo, x) = if reduce {
        (k_reduced, hi_reduced, lo_reduced, hi_reduced - lo_reduced)
    } else {
        (0, x0, 0.0, x0)
    };

    // x in the primary range.
    let xx = x * x;
    let c = x - xx * (P1 + xx * P2);
    let y = 1. + (x * c / (2. - c) - lo + hi);
    let reduced = if k == 0 { y } else { scalbnf(y, k) };

    if hx >= 0x42ae_ac50 {
        // |x| ≥ 87.33655 or NaN: NaN, overflow, underflow to 0, or the reduced path.
        if hx > 0x7f80_0000 {
            x0
        } else if hx >= 0x42b1_7218 && sign == 0 {
            x0 * X1P127
        } else if sign != 0 && hx >= 0x42cf_f1b5 {
            0.
        } else {
            reduced
        }
    } else if !reduce && hx <= 0x3900_0000 {
        // |x| ≤ 2⁻¹⁴.
        1. + x0
    } else {
        reduced
    }
}

/// `libm::scalbnf(x, n)` for −228 ≤ n ≤ 254 (one prescaling at most, as every `n` [`expf`]
/// passes): x·2ⁿ.
#[inline(always)]
fn scalbnf(x: f32, n: i32) -> f32 {
    const EXP_MAX: f32 = f32::from_bits(254 << 23); // 2¹²⁷
    const SUBNORMAL: f32 = f32::from_bits((127 - 102) << 23); // 2⁻¹²⁶ · 2²⁴
    let (x, n) = if n > 127 {
        (x * EXP_MAX, n - 127)
    } else if n < -126 {
        (x * SUBNORMAL, n + 102)
    } else {
        (x, n)
    };
    x * f32::from_bits(((127 + n) as u32) << 23)
}

/// `libm::log1pf`, ln(1 + x).
#[inline(always)]
pub fn log1pf(x: f32) -> f32 {
    const LN2_HI: f32 = 6.9313812256e-01;
    const LN2_LO: f32 = 9.0580006145e-06;
    let ix = x.to_bits();
    // 1 + x below √2 (or x negative): x ≤ −1, |x| < 2⁻²⁴, or 1 + x not below √2/2 (k = 0),
    // else as for larger x (k from 1 + x).
    let below = ix < 0x3ed4_13d0 || ix >> 31 != 0;
    let k_zero = below && ix <= 0xbe95_f619;
    let u = 1. + x;
    let ui = u.to_bits();
    let iu = ui.wrapping_add(0x3f80_0000 - 0x3f35_04f3);
    let k_u = (iu >> 23) as i32 - 0x7f;
    let c_u = if k_u < 25 {
        (if k_u >= 2 { 1. - (u - x) } else { x - (u - 1.) }) / u
    } else {
        0.
    };
    let f_u = f32::from_bits((iu & 0x007f_ffff) + 0x3f35_04f3) - 1.;
    let (k, c, f) = if k_zero { (0, 0., x) } else { (k_u, c_u, f_u) };
    let (s, hfsq, r) = log_parts(f);
    let dk = k as f32;
    let value = s * (hfsq + r) + (dk * LN2_LO + c) - hfsq + f + dk * LN2_HI;

    if below {
        if ix >= 0xbf80_0000 {
            // x ≤ −1 (or a negative NaN).
            if x == -1. {
                x / 0.
            } else {
                (x - x) / 0.
            }
        } else if ix << 1 < 0x3380_0000 << 1 {
            x
        } else {
            value
        }
    } else if ix >= 0x7f80_0000 {
        x
    } else {
        value
    }
}

/// The shared core of [`logf`] and [`log1pf`] for f = m − 1, m in [√2/2, √2]: s = f/(2 + f),
/// ½f² and the polynomial R(s²).
#[inline(always)]
fn log_parts(f: f32) -> (f32, f32, f32) {
    const LG1: f32 = 0.66666662693;
    const LG2: f32 = 0.40000972152;
    const LG3: f32 = 0.28498786688;
    const LG4: f32 = 0.24279078841;
    let s = f / (2. + f);
    let z = s * s;
    let w = z * z;
    let t1 = w * (LG2 + w * LG4);
    let t2 = z * (LG1 + w * LG3);
    (s, 0.5 * f * f, t2 + t1)
}

/// `libm::logf`, ln x.
#[inline(always)]
pub fn logf(x0: f32) -> f32 {
    const LN2_HI: f32 = 6.9313812256e-01;
    const LN2_LO: f32 = 9.0580006145e-06;
    const X1P25: f32 = f32::from_bits(0x4c00_0000);
    let ix0 = x0.to_bits();
    // Below 2⁻¹²⁶ or negative: ±0, NaN for negatives, subnormals scaled by 2²⁵ first.
    let low = ix0 < 0x0080_0000 || ix0 >> 31 != 0;
    let (x, k0) = if low { (x0 * X1P25, -25) } else { (x0, 0) };
    // Reduce x into [√2/2, √2].
    let ix = x.to_bits().wrapping_add(0x3f80_0000 - 0x3f35_04f3);
    let k = k0 + (ix >> 23) as i32 - 0x7f;
    let f = f32::from_bits((ix & 0x007f_ffff) + 0x3f35_04f3) - 1.;
    let (s, hfsq, r) = log_parts(f);
    let dk = k as f32;
    let value = s * (hfsq + r) + dk * LN2_LO - hfsq + f + dk * LN2_HI;

    if low {
        if ix0 << 1 == 0 {
            -1. / (x0 * x0)
        } else if ix0 >> 31 != 0 {
            (x0 - x0) / 0.
        } else {
            value
        }
    } else if ix0 >= 0x7f80_0000 {
        x0
    } else if ix0 == 0x3f80_0000 {
        0.
    } else {
        value
    }
}

/// PyTorch's softplus (β = 1, threshold 20) as [`super::softplus`]: ln(1 + eˣ), or x above
/// 20.
#[inline(always)]
pub fn softplus(x: f32) -> f32 {
    if x > 20.0 {
        x
    } else {
        log1pf(expf(x))
    }
}

/// [`super::softplus_grad`]: the sigmoid 1/(1 + e⁻ˣ), or 1 above 20.
#[inline(always)]
pub fn softplus_grad(x: f32) -> f32 {
    if x > 20.0 {
        1.0
    } else {
        1.0 / (1.0 + expf(-x))
    }
}

pub mod double;

#[cfg(test)]
mod tests;
