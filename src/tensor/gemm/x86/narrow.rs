//! Products with at most 4 output columns (the critics' Q, the actor's heads and their weight
//! gradients): vectors run down the rows of C instead of across its few columns, each lane
//! still one element's sum in k order. The AVX2 kernel ([`narrow_avx2`]) transposes A's rows
//! in registers where they are contiguous in k, as the AVX-512 [`narrow_rows_512`] does 16
//! rows at a time; [`narrow_transposed_512`] reads a transposed A in place. A continued
//! product ([`Gemm::continued`]) starts each lane from C's element instead of +0. Safety
//! rests on the caller's facts, as in the parent module.
#![deny(unsafe_op_in_unsafe_fn)]

use std::arch::x86_64::*;

use super::super::{Epilogue, Gemm};
use super::{transpose8x8, Vector, V16, V8};

/// Columns of C at most that [`narrow`] takes, and the rows a product needs for it.
pub(super) const NARROW_N: usize = 4;
pub(super) const NARROW_MIN_M: usize = 16;

/// Rows `i..i + 8` of A at columns `kk..kk + 8`, transposed: vector t holds column kk + t
/// of the 8 rows. A's rows are contiguous in k (`cs_a == 1`), and all 64 elements exist.
/// Moves values only (unpack, shuffle, lane permute), so no bit changes.
///
/// # Safety
/// AVX2; the 64 elements are inside `a` (rows i..i + 8 < m, kk + 8 ≤ k).
#[inline(always)]
unsafe fn transposed8(g: &Gemm, a: *const f32, i: usize, kk: usize) -> [__m256; 8] {
    // SAFETY: the caller vouches for the elements and for AVX2.
    unsafe { transpose8x8(a.add(i * g.rs_a + kk), g.rs_a) }
}

/// The accumulators a tile of `RV` vectors of rows starts from, vector v of column j holding
/// rows i0 + L·v.. of column j (L the vector's lanes): +0, or in a continued product
/// (`g.cont`) C's values there, so that each lane's sum goes on from its element (lanes past
/// C's last row start at +0 and are never stored). `buf` holds at least N·RV·L values.
///
/// # Safety
/// The vector's instruction set; C (N = n columns) has rows i0..min(i0 + L·RV, m), and holds
/// values there when `g.cont`.
#[inline(always)]
unsafe fn start_tile<V: Vector, const N: usize, const RV: usize>(
    g: &Gemm,
    c: *const f32,
    i0: usize,
    buf: &mut [f32],
) -> [[V; N]; RV] {
    let rows = V::LANES * RV;
    // SAFETY: the caller vouches for the instruction set and for C's rows; buf's (j·RV +
    // v)·L + L ≤ N·RV·L values are inside it (asserted).
    unsafe {
        if !g.cont {
            return [[V::zero(); N]; RV];
        }
        assert!(buf.len() >= N * rows);
        for r in 0..rows {
            for j in 0..N {
                buf[j * rows + r] = if i0 + r < g.m {
                    *c.add((i0 + r) * g.n + j)
                } else {
                    0.0
                };
            }
        }
        std::array::from_fn(|v| {
            std::array::from_fn(|j| V::load(buf.as_ptr().add((j * RV + v) * V::LANES)))
        })
    }
}

/// A product with `N` ≤ 4 output columns (the critics' Q, the actor's heads, their weight
/// gradients) on AVX2: vectors run down the rows of C, `RV` vectors of 8 rows a tile, so no
/// lane idles as it would across 1 to 4 columns. Each lane still sums its own element from
/// +0 (C's value when continued) in k order, one fused multiply-add a step: the bits of
/// every other kernel.
///
/// A step's 8 rows of A come from one load where A's rows sit side by side (`rs_a == 1`,
/// Aᵀ·B), from an 8 × 8 transpose in registers where they are contiguous in k, and element
/// by element (zero past m) at the edges; B's N values of a step are broadcast. The
/// epilogue is the scalar one, applied once C is written.
///
/// # Safety
/// AVX2 and FMA, [`Gemm::check`] passed for (a, b), `g.n == N`, `g.k ≥ 1`, and `c` points
/// to m·n writable f32 (initialised when `g.cont`, else they need not be).
#[inline(always)]
// Index loops over the const RV and N: they unroll, and the accumulators stay in registers.
#[allow(clippy::needless_range_loop)]
unsafe fn narrow<const N: usize, const RV: usize>(
    g: &Gemm,
    a: &[f32],
    b: &[f32],
    c: *mut f32,
    epi: Epilogue,
) {
    debug_assert!(g.n == N && N <= NARROW_N && g.k >= 1);
    let ap = a.as_ptr();
    let mut out = [0.0f32; 32 * NARROW_N];
    debug_assert!(8 * RV <= 32);
    let mut i0 = 0;
    while i0 < g.m {
        // SAFETY (the vector operations below): AVX2 and FMA by the caller; C's rows from
        // i0 on are inside it (i0 < m).
        let mut acc: [[V8; N]; RV] = unsafe { start_tile(g, c, i0, &mut out) };
        // Columns kk0..kk0 + kb of each row vector's 8 rows: filled a block of 8 steps at
        // a time, then read back from L1 by the steps, whose loops over the RV vectors and
        // N columns unroll and keep the accumulators in registers.
        // SAFETY: AVX by the caller.
        let mut blk = [[unsafe { _mm256_setzero_ps() }; 8]; RV];
        let mut kk0 = 0;
        while kk0 < g.k {
            let kb = 8.min(g.k - kk0);
            for (v, cols) in blk.iter_mut().enumerate() {
                let i = i0 + 8 * v;
                let full = i + 8 <= g.m;
                // No closures here: they would not inherit this function's instruction set.
                // SAFETY (the loads): rows i..i + 8 < m where `full`, columns < k; the
                // transpose also needs kk0 + 8 ≤ k (kb == 8). Inside A by `check`.
                if full && g.rs_a == 1 {
                    for (t, col) in cols.iter_mut().enumerate().take(kb) {
                        *col = unsafe { _mm256_loadu_ps(ap.add(i + (kk0 + t) * g.cs_a)) };
                    }
                } else if full && g.cs_a == 1 && kb == 8 {
                    *cols = unsafe { transposed8(g, ap, i, kk0) };
                } else {
                    for (t, col) in cols.iter_mut().enumerate().take(kb) {
                        let mut lanes = [0.0f32; 8];
                        for (r, x) in lanes.iter_mut().enumerate() {
                            if i + r < g.m {
                                *x = a[(i + r) * g.rs_a + (kk0 + t) * g.cs_a];
                            }
                        }
                        *col = unsafe { _mm256_loadu_ps(lanes.as_ptr()) };
                    }
                }
            }
            for t in 0..kb {
                let row = (kk0 + t) * g.rs_b;
                let mut bv = [unsafe { _mm256_setzero_ps() }; N];
                for (j, x) in bv.iter_mut().enumerate() {
                    // SAFETY: B's (kk, j), kk < k and j < N = n, is inside B by `check`.
                    *x = unsafe { _mm256_set1_ps(*b.as_ptr().add(row + j * g.cs_b)) };
                }
                for v in 0..RV {
                    let col = blk[v][t];
                    for j in 0..N {
                        // SAFETY: AVX2 and FMA by the caller.
                        acc[v][j] = V8(unsafe { _mm256_fmadd_ps(col, bv[j], acc[v][j].0) });
                    }
                }
            }
            kk0 += kb;
        }
        for (v, acc) in acc.iter().enumerate() {
            for (j, x) in acc.iter().enumerate() {
                // SAFETY: (j·RV + v)·8 + 8 ≤ N·RV·8 ≤ out's length.
                unsafe { _mm256_storeu_ps(out.as_mut_ptr().add((j * RV + v) * 8), x.0) };
            }
        }
        for r in 0..(8 * RV).min(g.m - i0) {
            for j in 0..N {
                // SAFETY: (i0 + r)·n + j < m·n, inside C.
                unsafe { c.add((i0 + r) * g.n + j).write(out[j * RV * 8 + r]) };
            }
        }
        i0 += 8 * RV;
    }
    // SAFETY: every one of C's m·n elements was written above.
    let c = unsafe { std::slice::from_raw_parts_mut(c, g.m * g.n) };
    epi.apply(c, g.n);
}

/// [`narrow`] compiled for AVX2 and FMA, for [`super::avx512`]'s products of at most 4 columns.
///
/// # Safety
/// As [`narrow`]'s, with `g.n ≤ NARROW_N`.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn narrow_avx2(g: &Gemm, a: &[f32], b: &[f32], c: *mut f32, epi: Epilogue) {
    // SAFETY: forwarded from this function's contract (n is the const N in each arm).
    unsafe {
        match g.n {
            1 => narrow::<1, 4>(g, a, b, c, epi),
            2 => narrow::<2, 2>(g, a, b, c, epi),
            3 => narrow::<3, 2>(g, a, b, c, epi),
            // One vector of rows for 4 columns: with two, the 8 accumulators, 4 broadcasts
            // and 2 rows outgrow AVX2's 16 registers and one accumulator went through the
            // stack every step (Zen 4, 4096×128×4: 22 GFLOP/s with two, 38 with one).
            _ => narrow::<4, 1>(g, a, b, c, epi),
        }
    }
}

/// A 16-lane tile's accumulators laid out by column, on their way to C.
type TileBuf = [f32; 16 * NARROW_T_RV * NARROW_N];

/// Writes a 16-lane tile's accumulators (vector v of column j holds rows i0 + 16·v.. of
/// column j) into C's rows i0..i0 + 16·RV, N columns wide, through the kernel's buffer `out`
/// (made once a product, not once a tile).
///
/// # Safety
/// AVX-512F; C (N columns) has rows i0..i0 + 16·RV.
#[inline(always)]
unsafe fn store_tile<const N: usize, const RV: usize>(
    acc: &[[V16; N]; RV],
    out: &mut TileBuf,
    c: *mut f32,
    i0: usize,
) {
    let rows = 16 * RV;
    debug_assert!(RV * N <= NARROW_T_RV * NARROW_N);
    // SAFETY: (j·RV + v)·16 + 16 ≤ 16·RV·N ≤ out's length; C's elements (i0 + r)·N + j
    // with r < rows are inside C by the caller; AVX-512F by the caller.
    unsafe {
        for (v, acc) in acc.iter().enumerate() {
            for (j, x) in acc.iter().enumerate() {
                x.store(out.as_mut_ptr().add((j * RV + v) * 16));
            }
        }
        for r in 0..rows {
            for j in 0..N {
                c.add((i0 + r) * N + j).write(out[j * rows + r]);
            }
        }
    }
}

/// After the full 16-lane tiles (rows ..full of C): the rows full.. on [`narrow_avx2`], A
/// shifted by `from` elements to its row full (the same sums, at offsets `check` proved),
/// then the epilogue over all of C.
///
/// # Safety
/// As the 16-lane kernels' (AVX2 and FMA), with rows ..full of C written.
#[inline(always)]
unsafe fn finish(
    g: &Gemm,
    (a, from): (&[f32], usize),
    b: &[f32],
    c: *mut f32,
    full: usize,
    epi: Epilogue,
) {
    // SAFETY: rows full.. of C start at full·n; A from `from` holds their rows; forwarded.
    unsafe {
        if full < g.m {
            let rest = Gemm {
                m: g.m - full,
                ..*g
            };
            narrow_avx2(&rest, &a[from..], b, c.add(full * g.n), Epilogue::NONE);
        }
        // SAFETY: every one of C's m·n elements was written.
        let c = std::slice::from_raw_parts_mut(c, g.m * g.n);
        epi.apply(c, g.n);
    }
}

/// Rows `i..i + 16` of A at columns `kk..kk + 8`, transposed: vector t holds column kk + t
/// of the 16 rows (two 8 × 8 transposes, side by side). Moves values only.
///
/// # Safety
/// AVX-512F and AVX2; the 128 elements are inside `a` (rows i..i + 16 ≤ m, kk + 8 ≤ k, A's
/// rows contiguous in k).
#[inline(always)]
unsafe fn transposed16(g: &Gemm, a: *const f32, i: usize, kk: usize) -> [V16; 8] {
    // SAFETY: the caller vouches for the elements and the instruction sets.
    unsafe {
        let lo = transposed8(g, a, i, kk);
        let hi = transposed8(g, a, i + 8, kk);
        std::array::from_fn(|t| {
            let wide = _mm512_castpd256_pd512(_mm256_castps_pd(lo[t]));
            V16(_mm512_castpd_ps(_mm512_insertf64x4::<1>(
                wide,
                _mm256_castps_pd(hi[t]),
            )))
        })
    }
}

/// [`narrow`] at 16 lanes for A's rows contiguous in k (`cs_a == 1`: the heads' forward
/// products, o·W with 1 to 4 columns): `RV` vectors of 16 rows a tile, so that 4 columns
/// have 8 independent chains instead of AVX2's 4 (which wait on the fused multiply-add's
/// latency). Each lane sums its own element from +0 (C's value when continued) in k order,
/// one fused multiply-add a step: the bits of every other kernel. Rows past the last full
/// tile go to [`narrow_avx2`]; the epilogue is the scalar one, applied once C is written.
///
/// # Safety
/// AVX-512F, AVX2 and FMA, [`Gemm::check`] passed for (a, b), `g.cs_a == 1`, `g.n == N`,
/// `g.k ≥ 1`, and `c` points to m·n writable f32 (initialised when `g.cont`, else they
/// need not be).
#[inline(always)]
// Index loops over the const RV and N: they unroll, and the accumulators stay in registers.
#[allow(clippy::needless_range_loop)]
unsafe fn narrow_rows<const N: usize, const RV: usize>(
    g: &Gemm,
    a: &[f32],
    b: &[f32],
    c: *mut f32,
    epi: Epilogue,
) {
    debug_assert!(g.cs_a == 1 && g.n == N && N <= NARROW_N && g.k >= 1);
    let rows = 16 * RV;
    let full = g.m / rows * rows;
    let (ap, bp) = (a.as_ptr(), b.as_ptr());
    let mut out: TileBuf = [0.0; 16 * NARROW_T_RV * NARROW_N];
    debug_assert!(RV * N <= ROWS_CHAINS);
    let mut i0 = 0;
    // SAFETY (the whole body): the instruction sets by the caller. A's (i, kk) for i < full
    // ≤ m and kk < k is at i·rs_a + kk, B's (kk, j), j < N = n, at kk·rs_b + j·cs_b, both
    // inside their slices by `check`; C's rows i0..i0 + rows ≤ full hold (i0 + r)·n + j.
    unsafe {
        while i0 < full {
            let mut acc: [[V16; N]; RV] = start_tile(g, c, i0, &mut out);
            let mut blk = [[V16::zero(); 8]; RV];
            let mut kk0 = 0;
            while kk0 < g.k {
                let kb = 8.min(g.k - kk0);
                for (v, cols) in blk.iter_mut().enumerate() {
                    let i = i0 + 16 * v;
                    if kb == 8 {
                        *cols = transposed16(g, ap, i, kk0);
                    } else {
                        for (t, col) in cols.iter_mut().enumerate().take(kb) {
                            let lanes: [f32; 16] =
                                std::array::from_fn(|r| *ap.add((i + r) * g.rs_a + kk0 + t));
                            *col = V16::load(lanes.as_ptr());
                        }
                    }
                }
                for t in 0..kb {
                    let mut bv = [V16::zero(); N];
                    for j in 0..N {
                        bv[j] = V16::splat(*bp.add((kk0 + t) * g.rs_b + j * g.cs_b));
                    }
                    for v in 0..RV {
                        let col = blk[v][t];
                        for j in 0..N {
                            acc[v][j] = col.fma(bv[j], acc[v][j]);
                        }
                    }
                }
                kk0 += kb;
            }
            store_tile(&acc, &mut out, c, i0);
            i0 += rows;
        }
        // Rows full.. of C are A's rows full...
        finish(g, (a, full * g.rs_a), b, c, full, epi);
    }
}

/// Accumulators (RV · N vectors) of a tile of [`narrow_rows`] at most: two FMA pipes of
/// 4-cycle latency (Zen 4 and 5) need 8 independent chains to stay busy.
const ROWS_CHAINS: usize = 8;

/// [`narrow_rows`] compiled for AVX-512F (with AVX2 and FMA for its transposes and edge rows).
///
/// # Safety
/// As [`narrow_rows`]'s, with `g.n ≤ NARROW_N`.
#[target_feature(enable = "avx512f,avx2,fma")]
pub(super) unsafe fn narrow_rows_512(g: &Gemm, a: &[f32], b: &[f32], c: *mut f32, epi: Epilogue) {
    // SAFETY: forwarded from this function's contract (n is the const N in each arm). RV · N
    // ≤ ROWS_CHAINS accumulators, 8 or 6 of them.
    unsafe {
        match g.n {
            1 => narrow_rows::<1, 8>(g, a, b, c, epi),
            2 => narrow_rows::<2, 4>(g, a, b, c, epi),
            3 => narrow_rows::<3, 2>(g, a, b, c, epi),
            _ => narrow_rows::<4, 2>(g, a, b, c, epi),
        }
    }
}

/// Rows of C per vector of [`narrow_transposed`], and its vectors per tile.
pub(super) const NARROW_T_RV: usize = 4;

/// A product with `N` ≤ 4 output columns whose left operand is transposed in place (Aᵀ·B,
/// `rs_a == 1`: the weight gradients of the critics' Q and the actor's heads) on AVX-512F:
/// vectors of 16 rows of C down the rows, `RV` of them a tile, so no lane idles. A step's
/// 16·RV values of A are one contiguous run of A's row kk, loaded in place (no staging, no
/// transpose); B's N values are broadcast. Each lane sums its own element from +0 (C's
/// value when continued) in k order, one fused multiply-add a step: the bits of every other
/// kernel. Rows past the last full tile go to [`narrow_avx2`]; the epilogue is the scalar
/// one, applied once C is written.
///
/// # Safety
/// AVX-512F, AVX2 and FMA, [`Gemm::check`] passed for (a, b), `g.rs_a == 1`, `g.n == N`,
/// `g.k ≥ 1`, and `c` points to m·n writable f32 (initialised when `g.cont`, else they
/// need not be).
#[inline(always)]
// Index loops over the const RV and N: they unroll, and the accumulators stay in registers.
#[allow(clippy::needless_range_loop)]
unsafe fn narrow_transposed<const N: usize, const RV: usize>(
    g: &Gemm,
    a: &[f32],
    b: &[f32],
    c: *mut f32,
    epi: Epilogue,
) {
    debug_assert!(g.rs_a == 1 && g.n == N && N <= NARROW_N && g.k >= 1);
    let rows = 16 * RV;
    let full = g.m / rows * rows;
    let (ap, bp) = (a.as_ptr(), b.as_ptr());
    let mut out: TileBuf = [0.0; 16 * NARROW_T_RV * NARROW_N];
    debug_assert!(RV <= NARROW_T_RV);
    let mut i0 = 0;
    // SAFETY (the whole body): AVX-512F by the caller. A's (i, kk) for i < full ≤ m and
    // kk < k is at i + kk·cs_a and B's (kk, j), j < N = n, at kk·rs_b + j·cs_b, both inside
    // their slices by `check`; C's rows i0..i0 + rows < m hold (i0 + r)·n + j < m·n.
    unsafe {
        while i0 < full {
            let mut acc: [[V16; N]; RV] = start_tile(g, c, i0, &mut out);
            for kk in 0..g.k {
                let mut bv = [V16::zero(); N];
                for j in 0..N {
                    bv[j] = V16::splat(*bp.add(kk * g.rs_b + j * g.cs_b));
                }
                let run = ap.add(i0 + kk * g.cs_a);
                for v in 0..RV {
                    let av = V16::load(run.add(16 * v));
                    for j in 0..N {
                        acc[v][j] = av.fma(bv[j], acc[v][j]);
                    }
                }
            }
            store_tile(&acc, &mut out, c, i0);
            i0 += rows;
        }
        // Rows full.. of C are A's columns full...
        finish(g, (a, full), b, c, full, epi);
    }
}

/// [`narrow_transposed`] compiled for AVX-512F (with AVX2 and FMA for its edge rows).
///
/// # Safety
/// As [`narrow_transposed`]'s, with `g.n ≤ NARROW_N`.
#[target_feature(enable = "avx512f,avx2,fma")]
pub(super) unsafe fn narrow_transposed_512(
    g: &Gemm,
    a: &[f32],
    b: &[f32],
    c: *mut f32,
    epi: Epilogue,
) {
    // SAFETY: forwarded from this function's contract (n is the const N in each arm).
    unsafe {
        match g.n {
            1 => narrow_transposed::<1, NARROW_T_RV>(g, a, b, c, epi),
            2 => narrow_transposed::<2, NARROW_T_RV>(g, a, b, c, epi),
            3 => narrow_transposed::<3, NARROW_T_RV>(g, a, b, c, epi),
            _ => narrow_transposed::<4, NARROW_T_RV>(g, a, b, c, epi),
        }
    }
}
