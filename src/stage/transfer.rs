//! `transfer`: why a policy trained on the surrogate does what it does on the simulator. A
//! `train` stage's agent (mean action, noise off, from the settled s0) is run for `steps`
//! control steps
//! - closed loop on the simulator (`sim_*`),
//! - closed loop on the `fit` stage's surrogate, from the `data` collection's s0
//!   (`surrogate_*`),
//! - open loop on the surrogate with the simulator run's actions (`open_loop_*`: the
//!   surrogate's multi-step prediction of that run),
//! - and, teacher-forced along the simulator run, the surrogate's one-step prediction of each
//!   next state from the simulator's own states and actions (`one_step_*`: the model's error
//!   on the states this policy visits).
//!
//! Writes `trace` (per step: each of the 10 state components of every run, both runs'
//! actions) and `table` (mean forward speeds of the three runs, the one-step RMSE per
//! component in normalised observation units, the time the two closed-loop speeds first differ
//! by more than 0.05 m/s). The simulator runs at the RL training gains, as the MBRL agent's
//! evaluation and post-training do [S], or with `gains = "collection"` at the gains the
//! surrogate's data were collected with, which separates the gains' mismatch from the model's.
//! Both runs observe analog foot forces without noise (the surrogate's observations), also
//! for an agent trained with binary contacts.

use std::ops::ControlFlow;

use serde::{Deserialize, Serialize};
use toml::Spanned;

use super::collect::STATE_NAMES;
use super::evaluate::Driver;
use super::schema::{table, Table, Writes};
use super::train::collection_s0;
use super::{episode_steps, CollectStageConfig, FitStageConfig, TrainStageConfig};
use super::{InputRef, Resolved, Stage, StageContext, Tables};
use crate::artifact::Frame;
use crate::env::Env;
use crate::error::{Error, InputError, Result};
use crate::gait::REST_TROT;
use crate::input::domain::{Domain, Key, Keys};
use crate::input::Source;
use crate::rl::controller::{rollout, Controller};
use crate::sim::SoftqEnv;
use crate::surrogate::env::SurrogateEnv;
use crate::surrogate::Surrogate;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Raw {
    /// The `train` stage whose agent acts (trot actions).
    agent: Spanned<String>,
    /// The `fit` stage's surrogate and the `collect` stage it learned from.
    model: Spanned<String>,
    data: Spanned<String>,
    /// Control steps (default 100 = 5 s).
    steps: Option<Spanned<usize>>,
    /// The simulator's action gains: `training` (default) or `collection`.
    #[serde(default)]
    gains: Gains,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Gains {
    /// The RL training gains, as the agent acts on the simulator elsewhere.
    #[default]
    Training,
    /// The gains of the data collection the surrogate learned from.
    Collection,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TransferConfig {
    pub steps: usize,
    pub gains: Gains,
}

/// Closed-loop forward speeds further apart than this count as diverged, m/s.
const DIVERGED_M_S: f64 = 0.05;

/// Runs named in the trace's columns, in order.
const RUNS: [&str; 4] = ["sim", "surrogate", "open_loop", "one_step"];

impl Stage for TransferConfig {
    const KIND: &'static str = "transfer";
    const VERSION: u32 = 1;
    type Raw = Raw;
    const DOMAINS: &'static [Keys] = &[(
        "",
        &[Key {
            path: "steps",
            domain: Domain::count(100_000),
        }],
    )];

    fn resolve(raw: Raw, src: &Source) -> Result<Resolved<Self>, InputError> {
        let steps = episode_steps(raw.steps, src)?;
        Ok(Resolved {
            config: TransferConfig {
                steps,
                gains: raw.gains,
            },
            inputs: vec![
                InputRef::new("agent", raw.agent, &[TrainStageConfig::KIND]),
                InputRef::new("model", raw.model, &[FitStageConfig::KIND]),
                InputRef::new("data", raw.data, &[CollectStageConfig::KIND]),
            ],
        })
    }

    /// Mean actions, no noise: nothing is random.
    fn uses_seed(&self) -> bool {
        false
    }

    fn tables(&self) -> Tables {
        let mut trace = vec!["t_s".to_string()];
        for run in RUNS {
            trace.extend(STATE_NAMES.iter().map(|c| format!("{run}_{c}")));
        }
        for run in ["sim", "surrogate"] {
            trace.extend((0..4).map(|i| format!("{run}_a_{i}")));
        }
        vec![TransferRow::declared(), ("trace", trace)]
    }

    fn run(&self, ctx: &StageContext) -> Result<()> {
        let (_, data) = ctx.input::<CollectStageConfig>("data")?;
        let robot = &data.collect.robot;
        let runs = self.runs(ctx)?;
        TransferRow::write(&[runs.table_row(robot)], ctx.out_dir)?;
        runs.trace(&self.tables()[1].1, self.steps, robot.ts)
            .write(ctx.out_dir, "trace")
    }
}

table! {
    /// The agent on the simulator against the surrogate, one row: mean forward speeds of the
    /// closed-loop runs and of the open-loop prediction (m/s), when the two closed-loop speeds
    /// first differ by more than [`DIVERGED_M_S`] (s, NaN if never), and the one-step RMSE
    /// of each state component (in the order of [`STATE_NAMES`], normalised observation units).
    pub struct TransferRow in "table" {
        speed_sim_m_s,
        speed_surrogate_m_s,
        speed_open_loop_m_s,
        diverged_s,
        one_step_rmse_roll,
        one_step_rmse_pitch,
        one_step_rmse_yaw,
        one_step_rmse_vx,
        one_step_rmse_vy,
        one_step_rmse_vz,
        one_step_rmse_f_fl,
        one_step_rmse_f_fr,
        one_step_rmse_f_rr,
        one_step_rmse_f_rl,
    }
}

impl Writes<TransferRow> for TransferConfig {}

/// The four runs of the agent: closed loop on the simulator and on the surrogate, the
/// surrogate open loop on the simulator's actions, and its one-step predictions along the
/// simulator run (s_1.. as predicted from the simulator's s_k, a_k).
struct Runs {
    sim_states: Vec<Vec<f64>>,
    sim_actions: Vec<Vec<f64>>,
    sur_states: Vec<Vec<f64>>,
    sur_actions: Vec<Vec<f64>>,
    open_states: Vec<Vec<f64>>,
    one_step: Vec<Vec<f64>>,
}

impl TransferConfig {
    /// Runs the agent of input `agent` on the simulator and on the surrogate of `model`,
    /// from the s0 of collection `data`.
    fn runs(&self, ctx: &StageContext) -> Result<Runs> {
        let (agent_dir, train) = ctx.input::<TrainStageConfig>("agent")?;
        let (model_dir, _) = ctx.input::<FitStageConfig>("model")?;
        let (data_dir, data) = ctx.input::<CollectStageConfig>("data")?;
        let robot = &data.collect.robot;
        let mut driver = Driver::agent(robot, false, true, None, agent_dir, train, 0)?;
        let mut options = driver.options(crate::sim::EnvOptions::training(robot));
        if options.action_space != crate::sim::ActionSpace::Trot4 {
            return Err(Error::failed(
                "the agent acts in the 12-motor space; the surrogate takes trot actions",
            ));
        }
        // The surrogate's world: analog foot forces, no noise.
        options.noise = false;
        options.binary_contacts = false;
        if self.gains == Gains::Collection {
            options.gains = robot.collect_actions;
        }
        let s0 = collection_s0(data_dir)?;
        let model = || Surrogate::load(model_dir);

        let mut sim = SoftqEnv::new(robot, options);
        let (sim_states, sim_actions) = closed_loop(&mut sim, &mut driver.controller, self.steps);
        let mut sur = SurrogateEnv::new(model()?, robot, s0.clone(), false);
        let (sur_states, sur_actions) = closed_loop(&mut sur, &mut driver.controller, self.steps);
        let mut open = SurrogateEnv::new(model()?, robot, s0, false);
        let mut open_states = vec![open.reset(0)];
        for a in &sim_actions {
            let step = open.step(a);
            let done = step.done;
            open_states.push(step.obs);
            if done {
                break;
            }
        }
        let one_step = teacher_forced(&model()?, &sim_states, &sim_actions);
        Ok(Runs {
            sim_states,
            sim_actions,
            sur_states,
            sur_actions,
            open_states,
            one_step,
        })
    }
}

impl Runs {
    /// The table's row: the three runs' mean forward speeds, when the two closed-loop speeds
    /// first differ by more than [`DIVERGED_M_S`], and the one-step RMSE per component.
    fn table_row(&self, robot: &crate::robot::Robot) -> TransferRow {
        let v_x = |states: &[Vec<f64>]| -> Vec<f64> {
            states
                .iter()
                .map(|s| s[3] / robot.sensing.gain_velocity)
                .collect()
        };
        let mean_speed = |states: &[Vec<f64>]| {
            let v = v_x(&states[1..]);
            v.iter().sum::<f64>() / v.len().max(1) as f64
        };
        let (vs, vu) = (v_x(&self.sim_states), v_x(&self.sur_states));
        let diverged = vs
            .iter()
            .zip(&vu)
            .position(|(a, b)| (a - b).abs() > DIVERGED_M_S)
            .map_or(f64::NAN, |k| k as f64 * robot.ts);
        let rmse = |c: usize| {
            let sq: Vec<f64> = self
                .one_step
                .iter()
                .zip(&self.sim_states[1..])
                .map(|(p, s)| (p[c] - s[c]) * (p[c] - s[c]))
                .collect();
            libm::sqrt(sq.iter().sum::<f64>() / sq.len().max(1) as f64)
        };
        TransferRow {
            speed_sim_m_s: mean_speed(&self.sim_states),
            speed_surrogate_m_s: mean_speed(&self.sur_states),
            speed_open_loop_m_s: mean_speed(&self.open_states),
            diverged_s: diverged,
            one_step_rmse_roll: rmse(0),
            one_step_rmse_pitch: rmse(1),
            one_step_rmse_yaw: rmse(2),
            one_step_rmse_vx: rmse(3),
            one_step_rmse_vy: rmse(4),
            one_step_rmse_vz: rmse(5),
            one_step_rmse_f_fl: rmse(6),
            one_step_rmse_f_fr: rmse(7),
            one_step_rmse_f_rr: rmse(8),
            one_step_rmse_f_rl: rmse(9),
        }
    }

    /// The trace (columns `names`): step k's state (k = 0 is s0; the one-step prediction of
    /// s0 is s0 itself) and the action applied from it; NaN past a run's end.
    fn trace(&self, names: &[String], steps: usize, ts: f64) -> Frame {
        let rows = steps + 1;
        let mut one_step_rows = vec![self.sim_states[0].clone()];
        one_step_rows.extend(self.one_step.iter().cloned());
        let mut trace = Frame::new();
        let mut columns = names.iter();
        let mut next = || {
            columns
                .next()
                .expect("tables() names every column")
                .as_str()
        };
        trace.push_f64(next(), (0..rows).map(|k| k as f64 * ts).collect());
        for states in [
            &self.sim_states,
            &self.sur_states,
            &self.open_states,
            &one_step_rows,
        ] {
            for c in 0..STATE_NAMES.len() {
                trace.push_f64(
                    next(),
                    (0..rows)
                        .map(|k| states.get(k).map_or(f64::NAN, |s| s[c]))
                        .collect(),
                );
            }
        }
        for actions in [&self.sim_actions, &self.sur_actions] {
            for i in 0..4 {
                trace.push_f64(
                    next(),
                    (0..rows)
                        .map(|k| actions.get(k).map_or(f64::NAN, |a| a[i]))
                        .collect(),
                );
            }
        }
        trace
    }
}

/// The controller's actions on `env` from its reset: the states s_0..s_n (observations, noise
/// off) and the actions a_0..a_{n−1}; stops early when the environment ends the run.
fn closed_loop(
    env: &mut dyn Env,
    controller: &mut Controller,
    steps: usize,
) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
    let mut states = vec![env.reset(0)];
    let mut actions: Vec<Vec<f64>> = Vec::new();
    rollout(
        env,
        controller,
        states[0].clone(),
        steps,
        |_, _, action, step| {
            actions.push(action.to_vec());
            states.push(step.obs.clone());
            ControlFlow::Continue(())
        },
    );
    (states, actions)
}

/// The surrogate's prediction of each s_{k+1} from the true states and actions up to step k
/// (its window filled with (s0, rest action) before the start, as its environment does).
fn teacher_forced(model: &Surrogate, states: &[Vec<f64>], actions: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let w = model.arch.window();
    let mut first = states[0].clone();
    first.extend_from_slice(&REST_TROT);
    let mut history = vec![first; w];
    actions
        .iter()
        .zip(states)
        .map(|(a, s)| {
            let mut row = s.clone();
            row.extend(a.iter().map(|v| v.clamp(0.0, 1.0)));
            history.remove(0);
            history.push(row);
            model.predict(std::slice::from_ref(&history)).remove(0)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rmse_columns_follow_the_state_components() {
        let rmse: Vec<String> = STATE_NAMES
            .iter()
            .map(|c| format!("one_step_rmse_{c}"))
            .collect();
        assert_eq!(TransferRow::COLUMNS[4..], rmse);
    }
}
