//! The simulator as an [`Env`]: action spaces, normalised (noisy) observations, termination.

use serde::{Deserialize, Serialize};

use super::{Sim, State};
use crate::env::{BodyInfo, Env, Info, Step, Termination};
use crate::gait::Trot4;
use crate::robot::{ActionGains, Robot};
use crate::rng::{streams, Stream};

/// How actions drive the robot.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionSpace {
    /// [α_b1, z_l1, α_b2, z_l2] ∈ [0, 1]⁴, the paper's trot parametrisation (§3.2): each pair
    /// of diagonal legs through the action mapping and eq. 2.
    #[default]
    Trot4,
    /// Three tendon displacements per leg (FL, FR, RR, RL × A, B, C) ∈ [0, 1]¹², the
    /// 12-motor action space of the paper's predecessor. a maps linearly onto the range of
    /// displacements the trot space reaches with the same gains:
    /// [−R_d·c·gain_b, R_d·c·gain_b + gain_z].
    Motors12,
}

impl ActionSpace {
    pub fn dim(self) -> usize {
        match self {
            ActionSpace::Trot4 => 4,
            ActionSpace::Motors12 => 12,
        }
    }
}

/// Everything about an environment beyond the robot file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EnvOptions {
    pub action_space: ActionSpace,
    /// Which action gains: RL training (default) or data collection [S].
    pub gains: ActionGains,
    /// Add the paper's training noise to the observations.
    pub noise: bool,
    /// Replace the four foot forces by binary contacts (1 above the threshold) [S, P].
    pub binary_contacts: bool,
}

impl EnvOptions {
    /// Trot actions with the training gains, no noise, force observations.
    pub fn training(robot: &Robot) -> EnvOptions {
        EnvOptions {
            action_space: ActionSpace::Trot4,
            gains: robot.actions,
            noise: false,
            binary_contacts: false,
        }
    }
}

/// Observation length: roll, pitch, yaw, v_x, v_y, v_z, four foot forces [P] §3.2.
pub const OBS_DIM: usize = 10;

/// The simulated SoftQ behind the [`Env`] interface.
pub struct SoftqEnv {
    robot: Robot,
    options: EnvOptions,
    /// The settled initial state, cloned at every reset (building and settling costs 0.5 s of
    /// simulation; every episode starts from the same s0).
    initial: Sim,
    sim: Sim,
    noise: Stream,
}

impl SoftqEnv {
    pub fn new(robot: &Robot, options: EnvOptions) -> SoftqEnv {
        let initial = Sim::new(robot);
        SoftqEnv {
            robot: robot.clone(),
            options,
            sim: initial.clone(),
            initial,
            noise: Stream::new(0, streams::NOISE),
        }
    }

    /// The underlying simulator (for traces and pictures).
    pub fn sim(&self) -> &Sim {
        &self.sim
    }

    fn command(&mut self, action: &[f64]) {
        assert_eq!(action.len(), self.options.action_space.dim(), "action length");
        let a: Vec<f64> = action.iter().map(|v| v.clamp(0.0, 1.0)).collect();
        let g = &self.options.gains;
        match self.options.action_space {
            ActionSpace::Trot4 => {
                let poses = Trot4([a[0], a[1], a[2], a[3]]).leg_poses(g, &self.robot.leg);
                self.sim.set_pose_command(poses);
            }
            ActionSpace::Motors12 => {
                let r = self.robot.leg.r_d * self.robot.leg.bend_correction * g.gain_b;
                let (lo, hi) = (-r, r + g.gain_z);
                let d = [0, 1, 2, 3].map(|leg| [0, 1, 2].map(|i| lo + a[3 * leg + i] * (hi - lo)));
                self.sim.set_tendon_command(d);
            }
        }
    }

    /// Normalised observation of a state, with noise if enabled.
    fn observe(&mut self, s: &State) -> Vec<f64> {
        let sens = &self.robot.sensing;
        let mut obs = Vec::with_capacity(OBS_DIM);
        obs.extend((0..3).map(|i| s.rpy[i] * sens.gain_angle[i]));
        obs.extend(s.velocity.iter().map(|v| v * sens.gain_velocity));
        if self.options.binary_contacts {
            obs.extend(
                s.foot_force
                    .iter()
                    .map(|&f| f64::from(u8::from(f > sens.contact_threshold))),
            );
        } else {
            obs.extend(s.foot_force.iter().map(|f| f * sens.gain_force));
        }
        if self.options.noise {
            let sd = [
                sens.noise_var_angle,
                sens.noise_var_velocity,
                sens.noise_var_force,
            ]
            .map(libm::sqrt);
            for (i, o) in obs.iter_mut().enumerate() {
                let group = match i {
                    0..3 => 0,
                    3..6 => 1,
                    _ => 2,
                };
                *o += sd[group] * self.noise.normal();
            }
        }
        obs
    }

    fn termination(&self, s: &State) -> Option<Termination> {
        let t = &self.robot.termination;
        if s.rpy[0].abs() > t.max_roll {
            Some(Termination::Roll)
        } else if s.rpy[1].abs() > t.max_pitch {
            Some(Termination::Pitch)
        } else if s.poses.iter().any(|p| p.alpha_b > t.max_bend) {
            Some(Termination::Bend)
        } else {
            None
        }
    }
}

impl Env for SoftqEnv {
    fn obs_dim(&self) -> usize {
        OBS_DIM
    }

    fn action_dim(&self) -> usize {
        self.options.action_space.dim()
    }

    fn ts(&self) -> f64 {
        self.robot.ts
    }

    fn reset(&mut self, seed: u64) -> Vec<f64> {
        self.sim = self.initial.clone();
        self.noise = Stream::new(seed, streams::NOISE);
        let s = self.sim.state();
        self.observe(&s)
    }

    fn step(&mut self, action: &[f64]) -> Step {
        self.command(action);
        self.sim.step_control();
        let s = self.sim.state();
        let obs = self.observe(&s);
        let termination = self.termination(&s);
        Step {
            obs,
            done: termination.is_some(),
            info: Info {
                t: s.t,
                rpy: s.rpy,
                rates: s.rates,
                velocity: s.velocity,
                foot_force: s.foot_force,
                body: Some(BodyInfo {
                    position: s.position,
                    feet_body: s.feet_body,
                    power_mech: s.power_mech,
                    power_loss: s.power_loss,
                    energy: s.energy,
                    mass: self.robot.mass(),
                    alpha_b: s.poses.map(|p| p.alpha_b),
                }),
                termination,
            },
        }
    }
}
