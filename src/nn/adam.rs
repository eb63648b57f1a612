//! Adam with PyTorch's semantics and defaults (`torch.optim.Adam`: lr 1e-3, betas (0.9, 0.999),
//! eps 1e-8, L2 `weight_decay` added to the gradient, not decoupled), and PyTorch's
//! `clip_grad_norm_`.
//!
//! The update follows PyTorch's single-tensor code line by line (f32 tensors, Python-float
//! scalars): g ← g + wd·p; m ← m + (1 − β₁)(g − m) (`lerp_`); v ← β₂v + (1 − β₂)g²;
//! step_size = lr/(1 − β₁ᵗ); denom = √v/√(1 − β₂ᵗ) + eps; p ← p − step_size·m/denom.

use super::Param;

#[cfg(target_arch = "x86_64")]
mod x86;

/// Optimiser settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// L2 regularisation (the thesis code uses 2e-4 for critics, 1e-5 for actors [S]).
    pub weight_decay: f64,
}

impl Default for AdamConfig {
    fn default() -> AdamConfig {
        AdamConfig {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.0,
        }
    }
}

/// Adam's state for one list of parameters (always passed in the same order).
#[derive(Debug, Clone, PartialEq)]
pub struct Adam {
    pub config: AdamConfig,
    pub steps: u64,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
}

impl Adam {
    pub fn new(config: AdamConfig) -> Adam {
        Adam {
            config,
            steps: 0,
            m: Vec::new(),
            v: Vec::new(),
        }
    }

    /// The first and second moments of every parameter, in order (empty before the first step).
    pub fn moments(&self) -> impl Iterator<Item = (&[f32], &[f32])> {
        self.m
            .iter()
            .zip(&self.v)
            .map(|(m, v)| (m.as_slice(), v.as_slice()))
    }

    /// Restores a saved state: the step count and each parameter's (m, v).
    pub fn set_state(&mut self, steps: u64, moments: Vec<(Vec<f32>, Vec<f32>)>) {
        self.steps = steps;
        (self.m, self.v) = moments.into_iter().unzip();
    }

    /// One update of every parameter from its `d` buffer.
    pub fn step(&mut self, params: &mut [&mut Param]) {
        self.step_with(params, false);
    }

    /// [`Adam::step`], then, in the same pass, every weight below 2⁻⁶⁴ set to zero (as
    /// [`super::flush_tiny`]) and so are the moments of parameters whose gradient has stayed
    /// zero: first moments below 2⁻⁶⁴ (their step, at most lr·2⁻⁶⁴/eps ≈ 5e-12·lr, is
    /// negligible) and subnormal second moments.
    pub fn step_flushed(&mut self, params: &mut [&mut Param]) {
        self.step_with(params, true);
    }

    fn step_with(&mut self, params: &mut [&mut Param], flush: bool) {
        if self.m.is_empty() {
            self.m = params
                .iter()
                .map(|p| vec![0.0; p.value.data.len()])
                .collect();
            self.v = self.m.clone();
        }
        assert_eq!(self.m.len(), params.len(), "same parameters every step");
        self.steps += 1;
        let c = self.config;
        let t = self.steps as f64;
        // Python floats (f64), as PyTorch computes them, then used as f32 scalars; `libm::pow`
        // so the powers do not depend on the platform.
        let bias1 = 1.0 - libm::pow(c.beta1, t);
        let bias2 = 1.0 - libm::pow(c.beta2, t);
        let step_size = (c.lr / bias1) as f32;
        let k = Scalars {
            b1: (1.0 - c.beta1) as f32,
            b2: c.beta2 as f32,
            one_minus_b2: (1.0 - c.beta2) as f32,
            bias2_sqrt: bias2.sqrt() as f32,
            step_size,
            eps: c.eps as f32,
        };
        let wd = c.weight_decay as f32;
        let mut work: Vec<(&mut Param, &mut Vec<f32>, &mut Vec<f32>)> = params
            .iter_mut()
            .zip(&mut self.m)
            .zip(&mut self.v)
            .map(|((p, m), v)| {
                assert_eq!(
                    m.len(),
                    p.value.data.len(),
                    "same parameter sizes every step"
                );
                (&mut **p, m, v)
            })
            .collect();
        let run = |part: &mut [(&mut Param, &mut Vec<f32>, &mut Vec<f32>)]| {
            for (p, m, v) in part {
                let lanes = Lanes {
                    w: &mut p.value.data,
                    g: &p.d.data,
                    m,
                    v,
                };
                k.update(lanes, wd, flush);
            }
        };
        // Two halves of about equal size, on two threads when there are two (every element's
        // update is its own: the same bits either way).
        let sizes: Vec<usize> = work.iter().map(|(p, ..)| p.value.data.len()).collect();
        let (a, b) = work.split_at_mut(halfway(&sizes));
        if sizes.iter().sum::<usize>() >= PARALLEL_ELEMENTS {
            crate::tensor::pool::join(|| run(a), || run(b));
        } else {
            run(a);
            run(b);
        }
    }
}

/// Parameters below which an Adam step or a gradient norm runs on one thread (a wake-up
/// costs more).
const PARALLEL_ELEMENTS: usize = 1 << 15;

/// Where to split a list of pieces of these sizes into two halves of about equal total: the
/// most pieces whose sizes sum to at most half, at least one (when there is one).
fn halfway(sizes: &[usize]) -> usize {
    let total: usize = sizes.iter().sum();
    let (mut mid, mut before) = (0, 0);
    while mid < sizes.len() && 2 * (before + sizes[mid]) <= total {
        before += sizes[mid];
        mid += 1;
    }
    mid.max(1).min(sizes.len())
}

/// One parameter's values, gradient and moments, element by element.
struct Lanes<'a> {
    w: &'a mut [f32],
    g: &'a [f32],
    m: &'a mut [f32],
    v: &'a mut [f32],
}

impl Scalars {
    /// One parameter's pass: the widest vectors the CPU has over as many elements as fill
    /// them ([`x86`]), the scalar loop over the rest (the same IEEE operations: the same bits).
    fn update(&self, x: Lanes, wd: f32, flush: bool) {
        let mut x = x;
        #[cfg(target_arch = "x86_64")]
        let done = x86::update(self, &mut x, wd, flush);
        #[cfg(not(target_arch = "x86_64"))]
        let done = 0;
        let rest = Lanes {
            w: &mut x.w[done..],
            g: &x.g[done..],
            m: &mut x.m[done..],
            v: &mut x.v[done..],
        };
        self.update_lanes(rest, wd, flush);
    }

    /// Without bounds checks and with the weight-decay and flush branches outside the loop,
    /// so that it vectorises. The operations and their order are the scalar formula's (IEEE
    /// square root and division are exact in every lane; nothing is fused): same bits.
    #[inline(always)]
    fn update_lanes(&self, x: Lanes, wd: f32, flush: bool) {
        let lanes =
            x.w.iter_mut()
                .zip(x.g)
                .zip(x.m.iter_mut().zip(x.v.iter_mut()));
        match (wd != 0.0, flush) {
            (true, true) => {
                for ((w, &g), (m, v)) in lanes {
                    self.apply(w, g + wd * *w, m, v);
                    flush_all(w, m, v);
                }
            }
            (true, false) => {
                for ((w, &g), (m, v)) in lanes {
                    self.apply(w, g + wd * *w, m, v);
                }
            }
            (false, true) => {
                for ((w, &g), (m, v)) in lanes {
                    self.apply(w, g, m, v);
                    flush_all(w, m, v);
                }
            }
            (false, false) => {
                for ((w, &g), (m, v)) in lanes {
                    self.apply(w, g, m, v);
                }
            }
        }
    }
}

/// The flushes of [`Adam::step_flushed`] on one element: selects, so that the loop vectorises.
#[inline(always)]
fn flush_all(w: &mut f32, m: &mut f32, v: &mut f32) {
    *w = super::flushed(*w);
    *m = super::flushed(*m);
    *v = if v.is_subnormal() { 0.0 } else { *v };
}

/// The per-step constants of one Adam update, as f32 (PyTorch's Python floats, rounded).
struct Scalars {
    b1: f32,
    b2: f32,
    one_minus_b2: f32,
    bias2_sqrt: f32,
    step_size: f32,
    eps: f32,
}

impl Scalars {
    /// One element: m ← m + (1 − β₁)(g − m); v ← β₂v + (1 − β₂)g²;
    /// w ← w − step_size·m/(√v/√(1 − β₂ᵗ) + eps).
    #[inline(always)]
    fn apply(&self, w: &mut f32, g: f32, m: &mut f32, v: &mut f32) {
        *m += self.b1 * (g - *m);
        *v = *v * self.b2 + self.one_minus_b2 * g * g;
        // IEEE square root (correctly rounded everywhere, so deterministic).
        let denom = v.sqrt() / self.bias2_sqrt + self.eps;
        *w += -self.step_size * (*m / denom);
    }
}

/// Scales all gradients so that their global L2 norm is at most `max_norm`, as PyTorch's
/// `clip_grad_norm_` (norm of the per-tensor norms; coefficient max_norm/(norm + 1e-6),
/// applied when below 1). Returns the norm before clipping. Sums run in f32, in order.
pub fn clip_grad_norm(params: &mut [&mut Param], max_norm: f32) -> f32 {
    let grads: Vec<&[f32]> = params.iter().map(|p| p.d.data.as_slice()).collect();
    let mut total = 0.0f32;
    for sq in sums_of_squares_split(&grads) {
        let norm = libm::sqrtf(sq);
        total += norm * norm;
    }
    let total = libm::sqrtf(total);
    let coef = max_norm / (total + 1e-6);
    if coef < 1.0 {
        for p in params.iter_mut() {
            p.d.data.iter_mut().for_each(|g| *g *= coef);
        }
    }
    total
}

/// Σ x² of each slice, summed in order from 0 (`fold(0.0, |s, x| s + x * x)`: each sum one
/// chain of dependent additions, bound by the adder's latency). Up to [`CHAINS`] slices run
/// their chains side by side, longest first, so the adder takes one addition of each per
/// cycle: the same bits as one slice after the other, several times faster.
pub fn sums_of_squares(xs: &[&[f32]]) -> Vec<f32> {
    let mut sums = vec![0.0f32; xs.len()];
    let mut at = vec![0usize; xs.len()];
    loop {
        let mut open: Vec<usize> = (0..xs.len()).filter(|&i| at[i] < xs[i].len()).collect();
        if open.is_empty() {
            return sums;
        }
        open.sort_by_key(|&i| std::cmp::Reverse(xs[i].len() - at[i]));
        for group in open.chunks(CHAINS) {
            // The group's common stretch; the slices it leaves unfinished go on next round.
            let n = group.iter().map(|&i| xs[i].len() - at[i]).min().unwrap();
            // A group of fewer than CHAINS slices runs in as few chains as hold it (a
            // lone slice, the largest's tail, in one: its additions are then bound by the
            // adder's latency alone); spare chains repeat the group's first slice (computed
            // and dropped).
            let lane = |j: usize| group[if j < group.len() { j } else { 0 }];
            let slices = |j: usize| &xs[lane(j)][at[lane(j)]..at[lane(j)] + n];
            let start = |j: usize| sums[lane(j)];
            let new: [f32; CHAINS] = match group.len() {
                1 => widen(chains::<1>([slices(0)], [start(0)])),
                2 => widen(chains::<2>(
                    std::array::from_fn(slices),
                    std::array::from_fn(start),
                )),
                3 | 4 => widen(chains::<4>(
                    std::array::from_fn(slices),
                    std::array::from_fn(start),
                )),
                _ => chains::<CHAINS>(std::array::from_fn(slices), std::array::from_fn(start)),
            };
            for (j, &i) in group.iter().enumerate() {
                sums[i] = new[j];
                at[i] += n;
            }
        }
    }
}

/// `K` chains s_j ← s_j + x_j[t]² over t in order, on slices of one length, side by side (the
/// sums stay in registers, the additions of one step are independent).
#[inline(always)]
fn chains<const K: usize>(x: [&[f32]; K], mut s: [f32; K]) -> [f32; K] {
    let n = x[0].len();
    let x: [&[f32]; K] = std::array::from_fn(|j| &x[j][..n]);
    for t in 0..n {
        for (s, x) in s.iter_mut().zip(&x) {
            *s += x[t] * x[t];
        }
    }
    s
}

/// The first K of CHAINS sums (the rest unused).
fn widen<const K: usize>(s: [f32; K]) -> [f32; CHAINS] {
    std::array::from_fn(|j| if j < K { s[j] } else { 0.0 })
}

/// [`sums_of_squares`] of the two halves of `xs` (about equal in elements) on two threads
/// when there are two: each sum is still its slice's own chain, the same bits. On one thread
/// all of `xs` at once: the halves one after the other would run their longest chains one
/// after the other too (the critic pair's two 16 384-element weights: 41 µs, against 24 µs
/// side by side, a busy Zen 4).
fn sums_of_squares_split(xs: &[&[f32]]) -> Vec<f32> {
    let sizes: Vec<usize> = xs.iter().map(|x| x.len()).collect();
    if sizes.iter().sum::<usize>() < PARALLEL_ELEMENTS || crate::tensor::pool::threads() < 2 {
        return sums_of_squares(xs);
    }
    let (a, b) = xs.split_at(halfway(&sizes));
    let (mut sa, sb) = crate::tensor::pool::join(|| sums_of_squares(a), || sums_of_squares(b));
    sa.extend(sb);
    sa
}

/// Chains of [`sums_of_squares`] run side by side.
const CHAINS: usize = 8;
