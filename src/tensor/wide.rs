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
                match $crate::tensor::wide::width() {
                    // SAFETY: `width` names an instruction set only if the CPU has it.
                    $crate::tensor::wide::Width::Avx512 => return unsafe { avx512($($arg),*) },
                    // SAFETY: as above.
                    $crate::tensor::wide::Width::Avx2 => return unsafe { avx2($($arg),*) },
                    $crate::tensor::wide::Width::Baseline => {}
                }
            }
            $body($($arg),*)
        }
    };
}
pub(crate) use widest;

/// The vector width a [`widest!`] function runs at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Width {
    Baseline,
    Avx2,
    Avx512,
}

/// The widest of AVX-512F and AVX2 the CPU has (in tests, at most [`cap_width`]'s).
pub fn width() -> Width {
    #[cfg(target_arch = "x86_64")]
    let have = if std::arch::is_x86_feature_detected!("avx512f") {
        Width::Avx512
    } else if std::arch::is_x86_feature_detected!("avx2") {
        Width::Avx2
    } else {
        Width::Baseline
    };
    #[cfg(not(target_arch = "x86_64"))]
    let have = Width::Baseline;
    #[cfg(test)]
    let have = have.min(CAP.with(std::cell::Cell::get));
    have
}

#[cfg(test)]
thread_local! {
    static CAP: std::cell::Cell<Width> = const { std::cell::Cell::new(Width::Avx512) };
}

/// Runs `f` with this thread's [`widest!`] functions at most `cap` wide (tests: every
/// compiled variant on one machine).
#[cfg(test)]
pub(crate) fn cap_width<R>(cap: Width, f: impl FnOnce() -> R) -> R {
    let before = CAP.with(|c| c.replace(cap));
    let r = f();
    CAP.with(|c| c.set(before));
    r
}

/// Columns per strip of [`column_sums`]: 64 sums stay in registers (4 AVX-512 vectors, 8
/// AVX2, the 16 SSE2 registers) while the rows go by.
const STRIP: usize = 64;

/// Elements from which a pass splits its output over the pool's threads (each element's
/// operations are its own, so the bits do not depend on the split).
const PARALLEL_ELEMENTS: usize = 1 << 16;

/// Parts and elements per part for a pass over `len` outputs touching `work` elements:
/// one part below [`PARALLEL_ELEMENTS`] or on one thread; parts a multiple of `align` long.
fn split(len: usize, work: usize, align: usize) -> (usize, usize) {
    let threads = super::pool::threads();
    if work < PARALLEL_ELEMENTS || threads < 2 || len == 0 {
        return (1, len.max(1));
    }
    let chunk = len.div_ceil(threads).div_ceil(align) * align;
    (len.div_ceil(chunk), chunk)
}

/// Σ over rows of each column of the row-major `data` with `cols` columns, rows added top to
/// bottom from +0 (a bias's gradient); large ones split by columns over the pool's threads.
pub fn column_sums(data: &[f32], cols: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; cols];
    column_sums_to(data, cols, &mut out);
    out
}

/// [`column_sums`] written into `out` (of `cols` values, whatever they held).
pub fn column_sums_to(data: &[f32], cols: usize, out: &mut [f32]) {
    out.fill(0.0);
    column_sums_on(data, cols, out);
}

/// The rows of `data` added to the sums `out` holds, top to bottom (a later block of rows
/// going on with [`column_sums`] of the rows above it: the bits of the sums over all of them).
pub fn column_sums_on(data: &[f32], cols: usize, out: &mut [f32]) {
    assert_eq!(out.len(), cols, "one sum a column");
    let (parts, chunk) = split(cols, data.len(), STRIP);
    super::pool::for_chunks(out, chunk, parts, |i, part| {
        column_sums_into(data, cols, i * chunk, part)
    });
}

widest! {
    /// The rows of the columns `first..first + out.len()` added to the sums in `out`.
    fn column_sums_into(data: &[f32], cols: usize, first: usize, out: &mut [f32]) = column_sums_body
}

#[inline(always)]
fn column_sums_body(data: &[f32], cols: usize, first: usize, out: &mut [f32]) {
    if cols == 0 {
        return;
    }
    // Strips of STRIP columns, each summed down every row in registers; then the columns
    // after the last strip, row by row in memory. Each column's additions are the same,
    // in the same order, either way.
    let strips = out.len() / STRIP;
    for s in 0..strips {
        let (from, to) = (first + s * STRIP, first + (s + 1) * STRIP);
        let mut acc: [f32; STRIP] = out[s * STRIP..(s + 1) * STRIP].try_into().expect("strip");
        for row in data.chunks_exact(cols) {
            let row: &[f32; STRIP] = row[from..to].try_into().expect("strip");
            for (a, x) in acc.iter_mut().zip(row) {
                *a += x;
            }
        }
        out[s * STRIP..(s + 1) * STRIP].copy_from_slice(&acc);
    }
    let rest = strips * STRIP;
    let end = first + out.len();
    for row in data.chunks_exact(cols) {
        for (o, x) in out[rest..].iter_mut().zip(&row[first + rest..end]) {
            *o += x;
        }
    }
}

/// `pass(a, b)` over `a` and `b` (of one length), in parts over the pool when they are large:
/// each part the matching stretch of both.
fn split_pass(a: &mut [f32], b: &[f32], pass: fn(&mut [f32], &[f32])) {
    assert_eq!(a.len(), b.len(), "pass lengths");
    let (parts, chunk) = split(a.len(), a.len(), STRIP);
    super::pool::for_chunks(a, chunk, parts, |i, part| {
        pass(part, &b[i * chunk..i * chunk + part.len()])
    });
}

/// `a[i] += b[i]` for every i (the lengths must match); large ones split over the pool.
pub fn add_assign(a: &mut [f32], b: &[f32]) {
    split_pass(a, b, add_assign_pass);
}

widest! {
    fn add_assign_pass(a: &mut [f32], b: &[f32]) = add_assign_body
}

#[inline(always)]
fn add_assign_body(a: &mut [f32], b: &[f32]) {
    for (a, b) in a.iter_mut().zip(b) {
        *a += b;
    }
}

/// A ReLU's backward in place: `d[i]` where `x[i] > 0`, else +0 (NaN inputs too); large ones
/// split over the pool.
pub fn relu_backward(d: &mut [f32], x: &[f32]) {
    split_pass(d, x, relu_backward_pass);
}

widest! {
    fn relu_backward_pass(d: &mut [f32], x: &[f32]) = relu_backward_body
}

#[inline(always)]
fn relu_backward_body(d: &mut [f32], x: &[f32]) {
    for (d, &v) in d.iter_mut().zip(x) {
        *d = if v > 0.0 { *d } else { 0.0 };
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
        for cap in [Width::Avx512, Width::Avx2, Width::Baseline] {
            eprintln!("at most {cap:?}: runs at {:?}", cap_width(cap, width));
            cap_width(cap, variants_match_the_plain_loop);
        }
    }

    fn variants_match_the_plain_loop() {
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
            let mut plain = vec![0.0; cols];
            column_sums_body(&x, cols, 0, &mut plain);
            assert_eq!(bits(&plain), bits(&want));
        }
        let n = 1000 + 13;
        let (a0, b) = (awkward_values(n, 1), awkward_values(n, 2));
        let mut a = a0.clone();
        add_assign(&mut a, &b);
        let want: Vec<f32> = a0.iter().zip(&b).map(|(x, y)| x + y).collect();
        assert_eq!(bits(&a), bits(&want));

        let mut d = a0.clone();
        relu_backward(&mut d, &b);
        let want: Vec<f32> = a0
            .iter()
            .zip(&b)
            .map(|(&d, &v)| if v > 0.0 { d } else { 0.0 })
            .collect();
        assert_eq!(bits(&d), bits(&want));

        let mut r = a0.clone();
        relu_in_place(&mut r);
        let want: Vec<f32> = a0.iter().map(|&v| if v > 0.0 { v } else { 0.0 }).collect();
        assert_eq!(bits(&r), bits(&want));
    }

    #[test]
    fn large_passes_split_over_threads_keep_their_bits() {
        // 300 × 256 (above the split threshold) and 300 × 200 (a part shorter than the
        // others, columns after the last strip), on one thread and on two and three.
        let _lock = crate::tensor::pool::SETTING_LOCK.lock();
        for cols in [256, 200] {
            let n = 300 * cols;
            let (x, y) = (awkward_values(n, 5), awkward_values(n, 6));
            let run = |threads: usize| {
                crate::tensor::pool::set_threads(threads);
                let sums = column_sums(&x, cols);
                let (mut a, mut d) = (x.clone(), x.clone());
                add_assign(&mut a, &y);
                relu_backward(&mut d, &y);
                crate::tensor::pool::set_threads(0);
                [bits(&sums), bits(&a), bits(&d)]
            };
            let one = run(1);
            assert_eq!(one, run(2), "{cols} columns");
            assert_eq!(one, run(3), "{cols} columns");
        }
    }
}
