//! The paper's SAC networks (Table structure [P]; branch details from the authors' code [S]):
//! - critic: observation path FC128–ReLU–FC128, action path FC128, joined (concatenated [P] or
//!   added [S]), then ReLU–FC32–ReLU–FC1 → Q;
//! - actor: FC256–ReLU–FC256–ReLU, then a mean branch and a std branch (FC128–ReLU–FC each
//!   [S]), softplus on the std, tanh squashing to [0, 1] ([`gaussian`]).

use std::sync::Arc;

use super::gaussian::{self, HeadCache, Sample, StdParam};
use super::{
    prefixed, Activation, Cache, Grads, Layer, Linear, Mode, Module, Param, Sequential, Store,
};
use crate::rng::Stream;
use crate::tensor::{pool, Matrix};

/// Layer widths of the critic and actor (the paper's by default; smaller ones for tests).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Widths {
    /// Critic observation path (2 × 128 [P]).
    pub critic_obs: [usize; 2],
    /// Critic action path (128 [P]).
    pub critic_act: usize,
    /// Critic layer after the join (32 [P]).
    pub critic_head: usize,
    /// Actor trunk (2 × 256 [P]).
    pub actor_body: [usize; 2],
    /// Actor mean and std branches (128 each [S]).
    pub actor_branch: usize,
}

impl Widths {
    /// The paper's networks (Table structure [P]).
    pub const PAPER: Widths = Widths {
        critic_obs: [128, 128],
        critic_act: 128,
        critic_head: 32,
        actor_body: [256, 256],
        actor_branch: 128,
    };
}

impl Default for Widths {
    fn default() -> Widths {
        Widths::PAPER
    }
}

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
    /// The head's caches: all of them when the paths are added; with a concatenation, from
    /// [`HEAD_SPLIT`] on, its first two layers (the ReLU and the Linear over [o | a]) having run
    /// over the two paths' ReLU'd outputs, kept in `parts`.
    head: Vec<Cache>,
    parts: Option<(Arc<Matrix>, Arc<Matrix>)>,
}

/// The first layer of a concatenating critic's head that runs as a [`Sequential`] layer: the
/// two before it (ReLU, Linear) run over the paths' outputs without joining them.
const HEAD_SPLIT: usize = 2;

impl Critic {
    pub fn new(obs_dim: usize, act_dim: usize, join: Join, rng: &mut Stream) -> Critic {
        Critic::with_widths(obs_dim, act_dim, join, &Widths::PAPER, rng)
    }

    /// A critic of the paper's structure with other widths (the join by addition needs
    /// `critic_obs[1] == critic_act`).
    pub fn with_widths(
        obs_dim: usize,
        act_dim: usize,
        join: Join,
        w: &Widths,
        rng: &mut Stream,
    ) -> Critic {
        let [o1, o2] = w.critic_obs;
        let obs = Sequential::mlp(&[obs_dim, o1, o2], Activation::Relu, false, rng);
        let act = Sequential::mlp(&[act_dim, w.critic_act], Activation::Relu, false, rng);
        let joined = match join {
            Join::Concat => o2 + w.critic_act,
            Join::Add => {
                assert_eq!(o2, w.critic_act, "an added join needs equal path widths");
                o2
            }
        };
        let mut head = Sequential::mlp(&[joined, w.critic_head, 1], Activation::Relu, false, rng);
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
    ///
    /// With a concatenation the joined matrix [o | a] is never built: the head's first ReLU
    /// is folded into each path's last product (relu(o), relu(a)), and the head's first Linear
    /// runs over the two parts ([`Linear::forward_parts`]): the bits of the joined forward.
    pub fn forward(&self, obs: &Matrix, act: &Matrix) -> (Matrix, CriticCache) {
        let (q, cache) = match self.join {
            Join::Concat => {
                let path = |net: &Sequential, x: &Matrix| {
                    net.forward_layers(0, Arc::new(x.clone()), &mut Mode::Eval, true)
                };
                let ((o, obs_c), (a, act_c)) = (path(&self.obs, obs), path(&self.act, act));
                // The head's layers 0 (ReLU, folded above), 1 (Linear, with the ReLU of
                // layer 2 folded in) and 2 (whose cache its output stands in for, as a
                // fused ReLU's does).
                let h = Arc::new(self.head_linear().forward_parts(&o, &a, true));
                let (q, rest) =
                    self.head
                        .forward_layers(HEAD_SPLIT + 1, h.clone(), &mut Mode::Eval, false);
                let mut head = vec![Cache::Act(h.clone(), h)];
                head.extend(rest);
                let cache = CriticCache {
                    obs: obs_c,
                    act: act_c,
                    head,
                    parts: Some((o, a)),
                };
                (q, cache)
            }
            Join::Add => {
                let (o, obs_c) = self.obs.forward(obs, &mut Mode::Eval);
                let (a, act_c) = self.act.forward(act, &mut Mode::Eval);
                let joined = o.zip(&a, |x, y| x + y);
                let (q, head) = self.head.forward_rc(Arc::new(joined), &mut Mode::Eval);
                let cache = CriticCache {
                    obs: obs_c,
                    act: act_c,
                    head,
                    parts: None,
                };
                (q, cache)
            }
        };
        let q = Arc::try_unwrap(q).unwrap_or_else(|shared| (*shared).clone());
        (q, cache)
    }

    /// The head's Linear over [o | a] (its layer 1, after the ReLU).
    fn head_linear(&self) -> &Linear {
        match &self.head.layers[HEAD_SPLIT - 1] {
            Layer::Linear(l) => l,
            _ => unreachable!("a critic's head is ReLU, Linear, ReLU, Linear"),
        }
    }

    /// dL/d act for dL/dQ = `dq`, without touching any parameter gradient (the actor's
    /// update needs only this; the observation path is skipped).
    pub fn action_gradient(&mut self, dq: &Matrix, cache: &CriticCache) -> Matrix {
        let (_, d_act) = self.backward_with(dq, cache, Grads::Input, Store::Add);
        d_act.expect("input gradient")
    }

    /// Stores the parameter gradients for dL/dQ = `dq` as `store` says, without the input
    /// gradients (nothing upstream of a critic learns from them in SAC's critic step).
    pub fn param_gradients(&mut self, dq: &Matrix, cache: &CriticCache, store: Store) {
        self.backward_with(dq, cache, Grads::Params, store);
    }

    /// Adds the parameter gradients for dL/dQ = `dq`; returns (dL/d obs, dL/d act).
    pub fn backward(&mut self, dq: &Matrix, cache: &CriticCache) -> (Matrix, Matrix) {
        let (d_obs, d_act) = self.backward_with(dq, cache, Grads::All, Store::Add);
        (
            d_obs.expect("input gradient"),
            d_act.expect("input gradient"),
        )
    }

    /// Head, then both paths, computing what `want` asks for ([`Grads::Input`]: only the
    /// action's gradient, the observation path skipped).
    fn backward_with(
        &mut self,
        dq: &Matrix,
        cache: &CriticCache,
        want: Grads,
        store: Store,
    ) -> (Option<Matrix>, Option<Matrix>) {
        let need_obs = want != Grads::Input;
        let (d_o, d_a) = match &cache.parts {
            Some((o, a)) => {
                // The head from layer 2 on, then its split Linear (the gates of layer 0's
                // ReLU are the parts themselves).
                let dh = self
                    .head
                    .backward_layers(HEAD_SPLIT, dq, &cache.head, want, store)
                    .expect("the gradient at layer 2's input");
                let Layer::Linear(first) = &mut self.head.layers[HEAD_SPLIT - 1] else {
                    unreachable!("a critic's head is ReLU, Linear, ReLU, Linear")
                };
                let params = need_obs.then_some(store);
                let (d_o, d_a) = first.backward_parts(&dh, (o, a), params, (need_obs, true));
                (d_o, d_a.expect("asked for"))
            }
            None => {
                let dj = self
                    .head
                    .backward_layers(0, dq, &cache.head, want, store)
                    .expect("input gradient");
                (need_obs.then(|| dj.clone()), dj)
            }
        };
        (
            d_o.and_then(|d| self.obs.backward_layers(0, &d, &cache.obs, want, store)),
            self.act.backward_layers(0, &d_a, &cache.act, want, store),
        )
    }
}

impl Module for Critic {
    fn params(&mut self) -> Vec<(String, &mut Param)> {
        let mut out = prefixed("obs", self.obs.params());
        out.extend(prefixed("act", self.act.params()));
        out.extend(prefixed("head", self.head.params()));
        out
    }

    fn param_refs(&mut self) -> Vec<&mut Param> {
        let mut out = self.obs.param_refs();
        out.extend(self.act.param_refs());
        out.extend(self.head.param_refs());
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
        Actor::with_widths(obs_dim, act_dim, &Widths::PAPER, rng)
    }

    /// The paper's actor structure with other widths.
    pub fn with_widths(obs_dim: usize, act_dim: usize, w: &Widths, rng: &mut Stream) -> Actor {
        let [b1, b2] = w.actor_body;
        let branch = w.actor_branch;
        Actor {
            body: Sequential::mlp(&[obs_dim, b1, b2], Activation::Relu, true, rng),
            mean: Sequential::mlp(&[b2, branch, act_dim], Activation::Relu, false, rng),
            std: Sequential::mlp(&[b2, branch, act_dim], Activation::Relu, false, rng),
            std_param: StdParam::Softplus,
        }
    }

    fn heads(&self, obs: &Matrix) -> (Matrix, Matrix, Vec<Cache>, Vec<Cache>, Vec<Cache>) {
        // The trunk's output is shared by both branches' caches and its own last ReLU's.
        let (h, body) = self.body.forward_rc(Arc::new(obs.clone()), &mut Mode::Eval);
        let branch = |b: &Sequential, h: Arc<Matrix>| b.forward_rc(h, &mut Mode::Eval);
        let h_mean = h.clone();
        let ((mu, mean), (s, std)) =
            pool::join(|| branch(&self.mean, h_mean), || branch(&self.std, h));
        let owned = |m: Arc<Matrix>| Arc::try_unwrap(m).unwrap_or_else(|shared| (*shared).clone());
        (owned(mu), owned(s), body, mean, std)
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
        let dh = self.branches_backward(d_action, d_logp, cache, Store::Add);
        self.body.backward(&dh, &cache.body)
    }

    /// Only the parameter gradients, stored as `store` says (the observation gradient is not
    /// computed).
    pub fn param_gradients(
        &mut self,
        d_action: &Matrix,
        d_logp: &[f32],
        cache: &ActorCache,
        store: Store,
    ) {
        let dh = self.branches_backward(d_action, d_logp, cache, store);
        self.body
            .backward_layers(0, &dh, &cache.body, Grads::Params, store);
    }

    fn branches_backward(
        &mut self,
        d_action: &Matrix,
        d_logp: &[f32],
        cache: &ActorCache,
        store: Store,
    ) -> Matrix {
        let (d_mu, d_s) = gaussian::backward(d_action, d_logp, &cache.head);
        let (mean, std) = (&mut self.mean, &mut self.std);
        let branch = |net: &mut Sequential, d: &Matrix, caches: &[Cache]| {
            net.backward_layers(0, d, caches, Grads::All, store)
                .expect("asked for")
        };
        let (mut dh, dh_std) = pool::join(
            || branch(mean, &d_mu, &cache.mean),
            || branch(std, &d_s, &cache.std),
        );
        dh.add_assign(&dh_std);
        dh
    }
}

impl Module for Actor {
    fn params(&mut self) -> Vec<(String, &mut Param)> {
        let mut out = prefixed("body", self.body.params());
        out.extend(prefixed("mean", self.mean.params()));
        out.extend(prefixed("std", self.std.params()));
        out
    }

    fn param_refs(&mut self) -> Vec<&mut Param> {
        let mut out = self.body.param_refs();
        out.extend(self.mean.param_refs());
        out.extend(self.std.param_refs());
        out
    }
}

/// Copies `source`'s parameters into `target` scaled as Polyak averaging:
/// θ_target ← τ·θ + (1 − τ)·θ_target (SAC's target critics), each new target weight then
/// flushed as [`super::flush_tiny`] does, in the same pass.
pub fn polyak(target: &mut dyn Module, source: &mut dyn Module, tau: f32) {
    for (t, s) in target.param_refs().into_iter().zip(source.param_refs()) {
        polyak_pass(&mut t.value.data, &s.value.data, tau);
    }
}

crate::tensor::wide::widest! {
    /// One parameter of [`polyak`]: `t[i] = flushed(τ·s[i] + (1 − τ)·t[i])` (lengths must
    /// match), at the CPU's widest vectors.
    fn polyak_pass(t: &mut [f32], s: &[f32], tau: f32) = polyak_body
}

#[inline(always)]
fn polyak_body(t: &mut [f32], s: &[f32], tau: f32) {
    assert_eq!(t.len(), s.len(), "polyak lengths");
    for (a, b) in t.iter_mut().zip(s) {
        *a = super::flushed(tau * b + (1.0 - tau) * *a);
    }
}
