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

impl HeadCache {
    /// The ε drawn for this sample (zeros in evaluation).
    pub fn eps(&self) -> &Matrix {
        &self.eps
    }
}

/// Elements (rows × columns) from which [`sample`]'s element work — the normals' transforms
/// and the rows' σ, tanh and log π, each its own — splits over the pool's threads (a normal
/// alone is about 20 ns: 4096 of them are worth a wake-up). The same bits either way.
pub const PARALLEL_ELEMENTS: usize = 4096;

/// `n` calls of [`Stream::normal`], each rounded to f32; from [`PARALLEL_ELEMENTS`] on, with
/// more than one thread, the uniforms drawn on this thread in the stream's order and their
/// transforms split over the pool.
fn normals(rng: &mut Stream, n: usize) -> Vec<f32> {
    let parts = crate::tensor::pool::threads();
    if n < PARALLEL_ELEMENTS || parts < 2 {
        return (0..n).map(|_| rng.normal() as f32).collect();
    }
    let draws: Vec<(f64, f64)> = (0..n).map(|_| rng.box_muller_uniforms()).collect();
    let mut out = vec![0.0f32; n];
    let chunk = n.div_ceil(parts);
    crate::tensor::pool::for_chunks(&mut out, chunk, parts, |i, part| {
        for (o, &(u1, u2)) in part.iter_mut().zip(&draws[i * chunk..]) {
            *o = crate::rng::box_muller(u1, u2) as f32;
        }
    });
    out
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
    let (rows, cols, n) = (mean.rows, mean.cols, mean.data.len());
    let eps = match rng {
        Some(rng) => Matrix::from_vec(rows, cols, normals(rng, n)),
        None => Matrix::zeros(rows, cols),
    };
    let head = Rows {
        mean: &mean.data,
        s: &s.data,
        eps: &eps.data,
        cols,
        param,
    };
    let (mut sigma, mut squashed, mut action) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    let mut logp = vec![0.0; rows];
    let out = RowsOut {
        sigma: &mut sigma,
        squashed: &mut squashed,
        action: &mut action,
        logp: &mut logp,
    };
    if n >= PARALLEL_ELEMENTS && rows >= 2 && crate::tensor::pool::threads() >= 2 {
        let half = rows / 2;
        let (top, bottom) = out.split_at(half, cols);
        crate::tensor::pool::join(|| head.fill(0, top), || head.fill(half, bottom));
    } else {
        head.fill(0, out);
    }
    let matrix = |data| Matrix::from_vec(rows, cols, data);
    (
        Sample {
            action: matrix(action),
            logp,
        },
        HeadCache {
            eps,
            sigma: matrix(sigma),
            squashed: matrix(squashed),
            s: s.clone(),
            param,
        },
    )
}

/// The inputs of [`sample`]'s element work, row-major with `cols` columns.
struct Rows<'a> {
    mean: &'a [f32],
    s: &'a [f32],
    eps: &'a [f32],
    cols: usize,
    param: StdParam,
}

/// Rows of [`sample`]'s outputs: σ, tanh(u), the [0, 1] action (row-major) and log π (one a row).
struct RowsOut<'a> {
    sigma: &'a mut [f32],
    squashed: &'a mut [f32],
    action: &'a mut [f32],
    logp: &'a mut [f32],
}

impl<'a> RowsOut<'a> {
    /// The first `rows` rows and the rest.
    fn split_at(self, rows: usize, cols: usize) -> (RowsOut<'a>, RowsOut<'a>) {
        let at = rows * cols;
        let (s1, s2) = self.sigma.split_at_mut(at);
        let (q1, q2) = self.squashed.split_at_mut(at);
        let (a1, a2) = self.action.split_at_mut(at);
        let (l1, l2) = self.logp.split_at_mut(rows);
        (
            RowsOut {
                sigma: s1,
                squashed: q1,
                action: a1,
                logp: l1,
            },
            RowsOut {
                sigma: s2,
                squashed: q2,
                action: a2,
                logp: l2,
            },
        )
    }
}

impl Rows<'_> {
    /// Fills `out`, which holds rows `first`.. of the outputs: σ = σ(s), u = μ + σ·ε,
    /// a = tanh(u), log π = Σ_i [−ε_i²/2 − ln σ_i − ln(2π)/2 − ln(1 − a_i² + 10⁻⁶)] added
    /// left to right, and the action (a + 1)/2.
    fn fill(&self, first: usize, out: RowsOut) {
        let half_ln_2pi = 0.5 * libm::logf(2.0 * std::f32::consts::PI);
        for (r, logp) in out.logp.iter_mut().enumerate() {
            let mut sum = 0.0f32;
            for c in 0..self.cols {
                let (o, i) = (r * self.cols + c, (first + r) * self.cols + c);
                let (e, sg) = (self.eps[i], self.param.sigma(self.s[i]));
                let a = libm::tanhf(self.mean[i] + sg * e);
                sum += -0.5 * e * e
                    - libm::logf(sg)
                    - half_ln_2pi
                    - libm::logf(1.0 - a * a + TANH_EPS);
                out.sigma[o] = sg;
                out.squashed[o] = a;
                out.action[o] = 0.5 * (a + 1.0);
            }
            *logp = sum;
        }
    }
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
