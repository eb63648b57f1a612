//! The agent a `train` stage starts from (a new one, or its `from` agent with the
//! post-training ablations applied) and its checkpoints.

use super::*;

/// The agent and replay a training stage starts from: its `from` input's (post-training) or
/// new ones.
pub(super) fn fresh_agent(
    config: &TrainStageConfig,
    ctx: &StageContext,
    obs_dim: usize,
    act_dim: usize,
) -> Result<(Sac, Replay)> {
    Ok(match ctx.inputs.get("from").map(|i| &i.dir) {
        Some(dir) => {
            let mut agent = Sac::load(dir, ctx.seed)?;
            if (agent.obs_dim, agent.act_dim) != (obs_dim, act_dim) {
                return Err(Error::failed(format!(
                    "the starting agent has {}×{} inputs×actions, this environment {}×{}",
                    agent.obs_dim, agent.act_dim, obs_dim, act_dim
                )));
            }
            // The hyperparameters of this stage apply from here on, optimisers included.
            agent.set_config(config.sac);
            if let Some(alpha) = config.restart_alpha {
                agent.restart_temperature(alpha);
            }
            if config.fresh_critics {
                agent.fresh_critics(ctx.seed);
            }
            if config.fresh_actor {
                agent.fresh_actor(ctx.seed);
            }
            if config.fresh_critic_optimiser {
                agent.fresh_critic_optimiser();
            }
            let replay = if config.keep_replay {
                Replay::load(dir)?
            } else {
                Replay::new(config.sac.replay_capacity, obs_dim, act_dim)
            };
            (agent, replay)
        }
        None => (
            Sac::new(obs_dim, act_dim, config.sac, ctx.seed),
            Replay::new(config.sac.replay_capacity, obs_dim, act_dim),
        ),
    })
}

/// A checkpoint of a training stage: the agent (as `Sac::save`), its stream positions, the
/// replay buffer and the loop's state; `loop.toml` is written last, so a folder with it is
/// complete. Each save goes to `<dir>.new`, which then replaces `<dir>`.
pub(crate) struct StageCheckpoint {
    dir: std::path::PathBuf,
    every: usize,
}

impl StageCheckpoint {
    /// Checkpoints into `dir` every `every` episodes.
    pub(crate) fn new(dir: std::path::PathBuf, every: usize) -> StageCheckpoint {
        StageCheckpoint { dir, every }
    }
}

#[derive(Serialize, Deserialize)]
struct LoopToml {
    #[serde(with = "crate::artifact::checkpoint::positions")]
    agent_streams: [u128; 2],
    state: LoopState,
}

impl Checkpoint for StageCheckpoint {
    fn every(&self) -> usize {
        self.every
    }

    fn save(&mut self, agent: &mut Sac, replay: &Replay, state: &LoopState) -> Result<()> {
        let marker = LoopToml {
            agent_streams: agent.stream_positions(),
            state: state.clone(),
        };
        crate::artifact::checkpoint::save(&self.dir, "loop.toml", &marker, |new| {
            agent.save(new)?;
            replay.save(new)
        })
    }
}

/// The newest complete checkpoint in `dir` (or in `<dir>.new`, when a kill fell between
/// removing the old one and renaming the new one), restored.
pub(super) fn load_checkpoint(
    dir: &Path,
    seed: u64,
    config: &TrainStageConfig,
) -> Result<Option<(Sac, Replay, LoopState)>> {
    let Some((dir, saved)) = crate::artifact::checkpoint::load::<LoopToml>(dir, "loop.toml")?
    else {
        return Ok(None);
    };
    let mut agent = Sac::load(&dir, seed)?;
    agent.set_config(config.sac);
    agent.seek_streams(saved.agent_streams);
    let replay = Replay::load(&dir)?;
    Ok(Some((agent, replay, saved.state)))
}
