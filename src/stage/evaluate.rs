//! `evaluate`: runs a controller — the expert trot, or a `train` stage's agent with its mean
//! action — on a robot for a given duration (default 5 s, as the paper's benchmark, §5.2) and
//! writes
//! - `trace`: one row per control step (t, body position, roll/pitch/yaw and their rates,
//!   velocities, feet relative to their mounts, foot forces and contacts, power, actions);
//! - `table`: the metrics of [`crate::metrics`] (speed, distance, stability, COT, swing
//!   period, time before failure), one row;
//! - `skeleton`: the robot's body outline and legs at a few instants, for pictures.

use std::ops::ControlFlow;
use std::path::Path;

use serde::{Deserialize, Serialize};

use toml::Spanned;

use super::schema::{table, Table, Writes};
use super::train::EnvConfig;
use super::{InputRef, Resolved, Stage, StageContext, Tables, TrainStageConfig};
use crate::artifact::{Frame, Values};
use crate::env::Env;
use crate::error::{Error, InputError, Result};
use crate::gait::EXPERT_PERIOD_S;
use crate::input::domain::{Domain, Key, Keys};
use crate::input::value::{NonNegative, Positive};
use crate::input::Source;
use crate::metrics::Walk;
use crate::rl::controller::{rollout, AgentRef, Controller as RlController};
use crate::rl::sac::Sac;
use crate::robot::Robot;
use crate::sim::{EnvOptions, Skeleton, SoftqEnv};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Raw {
    /// Robot file, relative to the working directory.
    robot: Spanned<String>,
    controller: Option<Spanned<Controller>>,
    /// Simulated time in s (default 5, the paper's evaluation length).
    duration: Option<Positive>,
    /// Observation noise on (the controller sees it; the metrics use true values).
    #[serde(default)]
    noise: bool,
    /// Instants (s) of the robot pictures (default: four, evenly over the last gait period).
    snapshots: Option<Spanned<Vec<NonNegative>>>,
    /// With `controller = "agent"`: the `train` stage whose agent drives.
    agent: Option<Spanned<String>>,
    /// Steps the expert trot drives first (default: the agent's training schedule, 32 after
    /// post-training [P, S]).
    expert_steps: Option<usize>,
    /// With `controller = "agent"`: actions sampled from the policy (its stream from the
    /// seed) instead of its mean action.
    sampled: Option<Spanned<bool>>,
}

/// Which controller drives the robot.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Controller {
    /// The expert trot gait [S] (period 0.8 s), open loop.
    #[default]
    ExpertTrot,
    /// A trained agent's deterministic (mean) action, closed loop on its observations.
    Agent,
}

/// Resolved config: the whole robot is part of it (and of the hash).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvaluateConfig {
    pub robot: Robot,
    pub controller: Controller,
    pub duration_s: f64,
    pub options: EnvOptions,
    pub snapshots_s: Vec<f64>,
    pub expert_steps: Option<usize>,
    pub sampled: bool,
}

impl Stage for EvaluateConfig {
    const KIND: &'static str = "evaluate";
    // 4: the speed after the expert's hand-over and the action's spread after 2 s.
    // 5: the authors' script's COT and stability [S], the terminal power in the trace.
    // 6: the swing period after the hand-over.
    const VERSION: u32 = 6;
    type Raw = Raw;
    const DOMAINS: &'static [Keys] = &[(
        "",
        &[
            Key {
                path: "duration",
                domain: Domain::POSITIVE,
            },
            Key {
                path: "snapshots[]",
                domain: Domain::NON_NEGATIVE,
            },
            Key {
                path: "expert_steps",
                domain: Domain::whole(1_000_000),
            },
        ],
    )];

    fn resolve(raw: Raw, src: &Source) -> Result<Resolved<Self>, InputError> {
        let robot = super::load_robot(src, &raw.robot)?;
        let duration_s = raw.duration.map_or(5.0, |d| d.0);
        let snapshots_s = match raw.snapshots {
            Some(s) if s.get_ref().len() > SNAPSHOTS => {
                return Err(src.error(
                    Some(s.span()),
                    format!(
                        "expected at most {SNAPSHOTS} snapshots (the `skeleton` table has columns \
                         for {SNAPSHOTS} instants), found {}",
                        s.get_ref().len()
                    ),
                ))
            }
            Some(s) => s.get_ref().iter().map(|v| v.0.min(duration_s)).collect(),
            None => {
                let start = (duration_s - EXPERT_PERIOD_S).max(0.0);
                (0..SNAPSHOTS)
                    .map(|k| start + k as f64 * EXPERT_PERIOD_S / SNAPSHOTS as f64)
                    .collect()
            }
        };
        let mut options = EnvOptions::training(&robot);
        options.noise = raw.noise;
        let (controller, inputs) = controller_inputs(src, raw.controller, raw.agent)?;
        let sampled = match raw.sampled {
            Some(b) if *b.get_ref() && controller != Controller::Agent => {
                return Err(src.error(
                    Some(b.span()),
                    "`sampled` is only read with controller = \"agent\" (the expert is open \
                     loop)",
                ))
            }
            Some(b) => b.into_inner(),
            None => false,
        };
        Ok(Resolved {
            config: EvaluateConfig {
                robot,
                controller,
                duration_s,
                options,
                snapshots_s,
                expert_steps: raw.expert_steps,
                sampled,
            },
            inputs,
        })
    }

    /// Only the observation noise and sampled actions are random.
    fn uses_seed(&self) -> bool {
        self.options.noise || self.sampled
    }

    fn tables(&self) -> Tables {
        files()
    }

    fn run(&self, ctx: &StageContext) -> Result<()> {
        let driver = match self.controller {
            Controller::ExpertTrot => Driver::expert(),
            Controller::Agent => {
                let (dir, train) = ctx.input::<TrainStageConfig>("agent")?;
                Driver::agent(
                    &self.robot,
                    self.options.noise,
                    !self.sampled,
                    self.expert_steps,
                    dir,
                    train,
                    ctx.seed,
                )?
            }
        };
        let (trace, metrics, skeleton) = evaluate(self, driver, ctx.seed);
        trace.write(ctx.out_dir, "trace")?;
        Evaluation::write(&[metrics], ctx.out_dir)?;
        skeleton.write(ctx.out_dir, "skeleton")
    }
}

/// The controller of a spec table and the `train` input it names (`agent`, only with
/// `controller = "agent"`).
pub(crate) fn controller_inputs(
    src: &Source,
    controller: Option<Spanned<Controller>>,
    agent: Option<Spanned<String>>,
) -> Result<(Controller, Vec<InputRef>), InputError> {
    let controller_span = controller.as_ref().map(|c| c.span());
    let controller = controller.map_or(Controller::default(), |c| c.into_inner());
    let inputs = match (controller, agent) {
        (Controller::Agent, Some(agent)) => {
            vec![InputRef::new("agent", agent, &[TrainStageConfig::KIND])]
        }
        (Controller::Agent, None) => {
            return Err(src.error(
                controller_span,
                "controller = \"agent\" needs `agent = \"<train stage>\"`",
            ))
        }
        (Controller::ExpertTrot, Some(agent)) => {
            return Err(src.error(
                Some(agent.span()),
                "`agent` is only read with controller = \"agent\"",
            ))
        }
        (Controller::ExpertTrot, None) => Vec::new(),
    };
    Ok((controller, inputs))
}

const LEGS: [&str; 4] = ["fl", "fr", "rr", "rl"];

table! {
    /// An evaluation's metrics ([`crate::metrics`]), one row.
    pub struct Evaluation in "table" {
        /// Time walked before a termination rule fired (the whole run if none did), s.
        time_s,
        /// 1 when a termination rule fired, else 0.
        failed,
        /// Forward distance x(T) − x(0), m.
        distance_m,
        /// distance_m / time_s, the expert's prefix included, m/s.
        speed_m_s,
        stability,
        cot as "cot_j_per_kg_m",
        cot_mech as "cot_mech_j_per_kg_m",
        cot_s as "cot_s_j_per_m",
        stability_s,
        swing_period_s,
        mean_power_w,
        /// When the agent takes over from the expert's prefix (0 without one), s.
        handover_s,
        speed_after_handover_m_s,
        /// The feet's swing period from the hand-over on (the agent's own gait; the whole
        /// run's without an expert prefix), s.
        swing_period_after_handover_s,
        /// The freeze measure: mean per-component standard deviation of the actions applied
        /// from 2 s on.
        action_std_after_2s,
    }
}

impl Writes<Evaluation> for EvaluateConfig {}

/// The stage's tables: the metrics, the per-step trace and the robot pictures.
fn files() -> Vec<(&'static str, Vec<String>)> {
    let mut skeleton = vec!["ground_x_m".to_string(), "ground_z_m".to_string()];
    for k in 0..SNAPSHOTS {
        for axis in ["x", "y", "z"] {
            skeleton.push(format!("{axis}_{k}_m"));
        }
    }
    vec![
        Evaluation::declared(),
        ("trace", trace_columns()),
        ("skeleton", skeleton),
    ]
}

/// The trace's columns, one value per state (see [`evaluate`]'s record).
fn trace_columns() -> Vec<String> {
    let mut trace: Vec<String> = [
        "t_s",
        "x_m",
        "y_m",
        "z_m",
        "roll_rad",
        "pitch_rad",
        "yaw_rad",
        "roll_rate_rad_s",
        "pitch_rate_rad_s",
        "yaw_rate_rad_s",
        "v_x_m_s",
        "v_y_m_s",
        "v_z_m_s",
    ]
    .map(String::from)
    .to_vec();
    for leg in LEGS {
        for axis in ["x", "y", "z"] {
            trace.push(format!("foot_{leg}_{axis}_mm"));
        }
    }
    for leg in LEGS {
        trace.push(format!("force_{leg}_n"));
        trace.push(format!("contact_{leg}"));
    }
    for c in [
        "power_w",
        "power_mech_w",
        "energy_j",
        "power_terminal_w",
        "energy_terminal_j",
    ] {
        trace.push(c.to_string());
    }
    for i in 0..4 {
        trace.push(format!("a_{i}"));
    }
    trace
}

/// A controller and the environment options it acts with.
pub struct Driver {
    pub controller: RlController<'static>,
    /// The options an agent was trained with (action space, contacts); `None` for the expert.
    options: Option<EnvOptions>,
}

impl Driver {
    /// The expert trot, on the stage's options.
    pub fn expert() -> Driver {
        Driver {
            controller: RlController::Expert,
            options: None,
        }
    }

    /// A `train` stage's agent, on the observations and actions it was trained with. Agents
    /// trained on the surrogate act on the simulator with the RL training gains (as the
    /// authors' post-training does [S]).
    pub(crate) fn agent(
        robot: &Robot,
        noise: bool,
        deterministic: bool,
        expert_steps: Option<usize>,
        dir: &Path,
        train: &TrainStageConfig,
        seed: u64,
    ) -> Result<Driver> {
        let mut options = match &train.env {
            EnvConfig::Softq { options, .. } => *options,
            EnvConfig::Surrogate { .. } => EnvOptions::training(robot),
            EnvConfig::PointMass { .. } => {
                return Err(Error::failed(
                    "the agent was trained on the point mass, not on the robot",
                ))
            }
        };
        options.noise = noise;
        Ok(Driver {
            controller: RlController::Agent {
                agent: AgentRef::Owned(Box::new(Sac::load(dir, seed)?)),
                append_last_action: train.schedule.append_last_action,
                expert_steps: expert_steps.unwrap_or(train.schedule.expert_steps),
                deterministic,
            },
            options: Some(options),
        })
    }

    /// When the policy takes over from the expert trot, s (0 for the expert, which drives
    /// throughout, and for agents without an expert prefix).
    pub(crate) fn handover_s(&self, ts: f64) -> f64 {
        self.controller.expert_steps() as f64 * ts
    }

    /// The environment options the driver acts with (`default` for the expert).
    pub(crate) fn options(&self, default: EnvOptions) -> EnvOptions {
        self.options.unwrap_or(default)
    }
}

/// The freeze measure looks at the actions applied from this time on, s: 0.4 s after the
/// post-training agents' hand-over at 1.6 s [P, S], once a policy that settles has settled.
const FREEZE_AFTER_S: f64 = 2.0;

/// The freeze measure: the mean over action components of each component's standard
/// deviation (population) across `actions`: 0 for a constant action; NaN with fewer than two
/// actions.
pub(crate) fn action_spread(actions: &[Vec<f64>]) -> f64 {
    if actions.len() < 2 {
        return f64::NAN;
    }
    let n = actions.len() as f64;
    let dims = actions[0].len();
    let sd = |i: usize| {
        let mean = actions.iter().map(|a| a[i]).sum::<f64>() / n;
        libm::sqrt(
            actions
                .iter()
                .map(|a| (a[i] - mean) * (a[i] - mean))
                .sum::<f64>()
                / n,
        )
    };
    (0..dims).map(sd).sum::<f64>() / dims as f64
}

/// Robot pictures per evaluation at most (the `skeleton` table's columns).
const SNAPSHOTS: usize = 4;

/// Horizontal spacing of the robot pictures of successive instants, m.
const PICTURE_SPACING: f64 = 0.35;

/// Runs the evaluation: the trace, the metrics and the skeleton frame.
pub fn evaluate(
    config: &EvaluateConfig,
    mut driver: Driver,
    seed: u64,
) -> (Frame, Evaluation, Frame) {
    let robot = &config.robot;
    let options = driver.options(config.options);
    let mut env = SoftqEnv::new(robot, options);
    let obs = env.reset(seed);
    let steps = (config.duration_s / robot.ts).round() as usize;
    let mounts = crate::sim::mounts(robot);
    let names = trace_columns();
    let mut cols: Vec<Vec<f64>> = vec![Vec::with_capacity(steps + 1); names.len()];
    let mut walk = Walk::of_mass(robot.mass());
    let mut snapshots: Vec<Skeleton> = Vec::new();
    let handover_s = driver.handover_s(robot.ts);
    // Every action applied from t ≥ FREEZE_AFTER_S on (the freeze measure's sample).
    let mut late_actions: Vec<Vec<f64>> = Vec::new();
    // One row per state: s0, then the state after each step with the action that produced it
    // (the rest action at t = 0).
    let mut record = |env: &SoftqEnv, action: &[f64], step: Option<&crate::env::Step>| {
        if let Some(step) = step {
            // The action applied from the previous state's time on.
            if walk.t.last().is_some_and(|&t| t + 1e-9 >= FREEZE_AFTER_S) {
                late_actions.push(action.to_vec());
            }
            walk.account(step, robot.ts);
        }
        let s = env.sim().state();
        if snapshots.len() < config.snapshots_s.len()
            && s.t + 1e-9 >= config.snapshots_s[snapshots.len()]
        {
            snapshots.push(env.sim().skeleton());
        }
        for (c, v) in cols.iter_mut().zip(trace_row(robot, &s, &mounts, action)) {
            c.push(v);
        }
        walk.sample(&s, &mounts);
    };
    record(&env, &env.rest_action(), None);
    rollout(
        &mut env,
        &mut driver.controller,
        obs,
        steps,
        |env, _, action, step| {
            record(env, action, Some(step));
            ControlFlow::Continue(())
        },
    );
    let mut trace = Frame::new();
    for (name, values) in names.iter().zip(cols) {
        trace.push_f64(name, values);
    }

    let m = walk.metrics();
    let table = Evaluation {
        time_s: m.time_s,
        failed: f64::from(u8::from(m.failed)),
        distance_m: m.distance_m,
        speed_m_s: m.speed_m_s,
        stability: m.stability,
        cot: m.cot,
        cot_mech: m.cot_mech,
        cot_s: m.cot_s,
        stability_s: m.stability_s,
        swing_period_s: m.swing_period_s,
        mean_power_w: walk.energy / (walk.t[walk.t.len() - 1] - walk.t[0]),
        handover_s,
        speed_after_handover_m_s: walk.speed_after(handover_s),
        swing_period_after_handover_s: walk.swing_period_after(handover_s),
        action_std_after_2s: action_spread(&late_actions),
    };
    (trace, table, skeleton_frame(&snapshots))
}

/// A state's row of the trace (columns [`trace_columns`]), with the action that led to it.
fn trace_row(
    robot: &Robot,
    s: &crate::sim::State,
    mounts: &[[f64; 3]],
    action: &[f64],
) -> Vec<f64> {
    let mut row = vec![s.t];
    row.extend(s.position);
    row.extend(s.rpy);
    row.extend(s.rates);
    row.extend(s.velocity);
    for (foot, mount) in s.feet_body.iter().zip(mounts) {
        row.extend((0..3).map(|i| (foot[i] - mount[i]) * 1000.0));
    }
    for f in s.foot_force {
        row.push(f);
        row.push(f64::from(u8::from(f > robot.sensing.contact_threshold)));
    }
    row.push(s.power.mech + s.power.loss);
    row.push(s.power.mech);
    row.push(s.energy);
    row.push(s.power.terminal);
    row.push(s.energy_terminal);
    // The four trot actions (NaN for the 12-motor space).
    if action.len() == 4 {
        row.extend(action);
    } else {
        row.extend([f64::NAN; 4]);
    }
    row
}

/// Polylines of the robot at each snapshot, separated by NaN rows: per instant k, columns
/// `x_k_m`, `y_k_m` (relative to the body, shifted by k·0.35 m along x so the instants sit
/// side by side) and `z_k_m` (height above the ground).
fn skeleton_frame(snapshots: &[Skeleton]) -> Frame {
    let mut lines: Vec<Vec<Vec<[f64; 3]>>> = Vec::new();
    for (k, Skeleton { outline, legs }) in snapshots.iter().enumerate() {
        let centre = outline[..4]
            .iter()
            .fold([0.0; 2], |c, p| [c[0] + p[0] / 4.0, c[1] + p[1] / 4.0]);
        let shift = |p: &[f64; 3]| {
            [
                p[0] - centre[0] + k as f64 * PICTURE_SPACING,
                p[1] - centre[1],
                p[2],
            ]
        };
        let mut polylines = vec![outline.iter().map(shift).collect::<Vec<_>>()];
        polylines.extend(legs.iter().map(|l| l.iter().map(shift).collect()));
        lines.push(polylines);
    }
    let rows = lines
        .iter()
        .map(|p| p.iter().map(|l| l.len() + 1).sum::<usize>())
        .max()
        .unwrap_or(0)
        .max(2);
    let mut frame = Frame::new();
    let last = (snapshots.len().max(1) - 1) as f64;
    let mut ground_x = vec![f64::NAN; rows];
    let mut ground_z = vec![f64::NAN; rows];
    ground_x[0] = -0.25;
    ground_x[1] = last * PICTURE_SPACING + 0.25;
    ground_z[0] = 0.0;
    ground_z[1] = 0.0;
    frame.push_f64("ground_x_m", ground_x);
    frame.push_f64("ground_z_m", ground_z);
    for k in 0..SNAPSHOTS {
        let mut xyz = [
            vec![f64::NAN; rows],
            vec![f64::NAN; rows],
            vec![f64::NAN; rows],
        ];
        if let Some(polylines) = lines.get(k) {
            let mut r = 0;
            for line in polylines {
                for p in line {
                    for i in 0..3 {
                        xyz[i][r] = p[i];
                    }
                    r += 1;
                }
                r += 1; // NaN separator
            }
        }
        let [x, y, z] = xyz;
        frame.push(&format!("x_{k}_m"), Values::F64(x));
        frame.push(&format!("y_{k}_m"), Values::F64(y));
        frame.push(&format!("z_{k}_m"), Values::F64(z));
    }
    frame
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Step;
    use crate::rl::sac::SacConfig;
    use crate::rl::train::{Reward, TrainConfig};

    /// A reward of zero that records the actions it is shown.
    struct Recorder(Vec<Vec<f64>>);

    impl Reward for Recorder {
        fn reset(&mut self) {
            self.0.clear();
        }
        fn reward(&mut self, _: &Step, action: &[f64]) -> f64 {
            self.0.push(action.to_vec());
            0.0
        }
    }

    #[test]
    fn a_training_evaluation_and_the_evaluate_stage_take_the_same_actions() {
        // One agent (untrained: its actions vary from step to step), the robot's training
        // options, an expert prefix of 5 steps: the training loop's evaluation and the
        // `evaluate` stage drive the same rollout, action for action.
        let robot = Robot::nominal();
        let options = EnvOptions::training(&robot);
        let sac = SacConfig {
            widths: crate::nn::actor_critic::Widths {
                critic_obs: [8, 8],
                critic_act: 8,
                critic_head: 4,
                actor_body: [16, 16],
                actor_branch: 8,
            },
            ..SacConfig::default()
        };
        let mut agent = Sac::new(crate::sim::OBS_DIM + 4, 4, sac, 5);
        let cfg = TrainConfig {
            max_steps: 20,
            expert_steps: 5,
            ..TrainConfig::default()
        };
        let mut env = SoftqEnv::new(&robot, options);
        let mut seen = Recorder(Vec::new());
        crate::rl::train::evaluate(&mut env, &mut seen, &mut agent, &cfg, 9);
        let config = EvaluateConfig {
            robot: robot.clone(),
            controller: Controller::Agent,
            duration_s: 20.0 * robot.ts,
            options,
            snapshots_s: Vec::new(),
            expert_steps: Some(5),
            sampled: false,
        };
        let driver = Driver {
            controller: RlController::Agent {
                agent: AgentRef::Owned(Box::new(agent)),
                append_last_action: true,
                expert_steps: 5,
                deterministic: true,
            },
            options: Some(options),
        };
        let (trace, table, _) = evaluate(&config, driver, 9);
        assert_eq!(seen.0.len(), 20);
        for i in 0..4 {
            let stage: Vec<f64> = trace.f64(&format!("a_{i}")).unwrap()[1..].to_vec();
            let train: Vec<f64> = seen.0.iter().map(|a| a[i]).collect();
            assert_eq!(stage, train, "action {i}");
        }
        // The agent's own actions after the hand-over are not the expert's.
        let expert = crate::gait::expert_trot(10.0 * robot.ts, EXPERT_PERIOD_S).0;
        assert_ne!(seen.0[10], expert.to_vec());
        assert_eq!(table.handover_s, 5.0 * robot.ts);
    }

    #[test]
    fn the_freeze_measure_is_the_mean_component_spread() {
        assert_eq!(action_spread(&vec![vec![0.3, 0.7]; 5]), 0.0);
        // Component 0 alternates 0, 1 (sd 0.5), component 1 is constant: mean 0.25.
        let a: Vec<Vec<f64>> = (0..6).map(|k| vec![(k % 2) as f64, 0.4]).collect();
        assert_eq!(action_spread(&a), 0.25);
        assert!(action_spread(&a[..1]).is_nan());
    }
}
