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
use softq::nn::adam::{clip_grad_norm, Adam, AdamConfig};
use softq::nn::Module;
use softq::rng::Stream;
use softq::tensor::gemm::{fma_peak_gflops, Gemm, Kernel};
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

fn random(n: usize, rng: &mut Stream) -> Vec<f32> {
    (0..n).map(|_| rng.uniform_in(-1.0, 1.0) as f32).collect()
}

fn main() {
    softq::tensor::keep_freed_memory();
    let json = std::env::args().any(|a| a == "--json");
    softq::tensor::pool::set_threads(1);
    let mut rng = Stream::new(0, "bench-nn");
    let kernel = Kernel::best();
    let peak = fma_peak_gflops(kernel, 1);
    // Two copies of the register loop at once: whether the second core adds FMA throughput.
    let peak_two = fma_peak_gflops(kernel, 2);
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

    // Every product of one `softq bench sac` update at batch 256, timed alone: (layer, in,
    // out, forward, weight-gradient and input-gradient products per update). Forward
    // x·W = nn(B, in, out), dW = xᵀ·dy = tn(in, B, out), dx = dy·Wᵀ = nt(B, out, in). Per
    // critic layer: forward for the two targets, the critic step and the actor step; weights
    // in the critic step; inputs where a gradient flows back (the critic step towards the
    // observation branch, the actor step towards the action). Per actor layer: forward for
    // π(s') and the actor step, weights and inputs in the actor step (no input gradient into
    // the observations).
    let batch = 256;
    let layers: [(&str, usize, usize, usize, usize, usize); 9] = [
        ("critic obs 1", 14, 128, 6, 2, 0),
        ("critic obs 2", 128, 128, 6, 2, 2),
        ("critic act", 4, 128, 6, 2, 2),
        // Over [o | a] without building it: each half of the join a product of its own
        // (the second continuing the first's sums), the actor step's input gradient only
        // towards the action's half.
        ("critic head 1 (each half)", 128, 32, 12, 4, 6),
        ("critic head 2", 32, 1, 6, 2, 4),
        ("actor body 1", 14, 256, 2, 1, 0),
        ("actor body 2", 256, 256, 2, 1, 1),
        ("actor branch 1 (×2)", 256, 128, 4, 2, 2),
        ("actor branch 2 (×2)", 128, 4, 4, 2, 2),
    ];
    let mut update_products = Vec::new();
    for &(name, i, o, fwd, dw, dx) in &layers {
        for (pass, count, g) in [
            ("forward", fwd, Gemm::nn(batch, i, o)),
            ("weights", dw, Gemm::tn(i, batch, o)),
            ("inputs", dx, Gemm::nt(batch, o, i)),
        ] {
            if count == 0 {
                continue;
            }
            let a = random(g.m() * g.k(), &mut rng);
            let b = random(g.k() * g.n(), &mut rng);
            let mut c = vec![0.0f32; g.m() * g.n()];
            let s = time(|| g.run(&a, &b, &mut c)).median;
            let flops = 2.0 * (g.m() * g.k() * g.n()) as f64;
            update_products.push((name, pass, g.m(), g.k(), g.n(), count, flops, s));
        }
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

    // One Adam step of the critic pair's parameters as SAC takes it (L2 weight decay, tiny
    // values flushed), one thread, everything in cache: ns per parameter. The divider sets
    // the pace (a square root and two divisions each): on Zen 4 about 0.5 ns.
    let mut init = Stream::new(3, "bench-adam");
    let mut pair = [
        Critic::paper(14, 4, &mut init),
        Critic::paper(14, 4, &mut init),
    ];
    let mut adam = Adam::new(AdamConfig {
        weight_decay: 2e-4,
        ..AdamConfig::default()
    });
    let elements: usize = pair
        .iter_mut()
        .map(|c| {
            c.params()
                .iter()
                .map(|(_, p)| p.value.data.len())
                .sum::<usize>()
        })
        .sum();
    for critic in pair.iter_mut() {
        for (_, p) in critic.params() {
            let n = p.d.data.len();
            p.d.data = random(n, &mut rng);
        }
    }
    let adam_s = time(|| {
        let [a, b] = &mut pair;
        let mut params: Vec<_> = a
            .params()
            .into_iter()
            .chain(b.params())
            .map(|(_, p)| p)
            .collect();
        adam.step_flushed(&mut params);
    });
    let adam_ns = adam_s.median / elements as f64 * 1e9;

    // The gradient norm (clip_grad_norm with a limit it never reaches) of the critic pair and
    // of the actor, one thread: each slice's Σ g² is one chain of dependent additions, so the
    // longest slice sets the floor (its length × the adder's latency, 3 cycles on Zen 4).
    let mut actor = Actor::paper(14, 4, &mut init);
    for (_, p) in actor.params() {
        let n = p.d.data.len();
        p.d.data = random(n, &mut rng);
    }
    let norm_critics = time(|| {
        let [a, b] = &mut pair;
        let mut params = a.param_refs();
        params.extend(b.param_refs());
        clip_grad_norm(&mut params, f32::MAX);
    });
    let norm_actor = time(|| {
        clip_grad_norm(&mut actor.param_refs(), f32::MAX);
    });
    let longest = |m: &mut dyn Module| {
        m.param_refs()
            .iter()
            .map(|p| p.d.data.len())
            .max()
            .unwrap_or(0)
    };
    let (long_c, long_a) = (longest(&mut pair[0]), longest(&mut actor));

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
        let update: Vec<String> = update_products
            .iter()
            .map(|&(name, pass, m, k, n, count, flops, s)| {
                format!(
                    "{{\"layer\":\"{name}\",\"pass\":\"{pass}\",\"m\":{m},\"k\":{k},\"n\":{n},\"per_update\":{count},\"gflops\":{:.3},\"ms_per_update\":{:.4}}}",
                    flops / s / 1e9,
                    count as f64 * s * 1e3
                )
            })
            .collect();
        println!(
            "{{\"kernel\":\"{}\",\"fma_peak_gflops\":{peak:.3},\"fma_peak_2_threads_gflops\":{peak_two:.3},\"shapes\":[{}],\"backward\":[{}],\"sac_update_products\":[{}],\"networks\":[{}],\"adam_ns_per_parameter\":{adam_ns:.3},\"norm_critics_us\":{:.2},\"norm_actor_us\":{:.2}}}",
            kernel.name(),
            shapes.join(","),
            backward.join(","),
            update.join(","),
            nets.join(","),
            norm_critics.median * 1e6,
            norm_actor.median * 1e6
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
    println!("\nthe products of one `softq bench sac` update at batch 256, each timed alone\n");
    println!("| layer | pass | m | k | n | per update | GFLOP/s | of peak | ms per update |");
    println!("|---|---|---|---|---|---|---|---|---|");
    let (mut total_flops, mut total_s) = (0.0, 0.0);
    for &(name, pass, m, k, n, count, flops, s) in &update_products {
        println!(
            "| {name} | {pass} | {m} | {k} | {n} | {count} | {:.1} | {:.0} % | {:.3} |",
            flops / s / 1e9,
            100.0 * flops / s / 1e9 / peak,
            count as f64 * s * 1e3
        );
        total_flops += count as f64 * flops;
        total_s += count as f64 * s;
    }
    println!(
        "| all | | | | | | {:.1} | {:.0} % | {:.3} ({:.0} MFLOP) |",
        total_flops / total_s / 1e9,
        100.0 * total_flops / total_s / 1e9 / peak,
        total_s * 1e3,
        total_flops / 1e6
    );
    println!("\nforward + backward of the paper's networks (14 inputs, 4 actions)\n");
    println!("| threads | batch | critic pair (ms) | actor (ms) |");
    println!("|---|---|---|---|");
    for (t, b, c, a) in &nets {
        println!("| {t} | {b} | {:.3} | {:.3} |", c * 1e3, a * 1e3);
    }
    println!(
        "\nAdam step of the critic pair ({elements} parameters, L2, flushed, one thread, in \
         cache): {adam_ns:.3} ns a parameter"
    );
    println!(
        "Gradient norm, one thread: critic pair {:.1} µs (longest slice {long_c}), actor {:.1} µs \
         (longest slice {long_a})",
        norm_critics.median * 1e6,
        norm_actor.median * 1e6
    );
}
