//! Tests of the Gaussian policy head: its log-probability and gradients against finite
//! differences and a hand computation, its normal draws on one and two threads, and each
//! element's bits against the scalar formula with libm at every vector width.

use super::*;
#[test]
fn the_gaussian_head_has_the_bits_of_n_normal_draws_on_one_and_two_threads() {
    // Above both thresholds (the head's rows, the normals' transforms), an odd row count.
    let (rows, cols) = (1101, 4);
    assert!(rows * cols >= gaussian::PARALLEL_ELEMENTS);
    let mut rng = Stream::new(8, "test-head-threads");
    let (mean, s) = (random(rows, cols, &mut rng), random(rows, cols, &mut rng));
    // The head's ε are n calls of Stream::normal, each rounded to f32.
    let mut draws = Stream::new(3, "policy");
    let want: Vec<u32> = (0..rows * cols)
        .map(|_| (draws.normal() as f32).to_bits())
        .collect();
    let _lock = crate::tensor::pool::SETTING_LOCK.lock();
    let run = |threads: usize| {
        crate::tensor::pool::set_threads(threads);
        let mut eps = Stream::new(3, "policy");
        let (out, cache) = gaussian::sample(&mean, &s, StdParam::Softplus, Some(&mut eps));
        crate::tensor::pool::set_threads(0);
        let mut all = out.action.data.clone();
        all.extend(&out.logp);
        all.extend(&cache.eps().data);
        all.iter().map(|v| v.to_bits()).collect::<Vec<u32>>()
    };
    let one = run(1);
    assert_eq!(one, run(2));
    assert_eq!(&one[one.len() - rows * cols..], &want[..]);
}

#[test]
fn gaussian_head_log_probability_and_its_gradients() {
    let mut rng = Stream::new(5, "test-head");
    let mean = random(3, 4, &mut rng);
    let s = random(3, 4, &mut rng);
    let (wa, wl) = (weights(12, 6), weights(3, 7));
    for param in [StdParam::Softplus, StdParam::LogStd] {
        let loss = |mean: &Matrix, s: &Matrix| {
            let mut eps = Stream::new(3, "policy");
            let (out, _) = gaussian::sample(mean, s, param, Some(&mut eps));
            sample_loss(&out, &wa, &wl)
        };
        let mut eps = Stream::new(3, "policy");
        let (out, cache) = gaussian::sample(&mean, &s, param, Some(&mut eps));
        let d_logp: Vec<f32> = wl.iter().map(|&w| w as f32).collect();
        let (d_mean, d_s) = gaussian::backward(&weighted_grad(&out.action, &wa), &d_logp, &cache);
        check_input(&mean, &d_mean, &|m| loss(m, &s), 1e-3, "d mean");
        check_input(&s, &d_s, &|v| loss(&mean, v), 1e-3, "d s");
        assert!(out.action.data.iter().all(|a| (0.0..=1.0).contains(a)));
    }
    // Hand computation of log π at μ = 0, σ = softplus(0) = ln 2, ε = 0 (evaluation):
    // a = 0, log π = −ln(ln 2) − ln(2π)/2 − ln(1 + 1e-6) per dimension.
    let (out, _) = gaussian::sample(
        &Matrix::zeros(1, 2),
        &Matrix::zeros(1, 2),
        StdParam::Softplus,
        None,
    );
    let want =
        2.0 * (-(2f64.ln()).ln() - 0.5 * (2.0 * std::f64::consts::PI).ln() - (1.0f64 + 1e-6).ln());
    assert!(
        (out.logp[0] as f64 - want).abs() < 1e-5,
        "{} vs {want}",
        out.logp[0]
    );
    assert_eq!(out.action.data, vec![0.5, 0.5]);
}

#[test]
fn the_gaussian_head_has_the_bits_of_its_scalar_formula_at_every_width() {
    // σ, tanh, the logarithms and the gradients run in vectors (tensor::lanes); each element
    // must give the bits of the scalar formula with libm, log π summed left to right, for
    // both σ heads, over means and std parameters from tiny to past every threshold.
    let mut rng = Stream::new(12, "test-head-scalar");
    let (rows, cols) = (37, 4);
    let spread = |rng: &mut Stream| {
        let scale = [1e-30, 1e-3, 0.3, 1.0, 5.0, 30.0, 120.0][rng.below(7) as usize];
        (rng.normal() * scale) as f32
    };
    let mean = Matrix::from_vec(
        rows,
        cols,
        (0..rows * cols).map(|_| spread(&mut rng)).collect(),
    );
    let s = Matrix::from_vec(
        rows,
        cols,
        (0..rows * cols).map(|_| spread(&mut rng)).collect(),
    );
    let d_action = random(rows, cols, &mut rng);
    let d_logp = random(rows, 1, &mut rng).data;
    let half_ln_2pi = 0.5 * libm::logf(2.0 * std::f32::consts::PI);
    for param in [StdParam::Softplus, StdParam::LogStd] {
        let mut eps = Stream::new(3, "policy");
        let e: Vec<f32> = (0..rows * cols).map(|_| eps.normal() as f32).collect();
        let (mut action, mut logp, mut d_mean, mut d_s) = (vec![], vec![], vec![], vec![]);
        for (r, &dl) in d_logp.iter().enumerate() {
            let mut sum = 0.0f32;
            for c in 0..cols {
                let i = r * cols + c;
                let sg = match param {
                    StdParam::Softplus => crate::tensor::softplus(s.data[i]),
                    StdParam::LogStd => libm::expf(s.data[i]),
                };
                let a = libm::tanhf(mean.data[i] + sg * e[i]);
                // The backward for dL/da = d_action, dL/dlog π = d_logp (as gaussian::backward).
                let one_minus = 1.0 - a * a;
                let da = 0.5 * d_action.data[i];
                let du = da * one_minus + dl * 2.0 * a * one_minus / (one_minus + 1e-6);
                let ds = match param {
                    StdParam::Softplus => crate::tensor::softplus_grad(s.data[i]),
                    StdParam::LogStd => sg,
                };
                d_mean.push(du.to_bits());
                d_s.push(((du * e[i] - dl / sg) * ds).to_bits());
                sum += -0.5 * e[i] * e[i]
                    - libm::logf(sg)
                    - half_ln_2pi
                    - libm::logf(1.0 - a * a + 1e-6);
                action.push((0.5 * (a + 1.0)).to_bits());
            }
            logp.push(sum.to_bits());
        }
        use crate::tensor::wide::{cap_width, Width};
        for cap in [Width::Avx512, Width::Avx2, Width::Baseline] {
            let mut eps = Stream::new(3, "policy");
            let ((out, cache), (dm, ds)) = cap_width(cap, || {
                let (out, cache) = gaussian::sample(&mean, &s, param, Some(&mut eps));
                let grads = gaussian::backward(&d_action, &d_logp, &cache);
                ((out, cache), grads)
            });
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
            assert_eq!(bits(&cache.eps().data), bits(&e));
            assert_eq!(bits(&out.action.data), action, "{param:?} at most {cap:?}");
            assert_eq!(bits(&out.logp), logp, "{param:?} at most {cap:?}");
            assert_eq!(bits(&dm.data), d_mean, "{param:?} at most {cap:?}");
            assert_eq!(bits(&ds.data), d_s, "{param:?} at most {cap:?}");
        }
    }
}
