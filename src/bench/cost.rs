//! The costs `plan` prices stages with, measured on this machine on first use.

use super::*;

/// Wall time over which an update's cost is measured, unless [`MEASURE_CYCLES`] cycles of the
/// actor's period take less.
const MEASURE_S: f64 = 0.5;
/// Enough cycles for a stable median of a fast update (the quick profile's networks take
/// microseconds: half a second of them was a third of pricing its run); the paper's take
/// milliseconds, where half a second binds first.
const MEASURE_CYCLES: usize = 200;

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
    /// The one-thread FMA peak, GFLOP/s, measured once after the first cost: on a busy host it
    /// is lower and every price higher (`plan` prints it, so a price can be judged).
    fma_peak: Option<f64>,
}

impl CostModel {
    /// The one-thread FMA peak beside the costs (measured on the first call after a cost was;
    /// none before any, or on a machine without FMA).
    pub fn fma_peak(&mut self) -> Option<f64> {
        let priced = !(self.update_ms.is_empty()
            && self.sim_step_ms.is_empty()
            && self.fit_step_ms.is_empty());
        if priced && self.fma_peak.is_none() {
            let kernel = crate::tensor::gemm::Kernel::best();
            self.fma_peak = Some(crate::tensor::gemm::fma_peak_gflops(kernel, 1));
        }
        self.fma_peak.filter(|p| p.is_finite())
    }

    /// ms per update of agents with `config` and these dimensions (measured once): the median
    /// over whole cycles of the actor's period, so its share is counted at its rate, timed for
    /// half a second or 200 cycles (a few updates read a machine's noise: 2 of them gave 5.7 to
    /// 9.9 h for the same 48 stages on one quiet machine).
    pub fn update_ms(&mut self, config: &SacConfig, obs_dim: usize, act_dim: usize) -> f64 {
        let key = (obs_dim, act_dim, format!("{config:?}"));
        if let Some((_, ms)) = self.update_ms.iter().find(|(k, _)| *k == key) {
            return *ms;
        }
        let cycle = config.policy_every.max(1);
        let limits = (MEASURE_S, MEASURE_CYCLES * cycle);
        let ms = update_times(*config, obs_dim, act_dim, cycle, 1, limits).ms;
        let mut cycles: Vec<f64> = ms
            .chunks_exact(cycle)
            .map(|c| c.iter().sum::<f64>() / cycle as f64)
            .collect();
        cycles.sort_by(f64::total_cmp);
        let median = cycles[cycles.len() / 2];
        self.update_ms.push((key, median));
        median
    }

    /// ms per simulator control step of `robot` under the expert trot (measured once: the
    /// median of three runs of 2 simulated seconds). Measured once per control period, physics
    /// settings, leg segment count and sensor set: what sets the work of a step (the bodies
    /// and joints rapier solves, its substeps and iterations). Robots that differ only in
    /// masses, gains or friction (the stand-in's deviations, the servo travel) share the
    /// measurement: each would cost 0.4 s to price, 20 of them in the quick profile.
    pub fn sim_step_ms(&mut self, robot: &Robot) -> f64 {
        let p = &robot.physics;
        let key = format!(
            "{} {} {} {} {}",
            robot.ts,
            p.substep,
            p.solver_iterations,
            robot.mech.segments,
            robot.sensors.is_some()
        );
        if let Some((_, ms)) = self.sim_step_ms.iter().find(|(k, _)| *k == key) {
            return *ms;
        }
        let ms = robot.ts * 1e3 / sim_run(robot, 2.0, 3).real_time_factor;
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
