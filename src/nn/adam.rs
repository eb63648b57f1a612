//! Adam with PyTorch's semantics and defaults (`torch.optim.Adam`: lr 1e-3, betas (0.9, 0.999),
//! eps 1e-8, L2 `weight_decay` added to the gradient, not decoupled), and PyTorch's
//! `clip_grad_norm_`.
//!
//! The update follows PyTorch's single-tensor code line by line (f32 tensors, Python-float
//! scalars): g ← g + wd·p; m ← m + (1 − β₁)(g − m) (`lerp_`); v ← β₂v + (1 − β₂)g²;
//! step_size = lr/(1 − β₁ᵗ); denom = √v/√(1 − β₂ᵗ) + eps; p ← p − step_size·m/denom.

use super::Param;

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

    /// Zeroes the moments of parameters whose gradient has stayed zero (see
    /// [`super::flush_tiny`]): first moments below 2⁻⁶⁴ (their step, at most
    /// lr·2⁻⁶⁴/eps ≈ 5e-12·lr, is negligible) and subnormal second moments.
    pub fn flush_tiny_moments(&mut self) {
        for x in self.m.iter_mut().flatten() {
            if x.abs() < super::TINY {
                *x = 0.0_f32.copysign(*x);
            }
        }
        for x in self.v.iter_mut().flatten() {
            if x.is_subnormal() {
                *x = 0.0;
            }
        }
    }

    /// One update of every parameter from its `d` buffer.
    pub fn step(&mut self, params: &mut [&mut Param]) {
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
        // One pass per parameter, without bounds checks and with the weight-decay branch
        // outside the loop, so that it vectorises. The operations and their order are the
        // scalar formula's (IEEE square root and division are exact in every lane): same bits.
        for ((p, m), v) in params.iter_mut().zip(&mut self.m).zip(&mut self.v) {
            let p = &mut **p;
            assert_eq!(
                m.len(),
                p.value.data.len(),
                "same parameter sizes every step"
            );
            let lanes = p
                .value
                .data
                .iter_mut()
                .zip(&p.d.data)
                .zip(m.iter_mut().zip(v.iter_mut()));
            if wd != 0.0 {
                for ((w, &g), (m, v)) in lanes {
                    k.apply(w, g + wd * *w, m, v);
                }
            } else {
                for ((w, &g), (m, v)) in lanes {
                    k.apply(w, g, m, v);
                }
            }
        }
    }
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
    let mut total = 0.0f32;
    for p in params.iter() {
        let sq = p.d.data.iter().fold(0.0f32, |s, g| s + g * g);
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
