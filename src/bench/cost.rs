//! The costs `plan` prices stages with, measured on this machine on first use.

use super::*;

/// Measured costs behind a time estimate of training stages, on this machine now.
#[derive(Default)]
pub struct CostModel {
    /// Mean ms per update on one thread (actor updates included at their rate), by agent
    /// shape and config.
    update_ms: Vec<((usize, usize, String), f64)>,
    /// ms per simulator control step (physics and observation), by robot.
    sim_step_ms: Vec<(String, f64)>,
    /// ms per surrogate training step and per held-out forward, by network and minibatch.
    fit_step_ms: Vec<((Arch, usize), (f64, f64))>,
}

impl CostModel {
    /// Mean ms per update of agents with `config` and these dimensions (measured once).
    pub fn update_ms(&mut self, config: &SacConfig, obs_dim: usize, act_dim: usize) -> f64 {
        let key = (obs_dim, act_dim, format!("{config:?}"));
        if let Some((_, ms)) = self.update_ms.iter().find(|(k, _)| *k == key) {
            return *ms;
        }
        // Whole cycles of the actor's period, so its share is counted at its rate.
        let n = 2 * config.policy_every.max(1);
        let ms = update_times(*config, obs_dim, act_dim, n, 1).ms;
        let mean = ms.iter().sum::<f64>() / n as f64;
        self.update_ms.push((key, mean));
        mean
    }

    /// ms per simulator control step of `robot` under the expert trot (measured once).
    pub fn sim_step_ms(&mut self, robot: &Robot) -> f64 {
        let key = format!("{robot:?}");
        if let Some((_, ms)) = self.sim_step_ms.iter().find(|(k, _)| *k == key) {
            return *ms;
        }
        let ms = robot.ts * 1e3 / sim_run(robot, 1.0, 1).real_time_factor;
        self.sim_step_ms.push((key, ms));
        ms
    }

    /// ms per training step (with its Adam step) and per held-out forward of a surrogate of
    /// `arch` on minibatches of `batch`, on one thread (measured once).
    pub fn fit_step_ms(&mut self, arch: Arch, batch: usize) -> (f64, f64) {
        if let Some((_, ms)) = self.fit_step_ms.iter().find(|(k, _)| *k == (arch, batch)) {
            return *ms;
        }
        let ms = fit_step_ms(arch, batch, 1);
        self.fit_step_ms.push(((arch, batch), ms));
        ms
    }
}
