//! Soft Actor-Critic (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and Applications"
//! 2019), as the paper uses it (§2.1, §4.1, Table hyperpara [P]; the authors' code [S] where
//! the paper is silent), top to bottom in
//! the order of one update. The objective is the paper's eq. 1: the soft value
//! V(s) = E_{a∼π}[Q(s, a) − α ln π(a | s)].
//!
//! Per update, on a minibatch (s, a, r, s', d) from the replay buffer:
//! 1. target  y = r + γ(1 − d)·[min_j Q'_j(s', ã') − α ln π(ã' | s')],  ã' ∼ π(·| s')
//! 2. critics J_Q = ½ Σ_j mean (Q_j(s, a) − y)²              (Adam, lr_critic)
//! 3. every `policy_every` updates:
//!    actor   J_π = mean [α ln π(ã | s) − min_j Q_j(s, ã)], ã ∼ π(·| s) reparameterised
//!    temperature J(α) = −mean [ln α · (ln π(ã | s) + H')]   (Adam on ln α, lr_alpha)
//! 4. targets θ'_j ← τ θ_j + (1 − τ) θ'_j (Polyak).
//!
//! After every optimiser step and target update, weights and Adam moments below 2⁻⁶⁴ are set
//! to zero ([`crate::nn::flush_tiny`] says why).
//!
//! Randomness: the actor's ε from the `policy` stream, minibatches from the `replay` stream.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::replay::{Batch, Replay};
use crate::error::Result;
use crate::input::domain::{Domain, Key, MANY};
use crate::nn::actor_critic::{polyak, Actor, Critic, Join, Widths};
use crate::nn::adam::{clip_grad_norm, Adam, AdamConfig};
use crate::nn::{safetensors, Module, Param, Store, TorchLayout};
use crate::rng::{streams, Stream};
use crate::tensor::{pool, Matrix};

/// SAC's hyperparameters (defaults: the paper's MBRL settings, [P] Table hyperpara, [S]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SacConfig {
    /// Discount γ (0.96 [T]).
    pub gamma: f64,
    /// Target smoothing τ (1e-3 [S]).
    pub tau: f64,
    /// Learning rates: critic 2e-3, actor 1e-3, temperature 1e-3 [P].
    pub lr_critic: f64,
    pub lr_actor: f64,
    pub lr_alpha: f64,
    /// Minibatch size (4096 [P]).
    pub batch: usize,
    /// Replay capacity (16384 [P]).
    pub replay_capacity: usize,
    /// Actor and temperature updated every this many critic updates (3 [P]; 1 [S]).
    pub policy_every: usize,
    /// Target entropy H' (default −(number of actions): −4 [P]).
    pub target_entropy: Option<f64>,
    /// Initial temperature α (1, as Stable-Baselines3's "auto").
    pub initial_alpha: f64,
    /// How the critic joins its observation and action paths (concatenation [P]).
    pub join: JoinKind,
    /// L2 regularisation of the critics and the actor (2e-4 and 1e-5 [S]).
    pub l2_critic: f64,
    pub l2_actor: f64,
    /// Gradient-norm clipping (1 [S]); none if absent.
    pub grad_clip: Option<f64>,
    /// Layer widths (the paper's by default).
    pub widths: Widths,
}

impl SacConfig {
    /// The domains of its spec keys (under `sac.`); [`SacConfig::problems`] checks what
    /// relates two keys.
    pub const DOMAINS: &'static [Key] = &[
        Key {
            path: "gamma",
            domain: Domain::UNIT,
        },
        Key {
            path: "tau",
            domain: Domain::real(0.0, true, 1.0, false),
        },
        Key {
            path: "lr_critic",
            domain: Domain::POSITIVE,
        },
        Key {
            path: "lr_actor",
            domain: Domain::POSITIVE,
        },
        Key {
            path: "lr_alpha",
            domain: Domain::POSITIVE,
        },
        // Upper bounds keep absurd sizes from becoming allocation failures at run time.
        Key {
            path: "batch",
            domain: Domain::count(1 << 20),
        },
        Key {
            path: "replay_capacity",
            domain: Domain::count(1 << 24),
        },
        Key {
            path: "policy_every",
            domain: Domain::count(MANY),
        },
        Key {
            path: "target_entropy",
            domain: Domain::FINITE,
        },
        Key {
            path: "initial_alpha",
            domain: Domain::POSITIVE,
        },
        Key {
            path: "l2_critic",
            domain: Domain::NON_NEGATIVE,
        },
        Key {
            path: "l2_actor",
            domain: Domain::NON_NEGATIVE,
        },
        Key {
            path: "grad_clip",
            domain: Domain::POSITIVE,
        },
        Key {
            path: "widths.critic_obs[]",
            domain: Domain::count(1 << 14),
        },
        Key {
            path: "widths.critic_act",
            domain: Domain::count(1 << 14),
        },
        Key {
            path: "widths.critic_head",
            domain: Domain::count(1 << 14),
        },
        Key {
            path: "widths.actor_body[]",
            domain: Domain::count(1 << 14),
        },
        Key {
            path: "widths.actor_branch",
            domain: Domain::count(1 << 14),
        },
    ];

    /// What no single key's domain can say, as "expected ..." phrases (empty when valid): the
    /// two critic paths of `join = "add"` must be equally wide. Each key's own range is its
    /// domain in [`SacConfig::DOMAINS`], checked when the spec loads.
    pub fn problems(&self) -> Vec<String> {
        let w = &self.widths;
        if self.join == JoinKind::Concat || w.critic_obs[1] == w.critic_act {
            Vec::new()
        } else {
            vec!["expected equal path widths for join = \"add\"".to_string()]
        }
    }
}

/// Serialisable [`Join`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JoinKind {
    Concat,
    Add,
}

impl Default for SacConfig {
    fn default() -> SacConfig {
        SacConfig {
            gamma: 0.96,
            tau: 1e-3,
            lr_critic: 2e-3,
            lr_actor: 1e-3,
            lr_alpha: 1e-3,
            batch: 4096,
            replay_capacity: 16384,
            policy_every: 3,
            target_entropy: None,
            initial_alpha: 1.0,
            join: JoinKind::Concat,
            l2_critic: 2e-4,
            l2_actor: 1e-5,
            grad_clip: Some(1.0),
            widths: Widths::PAPER,
        }
    }
}

/// What one update measured.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct UpdateStats {
    pub critic_loss: f64,
    /// `None` when the actor was not updated this time.
    pub actor_loss: Option<f64>,
    /// −mean ln π of the actor's fresh actions (an entropy estimate), when updated.
    pub entropy: Option<f64>,
    pub alpha: f64,
    /// Wall seconds spent sampling the minibatch (a measurement for `softq bench train`).
    pub sample_s: f64,
}

/// A SAC agent: networks, temperature, optimisers and its random streams.
#[derive(Debug, Clone)]
pub struct Sac {
    pub config: SacConfig,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub actor: Actor,
    pub critics: [Critic; 2],
    pub targets: [Critic; 2],
    /// ln α as a 1×1 parameter.
    pub log_alpha: Param,
    opt_actor: Adam,
    opt_critic: Adam,
    opt_alpha: Adam,
    /// Critic updates so far.
    pub updates: u64,
    policy: Stream,
    replay: Stream,
    /// Rows of the minibatch that go through the networks at a time, when set
    /// ([`Sac::set_block_rows`]); else [`BLOCK_ROWS_PER_THREAD`] for each thread. Changes the
    /// speed, never a bit.
    block: Option<usize>,
}

/// Rows of a minibatch that go through the networks at a time, for each thread the products
/// split over: the update runs block by block, so that each block's activations stay in the
/// core's caches instead of streaming 2–4 MB matrices through memory at the paper's batch of
/// 4096, its weight gradients summed over the blocks in row order ([`Store::Rows`]). Every
/// row's forward and input gradients are its own, the random draws go in row order as over
/// the whole batch, and the sums over rows go on from block to block, so the bits are those
/// of the whole batch at once, whatever the block (tested). At batch 256 on any thread count
/// the minibatch is one block.
///
/// Measured with `bench sac --blocks` (every block size's update in turn, update by update,
/// in one process, so that the host's drift falls on all alike; Zen 5, busy host, six runs
/// of 21–40 rounds, median ms): at 4096 rows on one thread blocks of 256 took 45–72 ms
/// against 46–74 for blocks of 1024 (3–9 % less in five runs, the same in one) and 72 for
/// one block (one run); blocks of 128 within 4 % of 256 either way. On two threads blocks
/// of 512 (256 rows a thread) took 38.4–44.9 ms against 38.2–44.8 for 1024, and blocks of
/// 256 (128 a thread) 0–4 % more. Before the narrow kernels continued products, the later
/// blocks' narrow weight gradients ran on the wide tiles at 2–3 % of the peak, so that more
/// blocks paid more for them.
pub const BLOCK_ROWS_PER_THREAD: usize = 256;

/// How block `i` of `n` stores its parameter gradients: together the Set of the whole batch.
fn block_store(i: usize, n: usize) -> Store {
    if n == 1 {
        Store::Set
    } else {
        Store::Rows {
            first: i == 0,
            last: i + 1 == n,
        }
    }
}

/// The two critics as one module (one optimiser and one gradient norm, as Stable-Baselines3).
struct Pair<'a>(&'a mut [Critic; 2]);

impl Module for Pair<'_> {
    fn params(&mut self) -> Vec<(String, &mut Param)> {
        let [a, b] = self.0;
        let mut out = crate::nn::prefixed("q1", a.params());
        out.extend(crate::nn::prefixed("q2", b.params()));
        out
    }

    fn param_refs(&mut self) -> Vec<&mut Param> {
        let [a, b] = self.0;
        let mut out = a.param_refs();
        out.extend(b.param_refs());
        out
    }
}

fn mean(v: &[f32]) -> f64 {
    v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64
}

impl Sac {
    /// A fresh agent; networks initialised from the `init` stream of `seed`.
    pub fn new(obs_dim: usize, act_dim: usize, config: SacConfig, seed: u64) -> Sac {
        let mut init = Stream::new(seed, streams::INIT);
        let join = match config.join {
            JoinKind::Concat => Join::Concat,
            JoinKind::Add => Join::Add,
        };
        let w = &config.widths;
        let actor = Actor::with_widths(obs_dim, act_dim, w, &mut init);
        let critics = [
            Critic::with_widths(obs_dim, act_dim, join, w, &mut init),
            Critic::with_widths(obs_dim, act_dim, join, w, &mut init),
        ];
        let adam = |lr: f64, wd: f64| {
            Adam::new(AdamConfig {
                lr,
                weight_decay: wd,
                ..AdamConfig::default()
            })
        };
        Sac {
            config,
            obs_dim,
            act_dim,
            targets: critics.clone(),
            critics,
            actor,
            log_alpha: Param::new(
                Matrix::from_vec(1, 1, vec![libm::log(config.initial_alpha) as f32]),
                TorchLayout::Vector,
            ),
            opt_actor: adam(config.lr_actor, config.l2_actor),
            opt_critic: adam(config.lr_critic, config.l2_critic),
            opt_alpha: adam(config.lr_alpha, 0.0),
            updates: 0,
            policy: Stream::new(seed, streams::POLICY),
            replay: Stream::new(seed, streams::REPLAY),
            block: None,
        }
    }

    /// Runs each update `rows` (≥ 1) rows of the minibatch at a time instead of
    /// [`BLOCK_ROWS_PER_THREAD`] a thread. The same bits for any.
    pub fn set_block_rows(&mut self, rows: usize) {
        assert!(rows > 0, "a block has rows");
        self.block = Some(rows);
    }

    /// The minibatch's blocks of rows, in order.
    fn row_blocks(&self) -> Vec<std::ops::Range<usize>> {
        let rows = self.config.batch;
        let block = self
            .block
            .unwrap_or(BLOCK_ROWS_PER_THREAD * pool::threads());
        (0..rows.div_ceil(block))
            .map(|i| i * block..((i + 1) * block).min(rows))
            .collect()
    }

    /// Every weight of the agent (temperature, actor, critics, targets) as bits, in that
    /// order: what "the same bits" compares.
    pub fn weight_bits(&mut self) -> Vec<u32> {
        let mut out: Vec<u32> = self
            .log_alpha
            .value
            .data
            .iter()
            .map(|v| v.to_bits())
            .collect();
        let mut nets: Vec<&mut dyn Module> = vec![&mut self.actor];
        for c in self.critics.iter_mut().chain(self.targets.iter_mut()) {
            nets.push(c);
        }
        for net in nets {
            for p in net.param_refs() {
                out.extend(p.value.data.iter().map(|v| v.to_bits()));
            }
        }
        out
    }

    /// Gives the agent fresh random streams for a new run (e.g. post-training from a saved
    /// agent), keeping its networks and optimiser state.
    pub fn reseed(&mut self, seed: u64) {
        self.policy = Stream::new(seed, streams::POLICY);
        self.replay = Stream::new(seed, streams::REPLAY);
    }

    /// Applies new hyperparameters to a (loaded) agent, optimisers included: the Adam learning
    /// rates and weight decays follow `config` from the next update on (post-training halves
    /// them [P] §4.3); networks, moments and step counts are kept.
    pub fn set_config(&mut self, config: SacConfig) {
        self.config = config;
        self.opt_actor.config.lr = config.lr_actor;
        self.opt_actor.config.weight_decay = config.l2_actor;
        self.opt_critic.config.lr = config.lr_critic;
        self.opt_critic.config.weight_decay = config.l2_critic;
        self.opt_alpha.config.lr = config.lr_alpha;
    }

    /// Sets α to `alpha` with a fresh optimiser for it (moments and step count zero), as a
    /// new agent starts; networks untouched.
    pub fn restart_temperature(&mut self, alpha: f64) {
        self.log_alpha.value.data[0] = libm::log(alpha) as f32;
        self.log_alpha.d.data[0] = 0.0;
        self.opt_alpha = Adam::new(self.opt_alpha.config);
    }

    /// New critics and targets, initialised as [`Sac::new`] initialises them from `seed`,
    /// with a fresh critic optimiser; the actor, the temperature and the streams are kept.
    pub fn fresh_critics(&mut self, seed: u64) {
        let fresh = Sac::new(self.obs_dim, self.act_dim, self.config, seed);
        self.critics = fresh.critics;
        self.targets = fresh.targets;
        self.opt_critic = fresh.opt_critic;
    }

    /// A new actor, initialised as [`Sac::new`] initialises it from `seed`, with a fresh actor
    /// optimiser; the critics, their targets and optimiser, the temperature and the streams are
    /// kept (an ablation of post-training: the inherited critics judge a new policy).
    pub fn fresh_actor(&mut self, seed: u64) {
        let fresh = Sac::new(self.obs_dim, self.act_dim, self.config, seed);
        self.actor = fresh.actor;
        self.opt_actor = fresh.opt_actor;
    }

    /// A fresh critic optimiser (Adam's moments and step count zero, as a new agent's); the
    /// critics and their targets are kept (an ablation of post-training: the optimiser state
    /// apart from the critics' values).
    pub fn fresh_critic_optimiser(&mut self) {
        self.opt_critic = Adam::new(self.opt_critic.config);
    }

    /// Adam steps the critics' optimiser has taken.
    pub fn critic_adam_steps(&self) -> u64 {
        self.opt_critic.steps
    }

    /// Adam steps the actor's optimiser has taken.
    pub fn actor_adam_steps(&self) -> u64 {
        self.opt_actor.steps
    }

    /// The rates the optimisers use now: actor, critics, temperature.
    pub fn learning_rates(&self) -> [f64; 3] {
        [
            self.opt_actor.config.lr,
            self.opt_critic.config.lr,
            self.opt_alpha.config.lr,
        ]
    }

    pub fn alpha(&self) -> f64 {
        libm::exp(self.log_alpha.value.data[0] as f64)
    }

    fn target_entropy(&self) -> f64 {
        self.config.target_entropy.unwrap_or(-(self.act_dim as f64))
    }

    /// An action in [0, 1] for one observation: sampled, or the mean's (deterministic).
    /// Returns the action and its log-probability.
    pub fn act(&mut self, obs: &[f64], deterministic: bool) -> (Vec<f64>, f64) {
        let x = Matrix::from_vec(1, obs.len(), obs.iter().map(|&v| v as f32).collect());
        if deterministic {
            let a = self.actor.act(&x);
            return (a.data.iter().map(|&v| v as f64).collect(), f64::NAN);
        }
        let (sample, _) = self.actor.forward(&x, &mut self.policy);
        (
            sample.action.data.iter().map(|&v| v as f64).collect(),
            sample.logp[0] as f64,
        )
    }

    /// One SAC update from `replay` (steps 1–4 of the module doc), on a worker of the pool
    /// when it has more than one thread ([`crate::tensor::pool::on_worker`]: at batch 256 on
    /// two threads, each split product's wake-up from outside the pool cost more than its
    /// half saved).
    pub fn update(&mut self, replay: &Replay) -> UpdateStats {
        crate::tensor::pool::on_worker(|| self.update_here(replay))
    }

    /// [`Sac::update`] on this thread.
    fn update_here(&mut self, replay: &Replay) -> UpdateStats {
        let c = self.config;
        let alpha = self.alpha() as f32;
        let sampling = std::time::Instant::now();
        let batch = replay.sample(c.batch, &mut self.replay);
        let sample_s = sampling.elapsed().as_secs_f64();
        let critic_loss = self.update_critics(&batch, alpha);
        self.updates += 1;
        let mut stats = UpdateStats {
            critic_loss,
            actor_loss: None,
            entropy: None,
            alpha: alpha as f64,
            sample_s,
        };
        // 3. Actor and temperature, every `policy_every` critic updates.
        if self.updates.is_multiple_of(c.policy_every as u64) {
            let (actor_loss, entropy) = self.update_policy(&batch, alpha);
            stats.actor_loss = Some(actor_loss);
            stats.entropy = Some(entropy);
        }
        // 4. Polyak averaging of the target critics.
        for (target, critic) in self.targets.iter_mut().zip(self.critics.iter_mut()) {
            polyak(target, critic, c.tau as f32);
        }
        stats
    }

    /// Steps 1 and 2: the soft target of every transition, then one Adam step of both
    /// critics on their squared errors, block of rows by block ([`BLOCK_ROWS_PER_THREAD`]).
    /// Returns the critic loss J_Q.
    fn update_critics(&mut self, batch: &Batch, alpha: f32) -> f64 {
        let c = self.config;
        let b = c.batch as f32;
        let blocks = self.row_blocks();
        // 1. Target y = r + γ(1 − d)(min_j Q'_j(s', ã') − α ln π(ã' | s')).
        let gamma = c.gamma as f32;
        let mut y = Vec::with_capacity(c.batch);
        for rows in &blocks {
            let next_obs = batch.next_obs.row_block(rows.clone());
            let (next, _) = self.actor.forward(&next_obs, &mut self.policy);
            let [t1, t2] = &self.targets;
            let target = |t: &Critic| t.forward(&next_obs, &next.action).0;
            let (q1t, q2t) = pool::join(|| target(t1), || target(t2));
            y.extend(rows.clone().enumerate().map(|(i, row)| {
                let soft = q1t.data[i].min(q2t.data[i]) - alpha * next.logp[i];
                batch.reward[row] + gamma * (1.0 - batch.done[row]) * soft
            }));
        }

        // 2. Critics: J_Q = ½ Σ_j mean (Q_j − y)², so dJ/dQ_j = (Q_j − y)/B.
        // Each critic's loss and gradients on its own (on two threads when there are two);
        // one backward pass gives every gradient, so it overwrites them (Store::Set over the
        // whole batch: the bits of zeroing them first and adding).
        // Each block's rows of s and a, taken once for both critics.
        let inputs: Vec<_> = blocks
            .iter()
            .map(|rows| {
                (
                    batch.obs.row_block(rows.clone()),
                    batch.act.row_block(rows.clone()),
                )
            })
            .collect();
        let step = |critic: &mut Critic| {
            let mut sum = 0.0f64;
            for (i, (rows, (obs, act))) in blocks.iter().zip(&inputs).enumerate() {
                let (q, cache) = critic.forward(obs, act);
                let err: Vec<f32> = q
                    .data
                    .iter()
                    .zip(&y[rows.clone()])
                    .map(|(q, y)| q - y)
                    .collect();
                let dq = Matrix::from_vec(rows.len(), 1, err.iter().map(|e| e / b).collect());
                critic.param_gradients(&dq, &cache, block_store(i, blocks.len()));
                // One running sum over the rows in order, as over the whole batch.
                for &e in &err {
                    sum += (e as f64) * (e as f64);
                }
            }
            0.5 * sum / b as f64
        };
        let [c1, c2] = &mut self.critics;
        let (loss1, loss2) = pool::join(|| step(c1), || step(c2));
        let mut critic_loss = 0.0;
        critic_loss += loss1;
        critic_loss += loss2;
        {
            let mut pair = Pair(&mut self.critics);
            let mut params = pair.param_refs();
            if let Some(clip) = c.grad_clip {
                clip_grad_norm(&mut params, clip as f32);
            }
            self.opt_critic.step_flushed(&mut params);
        }
        critic_loss
    }

    /// Step 3: one Adam step of the actor on J_π through the updated critics (block of rows
    /// by block, as the critics'), then one of the temperature toward the target entropy.
    /// Returns (J_π, the batch's entropy estimate).
    fn update_policy(&mut self, batch: &Batch, alpha: f32) -> (f64, f64) {
        let c = self.config;
        let b = c.batch as f32;
        let blocks = self.row_blocks();
        let mut logp = Vec::with_capacity(c.batch);
        let mut actor_loss = 0.0f64;
        for (i, rows) in blocks.iter().enumerate() {
            let obs = batch.obs.row_block(rows.clone());
            let (fresh, cache) = self.actor.forward(&obs, &mut self.policy);
            let [critic1, critic2] = &mut self.critics;
            let q_of = |critic: &Critic| critic.forward(&obs, &fresh.action);
            let ((q1, c1), (q2, c2)) = pool::join(|| q_of(critic1), || q_of(critic2));
            // J_π = mean(α ln π − min_j Q_j): dJ/dln π = α/B, dJ/dQ = −1/B on the smaller Q.
            let mut dq1 = Matrix::zeros(rows.len(), 1);
            let mut dq2 = Matrix::zeros(rows.len(), 1);
            for r in 0..rows.len() {
                let q = q1.data[r].min(q2.data[r]);
                actor_loss += (alpha * fresh.logp[r] - q) as f64;
                if q1.data[r] <= q2.data[r] {
                    dq1.data[r] = -1.0 / b;
                } else {
                    dq2.data[r] = -1.0 / b;
                }
            }
            // Only the action gradient of the critics is needed here.
            let (da1, da2) = pool::join(
                || critic1.action_gradient(&dq1, &c1),
                || critic2.action_gradient(&dq2, &c2),
            );
            let d_action = da1.zip(&da2, |x, y| x + y);
            let d_logp = vec![alpha / b; rows.len()];
            self.actor
                .param_gradients(&d_action, &d_logp, &cache, block_store(i, blocks.len()));
            logp.extend_from_slice(&fresh.logp);
        }
        let mut params = self.actor.param_refs();
        if let Some(clip) = c.grad_clip {
            clip_grad_norm(&mut params, clip as f32);
        }
        self.opt_actor.step_flushed(&mut params);

        // J(α) = −mean(ln α·(ln π + H')): dJ/d ln α = −mean(ln π + H').
        let h = self.target_entropy();
        let grad = -(mean(&logp) + h);
        self.log_alpha.d.data[0] = grad as f32;
        self.opt_alpha.step(&mut [&mut self.log_alpha]);
        (actor_loss / c.batch as f64, -mean(&logp))
    }

    /// Saves the agent into `dir`: `actor.safetensors`, `critics.safetensors` (critics and
    /// targets, PyTorch names), `optimiser.safetensors` (Adam moments) and `agent.toml`.
    pub fn save(&mut self, dir: &Path) -> Result<()> {
        safetensors::save(
            &dir.join("actor.safetensors"),
            &mut self.actor,
            &BTreeMap::new(),
        )?;
        let mut nets = safetensors::tensors_of(&mut Pair(&mut self.critics));
        let targets = safetensors::tensors_of(&mut Pair(&mut self.targets));
        nets.extend(targets.into_iter().map(|(k, v)| (format!("target.{k}"), v)));
        safetensors::write(&dir.join("critics.safetensors"), &nets)?;
        let mut opt = safetensors::Tensors::new();
        for (name, adam) in [
            ("actor", &self.opt_actor),
            ("critics", &self.opt_critic),
            ("log_alpha", &self.opt_alpha),
        ] {
            for (i, (m, v)) in adam.moments().enumerate() {
                opt.insert(
                    format!("{name}.{i:03}.exp_avg"),
                    (vec![m.len()], m.to_vec()),
                );
                opt.insert(
                    format!("{name}.{i:03}.exp_avg_sq"),
                    (vec![v.len()], v.to_vec()),
                );
            }
        }
        safetensors::write(&dir.join("optimiser.safetensors"), &opt)?;
        let state = AgentToml {
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            config: self.config,
            log_alpha: self.log_alpha.value.data[0],
            updates: self.updates,
            adam_steps: [
                self.opt_actor.steps,
                self.opt_critic.steps,
                self.opt_alpha.steps,
            ],
        };
        let text = toml::to_string(&state).expect("agent state serialises");
        crate::artifact::write_atomic(&dir.join("agent.toml"), text.as_bytes())
    }

    /// Positions of the agent's policy and replay-sampling streams (checkpoints).
    pub fn stream_positions(&self) -> [u128; 2] {
        [self.policy.position(), self.replay.position()]
    }

    /// Continues both streams from [`Sac::stream_positions`].
    pub fn seek_streams(&mut self, positions: [u128; 2]) {
        self.policy.seek(positions[0]);
        self.replay.seek(positions[1]);
    }

    /// Loads an agent saved by [`Sac::save`]; its streams start from `seed`.
    pub fn load(dir: &Path, seed: u64) -> Result<Sac> {
        let state: AgentToml =
            crate::artifact::read_toml(&dir.join("agent.toml"), "an agent state")?;
        let mut agent = Sac::new(state.obs_dim, state.act_dim, state.config, seed);
        safetensors::load(&dir.join("actor.safetensors"), &mut agent.actor)?;
        let crit_path = dir.join("critics.safetensors");
        let tensors = safetensors::read(&crit_path)?;
        safetensors::load_tensors(&tensors, &mut Pair(&mut agent.critics), &crit_path)?;
        let targets: safetensors::Tensors = tensors
            .iter()
            .filter_map(|(k, v)| {
                k.strip_prefix("target.")
                    .map(|k| (k.to_string(), v.clone()))
            })
            .collect();
        safetensors::load_tensors(&targets, &mut Pair(&mut agent.targets), &crit_path)?;
        agent.log_alpha.value.data[0] = state.log_alpha;
        agent.updates = state.updates;
        let opt_path = dir.join("optimiser.safetensors");
        let opt = safetensors::read(&opt_path)?;
        let sizes = |m: &mut dyn Module| -> Vec<usize> {
            m.params().iter().map(|(_, p)| p.value.data.len()).collect()
        };
        let actor_sizes = sizes(&mut agent.actor);
        let critic_sizes = sizes(&mut Pair(&mut agent.critics));
        for (name, adam, steps, shapes) in [
            (
                "actor",
                &mut agent.opt_actor,
                state.adam_steps[0],
                actor_sizes,
            ),
            (
                "critics",
                &mut agent.opt_critic,
                state.adam_steps[1],
                critic_sizes,
            ),
            (
                "log_alpha",
                &mut agent.opt_alpha,
                state.adam_steps[2],
                vec![1],
            ),
        ] {
            let mut moments = Vec::new();
            for (i, len) in shapes.iter().enumerate() {
                let get = |what: &str| -> Result<Vec<f32>> {
                    let key = format!("{name}.{i:03}.{what}");
                    match opt.get(&key) {
                        Some((_, v)) if v.len() == *len => Ok(v.clone()),
                        _ if steps == 0 => Ok(vec![0.0; *len]),
                        _ => Err(crate::error::InputError::at_path(
                            &opt_path,
                            format!("optimiser tensor `{key}` is missing or has the wrong size"),
                        )
                        .into()),
                    }
                };
                moments.push((get("exp_avg")?, get("exp_avg_sq")?));
            }
            adam.set_state(steps, moments);
        }
        Ok(agent)
    }
}

/// `agent.toml`: what the safetensors files do not hold.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct AgentToml {
    obs_dim: usize,
    act_dim: usize,
    config: SacConfig,
    log_alpha: f32,
    updates: u64,
    adam_steps: [u64; 3],
}
