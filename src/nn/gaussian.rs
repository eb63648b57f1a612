//! SAC's policy head: a diagonal Gaussian with reparameterised sampling, tanh squashing and the
//! log-probability with its tanh correction, and its gradients with respect to the mean and the
//! standard-deviation parameter.
//!
//! u = μ + σ·ε (ε ~ N(0, I) from the caller's stream; ε = 0 in evaluation), a = tanh(u) ∈ (−1, 1),
//! and the action handed to the environment is (a + 1)/2 ∈ (0, 1) [P] §4.1.
//! log π(a) = Σ_i [−ε_i²/2 − ln σ_i − ln(2π)/2 − ln(1 − a_i² + 10⁻⁶)], the density of a (the
//! convention of Stable-Baselines3; the constant of the [0, 1] rescaling is left out).

use crate::rng::Stream;
use crate::tensor::{softplus, softplus_grad, Matrix};

/// The tanh correction's ε, as Stable-Baselines3.
const TANH_EPS: f32 = 1e-6;

/// How the network's second output becomes σ.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StdParam {
    /// σ = softplus(s) — the paper's actor [P, S].
    Softplus,
    /// σ = exp(s) — the usual log-std head.
    LogStd,
}

impl StdParam {
    fn sigma(self, s: f32) -> f32 {
        match self {
            StdParam::Softplus => softplus(s),
            StdParam::LogStd => libm::expf(s),
        }
    }

    fn dsigma(self, s: f32, sigma: f32) -> f32 {
        match self {
            StdParam::Softplus => softplus_grad(s),
            StdParam::LogStd => sigma,
        }
    }
}

/// A sampled batch of actions.
#[derive(Debug, Clone)]
pub struct Sample {
    /// Actions in [0, 1], batch × dim.
    pub action: Matrix,
    /// log π of each row's squashed action.
    pub logp: Vec<f32>,
}

/// What the backward pass needs.
#[derive(Debug, Clone)]
pub struct HeadCache {
    eps: Matrix,
    sigma: Matrix,
    squashed: Matrix,
    s: Matrix,
    param: StdParam,
}

/// Samples actions for `mean` and std parameter `s` (batch × dim each). `rng = None` gives the
/// deterministic action tanh(μ).
pub fn sample(
    mean: &Matrix,
    s: &Matrix,
    param: StdParam,
    rng: Option<&mut Stream>,
) -> (Sample, HeadCache) {
    assert_eq!((mean.rows, mean.cols), (s.rows, s.cols), "head shapes");
    let eps = match rng {
        Some(rng) => Matrix::from_vec(
            mean.rows,
            mean.cols,
            (0..mean.data.len()).map(|_| rng.normal() as f32).collect(),
        ),
        None => Matrix::zeros(mean.rows, mean.cols),
    };
    let sigma = s.map(|v| param.sigma(v));
    let u = mean.zip(&sigma.zip(&eps, |sg, e| sg * e), |m, se| m + se);
    let squashed = u.map(libm::tanhf);
    let half_ln_2pi = 0.5 * libm::logf(2.0 * std::f32::consts::PI);
    let mut logp = Vec::with_capacity(mean.rows);
    for r in 0..mean.rows {
        let mut sum = 0.0f32;
        for c in 0..mean.cols {
            let i = r * mean.cols + c;
            let (e, sg, a) = (eps.data[i], sigma.data[i], squashed.data[i]);
            sum += -0.5 * e * e - libm::logf(sg) - half_ln_2pi - libm::logf(1.0 - a * a + TANH_EPS);
        }
        logp.push(sum);
    }
    let action = squashed.map(|a| 0.5 * (a + 1.0));
    (
        Sample { action, logp },
        HeadCache {
            eps,
            sigma,
            squashed,
            s: s.clone(),
            param,
        },
    )
}

/// Gradients (d mean, d s) of a loss with gradient `d_action` (batch × dim, with respect to
/// the [0, 1] action) and `d_logp` (one per row), ε held fixed (reparameterisation):
/// dL/du = dL/da·(1 − a²) + dL/dlogπ·2a(1 − a²)/(1 − a² + 10⁻⁶), dL/dμ = dL/du,
/// dL/dσ = dL/du·ε − dL/dlogπ/σ, dL/ds = dL/dσ·dσ/ds.
pub fn backward(d_action: &Matrix, d_logp: &[f32], cache: &HeadCache) -> (Matrix, Matrix) {
    let (rows, cols) = (cache.eps.rows, cache.eps.cols);
    assert_eq!(
        (d_action.rows, d_action.cols),
        (rows, cols),
        "d_action shape"
    );
    assert_eq!(d_logp.len(), rows, "d_logp length");
    let mut d_mean = Matrix::zeros(rows, cols);
    let mut d_s = Matrix::zeros(rows, cols);
    for (r, &dl) in d_logp.iter().enumerate() {
        for c in 0..cols {
            let i = r * cols + c;
            let a = cache.squashed.data[i];
            let one_minus = 1.0 - a * a;
            let da = 0.5 * d_action.data[i];
            let du = da * one_minus + dl * 2.0 * a * one_minus / (one_minus + TANH_EPS);
            let sigma = cache.sigma.data[i];
            let dsigma = du * cache.eps.data[i] - dl / sigma;
            d_mean.data[i] = du;
            d_s.data[i] = dsigma * cache.param.dsigma(cache.s.data[i], sigma);
        }
    }
    (d_mean, d_s)
}
