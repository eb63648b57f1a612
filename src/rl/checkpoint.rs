//! A training loop's checkpoints in a folder (a `train` stage's `cache/train/.ckpt-<hash>`,
//! the training benchmark's scratch folder): the agent, its stream positions, the replay
//! buffer and the loop's state, through [`crate::artifact::checkpoint`].

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::replay::Replay;
use super::sac::{Sac, SacConfig};
use super::train::{Checkpoint, LoopState};
use crate::error::Result;

/// A checkpoint of a training loop: the agent (as `Sac::save`), its stream positions, the
/// replay buffer and the loop's state; `loop.toml` is written last, so a folder with it is
/// complete. Each save goes to `<dir>.new`, which then replaces `<dir>`.
pub struct FolderCheckpoint {
    dir: std::path::PathBuf,
    every: usize,
}

impl FolderCheckpoint {
    /// Checkpoints into `dir` every `every` episodes.
    pub fn new(dir: std::path::PathBuf, every: usize) -> FolderCheckpoint {
        FolderCheckpoint { dir, every }
    }
}

#[derive(Serialize, Deserialize)]
struct LoopToml {
    #[serde(with = "crate::artifact::checkpoint::positions")]
    agent_streams: [u128; 2],
    state: LoopState,
}

impl Checkpoint for FolderCheckpoint {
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
/// The agent continues with `config` (the stage's hyperparameters).
pub fn load(dir: &Path, seed: u64, config: SacConfig) -> Result<Option<(Sac, Replay, LoopState)>> {
    let Some((dir, saved)) = crate::artifact::checkpoint::load::<LoopToml>(dir, "loop.toml")?
    else {
        return Ok(None);
    };
    let mut agent = Sac::load(&dir, seed)?;
    agent.set_config(config);
    agent.seek_streams(saved.agent_streams);
    let replay = Replay::load(&dir)?;
    Ok(Some((agent, replay, saved.state)))
}
