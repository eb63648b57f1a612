//! The training loop on any [`Env`]: episodes of at most `max_steps`, random actions for the
//! first `warmup_steps` environment steps, `updates_per_step` SAC updates per step once the
//! warm-up is over, and every `eval_every` episodes `eval_episodes` evaluation episodes with
//! the deterministic (mean) action.
//!
//! Rewards are not part of an environment: a [`Reward`] turns each step into a number (the
//! paper's eq. 12 for the robot, [`super::reward::GaitReward`]). Episodes that hit the step
//! limit are truncated, not terminated, so their last transition still bootstraps.
//!
//! Post-training [P] §4.3, [S]: the expert gait drives the first `expert_steps` steps of every
//! episode (training and evaluation alike); those transitions go into the replay buffer and
//! the agent updates during them, as during its own steps.
//!
//! The previous action of the first step (in the observation and in the reward's history) is
//! the environment's [`Env::rest_action`], the action that holds s0 — the same rule as the
//! surrogate and the evaluation stage.

use std::ops::ControlFlow;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::controller::{expert_prefix, observe, rollout, AgentRef, Controller};
use super::replay::Replay;
use super::sac::Sac;
use crate::env::Env;
use crate::input::domain::{Domain, Key, MANY};
use crate::rng::Stream;

pub use super::reward::Reward;

/// The loop's settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    pub episodes: usize,
    /// Steps per episode at most (100 = 5 s at T_s = 0.05 s [P] Table 2).
    pub max_steps: usize,
    /// Environment steps with uniformly random actions before learning starts.
    pub warmup_steps: usize,
    pub updates_per_step: usize,
    /// Evaluate after every this many episodes (0: never).
    pub eval_every: usize,
    pub eval_episodes: usize,
    /// Append the previous action to the observation (the paper's 14-dimensional RL state,
    /// [P] §4.2); the previous action of the first step is the rest action.
    pub append_last_action: bool,
    /// Steps at the start of every episode driven by the expert trot (32 = 1.6 s in
    /// post-training [P, S]; 0 otherwise). Needs the 4-action trot space.
    pub expert_steps: usize,
    /// Also record each evaluation's mean forward speed from this step on (`eval_speed_after`;
    /// 32 = after post-training's hand-over at 1.6 s [P, S]); 0: not recorded. Left out of the
    /// stage hash when 0, so stages that do not ask for it keep theirs.
    #[serde(skip_serializing_if = "is_zero")]
    pub eval_speed_from: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

impl Default for TrainConfig {
    fn default() -> TrainConfig {
        TrainConfig {
            episodes: 400,
            max_steps: 100,
            warmup_steps: 1000,
            updates_per_step: 1,
            eval_every: 10,
            eval_episodes: 1,
            append_last_action: true,
            expert_steps: 0,
            eval_speed_from: 0,
        }
    }
}

impl TrainConfig {
    /// The domains of its spec keys (under `schedule.`).
    pub const DOMAINS: &'static [Key] = &[
        Key {
            path: "episodes",
            domain: Domain::count(10_000_000),
        },
        Key {
            path: "max_steps",
            domain: Domain::count(1_000_000),
        },
        Key {
            path: "warmup_steps",
            domain: Domain::whole(MANY),
        },
        Key {
            path: "updates_per_step",
            domain: Domain::whole_or_zero(1000, "no SAC updates, the agent only acts"),
        },
        Key {
            path: "eval_every",
            domain: Domain::whole_or_zero(10_000_000, "never evaluate"),
        },
        Key {
            path: "eval_episodes",
            domain: Domain::count(100_000),
        },
        Key {
            path: "expert_steps",
            domain: Domain::whole(1_000_000),
        },
        Key {
            path: "eval_speed_from",
            domain: Domain::whole_or_zero(1_000_000, "no speed after a step recorded"),
        },
    ];
}

/// What one training episode recorded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    pub episode: usize,
    pub episode_return: f64,
    pub length: usize,
    /// Mean over the episode's actor updates of −ln π (NaN without actor updates).
    pub entropy: f64,
    /// Temperature at the end of the episode.
    pub alpha: f64,
    /// Mean critic and actor losses over the episode's updates (NaN without updates).
    pub critic_loss: f64,
    pub actor_loss: f64,
    /// Environment steps and SAC updates so far.
    pub env_steps: usize,
    pub updates: u64,
    /// Mean return of the evaluation run after this episode (NaN when none ran).
    pub eval_return: f64,
    /// Mean forward speed v_x over that evaluation run's steps, m/s (NaN when none ran).
    pub eval_speed: f64,
    /// The same from step `eval_speed_from` on (NaN when none ran, when not asked for, or
    /// when the run ended before that step).
    #[serde(default = "nan")]
    pub eval_speed_after: f64,
    /// The episode's sum of each reward term ([`Reward::term_names`]), step by step in order.
    #[serde(default)]
    pub terms: Vec<f64>,
    /// Wall time of the episode (with its evaluation), s — a measurement, not a result.
    pub wall_s: f64,
}

/// The action at `step` of an episode: the expert trot while `step < expert_steps`, else
/// `policy`'s.
fn choose(cfg: &TrainConfig, ts: f64, step: usize, policy: impl FnOnce() -> Vec<f64>) -> Vec<f64> {
    expert_prefix(step, cfg.expert_steps, step as f64 * ts).unwrap_or_else(policy)
}

fn nan() -> f64 {
    f64::NAN
}

/// What one evaluation run measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Evaluation {
    pub ret: f64,
    /// Mean forward speed v_x over the run's steps, m/s.
    pub speed: f64,
    /// The same over steps `eval_speed_from` onwards (NaN when not asked for or not reached).
    pub speed_after: f64,
}

/// Runs one episode with the deterministic policy (after the schedule's expert prefix).
pub fn evaluate(
    env: &mut dyn Env,
    reward: &mut dyn Reward,
    agent: &mut Sac,
    cfg: &TrainConfig,
    seed: u64,
) -> Evaluation {
    let obs = env.reset(seed);
    reward.reset();
    let mut controller = Controller::Agent {
        agent: AgentRef::Borrowed(agent),
        append_last_action: cfg.append_last_action,
        expert_steps: cfg.expert_steps,
        deterministic: true,
    };
    let (mut ret, mut speed, mut after, mut k) = (0.0, 0.0, 0.0, 0usize);
    let n = rollout(
        env,
        &mut controller,
        obs,
        cfg.max_steps,
        |_, _, action, step| {
            ret += reward.reward(step, action);
            let v = step.info.velocity[0];
            speed += v;
            if cfg.eval_speed_from > 0 && k >= cfg.eval_speed_from {
                after += v;
            }
            k += 1;
            ControlFlow::Continue(())
        },
    );
    let counted = n.saturating_sub(cfg.eval_speed_from);
    Evaluation {
        ret,
        speed: speed / n as f64,
        speed_after: if cfg.eval_speed_from > 0 && counted > 0 {
            after / counted as f64
        } else {
            f64::NAN
        },
    }
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// Training stopped on a non-finite number: where, and which quantity.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    /// 0-based episode and step within it.
    pub episode: usize,
    pub step: usize,
    /// `observation`, `reward`, `critic loss`, `actor loss`, `temperature` or `action`.
    pub quantity: &'static str,
    pub value: f64,
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "diverged at episode {}, step {}: {} is {} (a learning rate too large, or an \
             unstable environment; the weights are no longer finite from here on)",
            self.episode + 1,
            self.step + 1,
            self.quantity,
            self.value
        )
    }
}

/// The first non-finite value of `values`, if any.
fn non_finite(values: &[f64]) -> Option<f64> {
    values.iter().copied().find(|v| !v.is_finite())
}

/// Where the loop stands between two episodes: with the agent and the replay buffer, all a
/// resumed run needs to continue bit for bit (environments restart from their seed each
/// episode, rewards reset).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopState {
    /// Episodes done.
    pub episodes: usize,
    pub env_steps: usize,
    /// Positions of the `episodes`, `eval-episodes` and `warmup` streams (decimal text: TOML
    /// has no 128-bit integers).
    pub streams: [String; 3],
    pub records: Vec<EpisodeRecord>,
}

/// Saves the loop's state every `every()` episodes (the stage decides where and how).
pub trait Checkpoint {
    fn every(&self) -> usize;
    fn save(
        &mut self,
        agent: &mut Sac,
        replay: &Replay,
        state: &LoopState,
    ) -> crate::error::Result<()>;
}

/// Where a training loop's wall time went, in seconds (a measurement: `softq bench train`
/// and each train stage's `timing_total` report it; no result depends on it).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LoopTimes {
    /// SAC updates, replay sampling included (`sample` is that part).
    pub update: f64,
    pub sample: f64,
    /// `Env::step` and `Env::reset`.
    pub env: f64,
    /// The policy's action (random during the warm-up, the expert during its prefix).
    pub act: f64,
    /// The reward and the replay push.
    pub reward_replay: f64,
    /// Evaluation episodes.
    pub eval: f64,
    pub checkpoint: f64,
    pub progress: f64,
    /// The whole loop; what the parts above leave is bookkeeping (observations, records,
    /// finiteness checks).
    pub total: f64,
    /// Training steps timed (environment steps outside evaluations).
    pub steps: usize,
}

impl LoopTimes {
    /// Seconds not in any named part.
    pub fn bookkeeping(&self) -> f64 {
        self.total
            - (self.update
                + self.env
                + self.act
                + self.reward_replay
                + self.eval
                + self.checkpoint
                + self.progress)
    }
}

/// Seconds since `t`, and `t` moved to now.
fn lap(t: &mut Instant) -> f64 {
    let now = Instant::now();
    let s = now.duration_since(*t).as_secs_f64();
    *t = now;
    s
}

/// What the training loop works on: the environment, the reward it is scored by, the agent
/// and its replay buffer.
pub struct Learner<'a> {
    pub env: &'a mut dyn Env,
    pub reward: &'a mut dyn Reward,
    pub agent: &'a mut Sac,
    pub replay: &'a mut Replay,
}

/// Trains the learner's agent on its environment; its replay may already hold transitions
/// (post-training).
/// `progress` sees every finished episode. Stops with a [`Divergence`] at the first
/// non-finite action, observation, reward, loss or temperature: nothing after it means anything.
/// With `resume` (and the agent and replay restored with it) the loop continues where that
/// state was saved; `checkpoint` saves such states as it goes.
/// Where its wall time went is added to `times`.
pub fn train(
    learner: Learner<'_>,
    cfg: &TrainConfig,
    seed: u64,
    progress: &mut dyn FnMut(&EpisodeRecord),
    resume: Option<LoopState>,
    mut checkpoint: Option<&mut dyn Checkpoint>,
    times: &mut LoopTimes,
) -> Result<Vec<EpisodeRecord>, TrainError> {
    let mut l = learner;
    let loop_start = Instant::now();
    let mut streams = Streams::new(seed);
    let mut records = Vec::with_capacity(cfg.episodes);
    let mut env_steps = 0usize;
    let mut first = 0;
    if let Some(state) = resume {
        streams.seek(&state.streams)?;
        first = state.episodes;
        env_steps = state.env_steps;
        records = state.records;
    }
    for episode in first..cfg.episodes {
        let start = Instant::now();
        let mut t = start;
        let run = Episode {
            index: episode,
            env_steps_before: env_steps,
        };
        let sums = run.train(&mut l, cfg, &mut streams, &mut t, times)?;
        env_steps += sums.length;
        lap(&mut t);
        let (eval_return, eval_speed, eval_speed_after) =
            if cfg.eval_every > 0 && (episode + 1) % cfg.eval_every == 0 {
                let runs: Vec<Evaluation> = (0..cfg.eval_episodes.max(1))
                    .map(|_| evaluate(l.env, l.reward, l.agent, cfg, streams.eval.next_u64()))
                    .collect();
                let of = |f: fn(&Evaluation) -> f64| mean(&runs.iter().map(f).collect::<Vec<_>>());
                (of(|e| e.ret), of(|e| e.speed), of(|e| e.speed_after))
            } else {
                (f64::NAN, f64::NAN, f64::NAN)
            };
        times.eval += lap(&mut t);
        records.push(EpisodeRecord {
            episode,
            episode_return: sums.ret,
            length: sums.length,
            entropy: mean(&sums.entropy),
            alpha: l.agent.alpha(),
            critic_loss: mean(&sums.critic),
            actor_loss: mean(&sums.actor),
            env_steps,
            updates: l.agent.updates,
            eval_return,
            eval_speed,
            eval_speed_after,
            terms: sums.terms,
            wall_s: start.elapsed().as_secs_f64(),
        });
        lap(&mut t);
        progress(records.last().expect("just pushed"));
        times.progress += lap(&mut t);
        if let Some(c) = checkpoint.as_deref_mut() {
            let done = episode + 1;
            if c.every() > 0 && done.is_multiple_of(c.every()) && done < cfg.episodes {
                let state = LoopState {
                    episodes: done,
                    env_steps,
                    streams: streams.positions(),
                    records: records.clone(),
                };
                c.save(l.agent, l.replay, &state)
                    .map_err(TrainError::Checkpoint)?;
            }
        }
        times.checkpoint += lap(&mut t);
    }
    times.total += loop_start.elapsed().as_secs_f64();
    Ok(records)
}

/// Reports progress lines: episode k of n, last return, updates/s, ETA.
/// `first`: the episode this run started at (after a resume, the checkpoint's), so that the
/// rate and the ETA count only this run's episodes.
pub fn progress_line(
    r: &EpisodeRecord,
    episodes: usize,
    first: usize,
    start: Instant,
    updates0: u64,
) -> String {
    let elapsed = start.elapsed().as_secs_f64();
    let done = r.episode + 1;
    let eta = elapsed / (done - first).max(1) as f64 * (episodes - done) as f64;
    format!(
        "episode {done}/{episodes}, return {:.1}, {:.0} updates/s, ETA {:.0} s",
        r.episode_return,
        (r.updates - updates0) as f64 / elapsed.max(1e-9),
        eta
    )
}

/// The loop's random streams: the training episodes' resets, the evaluation episodes' resets
/// and the warm-up's uniform actions, each its own named stream of the seed.
struct Streams {
    episodes: Stream,
    eval: Stream,
    warmup: Stream,
}

impl Streams {
    fn new(seed: u64) -> Streams {
        Streams {
            episodes: Stream::new(seed, "episodes"),
            eval: Stream::new(seed, "eval-episodes"),
            warmup: Stream::new(seed, "warmup"),
        }
    }

    /// Back to the positions a [`LoopState`] saved.
    fn seek(&mut self, positions: &[String; 3]) -> Result<(), TrainError> {
        for (stream, pos) in [&mut self.episodes, &mut self.eval, &mut self.warmup]
            .into_iter()
            .zip(positions)
        {
            stream.seek(pos.parse().map_err(|_| {
                TrainError::Checkpoint(crate::error::Error::failed(format!(
                    "checkpoint stream position `{pos}` is not a number"
                )))
            })?);
        }
        Ok(())
    }

    /// The positions, as a [`LoopState`] keeps them.
    fn positions(&self) -> [String; 3] {
        [&self.episodes, &self.eval, &self.warmup].map(|s| s.position().to_string())
    }
}

/// One training episode: its index and the environment steps before it (the warm-up runs
/// on the total).
struct Episode {
    index: usize,
    env_steps_before: usize,
}

/// What an episode's steps add up to: its return and length, each reward term's sum, and the
/// losses and entropies of the updates made during it.
struct EpisodeSums {
    ret: f64,
    length: usize,
    terms: Vec<f64>,
    critic: Vec<f64>,
    actor: Vec<f64>,
    entropy: Vec<f64>,
}

impl Episode {
    /// Acts (expert prefix, warm-up or the sampled policy), steps, rewards, stores the
    /// transition and updates the agent, step by step until the episode ends.
    fn train(
        &self,
        l: &mut Learner<'_>,
        cfg: &TrainConfig,
        streams: &mut Streams,
        t: &mut Instant,
        times: &mut LoopTimes,
    ) -> Result<EpisodeSums, TrainError> {
        let Learner {
            env,
            reward,
            agent,
            replay,
        } = l;
        let mut obs = env.reset(streams.episodes.next_u64());
        times.env += lap(t);
        reward.reset();
        let mut last = env.rest_action();
        let mut state = observe(&obs, &last, cfg.append_last_action);
        let mut sums = EpisodeSums {
            ret: 0.0,
            length: 0,
            terms: vec![0.0; reward.term_names().len()],
            critic: Vec::new(),
            actor: Vec::new(),
            entropy: Vec::new(),
        };
        for k in 0..cfg.max_steps {
            let env_steps = self.env_steps_before + sums.length;
            lap(t);
            let action = choose(cfg, env.ts(), k, || {
                if env_steps < cfg.warmup_steps {
                    (0..env.action_dim())
                        .map(|_| streams.warmup.uniform())
                        .collect()
                } else {
                    agent.act(&state, false).0
                }
            });
            times.act += lap(t);
            let diverged = |quantity, value| Divergence {
                episode: self.index,
                step: k,
                quantity,
                value,
            };
            if let Some(v) = non_finite(&action) {
                return Err(TrainError::Diverged(diverged("action", v)));
            }
            let step = env.step(&action);
            times.env += lap(t);
            let r = reward.reward(&step, &action);
            if let Some(v) = non_finite(&step.obs) {
                return Err(TrainError::Diverged(diverged("observation", v)));
            }
            if !r.is_finite() {
                return Err(TrainError::Diverged(diverged("reward", r)));
            }
            let next = observe(&step.obs, &action, cfg.append_last_action);
            replay.push(&state, &action, r, &next, step.done);
            times.reward_replay += lap(t);
            sums.ret += r;
            for (sum, term) in sums.terms.iter_mut().zip(reward.last_terms()) {
                *sum += term;
            }
            sums.length += 1;
            times.steps += 1;
            if env_steps + 1 >= cfg.warmup_steps {
                for _ in 0..cfg.updates_per_step {
                    update(agent, replay, &mut sums, times).map_err(|(q, v)| diverged(q, v))?;
                }
                times.update += lap(t);
            }
            obs = step.obs.clone();
            last = action;
            state = observe(&obs, &last, cfg.append_last_action);
            if step.done {
                break;
            }
        }
        Ok(sums)
    }
}

/// One SAC update, its losses and entropy added to the episode's; a non-finite loss or
/// temperature is returned as (what, value).
fn update(
    agent: &mut Sac,
    replay: &Replay,
    sums: &mut EpisodeSums,
    times: &mut LoopTimes,
) -> Result<(), (&'static str, f64)> {
    let s = agent.update(replay);
    times.sample += s.sample_s;
    if !s.critic_loss.is_finite() {
        return Err(("critic loss", s.critic_loss));
    }
    if let Some(a) = s.actor_loss.filter(|a| !a.is_finite()) {
        return Err(("actor loss", a));
    }
    if !s.alpha.is_finite() {
        return Err(("temperature", s.alpha));
    }
    sums.critic.push(s.critic_loss);
    if let Some(a) = s.actor_loss {
        sums.actor.push(a);
    }
    if let Some(e) = s.entropy {
        sums.entropy.push(e);
    }
    Ok(())
}

/// Why training stopped early.
#[derive(Debug)]
pub enum TrainError {
    Diverged(Divergence),
    /// A checkpoint could not be written or read.
    Checkpoint(crate::error::Error),
}

impl From<Divergence> for TrainError {
    fn from(d: Divergence) -> TrainError {
        TrainError::Diverged(d)
    }
}

/// The episode (0-based) at which training converged: the first whose mean return over the
/// `window` episodes ending there reaches `fraction` of the plateau, the plateau being the
/// mean return of the last `window` episodes. Defined on returns shifted by the first
/// window's mean (so that it also works for negative returns): the first episode that has
/// covered `fraction` of the way from the start to the plateau. `None` when training did not
/// improve on its start (plateau ≤ start) or ran fewer than `window` episodes.
pub fn episodes_to_convergence(returns: &[f64], window: usize, fraction: f64) -> Option<usize> {
    if window == 0 || returns.len() < window {
        return None;
    }
    let means: Vec<f64> = returns
        .windows(window)
        .map(|w| w.iter().sum::<f64>() / window as f64)
        .collect();
    let (start, plateau) = (means[0], means[means.len() - 1]);
    if plateau <= start {
        return None;
    }
    let target = start + fraction * (plateau - start);
    means
        .iter()
        .position(|&m| m >= target)
        .map(|i| i + window - 1)
}

/// Episodes the plateau test looks at: the last 50.
pub const PLATEAU_WINDOW: usize = 50;

/// The 97.5 % quantile of Student's t with PLATEAU_WINDOW − 2 = 48 degrees of freedom (the
/// two-sided 95 % interval of a least-squares slope over 50 points), by integrating the t
/// density (tables give 2.0106).
pub(crate) const T_975_DF48: f64 = 2.010_634_757_624;
// The constant above is for this window only: a new window needs its quantile (and
// `the_plateau_quantile_is_students_t_for_its_window`, in rl/tests.rs, checks it).
const _: () = assert!(
    PLATEAU_WINDOW == 50,
    "T_975_DF48 is the quantile for 48 degrees of freedom"
);

/// The plateau test of a learning curve: the least-squares slope b of the return against the
/// episode over the last [`PLATEAU_WINDOW`] episodes and its 95 % interval b ± h (Student's t,
/// residual variance with n − 2 degrees of freedom; episodes treated as independent).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plateau {
    /// Return per episode.
    pub slope: f64,
    pub half_width: f64,
    /// The run learned (the last 10 episodes' mean return is above the first 10's) and has
    /// stopped learning: at the interval's upper slope the window adds less than 10 % of that
    /// improvement, (b + h)·W < 0.1·(plateau − start).
    pub converged: bool,
}

/// [`Plateau`] of `returns` (one per episode); `None` with fewer than [`PLATEAU_WINDOW`].
pub fn plateau(returns: &[f64]) -> Option<Plateau> {
    let w = PLATEAU_WINDOW;
    if returns.len() < w {
        return None;
    }
    let y = &returns[returns.len() - w..];
    let n = w as f64;
    let x_mean = (n - 1.0) / 2.0;
    let y_mean = y.iter().sum::<f64>() / n;
    let sxx: f64 = (0..w).map(|i| (i as f64 - x_mean).powi(2)).sum();
    let sxy: f64 = y
        .iter()
        .enumerate()
        .map(|(i, v)| (i as f64 - x_mean) * (v - y_mean))
        .sum();
    let slope = sxy / sxx;
    let rss: f64 = y
        .iter()
        .enumerate()
        .map(|(i, v)| (v - y_mean - slope * (i as f64 - x_mean)).powi(2))
        .sum();
    let half_width = T_975_DF48 * libm::sqrt(rss / (n - 2.0) / sxx);
    let mean10 = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let improvement = mean10(&returns[returns.len() - 10..]) - mean10(&returns[..10]);
    Some(Plateau {
        slope,
        half_width,
        converged: improvement > 0.0 && (slope + half_width) * n < 0.1 * improvement,
    })
}

/// Environment steps at the end of the first episode whose evaluation reached `threshold`.
pub fn steps_to_threshold(records: &[EpisodeRecord], threshold: f64) -> Option<usize> {
    records
        .iter()
        .find(|r| r.eval_return >= threshold)
        .map(|r| r.env_steps)
}
