//! `cargo bench --bench nn [-- --json]`: throughput of softq's deterministic products on the
//! SAC shapes next to the `matrixmultiply` crate's sgemm (FMA kernels, chosen at run time)
//! measured in the same run, and the time of one forward + backward pass of the paper's
//! networks. One thread unless a column says otherwise (matrixmultiply runs single-threaded by
//! default); softq's products also on two threads. First the core's fused multiply-add peak,
//! measured with a register-only loop (its fastest sample), so every figure can be read as a
//! share of it. Figures are medians; for softq's one-thread products the fastest sample too,
//! the steadier figure on a shared host when comparing two builds.

use std::time::Instant;

use softq::nn::actor_critic::{Actor, Critic};
use softq::rng::Stream;
use softq::tensor::gemm::{Gemm, Kernel};
use softq::tensor::Matrix;

/// Seconds per call of `f` over 7 samples of at least 50 ms each: the median, and the fastest
/// sample (on a shared host the least disturbed one).
struct Timing {
    median: f64,
    best: f64,
}

fn time(mut f: impl FnMut()) -> Timing {
    f();
    let mut samples = Vec::new();
    for _ in 0..7 {
        let start = Instant::now();
        let mut calls = 0u32;
        while start.elapsed().as_secs_f64() < 0.05 {
            f();
            calls += 1;
        }
        samples.push(start.elapsed().as_secs_f64() / calls as f64);
    }
    samples.sort_by(f64::total_cmp);
    Timing {
        median: samples[samples.len() / 2],
        best: samples[0],
    }
}

/// GFLOP/s of independent fused multiply-adds on registers only (no memory traffic): the
/// best a product can do on one core with this kernel's vector width. Twelve named
/// accumulators (an array of them spills to the stack) cover the FMA latency on two ports.
#[cfg(target_arch = "x86_64")]
fn fma_peak(kernel: Kernel) -> f64 {
    use std::arch::x86_64::*;
    use std::hint::black_box;
    /// Twelve chains of `iters` fused multiply-adds with vector type `$v`.
    macro_rules! chains {
        ($iters:expr, $set1:ident, $fma:ident) => {{
            let z = $set1(black_box(0.0));
            let (a, b) = ($set1(black_box(0.999_999)), $set1(black_box(1e-6)));
            let [mut c0, mut c1, mut c2, mut c3, mut c4, mut c5] = [z; 6];
            let [mut c6, mut c7, mut c8, mut c9, mut c10, mut c11] = [z; 6];
            for _ in 0..$iters {
                c0 = $fma(a, c0, b);
                c1 = $fma(a, c1, b);
                c2 = $fma(a, c2, b);
                c3 = $fma(a, c3, b);
                c4 = $fma(a, c4, b);
                c5 = $fma(a, c5, b);
                c6 = $fma(a, c6, b);
                c7 = $fma(a, c7, b);
                c8 = $fma(a, c8, b);
                c9 = $fma(a, c9, b);
                c10 = $fma(a, c10, b);
                c11 = $fma(a, c11, b);
            }
            black_box([c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11]);
        }};
    }
    #[target_feature(enable = "avx512f")]
    unsafe fn run512(iters: usize) {
        chains!(iters, _mm512_set1_ps, _mm512_fmadd_ps)
    }
    #[target_feature(enable = "avx2,fma")]
    unsafe fn run256(iters: usize) {
        chains!(iters, _mm256_set1_ps, _mm256_fmadd_ps)
    }
    let iters = black_box(1usize << 16);
    let (lanes, s) = match kernel {
        // SAFETY: Kernel::best() returned a kernel whose instruction set this CPU has.
        Kernel::Avx512 => (16, time(|| unsafe { run512(iters) }).best),
        // SAFETY: as above.
        Kernel::Avx2Fma => (8, time(|| unsafe { run256(iters) }).best),
        _ => return f64::NAN,
    };
    (iters * 12 * lanes * 2) as f64 / s / 1e9
}

#[cfg(not(target_arch = "x86_64"))]
fn fma_peak(_: Kernel) -> f64 {
    f64::NAN
}

fn random(n: usize, rng: &mut Stream) -> Vec<f32> {
    (0..n).map(|_| rng.uniform_in(-1.0, 1.0) as f32).collect()
}

fn main() {
    softq::tensor::keep_freed_memory();
    let json = std::env::args().any(|a| a == "--json");
    softq::tensor::pool::set_threads(1);
    let mut rng = Stream::new(0, "bench-nn");
    let kernel = Kernel::best();
    let peak = fma_peak(kernel);
    // Two copies of the register loop at once: whether the second core adds FMA throughput.
    let peak_two = std::thread::scope(|s| {
        let other = s.spawn(|| fma_peak(kernel));
        fma_peak(kernel) + other.join().expect("peak thread")
    });
    let mut shapes = Vec::new();
    for batch in [4096usize, 256] {
        for (k, n) in [(14usize, 256usize), (256, 128), (128, 128)] {
            let m = batch;
            let a = random(m * k, &mut rng);
            let b = random(k * n, &mut rng);
            let mut c = vec![0.0f32; m * n];
            let flops = 2.0 * (m * k * n) as f64;
            let ours = time(|| Gemm::nn(m, k, n).run(&a, &b, &mut c));
            let two = time(|| Gemm::nn(m, k, n).run_threads(kernel, 2, &a, &b, &mut c)).median;
            let theirs = time(|| unsafe {
                matrixmultiply::sgemm(
                    m,
                    k,
                    n,
                    1.0,
                    a.as_ptr(),
                    k as isize,
                    1,
                    b.as_ptr(),
                    n as isize,
                    1,
                    0.0,
                    c.as_mut_ptr(),
                    n as isize,
                    1,
                )
            });
            shapes.push((
                m,
                k,
                n,
                flops / ours.median / 1e9,
                flops / theirs.median / 1e9,
                flops / two / 1e9,
                flops / ours.best / 1e9,
            ));
        }
    }

    // The backward pass's products on the actor's widest layer at batch 4096: dW = xᵀ·dy and
    // dx = dy·Wᵀ (both through packing; softq only, matrixmultiply has no such entry points
    // without copies).
    let mut backward = Vec::new();
    for (name, g, a_len, b_len) in [
        (
            "dW = xT dy",
            Gemm::tn(256, 4096, 256),
            4096 * 256,
            4096 * 256,
        ),
        (
            "dx = dy WT",
            Gemm::nt(4096, 256, 256),
            4096 * 256,
            256 * 256,
        ),
        (
            "dW = xT dy (k=14)",
            Gemm::tn(14, 4096, 256),
            4096 * 14,
            4096 * 256,
        ),
    ] {
        let a = random(a_len, &mut rng);
        let b = random(b_len, &mut rng);
        let mut c = vec![0.0f32; g.m() * g.n()];
        let flops = 2.0 * (g.m() * g.k() * g.n()) as f64;
        let s = time(|| g.run(&a, &b, &mut c)).median;
        let two = time(|| g.run_threads(kernel, 2, &a, &b, &mut c)).median;
        backward.push((
            name,
            g.m(),
            g.k(),
            g.n(),
            flops / s / 1e9,
            flops / two / 1e9,
        ));
    }

    let mut nets = Vec::new();
    for (threads, batch) in [(1, 256usize), (1, 4096), (2, 256), (2, 4096)] {
        softq::tensor::pool::set_threads(threads);
        let mut init = Stream::new(1, "bench-init");
        let mut critics = [
            Critic::paper(14, 4, &mut init),
            Critic::paper(14, 4, &mut init),
        ];
        let mut actor = Actor::paper(14, 4, &mut init);
        let obs = Matrix::from_vec(batch, 14, random(batch * 14, &mut rng));
        let act = Matrix::from_vec(batch, 4, random(batch * 4, &mut rng));
        let critic_s = time(|| {
            for critic in critics.iter_mut() {
                let (q, cache) = critic.forward(&obs, &act);
                let dq = q.map(|_| 1.0 / batch as f32);
                critic.backward(&dq, &cache);
            }
        });
        let mut noise = Stream::new(2, "bench-noise");
        let actor_s = time(|| {
            let (out, cache) = actor.forward(&obs, &mut noise);
            let da = out.action.map(|_| 1.0 / batch as f32);
            let dlogp = vec![0.1f32; batch];
            actor.backward(&da, &dlogp, &cache);
        });
        nets.push((threads, batch, critic_s.median, actor_s.median));
    }
    softq::tensor::pool::set_threads(1);

    if json {
        let shapes: Vec<String> = shapes
            .iter()
            .map(|(m, k, n, s, t, two, best)| {
                format!(
                    "{{\"m\":{m},\"k\":{k},\"n\":{n},\"softq_gflops\":{s:.3},\"softq_best_gflops\":{best:.3},\"matrixmultiply_gflops\":{t:.3},\"softq_2_threads_gflops\":{two:.3}}}"
                )
            })
            .collect();
        let backward: Vec<String> = backward
            .iter()
            .map(|(name, m, k, n, s, two)| {
                format!(
                    "{{\"product\":\"{name}\",\"m\":{m},\"k\":{k},\"n\":{n},\"softq_gflops\":{s:.3},\"softq_2_threads_gflops\":{two:.3}}}"
                )
            })
            .collect();
        let nets: Vec<String> = nets
            .iter()
            .map(|(t, b, c, a)| {
                format!(
                    "{{\"threads\":{t},\"batch\":{b},\"critic_pair_fwd_bwd_ms\":{:.4},\"actor_fwd_bwd_ms\":{:.4}}}",
                    c * 1e3,
                    a * 1e3
                )
            })
            .collect();
        println!(
            "{{\"kernel\":\"{}\",\"fma_peak_gflops\":{peak:.3},\"fma_peak_2_threads_gflops\":{peak_two:.3},\"shapes\":[{}],\"backward\":[{}],\"networks\":[{}]}}",
            kernel.name(),
            shapes.join(","),
            backward.join(","),
            nets.join(",")
        );
        return;
    }
    println!(
        "softq products ({} kernel, fused multiply-add, fixed order) vs matrixmultiply sgemm, \
         one thread\n",
        kernel.name()
    );
    println!("FMA peak (registers only): {peak:.1} GFLOP/s on one thread, {peak_two:.1} on two\n");
    println!(
        "| m | k | n | softq GFLOP/s | of peak | fastest sample | matrixmultiply GFLOP/s | softq / mm | softq, 2 threads |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (m, k, n, s, t, two, best) in &shapes {
        println!(
            "| {m} | {k} | {n} | {s:.1} | {:.0} % | {best:.1} | {t:.1} | {:.2} | {two:.1} |",
            100.0 * s / peak,
            s / t
        );
    }
    println!("\nbackward-pass products (softq)\n");
    println!("| product | m | k | n | GFLOP/s | of peak | 2 threads |");
    println!("|---|---|---|---|---|---|---|");
    for (name, m, k, n, s, two) in &backward {
        println!(
            "| {name} | {m} | {k} | {n} | {s:.1} | {:.0} % | {two:.1} |",
            100.0 * s / peak
        );
    }
    println!("\nforward + backward of the paper's networks (14 inputs, 4 actions)\n");
    println!("| threads | batch | critic pair (ms) | actor (ms) |");
    println!("|---|---|---|---|");
    for (t, b, c, a) in &nets {
        println!("| {t} | {b} | {:.3} | {:.3} |", c * 1e3, a * 1e3);
    }
}
