//! The surrogate as an environment: the same observation layout (normalised roll, pitch, yaw,
//! velocities, foot forces), the same training noise and termination rules as the simulator,
//! stepped by the network instead of physics. [`SurrogateBatch`] steps many copies at once
//! (one batched network call per step).

use super::model::STATE;
use super::Surrogate;
use crate::env::{add_noise, termination};
use crate::env::{Env, Info, Step};
use crate::gait::REST_TROT;
use crate::rng::{streams, Stream};
use crate::robot::Robot;

/// One copy's state: the window of (s, a) rows the network sees, and the current state.
#[derive(Debug, Clone)]
struct Lane {
    history: Vec<Vec<f64>>,
    state: Vec<f64>,
    t: f64,
    noise: Stream,
}

/// Many surrogate environments stepped together.
pub struct SurrogateBatch {
    model: Surrogate,
    robot: Robot,
    /// The initial (noise-free) observation s0.
    s0: Vec<f64>,
    noise: bool,
    lanes: Vec<Lane>,
}

impl SurrogateBatch {
    /// `lanes` copies starting from observation `s0` (the simulator's settled start).
    pub fn new(model: Surrogate, robot: &Robot, s0: Vec<f64>, noise: bool, lanes: usize) -> Self {
        assert_eq!(s0.len(), STATE, "initial observation length");
        let mut b = SurrogateBatch {
            model,
            robot: robot.clone(),
            s0,
            noise,
            lanes: Vec::new(),
        };
        b.lanes = (0..lanes).map(|i| b.fresh(i as u64)).collect();
        b
    }

    fn fresh(&self, seed: u64) -> Lane {
        let mut row = self.s0.clone();
        row.extend_from_slice(&REST_TROT);
        Lane {
            history: vec![row; self.model.arch.window()],
            state: self.s0.clone(),
            t: 0.0,
            noise: Stream::new(seed, streams::NOISE),
        }
    }

    /// Restarts lane `i` with noise seed `seed`; returns its observation.
    pub fn reset_lane(&mut self, i: usize, seed: u64) -> Vec<f64> {
        self.lanes[i] = self.fresh(seed);
        let state = self.lanes[i].state.clone();
        self.observe(i, &state)
    }

    pub fn lanes(&self) -> usize {
        self.lanes.len()
    }

    fn observe(&mut self, i: usize, state: &[f64]) -> Vec<f64> {
        let mut obs = state.to_vec();
        if self.noise {
            add_noise(&mut obs, &self.robot.sensing, &mut self.lanes[i].noise);
        }
        obs
    }

    /// Steps every lane with its action (one network call).
    pub fn step_all(&mut self, actions: &[Vec<f64>]) -> Vec<Step> {
        assert_eq!(actions.len(), self.lanes.len(), "one action per lane");
        let windows: Vec<Vec<Vec<f64>>> = self
            .lanes
            .iter_mut()
            .zip(actions)
            .map(|(lane, a)| {
                let mut row = lane.state.clone();
                row.extend(a.iter().map(|v| v.clamp(0.0, 1.0)));
                lane.history.remove(0);
                lane.history.push(row);
                lane.history.clone()
            })
            .collect();
        let next = self.model.predict(&windows);
        let ts = self.robot.ts;
        let mut out = Vec::with_capacity(next.len());
        for (i, state) in next.into_iter().enumerate() {
            self.lanes[i].t += ts;
            self.lanes[i].state = state.clone();
            let obs = self.observe(i, &state);
            let sens = &self.robot.sensing;
            let rpy = [0, 1, 2].map(|k| state[k] / sens.gain_angle[k]);
            let velocity = [3, 4, 5].map(|k| state[k] / sens.gain_velocity);
            let foot_force = [6, 7, 8, 9].map(|k| state[k] / sens.gain_force);
            // The surrogate predicts no leg pose, so only roll and pitch can end an episode.
            let termination = termination(rpy, None, &self.robot.termination);
            out.push(Step {
                obs,
                done: termination.is_some(),
                info: Info {
                    t: self.lanes[i].t,
                    rpy,
                    rates: [0.0; 3],
                    velocity,
                    foot_force,
                    pair_bends: [actions[i][0], actions[i][2]].map(|v| v.clamp(0.0, 1.0)),
                    body: None,
                    termination,
                },
            });
        }
        out
    }
}

/// One surrogate environment behind the [`Env`] interface.
pub struct SurrogateEnv(pub SurrogateBatch);

impl SurrogateEnv {
    pub fn new(model: Surrogate, robot: &Robot, s0: Vec<f64>, noise: bool) -> SurrogateEnv {
        SurrogateEnv(SurrogateBatch::new(model, robot, s0, noise, 1))
    }
}

impl Env for SurrogateEnv {
    fn obs_dim(&self) -> usize {
        STATE
    }

    fn action_dim(&self) -> usize {
        4
    }

    fn ts(&self) -> f64 {
        self.0.robot.ts
    }

    fn reset(&mut self, seed: u64) -> Vec<f64> {
        self.0.reset_lane(0, seed)
    }

    fn step(&mut self, action: &[f64]) -> Step {
        self.0.step_all(&[action.to_vec()]).pop().expect("one lane")
    }

    fn rest_action(&self) -> Vec<f64> {
        REST_TROT.to_vec()
    }
}
