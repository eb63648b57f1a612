//! Tests of the NN core: reference numbers from independent pure-Python implementations
//! (numpy and PyTorch are not installed on the build machine; each snippet is pasted above its
//! expected values), finite-difference gradient checks of every layer, the LSTM, the Gaussian
//! head and the paper's critic and actor, determinism, safetensors round trips; Adam and the
//! gradient norm in [`optimiser`].

use std::collections::BTreeMap;

use super::actor_critic::{Actor, Critic, Join};
use super::check::{check_input, check_params, weighted, weighted_grad, weights};
use super::gaussian::{self, StdParam};
use super::lstm::Lstm;
use super::*;
use crate::rng::Stream;

mod head;
mod optimiser;

fn m(rows: usize, cols: usize, v: &[f64]) -> Matrix {
    Matrix::from_vec(rows, cols, v.iter().map(|&x| x as f32).collect())
}

fn assert_close(got: &[f32], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let tol = 2e-6 + 2e-5 * w.abs();
        assert!((*g as f64 - w).abs() <= tol, "{what}[{i}]: {g} vs {w}");
    }
}

/// Σ wa·action + Σ wl·log π: a loss that reaches the head through both of its outputs.
fn sample_loss(out: &gaussian::Sample, wa: &[f64], wl: &[f64]) -> f64 {
    let logp: f64 = out.logp.iter().zip(wl).map(|(l, w)| *l as f64 * w).sum();
    weighted(&out.action, wa) + logp
}

fn random(rows: usize, cols: usize, rng: &mut Stream) -> Matrix {
    Matrix::from_vec(
        rows,
        cols,
        (0..rows * cols)
            .map(|_| rng.uniform_in(-1.0, 1.0) as f32)
            .collect(),
    )
}

// Reference for `mlp_forward_backward_matches_the_python_reference`:
// # Pure-Python reference (independent of softq): MLP 3 -> 4 (ReLU) -> 2, MSE loss.
// x = [[0.5, -1.0, 2.0], [1.5, 0.25, -0.75]]
// W1 = [[0.1, -0.2, 0.3, 0.4], [-0.5, 0.6, 0.7, -0.8], [0.9, 0.1, -0.3, 0.2]]  # in x out
// b1 = [0.05, -0.1, 0.2, 0.0]
// W2 = [[0.3, -0.4], [0.2, 0.1], [-0.6, 0.5], [0.7, 0.8]]
// b2 = [0.1, -0.2]
// t = [[1.0, 0.0], [-0.5, 0.25]]
// z1 = [[sum(x[r][k] * W1[k][j] for k in range(3)) + b1[j] for j in range(4)] for r in range(2)]
// h = [[max(v, 0.0) for v in row] for row in z1]
// y = [[sum(h[r][k] * W2[k][j] for k in range(4)) + b2[j] for j in range(2)] for r in range(2)]
// n = 4
// loss = sum((y[r][j] - t[r][j]) ** 2 for r in range(2) for j in range(2)) / n
// dy = [[2 * (y[r][j] - t[r][j]) / n for j in range(2)] for r in range(2)]
// dW2 = [[sum(h[r][k] * dy[r][j] for r in range(2)) for j in range(2)] for k in range(4)]
// db2 = [sum(dy[r][j] for r in range(2)) for j in range(2)]
// dh = [[sum(dy[r][j] * W2[k][j] for j in range(2)) for k in range(4)] for r in range(2)]
// dz1 = [[dh[r][k] if z1[r][k] > 0 else 0.0 for k in range(4)] for r in range(2)]
// dW1 = [[sum(x[r][i] * dz1[r][k] for r in range(2)) for k in range(4)] for i in range(3)]
// db1 = [sum(dz1[r][k] for r in range(2)) for k in range(4)]
// dx = [[sum(dz1[r][k] * W1[i][k] for k in range(4)) for i in range(3)] for r in range(2)]
// print("y", y); print("loss", loss); print("dW1", dW1); print("db1", db1)
// print("dW2", dW2); print("db2", db2); print("dx", dx)
//
// Its output:
// y [[1.7999999999999998, -0.04000000000000009], [-0.355, 0.5250000000000001]]
// loss 0.18456249999999993
// dW1 [[0.064, 0.0, 0.037875, 0.373125], [-0.128, 0.0, 0.0063125, -0.2238125],
//      [0.256, 0.0, -0.0189375, 0.4074375]]
// db1 [0.128, 0.0, 0.02525, 0.42475]
// dW2 [[0.96, -0.048], [0.0, 0.0], [0.076125, 0.144375], [0.578125, 0.006375]]
// db2 [0.4725, 0.1175]
// dx [[0.1184, -0.2752, 0.168], [0.071875, -0.110925, 0.024575]]
#[test]
fn mlp_forward_backward_matches_the_python_reference() {
    let mut rng = Stream::new(0, "unused");
    let mut net = Sequential::mlp(&[3, 4, 2], Activation::Relu, false, &mut rng);
    let set = |layer: &mut Layer, w: Matrix, b: &[f64]| {
        let Layer::Linear(l) = layer else { panic!() };
        l.weight.value = w;
        l.bias.value = m(1, b.len(), b);
    };
    set(
        &mut net.layers[0],
        m(
            3,
            4,
            &[
                0.1, -0.2, 0.3, 0.4, -0.5, 0.6, 0.7, -0.8, 0.9, 0.1, -0.3, 0.2,
            ],
        ),
        &[0.05, -0.1, 0.2, 0.0],
    );
    set(
        &mut net.layers[2],
        m(4, 2, &[0.3, -0.4, 0.2, 0.1, -0.6, 0.5, 0.7, 0.8]),
        &[0.1, -0.2],
    );
    let x = m(2, 3, &[0.5, -1.0, 2.0, 1.5, 0.25, -0.75]);
    let t = m(2, 2, &[1.0, 0.0, -0.5, 0.25]);
    let (y, caches) = net.forward(&x, &mut Mode::Eval);
    assert_close(&y.data, &[1.8, -0.04, -0.355, 0.525], "y");
    let (loss, dy) = mse(&y, &t);
    assert!((loss - 0.1845625).abs() < 1e-6, "{loss}");
    let dx = net.backward(&dy, &caches);
    assert_close(
        &dx.data,
        &[0.1184, -0.2752, 0.168, 0.071875, -0.110925, 0.024575],
        "dx",
    );
    let grads: Vec<Vec<f32>> = net
        .params()
        .into_iter()
        .map(|(_, p)| p.d.data.clone())
        .collect();
    assert_close(
        &grads[0],
        &[
            0.064, 0.0, 0.037875, 0.373125, -0.128, 0.0, 0.0063125, -0.2238125, 0.256, 0.0,
            -0.0189375, 0.4074375,
        ],
        "dW1",
    );
    assert_close(&grads[1], &[0.128, 0.0, 0.02525, 0.42475], "db1");
    assert_close(
        &grads[2],
        &[
            0.96, -0.048, 0.0, 0.0, 0.076125, 0.144375, 0.578125, 0.006375,
        ],
        "dW2",
    );
    assert_close(&grads[3], &[0.4725, 0.1175], "db2");
}

// Reference for `lstm_forward_backward_matches_the_python_reference`:
// # Pure-Python reference (independent of softq): one LSTM layer, PyTorch gate order i, f, g, o and
// # PyTorch layouts (W_ih: 4H x In), input 2, hidden 2, 3 steps, batch 1, loss = sum_t w_t . h_t.
// import math
// H, I, T = 2, 2, 3
// Wih = [[0.1 * ((r * 3 + c) % 7) - 0.3 for c in range(I)] for r in range(4 * H)]
// Whh = [[0.05 * ((r * 5 + c) % 9) - 0.2 for c in range(H)] for r in range(4 * H)]
// bih = [0.01 * r - 0.03 for r in range(4 * H)]
// bhh = [0.02 - 0.01 * r for r in range(4 * H)]
// xs = [[0.5, -1.0], [0.25, 0.75], [-1.5, 0.1]]
// w = [[1.0, -0.5], [0.25, 2.0], [-1.0, 0.5]]
// sig = lambda v: 1 / (1 + math.exp(-v))
// h, c = [0.0] * H, [0.0] * H
// rec, hs = [], []
// for t in range(T):
//     z = [sum(Wih[r][k] * xs[t][k] for k in range(I)) + bih[r] + sum(Whh[r][k] * h[k] for k in range(H)) + bhh[r] for r in range(4 * H)]
//     i = [sig(z[j]) for j in range(H)]; f = [sig(z[H + j]) for j in range(H)]
//     g = [math.tanh(z[2 * H + j]) for j in range(H)]; o = [sig(z[3 * H + j]) for j in range(H)]
//     cn = [f[j] * c[j] + i[j] * g[j] for j in range(H)]
//     hn = [o[j] * math.tanh(cn[j]) for j in range(H)]
//     rec.append((xs[t], h, c, i, f, g, o, cn)); h, c = hn, cn; hs.append(hn)
// dWih = [[0.0] * I for _ in range(4 * H)]; dWhh = [[0.0] * H for _ in range(4 * H)]
// db = [0.0] * (4 * H); dxs = [None] * T
// dhn, dcn = [0.0] * H, [0.0] * H
// for t in reversed(range(T)):
//     x, hp, cp, i, f, g, o, cn = rec[t]
//     dz = [0.0] * (4 * H)
//     for j in range(H):
//         tc = math.tanh(cn[j]); dh = w[t][j] + dhn[j]
//         do = dh * tc; dc = dcn[j] + dh * o[j] * (1 - tc * tc)
//         dz[j] = dc * g[j] * i[j] * (1 - i[j]); dz[H + j] = dc * cp[j] * f[j] * (1 - f[j])
//         dz[2 * H + j] = dc * i[j] * (1 - g[j] ** 2); dz[3 * H + j] = do * o[j] * (1 - o[j])
//         dcn[j] = dc * f[j]
//     for r in range(4 * H):
//         db[r] += dz[r]
//         for k in range(I): dWih[r][k] += dz[r] * x[k]
//         for k in range(H): dWhh[r][k] += dz[r] * hp[k]
//     dxs[t] = [sum(dz[r] * Wih[r][k] for r in range(4 * H)) for k in range(I)]
//     dhn = [sum(dz[r] * Whh[r][k] for r in range(4 * H)) for k in range(H)]
// print("hs", hs); print("dWih", dWih); print("dWhh", dWhh); print("db", db); print("dxs", dxs)
//
// Its output (hs per step; gradients in PyTorch's layout, db = d b_ih = d b_hh):
// hs [[-0.04838364487059835, -0.0024097866879845857], [0.03692916366502945, -0.03306269197682308],
//     [-0.06451849851712291, 0.057799803769744786]]
// dWih [[-0.057625630904610176, 0.027085903393988624], [-0.04034457046249299, -0.025051259084746653],
//       [0.011085801296872897, -0.000433389858800774], [0.008151956971434983, -0.0014938788131300465],
//       [0.4965488433912335, -0.26445554303342944], [-0.0015227927886844461, 0.26261916193118134],
//       [-0.06456110718770841, 0.035131042729299275], [-0.026249068011895086, -0.02762994290962172]]
// dWhh [[0.0011548187406678354, -0.0009886917377134648], [0.0025534529191813507, -0.0005861607179188117],
//       [-0.00028976250858396015, 0.00024119322441523198], [-0.0001483468042061637, 0.00018950225365686415],
//       [-0.009074833508875094, 0.008411802574148775], [-0.020525499695013168, -0.005877650697454442],
//       [0.001036272357606875, -0.0011540189203109589], [0.0022456672938190874, -0.00028473103138965507]]
// db [0.004156788736519361, -0.017523614355074362, -0.006925393996407598, -0.006880921699487235,
//     -0.025890210360131782, 0.8186132136815276, 0.011525007667398494, -0.025918190878370093]
// dxs [[0.02156535585435459, 0.05459770458279715], [-0.09497912855236686, -0.0500255569058851],
//      [-0.08919551672999808, -0.08721799342783962]]
#[test]
fn lstm_forward_backward_matches_the_python_reference() {
    let (h, i, t_len) = (2usize, 2usize, 3usize);
    let mut lstm = Lstm::new(i, h, false, &mut Stream::new(0, "unused"));
    let wih: Vec<f32> = (0..4 * h)
        .flat_map(|r| (0..i).map(move |c| 0.1 * ((r * 3 + c) % 7) as f32 - 0.3))
        .collect();
    let whh: Vec<f32> = (0..4 * h)
        .flat_map(|r| (0..h).map(move |c| 0.05 * ((r * 5 + c) % 9) as f32 - 0.2))
        .collect();
    let bih: Vec<f32> = (0..4 * h).map(|r| 0.01 * r as f32 - 0.03).collect();
    let bhh: Vec<f32> = (0..4 * h).map(|r| 0.02 - 0.01 * r as f32).collect();
    {
        let mut params = lstm.params();
        params[0].1.set_torch_data(&wih);
        params[1].1.set_torch_data(&whh);
        params[2].1.set_torch_data(&bih);
        params[3].1.set_torch_data(&bhh);
    }
    let xs = [
        m(1, 2, &[0.5, -1.0]),
        m(1, 2, &[0.25, 0.75]),
        m(1, 2, &[-1.5, 0.1]),
    ];
    let w = [
        m(1, 2, &[1.0, -0.5]),
        m(1, 2, &[0.25, 2.0]),
        m(1, 2, &[-1.0, 0.5]),
    ];
    let (hs, cache) = lstm.forward(&xs);
    let want_h = [
        [-0.04838364487059835, -0.0024097866879845857],
        [0.03692916366502945, -0.03306269197682308],
        [-0.06451849851712291, 0.057799803769744786],
    ];
    for t in 0..t_len {
        assert_close(&hs[t].data, &want_h[t], "h");
    }
    let dxs = lstm.backward(&w, &cache);
    let want_dx = [
        [0.02156535585435459, 0.05459770458279715],
        [-0.09497912855236686, -0.0500255569058851],
        [-0.08919551672999808, -0.08721799342783962],
    ];
    for t in 0..t_len {
        assert_close(&dxs[t].data, &want_dx[t], "dx");
    }
    let params = lstm.params();
    let torch_grad = |k: usize| -> Vec<f32> {
        let p = &params[k].1;
        Param::new(p.d.clone(), p.layout).torch_data()
    };
    assert_close(
        &torch_grad(0),
        &[
            -0.057625630904610176,
            0.027085903393988624,
            -0.04034457046249299,
            -0.025051259084746653,
            0.011085801296872897,
            -0.000433389858800774,
            0.008151956971434983,
            -0.0014938788131300465,
            0.4965488433912335,
            -0.26445554303342944,
            -0.0015227927886844461,
            0.26261916193118134,
            -0.06456110718770841,
            0.035131042729299275,
            -0.026249068011895086,
            -0.02762994290962172,
        ],
        "d weight_ih_l0",
    );
    assert_close(
        &torch_grad(1),
        &[
            0.0011548187406678354,
            -0.0009886917377134648,
            0.0025534529191813507,
            -0.0005861607179188117,
            -0.00028976250858396015,
            0.00024119322441523198,
            -0.0001483468042061637,
            0.00018950225365686415,
            -0.009074833508875094,
            0.008411802574148775,
            -0.020525499695013168,
            -0.005877650697454442,
            0.001036272357606875,
            -0.0011540189203109589,
            0.0022456672938190874,
            -0.00028473103138965507,
        ],
        "d weight_hh_l0",
    );
    let db = [
        0.004156788736519361,
        -0.017523614355074362,
        -0.006925393996407598,
        -0.006880921699487235,
        -0.025890210360131782,
        0.8186132136815276,
        0.011525007667398494,
        -0.025918190878370093,
    ];
    assert_close(&torch_grad(2), &db, "d bias_ih_l0");
    assert_close(&torch_grad(3), &db, "d bias_hh_l0");
}

#[test]
fn mse_matches_eq5_by_hand() {
    // ((1 − 0)² + (2 − 4)² + (−1 − 1)²) / 3 = 3; gradient 2(y − t)/3.
    let (loss, d) = mse(&m(1, 3, &[1.0, 2.0, -1.0]), &m(1, 3, &[0.0, 4.0, 1.0]));
    assert_eq!(loss, 3.0);
    assert_close(&d.data, &[2.0 / 3.0, -4.0 / 3.0, -4.0 / 3.0], "d");
}

#[test]
fn every_layer_passes_a_finite_difference_check() {
    let mut rng = Stream::new(1, "test-layers");
    let x = random(3, 5, &mut rng);
    for act in [Activation::Relu, Activation::Tanh, Activation::Softplus] {
        let net = Sequential::mlp(&[5, 7, 4], act, true, &mut rng);
        let w = weights(12, 2);
        let loss = |n: &Sequential| weighted(&n.forward(&x, &mut Mode::Eval).0, &w);
        let mut with_grads = net.clone();
        let (y, caches) = with_grads.forward(&x, &mut Mode::Eval);
        let dx = with_grads.backward(&weighted_grad(&y, &w), &caches);
        check_params(&mut with_grads, &loss, 1e-3, 8);
        check_input(
            &x,
            &dx,
            &|x| weighted(&net.forward(x, &mut Mode::Eval).0, &w),
            1e-3,
            "dx",
        );
    }
    // Dropout: the same stream gives the same mask, so the loss is a smooth function of the
    // weights; in evaluation it is the identity.
    let mut net = Sequential::mlp(&[5, 6, 3], Activation::Tanh, false, &mut rng);
    net.layers.insert(2, Layer::Dropout(0.5));
    let w = weights(9, 3);
    let loss = |n: &Sequential| {
        let mut s = Stream::new(9, "dropout");
        weighted(&n.forward(&x, &mut Mode::Train(&mut s)).0, &w)
    };
    let mut with_grads = net.clone();
    let mut s = Stream::new(9, "dropout");
    let (y, caches) = with_grads.forward(&x, &mut Mode::Train(&mut s));
    let Cache::Dropout(Some(mask)) = &caches[2] else {
        panic!("a mask")
    };
    assert!(mask.data.iter().all(|&v| v == 0.0 || v == 2.0));
    assert!(mask.data.contains(&0.0) && mask.data.contains(&2.0));
    with_grads.backward(&weighted_grad(&y, &w), &caches);
    check_params(&mut with_grads, &loss, 1e-3, 8);
    let (eval, _) = net.forward(&x, &mut Mode::Eval);
    let mut no_drop = net.clone();
    no_drop.layers.remove(2);
    assert_eq!(eval, no_drop.forward(&x, &mut Mode::Eval).0);
}

#[test]
fn lstm_passes_a_finite_difference_check_in_both_directions() {
    let mut rng = Stream::new(4, "test-lstm");
    for bidirectional in [false, true] {
        let lstm = Lstm::new(3, 4, bidirectional, &mut rng);
        let xs: Vec<Matrix> = (0..5).map(|_| random(2, 3, &mut rng)).collect();
        let width = lstm.outputs();
        let w: Vec<Vec<f64>> = (0..5).map(|t| weights(2 * width, 10 + t)).collect();
        let loss = |l: &Lstm, xs: &[Matrix]| -> f64 {
            let (hs, _) = l.forward(xs);
            hs.iter().zip(&w).map(|(h, w)| weighted(h, w)).sum()
        };
        let mut with_grads = lstm.clone();
        let (hs, cache) = with_grads.forward(&xs);
        let d: Vec<Matrix> = hs
            .iter()
            .zip(&w)
            .map(|(h, w)| weighted_grad(h, w))
            .collect();
        let dxs = with_grads.backward(&d, &cache);
        check_params(&mut with_grads, &|l| loss(l, &xs), 1e-3, 10);
        for t in [0, 2, 4] {
            let check = |x: &Matrix| {
                let mut v = xs.clone();
                v[t] = x.clone();
                loss(&lstm, &v)
            };
            check_input(
                &xs[t],
                &dxs[t],
                &check,
                1e-3,
                &format!("dx[{t}] bi={bidirectional}"),
            );
        }
        let names: Vec<String> = with_grads.params().into_iter().map(|(n, _)| n).collect();
        assert_eq!(names.len(), if bidirectional { 8 } else { 4 });
        assert_eq!(names[0], "weight_ih_l0");
        if bidirectional {
            assert_eq!(names[7], "bias_hh_l0_reverse");
        }
    }
}

/// Every bit of a module's parameter gradients.
fn grad_bits(m: &mut dyn Module) -> Vec<u32> {
    m.params()
        .into_iter()
        .flat_map(|(_, p)| p.d.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>())
        .collect()
}

#[test]
fn the_last_step_alone_gives_the_bits_of_the_whole_sequence() {
    let bits = |m: &Matrix| m.data.iter().map(|v| v.to_bits()).collect::<Vec<u32>>();
    let mut rng = Stream::new(9, "test-lstm-last");
    for bidirectional in [false, true] {
        let lstm = Lstm::new(6, 5, bidirectional, &mut rng);
        let xs: Vec<Matrix> = (0..7).map(|_| random(4, 6, &mut rng)).collect();
        // Signed zeros where dropout zeroes the gradient (g·0 keeps g's sign).
        let mut d_last = random(4, lstm.outputs(), &mut rng);
        for (i, v) in d_last.data.iter_mut().enumerate() {
            if i % 3 == 0 {
                *v *= 0.0;
            }
        }
        assert!(d_last
            .data
            .iter()
            .any(|v| *v == 0.0 && v.is_sign_negative()));
        let mut whole = lstm.clone();
        let (hs, cache) = whole.forward(&xs);
        let mut d_out = vec![Matrix::zeros(4, lstm.outputs()); xs.len()];
        d_out[xs.len() - 1] = d_last.clone();
        let dxs = whole.backward(&d_out, &cache);
        let mut last = lstm.clone();
        let (out, cache) = last.forward_last(&xs);
        let dxs_last = last.backward_last(&d_last, &cache);
        assert_eq!(bits(&out), bits(hs.last().unwrap()), "bi={bidirectional}");
        assert_eq!(
            grad_bits(&mut last),
            grad_bits(&mut whole),
            "bi={bidirectional}"
        );
        for (t, (a, b)) in dxs_last.iter().zip(&dxs).enumerate() {
            assert_eq!(bits(a), bits(b), "dx[{t}] bi={bidirectional}");
        }
    }
}

#[test]
fn paper_critic_and_actor_pass_a_finite_difference_check() {
    let mut rng = Stream::new(6, "test-sac");
    let obs = random(3, 14, &mut rng);
    let act = random(3, 4, &mut rng);
    for join in [Join::Concat, Join::Add] {
        let critic = Critic::new(14, 4, join, &mut rng);
        let w = weights(3, 8);
        let loss = |c: &Critic| weighted(&c.forward(&obs, &act).0, &w);
        let mut with_grads = critic.clone();
        let (q, cache) = with_grads.forward(&obs, &act);
        let (d_obs, d_act) = with_grads.backward(&weighted_grad(&q, &w), &cache);
        check_params(&mut with_grads, &loss, 1e-2, 4);
        check_input(
            &act,
            &d_act,
            &|a| weighted(&critic.forward(&obs, a).0, &w),
            1e-2,
            "d act",
        );
        check_input(
            &obs,
            &d_obs,
            &|o| weighted(&critic.forward(o, &act).0, &w),
            1e-2,
            "d obs",
        );
        // The actor step's action gradient (the observation path skipped, no parameter
        // touched) and the critic step's parameter gradients alone have the bits of the
        // whole backward's.
        let mut alone = critic.clone();
        let (q, cache) = alone.forward(&obs, &act);
        let bits = |m: &Matrix| m.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(
            bits(&alone.action_gradient(&weighted_grad(&q, &w), &cache)),
            bits(&d_act)
        );
        assert!(alone
            .params()
            .iter()
            .all(|(_, p)| p.d.data.iter().all(|&g| g == 0.0)));
        alone.param_gradients(&weighted_grad(&q, &w), &cache, Store::Add);
        let grads = |c: &mut Critic| {
            c.params()
                .into_iter()
                .flat_map(|(_, p)| bits(&p.d))
                .collect::<Vec<_>>()
        };
        assert_eq!(grads(&mut alone), grads(&mut with_grads), "{join:?}");
    }
    let actor = Actor::paper(14, 4, &mut rng);
    let (wa, wl) = (weights(12, 9), weights(3, 10));
    let loss = |a: &Actor| {
        let mut eps = Stream::new(2, "policy");
        let (out, _) = a.forward(&obs, &mut eps);
        sample_loss(&out, &wa, &wl)
    };
    let mut with_grads = actor.clone();
    let mut eps = Stream::new(2, "policy");
    let (out, cache) = with_grads.forward(&obs, &mut eps);
    let d_logp: Vec<f32> = wl.iter().map(|&w| w as f32).collect();
    with_grads.backward(&weighted_grad(&out.action, &wa), &d_logp, &cache);
    // A smaller step than the critic's: the actor's ReLU units sit closer to their kinks.
    check_params(&mut with_grads, &loss, 1e-3, 4);
    let names: Vec<String> = with_grads.params().into_iter().map(|(n, _)| n).collect();
    assert_eq!(names[0], "body.0.weight");
    assert!(names.contains(&"std.2.bias".to_string()));
}

/// A fixed network's outputs and gradients, as bits.
fn fixed_computation() -> Vec<u32> {
    let mut rng = Stream::new(42, "golden");
    let mut critic = Critic::paper(14, 4, &mut rng);
    let obs = random(64, 14, &mut rng);
    let act = random(64, 4, &mut rng);
    let (q, cache) = critic.forward(&obs, &act);
    let dq = q.map(|v| v / 64.0);
    let (d_obs, d_act) = critic.backward(&dq, &cache);
    let mut lstm = Lstm::new(14, 16, true, &mut rng);
    let xs: Vec<Matrix> = (0..6).map(|_| random(8, 14, &mut rng)).collect();
    let (hs, lcache) = lstm.forward(&xs);
    let dxs = lstm.backward(&hs, &lcache);
    let mut bits: Vec<u32> = q
        .data
        .iter()
        .chain(&d_obs.data)
        .chain(&d_act.data)
        .map(|v| v.to_bits())
        .collect();
    for (_, p) in critic.params().into_iter().chain(lstm.params()) {
        bits.extend(p.d.data.iter().map(|v| v.to_bits()));
    }
    for m in hs.iter().chain(&dxs) {
        bits.extend(m.data.iter().map(|v| v.to_bits()));
    }
    bits
}

fn digest(bits: &[u32]) -> String {
    use sha2::{Digest, Sha256};
    let mut h = Sha256::new();
    for b in bits {
        h.update(b.to_le_bytes());
    }
    format!("{:x}", h.finalize())
}

#[test]
fn a_fixed_network_gives_golden_bits_even_with_busy_threads() {
    let alone = fixed_computation();
    // Other threads hammering the cores must not change a bit.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let busy: Vec<_> = (0..3)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut x = 1.0f64;
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    x = (x * 1.000001).sin() + 1.0;
                }
                x
            })
        })
        .collect();
    let crowded = std::thread::spawn(fixed_computation).join().unwrap();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    for b in busy {
        b.join().unwrap();
    }
    assert!(alone == crowded, "bits changed with busy threads");
    assert!(alone == fixed_computation(), "bits changed between runs");
    // The committed digest: any change to a kernel's order, an initialisation or a layer shows.
    insta::assert_snapshot!("nn_golden_digest", digest(&alone));
}

#[test]
fn safetensors_round_trip_is_exact_and_bad_files_are_refused() {
    let mut rng = Stream::new(7, "test-st");
    let mut actor = Actor::paper(14, 4, &mut rng);
    let mut meta = BTreeMap::new();
    meta.insert("format".to_string(), "pt".to_string());
    let bytes = safetensors::to_bytes(&mut actor, &meta);
    let mut other = Actor::paper(14, 4, &mut rng);
    assert_ne!(actor, other);
    let path = std::path::Path::new("actor.safetensors");
    let tensors = safetensors::parse(&bytes, path).unwrap().tensors;
    assert_eq!(
        tensors["body.0.weight"].0,
        vec![256, 14],
        "PyTorch's (out, in) layout"
    );
    assert_eq!(tensors["body.0.bias"].0, vec![256]);
    safetensors::load_tensors(&tensors, &mut other, path).unwrap();
    assert_eq!(actor, other);
    assert_eq!(bytes, safetensors::to_bytes(&mut other, &meta));
    // Header length is a multiple of 8 and the JSON names every tensor.
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    assert_eq!(n % 8, 0);
    let header = std::str::from_utf8(&bytes[8..8 + n]).unwrap();
    assert!(header.contains("\"mean.2.weight\"") && header.contains("\"__metadata__\""));

    let err = safetensors::parse(&bytes[..bytes.len() - 4], path).unwrap_err();
    assert!(
        err.to_string().contains("not a valid safetensors file"),
        "{err}"
    );
    let mut critic = Critic::paper(14, 4, &mut rng);
    let err = safetensors::load_tensors(&tensors, &mut critic, path).unwrap_err();
    assert!(
        err.to_string().contains("tensor `obs.0.weight` is missing"),
        "{err}"
    );
    assert!(safetensors::parse(&[1, 2, 3], path).is_err());
}

#[test]
fn polyak_averaging_has_the_bits_of_the_scalar_formula_with_its_flush() {
    // θ_t ← flushed(τ·θ + (1 − τ)·θ_t) element by element, tiny results zeroed with their
    // sign, at whatever vector width the CPU runs it.
    let mut rng = Stream::new(9, "test-polyak");
    let mut source = Critic::paper(14, 4, &mut rng);
    let mut target = Critic::paper(14, 4, &mut rng);
    // A tiny weight whose average flushes, a zero of each sign and a NaN.
    let Layer::Linear(l) = &mut target.head.layers[1] else {
        unreachable!()
    };
    l.weight.value.data[..4].copy_from_slice(&[1e-25, -0.0, 0.0, f32::NAN]);
    let Layer::Linear(l) = &mut source.head.layers[1] else {
        unreachable!()
    };
    l.weight.value.data[..4].copy_from_slice(&[-3e-22, -0.0, 0.0, 1.0]);
    let tau = 1e-3f32;
    let want: Vec<(String, Vec<u32>)> = target
        .params()
        .into_iter()
        .zip(source.params())
        .map(|((name, t), (_, s))| {
            let bits = t.value.data.iter().zip(&s.value.data);
            let bits = bits.map(|(&t, &s)| flushed(tau * s + (1.0 - tau) * t).to_bits());
            (name, bits.collect())
        })
        .collect();
    let head = &want.iter().find(|(n, _)| n == "head.1.weight").unwrap().1;
    // The tiny average flushed to −0, the zeros kept, the NaN kept.
    assert_eq!(head[..3], [(-0.0f32).to_bits(), (-0.0f32).to_bits(), 0]);
    assert!(f32::from_bits(head[3]).is_nan());
    use crate::tensor::wide::{cap_width, Width};
    for cap in [Width::Avx512, Width::Avx2, Width::Baseline] {
        let mut averaged = target.clone();
        cap_width(cap, || {
            super::actor_critic::polyak(&mut averaged, &mut source, tau)
        });
        let got: Vec<(String, Vec<u32>)> = averaged
            .params()
            .into_iter()
            .map(|(n, p)| (n, p.value.data.iter().map(|v| v.to_bits()).collect()))
            .collect();
        assert_eq!(got, want, "at most {cap:?}");
    }
}

#[test]
fn set_gradients_have_the_bits_of_zeroing_then_adding() {
    // One layer whose weight gradient underflows to −0 (1e-30 · −1e-30 rounds to −0): zeroing
    // then adding makes it 0 + (−0) = +0, and Set must store +0 too.
    let mut rng = Stream::new(10, "test-set-grads");
    let mut layer = Linear::new(1, 2, &mut rng);
    let (x, dy) = (m(1, 1, &[1e-30]), m(1, 2, &[-1e-30, -0.0]));
    assert_eq!(x.t_matmul(&dy).data[0].to_bits(), (-0.0f32).to_bits());
    let bits = |l: &Linear| {
        let d = l.weight.d.data.iter().chain(&l.bias.d.data);
        d.map(|v| v.to_bits()).collect::<Vec<u32>>()
    };
    let mut added = layer.clone();
    added.weight.d.data.fill(0.0);
    added.bias.d.data.fill(0.0);
    added.param_gradients(&dy, &x, Store::Add);
    layer.weight.d.data.fill(f32::NAN);
    layer.bias.d.data.fill(-7.0);
    layer.param_gradients(&dy, &x, Store::Set);
    assert_eq!(bits(&layer), bits(&added));
    assert_eq!(layer.weight.d.data[0].to_bits(), 0, "+0");

    // The SAC networks, whatever their buffers held, on one and two threads, with products
    // and column sums large enough to split (520 rows × 128 columns ≥ 65 536 elements).
    let rows = 520;
    let (obs, act) = (random(rows, 14, &mut rng), random(rows, 4, &mut rng));
    let garbage = |m: &mut dyn Module| {
        for (i, (_, p)) in m.params().into_iter().enumerate() {
            p.d.data.fill(if i % 2 == 0 { f32::NAN } else { -3.5 });
        }
    };
    let critics = [Join::Concat, Join::Add].map(|j| Critic::new(14, 4, j, &mut rng));
    let actor = Actor::paper(14, 4, &mut rng);
    let (d_action, d_logp) = (random(rows, 4, &mut rng), random(rows, 1, &mut rng).data);
    let _lock = crate::tensor::pool::SETTING_LOCK.lock();
    for threads in [1, 2] {
        crate::tensor::pool::set_threads(threads);
        for critic in &critics {
            let (q, cache) = critic.forward(&obs, &act);
            let dq = q.map(|v| v / rows as f32);
            let mut added = critic.clone();
            zero_grad(&mut added);
            added.param_gradients(&dq, &cache, Store::Add);
            let mut set = critic.clone();
            garbage(&mut set);
            set.param_gradients(&dq, &cache, Store::Set);
            assert_eq!(
                grad_bits(&mut set),
                grad_bits(&mut added),
                "{:?}",
                critic.join
            );
        }
        let (_, cache) = actor.forward(&obs, &mut Stream::new(2, "policy"));
        let mut added = actor.clone();
        zero_grad(&mut added);
        added.param_gradients(&d_action, &d_logp, &cache, Store::Add);
        let mut set = actor.clone();
        garbage(&mut set);
        set.param_gradients(&d_action, &d_logp, &cache, Store::Set);
        assert_eq!(grad_bits(&mut set), grad_bits(&mut added), "actor");
    }
    crate::tensor::pool::set_threads(0);
}

#[test]
fn parameters_without_names_come_in_the_named_order() {
    // The optimiser's moments and the saved files pair parameters by position.
    let mut rng = Stream::new(11, "test-param-refs");
    let same = |m: &mut dyn Module| {
        let named: Vec<*const Param> = m.params().into_iter().map(|(_, p)| &*p as _).collect();
        let bare: Vec<*const Param> = m.param_refs().into_iter().map(|p| &*p as _).collect();
        assert!(!named.is_empty());
        assert_eq!(named, bare);
    };
    same(&mut Critic::new(14, 4, Join::Concat, &mut rng));
    same(&mut Critic::new(14, 4, Join::Add, &mut rng));
    same(&mut Actor::paper(14, 4, &mut rng));
    same(&mut Lstm::new(6, 5, true, &mut rng));
}
