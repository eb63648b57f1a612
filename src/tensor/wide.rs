//! Element passes compiled for the widest vectors the CPU has. The crate is built for the
//! x86-64 baseline, so a plain loop vectorises to SSE2's 4 lanes; these loops are the same
//! source compiled once more with AVX2 and once with AVX-512F, chosen at run time. Each lane
//! does one element's operations in the source's order (nothing is fused or reassociated:
//! Rust does neither to floats), so every variant gives the bits of the plain loop (tested).

/// Defines `fn $name(args) -> ret` that runs `$body(args)` compiled with AVX-512F, AVX2 or
/// neither, whichever is the widest the CPU has. `$body` must be `#[inline(always)]`, so that
/// it is compiled inside each variant.
macro_rules! widest {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),*) $(-> $ret:ty)? = $body:path) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                unsafe fn avx512($($arg: $ty),*) $(-> $ret)? {
                    $body($($arg),*)
                }
                #[target_feature(enable = "avx2")]
                unsafe fn avx2($($arg: $ty),*) $(-> $ret)? {
                    $body($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU has AVX-512F, checked just above.
                    return unsafe { avx512($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU has AVX2, checked just above.
                    return unsafe { avx2($($arg),*) };
                }
            }
            $body($($arg),*)
        }
    };
}
pub(crate) use widest;

/// Columns per strip of [`column_sums`]: 64 sums stay in registers (4 AVX-512 vectors, 8
/// AVX2, the 16 SSE2 registers) while the rows go by.
const STRIP: usize = 64;

widest! {
    /// Σ over rows of each column of the row-major `data` with `cols` columns, rows added top
    /// to bottom from +0 (a bias's gradient).
    pub fn column_sums(data: &[f32], cols: usize) -> Vec<f32> = column_sums_body
}

#[inline(always)]
fn column_sums_body(data: &[f32], cols: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; cols];
    if cols == 0 {
        return out;
    }
    // Strips of STRIP columns, each summed down every row in registers; then the columns
    // after the last strip, row by row in memory. Each column's additions are the same,
    // in the same order, either way.
    let strips = cols / STRIP;
    for s in 0..strips {
        let mut acc = [0.0f32; STRIP];
        for row in data.chunks_exact(cols) {
            let row: &[f32; STRIP] = row[s * STRIP..(s + 1) * STRIP].try_into().expect("strip");
            for (a, x) in acc.iter_mut().zip(row) {
                *a += x;
            }
        }
        out[s * STRIP..(s + 1) * STRIP].copy_from_slice(&acc);
    }
    let rest = strips * STRIP;
    for row in data.chunks_exact(cols) {
        for (o, x) in out[rest..].iter_mut().zip(&row[rest..]) {
            *o += x;
        }
    }
    out
}

widest! {
    /// `a[i] += b[i]` for every i (the lengths must match).
    pub fn add_assign(a: &mut [f32], b: &[f32]) = add_assign_body
}

#[inline(always)]
fn add_assign_body(a: &mut [f32], b: &[f32]) {
    assert_eq!(a.len(), b.len(), "add lengths");
    for (a, b) in a.iter_mut().zip(b) {
        *a += b;
    }
}

widest! {
    /// `x[i] = max(x[i], 0)` with NaN and −0 mapped to +0 (`if v > 0 { v } else { 0 }`).
    pub fn relu_in_place(x: &mut [f32]) = relu_in_place_body
}

#[inline(always)]
fn relu_in_place_body(x: &mut [f32]) {
    for v in x.iter_mut() {
        *v = if *v > 0.0 { *v } else { 0.0 };
    }
}

/// Test values of every kind an element pass meets: ordinary ones with, every fifth, a zero
/// of either sign, a tiny value about the flush threshold of `nn` (2⁻⁶⁴), a subnormal, the
/// largest or smallest normal, an infinity or a NaN.
#[cfg(test)]
pub(crate) fn awkward_values(n: usize, seed: u32) -> Vec<f32> {
    let special = [
        0.0,
        -0.0,
        1e-30,
        -1e-30,
        5.421_011e-20,
        -5.421_011e-20,
        -4e-20,
        f32::from_bits(1),
        f32::from_bits(3),
        -f32::from_bits(0x007f_ffff),
        f32::MIN_POSITIVE,
        3e38,
        f32::INFINITY,
        f32::NAN,
    ];
    let mut s = seed;
    (0..n)
        .map(|i| {
            s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            if i % 5 == 2 {
                special[(s >> 8) as usize % special.len()]
            } else {
                ((s >> 8) as f32 / (1 << 24) as f32 - 0.5) * 8.0
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bits(x: &[f32]) -> Vec<u32> {
        x.iter().map(|v| v.to_bits()).collect()
    }

    #[test]
    fn every_variant_gives_the_bits_of_the_plain_loop() {
        // Widths around a strip (and none), rows of one and several.
        for (rows, cols) in [(1, 1), (3, 4), (7, 64), (5, 130), (256, 128), (2, 0)] {
            let x = awkward_values(rows * cols, (rows * 31 + cols) as u32);
            let mut want = vec![0.0f32; cols];
            for row in x
                .chunks_exact(cols.max(1))
                .take(if cols == 0 { 0 } else { rows })
            {
                for (o, v) in want.iter_mut().zip(row) {
                    *o += v;
                }
            }
            assert_eq!(bits(&column_sums(&x, cols)), bits(&want), "{rows} × {cols}");
            assert_eq!(bits(&column_sums_body(&x, cols)), bits(&want));
        }
        let n = 1000 + 13;
        let (a0, b) = (awkward_values(n, 1), awkward_values(n, 2));
        let mut a = a0.clone();
        add_assign(&mut a, &b);
        let want: Vec<f32> = a0.iter().zip(&b).map(|(x, y)| x + y).collect();
        assert_eq!(bits(&a), bits(&want));

        let mut r = a0.clone();
        relu_in_place(&mut r);
        let want: Vec<f32> = a0.iter().map(|&v| if v > 0.0 { v } else { 0.0 }).collect();
        assert_eq!(bits(&r), bits(&want));
    }
}
