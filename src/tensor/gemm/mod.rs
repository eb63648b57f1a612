//! Matrix products with a fixed summation order, so every kernel and every thread count gives
//! the same bits.
//!
//! The contract: every output element is `c = 0; for k in 0..K { c = fma(a_ik, b_kj, c) }` in
//! f32 — each step one fused multiply-add, rounded once, k ascending; no reordering of the sum.
//! IEEE 754 defines fma exactly, so the hardware instruction (AVX2+FMA, AVX-512) and
//! `libm::fmaf` in software give identical bits. The SIMD kernels vectorise across output
//! columns j (each lane runs its own element's sum in that order) and tile rows and columns in
//! registers; a product of at most 4 columns (with AVX2 or AVX-512) vectorises down the rows instead, each
//! lane again one element's sum; tiling changes speed, not bits. So the software reference and every hardware
//! kernel agree bit for bit (tested), and run-time dispatch among them is safe. A CPU without
//! FMA runs the software kernel: slow, identical.
//!
//! **Threads** split a product's output rows: each element is still summed by one thread in k
//! order, so any thread count gives the same bits (tested with 1, 2 and 3). Products below
//! [`PARALLEL_MIN_FLOPS`] run on the calling thread. The thread count is process-wide
//! ([`super::pool::set_threads`], the CLI's `--threads`); the workers are one shared pool
//! ([`super::pool`]), so stages that run at once (`--jobs`) share them instead of multiplying
//! them. The x86 kernels are in `gemm/x86.rs`, the tests in `gemm/tests.rs`.
//!
//! One routine serves the three products a backward pass needs through strides: element (i, k)
//! of the left operand sits at `a[i·rs_a + k·cs_a]`, element (k, j) of the right operand at
//! `b[k·rs_b + j·cs_b]`. The right operand is packed into column panels where it is not read in
//! place. The tile shape is chosen per product ([`x86::avx512`]'s doc has the measurements);
//! it changes the speed, never an element's order of operations.
//!
//! The output need not be initialised ([`Gemm::run_into`]): the first k block writes every
//! element, so new matrices are not zeroed first. A [`Gemm::continued`] product instead goes
//! on from the sums C holds, as a later k block does: A₁·B₁ then A₂·B₂ continued has the bits
//! of [A₁ A₂]·[B₁; B₂] (the critic's concatenation, without building it). An [`Epilogue`] applied as each element is
//! stored folds a layer's bias and ReLU (forward) or a ReLU's backward (the gate) into the
//! product, with the bits of the separate passes.

use std::cell::RefCell;
use std::mem::MaybeUninit;
use std::sync::OnceLock;
use std::time::Instant;

use super::pool::{for_chunks, threads};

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

/// Products with fewer floating-point operations (2·m·k·n) than this run on one thread: below
/// it, handing work to the pool costs more than it saves (measured on the SAC shapes).
pub const PARALLEL_MIN_FLOPS: usize = 1 << 21;

/// Rows of output a thread takes at least.
const MIN_ROWS_PER_THREAD: usize = 16;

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
    /// Each element's sum goes on from C's value instead of +0 ([`Gemm::continued`]).
    cont: bool,
}

impl Gemm {
    /// This product with each element's sum continued from the value C holds: the steps
    /// c = fma(a_ik, b_kj, c) for this product's k, after those that made C (say A = [A₁ A₂]
    /// and B = [B₁; B₂]: C = A₁·B₁, then A₂·B₂ continued, has the bits of A·B, as a k block
    /// does). Runs only through [`Gemm::run_threads_with`] (C must hold values).
    pub fn continued(self) -> Gemm {
        Gemm { cont: true, ..self }
    }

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
            cont: false,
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
            cont: false,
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
            cont: false,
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
        // initialised values through this view, so `c` stays initialised (and a continued
        // product reads the values it holds).
        let c = unsafe { &mut *(c as *mut [f32] as *mut [MaybeUninit<f32>]) };
        self.run_profiled(kernel, threads, a, b, c, epi);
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
        assert!(!self.cont, "a continued product reads C: run_threads_with");
        self.run_profiled(kernel, threads, a, b, c, epi);
    }

    /// [`Gemm::run_into`] without the check that C need not hold values.
    fn run_profiled(
        &self,
        kernel: Kernel,
        threads: usize,
        a: &[f32],
        b: &[f32],
        c: &mut [MaybeUninit<f32>],
        epi: Epilogue,
    ) {
        if !super::flops::profiling() {
            return self.run_split(kernel, threads, a, b, c, epi);
        }
        let start = Instant::now();
        self.run_split(kernel, threads, a, b, c, epi);
        super::flops::record(self.shape(), start.elapsed().as_secs_f64());
    }

    /// This product's shape for the profile: its layout named by its strides.
    fn shape(&self) -> super::flops::Shape {
        let layout = if self.rs_a == 1 && self.m > 1 {
            "tn"
        } else if self.cs_b != 1 && self.n > 1 {
            "nt"
        } else {
            "nn"
        };
        super::flops::Shape {
            layout,
            m: self.m,
            k: self.k,
            n: self.n,
        }
    }

    /// [`Gemm::run_into`] without the profile: split over threads by rows of C.
    fn run_split(
        &self,
        kernel: Kernel,
        threads: usize,
        a: &[f32],
        b: &[f32],
        c: &mut [MaybeUninit<f32>],
        epi: Epilogue,
    ) {
        self.check(a, b, c.len());
        super::flops::add(2 * (self.m * self.k * self.n) as u64);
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
            // The reference; also every product with k = 0, whose sums are all +0 (or C's
            // values, continued).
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

/// The reference: one element at a time, k ascending, each step `libm::fmaf` (from +0, or from
/// C's value when continued).
fn soft_fma(g: &Gemm, a: &[f32], b: &[f32], c: &mut [MaybeUninit<f32>]) {
    for i in 0..g.m {
        for j in 0..g.n {
            let mut acc = if g.cont {
                // SAFETY: a continued product's C holds values (`run_into` refuses it).
                unsafe { c[i * g.n + j].assume_init() }
            } else {
                0.0f32
            };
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
    // Every element of the first `len` is written below (the columns beyond n as zeros), so
    // the buffer is only grown, never cleared.
    let len = (panels - first) * kc * nr;
    if out.len() < len {
        out.resize(len, 0.0);
    }
    for p in first..panels {
        let panel = &mut out[(p - first) * kc * nr..(p - first + 1) * kc * nr];
        let cols = nr.min(g.n - p * nr);
        let at = |kk: usize, jj: usize| (k0 + kk) * g.rs_b + (p * nr + jj) * g.cs_b;
        if g.cs_b == 1 {
            for (kk, row) in panel.chunks_exact_mut(nr).enumerate() {
                row[..cols].copy_from_slice(&b[at(kk, 0)..at(kk, 0) + cols]);
                row[cols..].fill(0.0);
            }
        } else if g.rs_b == 1 {
            // Bᵀ of a row-major matrix: each of the panel's columns is a contiguous run of B,
            // read in order and written down the panel (kc·nr floats, in L1).
            for jj in 0..cols {
                let column = &b[at(0, jj)..at(0, jj) + kc];
                for (kk, &v) in column.iter().enumerate() {
                    panel[kk * nr + jj] = v;
                }
            }
            for row in panel.chunks_exact_mut(nr) {
                row[cols..].fill(0.0);
            }
        } else {
            for (kk, row) in panel.chunks_exact_mut(nr).enumerate() {
                for (jj, v) in row.iter_mut().enumerate() {
                    *v = if jj < cols { b[at(kk, jj)] } else { 0.0 };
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

/// GFLOP/s of `kernel`'s fused multiply-adds on registers only (no memory traffic) on each
/// of `threads` threads at once, summed: the most a product can do here. The fastest of
/// seven samples of at least 20 ms (on a shared host the least disturbed one), each thread
/// on a CPU of its own. NaN for the software kernel, which has no vector loop to measure.
pub fn fma_peak_gflops(kernel: Kernel, threads: usize) -> f64 {
    assert!(
        Kernel::available().contains(&kernel),
        "kernel {} is not available here",
        kernel.name()
    );
    if kernel == Kernel::SoftFma {
        return f64::NAN;
    }
    #[cfg(target_arch = "x86_64")]
    let one = move || {
        let iters = std::hint::black_box(1usize << 14);
        let run = || match kernel {
            // SAFETY: the kernel is one of Kernel::available() (asserted above), so the CPU
            // has its instructions.
            Kernel::Avx2Fma => unsafe { x86::fma_loop_avx2(iters) },
            // SAFETY: as above.
            Kernel::Avx512 => unsafe { x86::fma_loop_avx512(iters) },
            Kernel::SoftFma => unreachable!("returned above"),
        };
        let mut best = 0.0f64;
        for _ in 0..7 {
            let start = Instant::now();
            let mut flops = 0.0;
            while start.elapsed().as_secs_f64() < 0.02 {
                flops += run();
            }
            best = best.max(flops / start.elapsed().as_secs_f64() / 1e9);
        }
        best
    };
    #[cfg(not(target_arch = "x86_64"))]
    let one = move || {
        let _ = (kernel, Instant::now());
        f64::NAN
    };
    // Each probe thread on a CPU of its own (of those this process may use, in turn): left to
    // the scheduler, both threads of a two-thread probe have shared one vCPU for the whole
    // measurement and read one core's peak as two's.
    let cpus = allowed_cpus();
    std::thread::scope(|s| {
        let probes: Vec<_> = (0..threads.max(1))
            .map(|i| {
                let cpu = (!cpus.is_empty()).then(|| cpus[i % cpus.len()]);
                s.spawn(move || {
                    if let Some(cpu) = cpu {
                        pin_to(cpu);
                    }
                    one()
                })
            })
            .collect();
        probes
            .into_iter()
            .map(|h| h.join().expect("peak thread"))
            .sum::<f64>()
    })
}

/// The CPUs this thread may run on (empty where that cannot be read).
#[cfg(target_os = "linux")]
fn allowed_cpus() -> Vec<usize> {
    // SAFETY: cpu_set_t is a plain bit set, valid zeroed; sched_getaffinity writes at most
    // the size it is given, and CPU_ISSET reads inside it for c < CPU_SETSIZE.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Vec::new();
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect()
    }
}

#[cfg(not(target_os = "linux"))]
fn allowed_cpus() -> Vec<usize> {
    Vec::new()
}

/// Keeps this thread on `cpu` (a probe thread, which ends after its measurement); where that
/// fails the scheduler places it.
#[cfg(target_os = "linux")]
fn pin_to(cpu: usize) {
    // SAFETY: as in `allowed_cpus`, with cpu < CPU_SETSIZE (it came from there).
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

#[cfg(not(target_os = "linux"))]
fn pin_to(_cpu: usize) {}

#[cfg(target_arch = "x86_64")]
mod x86;

#[cfg(test)]
mod tests;
