//! SIMD kernels. Each is the same generic register-tiled loop over a vector type; the
//! `#[target_feature]` entry points compile it with that instruction set.
//!
//! Memory safety rests on facts established by the caller, [`Gemm::run_into`]: the CPU
//! has the instruction set, and [`Gemm::check`] passed for (a, b, c), so every
//! `a[i·rs_a + k·cs_a]` (i < m, k < k) and `b[k·rs_b + j·cs_b]` (j < n) is in bounds and
//! C is m·n f32 at a raw pointer (possibly uninitialised: the first k block writes each
//! element before a later block reads it); an epilogue's bias has n values and its gate
//! m·n (asserted there). Each unsafe block below says which offsets it touches.
#![deny(unsafe_op_in_unsafe_fn)]

use std::arch::x86_64::*;

use super::{pack_b, Epilogue, Gemm, KC, PACKED};
use crate::tensor::simd::{Vector, V16, V8};

mod narrow;
use narrow::{
    narrow_avx2, narrow_rows_512, narrow_transposed_512, NARROW_MIN_M, NARROW_N, NARROW_T_RV,
};

/// A tile of `rows` ≤ `MR` rows × `NV` vectors of output over one k block of `kc` steps,
/// its accumulators in registers: started at zero for the first block (`first`), else at
/// the partial sums in C. `FULL` tiles (rows = MR, cols = NV·LANES) have constant loop
/// bounds, so the accumulators stay in registers, and load and store C directly.
///
/// A's element (r, kk) of the block is at `ap + kk·ka + r·ra`; with `UNIT_RA` (a packed
/// micro-panel, or a transposed operand read in place) ra is 1 and the MR values of one kk
/// sit side by side, read from one pointer at constant offsets. B's row kk of the panel is
/// at `bp + kk·ldb`.
///
/// # Safety
/// The CPU supports `V`'s instruction set; rows i0..i0 + rows and columns j0..j0 + cols
/// are inside C (n columns; cols ≤ NV·LANES ≤ 64), with cols = NV·LANES when `FULL`;
/// `ap + kk·ka + r·ra` is readable for kk < kc, r < rows; `bp` is valid for reading
/// `(kc − 1)·ldb + NV·LANES` f32. On the last k block the epilogue is applied before the
/// store; its bias, if any, has n values, its gate m·n.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn tile<
    V: Vector,
    const MR: usize,
    const NV: usize,
    const FULL: bool,
    const UNIT_RA: bool,
    const UNROLL: bool,
>(
    n: usize,
    (ap, ka, ra): (*const f32, usize, usize),
    (bp, ldb): (*const f32, usize),
    (i0, rows): (usize, usize),
    (j0, cols): (usize, usize),
    kc: usize,
    first: bool,
    epi: Option<&Epilogue>,
    cp: *mut f32,
) {
    // SAFETY: C offsets (i0 + r)·n + j0 + v·LANES with r < rows and v·LANES < cols stay
    // inside the tile, which is inside C (and the gate, laid out as C); A and B reads are
    // at the offsets the caller vouches for. Partial tiles go through the 64-float `buf`
    // and padded copies, never past `cols` elements of a C, bias or gate row.
    unsafe {
        let rows = if FULL { MR } else { rows };
        let ra = if UNIT_RA { 1 } else { ra };
        let mut buf = [0.0f32; 64];
        let mut acc = [[V::zero(); NV]; MR];
        if !first {
            for (r, row) in acc.iter_mut().enumerate().take(rows) {
                let at = cp.add((i0 + r) * n + j0);
                if FULL {
                    for (v, x) in row.iter_mut().enumerate() {
                        *x = V::load(at.add(v * V::LANES));
                    }
                } else {
                    buf[..cols].copy_from_slice(std::slice::from_raw_parts(at, cols));
                    for (v, x) in row.iter_mut().enumerate() {
                        *x = V::load(buf.as_ptr().add(v * V::LANES));
                    }
                }
            }
        }
        let mut pa = ap;
        let mut pb = bp;
        // Full tiles step k four at a time: the same fused multiply-adds in the same k
        // order, with a quarter of the pointer arithmetic.
        let unrolled = if FULL && UNROLL { kc / 4 * 4 } else { 0 };
        for _ in 0..unrolled / 4 {
            for u in 0..4 {
                let mut bv = [V::zero(); NV];
                for (v, b) in bv.iter_mut().enumerate() {
                    *b = V::load(pb.add(u * ldb + v * V::LANES));
                }
                for (r, row) in acc.iter_mut().enumerate() {
                    let av = V::splat(*pa.add(u * ka + r * ra));
                    for v in 0..NV {
                        row[v] = av.fma(bv[v], row[v]);
                    }
                }
            }
            pa = pa.add(4 * ka);
            pb = pb.add(4 * ldb);
        }
        for _ in unrolled..kc {
            let mut bv = [V::zero(); NV];
            for (v, b) in bv.iter_mut().enumerate() {
                *b = V::load(pb.add(v * V::LANES));
            }
            for (r, row) in acc.iter_mut().enumerate().take(rows) {
                let av = V::splat(*pa.add(r * ra));
                for v in 0..NV {
                    row[v] = av.fma(bv[v], row[v]);
                }
            }
            pa = pa.add(ka);
            pb = pb.add(ldb);
        }
        if let Some(epi) = epi {
            if let Some(bias) = epi.bias {
                // Bias values j0.. of this tile: read in place for a full tile (j0 + cols
                // ≤ n), else through a zero-padded copy of its `cols` values.
                let mut padded = [0.0f32; 64];
                let bp = if FULL {
                    bias.as_ptr().add(j0)
                } else {
                    padded[..cols].copy_from_slice(&bias[j0..j0 + cols]);
                    padded.as_ptr()
                };
                let mut bv = [V::zero(); NV];
                for (v, b) in bv.iter_mut().enumerate() {
                    *b = V::load(bp.add(v * V::LANES));
                }
                for row in acc.iter_mut().take(rows) {
                    for v in 0..NV {
                        row[v] = row[v].add(bv[v]);
                    }
                }
            }
            if epi.relu {
                for row in acc.iter_mut().take(rows) {
                    for x in row.iter_mut() {
                        *x = x.relu();
                    }
                }
            }
            if let Some(gate) = epi.gate {
                // The gate's tile, as C's: in place when full, else a padded copy of
                // each row's `cols` values.
                let mut padded = [0.0f32; 64];
                for (r, row) in acc.iter_mut().enumerate().take(rows) {
                    let at = (i0 + r) * n + j0;
                    let gp = if FULL {
                        gate.as_ptr().add(at)
                    } else {
                        padded[..cols].copy_from_slice(&gate[at..at + cols]);
                        padded.as_ptr()
                    };
                    for (v, x) in row.iter_mut().enumerate() {
                        *x = x.gated(V::load(gp.add(v * V::LANES)));
                    }
                }
            }
        }
        for (r, row) in acc.iter().enumerate().take(rows) {
            let at = cp.add((i0 + r) * n + j0);
            if FULL {
                for (v, x) in row.iter().enumerate() {
                    x.store(at.add(v * V::LANES));
                }
            } else {
                for (v, x) in row.iter().enumerate() {
                    x.store(buf.as_mut_ptr().add(v * V::LANES));
                }
                std::ptr::copy_nonoverlapping(buf.as_ptr(), at, cols);
            }
        }
    }
}

/// The whole product (k ≥ 1) in k blocks of `kc`, tile by tile. B is read in place where
/// its columns are contiguous, unless `pack_all` (then every panel is packed, which keeps
/// a panel whose rows are a multiple of 1 KB apart from mapping onto a few L1 sets). Row
/// tiles run in the outer loop (a tile's A stays in L1 while every panel of B passes from
/// L2), or with `panel_outer` the panels do (a panel stays in L1 while every row tile's A
/// passes: for a transposed A, whose row tile is a few floats of each of kc lines).
///
/// # Safety
/// The CPU supports `V`'s instruction set, [`Gemm::check`] passed for (a, b) and `c`
/// points to m·n writable f32, which need not be initialised: the first k block writes
/// every element before a later one reads it.
#[inline(always)]
unsafe fn run<V: Vector, const MR: usize, const NV: usize, const UNROLL: bool>(
    g: &Gemm,
    a: &[f32],
    b: &[f32],
    c: *mut f32,
    epi: Epilogue,
    (kc_max, pack_all, panel_outer): (usize, bool, bool),
) {
    let nr = NV * V::LANES;
    debug_assert!(nr <= 64);
    let panels = g.n.div_ceil(nr);
    // With unit column stride, full panels are read from B in place (row stride rs_b);
    // only the last, partial panel is packed. Otherwise every panel is packed.
    let direct = g.cs_b == 1 && !pack_all;
    let full = if direct { g.n / nr } else { 0 };
    // The thread's packing buffer, taken out for the product and put back after (no
    // closure: the tiles must inline into this target-feature function).
    let mut packed = PACKED.take();
    let avx2 = std::arch::is_x86_feature_detected!("avx2");
    let mut k0 = 0;
    while k0 < g.k {
        let kc = kc_max.min(g.k - k0);
        let last = (k0 + kc == g.k && !epi.is_none()).then_some(&epi);
        if g.rs_b == 1 && g.cs_b != 1 && nr.is_multiple_of(8) && avx2 {
            // SAFETY: AVX2 checked once above; `check` passed for B, k0 + kc ≤ k, and
            // `full` ≤ the panel count.
            unsafe { pack_b_transposed(g, b, nr, (k0, kc), full, &mut packed) };
        } else {
            pack_b(g, b, nr, k0, kc, full, &mut packed);
        }
        let blk = Block {
            k0,
            kc,
            full,
            packed: packed.as_ptr(),
            last,
        };
        // Tiles of MR rows, then the rows after them in tiles of 8, 4, 2 and 1 rows, so that
        // every tile of a full panel has constant bounds (its accumulators in registers);
        // which tile sums an element, and in which order the tiles run, changes no
        // operation of its sum.
        // SAFETY (both orders): each (row tile, panel) is one `block_tile` inside C, as it
        // requires; the caller's guarantees carry over.
        if panel_outer {
            for p in 0..panels {
                let mut i0 = 0;
                while i0 < g.m {
                    let rows = row_step(MR, g.m - i0);
                    unsafe { block_tile::<V, MR, NV, UNROLL>(g, a, b, &blk, (i0, rows), p, c) };
                    i0 += rows;
                }
            }
        } else {
            let mut i0 = 0;
            while i0 < g.m {
                let rows = row_step(MR, g.m - i0);
                for p in 0..panels {
                    unsafe { block_tile::<V, MR, NV, UNROLL>(g, a, b, &blk, (i0, rows), p, c) };
                }
                i0 += rows;
            }
        }
        k0 += kc;
    }
    PACKED.set(packed);
}

/// One k block of [`run`]: rows k0..k0 + kc of B, whose panels from `full` on are packed
/// at `packed` (the earlier ones read in place); `last` is the epilogue on the last block.
struct Block<'e> {
    k0: usize,
    kc: usize,
    full: usize,
    packed: *const f32,
    last: Option<&'e Epilogue<'e>>,
}

/// The tile of rows i0..i0 + rows (`rows` from [`row_step`]) and panel `p` over one k block.
///
/// # Safety
/// As [`run`]'s, with `blk` a block of that product whose packed panels are in place, rows
/// ≤ min(MR, m − i0) and p < the panel count.
#[inline(always)]
unsafe fn block_tile<V: Vector, const MR: usize, const NV: usize, const UNROLL: bool>(
    g: &Gemm,
    a: &[f32],
    b: &[f32],
    blk: &Block,
    (i0, rows): (usize, usize),
    p: usize,
    c: *mut f32,
) {
    let (nr, (k0, kc, full)) = (NV * V::LANES, (blk.k0, blk.kc, blk.full));
    // A's rows i0.. from column k0 on: element (r, kk) at r·rs_a + kk·cs_a.
    let apanel = (
        a.as_ptr().wrapping_add(i0 * g.rs_a + k0 * g.cs_a),
        g.cs_a,
        g.rs_a,
    );
    let cols = nr.min(g.n - p * nr);
    let src = if p < full {
        (b.as_ptr().wrapping_add(k0 * g.rs_b + p * nr), g.rs_b)
    } else {
        (blk.packed.wrapping_add((p - full) * kc * nr), nr)
    };
    let (ri, cj, last) = ((i0, rows), (p * nr, cols), blk.last);
    let f = k0 == 0 && !g.cont;
    // SAFETY: rows ≤ min(MR, m − i0) and cols = min(nr, n − p·nr) keep the tile inside C;
    // A's elements (i0 + r, k0 + kk), r < rows, kk < kc, are inside A by `check` (k0 + kc ≤
    // k); `src` is a panel as described at `Block`; the caller's instruction-set guarantee
    // carries over.
    unsafe {
        match (cols == nr, apanel.2 == 1) {
            (true, true) => {
                full_tile::<V, MR, NV, true, UNROLL>(g.n, apanel, src, ri, cj, kc, f, last, c)
            }
            (false, true) => {
                tile::<V, MR, NV, false, true, UNROLL>(g.n, apanel, src, ri, cj, kc, f, last, c)
            }
            (true, false) => {
                full_tile::<V, MR, NV, false, UNROLL>(g.n, apanel, src, ri, cj, kc, f, last, c)
            }
            (false, false) => {
                tile::<V, MR, NV, false, false, UNROLL>(g.n, apanel, src, ri, cj, kc, f, last, c)
            }
        }
    }
}

/// Rows of the next row tile with `left` rows of C to go: MR while there are that many,
/// then the largest of 8, 4, 2 and 1 that fits (and is below MR).
fn row_step(mr: usize, left: usize) -> usize {
    if left >= mr {
        return mr;
    }
    [8, 4, 2, 1]
        .into_iter()
        .find(|&r| r < mr && r <= left)
        .expect("1 fits")
}

/// A [`tile`] of a full panel with `rows` (from [`row_step`]) rows of constant bound.
///
/// # Safety
/// As [`tile`] with `FULL`, for `rows` rows, which is MR or one of 8, 4, 2, 1 below MR.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn full_tile<
    V: Vector,
    const MR: usize,
    const NV: usize,
    const UNIT_RA: bool,
    const UNROLL: bool,
>(
    n: usize,
    ap: (*const f32, usize, usize),
    bp: (*const f32, usize),
    (i0, rows): (usize, usize),
    cj: (usize, usize),
    kc: usize,
    first: bool,
    epi: Option<&Epilogue>,
    cp: *mut f32,
) {
    let ri = (i0, rows);
    // SAFETY: forwarded; each arm's row count is `rows`.
    unsafe {
        match rows {
            r if r == MR => {
                tile::<V, MR, NV, true, UNIT_RA, UNROLL>(n, ap, bp, ri, cj, kc, first, epi, cp)
            }
            8 => tile::<V, 8, NV, true, UNIT_RA, UNROLL>(n, ap, bp, ri, cj, kc, first, epi, cp),
            4 => tile::<V, 4, NV, true, UNIT_RA, UNROLL>(n, ap, bp, ri, cj, kc, first, epi, cp),
            2 => tile::<V, 2, NV, true, UNIT_RA, UNROLL>(n, ap, bp, ri, cj, kc, first, epi, cp),
            1 => tile::<V, 1, NV, true, UNIT_RA, UNROLL>(n, ap, bp, ri, cj, kc, first, epi, cp),
            _ => unreachable!("row_step gives MR, 8, 4, 2 or 1"),
        }
    }
}

/// [`super::pack_b`] for a transposed right operand (`rs_b == 1`, `cs_b > 1`: B stored
/// n × k, as in A·Bᵀ), with 8 × 8 blocks transposed in registers instead of one element at
/// a time: the same panels, the same values (they are moved, never computed).
///
/// # Safety
/// AVX2, [`Gemm::check`] passed for B, `nr` a multiple of 8, `first` ≤ the panel count and
/// k0 + kc ≤ k.
#[target_feature(enable = "avx2")]
unsafe fn pack_b_transposed(
    g: &Gemm,
    b: &[f32],
    nr: usize,
    (k0, kc): (usize, usize),
    first: usize,
    out: &mut Vec<f32>,
) {
    debug_assert!(g.rs_b == 1 && nr.is_multiple_of(8) && k0 + kc <= g.k);
    let panels = g.n.div_ceil(nr);
    // Every element of the first `len` is written below, as in `pack_b`.
    let len = (panels - first) * kc * nr;
    if out.len() < len {
        out.resize(len, 0.0);
    }
    let (bp, full_k) = (b.as_ptr(), kc / 8 * 8);
    for p in first..panels {
        let panel = &mut out[(p - first) * kc * nr..(p - first + 1) * kc * nr];
        let cols = nr.min(g.n - p * nr);
        // B's (k0 + kk, p·nr + jj) is at (p·nr + jj)·cs_b + k0 + kk.
        let at = |kk: usize, jj: usize| (p * nr + jj) * g.cs_b + k0 + kk;
        for jj in (0..cols / 8 * 8).step_by(8) {
            for kk in (0..full_k).step_by(8) {
                // SAFETY: rows jj..jj + 8 < cols of the panel are columns < n of B, and
                // k0 + kk + 8 ≤ k0 + kc ≤ k: inside B by `check`; AVX2 by the caller. The
                // stores write panel rows kk..kk + 8 at columns jj..jj + 8 < nr.
                unsafe {
                    let t = transpose8x8(bp.add(at(kk, jj)), g.cs_b);
                    for (q, v) in t.iter().enumerate() {
                        _mm256_storeu_ps(panel.as_mut_ptr().add((kk + q) * nr + jj), *v);
                    }
                }
            }
            for kk in full_k..kc {
                for x in jj..jj + 8 {
                    panel[kk * nr + x] = b[at(kk, x)];
                }
            }
        }
        for jj in cols / 8 * 8..nr {
            for kk in 0..kc {
                panel[kk * nr + jj] = if jj < cols { b[at(kk, jj)] } else { 0.0 };
            }
        }
    }
}

/// Eight runs of 8 floats at `p`, `stride` apart, transposed: vector t holds element t of
/// each run. Moves values only (unpack, shuffle, lane permute), so no bit changes.
///
/// # Safety
/// AVX2; `p + q·stride .. + 8` readable for q < 8.
#[inline(always)]
unsafe fn transpose8x8(p: *const f32, stride: usize) -> [__m256; 8] {
    // SAFETY: the caller vouches for the 64 elements and for AVX2.
    unsafe {
        let mut r = [_mm256_setzero_ps(); 8];
        for (q, row) in r.iter_mut().enumerate() {
            *row = _mm256_loadu_ps(p.add(q * stride));
        }
        let t0 = _mm256_unpacklo_ps(r[0], r[1]);
        let t1 = _mm256_unpackhi_ps(r[0], r[1]);
        let t2 = _mm256_unpacklo_ps(r[2], r[3]);
        let t3 = _mm256_unpackhi_ps(r[2], r[3]);
        let t4 = _mm256_unpacklo_ps(r[4], r[5]);
        let t5 = _mm256_unpackhi_ps(r[4], r[5]);
        let t6 = _mm256_unpacklo_ps(r[6], r[7]);
        let t7 = _mm256_unpackhi_ps(r[6], r[7]);
        // Lanes 0-3 of each half: rows 0-3 (s0..s3) or 4-7 (s4..s7) of columns 0-3 (low
        // half) and 4-7 (high half).
        let s0 = _mm256_shuffle_ps::<0x44>(t0, t2);
        let s1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
        let s2 = _mm256_shuffle_ps::<0x44>(t1, t3);
        let s3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
        let s4 = _mm256_shuffle_ps::<0x44>(t4, t6);
        let s5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
        let s6 = _mm256_shuffle_ps::<0x44>(t5, t7);
        let s7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
        [
            _mm256_permute2f128_ps::<0x20>(s0, s4),
            _mm256_permute2f128_ps::<0x20>(s1, s5),
            _mm256_permute2f128_ps::<0x20>(s2, s6),
            _mm256_permute2f128_ps::<0x20>(s3, s7),
            _mm256_permute2f128_ps::<0x31>(s0, s4),
            _mm256_permute2f128_ps::<0x31>(s1, s5),
            _mm256_permute2f128_ps::<0x31>(s2, s6),
            _mm256_permute2f128_ps::<0x31>(s3, s7),
        ]
    }
}

/// B's columns contiguous and its rows a multiple of 256 B apart: read in place, a panel's
/// rows fall into at most 16 of the 64 L1 sets (whether packing repays it depends on how many
/// row tiles reuse the panel: each kernel's caller decides).
fn b_rows_alias(g: &Gemm) -> bool {
    g.cs_b == 1 && g.rs_b.is_multiple_of(64)
}

/// The product with AVX2 vectors and FMA3: 6 × 16 tiles, B packed when its rows alias in L1;
/// products of 1 to 4 columns with the vectors down the rows ([`narrow_avx2`]).
///
/// # Safety
/// The CPU supports AVX2 and FMA, and (a, b, c) are as [`run`] requires.
#[target_feature(enable = "avx2,fma")]
pub unsafe fn avx2_fma(g: &Gemm, a: &[f32], b: &[f32], c: *mut f32, epi: Epilogue) {
    // Rows of B a multiple of 256 bytes apart fall into at most 16 of the 64 L1 sets, so
    // a panel read in place is evicted before the next row tile reuses it; packed, it stays
    // (`bench sac`: 1.08x the whole update at batch 256 and 4096 on one thread). Packing
    // copies values: the bits are the same.
    let aliases = b_rows_alias(g) && g.m >= 64;
    // SAFETY: forwarded from this function's contract (n is the const N in each arm).
    unsafe {
        if g.n <= NARROW_N && g.m >= NARROW_MIN_M {
            narrow_avx2(g, a, b, c, epi)
        } else {
            run::<V8, 6, 2, true>(g, a, b, c, epi, (KC, aliases, false))
        }
    }
}

/// The product with AVX-512F vectors; products of 1 to 4 columns go to [`narrow_rows_512`]
/// (A's rows contiguous in k), [`narrow_transposed_512`] (a transposed A) or else
/// [`narrow_avx2`]. The tile shape depends on
/// the product (measured with `cargo bench --bench nn` on the SAC shapes, Skylake-SP): a
/// transposed left operand (dW = xᵀ·dy, A's rows side by side) 6 × 64 in k blocks of 128,
/// panel by panel, B packed when its rows alias in L1 (12 × 32 for at most 32 columns); a
/// short sum (k < 32, the first layers) 8 × 32, whose accumulators are loaded and stored
/// less often per row; otherwise 12 × 32 (24 accumulators, 14 loads per 24 fused
/// multiply-adds), B packed when its rows alias in L1.
///
/// # Safety
/// The CPU supports AVX-512F, and (a, b, c) are as [`run`] requires.
#[target_feature(enable = "avx512f")]
pub unsafe fn avx512(g: &Gemm, a: &[f32], b: &[f32], c: *mut f32, epi: Epilogue) {
    // SAFETY: forwarded from this function's contract.
    unsafe {
        if g.n <= NARROW_N
            && g.m >= NARROW_MIN_M
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
        {
            // 1 to 4 columns across a 32-column tile leave 28 of its 32 lanes idle (3 % of
            // the peak, `bench sac --shapes`): the AVX2 kernel's vectors down the rows
            // instead (every AVX-512F CPU has AVX2 and FMA; checked, since a VM may hide
            // them). A transposed A is read in place with 16-lane vectors instead (`bench
            // sac --shapes`, Zen 4: 128×4096×4 from 24 to 105 GFLOP/s, alone and warm).
            if g.rs_a == 1 && g.m >= 16 * NARROW_T_RV {
                return narrow_transposed_512(g, a, b, c, epi);
            }
            // A's rows contiguous in k: 16-row vectors from in-register transposes, 8
            // chains a tile where AVX2's 4 columns had 4 (Zen 5, alone and warm, best of
            // 200: 256×128×4 from 47 to 62 GFLOP/s, 4096×128×4 45 to 50, 256×32×1 14 to 16;
            // the transposes' shuffles bound it now).
            if g.cs_a == 1 {
                return narrow_rows_512(g, a, b, c, epi);
            }
            return narrow_avx2(g, a, b, c, epi);
        }
        // A transposed left operand (dW = xᵀ·dy) reads B (dy) in place unless its rows
        // are a multiple of 256 B apart and there are enough row tiles to use a packed
        // panel: such a panel maps onto a quarter of the L1 sets or fewer, so every tile
        // streamed it from L2 (Zen 5, `bench sac --shapes` alternated in one binary:
        // 256×4096×128 3.78 -> 3.43 ms, 256×4096×256 3.34 -> 3.25, median of 6).
        // (With at most 32 columns B's rows are at most 128 B apart: in place.)
        if g.rs_a == 1 && g.n <= 32 {
            // 32 columns or fewer fill no 64-column tile: every tile was a partial one, its
            // accumulators in memory (Zen 4, 256×4096×32: 53 GFLOP/s; 12 × 32: 109).
            run::<V16, 12, 2, true>(g, a, b, c, epi, (128, false, false))
        } else if g.rs_a == 1 {
            // Panels in the outer loop: each step of k brings one line of A from L2 where
            // the row-tile order brought four, a 64-column row of B (Zen 5: 256×4096×128
            // 3.52 -> 3.19 ms, 256×4096×256 3.34 -> 3.15, 128×4096×128 1.89 -> 1.71, one
            // binary alternated with the other order, median of 6).
            let aliases = b_rows_alias(g) && g.m >= 128;
            run::<V16, 6, 4, true>(g, a, b, c, epi, (128, aliases, true))
        } else if g.k < 32 {
            run::<V16, 8, 2, false>(g, a, b, c, epi, (KC, false, false))
        } else {
            // Rows of B 256 B apart (or a multiple) fall into at most 16 of the 64 L1 sets
            // (1 KB apart: 4), so a 32 KB panel read in place is streamed from L2 for every
            // row tile; with enough rows of A to use each packed panel, packing pays
            // (`bench sac --shapes`, Ice Lake-SP: 4096×256×128 8.9 -> 8.35 ms, B 512 B apart).
            let aliases = b_rows_alias(g) && g.m >= 512;
            run::<V16, 12, 2, true>(g, a, b, c, epi, (KC, aliases, false))
        }
    }
}

/// Twelve independent chains of `iters` fused multiply-adds on vector type `V`, registers
/// only (twelve named accumulators: an array of them spills to the stack). Twelve chains cover
/// the FMA latency on two ports, so the loop runs at the core's FMA throughput.
#[inline(always)]
unsafe fn fma_chains<V: Vector>(iters: usize) {
    use std::hint::black_box;
    // SAFETY (every call below): the caller's target feature is V's instruction set.
    let z = unsafe { V::splat(black_box(0.0)) };
    let (a, b) = unsafe { (V::splat(black_box(0.999_999)), V::splat(black_box(1e-6))) };
    let [mut c0, mut c1, mut c2, mut c3, mut c4, mut c5] = [z; 6];
    let [mut c6, mut c7, mut c8, mut c9, mut c10, mut c11] = [z; 6];
    for _ in 0..iters {
        unsafe {
            c0 = a.fma(c0, b);
            c1 = a.fma(c1, b);
            c2 = a.fma(c2, b);
            c3 = a.fma(c3, b);
            c4 = a.fma(c4, b);
            c5 = a.fma(c5, b);
            c6 = a.fma(c6, b);
            c7 = a.fma(c7, b);
            c8 = a.fma(c8, b);
            c9 = a.fma(c9, b);
            c10 = a.fma(c10, b);
            c11 = a.fma(c11, b);
        }
    }
    black_box([c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11]);
}

/// The register loop with AVX2 + FMA; returns the FLOPs it did.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn fma_loop_avx2(iters: usize) -> f64 {
    // SAFETY: this function's target features are V8's.
    unsafe { fma_chains::<V8>(iters) };
    (iters * 12 * V8::LANES * 2) as f64
}

/// The register loop with AVX-512F; returns the FLOPs it did.
///
/// # Safety
/// The CPU must support AVX-512F.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn fma_loop_avx512(iters: usize) -> f64 {
    // SAFETY: this function's target features are V16's.
    unsafe { fma_chains::<V16>(iters) };
    (iters * 12 * V16::LANES * 2) as f64
}
