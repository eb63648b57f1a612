//! The agent a `train` stage starts from (a new one, or its `from` agent with the
//! post-training ablations applied); its checkpoints are [`crate::rl::checkpoint`]'s.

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
