//! SAC's policy head: a diagonal Gaussian with reparameterised sampling, tanh squashing and the
//! log-probability with its tanh correction, and its gradients with respect to the mean and the
//! standard-deviation parameter.
//!
//! u = μ + σ·ε (ε ~ N(0, I) from the caller's stream; ε = 0 in evaluation), a = tanh(u) ∈ (−1, 1),
//! and the action handed to the environment is (a + 1)/2 ∈ (0, 1) [P] §4.1.
//! log π(a) = Σ_i [−ε_i²/2 − ln σ_i − ln(2π)/2 − ln(1 − a_i² + 10⁻⁶)], the density of a (the
//! convention of Stable-Baselines3; the constant of the [0, 1] rescaling is left out).

use crate::rng::Stream;
use crate::tensor::Matrix;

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
/// and the rows' σ, tanh and log π, each its own — splits over the pool's threads (measured
/// when a normal took libm's scalar log and cos, about 20 ns). The same bits either way.
pub const PARALLEL_ELEMENTS: usize = 4096;

/// `n` calls of [`Stream::normal`], each rounded to f32: the uniforms drawn in the stream's
/// order, then their transforms in vectors ([`crate::tensor::lanes::double::box_muller`]:
/// the same bits), split over the pool from [`PARALLEL_ELEMENTS`] on.
fn normals(rng: &mut Stream, n: usize) -> Vec<f32> {
    let (mut u1, mut u2) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for _ in 0..n {
        let (a, b) = rng.box_muller_uniforms();
        u1.push(a);
        u2.push(b);
    }
    let mut out = vec![0.0f32; n];
    let parts = crate::tensor::pool::threads();
    if n < PARALLEL_ELEMENTS || parts < 2 {
        box_muller_pass(&u1, &u2, &mut out);
        return out;
    }
    let chunk = n.div_ceil(parts);
    crate::tensor::pool::for_chunks(&mut out, chunk, parts, |i, part| {
        box_muller_pass(&u1[i * chunk..], &u2[i * chunk..], part);
    });
    out
}

crate::tensor::wide::widest! {
    /// Box–Muller's normal of each pair (u1, u2), rounded to f32, at the CPU's widest vectors.
    fn box_muller_pass(u1: &[f64], u2: &[f64], out: &mut [f32]) = box_muller_body
}

#[inline(always)]
fn box_muller_body(u1: &[f64], u2: &[f64], out: &mut [f32]) {
    let n = out.len();
    let (u1, u2) = (&u1[..n], &u2[..n]);
    for i in 0..n {
        out[i] = crate::tensor::lanes::double::box_muller(u1[i], u2[i]) as f32;
    }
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
    /// left to right, and the action (a + 1)/2. The element work runs in vectors
    /// ([`crate::tensor::lanes`]: libm's bits), the sums by rows.
    fn fill(&self, first: usize, out: RowsOut) {
        let (from, n) = (first * self.cols, out.sigma.len());
        let (mean, s, eps) = (
            &self.mean[from..from + n],
            &self.s[from..from + n],
            &self.eps[from..from + n],
        );
        match self.param {
            StdParam::Softplus => softplus_pass(s, out.sigma),
            StdParam::LogStd => exp_pass(s, out.sigma),
        }
        let half_ln_2pi = 0.5 * libm::logf(2.0 * std::f32::consts::PI);
        let mut terms = vec![0.0f32; n];
        let elements = Elements {
            mean,
            eps,
            sigma: out.sigma,
            half_ln_2pi,
        };
        elements_pass(elements, out.squashed, out.action, &mut terms);
        for (logp, row) in out.logp.iter_mut().zip(terms.chunks_exact(self.cols)) {
            let mut sum = 0.0f32;
            for &t in row {
                sum += t;
            }
            *logp = sum;
        }
    }
}

/// The inputs of one stretch of [`elements_pass`].
struct Elements<'a> {
    mean: &'a [f32],
    eps: &'a [f32],
    sigma: &'a [f32],
    half_ln_2pi: f32,
}

crate::tensor::wide::widest! {
    /// σ = softplus(s) for each element, at the CPU's widest vectors.
    fn softplus_pass(s: &[f32], sigma: &mut [f32]) = softplus_body
}

#[inline(always)]
fn softplus_body(s: &[f32], sigma: &mut [f32]) {
    for (o, &v) in sigma.iter_mut().zip(s) {
        *o = crate::tensor::lanes::softplus(v);
    }
}

crate::tensor::wide::widest! {
    /// σ = eˢ for each element, at the CPU's widest vectors.
    fn exp_pass(s: &[f32], sigma: &mut [f32]) = exp_body
}

#[inline(always)]
fn exp_body(s: &[f32], sigma: &mut [f32]) {
    for (o, &v) in sigma.iter_mut().zip(s) {
        *o = crate::tensor::lanes::expf(v);
    }
}

crate::tensor::wide::widest! {
    /// For each element a = tanh(μ + σ·ε), the action (a + 1)/2 and its term of log π,
    /// −ε²/2 − ln σ − ln(2π)/2 − ln(1 − a² + 10⁻⁶), at the CPU's widest vectors.
    fn elements_pass(x: Elements, squashed: &mut [f32], action: &mut [f32], terms: &mut [f32]) = elements_body
}

#[inline(always)]
fn elements_body(x: Elements, squashed: &mut [f32], action: &mut [f32], terms: &mut [f32]) {
    use crate::tensor::lanes::{logf, tanhf};
    let n = terms.len();
    let (mean, eps, sigma) = (&x.mean[..n], &x.eps[..n], &x.sigma[..n]);
    let (squashed, action) = (&mut squashed[..n], &mut action[..n]);
    for i in 0..n {
        let (e, sg) = (eps[i], sigma[i]);
        let a = tanhf(mean[i] + sg * e);
        terms[i] = -0.5 * e * e - logf(sg) - x.half_ln_2pi - logf(1.0 - a * a + TANH_EPS);
        squashed[i] = a;
        action[i] = 0.5 * (a + 1.0);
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
    // Each element's dL/dlog π (its row's), then the element work in vectors.
    let dl: Vec<f32> = d_logp
        .iter()
        .flat_map(|&d| std::iter::repeat_n(d, cols))
        .collect();
    let x = HeadGrads {
        squashed: &cache.squashed.data,
        sigma: &cache.sigma.data,
        eps: &cache.eps.data,
        s: &cache.s.data,
        d_action: &d_action.data,
        dl: &dl,
        softplus: cache.param == StdParam::Softplus,
    };
    backward_pass(x, &mut d_mean.data, &mut d_s.data);
    (d_mean, d_s)
}

/// The inputs of [`backward_pass`], one value an element.
struct HeadGrads<'a> {
    squashed: &'a [f32],
    sigma: &'a [f32],
    eps: &'a [f32],
    s: &'a [f32],
    d_action: &'a [f32],
    dl: &'a [f32],
    /// σ = softplus(s) (dσ/ds the sigmoid), else σ = eˢ (dσ/ds = σ).
    softplus: bool,
}

crate::tensor::wide::widest! {
    /// [`backward`]'s element work at the CPU's widest vectors.
    fn backward_pass(x: HeadGrads, d_mean: &mut [f32], d_s: &mut [f32]) = backward_body
}

#[inline(always)]
fn backward_body(x: HeadGrads, d_mean: &mut [f32], d_s: &mut [f32]) {
    let n = d_mean.len();
    let (squashed, sigma, eps, s) = (&x.squashed[..n], &x.sigma[..n], &x.eps[..n], &x.s[..n]);
    let (d_action, dl, d_s) = (&x.d_action[..n], &x.dl[..n], &mut d_s[..n]);
    for i in 0..n {
        let (a, dl) = (squashed[i], dl[i]);
        let one_minus = 1.0 - a * a;
        let da = 0.5 * d_action[i];
        let du = da * one_minus + dl * 2.0 * a * one_minus / (one_minus + TANH_EPS);
        let sigma = sigma[i];
        let dsigma = du * eps[i] - dl / sigma;
        let ds = if x.softplus {
            crate::tensor::lanes::softplus_grad(s[i])
        } else {
            sigma
        };
        d_mean[i] = du;
        d_s[i] = dsigma * ds;
    }
}
