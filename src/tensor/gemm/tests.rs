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
fn every_kernel_gives(g: Gemm, (a, b): (&[f32], &[f32]), epi: Epilogue, want: &[f32], what: &str) {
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
        // Rows after the last full row tile in tiles of 8, 4, 2 and 1 rows over full panels
        // (23 = 12 + 8 + 2 + 1, 3·6 + 4 + 1, 2·8 + 4 + 2 + 1 with a short sum).
        (23, 40, 64),
        (23, 40, 32),
        (23, 20, 64),
        // Rows of B 1 KB apart with enough rows to pack every panel, a k block and a
        // remainder of the four-step loop.
        (520, 262, 256),
        // One to four columns (vectors down the rows): a partial row tile, k blocks and
        // their remainder, fewer rows than a tile.
        (70, 33, 1),
        (100, 130, 2),
        (16, 5, 3),
        (40, 300, 4),
        (300, 64, 4),
        // Aᵀ·B with 1 to 4 columns in 16-lane vectors (AVX-512): full tiles of 64 rows and
        // the rows after them, three columns.
        (130, 40, 3),
        // A's rows contiguous in k, 1 to 4 columns in 16-row vectors (AVX-512): full tiles
        // of 128, 64 and 32 rows, the rows after them, a partial last block of 8 steps.
        (150, 37, 1),
        (97, 20, 2),
        (70, 8, 3),
        (33, 9, 4),
        // Aᵀ·B with at most 32 columns in 12 × 32 tiles (AVX-512): exactly 32 over two k
        // blocks and a partial row tile; fewer than 32 and one step.
        (70, 300, 32),
        (100, 1, 20),
        // Large enough to be split over threads (2·m·k·n above PARALLEL_MIN_FLOPS).
        (2100, 300, 4),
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
        (70, 33, 1),
        (40, 300, 4),
        (2100, 300, 4),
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
        (70, 33, 1),
        (40, 300, 4),
        (2100, 300, 4),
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
    // The same sum in each of 20 rows, where the vectors run down the rows (n ≤ 4).
    let rows: Vec<f32> = a.iter().copied().cycle().take(60).collect();
    for kernel in Kernel::available() {
        let mut c = [9.0f32; 20];
        Gemm::nn(20, 3, 1).run_with(kernel, &rows, &b, &mut c);
        assert_eq!(c, [0.0; 20], "{}", kernel.name());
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

/// Columns side by side: [x | y] of two row-major matrices with `rows` rows.
fn side_by_side(x: &[f32], y: &[f32], rows: usize) -> Vec<f32> {
    let (cx, cy) = (x.len() / rows.max(1), y.len() / rows.max(1));
    (0..rows)
        .flat_map(|r| {
            x[r * cx..(r + 1) * cx]
                .iter()
                .chain(&y[r * cy..(r + 1) * cy])
        })
        .copied()
        .collect()
}

#[test]
fn a_continued_product_has_the_bits_of_the_whole_sum() {
    // A = [A₁ A₂], B = [B₁; B₂]: A₁·B₁, then A₂·B₂ continued from it (with the epilogue),
    // against A·B in one product, for the three layouts, every kernel and thread count;
    // with tiles, k blocks, the narrow shapes (each narrow kernel, full tiles and edge rows)
    // and an empty first or second part.
    let mut rng = Stream::new(13, "test-gemm-continued");
    for (m, k1, k2, n) in [
        (256, 128, 128, 32),
        // B's rows 256 B apart with enough rows to pack its panels (Aᵀ·B: AVX-512).
        (130, 100, 60, 64),
        (23, 5, 300, 64),
        (70, 33, 1, 1),
        (40, 0, 7, 4),
        // 1 to 4 columns past 64 rows: the 16-lane narrow kernels (Aᵀ·B in place, A's rows
        // contiguous in k, with 8-step blocks and a short one), edge rows on AVX2's.
        (150, 20, 13, 4),
        (200, 8, 17, 1),
        (131, 16, 5, 3),
        (96, 3, 24, 2),
        (17, 9, 0, 65),
    ] {
        let k = k1 + k2;
        let (a1, a2) = (random(m * k1, &mut rng), random(m * k2, &mut rng));
        let (b1, b2) = (random(k1 * n, &mut rng), random(k2 * n, &mut rng));
        let bias = random(n, &mut rng);
        let epi = Epilogue {
            bias: Some(&bias),
            relu: true,
            gate: None,
        };
        // (layout of the whole, of each part, A, B, A₁, A₂, B₁, B₂) in each layout's storage.
        let stacked = |x: &[f32], y: &[f32]| [x, y].concat();
        let layouts = [
            // nn: A m×k (parts side by side), B k×n (parts stacked).
            (
                Gemm::nn(m, k, n),
                Gemm::nn(m, k1, n),
                Gemm::nn(m, k2, n),
                side_by_side(&a1, &a2, m),
                stacked(&b1, &b2),
            ),
            // tn: A stored k×m (stacked), B k×n (stacked).
            (
                Gemm::tn(m, k, n),
                Gemm::tn(m, k1, n),
                Gemm::tn(m, k2, n),
                stacked(&a1, &a2),
                stacked(&b1, &b2),
            ),
            // nt: A m×k (side by side), B stored n×k (side by side).
            (
                Gemm::nt(m, k, n),
                Gemm::nt(m, k1, n),
                Gemm::nt(m, k2, n),
                side_by_side(&a1, &a2, m),
                side_by_side(&b1, &b2, n),
            ),
        ];
        for (whole, first, second, a, b) in layouts {
            let mut want = vec![0.0f32; m * n];
            whole.run_threads_with(Kernel::SoftFma, 1, &a, &b, &mut want, epi);
            for kernel in Kernel::available() {
                for threads in [1, 2, 3] {
                    let mut c = vec![f32::NAN; m * n];
                    first.run_threads(kernel, threads, &a1, &b1, &mut c);
                    second
                        .continued()
                        .run_threads_with(kernel, threads, &a2, &b2, &mut c, epi);
                    assert!(
                        same_bits(&c, &want),
                        "{} with {threads} thread(s), {m}×({k1}+{k2})×{n} {whole:?}",
                        kernel.name()
                    );
                }
            }
        }
    }
}

/// The FMA peak probe's threads each run where they were pinned: every CPU this process may
/// use is one the pin reaches.
#[cfg(target_os = "linux")]
#[test]
fn a_peak_probe_thread_runs_on_the_cpu_it_is_pinned_to() {
    let cpus = allowed_cpus();
    assert!(!cpus.is_empty(), "no CPU read from sched_getaffinity");
    for &cpu in &cpus {
        let ran_on = std::thread::spawn(move || {
            pin_to(cpu);
            // SAFETY: sched_getcpu takes nothing and returns the CPU (or −1).
            unsafe { libc::sched_getcpu() }
        })
        .join()
        .expect("probe thread");
        assert_eq!(ran_on, cpu as i32, "pinned to CPU {cpu}");
    }
}
