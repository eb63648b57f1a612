//! `traverse`: the paper's physical test [P] §5.3 — start 1.6 m from a wall, walk with a
//! controller, stop (neutral stance) when the distance to the wall reaches 0.1 m — on a robot
//! seen either through its true state (the simulator, as in training) or through its sensors
//! and the Kalman filter of §5.3 ([`crate::real`]), the controller acting on the estimate.
//!
//! Writes
//! - `table`: time to the stop command, whether it stopped or fell, distance walked, mean
//!   speed, the true distance to the wall after standing `hold` seconds and its error against
//!   the 0.1 m target, the mean speed the controller believed, and the RMS error of its
//!   velocity estimate (one row);
//! - `trace`: per control step the true and estimated distance and speed, the ToF sample, the
//!   attitude, and the phase (0 expert steps, 1 controller, 2 stopped).
//!
//! There is no wall collider: a negative final distance says the robot would have hit it.

use std::path::Path;

use serde::{Deserialize, Serialize};
use toml::Spanned;

use super::evaluate::{controller_inputs, Controller, Driver};
use super::schema::{table, Table, Writes};
use super::{names, Resolved, Stage, StageContext, Tables, TrainStageConfig};
use crate::artifact::Frame;
use crate::env::Env;
use crate::error::{InputError, Result};
use crate::input::domain::{Domain, Key, Keys};
use crate::input::value::{NonNegative, Positive};
use crate::input::Source;
use crate::real::kalman::KalmanConfig;
use crate::real::{Estimator, SensorSuite, StateEstimate, Truth};
use crate::rl::controller::Controller as RlController;
use crate::robot::{Deviations, Robot};
use crate::sim::{observation, EnvOptions, SoftqEnv};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Raw {
    /// Robot file, relative to the working directory.
    robot: Spanned<String>,
    /// With a robot file that has a `base`: "all" (default), "none", or one deviation's name.
    deviations: Option<Spanned<String>>,
    /// What the controller sees: "true_state" (default) or "sensors".
    sensing: Option<Spanned<SensingMode>>,
    controller: Option<Spanned<Controller>>,
    agent: Option<Spanned<String>>,
    /// Steps the expert trot drives first (default: the agent's training schedule).
    expert_steps: Option<usize>,
    /// The agent's action: "mean" (default, as in evaluation) or "sample" (drawn from the
    /// policy, as in training; stream from the trial seed).
    policy: Option<Spanned<Policy>>,
    /// Start distance to the wall, m (default 1.6: 1.5 m to walk and 0.1 m to stop [P]).
    start_distance: Option<Spanned<Positive>>,
    /// Stop when the (estimated) distance reaches this, m (default 0.1 [P]).
    stop_distance: Option<Spanned<Positive>>,
    /// Give up after this many simulated seconds (default 60).
    max_duration: Option<Positive>,
    /// Seconds of neutral stance after the stop command before the final distance is read
    /// (default 1).
    hold: Option<NonNegative>,
    /// The Kalman filter (default the paper's Q, R [P] §5.3 in centimetres [A]).
    kalman: Option<RawKalman>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawKalman {
    q: [NonNegative; 2],
    r: Positive,
    unit_m: Positive,
}

/// How an agent chooses its action.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Policy {
    #[default]
    Mean,
    Sample,
}

/// What the controller observes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SensingMode {
    /// The simulator's state, as in training (no noise).
    #[default]
    TrueState,
    /// The robot file's `[sensors]` through the Kalman filter and integrators.
    Sensors,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TraverseConfig {
    pub robot: Robot,
    pub controller: Controller,
    pub sensing: SensingMode,
    /// Left out of the serialised config when `mean`.
    #[serde(skip_serializing_if = "is_mean")]
    pub policy: Policy,
    /// The filter (with `sensing = "sensors"` only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kalman: Option<KalmanConfig>,
    pub expert_steps: Option<usize>,
    pub start_distance_m: f64,
    pub stop_distance_m: f64,
    pub max_duration_s: f64,
    pub hold_s: f64,
}

fn is_mean(p: &Policy) -> bool {
    *p == Policy::Mean
}

table! {
    /// A traverse's outcome, one row.
    pub struct TraverseRow in "table" {
        /// Time of the stop command (else the run's end or the fall), s.
        time_s,
        /// 1 when the estimate reached the stop distance.
        stopped,
        /// 1 when a termination rule fired.
        failed,
        /// Forward distance walked until then, m.
        distance_m,
        speed_m_s,
        /// Distance to the wall at the end, m.
        final_distance_m,
        /// `final_distance_m` minus the stop distance, m.
        stop_error_m,
        abs_stop_error_m,
        /// Mean estimated forward speed while walking (sensors only), m/s.
        est_speed_m_s,
        /// RMS error of the estimated forward velocity while walking (sensors only), m/s.
        velocity_rmse_m_s,
    }
}

impl Writes<TraverseRow> for TraverseConfig {}

const TRACE: [&str; 14] = [
    "t_s",
    "x_m",
    "wall_distance_m",
    "tof_m",
    "wall_distance_est_m",
    "v_x_m_s",
    "v_x_est_m_s",
    "v_y_est_m_s",
    "v_z_est_m_s",
    "accel_x_est_m_s2",
    "roll_rad",
    "pitch_rad",
    "yaw_rad",
    "phase",
];

impl Stage for TraverseConfig {
    const KIND: &'static str = "traverse";
    const VERSION: u32 = 3;
    type Raw = Raw;
    const DOMAINS: &'static [Keys] = &[(
        "",
        &[
            Key {
                path: "expert_steps",
                domain: Domain::whole(1_000_000),
            },
            Key {
                path: "start_distance",
                domain: Domain::POSITIVE,
            },
            Key {
                path: "stop_distance",
                domain: Domain::POSITIVE,
            },
            Key {
                path: "max_duration",
                domain: Domain::POSITIVE,
            },
            Key {
                path: "hold",
                domain: Domain::NON_NEGATIVE,
            },
            Key {
                path: "kalman.q[]",
                domain: Domain::NON_NEGATIVE,
            },
            Key {
                path: "kalman.r",
                domain: Domain::POSITIVE,
            },
            Key {
                path: "kalman.unit_m",
                domain: Domain::POSITIVE,
            },
        ],
    )];

    fn resolve(raw: Raw, src: &Source) -> Result<Resolved<Self>, InputError> {
        let choice = match raw.deviations.as_ref().map(|d| d.get_ref().as_str()) {
            None | Some("all") => Deviations::All,
            Some("none") => Deviations::None,
            Some(name) => Deviations::Only(name.to_string()),
        };
        let span = raw.deviations.as_ref().map(|d| d.span());
        let robot = super::named_file(
            src,
            Some(raw.robot.span()),
            "robot",
            Robot::load_with(Path::new(raw.robot.get_ref()), &choice, &|m| {
                src.error(span.clone(), m)
            }),
        )?;
        let sensing_span = raw.sensing.as_ref().map(|s| s.span());
        let sensing = raw
            .sensing
            .map_or(SensingMode::default(), |s| s.into_inner());
        if sensing == SensingMode::Sensors && robot.sensors.is_none() {
            return Err(src.error(
                sensing_span,
                format!(
                    "sensing = \"sensors\" needs a robot file with `[sensors]`; {} has none",
                    raw.robot
                ),
            ));
        }
        let kalman = (sensing == SensingMode::Sensors).then(|| {
            raw.kalman.map_or(KalmanConfig::paper(), |k| KalmanConfig {
                q: k.q.map(|v| v.0),
                r: k.r.0,
                unit_m: k.unit_m.0,
            })
        });
        let (controller, inputs) = controller_inputs(src, raw.controller, raw.agent)?;
        let policy_span = raw.policy.as_ref().map(|p| p.span());
        let policy = raw.policy.map_or(Policy::Mean, |p| p.into_inner());
        if controller == Controller::ExpertTrot && policy == Policy::Sample {
            return Err(src.error(
                policy_span,
                "policy = \"sample\" needs controller = \"agent\" (the expert trot has no policy)",
            ));
        }
        let span = |v: &Option<Spanned<Positive>>| v.as_ref().map(|v| v.span());
        let at = span(&raw.stop_distance).or(span(&raw.start_distance));
        // [P] §5.3: 1.5 m to walk and 0.1 m to stop.
        let start = raw.start_distance.map_or(1.6, |v| v.into_inner().0);
        let stop = raw.stop_distance.map_or(0.1, |v| v.into_inner().0); // [P] §5.3
        if stop >= start {
            return Err(src.error(
                at,
                format!("stop_distance = {stop} m is not below start_distance = {start} m"),
            ));
        }
        Ok(Resolved {
            config: TraverseConfig {
                robot,
                controller,
                sensing,
                policy,
                kalman,
                expert_steps: raw.expert_steps,
                start_distance_m: start,
                stop_distance_m: stop,
                max_duration_s: raw.max_duration.map_or(60.0, |v| v.0),
                hold_s: raw.hold.map_or(1.0, |v| v.0),
            },
            inputs,
        })
    }

    /// Only the sensors' noise and a sampled policy are random.
    fn uses_seed(&self) -> bool {
        self.sensing == SensingMode::Sensors || self.policy == Policy::Sample
    }

    fn tables(&self) -> Tables {
        vec![TraverseRow::declared(), ("trace", names(&TRACE))]
    }

    fn run(&self, ctx: &StageContext) -> Result<()> {
        let driver = match self.controller {
            Controller::ExpertTrot => Driver::expert(),
            Controller::Agent => {
                let (dir, train) = ctx.input::<TrainStageConfig>("agent")?;
                let deterministic = self.policy == Policy::Mean;
                let expert_steps = self.expert_steps;
                Driver::agent(
                    &self.robot,
                    false,
                    deterministic,
                    expert_steps,
                    dir,
                    train,
                    ctx.seed,
                )?
            }
        };
        let (table, trace) = traverse(self, driver, ctx.seed);
        TraverseRow::write(&[table], ctx.out_dir)?;
        trace.write(ctx.out_dir, "trace")
    }
}

/// x of the ToF sensor: the middle of the torso's front face.
fn sensor_x(robot: &Robot, position: [f64; 3], yaw: f64) -> f64 {
    position[0] + robot.body.box_size[0] / 2.0 * libm::cos(yaw)
}

/// Runs the task: (table, trace). The controller walks toward a wall `start_distance_m`
/// ahead until its estimate of the distance falls to `stop_distance_m`, then holds the rest
/// action for `hold_s`; the trace has a row per control step, the table the outcome.
pub fn traverse(config: &TraverseConfig, mut driver: Driver, seed: u64) -> (TraverseRow, Frame) {
    let robot = &config.robot;
    let options = driver.options(EnvOptions::training(robot));
    let mut env = SoftqEnv::new(robot, options);
    let mut obs = env.reset(seed);
    let s0 = env.sim().state();
    let wall_x = sensor_x(robot, s0.position, s0.rpy[2]) + config.start_distance_m;
    let to_wall = |s: &crate::sim::State| wall_x - sensor_x(robot, s.position, s.rpy[2]);
    let truth_of = |s: &crate::sim::State, previous: [f64; 3]| Truth {
        rpy: s.rpy,
        velocity: s.velocity,
        previous_velocity: previous,
        wall_distance: to_wall(s),
        foot_force: s.foot_force,
    };
    let mut perception = Perception::new(config, &options, seed);
    // What the controller knows at the start (standing: no acceleration).
    let (mut estimate, mut tof) = perception.perceive(&truth_of(&s0, s0.velocity), true, &mut obs);
    let steps = (config.max_duration_s / robot.ts).round() as usize;
    let hold_steps = (config.hold_s / robot.ts).round() as usize;
    let expert_steps = driver.controller.expert_steps();
    let is_agent = matches!(driver.controller, RlController::Agent { .. });
    let mut trace: Vec<Vec<f64>> = vec![Vec::new(); TRACE.len()];
    let mut last_action = env.rest_action();
    let mut stopped_at: Option<(usize, f64)> = None; // (step, x at the stop command)
    let mut failed = false;
    let mut tracking = Tracking::default();
    let mut state = s0.clone();
    let mut k = 0;
    loop {
        // Who acts from this row on: 0 the expert's first steps, 1 the controller, 2 stopped.
        let phase = match stopped_at {
            Some(_) => 2.0,
            None if is_agent && k >= expert_steps => 1.0,
            None => 0.0,
        };
        let row = trace_row(&state, to_wall(&state), tof, &estimate, phase);
        for (c, v) in trace.iter_mut().zip(row) {
            c.push(v);
        }
        if stopped_at.is_none() {
            if k > 0 {
                tracking.add(&estimate, &state);
            }
            if estimate.wall_distance <= config.stop_distance_m {
                stopped_at = Some((k, state.position[0]));
            }
        }
        let done = match stopped_at {
            Some((at, _)) => k >= at + hold_steps,
            None => k >= steps,
        };
        if done || failed {
            break;
        }
        last_action = match stopped_at {
            Some(_) => env.rest_action(),
            None => driver
                .controller
                .action(k, k as f64 * robot.ts, &obs, &last_action),
        };
        let step = env.step(&last_action);
        let previous = state.velocity;
        state = env.sim().state();
        failed = step.done;
        obs = step.obs;
        (estimate, tof) = perception.perceive(&truth_of(&state, previous), false, &mut obs);
        k += 1;
    }
    let outcome = Outcome {
        stopped_at,
        failed,
        walked: state.position[0] - s0.position[0],
        x0: s0.position[0],
        t_end: state.t,
        final_distance: to_wall(&state),
    };
    let table = outcome.row(config, &tracking);
    let mut frame = Frame::new();
    for (name, c) in TRACE.iter().zip(trace) {
        frame.push_f64(name, c);
    }
    (table, frame)
}

/// What the controller knows of the robot: the simulator's state itself, or its sensors
/// through the Kalman filter of §5.3.
enum Perception<'a> {
    TrueState,
    Sensors(Box<Sensed<'a>>),
}

/// The sensors, the filter, and what the observation of their estimate needs.
struct Sensed<'a> {
    suite: SensorSuite,
    filter: Estimator,
    robot: &'a Robot,
    options: &'a EnvOptions,
}

impl<'a> Perception<'a> {
    fn new(config: &'a TraverseConfig, options: &'a EnvOptions, seed: u64) -> Perception<'a> {
        match config.sensing {
            SensingMode::TrueState => Perception::TrueState,
            SensingMode::Sensors => Perception::Sensors(Box::new(Sensed {
                suite: SensorSuite::new(&config.robot, seed)
                    .expect("resolve checks the robot has sensors"),
                filter: Estimator::new(
                    &config.robot,
                    config.kalman.expect("resolve sets the filter with sensors"),
                    config.start_distance_m,
                ),
                robot: &config.robot,
                options,
            })),
        }
    }

    /// The estimate and the ToF reading after `truth` (the filter's first estimate when
    /// `first`); with sensors, `obs` becomes the observation of the sensed state.
    fn perceive(
        &mut self,
        truth: &Truth,
        first: bool,
        obs: &mut Vec<f64>,
    ) -> (StateEstimate, Option<f64>) {
        match self {
            Perception::TrueState => (true_estimate(truth), None),
            Perception::Sensors(s) => {
                let reading = s.suite.read(truth);
                let estimate = if first {
                    s.filter.initial(&reading)
                } else {
                    s.filter.step(&reading)
                };
                *obs = sensed_observation(s.robot, s.options, &estimate, &reading);
                (estimate, reading.tof)
            }
        }
    }
}

/// One row of the trace, in the order of [`TRACE`].
fn trace_row(
    state: &crate::sim::State,
    wall_distance: f64,
    tof: Option<f64>,
    estimate: &StateEstimate,
    phase: f64,
) -> [f64; 14] {
    [
        state.t,
        state.position[0],
        wall_distance,
        tof.unwrap_or(f64::NAN),
        estimate.wall_distance,
        state.velocity[0],
        estimate.velocity[0],
        estimate.velocity[1],
        estimate.velocity[2],
        estimate.forward_accel,
        state.rpy[0],
        state.rpy[1],
        state.rpy[2],
        phase,
    ]
}

/// The estimated forward speed against the true one while walking (after the first row).
#[derive(Default)]
struct Tracking {
    est_sum: f64,
    err2: f64,
    steps: usize,
}

impl Tracking {
    fn add(&mut self, estimate: &StateEstimate, state: &crate::sim::State) {
        self.est_sum += estimate.velocity[0];
        self.err2 += (estimate.velocity[0] - state.velocity[0]).powi(2);
        self.steps += 1;
    }
}

/// How a traverse ended.
struct Outcome {
    /// (step, x) of the stop command, if it came.
    stopped_at: Option<(usize, f64)>,
    failed: bool,
    /// x at the end minus x at the start, m.
    walked: f64,
    x0: f64,
    t_end: f64,
    /// From the sensor to the wall at the end, m.
    final_distance: f64,
}

impl Outcome {
    /// The table's row.
    fn row(&self, config: &TraverseConfig, tracking: &Tracking) -> TraverseRow {
        let ts = config.robot.ts;
        let (time, distance) = match self.stopped_at {
            Some((at, x)) => (at as f64 * ts, x - self.x0),
            None => (self.t_end, self.walked),
        };
        let walking = tracking.steps.max(1) as f64;
        let (est_speed, rmse) = match config.sensing {
            SensingMode::TrueState => (f64::NAN, f64::NAN),
            SensingMode::Sensors => (
                tracking.est_sum / walking,
                libm::sqrt(tracking.err2 / walking),
            ),
        };
        let stop_error = self.final_distance - config.stop_distance_m;
        TraverseRow {
            time_s: time,
            stopped: f64::from(u8::from(self.stopped_at.is_some())),
            failed: f64::from(u8::from(self.failed)),
            distance_m: distance,
            speed_m_s: if time > 0.0 {
                distance / time
            } else {
                f64::NAN
            },
            final_distance_m: self.final_distance,
            stop_error_m: stop_error,
            abs_stop_error_m: stop_error.abs(),
            est_speed_m_s: est_speed,
            velocity_rmse_m_s: rmse,
        }
    }
}

/// The simulator's state as the controller's estimate (the `true_state` case).
fn true_estimate(truth: &Truth) -> StateEstimate {
    StateEstimate {
        rpy: truth.rpy,
        velocity: truth.velocity,
        wall_distance: truth.wall_distance,
        forward_accel: f64::NAN,
    }
}

/// The agent's observation from the estimate and the force sensors.
fn sensed_observation(
    robot: &Robot,
    options: &EnvOptions,
    estimate: &StateEstimate,
    reading: &crate::real::Reading,
) -> Vec<f64> {
    let force = reading.force.map(|f| f.max(0.0));
    observation(
        estimate.rpy,
        estimate.velocity,
        force,
        &robot.sensing,
        options.binary_contacts,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(robot: Robot, sensing: SensingMode) -> TraverseConfig {
        TraverseConfig {
            robot,
            controller: Controller::ExpertTrot,
            sensing,
            policy: Policy::Mean,
            kalman: (sensing == SensingMode::Sensors).then(KalmanConfig::paper),
            expert_steps: None,
            start_distance_m: 0.3,
            stop_distance_m: 0.1,
            max_duration_s: 10.0,
            hold_s: 0.5,
        }
    }

    #[test]
    fn the_expert_walks_to_the_stop_and_stands() {
        let (table, trace) = traverse(
            &config(Robot::nominal(), SensingMode::TrueState),
            Driver::expert(),
            0,
        );
        // The expert walks about 0.09 m/s (Fig. simu): 0.2 m in a little over 2 s.
        assert_eq!(table.stopped, 1.0);
        assert_eq!(table.failed, 0.0);
        let speed = table.speed_m_s;
        assert!((0.06..0.12).contains(&speed), "{speed}");
        let time = table.time_s;
        assert!((table.distance_m / time - speed).abs() < 1e-12);
        // It stops when the distance reaches 0.1 m, within one step of walking, and stands.
        let error = table.stop_error_m;
        assert!(error.abs() < 0.02, "stop error {error}");
        let phase = trace.f64("phase").unwrap();
        let steps = phase.len();
        assert_eq!(steps, (time / 0.05).round() as usize + 10 + 1);
        assert!(phase[steps - 1] == 2.0 && phase[0] == 0.0);
    }

    #[test]
    fn with_sensors_the_filter_drives_the_stop_and_its_error_is_measured() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("robots/softq_physical.toml");
        let robot = Robot::load(&path).unwrap();
        assert_eq!(robot.deviations.len(), 8);
        let c = config(robot, SensingMode::Sensors);
        let (table, trace) = traverse(&c, Driver::expert(), 3);
        assert_eq!(table.stopped, 1.0);
        let rmse = table.velocity_rmse_m_s;
        assert!(rmse.is_finite() && rmse > 0.0 && rmse < 0.1, "{rmse}");
        // The stop came from the estimate: it reached 0.1 m on the step before the first
        // stopped one, and not earlier.
        let phase = trace.f64("phase").unwrap();
        let est = trace.f64("wall_distance_est_m").unwrap();
        let first_stop = phase.iter().position(|&p| p == 2.0).unwrap();
        assert!(est[first_stop - 1] <= 0.1 && est[first_stop - 2] > 0.1);
        // Same seed, same bits; another seed, other noise.
        let again = traverse(&c, Driver::expert(), 3).1;
        assert_eq!(
            trace.f64("v_x_est_m_s").unwrap(),
            again.f64("v_x_est_m_s").unwrap()
        );
        let other = traverse(&c, Driver::expert(), 4).1;
        assert_ne!(
            trace.f64("v_x_est_m_s").unwrap(),
            other.f64("v_x_est_m_s").unwrap()
        );
    }

    #[test]
    fn its_first_seconds_are_the_evaluation_of_the_same_controller() {
        // Same robot, controller and start: the traverse's first 2 s are the `evaluate`
        // stage's trace, bit for bit.
        let robot = Robot::nominal();
        let eval = super::super::evaluate::EvaluateConfig {
            options: EnvOptions::training(&robot),
            robot: robot.clone(),
            controller: Controller::ExpertTrot,
            duration_s: 2.0,
            snapshots_s: Vec::new(),
            expert_steps: None,
            sampled: false,
        };
        let (walk, _, _) = super::super::evaluate(&eval, Driver::expert(), 0);
        let (_, trace) = traverse(&config(robot, SensingMode::TrueState), Driver::expert(), 0);
        for c in ["x_m", "v_x_m_s", "roll_rad", "pitch_rad"] {
            let (a, b) = (walk.f64(c).unwrap(), trace.f64(c).unwrap());
            assert_eq!(a, &b[..a.len()], "{c}");
        }
    }
}
