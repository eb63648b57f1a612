//! The paper's SAC networks (Table structure, PARAMETERS.md):
//! - critic: observation path FC128–ReLU–FC128, action path FC128, joined (concatenated [P] or
//!   added [S]), then ReLU–FC32–ReLU–FC1 → Q;
//! - actor: FC256–ReLU–FC256–ReLU, then a mean branch and a std branch (FC128–ReLU–FC each
//!   [S]), softplus on the std, tanh squashing to [0, 1] ([`gaussian`]).

use super::gaussian::{self, HeadCache, Sample, StdParam};
use super::{prefixed, Activation, Cache, Layer, Mode, Module, Param, Sequential};
use crate::rng::Stream;
use crate::tensor::Matrix;

/// How the critic joins its two paths.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Join {
    /// [obs | act] (the paper's text).
    Concat,
    /// obs + act (the thesis code).
    Add,
}

/// Q(s, a).
#[derive(Debug, Clone, PartialEq)]
pub struct Critic {
    pub obs: Sequential,
    pub act: Sequential,
    pub join: Join,
    pub head: Sequential,
}

/// The critic's forward record.
pub struct CriticCache {
    obs: Vec<Cache>,
    act: Vec<Cache>,
    head: Vec<Cache>,
    obs_width: usize,
}

impl Critic {
    pub fn new(obs_dim: usize, act_dim: usize, join: Join, rng: &mut Stream) -> Critic {
        let obs = Sequential::mlp(&[obs_dim, 128, 128], Activation::Relu, false, rng);
        let act = Sequential::mlp(&[act_dim, 128], Activation::Relu, false, rng);
        let joined = match join {
            Join::Concat => 256,
            Join::Add => 128,
        };
        let mut head = Sequential::mlp(&[joined, 32, 1], Activation::Relu, false, rng);
        head.layers.insert(0, Layer::Act(Activation::Relu));
        Critic {
            obs,
            act,
            join,
            head,
        }
    }

    /// The paper's critic: concatenation [P].
    pub fn paper(obs_dim: usize, act_dim: usize, rng: &mut Stream) -> Critic {
        Critic::new(obs_dim, act_dim, Join::Concat, rng)
    }

    /// Q for each row (batch × 1).
    pub fn forward(&self, obs: &Matrix, act: &Matrix) -> (Matrix, CriticCache) {
        let (o, obs_c) = self.obs.forward(obs, &mut Mode::Eval);
        let (a, act_c) = self.act.forward(act, &mut Mode::Eval);
        let joined = match self.join {
            Join::Concat => o.hcat(&a),
            Join::Add => o.zip(&a, |x, y| x + y),
        };
        let (q, head_c) = self.head.forward(&joined, &mut Mode::Eval);
        (
            q,
            CriticCache {
                obs: obs_c,
                act: act_c,
                head: head_c,
                obs_width: o.cols,
            },
        )
    }

    /// Adds the parameter gradients for dL/dQ = `dq`; returns (dL/d obs, dL/d act).
    pub fn backward(&mut self, dq: &Matrix, cache: &CriticCache) -> (Matrix, Matrix) {
        let dj = self.head.backward(dq, &cache.head);
        let (d_o, d_a) = match self.join {
            Join::Concat => (
                dj.columns(0, cache.obs_width),
                dj.columns(cache.obs_width, dj.cols),
            ),
            Join::Add => (dj.clone(), dj),
        };
        let d_obs = self.obs.backward(&d_o, &cache.obs);
        let d_act = self.act.backward(&d_a, &cache.act);
        (d_obs, d_act)
    }
}

impl Module for Critic {
    fn params(&mut self) -> Vec<(String, &mut Param)> {
        let mut out = prefixed("obs", self.obs.params());
        out.extend(prefixed("act", self.act.params()));
        out.extend(prefixed("head", self.head.params()));
        out
    }
}

/// π(a | s).
#[derive(Debug, Clone, PartialEq)]
pub struct Actor {
    pub body: Sequential,
    pub mean: Sequential,
    pub std: Sequential,
    pub std_param: StdParam,
}

/// The actor's forward record.
pub struct ActorCache {
    body: Vec<Cache>,
    mean: Vec<Cache>,
    std: Vec<Cache>,
    head: HeadCache,
}

impl Actor {
    /// The paper's actor, softplus std [P, S].
    pub fn paper(obs_dim: usize, act_dim: usize, rng: &mut Stream) -> Actor {
        Actor {
            body: Sequential::mlp(&[obs_dim, 256, 256], Activation::Relu, true, rng),
            mean: Sequential::mlp(&[256, 128, act_dim], Activation::Relu, false, rng),
            std: Sequential::mlp(&[256, 128, act_dim], Activation::Relu, false, rng),
            std_param: StdParam::Softplus,
        }
    }

    fn heads(&self, obs: &Matrix) -> (Matrix, Matrix, Vec<Cache>, Vec<Cache>, Vec<Cache>) {
        let (h, body) = self.body.forward(obs, &mut Mode::Eval);
        let (mu, mean) = self.mean.forward(&h, &mut Mode::Eval);
        let (s, std) = self.std.forward(&h, &mut Mode::Eval);
        (mu, s, body, mean, std)
    }

    /// Sampled actions in [0, 1] and their log-probabilities; ε from `rng`.
    pub fn forward(&self, obs: &Matrix, rng: &mut Stream) -> (Sample, ActorCache) {
        let (mu, s, body, mean, std) = self.heads(obs);
        let (sample, head) = gaussian::sample(&mu, &s, self.std_param, Some(rng));
        (
            sample,
            ActorCache {
                body,
                mean,
                std,
                head,
            },
        )
    }

    /// The deterministic action (tanh of the mean, mapped to [0, 1]) for evaluation.
    pub fn act(&self, obs: &Matrix) -> Matrix {
        let (mu, s, ..) = self.heads(obs);
        gaussian::sample(&mu, &s, self.std_param, None).0.action
    }

    /// Adds the parameter gradients for dL/d action and dL/d log π; returns dL/d obs.
    pub fn backward(&mut self, d_action: &Matrix, d_logp: &[f32], cache: &ActorCache) -> Matrix {
        let (d_mu, d_s) = gaussian::backward(d_action, d_logp, &cache.head);
        let mut dh = self.mean.backward(&d_mu, &cache.mean);
        dh.add_assign(&self.std.backward(&d_s, &cache.std));
        self.body.backward(&dh, &cache.body)
    }
}

impl Module for Actor {
    fn params(&mut self) -> Vec<(String, &mut Param)> {
        let mut out = prefixed("body", self.body.params());
        out.extend(prefixed("mean", self.mean.params()));
        out.extend(prefixed("std", self.std.params()));
        out
    }
}

/// Copies `source`'s parameters into `target` scaled as Polyak averaging:
/// θ_target ← τ·θ + (1 − τ)·θ_target (SAC's target critics).
pub fn polyak(target: &mut dyn Module, source: &mut dyn Module, tau: f32) {
    for ((_, t), (_, s)) in target.params().into_iter().zip(source.params()) {
        for (a, b) in t.value.data.iter_mut().zip(&s.value.data) {
            *a = tau * b + (1.0 - tau) * *a;
        }
    }
}
