//! `train`: SAC on an environment named in the spec — the point mass, the simulated SoftQ, or
//! a `fit` stage's surrogate of it (MBRL) — optionally starting from another `train` stage's
//! agent (`from`, for post-training), writing
//! - `episodes`: one row per episode (return, length, entropy estimate, temperature, losses,
//!   environment steps, updates, evaluation return and speed or NaN, the evaluation's speed
//!   from step `schedule.eval_speed_from` on when that is set; on the robot and its
//!   surrogate each eq. 12 term's sum over the episode, `term_alive` … `term_lateral`);
//! - `evals`: the evaluated episodes only (for learning curves);
//! - `timing`: wall time per episode, `timing_total` the stage's and the agent's whole wall
//!   time and where this run's loop spent it (update, replay sampling, environment, acting,
//!   evaluation, checkpoints, the rest) — measurements: left out of the artifact digest;
//! - `table`: a one-row summary (final and best evaluation return, steps to the threshold,
//!   the plateau test over the last 50 episodes and, if it passed, episodes to convergence,
//!   final temperature and entropy, simulator and surrogate steps of the agent's whole
//!   history);
//! - the agent: `actor.safetensors`, `critics.safetensors`, `optimiser.safetensors`,
//!   `agent.toml`, and its replay buffer (`replay.safetensors`, `replay.toml`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use toml::Spanned;

use super::collect::initial_columns;
use super::schema::{table, Table, Writes};
use super::{names, InputRef, Resolved, Stage, StageContext, Tables};
use super::{CollectStageConfig, FitStageConfig};
use crate::artifact::Frame;
use crate::env::Env;
use crate::error::{Error, InputError, Result};
use crate::input::domain::{Domain, Key, Keys};
use crate::input::Source;
use crate::rl::checkpoint::FolderCheckpoint;
use crate::rl::point_mass::{DistanceReward, PointMass};
use crate::rl::replay::Replay;
use crate::rl::reward::{GaitReward, GaitRewardConfig, GAIT_TERMS};
use crate::rl::sac::{Sac, SacConfig};
use crate::rl::train::{
    episodes_to_convergence, plateau, progress_line, steps_to_threshold, train, Checkpoint,
    EpisodeRecord, Learner, LoopState, LoopTimes, Reward, TrainConfig, TrainError,
};

use crate::robot::Robot;
use crate::sim::{ActionSpace, EnvOptions, SoftqEnv};
use crate::surrogate::env::SurrogateEnv;
use crate::surrogate::Surrogate;

mod agent;
mod env;

use agent::fresh_agent;
pub use env::*;

table! {
    /// `table`: what the run came to, one row.
    pub struct TrainSummary in "table" {
        episodes,
        env_steps,
        updates,
        final_eval_return,
        best_eval_return,
        final_eval_speed,
        /// Environment steps until the evaluation return first reached the spec's threshold.
        steps_to_threshold,
        /// Of a converged run (see [`CONVERGENCE_WINDOW`]); NaN otherwise.
        episodes_to_convergence,
        /// 1 when the last episodes' returns are flat within their noise, else 0.
        converged,
        plateau_slope,
        /// Half-width of the slope's 95 % interval.
        plateau_slope_ci,
        final_alpha,
        final_entropy,
        /// Environment steps of the agent's whole history (its `from` agents' included), on
        /// the simulator and on a surrogate, and the simulated seconds of the former.
        sim_steps,
        model_steps,
        sim_seconds,
    }
}

table! {
    /// `timing_total`: the stage's and the agent's whole wall time, the update rate, and where
    /// this run's training loop spent its seconds (measurements, outside the digest).
    pub struct TimingTotal in "timing_total" {
        wall_s,
        /// This stage's and its `from` agents' wall time.
        agent_wall_s,
        updates_per_s,
        update_s,
        sample_s,
        env_s,
        act_s,
        eval_s,
        checkpoint_s,
        other_s,
    }
}

impl Writes<TrainSummary> for TrainStageConfig {}
impl Writes<TimingTotal> for TrainStageConfig {}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Raw {
    env: Spanned<RawEnv>,
    sac: Option<Spanned<SacConfig>>,
    schedule: Option<Spanned<TrainConfig>>,
    /// Evaluation return counted as "learned" (for `steps_to_threshold`).
    threshold: Option<f64>,
    /// A `train` stage whose agent this one starts from.
    from: Option<Spanned<String>>,
    /// Also start from that agent's replay buffer.
    keep_replay: Option<Spanned<bool>>,
    /// With `from`: restart the temperature at this α, with a fresh optimiser for it (an
    /// ablation of post-training: the schedule of a new agent).
    restart_alpha: Option<Spanned<f64>>,
    /// With `from`: new critics and targets (from this stage's seed) and a fresh critic
    /// optimiser; only the actor is inherited (an ablation of post-training).
    fresh_critics: Option<Spanned<bool>>,
    /// With `from`: a new actor (from this stage's seed) with a fresh actor optimiser,
    /// trained against the inherited critics (an ablation of post-training).
    fresh_actor: Option<Spanned<bool>>,
    /// With `from`: the critics and targets kept, their Adam state started over (an ablation
    /// of post-training).
    fresh_critic_optimiser: Option<Spanned<bool>>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrainStageConfig {
    pub env: EnvConfig,
    pub sac: SacConfig,
    pub schedule: TrainConfig,
    pub threshold: Option<f64>,
    pub keep_replay: bool,
    pub restart_alpha: Option<f64>,
    pub fresh_critics: bool,
    /// Left out of the hash text when false (as every stage before them had it), so adding
    /// them changed no stage hash.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub fresh_actor: bool,
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub fresh_critic_optimiser: bool,
}

impl Stage for TrainStageConfig {
    const KIND: &'static str = "train";
    // 5: the episodes table has each eq. 12 term's sum per episode.
    const VERSION: u32 = 5;
    type Raw = Raw;
    const DOMAINS: &'static [Keys] = &[
        (
            "",
            &[
                Key {
                    path: "threshold",
                    domain: Domain::FINITE,
                },
                Key {
                    path: "restart_alpha",
                    domain: Domain::POSITIVE,
                },
            ],
        ),
        ENV_DOMAINS[0],
        ENV_DOMAINS[1],
        ("sac.", SacConfig::DOMAINS),
        ("schedule.", TrainConfig::DOMAINS),
    ];

    fn resolve(raw: Raw, src: &Source) -> Result<Resolved<Self>, InputError> {
        let check = |span: std::ops::Range<usize>, problems: Vec<String>| {
            if problems.is_empty() {
                Ok(())
            } else {
                Err(src.error(Some(span), problems.join("; ")))
            }
        };
        let sac = match raw.sac {
            Some(s) => {
                check(s.span(), s.get_ref().problems())?;
                s.into_inner()
            }
            None => SacConfig::default(),
        };
        let schedule_span = raw.schedule.as_ref().map(|s| s.span());
        // Each schedule key's range is its domain (TrainConfig::DOMAINS), checked already.
        let schedule = raw
            .schedule
            .map_or_else(TrainConfig::default, |s| s.into_inner());
        let (env, mut inputs) = resolve_env(raw.env, src)?;
        let trot = match &env {
            EnvConfig::Softq { options, .. } => options.action_space == ActionSpace::Trot4,
            EnvConfig::Surrogate { .. } => true,
            EnvConfig::PointMass { .. } => false,
        };
        if schedule.expert_steps > 0 && !trot {
            return Err(src.error(
                schedule_span,
                "schedule.expert_steps needs the trot action space of the robot (the expert gait \
                 is a trot), expected expert_steps = 0",
            ));
        }
        if let Some(a) = &raw.restart_alpha {
            if !(*a.get_ref() > 0.0 && a.get_ref().is_finite()) {
                return Err(src.error(Some(a.span()), "expected restart_alpha > 0"));
            }
        }
        let starting = [
            &raw.keep_replay,
            &raw.fresh_critics,
            &raw.fresh_actor,
            &raw.fresh_critic_optimiser,
        ]
        .into_iter()
        .flatten()
        .filter(|b| *b.get_ref())
        .map(|b| b.span())
        .chain(raw.restart_alpha.as_ref().map(|a| a.span()))
        .next();
        if let (None, Some(span)) = (&raw.from, starting) {
            return Err(src.error(
                Some(span),
                "keep_replay, restart_alpha, fresh_critics, fresh_actor and \
                 fresh_critic_optimiser change the agent a stage starts from: expected \
                 `from = \"<train stage>\"` beside them",
            ));
        }
        inputs.extend(
            raw.from
                .map(|f| InputRef::new("from", f, &[TrainStageConfig::KIND])),
        );
        Ok(Resolved {
            config: TrainStageConfig {
                env,
                sac,
                schedule,
                threshold: raw.threshold,
                keep_replay: raw.keep_replay.is_some_and(|b| b.into_inner()),
                restart_alpha: raw.restart_alpha.map(|a| a.into_inner()),
                fresh_critics: raw.fresh_critics.is_some_and(|b| b.into_inner()),
                fresh_actor: raw.fresh_actor.is_some_and(|b| b.into_inner()),
                fresh_critic_optimiser: raw.fresh_critic_optimiser.is_some_and(|b| b.into_inner()),
            },
            inputs,
        })
    }

    fn uses_seed(&self) -> bool {
        true
    }

    fn tables(&self) -> Tables {
        vec![
            TrainSummary::declared(),
            ("episodes", self.episode_columns()),
            ("evals", names(&["episode", "env_steps", "eval_return"])),
            ("timing", names(&["episode", "wall_s"])),
            TimingTotal::declared(),
        ]
    }

    fn run(&self, ctx: &StageContext) -> Result<()> {
        run(self, ctx)
    }
}

const EPISODE_COLUMNS: [&str; 11] = [
    "episode",
    "return",
    "length",
    "entropy",
    "alpha",
    "critic_loss",
    "actor_loss",
    "env_steps",
    "updates",
    "eval_return",
    "eval_speed",
];

/// The evaluation's speed from `schedule.eval_speed_from` on (only when that is set).
const EVAL_SPEED_AFTER: &str = "eval_speed_after";

/// Convergence: the first episode whose 10-episode mean return covers 90 % of the way from
/// the first 10 episodes' mean to the last 10's (see [`episodes_to_convergence`]), reported
/// only for a run that passed the plateau test ([`plateau`]): a run still rising at its end
/// has no episode of convergence (NaN), whatever its budget.
const CONVERGENCE_WINDOW: usize = 10;
const CONVERGENCE_FRACTION: f64 = 0.9;

/// The prefix of the `episodes` columns with each reward term's sum per episode.
const TERM_PREFIX: &str = "term_";

/// What a `train` stage will compute, at most (episodes that end early do less).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Workload {
    /// Control steps on the simulator and on the surrogate, evaluation episodes included.
    pub sim_steps: f64,
    pub model_steps: f64,
    pub updates: f64,
}

impl TrainStageConfig {
    /// The reward's terms (eq. 12's on the robot and its surrogate, none on the point mass).
    fn reward_terms(&self) -> &'static [&'static str] {
        match self.env {
            EnvConfig::PointMass { .. } => &[],
            EnvConfig::Softq { .. } | EnvConfig::Surrogate { .. } => &GAIT_TERMS,
        }
    }

    /// `episodes`: [`EPISODE_COLUMNS`], `eval_speed_after` when the schedule asks for it,
    /// then `term_<name>` per reward term.
    fn episode_columns(&self) -> Vec<String> {
        let mut c = names(&EPISODE_COLUMNS);
        if self.schedule.eval_speed_from > 0 {
            c.push(EVAL_SPEED_AFTER.to_string());
        }
        c.extend(
            self.reward_terms()
                .iter()
                .map(|t| format!("{TERM_PREFIX}{t}")),
        );
        c
    }

    pub fn workload(&self) -> Workload {
        let s = &self.schedule;
        let train_steps = (s.episodes * s.max_steps) as f64;
        let evaluations = s.episodes.checked_div(s.eval_every).unwrap_or(0);
        let evals = (evaluations * s.eval_episodes.max(1) * s.max_steps) as f64;
        let updates = (train_steps - s.warmup_steps as f64 + 1.0).clamp(0.0, train_steps)
            * s.updates_per_step as f64;
        let (sim_steps, model_steps) = match self.env {
            EnvConfig::Softq { .. } => (train_steps + evals, 0.0),
            EnvConfig::Surrogate { .. } => (0.0, train_steps + evals),
            EnvConfig::PointMass { .. } => (0.0, 0.0),
        };
        Workload {
            sim_steps,
            model_steps,
            updates,
        }
    }

    /// (observation, action) lengths of the agent (the environment's, plus the previous action
    /// when the schedule appends it): what `run` builds and `plan` prices.
    pub fn agent_dims(&self) -> (usize, usize) {
        let act = match &self.env {
            EnvConfig::Softq { options, .. } => options.action_space.dim(),
            EnvConfig::Surrogate { .. } => 4,
            EnvConfig::PointMass { .. } => 1,
        };
        let obs = match &self.env {
            EnvConfig::PointMass { target } => PointMass::new(*target).obs_dim(),
            _ => crate::sim::OBS_DIM,
        };
        let extra = if self.schedule.append_last_action {
            act
        } else {
            0
        };
        (obs + extra, act)
    }
}

/// The mean entropy estimate of the last 10 episodes that updated the actor (NaN if none did).
fn final_entropy(records: &[EpisodeRecord]) -> f64 {
    let last: Vec<f64> = records
        .iter()
        .rev()
        .map(|r| r.entropy)
        .filter(|e| !e.is_nan())
        .take(10)
        .collect();
    if last.is_empty() {
        f64::NAN
    } else {
        last.iter().sum::<f64>() / last.len() as f64
    }
}

/// Environment steps of an agent's whole history, (simulator, surrogate): its `from` agent's
/// (`start`, that stage's summary) and this run's `steps`.
fn history_steps(env: &EnvConfig, steps: usize, start: Option<&TrainSummary>) -> (f64, f64) {
    let (mut sim, mut model) = start.map_or((0.0, 0.0), |s| (s.sim_steps, s.model_steps));
    match env {
        EnvConfig::Softq { .. } => sim += steps as f64,
        EnvConfig::Surrogate { .. } => model += steps as f64,
        EnvConfig::PointMass { .. } => {}
    }
    (sim, model)
}

fn run(config: &TrainStageConfig, ctx: &StageContext) -> Result<()> {
    let (mut env, mut reward) = build(&config.env, ctx)?;
    let (obs_dim, act_dim) = config.agent_dims();
    assert_eq!(
        act_dim,
        env.action_dim(),
        "agent_dims follows the environment"
    );
    let (mut agent, mut replay, resume) = starting_point(config, ctx, obs_dim, act_dim)?;
    let start = Instant::now();
    let updates0 = agent.updates;
    let episodes = config.schedule.episodes;
    let first = resume.as_ref().map_or(0, |s| s.episodes);
    let mut checkpointer = ctx
        .checkpoint
        .as_ref()
        .map(|c| FolderCheckpoint::new(c.dir.clone(), c.every));
    let mut times = LoopTimes::default();
    let learner = Learner {
        env: env.as_mut(),
        reward: reward.as_mut(),
        agent: &mut agent,
        replay: &mut replay,
    };
    let records = train(
        learner,
        &config.schedule,
        ctx.seed,
        &mut |r| (ctx.progress)(progress_line(r, episodes, first, start, updates0)),
        resume,
        checkpointer.as_mut().map(|c| c as &mut dyn Checkpoint),
        &mut times,
    )
    .map_err(|e| match e {
        TrainError::Diverged(d) => Error::Failed(d.to_string()),
        TrainError::Checkpoint(e) => e,
    })?;
    let wall_s = start.elapsed().as_secs_f64();
    assert_eq!(
        reward.term_names(),
        config.reward_terms(),
        "tables() names the terms"
    );
    write_records(config, &records, ctx.out_dir)?;
    // The starting agent's summary and timing, for the whole history's steps and time.
    let (from, before) = if ctx.inputs.contains_key("from") {
        let summary = ctx.table::<TrainStageConfig, TrainSummary>("from")?;
        let timing = ctx.table::<TrainStageConfig, TimingTotal>("from")?;
        (
            summary.first().copied(),
            timing.first().map_or(0.0, |t| t.agent_wall_s),
        )
    } else {
        (None, 0.0)
    };
    let summary = summarise(config, &records, &agent, from.as_ref(), env.ts());
    TrainSummary::write(&[summary], ctx.out_dir)?;
    // Where this run's loop spent its time (`softq bench train` measures the same parts).
    let total = TimingTotal {
        wall_s,
        agent_wall_s: before + wall_s,
        updates_per_s: (agent.updates - updates0) as f64 / wall_s.max(1e-9),
        update_s: times.update,
        sample_s: times.sample,
        env_s: times.env,
        act_s: times.act,
        eval_s: times.eval,
        checkpoint_s: times.checkpoint,
        other_s: times.reward_replay + times.progress + times.bookkeeping(),
    };
    TimingTotal::write(&[total], ctx.out_dir)?;
    agent.save(ctx.out_dir)?;
    replay.save(ctx.out_dir)
}

/// Where a training stage starts: its checkpoint's agent, replay and loop state when it has
/// one (said on stderr, whatever the progress display), else [`fresh_agent`].
fn starting_point(
    config: &TrainStageConfig,
    ctx: &StageContext,
    obs_dim: usize,
    act_dim: usize,
) -> Result<(Sac, Replay, Option<LoopState>)> {
    let resumed = match &ctx.checkpoint {
        Some(c) => crate::rl::checkpoint::load(&c.dir, ctx.seed, config.sac)?,
        None => None,
    };
    Ok(match resumed {
        Some((agent, replay, state)) => {
            eprintln!(
                "         resuming from {} after episode {} of {}",
                ctx.checkpoint
                    .as_ref()
                    .expect("resumed from one")
                    .dir
                    .display(),
                state.episodes,
                config.schedule.episodes
            );
            (agent, replay, Some(state))
        }
        None => {
            let (agent, replay) = fresh_agent(config, ctx, obs_dim, act_dim)?;
            (agent, replay, None)
        }
    })
}

/// The per-episode tables: `episodes` (with each reward term's sum), `evals` and `timing`.
fn write_records(config: &TrainStageConfig, records: &[EpisodeRecord], dir: &Path) -> Result<()> {
    let col = |f: &dyn Fn(&EpisodeRecord) -> f64| -> Vec<f64> { records.iter().map(f).collect() };
    let mut episodes = Frame::new();
    let values: [Vec<f64>; 11] = [
        col(&|r| r.episode as f64),
        col(&|r| r.episode_return),
        col(&|r| r.length as f64),
        col(&|r| r.entropy),
        col(&|r| r.alpha),
        col(&|r| r.critic_loss),
        col(&|r| r.actor_loss),
        col(&|r| r.env_steps as f64),
        col(&|r| r.updates as f64),
        col(&|r| r.eval_return),
        col(&|r| r.eval_speed),
    ];
    for (name, v) in EPISODE_COLUMNS.iter().zip(values) {
        episodes.push_f64(name, v);
    }
    if config.schedule.eval_speed_from > 0 {
        episodes.push_f64(EVAL_SPEED_AFTER, col(&|r| r.eval_speed_after));
    }
    for (i, name) in config.reward_terms().iter().enumerate() {
        episodes.push_f64(&format!("{TERM_PREFIX}{name}"), col(&|r| r.terms[i]));
    }
    episodes.write(dir, "episodes")?;
    let evaluated: Vec<_> = records.iter().filter(|r| !r.eval_return.is_nan()).collect();
    let mut evals = Frame::new();
    evals.push_f64(
        "episode",
        evaluated.iter().map(|r| r.episode as f64).collect(),
    );
    evals.push_f64(
        "env_steps",
        evaluated.iter().map(|r| r.env_steps as f64).collect(),
    );
    evals.push_f64(
        "eval_return",
        evaluated.iter().map(|r| r.eval_return).collect(),
    );
    evals.write(dir, "evals")?;
    let mut timing = Frame::new();
    timing.push_f64("episode", col(&|r| r.episode as f64));
    timing.push_f64("wall_s", col(&|r| r.wall_s));
    timing.write(dir, "timing")
}

/// What the run came to: its last and best evaluations, convergence and plateau, the final
/// temperature and entropy, and the steps of the agent's whole history (`from`: the starting
/// agent's summary).
fn summarise(
    config: &TrainStageConfig,
    records: &[EpisodeRecord],
    agent: &Sac,
    from: Option<&TrainSummary>,
    ts: f64,
) -> TrainSummary {
    let evals: Vec<&EpisodeRecord> = records.iter().filter(|r| !r.eval_return.is_nan()).collect();
    let env_steps = records.last().map_or(0, |r| r.env_steps);
    let (sim_steps, model_steps) = history_steps(&config.env, env_steps, from);
    let returns: Vec<f64> = records.iter().map(|r| r.episode_return).collect();
    let plateau = plateau(&returns);
    TrainSummary {
        episodes: records.len() as f64,
        env_steps: env_steps as f64,
        updates: agent.updates as f64,
        final_eval_return: evals.last().map_or(f64::NAN, |r| r.eval_return),
        best_eval_return: evals.iter().map(|r| r.eval_return).fold(f64::NAN, f64::max),
        final_eval_speed: evals.last().map_or(f64::NAN, |r| r.eval_speed),
        steps_to_threshold: config
            .threshold
            .and_then(|t| steps_to_threshold(records, t))
            .map_or(f64::NAN, |s| s as f64),
        episodes_to_convergence: episodes_to_convergence(
            &returns,
            CONVERGENCE_WINDOW,
            CONVERGENCE_FRACTION,
        )
        .filter(|_| plateau.is_some_and(|p| p.converged))
        .map_or(f64::NAN, |e| e as f64),
        converged: plateau.map_or(0.0, |p| f64::from(u8::from(p.converged))),
        plateau_slope: plateau.map_or(f64::NAN, |p| p.slope),
        plateau_slope_ci: plateau.map_or(f64::NAN, |p| p.half_width),
        final_alpha: agent.alpha(),
        final_entropy: final_entropy(records),
        sim_steps,
        model_steps,
        sim_seconds: sim_steps * ts,
    }
}
