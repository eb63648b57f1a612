//! `train`: SAC on an environment named in the spec, optionally starting from another `train`
//! stage's agent (`from`, for post-training), writing
//! - `episodes`: one row per episode (return, length, entropy estimate, temperature, losses,
//!   environment steps, updates, evaluation return or NaN);
//! - `evals`: the evaluated episodes only (for learning curves);
//! - `timing`: wall time per episode (a measurement: left out of the artifact digest);
//! - `table`: a one-row summary (final and best evaluation return, steps to the threshold);
//! - the agent: `actor.safetensors`, `critics.safetensors`, `optimiser.safetensors`,
//!   `agent.toml`, and its replay buffer (`replay.safetensors`, `replay.toml`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use toml::Spanned;

use super::{names, InputRef, Resolved, Stage, StageContext, Tables};
use crate::artifact::Frame;
use crate::env::Env;
use crate::error::{Error, InputError, IoContext, Result};
use crate::input::Source;
use crate::nn::safetensors;
use crate::rl::point_mass::{DistanceReward, PointMass};
use crate::rl::replay::Replay;
use crate::rl::reward::{GaitReward, GaitRewardConfig};
use crate::rl::sac::{Sac, SacConfig};
use crate::rl::train::{steps_to_threshold, train, Reward, TrainConfig};
use crate::robot::Robot;
use crate::sim::{ActionSpace, EnvOptions, SoftqEnv};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Raw {
    env: RawEnv,
    sac: Option<Spanned<SacConfig>>,
    schedule: Option<Spanned<TrainConfig>>,
    /// Evaluation return counted as "learned" (for `steps_to_threshold`).
    threshold: Option<f64>,
    /// A `train` stage whose agent this one starts from.
    from: Option<Spanned<String>>,
    /// Also start from that agent's replay buffer.
    #[serde(default)]
    keep_replay: bool,
}

#[derive(Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
enum RawEnv {
    /// The test task of [`crate::rl::point_mass`].
    PointMass {
        #[serde(default = "one")]
        target: f64,
    },
    /// The simulated SoftQ with the paper's gait reward (eq. 12).
    Softq {
        robot: String,
        #[serde(default)]
        action_space: ActionSpace,
        #[serde(default)]
        noise: bool,
        #[serde(default)]
        binary_contacts: bool,
        #[serde(default)]
        reward: GaitRewardConfig,
    },
}

fn one() -> f64 {
    1.0
}

/// The environment, resolved (robot values included, so they are hashed).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EnvConfig {
    PointMass {
        target: f64,
    },
    Softq {
        robot: Box<Robot>,
        options: EnvOptions,
        reward: GaitRewardConfig,
    },
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrainStageConfig {
    pub env: EnvConfig,
    pub sac: SacConfig,
    pub schedule: TrainConfig,
    pub threshold: Option<f64>,
    pub keep_replay: bool,
}

impl Stage for TrainStageConfig {
    const KIND: &'static str = "train";
    const VERSION: u32 = 3;
    type Raw = Raw;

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
        let schedule = match raw.schedule {
            Some(s) => {
                check(s.span(), s.get_ref().problems())?;
                s.into_inner()
            }
            None => TrainConfig::default(),
        };
        let env = match raw.env {
            RawEnv::PointMass { target } => EnvConfig::PointMass { target },
            RawEnv::Softq {
                robot,
                action_space,
                noise,
                binary_contacts,
                mut reward,
            } => {
                let robot = Robot::load(&PathBuf::from(&robot))?;
                let mut options = EnvOptions::training(&robot);
                options.action_space = action_space;
                options.noise = noise;
                options.binary_contacts = binary_contacts;
                reward.ts = robot.ts;
                EnvConfig::Softq {
                    robot: Box::new(robot),
                    options,
                    reward,
                }
            }
        };
        let inputs = raw
            .from
            .map(|f| InputRef::new("from", f, &[TrainStageConfig::KIND]))
            .into_iter()
            .collect();
        Ok(Resolved {
            config: TrainStageConfig {
                env,
                sac,
                schedule,
                threshold: raw.threshold,
                keep_replay: raw.keep_replay,
            },
            inputs,
        })
    }

    fn uses_seed(&self) -> bool {
        true
    }

    fn tables(&self) -> Tables {
        vec![
            ("table", names(&SUMMARY_COLUMNS)),
            ("episodes", names(&EPISODE_COLUMNS)),
            ("evals", names(&["episode", "env_steps", "eval_return"])),
            ("timing", names(&["episode", "wall_s"])),
        ]
    }

    fn run(&self, ctx: &StageContext) -> Result<()> {
        run(self, ctx)
    }
}

const EPISODE_COLUMNS: [&str; 10] = [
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
];

const SUMMARY_COLUMNS: [&str; 7] = [
    "episodes",
    "env_steps",
    "updates",
    "final_eval_return",
    "best_eval_return",
    "steps_to_threshold",
    "final_alpha",
];

/// The environment and its reward.
fn build(env: &EnvConfig) -> (Box<dyn Env>, Box<dyn Reward>) {
    match env {
        EnvConfig::PointMass { target } => {
            (Box::new(PointMass::new(*target)), Box::new(DistanceReward))
        }
        EnvConfig::Softq {
            robot,
            options,
            reward,
        } => (
            Box::new(SoftqEnv::new(robot, *options)),
            Box::new(GaitReward::new(*reward)),
        ),
    }
}

/// Saves a replay buffer next to an agent.
fn save_replay(dir: &Path, replay: &Replay) -> Result<()> {
    let mut t = safetensors::Tensors::new();
    let rows = replay.capacity;
    for (name, data, cols) in [
        ("obs", &replay.obs, replay.obs_dim),
        ("act", &replay.act, replay.act_dim),
        ("reward", &replay.reward, 1),
        ("next_obs", &replay.next_obs, replay.obs_dim),
        ("done", &replay.done, 1),
    ] {
        t.insert(name.to_string(), (vec![rows, cols], data.clone()));
    }
    crate::artifact::write_atomic(
        &dir.join("replay.safetensors"),
        &safetensors::tensors_to_bytes(&t, &BTreeMap::new()),
    )?;
    let meta = format!(
        "capacity = {}\nobs_dim = {}\nact_dim = {}\nlen = {}\nhead = {}\n",
        replay.capacity, replay.obs_dim, replay.act_dim, replay.len, replay.head
    );
    crate::artifact::write_atomic(&dir.join("replay.toml"), meta.as_bytes())
}

#[derive(Deserialize)]
struct ReplayToml {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    len: usize,
    head: usize,
}

fn load_replay(dir: &Path) -> Result<Replay> {
    let path = dir.join("replay.toml");
    let text = std::fs::read_to_string(&path).ctx(|| format!("reading {}", path.display()))?;
    let m: ReplayToml = toml::from_str(&text)
        .map_err(|e| InputError::at_path(&path, format!("not a replay description: {e}")))?;
    let tpath = dir.join("replay.safetensors");
    let bytes = std::fs::read(&tpath).ctx(|| format!("reading {}", tpath.display()))?;
    let t = safetensors::parse(&bytes, &tpath)?;
    let mut r = Replay::new(m.capacity, m.obs_dim, m.act_dim);
    let take = |name: &str, dst: &mut Vec<f32>| -> Result<()> {
        match t.get(name) {
            Some((_, v)) if v.len() == dst.len() => {
                dst.copy_from_slice(v);
                Ok(())
            }
            _ => Err(
                InputError::at_path(&tpath, format!("tensor `{name}` missing or wrong size"))
                    .into(),
            ),
        }
    };
    take("obs", &mut r.obs)?;
    take("act", &mut r.act)?;
    take("reward", &mut r.reward)?;
    take("next_obs", &mut r.next_obs)?;
    take("done", &mut r.done)?;
    r.len = m.len;
    r.head = m.head;
    Ok(r)
}

fn run(config: &TrainStageConfig, ctx: &StageContext) -> Result<()> {
    let (mut env, mut reward) = build(&config.env);
    let extra = if config.schedule.append_last_action {
        env.action_dim()
    } else {
        0
    };
    let obs_dim = env.obs_dim() + extra;
    let (mut agent, mut replay) = match ctx.inputs.get("from").map(|i| &i.dir) {
        Some(dir) => {
            let mut agent = Sac::load(dir, ctx.seed)?;
            if (agent.obs_dim, agent.act_dim) != (obs_dim, env.action_dim()) {
                return Err(Error::failed(format!(
                    "the starting agent has {}×{} inputs×actions, this environment {}×{}",
                    agent.obs_dim,
                    agent.act_dim,
                    obs_dim,
                    env.action_dim()
                )));
            }
            // The hyperparameters of this stage apply from here on.
            agent.config = config.sac;
            let replay = if config.keep_replay {
                load_replay(dir)?
            } else {
                Replay::new(config.sac.replay_capacity, obs_dim, env.action_dim())
            };
            (agent, replay)
        }
        None => (
            Sac::new(obs_dim, env.action_dim(), config.sac, ctx.seed),
            Replay::new(config.sac.replay_capacity, obs_dim, env.action_dim()),
        ),
    };
    let records = train(
        env.as_mut(),
        reward.as_mut(),
        &mut agent,
        &mut replay,
        &config.schedule,
        ctx.seed,
    );

    let mut episodes = Frame::new();
    let col = |f: &dyn Fn(&crate::rl::train::EpisodeRecord) -> f64| -> Vec<f64> {
        records.iter().map(f).collect()
    };
    let values: [Vec<f64>; 10] = [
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
    ];
    for (name, v) in EPISODE_COLUMNS.iter().zip(values) {
        episodes.push_f64(name, v);
    }
    episodes.write(ctx.out_dir, "episodes")?;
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
    evals.write(ctx.out_dir, "evals")?;
    let mut timing = Frame::new();
    timing.push_f64("episode", col(&|r| r.episode as f64));
    timing.push_f64("wall_s", col(&|r| r.wall_s));
    timing.write(ctx.out_dir, "timing")?;

    let evals: Vec<f64> = records
        .iter()
        .map(|r| r.eval_return)
        .filter(|v| !v.is_nan())
        .collect();
    let last = records.last();
    let summary = [
        records.len() as f64,
        last.map_or(0.0, |r| r.env_steps as f64),
        agent.updates as f64,
        evals.last().copied().unwrap_or(f64::NAN),
        evals.iter().copied().fold(f64::NAN, f64::max),
        config
            .threshold
            .and_then(|t| steps_to_threshold(&records, t))
            .map_or(f64::NAN, |s| s as f64),
        agent.alpha(),
    ];
    let mut table = Frame::new();
    for (name, v) in SUMMARY_COLUMNS.iter().zip(summary) {
        table.push_f64(name, vec![v]);
    }
    table.write(ctx.out_dir, "table")?;
    agent.save(ctx.out_dir)?;
    save_replay(ctx.out_dir, &replay)
}
