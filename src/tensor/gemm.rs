//! Matrix products with a fixed summation order, so every kernel and every thread count gives
//! the same bits.
//!
//! The contract: every output element is `c = 0; for k in 0..K { c = fma(a_ik, b_kj, c) }` in
//! f32 — each step one fused multiply-add, rounded once, k ascending; no reordering of the sum.
//! IEEE 754 defines fma exactly, so the hardware instruction (AVX2+FMA, AVX-512) and
//! `libm::fmaf` in software give identical bits. The SIMD kernels vectorise across output
//! columns j (each lane runs its own element's sum in that order) and tile rows and columns in
//! registers; tiling changes speed, not bits. So the software reference and every hardware
//! kernel agree bit for bit (tested), and run-time dispatch among them is safe. A CPU without
//! FMA runs the software kernel: slow, identical.
//!
//! **Threads** split a product's output rows: each element is still summed by one thread in k
//! order, so any thread count gives the same bits (tested with 1, 2 and 3). Products below
//! [`PARALLEL_MIN_FLOPS`] run on the calling thread. The thread count is process-wide
//! ([`set_threads`], the CLI's `--threads`); the workers are one shared pool, so stages that
//! run at once (`--jobs`) share them instead of multiplying them.
//!
//! One routine serves the three products a backward pass needs through strides: element (i, k)
//! of the left operand sits at `a[i·rs_a + k·cs_a]`, element (k, j) of the right operand at
//! `b[k·rs_b + j·cs_b]`. The right operand is packed into column panels where it is not read in
//! place. The tile shape is chosen per product ([`x86::avx512`]'s doc has the measurements);
//! it changes the speed, never an element's order of operations.
//!
//! The output need not be initialised ([`Gemm::run_into`]): the first k block writes every
//! element, so new matrices are not zeroed first. An [`Epilogue`] applied as each element is
//! stored folds a layer's bias and ReLU (forward) or a ReLU's backward (the gate) into the
//! product, with the bits of the separate passes.

use std::cell::RefCell;
use std::mem::MaybeUninit;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;

use rayon::prelude::*;

/// An instruction-set variant of the product kernel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// Plain loops with `libm::fmaf`, one element at a time (the reference, and the fallback
    /// on a CPU without FMA).
    SoftFma,
    /// 8-lane AVX2 vectors with FMA3.
    Avx2Fma,
    /// 16-lane AVX-512F vectors (fused multiply-add is part of AVX-512F).
    Avx512,
}

impl Kernel {
    /// Every kernel this machine can run, the reference first.
    pub fn available() -> Vec<Kernel> {
        let mut out = vec![Kernel::SoftFma];
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                out.push(Kernel::Avx2Fma);
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                out.push(Kernel::Avx512);
            }
        }
        out
    }

    /// The widest kernel available (chosen once per process).
    pub fn best() -> Kernel {
        static BEST: OnceLock<Kernel> = OnceLock::new();
        *BEST.get_or_init(|| {
            *Kernel::available()
                .last()
                .expect("the reference is always there")
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            Kernel::SoftFma => "soft-fma",
            Kernel::Avx2Fma => "avx2-fma",
            Kernel::Avx512 => "avx512",
        }
    }
}

// ---- threads --------------------------------------------------------------------------------

/// Products with fewer floating-point operations (2·m·k·n) than this run on one thread: below
/// it, handing work to the pool costs more than it saves (measured on the SAC shapes).
pub const PARALLEL_MIN_FLOPS: usize = 1 << 21;

/// Rows of output a thread takes at least.
const MIN_ROWS_PER_THREAD: usize = 16;

static THREADS: AtomicUsize = AtomicUsize::new(0);

/// Sets the number of threads products (and large element-wise maps) use, for the whole
/// process. 0 (the default) means the cores shared among the stages running (see
/// [`threads`]). Results do not depend on it.
pub fn set_threads(n: usize) {
    THREADS.store(n, Ordering::Relaxed);
}

/// Stages running now (kept by the runner); without an explicit thread count each gets its
/// share of the cores.
static RUNNING: AtomicUsize = AtomicUsize::new(0);

/// Marks a stage as running until the guard drops.
pub struct Running(());

impl Running {
    pub fn start() -> Running {
        RUNNING.fetch_add(1, Ordering::Relaxed);
        Running(())
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        RUNNING.fetch_sub(1, Ordering::Relaxed);
    }
}

/// The thread count in effect: the one set, or else the cores divided among the stages
/// running now (at least 1). Two stages feeding one 2-thread pool with SAC-sized products
/// spent a quarter of their time in the kernel waking workers (6–15 updates/s each); with a
/// thread each, 60–90. Results do not depend on it.
pub fn threads() -> usize {
    match THREADS.load(Ordering::Relaxed) {
        0 => (cores() / RUNNING.load(Ordering::Relaxed).max(1)).max(1),
        n => n,
    }
}

/// The machine's cores, read once (`available_parallelism` reads cgroup files each call).
fn cores() -> usize {
    static CORES: OnceLock<usize> = OnceLock::new();
    *CORES.get_or_init(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// The shared worker pool (as many workers as cores, or more if more threads were asked for).
fn pool() -> &'static rayon::ThreadPool {
    static POOL: OnceLock<rayon::ThreadPool> = OnceLock::new();
    POOL.get_or_init(|| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads().max(cores()))
            .thread_name(|i| format!("softq-gemm-{i}"))
            .build()
            .expect("a thread pool")
    })
}

/// Runs `f` on `parts` disjoint chunks of `out` (each `chunk` elements long, the last
/// shorter), in the pool when `parts > 1`. Which thread runs a chunk never changes its bits:
/// the chunks do not share any output element.
pub fn for_chunks<T: Send, F>(out: &mut [T], chunk: usize, parts: usize, f: F)
where
    F: Fn(usize, &mut [T]) + Sync,
{
    if parts <= 1 || out.len() <= chunk {
        f(0, out);
        return;
    }
    pool().install(|| {
        out.par_chunks_mut(chunk)
            .enumerate()
            .for_each(|(i, c)| f(i, c));
    });
}

// ---- the product ----------------------------------------------------------------------------

/// What is applied to each output element after its k-ordered sum, as it is stored: `+ bias[j]`
/// then, with `relu`, `max(·, 0)` (NaN and −0 become +0, as `if v > 0 { v } else { 0 }`). The
/// same two IEEE operations as adding the bias and applying the ReLU in separate passes, so
/// the bits are those of the unfused layer; one pass over C instead of three.
///
/// `gate` is a ReLU's backward folded into the product that computes its incoming gradient:
/// element (i, j) is kept where `gate[i·n + j] > 0` (the ReLU's input) and is +0 elsewhere,
/// NaN gates included — the `if v > 0 { d } else { 0 }` of the unfused backward.
#[derive(Debug, Clone, Copy, Default)]
pub struct Epilogue<'a> {
    pub bias: Option<&'a [f32]>,
    pub relu: bool,
    /// m·n values, row-major like C.
    pub gate: Option<&'a [f32]>,
}

impl Epilogue<'_> {
    /// Nothing after the sum.
    pub const NONE: Epilogue<'static> = Epilogue {
        bias: None,
        relu: false,
        gate: None,
    };

    fn is_none(&self) -> bool {
        self.bias.is_none() && !self.relu && self.gate.is_none()
    }

    /// The scalar epilogue over a whole row-major C with n columns.
    fn apply(&self, c: &mut [f32], n: usize) {
        if self.is_none() {
            return;
        }
        for (i, row) in c.chunks_exact_mut(n).enumerate() {
            if let Some(bias) = self.bias {
                for (x, b) in row.iter_mut().zip(bias) {
                    *x += b;
                }
            }
            if self.relu {
                for x in row.iter_mut() {
                    *x = if *x > 0.0 { *x } else { 0.0 };
                }
            }
            if let Some(gate) = self.gate {
                for (x, &g) in row.iter_mut().zip(&gate[i * n..(i + 1) * n]) {
                    *x = if g > 0.0 { *x } else { 0.0 };
                }
            }
        }
    }
}

/// Shape and strides of one product C (m×n, row-major, overwritten) = A (m×k) · B (k×n).
/// The fields are private: the kernels read memory through raw pointers at offsets computed
/// from them, and [`Gemm::run_with`] checks once, before any kernel runs, that every such
/// offset is inside the slices it was given.
#[derive(Debug, Clone, Copy)]
pub struct Gemm {
    m: usize,
    k: usize,
    n: usize,
    rs_a: usize,
    cs_a: usize,
    rs_b: usize,
    cs_b: usize,
}

impl Gemm {
    pub fn m(&self) -> usize {
        self.m
    }
    pub fn k(&self) -> usize {
        self.k
    }
    pub fn n(&self) -> usize {
        self.n
    }

    /// C = A·B with A (m×k) and B (k×n) row-major.
    pub fn nn(m: usize, k: usize, n: usize) -> Gemm {
        Gemm {
            m,
            k,
            n,
            rs_a: k,
            cs_a: 1,
            rs_b: n,
            cs_b: 1,
        }
    }

    /// C = Aᵀ·B with A stored (k×m) and B (k×n) row-major.
    pub fn tn(m: usize, k: usize, n: usize) -> Gemm {
        Gemm {
            m,
            k,
            n,
            rs_a: 1,
            cs_a: m,
            rs_b: n,
            cs_b: 1,
        }
    }

    /// C = A·Bᵀ with A (m×k) and B stored (n×k) row-major.
    pub fn nt(m: usize, k: usize, n: usize) -> Gemm {
        Gemm {
            m,
            k,
            n,
            rs_a: k,
            cs_a: 1,
            rs_b: 1,
            cs_b: k,
        }
    }

    /// The bounds the kernels rely on: C holds exactly m·n elements, and the largest offset
    /// of A, (m−1)·rs_a + (k−1)·cs_a, and of B, (k−1)·rs_b + (n−1)·cs_b, is inside its slice.
    /// Checked arithmetic: a shape whose offsets overflow `usize` is refused, not wrapped.
    fn check(&self, a: &[f32], b: &[f32], c_len: usize) {
        let last = |rows: usize, rs: usize, cols: usize, cs: usize| -> Option<usize> {
            (rows - 1)
                .checked_mul(rs)?
                .checked_add((cols - 1).checked_mul(cs)?)
        };
        assert_eq!(Some(c_len), self.m.checked_mul(self.n), "output size");
        if self.m > 0 && self.k > 0 {
            let end = last(self.m, self.rs_a, self.k, self.cs_a);
            assert!(end.is_some_and(|e| e < a.len()), "left operand too small");
        }
        if self.k > 0 && self.n > 0 {
            let end = last(self.k, self.rs_b, self.n, self.cs_b);
            assert!(end.is_some_and(|e| e < b.len()), "right operand too small");
        }
    }

    /// How many row blocks to split the product into with `threads` threads.
    fn parts(&self, threads: usize) -> usize {
        let flops = self
            .m
            .saturating_mul(self.k)
            .saturating_mul(self.n)
            .saturating_mul(2);
        if threads <= 1 || flops < PARALLEL_MIN_FLOPS {
            return 1;
        }
        threads.min(self.m / MIN_ROWS_PER_THREAD).max(1)
    }

    /// Runs the product with `kernel` on the process's thread count. Panics if the slices do
    /// not fit the shape or if the machine lacks the kernel's instructions.
    pub fn run_with(&self, kernel: Kernel, a: &[f32], b: &[f32], c: &mut [f32]) {
        self.run_threads(kernel, threads(), a, b, c);
    }

    /// Runs the product with `kernel` split over `threads` threads (the same bits for any).
    pub fn run_threads(&self, kernel: Kernel, threads: usize, a: &[f32], b: &[f32], c: &mut [f32]) {
        self.run_threads_with(kernel, threads, a, b, c, Epilogue::NONE);
    }

    /// The product followed by `epi` on every element (the same bits for any thread count).
    pub fn run_threads_with(
        &self,
        kernel: Kernel,
        threads: usize,
        a: &[f32],
        b: &[f32],
        c: &mut [f32],
        epi: Epilogue,
    ) {
        // SAFETY: MaybeUninit<f32> has f32's layout, and the product writes only
        // initialised values through this view, so `c` stays initialised.
        let c = unsafe { &mut *(c as *mut [f32] as *mut [MaybeUninit<f32>]) };
        self.run_into(kernel, threads, a, b, c, epi);
    }

    /// The product and `epi` into an output that need not be initialised: on return every
    /// one of its m·n elements is written (the same bits as [`Gemm::run_threads_with`]). A
    /// new matrix is filled this way without first being zeroed.
    pub fn run_into(
        &self,
        kernel: Kernel,
        threads: usize,
        a: &[f32],
        b: &[f32],
        c: &mut [MaybeUninit<f32>],
        epi: Epilogue,
    ) {
        self.check(a, b, c.len());
        if let Some(bias) = epi.bias {
            assert_eq!(bias.len(), self.n, "bias length");
        }
        if let Some(gate) = epi.gate {
            assert_eq!(gate.len(), c.len(), "gate size");
        }
        if c.is_empty() {
            return;
        }
        let parts = self.parts(threads);
        if parts == 1 {
            self.run_single(kernel, a, b, c, epi);
            return;
        }
        let rows = self.m.div_ceil(parts);
        for_chunks(c, rows * self.n, parts, |i, c_part| {
            // Rows i·rows.. of C are rows i·rows.. of A: the same sums, started at a later
            // row of A. Checked again for the sub-product.
            let sub = Gemm {
                m: c_part.len() / self.n,
                ..*self
            };
            // The gate's rows follow C's.
            let epi = Epilogue {
                gate: epi.gate.map(|g| &g[i * rows * self.n..][..c_part.len()]),
                ..epi
            };
            sub.run_single(kernel, &a[i * rows * self.rs_a..], b, c_part, epi);
        });
    }

    /// One thread, after `check`; writes every element of `c`.
    fn run_single(
        &self,
        kernel: Kernel,
        a: &[f32],
        b: &[f32],
        c: &mut [MaybeUninit<f32>],
        epi: Epilogue,
    ) {
        self.check(a, b, c.len());
        let cp = c.as_mut_ptr().cast::<f32>();
        #[cfg(not(target_arch = "x86_64"))]
        let _ = cp;
        match (kernel, self.k) {
            // The reference; also every product with k = 0, whose sums are all +0.
            (Kernel::SoftFma, _) | (_, 0) => {
                soft_fma(self, a, b, c);
                // SAFETY: `soft_fma` wrote every element.
                let c = unsafe { &mut *(c as *mut [MaybeUninit<f32>] as *mut [f32]) };
                epi.apply(c, self.n);
            }
            #[cfg(target_arch = "x86_64")]
            (Kernel::Avx2Fma, _) => {
                assert!(
                    std::arch::is_x86_feature_detected!("avx2")
                        && std::arch::is_x86_feature_detected!("fma")
                );
                // SAFETY: the CPU supports AVX2 and FMA (asserted above) and `check` proved
                // every offset the kernel computes from the shape inside `a`, `b` and `c`
                // (m·n elements at `cp`, which the kernel writes before it reads any).
                unsafe { x86::avx2_fma(self, a, b, cp, epi) }
            }
            #[cfg(target_arch = "x86_64")]
            (Kernel::Avx512, _) => {
                assert!(std::arch::is_x86_feature_detected!("avx512f"));
                // SAFETY: the CPU supports AVX-512F (asserted above); offsets as for AVX2.
                unsafe { x86::avx512(self, a, b, cp, epi) }
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => panic!("kernel {} is not available here", kernel.name()),
        }
    }

    /// Runs the product with the best kernel of this machine.
    pub fn run(&self, a: &[f32], b: &[f32], c: &mut [f32]) {
        self.run_with(Kernel::best(), a, b, c);
    }

    /// The product and `epi` with the best kernel on the process's thread count.
    pub fn run_fused(&self, a: &[f32], b: &[f32], c: &mut [f32], epi: Epilogue) {
        self.run_threads_with(Kernel::best(), threads(), a, b, c, epi);
    }
}

/// The reference: one element at a time, k ascending, each step `libm::fmaf`.
fn soft_fma(g: &Gemm, a: &[f32], b: &[f32], c: &mut [MaybeUninit<f32>]) {
    for i in 0..g.m {
        for j in 0..g.n {
            let mut acc = 0.0f32;
            for kk in 0..g.k {
                acc = libm::fmaf(
                    a[i * g.rs_a + kk * g.cs_a],
                    b[kk * g.rs_b + j * g.cs_b],
                    acc,
                );
            }
            c[i * g.n + j].write(acc);
        }
    }
}

/// Packs rows k0..k0 + kc of B, from panel `first` on, into panels of `nr` columns: packed
/// panel q (B's panel first + q) holds, for each k, its nr columns contiguously (zero beyond n).
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
fn pack_b(g: &Gemm, b: &[f32], nr: usize, k0: usize, kc: usize, first: usize, out: &mut Vec<f32>) {
    let panels = g.n.div_ceil(nr);
    out.clear();
    out.resize((panels - first) * kc * nr, 0.0);
    for p in first..panels {
        let base = (p - first) * kc * nr;
        let cols = nr.min(g.n - p * nr);
        for kk in 0..kc {
            let row = &mut out[base + kk * nr..base + kk * nr + cols];
            let at = (k0 + kk) * g.rs_b + p * nr * g.cs_b;
            if g.cs_b == 1 {
                row.copy_from_slice(&b[at..at + cols]);
            } else {
                for (jj, v) in row.iter_mut().enumerate() {
                    *v = b[at + jj * g.cs_b];
                }
            }
        }
    }
}

/// Rows of k per packed block: a block of B (256 × n) stays in L2 while every row tile uses
/// it. Between blocks the partial sums wait in C as f32, which is exactly the value a
/// register would hold, so blocking does not change the order or the bits.
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
const KC: usize = 256;

thread_local! {
    /// Each thread's buffer for packed panels of B, reused across products.
    static PACKED: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

#[cfg(target_arch = "x86_64")]
mod x86 {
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

    /// The operations a kernel needs.
    ///
    /// # Safety
    /// Every method requires the CPU to support the vector's instruction set. `load` reads and
    /// `store` writes `LANES` consecutive f32 at `p`, which must be valid for that (no
    /// alignment needed).
    trait Vector: Copy {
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
    struct V8(__m256);
    #[derive(Clone, Copy)]
    struct V16(__m512);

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
    /// a panel whose rows are a multiple of 1 KB apart from mapping onto a few L1 sets).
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
        (kc_max, pack_all): (usize, bool),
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
        let mut k0 = 0;
        while k0 < g.k {
            let kc = kc_max.min(g.k - k0);
            let last = (k0 + kc == g.k && !epi.is_none()).then_some(&epi);
            pack_b(g, b, nr, k0, kc, full, &mut packed);
            let mut i0 = 0;
            while i0 < g.m {
                let rows = MR.min(g.m - i0);
                // A's rows i0.. from column k0 on: element (r, kk) at r·rs_a + kk·cs_a.
                let apanel = (
                    a.as_ptr().wrapping_add(i0 * g.rs_a + k0 * g.cs_a),
                    g.cs_a,
                    g.rs_a,
                );
                for p in 0..panels {
                    let cols = nr.min(g.n - p * nr);
                    let src = if p < full {
                        (b.as_ptr().wrapping_add(k0 * g.rs_b + p * nr), g.rs_b)
                    } else {
                        (packed.as_ptr().wrapping_add((p - full) * kc * nr), nr)
                    };
                    let (ri, cj) = ((i0, rows), (p * nr, cols));
                    let f = k0 == 0;
                    // SAFETY: rows = min(MR, m − i0) and cols = min(nr, n − p·nr) keep the
                    // tile inside C; A's elements (i0 + r, k0 + kk), r < rows, kk < kc, are
                    // inside A by `check` (k0 + kc ≤ k); `src` is a panel as described above;
                    // the caller's instruction-set guarantee carries over.
                    unsafe {
                        match (rows == MR && cols == nr, apanel.2 == 1) {
                            (true, true) => tile::<V, MR, NV, true, true, UNROLL>(
                                g.n, apanel, src, ri, cj, kc, f, last, c,
                            ),
                            (false, true) => tile::<V, MR, NV, false, true, UNROLL>(
                                g.n, apanel, src, ri, cj, kc, f, last, c,
                            ),
                            (true, false) => tile::<V, MR, NV, true, false, UNROLL>(
                                g.n, apanel, src, ri, cj, kc, f, last, c,
                            ),
                            (false, false) => tile::<V, MR, NV, false, false, UNROLL>(
                                g.n, apanel, src, ri, cj, kc, f, last, c,
                            ),
                        }
                    }
                }
                i0 += MR;
            }
            k0 += kc;
        }
        PACKED.set(packed);
    }

    /// The product with AVX2 vectors and FMA3: 6 × 16 tiles.
    ///
    /// # Safety
    /// The CPU supports AVX2 and FMA, and (a, b, c) are as [`run`] requires.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn avx2_fma(g: &Gemm, a: &[f32], b: &[f32], c: *mut f32, epi: Epilogue) {
        // SAFETY: forwarded from this function's contract.
        unsafe { run::<V8, 6, 2, true>(g, a, b, c, epi, (KC, false)) }
    }

    /// The product with AVX-512F vectors. The tile shape depends on the product (measured
    /// with `cargo bench --bench nn` on the SAC shapes, Skylake-SP): a transposed left
    /// operand (dW = xᵀ·dy, A's rows side by side) 6 × 64 in k blocks of 128; a short sum
    /// (k < 32, the first layers) 8 × 32, whose accumulators are loaded and stored less
    /// often per row; otherwise 12 × 32 (24 accumulators, 14 loads per 24 fused
    /// multiply-adds), B packed when its rows alias in L1.
    ///
    /// # Safety
    /// The CPU supports AVX-512F, and (a, b, c) are as [`run`] requires.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn avx512(g: &Gemm, a: &[f32], b: &[f32], c: *mut f32, epi: Epilogue) {
        // SAFETY: forwarded from this function's contract.
        unsafe {
            if g.rs_a == 1 {
                run::<V16, 6, 4, true>(g, a, b, c, epi, (128, false))
            } else if g.k < 32 {
                run::<V16, 8, 2, false>(g, a, b, c, epi, (KC, false))
            } else {
                // Rows of B 1 KB apart (or a multiple) fall into 4 of the 64 L1 sets; with
                // enough rows of A to use each packed panel, packing pays.
                let aliases = g.cs_b == 1 && g.rs_b.is_multiple_of(256) && g.m >= 512;
                run::<V16, 12, 2, true>(g, a, b, c, epi, (KC, aliases))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;

    fn random(n: usize, rng: &mut Stream) -> Vec<f32> {
        (0..n).map(|_| rng.uniform_in(-2.0, 2.0) as f32).collect()
    }

    fn same_bits(x: &[f32], y: &[f32]) -> bool {
        x.len() == y.len() && x.iter().zip(y).all(|(a, b)| a.to_bits() == b.to_bits())
    }

    /// Runs `g` with `epi` on every kernel of this machine with 1, 2 and 3 threads, each into
    /// a NaN-filled output, and asserts the bits of `want`.
    fn every_kernel_gives(
        g: Gemm,
        (a, b): (&[f32], &[f32]),
        epi: Epilogue,
        want: &[f32],
        what: &str,
    ) {
        for kernel in Kernel::available() {
            for threads in [1, 2, 3] {
                let mut c = vec![f32::NAN; g.m * g.n];
                g.run_threads_with(kernel, threads, a, b, &mut c, epi);
                assert!(
                    same_bits(&c, want),
                    "{} {what} with {threads} thread(s) differs on {g:?}",
                    kernel.name()
                );
            }
        }
    }

    #[test]
    fn every_kernel_and_thread_count_gives_the_soft_fma_bits_for_all_three_products() {
        let mut rng = Stream::new(11, "test-gemm");
        let kernels = Kernel::available();
        eprintln!("kernels here: {:?}", kernels);
        // Shapes with every kind of remainder (rows vs MR, columns vs vector width and panel),
        // and some large enough to be split over threads.
        for (m, k, n) in [
            (1, 1, 1),
            (3, 5, 7),
            (9, 14, 33),
            (17, 128, 65),
            (64, 256, 128),
            (13, 3, 100),
            (2, 300, 31),
            (19, 600, 40),
            (100, 300, 70),
            (257, 64, 129),
            // Rows of B 1 KB apart with enough rows to pack every panel, a k block and a
            // remainder of the four-step loop.
            (520, 262, 256),
        ] {
            let a = random(m * k, &mut rng);
            let b = random(k * n, &mut rng);
            for g in [Gemm::nn(m, k, n), Gemm::tn(m, k, n), Gemm::nt(m, k, n)] {
                let mut reference = vec![0.0f32; m * n];
                g.run_threads(Kernel::SoftFma, 1, &a, &b, &mut reference);
                every_kernel_gives(g, (&a, &b), Epilogue::NONE, &reference, "");
            }
        }
    }

    #[test]
    fn the_fused_bias_and_relu_give_the_bits_of_separate_passes() {
        let mut rng = Stream::new(12, "test-gemm-epilogue");
        for (m, k, n) in [
            (1, 1, 1),
            (9, 14, 33),
            (17, 300, 65),
            (100, 300, 70),
            (257, 64, 129),
            // Rows of B 1 KB apart with enough rows to pack every panel, a k block and a
            // remainder of the four-step loop.
            (520, 262, 256),
        ] {
            let a = random(m * k, &mut rng);
            let b = random(k * n, &mut rng);
            let mut bias = random(n, &mut rng);
            // A −0 bias (x + −0 keeps x's sign); −0 and NaN inputs to the ReLU are checked below.
            bias[0] = -0.0;
            for relu in [false, true] {
                let g = Gemm::nn(m, k, n);
                // The unfused layer: product, then x += b, then if x > 0 { x } else { 0 }.
                let mut want = vec![0.0f32; m * n];
                g.run_threads(Kernel::SoftFma, 1, &a, &b, &mut want);
                for row in want.chunks_exact_mut(n) {
                    for (x, b) in row.iter_mut().zip(&bias) {
                        *x += b;
                    }
                    if relu {
                        row.iter_mut()
                            .for_each(|x| *x = if *x > 0.0 { *x } else { 0.0 });
                    }
                }
                let epi = Epilogue {
                    bias: Some(&bias),
                    relu,
                    gate: None,
                };
                every_kernel_gives(g, (&a, &b), epi, &want, &format!("relu={relu}"));
            }
        }
        // The ReLU of NaN and of −0 is +0, as the scalar rule gives.
        for &kernel in &Kernel::available() {
            let a = [f32::NAN, -0.0, 1.0];
            let b = [1.0f32];
            let mut c = [9.0f32; 3];
            let epi = Epilogue {
                relu: true,
                ..Epilogue::NONE
            };
            Gemm::nn(3, 1, 1).run_threads_with(kernel, 1, &a, &b, &mut c, epi);
            assert!(same_bits(&c, &[0.0, 0.0, 1.0]), "{} {c:?}", kernel.name());
        }
    }

    #[test]
    fn the_gated_product_gives_the_bits_of_a_relu_backward_after_it() {
        let mut rng = Stream::new(13, "test-gemm-gate");
        for (m, k, n) in [
            (1, 1, 1),
            (9, 14, 33),
            (100, 300, 70),
            (257, 64, 129),
            (520, 262, 256),
        ] {
            let a = random(m * k, &mut rng);
            let b = random(k * n, &mut rng);
            // The ReLU's inputs: positive, negative, ±0 and NaN.
            let mut gate = random(m * n, &mut rng);
            for (i, g) in gate.iter_mut().enumerate() {
                match i % 7 {
                    1 => *g = 0.0,
                    2 => *g = -0.0,
                    3 => *g = f32::NAN,
                    _ => {}
                }
            }
            for g in [Gemm::nn(m, k, n), Gemm::nt(m, k, n)] {
                // The unfused backward: the product, then if v > 0 { d } else { 0 }.
                let mut want = vec![0.0f32; m * n];
                g.run_threads(Kernel::SoftFma, 1, &a, &b, &mut want);
                for (d, &v) in want.iter_mut().zip(&gate) {
                    *d = if v > 0.0 { *d } else { 0.0 };
                }
                let epi = Epilogue {
                    gate: Some(&gate),
                    ..Epilogue::NONE
                };
                every_kernel_gives(g, (&a, &b), epi, &want, "gated");
            }
        }
    }

    #[test]
    fn large_products_are_split_and_small_ones_are_not() {
        assert_eq!(Gemm::nn(4096, 128, 128).parts(2), 2);
        assert_eq!(Gemm::nn(4096, 128, 128).parts(3), 3);
        assert_eq!(Gemm::nn(4096, 128, 128).parts(1), 1);
        assert_eq!(Gemm::nn(1, 128, 128).parts(2), 1);
        assert_eq!(Gemm::nn(256, 14, 4).parts(2), 1);
    }

    #[test]
    fn products_match_a_hand_computation() {
        // A = [[1, 2], [3, 4]], B = [[5, 6], [7, 8]]:
        // AB = [[19, 22], [43, 50]], AᵀB = [[26, 30], [38, 44]], ABᵀ = [[17, 23], [39, 53]].
        let a = [1.0, 2.0, 3.0, 4.0];
        let b = [5.0, 6.0, 7.0, 8.0];
        for (g, want) in [
            (Gemm::nn(2, 2, 2), [19.0, 22.0, 43.0, 50.0]),
            (Gemm::tn(2, 2, 2), [26.0, 30.0, 38.0, 44.0]),
            (Gemm::nt(2, 2, 2), [17.0, 23.0, 39.0, 53.0]),
        ] {
            for kernel in Kernel::available() {
                let mut c = [0.0f32; 4];
                g.run_with(kernel, &a, &b, &mut c);
                assert_eq!(c, want, "{}", kernel.name());
            }
        }
    }

    #[test]
    fn every_step_is_one_fused_multiply_add_in_k_order() {
        // 1e8 + 1 − 1e8 in k order gives 0 (1e8 + 1 rounds to 1e8); a reordered sum gives 1.
        let a = [1.0e8f32, 1.0, -1.0e8];
        let b = [1.0f32, 1.0, 1.0];
        for kernel in Kernel::available() {
            let mut c = [9.0f32];
            Gemm::nn(1, 3, 1).run_with(kernel, &a, &b, &mut c);
            assert_eq!(c[0], 0.0, "{}", kernel.name());
        }
        // A product only a fused step keeps exact: x = 1 + 2⁻¹², x² = 1 + 2⁻¹¹ + 2⁻²⁴, which
        // rounds to 1 + 2⁻¹¹ in f32. The first step rounds x·x; the second,
        // fma(−(1 + 2⁻¹¹), 1, x·x rounded), is exact: 0. The other order (the unrounded x²
        // inside an fma) shows that the step is fused: fma(x, x, −(1 + 2⁻¹¹)) = 2⁻²⁴.
        let x = 1.0f32 + 2f32.powi(-12);
        let a = [-(1.0 + 2f32.powi(-11)), x];
        let b = [1.0, x];
        for kernel in Kernel::available() {
            let mut c = [9.0f32];
            Gemm::nn(1, 2, 1).run_with(kernel, &a, &b, &mut c);
            assert_eq!(c[0], 2f32.powi(-24), "{}", kernel.name());
        }
    }
}
