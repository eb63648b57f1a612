//! libm's f64 `log` and `cos` written without branches, as the f32 functions of the parent
//! module: what Box–Muller's normals need ([`box_muller`], the bits of
//! [`crate::rng::box_muller`]), 4 or 8 at once in a loop compiled by
//! [`crate::tensor::wide::widest!`].
//!
//! `cos` takes libm's paths for |x| < 2²⁰·π/2 (libm's "medium" range, through the
//! Cody–Waite reduction of `rem_pio2`) and for infinities and NaN; Box–Muller's 2πu is in
//! [0, 2π). Beyond that range libm reduces with its multi-precision `rem_pio2_large`, which
//! this does not port: [`cos_medium`] says so in its name.

// The constants are libm's literals, digit for digit (2/π among them, as libm writes it).
#![allow(clippy::excessive_precision, clippy::approx_constant)]
// `(x - x) / 0.` is libm's NaN, kept as libm writes it (see the parent module).
#![allow(clippy::eq_op)]

/// `libm::log`, the natural logarithm, for every f64.
#[inline(always)]
pub fn log(x0: f64) -> f64 {
    const LN2_HI: f64 = 6.93147180369123816490e-01;
    const LN2_LO: f64 = 1.90821492927058770002e-10;
    const LG1: f64 = 6.666666666666735130e-01;
    const LG2: f64 = 3.999999999940941908e-01;
    const LG3: f64 = 2.857142874366239149e-01;
    const LG4: f64 = 2.222219843214978396e-01;
    const LG5: f64 = 1.818357216161805012e-01;
    const LG6: f64 = 1.531383769920937332e-01;
    const LG7: f64 = 1.479819860511658591e-01;
    let ui0 = x0.to_bits();
    let hx0 = (ui0 >> 32) as u32;
    // Below 2⁻¹⁰²² or negative: subnormals are scaled by 2⁵⁴ (the other cases return early).
    let low = hx0 < 0x0010_0000 || hx0 >> 31 != 0;
    let scaled = (x0 * f64::from_bits(0x4350_0000_0000_0000)).to_bits();
    let (ui, k) = if low { (scaled, -54) } else { (ui0, 0) };

    // x = 2^k·(1 + f) with √2/2 < 1 + f < √2.
    let hx = ((ui >> 32) as u32).wrapping_add(0x3ff0_0000 - 0x3fe6_a09e);
    let k = k + ((hx >> 20) as i32 - 0x3ff);
    let hx = (hx & 0x000f_ffff) + 0x3fe6_a09e;
    let x = f64::from_bits(((hx as u64) << 32) | (ui & 0xffff_ffff));
    let f = x - 1.0;
    let hfsq = 0.5 * f * f;
    let s = f / (2.0 + f);
    let z = s * s;
    let w = z * z;
    let t1 = w * (LG2 + w * (LG4 + w * LG6));
    let t2 = z * (LG1 + w * (LG3 + w * (LG5 + w * LG7)));
    let r = t2 + t1;
    let dk = k as f64;
    let value = s * (hfsq + r) + dk * LN2_LO - hfsq + f + dk * LN2_HI;

    if low {
        if ui0 << 1 == 0 {
            -1. / (x0 * x0)
        } else if hx0 >> 31 != 0 {
            (x0 - x0) / 0.0
        } else {
            value
        }
    } else if hx0 >= 0x7ff0_0000 {
        x0
    } else if hx0 == 0x3ff0_0000 && ui0 << 32 == 0 {
        0.
    } else {
        value
    }
}

/// libm's `__cos(x, y)` on [−π/4, π/4], x + y the argument.
#[inline(always)]
fn k_cos(x: f64, y: f64) -> f64 {
    const C1: f64 = 4.16666666666666019037e-02;
    const C2: f64 = -1.38888888888741095749e-03;
    const C3: f64 = 2.48015872894767294178e-05;
    const C4: f64 = -2.75573143513906633035e-07;
    const C5: f64 = 2.08757232129817482790e-09;
    const C6: f64 = -1.13596475577881948265e-11;
    let z = x * x;
    let w = z * z;
    let r = z * (C1 + z * (C2 + z * C3)) + w * w * (C4 + z * (C5 + z * C6));
    let hz = 0.5 * z;
    let w = 1.0 - hz;
    w + (((1.0 - w) - hz) + (z * r - x * y))
}

/// libm's `__sin(x, y, 1)` on [−π/4, π/4], x + y the argument.
#[inline(always)]
fn k_sin(x: f64, y: f64) -> f64 {
    const S1: f64 = -1.66666666666666324348e-01;
    const S2: f64 = 8.33333333332248946124e-03;
    const S3: f64 = -1.98412698298579493134e-04;
    const S4: f64 = 2.75573137070700676789e-06;
    const S5: f64 = -2.50507602534068634195e-08;
    const S6: f64 = 1.58969099521155010221e-10;
    let z = x * x;
    let w = z * z;
    let r = S2 + z * (S3 + z * S4) + z * w * (S5 + z * S6);
    let v = z * x;
    x - ((z * (0.5 * y - v * r) - y) - v * S1)
}

/// `libm::cos` for |x| < 2²⁰·π/2 (and ±∞, NaN: NaN); other x give an unspecified value.
#[inline(always)]
pub fn cos_medium(x: f64) -> f64 {
    const TO_INT: f64 = 1.5 / 2.2204460492503131e-16;
    const INV_PIO2: f64 = 6.36619772367581382433e-01;
    const PIO2_1: f64 = 1.57079632673412561417e+00;
    const PIO2_1T: f64 = 6.07710050650619224932e-11;
    const PIO2_2: f64 = 6.07710050630396597660e-11;
    const PIO2_2T: f64 = 2.02226624879595063154e-21;
    const PIO2_3: f64 = 2.02226624871116645580e-21;
    const PIO2_3T: f64 = 8.47842766036889956997e-32;
    let bits = x.to_bits();
    let negative = bits >> 63 != 0;
    let ix = (bits >> 32) as u32 & 0x7fff_ffff;

    // rem_pio2's quick reductions by q·π/2, q = 1..4, for |x| up to about 9π/4, except near
    // π/2, π, 3π/2 and 2π, where they cancel and the medium reduction takes over.
    let q = if ix <= 0x4002_d97c {
        1
    } else if ix <= 0x400f_6a7a {
        2
    } else if ix <= 0x4015_fdbc {
        3
    } else {
        4
    };
    let quick = ix <= 0x401c_463b
        && !(ix <= 0x400f_6a7a && ix & 0xfffff == 0x921fb)
        && ix != 0x4012_d97c
        && ix != 0x4019_21fb;
    let (c1, c1t) = (q as f64 * PIO2_1, q as f64 * PIO2_1T);
    let (c1, c1t) = if negative { (-c1, -c1t) } else { (c1, c1t) };
    let z = x - c1;
    let y0_quick = z - c1t;
    let y1_quick = (z - y0_quick) - c1t;
    let n_quick = if negative { -q } else { q };

    // The medium reduction: n = rint(x·2/π), x − n·π/2 in one, two or three rounds as the
    // first ones cancel.
    let f_n = (x * INV_PIO2 + TO_INT) - TO_INT;
    let n_medium = f_n as i32;
    let ex = (ix >> 20) as i32;
    let exponent = |y: f64| (y.to_bits() >> 52) as i32 & 0x7ff;
    let r1 = x - f_n * PIO2_1;
    let w1 = f_n * PIO2_1T;
    let y0_1 = r1 - w1;
    let w2a = f_n * PIO2_2;
    let r2 = r1 - w2a;
    let w2 = f_n * PIO2_2T - ((r1 - r2) - w2a);
    let y0_2 = r2 - w2;
    let w3a = f_n * PIO2_3;
    let r3 = r2 - w3a;
    let w3 = f_n * PIO2_3T - ((r2 - r3) - w3a);
    let y0_3 = r3 - w3;
    let second = ex - exponent(y0_1) > 16;
    let third = second && ex - exponent(y0_2) > 49;
    let (r, w, y0_medium) = if third {
        (r3, w3, y0_3)
    } else if second {
        (r2, w2, y0_2)
    } else {
        (r1, w1, y0_1)
    };
    let y1_medium = (r - y0_medium) - w;

    // |x| ≤ about π/4 needs no reduction (n = 0, y = x + 0).
    let small = ix <= 0x3fe9_21fb;
    let (n, y0, y1) = if small {
        (0, x, 0.0)
    } else if quick {
        (n_quick, y0_quick, y1_quick)
    } else {
        (n_medium, y0_medium, y1_medium)
    };
    let (c, s) = (k_cos(y0, y1), k_sin(y0, y1));
    // By n mod 4: c, −s, −c, s (two selects: a match is a switch, which does not vectorise).
    let value = if n & 1 == 0 { c } else { s };
    let value = if n.wrapping_add(1) & 2 != 0 {
        -value
    } else {
        value
    };
    if ix < 0x3e46_a09e {
        // |x| < 2⁻²⁷·√2.
        1.0
    } else if ix >= 0x7ff0_0000 {
        x - x
    } else {
        value
    }
}

/// [`crate::rng::box_muller`]'s normal, √(−2 ln u1)·cos(2π u2), with its bits for u1 ∈ (0, 1]
/// and u2 ∈ [0, 1) (for any u2 with |2π u2| < 2²⁰·π/2).
#[inline(always)]
pub fn box_muller(u1: f64, u2: f64) -> f64 {
    (-2.0 * log(u1)).sqrt() * cos_medium(2.0 * std::f64::consts::PI * u2)
}
