//! Tests of Adam and the gradient norm: a pure-Python reference of PyTorch's step, the
//! streamed step against the scalar formula, the flushes of tiny values, and the bits of
//! the norm's sums and of both on one and two threads.

use super::*;
use crate::nn::adam::{clip_grad_norm, sums_of_squares, Adam, AdamConfig};

// Reference for `adam_matches_the_python_reference`:
// # Pure-Python reference (independent of softq) of torch.optim.Adam's single-tensor step
// # (lr 1e-3, betas (0.9, 0.999), eps 1e-8, weight_decay 0.01), two steps with grads g1 then g2.
// import math
// p = [0.5, -1.25, 2.0, 0.0]; g1 = [0.1, -0.2, 0.0, 3.0]; g2 = [-0.05, 0.4, 1e-4, -1.0]
// lr, b1, b2, eps, wd = 1e-3, 0.9, 0.999, 1e-8, 0.01
// m = [0.0] * 4; v = [0.0] * 4
// for step, g in ((1, g1), (2, g2)):
//     g = [gi + wd * pi for gi, pi in zip(g, p)]
//     m = [mi + (1 - b1) * (gi - mi) for mi, gi in zip(m, g)]
//     v = [vi * b2 + (1 - b2) * gi * gi for vi, gi in zip(v, g)]
//     step_size = lr / (1 - b1 ** step); bc2 = math.sqrt(1 - b2 ** step)
//     p = [pi - step_size * mi / (math.sqrt(vi) / bc2 + eps) for pi, mi, vi in zip(p, m, v)]
//     print("step", step, p)
//
// Its output:
// step 1 [0.4990000000952381, -1.249000000047059, 1.9990000004999997, -0.0009999999966666666]
// step 2 [0.49867749730208627, -1.2493304921976176, 1.997999886487067, -0.0014002158120258925]
#[test]
fn adam_matches_the_python_reference() {
    let mut p = Param::new(m(1, 4, &[0.5, -1.25, 2.0, 0.0]), TorchLayout::Vector);
    let mut adam = Adam::new(AdamConfig {
        weight_decay: 0.01,
        ..AdamConfig::default()
    });
    p.d = m(1, 4, &[0.1, -0.2, 0.0, 3.0]);
    adam.step(&mut [&mut p]);
    assert_close(
        &p.value.data,
        &[
            0.4990000000952381,
            -1.249000000047059,
            1.9990000004999997,
            -0.0009999999966666666,
        ],
        "step 1",
    );
    p.d = m(1, 4, &[-0.05, 0.4, 1e-4, -1.0]);
    adam.step(&mut [&mut p]);
    assert_close(
        &p.value.data,
        &[
            0.49867749730208627,
            -1.2493304921976176,
            1.997999886487067,
            -0.0014002158120258925,
        ],
        "step 2",
    );
}

/// The streamed Adam step gives the bits of the element-by-element formula it replaced
/// (PyTorch's single-tensor step in f32), with and without weight decay, over several steps.
#[test]
fn adam_streamed_step_is_bit_identical_to_the_scalar_formula() {
    let mut rng = Stream::new(8, "test-adam-bits");
    for wd in [0.0, 2e-4] {
        let c = AdamConfig {
            lr: 2e-3,
            weight_decay: wd,
            ..AdamConfig::default()
        };
        let n = 1003;
        let values: Vec<f32> = (0..n).map(|_| rng.uniform_in(-1.0, 1.0) as f32).collect();
        let mut p = Param::new(Matrix::from_vec(1, n, values.clone()), TorchLayout::Vector);
        let mut adam = Adam::new(c);
        let (mut w, mut mm, mut vv) = (values, vec![0.0f32; n], vec![0.0f32; n]);
        for step in 1..=5 {
            let g: Vec<f32> = (0..n).map(|_| rng.uniform_in(-0.1, 0.1) as f32).collect();
            p.d = Matrix::from_vec(1, n, g.clone());
            adam.step(&mut [&mut p]);
            let t = step as f64;
            let step_size = (c.lr / (1.0 - libm::pow(c.beta1, t))) as f32;
            let bias2_sqrt = (1.0 - libm::pow(c.beta2, t)).sqrt() as f32;
            let (b1, b2, one_minus_b2) = (
                (1.0 - c.beta1) as f32,
                c.beta2 as f32,
                (1.0 - c.beta2) as f32,
            );
            for i in 0..n {
                let mut gi = g[i];
                if wd != 0.0 {
                    gi += wd as f32 * w[i];
                }
                mm[i] += b1 * (gi - mm[i]);
                vv[i] = vv[i] * b2 + one_minus_b2 * gi * gi;
                let denom = vv[i].sqrt() / bias2_sqrt + c.eps as f32;
                w[i] += -step_size * (mm[i] / denom);
            }
            let same = w
                .iter()
                .zip(&p.value.data)
                .all(|(a, b)| a.to_bits() == b.to_bits());
            assert!(same, "weight decay {wd}, step {step}");
        }
    }
}

#[test]
fn clip_grad_norm_scales_to_the_limit() {
    // Gradients (3, 4) and (12): global norm 13; clipped to 1 they become /13 (up to 1e-6).
    let mut a = Param::new(Matrix::zeros(1, 2), TorchLayout::Vector);
    let mut b = Param::new(Matrix::zeros(1, 1), TorchLayout::Vector);
    a.d = m(1, 2, &[3.0, 4.0]);
    b.d = m(1, 1, &[12.0]);
    let norm = clip_grad_norm(&mut [&mut a, &mut b], 1.0);
    assert_eq!(norm, 13.0);
    let c = 1.0 / (13.0 + 1e-6);
    assert_close(&a.d.data, &[3.0 * c, 4.0 * c], "a");
    assert_close(&b.d.data, &[12.0 * c], "b");
    // Below the limit nothing changes (the norm is now 1 up to rounding).
    let before = (a.d.clone(), b.d.clone());
    let norm = clip_grad_norm(&mut [&mut a, &mut b], 10.0);
    assert!((norm - 1.0).abs() < 1e-6, "{norm}");
    assert_eq!((a.d, b.d), before);
}

#[test]
fn tiny_weights_and_moments_are_zeroed_with_their_sign() {
    let values = vec![1e-3, -1e-19, 3e-20, -5e-21, 1e-40, -1e-40, 0.0, 2.0];
    let mut p = Param::new(Matrix::from_vec(1, 8, values), TorchLayout::Vector);
    flush_tiny(&mut [("w".to_string(), &mut p)]);
    let bits: Vec<u32> = p.value.data.iter().map(|v| v.to_bits()).collect();
    let want: Vec<u32> = [1e-3, -1e-19, 0.0, -0.0, 0.0, -0.0, 0.0, 2.0]
        .iter()
        .map(|v: &f32| v.to_bits())
        .collect();
    assert_eq!(bits, want);
    // 2⁻⁶⁴: biased exponent 127 − 64, no mantissa.
    assert_eq!(TINY.to_bits(), 63 << 23);
}

#[test]
fn sums_of_squares_have_the_bits_of_one_slice_after_the_other() {
    // Slices of many lengths (empty, shorter and longer than the others, more slices than
    // chains): each sum must be the plain in-order fold, bit for bit.
    let mut rng = Stream::new(3, "sums");
    let lengths = [
        0, 1, 7, 300, 299, 4096, 4096, 33, 1000, 2, 5000, 64, 65, 0, 17,
    ];
    let data: Vec<Vec<f32>> = lengths
        .iter()
        .map(|&n| (0..n).map(|_| rng.normal() as f32 * 1e3).collect())
        .collect();
    let slices: Vec<&[f32]> = data.iter().map(Vec::as_slice).collect();
    let got = sums_of_squares(&slices);
    for (x, g) in data.iter().zip(&got) {
        let want = x.iter().fold(0.0f32, |s, v| s + v * v);
        assert_eq!(g.to_bits(), want.to_bits(), "length {}", x.len());
    }
    assert!(sums_of_squares(&[]).is_empty());
}

#[test]
fn a_flushed_adam_step_is_a_step_then_the_flushes() {
    // Weights, gradients and moments near 2⁻⁶⁴ and the subnormal range, with and without
    // weight decay: step_flushed equals step followed by flush_tiny and the moments' flush.
    for wd in [0.0, 2e-4] {
        let config = AdamConfig {
            weight_decay: wd,
            ..AdamConfig::default()
        };
        let values = [
            1e-3, -1e-19, 3e-20, -5e-21, 1e-40, -1e-40, 0.0, 2.0, 6e-20, -7e-20,
        ];
        let grads = [0.0, 1e-30, -1e-21, 0.0, 1e-25, 0.0, 1e-38, -0.5, 0.0, 1e-22];
        let param = || {
            let mut p = Param::new(
                Matrix::from_vec(1, 10, values.to_vec()),
                TorchLayout::Vector,
            );
            p.d = Matrix::from_vec(1, 10, grads.to_vec());
            p
        };
        let (mut a, mut b) = (param(), param());
        let (mut fused, mut plain) = (Adam::new(config), Adam::new(config));
        for _ in 0..40 {
            fused.step_flushed(&mut [&mut a]);
            plain.step(&mut [&mut b]);
            flush_tiny(&mut [("w".to_string(), &mut b)]);
            let (m, v) = plain.moments().next().unwrap();
            let m: Vec<f32> = m.iter().map(|&x| flushed(x)).collect();
            let v: Vec<f32> = v
                .iter()
                .map(|&x| if x.is_subnormal() { 0.0 } else { x })
                .collect();
            plain.set_state(plain.steps, vec![(m, v)]);
            let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&a.value.data),
                bits(&b.value.data),
                "weight decay {wd}"
            );
            let (fm, fv) = fused.moments().next().unwrap();
            let (pm, pv) = plain.moments().next().unwrap();
            assert_eq!(
                (bits(fm), bits(fv)),
                (bits(pm), bits(pv)),
                "weight decay {wd}"
            );
        }
        // The flushes did something: some moment and weight were zeroed.
        assert!(a.value.data.iter().filter(|v| **v == 0.0).count() >= 2);
    }
}

#[test]
fn adam_and_the_gradient_norm_have_the_same_bits_on_one_and_two_threads() {
    // Sizes of the paper's critic pair, above the two-thread threshold.
    let mut rng = Stream::new(5, "threads");
    let shapes = [
        (14, 128),
        (1, 128),
        (128, 128),
        (1, 128),
        (4, 128),
        (256, 32),
        (1, 32),
    ];
    let make = |rng: &mut Stream| -> Vec<Param> {
        shapes
            .iter()
            .cycle()
            .take(2 * shapes.len())
            .map(|&(r, c)| {
                let mut p = Param::new(uniform(r, c, 0.1, rng), TorchLayout::Transposed);
                p.d = uniform(r, c, 10.0, rng);
                p
            })
            .collect()
    };
    let start = make(&mut rng);
    let config = AdamConfig {
        weight_decay: 2e-4,
        ..AdamConfig::default()
    };
    let _lock = crate::tensor::pool::SETTING_LOCK.lock();
    let run = |threads: usize| {
        crate::tensor::pool::set_threads(threads);
        let mut params = start.clone();
        let mut adam = Adam::new(config);
        let mut norms = Vec::new();
        for _ in 0..3 {
            let mut refs: Vec<&mut Param> = params.iter_mut().collect();
            norms.push(clip_grad_norm(&mut refs, 1.0).to_bits());
            adam.step_flushed(&mut refs);
        }
        crate::tensor::pool::set_threads(0);
        let bits: Vec<u32> = params
            .iter()
            .flat_map(|p| p.value.data.iter().chain(&p.d.data))
            .map(|v| v.to_bits())
            .collect();
        (norms, bits)
    };
    assert_eq!(run(1), run(2));
}

#[test]
fn the_gradient_norm_has_the_bits_of_its_formula_on_one_and_two_threads() {
    // Above the size from which two threads take a half each: ‖g‖ = √Σ_p (√Σ g²)², each Σ the
    // in-order fold, and the clipped gradients g·max/(‖g‖ + 1e-6), on 1 and 2 threads.
    let mut rng = Stream::new(4, "norm-threads");
    let lengths = [16_384, 128, 16_384, 1792, 8192, 32, 1];
    let grads: Vec<Vec<f32>> = lengths
        .iter()
        .map(|&n| (0..n).map(|_| rng.normal() as f32).collect())
        .collect();
    let mut total = 0.0f32;
    for g in &grads {
        let norm = libm::sqrtf(g.iter().fold(0.0f32, |s, v| s + v * v));
        total += norm * norm;
    }
    let want = libm::sqrtf(total);
    let coef = 1.0 / (want + 1e-6);
    let _lock = crate::tensor::pool::SETTING_LOCK.lock();
    for threads in [1, 2] {
        crate::tensor::pool::set_threads(threads);
        let mut params: Vec<Param> = grads
            .iter()
            .map(|g| {
                let mut p = Param::new(Matrix::zeros(1, g.len()), TorchLayout::Vector);
                p.d = Matrix::from_vec(1, g.len(), g.clone());
                p
            })
            .collect();
        let mut refs: Vec<&mut Param> = params.iter_mut().collect();
        let norm = clip_grad_norm(&mut refs, 1.0);
        crate::tensor::pool::set_threads(0);
        assert_eq!(norm.to_bits(), want.to_bits(), "{threads} threads");
        for (p, g) in params.iter().zip(&grads) {
            assert!(p
                .d
                .data
                .iter()
                .zip(g)
                .all(|(a, b)| a.to_bits() == (b * coef).to_bits()));
        }
    }
}
