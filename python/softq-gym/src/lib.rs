//! `softq_gym._softq`: the Rust core of the Gymnasium environments in `softq_gym`.
//!
//! [`SoftqCore`] is softq's `SoftqEnv` (the rapier3d simulator), its eq. 12 reward
//! (`GaitReward`) and the observation the `train` stage gives its agents (the previous action
//! appended, the expert prefix of post-training), stepped exactly as `softq`'s training loop
//! and `evaluate` stage step them: the same seed and actions give the same bits. The Python
//! side (`softq_gym/__init__.py`) adds the Gymnasium spaces, truncation and seeding.

use std::path::{Path, PathBuf};

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

use softq::env::Env;
use softq::metrics::Walk;
use softq::rl::controller::{expert_prefix, observe};
use softq::rl::reward::{GaitReward, GaitRewardConfig, GAIT_TERMS};
use softq::rl::train::Reward;
use softq::robot::Robot;
use softq::sim::{mounts, ActionSpace, EnvOptions, SoftqEnv};
use softq::surrogate::env::{SurrogateBatch, SurrogateEnv};
use softq::surrogate::Surrogate;

/// What the core steps: the simulator, or a fitted surrogate started from its collection's s0.
enum Backend {
    Sim(Box<SoftqEnv>),
    Model(Box<SurrogateEnv>),
}

impl Backend {
    fn env(&mut self) -> &mut dyn Env {
        match self {
            Backend::Sim(e) => e.as_mut(),
            Backend::Model(e) => e.as_mut(),
        }
    }

    fn env_ref(&self) -> &dyn Env {
        match self {
            Backend::Sim(e) => e.as_ref(),
            Backend::Model(e) => e.as_ref(),
        }
    }
}

/// `robots/softq.toml` of the softq source this package was built from, compiled in, so that
/// an installed wheel needs no checkout.
const PACKAGED_ROBOT: &str = softq::robot::SOFTQ_ROBOT_TOML;
/// The name errors about the packaged robot give it.
const PACKAGED_ROBOT_NAME: &str = "softq_gym:robots/softq.toml";

/// The robot file at `path`, or the packaged one.
fn load_robot(path: Option<PathBuf>) -> PyResult<Robot> {
    match path {
        Some(p) => Robot::load(&p),
        None => Robot::load_text(Path::new(PACKAGED_ROBOT_NAME), PACKAGED_ROBOT.to_string()),
    }
    .map_err(|e| bad("robot", e))
}

/// The simulator, eq. 12 and the training observation, one episode at a time. `Send`, so that
/// a step runs with the GIL released and a vector of cores steps on several threads.
#[pyclass]
struct SoftqCore {
    env: Backend,
    reward: GaitReward,
    robot: Robot,
    append_last_action: bool,
    expert_steps: usize,
    /// The action applied at the last step (the rest action after a reset).
    last: Vec<f64>,
    /// Steps since the reset.
    k: usize,
    /// The episode so far, for the evaluation metrics (speed, stability, COT).
    walk: Walk,
    /// The leg mounts the walk measures the feet from.
    mounts: [[f64; 3]; 4],
}

fn bad(option: &str, message: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(format!("{option}: {message}"))
}

#[pymethods]
impl SoftqCore {
    #[new]
    #[pyo3(signature = (
        robot = None,
        action_space = "trot4",
        noise = true,
        binary_contacts = false,
        append_last_action = true,
        expert_steps = 0,
        v_ref = 0.2,
        eps4 = 10.0,
        lateral_penalty = false,
        gains = "training",
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        robot: Option<PathBuf>,
        action_space: &str,
        noise: bool,
        binary_contacts: bool,
        append_last_action: bool,
        expert_steps: usize,
        v_ref: f64,
        eps4: f64,
        lateral_penalty: bool,
        gains: &str,
    ) -> PyResult<SoftqCore> {
        let robot = load_robot(robot)?;
        let action_space = match action_space {
            "trot4" => ActionSpace::Trot4,
            "motors12" => ActionSpace::Motors12,
            other => {
                return Err(bad(
                    "action_space",
                    format!("unknown `{other}`, expected `trot4` or `motors12`"),
                ))
            }
        };
        let gains = match gains {
            "training" => robot.actions,
            "collection" => robot.collect_actions,
            other => {
                return Err(bad(
                    "gains",
                    format!("unknown `{other}`, expected `training` or `collection`"),
                ))
            }
        };
        if expert_steps > 0 && action_space != ActionSpace::Trot4 {
            return Err(bad(
                "expert_steps",
                "the expert trot acts in the trot4 action space only",
            ));
        }
        let options = EnvOptions {
            action_space,
            gains,
            noise,
            binary_contacts,
        };
        let reward = reward(&robot, v_ref, eps4, lateral_penalty)?;
        let env = SoftqEnv::new(&robot, options);
        Ok(SoftqCore::with(
            Backend::Sim(Box::new(env)),
            reward,
            robot,
            append_last_action,
            expert_steps,
        ))
    }

    /// A fitted surrogate (a `fit` stage's folder) stepping from the s0 of the collection it
    /// was fitted on (a `collect` stage's folder), with the robot file that collection ran
    /// (its T_s and noise variances), as the MBRL `train` stage builds it.
    #[staticmethod]
    #[pyo3(signature = (model, data, robot = None, noise = true, append_last_action = true, v_ref = 0.2, eps4 = 10.0, lateral_penalty = false))]
    #[allow(clippy::too_many_arguments)]
    fn surrogate(
        model: PathBuf,
        data: PathBuf,
        robot: Option<PathBuf>,
        noise: bool,
        append_last_action: bool,
        v_ref: f64,
        eps4: f64,
        lateral_penalty: bool,
    ) -> PyResult<SoftqCore> {
        let (robot, reward, surrogate, s0) =
            load_surrogate(&model, &data, robot, v_ref, eps4, lateral_penalty)?;
        let env = SurrogateEnv::new(surrogate, &robot, s0, noise);
        Ok(SoftqCore::with(
            Backend::Model(Box::new(env)),
            reward,
            robot,
            append_last_action,
            0,
        ))
    }

    /// Observation length (10, or 14 / 22 with the previous action appended).
    #[getter]
    fn obs_dim(&self) -> usize {
        self.env.env_ref().obs_dim()
            + if self.append_last_action {
                self.env.env_ref().action_dim()
            } else {
                0
            }
    }

    #[getter]
    fn action_dim(&self) -> usize {
        self.env.env_ref().action_dim()
    }

    /// Sampling time T_s, s.
    #[getter]
    fn ts(&self) -> f64 {
        self.env.env_ref().ts()
    }

    /// Starts an episode from the settled initial state; `seed` seeds the observation noise.
    /// The simulator settles with the GIL released.
    fn reset(&mut self, py: Python<'_>, seed: u64) -> Vec<f64> {
        let env = &mut self.env;
        let obs = py.detach(|| env.env().reset(seed));
        self.reward.reset();
        self.last = self.env.env_ref().rest_action();
        self.k = 0;
        self.walk = Walk::of_mass(self.robot.mass());
        self.record(None);
        observe(&obs, &self.last, self.append_last_action)
    }

    /// One step: (observation, reward, terminated, info). During the expert prefix the expert
    /// trot's action is applied instead of `action` (info["expert"] says so).
    ///
    /// The action rule: an action outside [0, 1] is clipped to the box before anything sees
    /// it, so the robot, the reward's jerk term, the observation's previous action and
    /// `info["action"]` all see what was executed (softq's agents act inside the box by
    /// construction; a Python agent that overshoots gets the box's edge, as the servos would).
    /// A non-finite action is an error. The simulator steps with the GIL released.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: Vec<f64>,
    ) -> PyResult<(Vec<f64>, f64, bool, Bound<'py, PyDict>)> {
        if action.len() != self.env.env_ref().action_dim() {
            return Err(bad(
                "action",
                format!(
                    "expected {} values, found {}",
                    self.env.env_ref().action_dim(),
                    action.len()
                ),
            ));
        }
        if let Some(v) = action.iter().find(|v| !v.is_finite()) {
            return Err(bad("action", format!("expected finite values, found {v}")));
        }
        let t = self.k as f64 * self.env.env_ref().ts();
        let prefix = expert_prefix(self.k, self.expert_steps, t);
        let expert = prefix.is_some();
        let applied: Vec<f64> =
            prefix.unwrap_or_else(|| action.iter().map(|a| a.clamp(0.0, 1.0)).collect());
        let env = &mut self.env;
        let step = py.detach(|| env.env().step(&applied));
        let r = self.reward.reward(&step, &applied);
        self.k += 1;
        self.record(Some(&step));
        let info = PyDict::new(py);
        let i = &step.info;
        info.set_item("t", i.t)?;
        info.set_item("expert", expert)?;
        info.set_item("action", applied.clone())?;
        let terms = PyDict::new(py);
        for (name, v) in GAIT_TERMS.iter().zip(self.reward.last_terms()) {
            terms.set_item(*name, *v)?;
        }
        info.set_item("reward_terms", terms)?;
        info.set_item("rpy", i.rpy.to_vec())?;
        info.set_item("rates", i.rates.to_vec())?;
        info.set_item("velocity", i.velocity.to_vec())?;
        info.set_item("foot_force", i.foot_force.to_vec())?;
        if let Some(b) = &i.body {
            info.set_item("position", b.position.to_vec())?;
            info.set_item("power_w", b.power_mech + b.power_loss)?;
            info.set_item("power_terminal_w", b.power_terminal)?;
            info.set_item("energy_j", b.energy)?;
            info.set_item("bend", b.bend.to_vec())?;
        }
        info.set_item("termination", i.termination.map(|t| t.name()))?;
        let obs = observe(&step.obs, &applied, self.append_last_action);
        self.last = applied;
        Ok((obs, r, step.done, info))
    }

    /// The robot now, seen from its side as the report's skeleton figure draws it: `width` ×
    /// `height` pixels, row-major RGB bytes (drawn with the GIL released). The surrogate has
    /// no robot to draw: an error.
    fn render_rgb<'py>(
        &self,
        py: Python<'py>,
        width: u32,
        height: u32,
    ) -> PyResult<Bound<'py, PyBytes>> {
        if !(16..=4096).contains(&width) || !(16..=4096).contains(&height) {
            return Err(bad(
                "render",
                format!("expected a size from 16 to 4096 pixels, found {width}x{height}"),
            ));
        }
        let Backend::Sim(env) = &self.env else {
            return Err(bad("render", "the surrogate has no robot to draw"));
        };
        let skeleton = env.sim().skeleton();
        let rgb = py.detach(|| softq::report::picture::side_view(&skeleton, width, height));
        Ok(PyBytes::new(py, &rgb))
    }

    /// The evaluation metrics of the episode so far (paper §5.2, as the `evaluate` stage
    /// computes them): speed, distance, stability (eq. 13 and the authors' script's), COT
    /// (E/(m d) and the script's), swing period, time before failure.
    fn metrics<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        if self.walk.t.len() < 2 {
            return Ok(d);
        }
        let m = self.walk.metrics();
        d.set_item("speed_m_s", m.speed_m_s)?;
        d.set_item("distance_m", m.distance_m)?;
        d.set_item("time_s", m.time_s)?;
        d.set_item("failed", m.failed)?;
        d.set_item("stability", m.stability)?;
        d.set_item("stability_s", m.stability_s)?;
        d.set_item("cot_j_per_kg_m", m.cot)?;
        d.set_item("cot_mech_j_per_kg_m", m.cot_mech)?;
        d.set_item("cot_s_j_per_m", m.cot_s)?;
        d.set_item("swing_period_s", m.swing_period_s)?;
        Ok(d)
    }
}

/// What a surrogate environment is made of: the robot file (T_s, noise), eq. 12, the fitted
/// model of a `fit` stage's folder and the s0 of the collection it was fitted on.
fn load_surrogate(
    model: &Path,
    data: &Path,
    robot: Option<PathBuf>,
    v_ref: f64,
    eps4: f64,
    lateral_penalty: bool,
) -> PyResult<(Robot, GaitReward, Surrogate, Vec<f64>)> {
    let robot = load_robot(robot)?;
    let reward = reward(&robot, v_ref, eps4, lateral_penalty)?;
    let surrogate = Surrogate::load(model).map_err(|e| bad("model", e))?;
    let s0 = softq::stage::collection_s0(data).map_err(|e| bad("data", e))?;
    Ok((robot, reward, surrogate, s0))
}

/// Eq. 12 at the robot's T_s with the given settings.
fn reward(robot: &Robot, v_ref: f64, eps4: f64, lateral_penalty: bool) -> PyResult<GaitReward> {
    if !(v_ref.is_finite() && v_ref > 0.0) {
        return Err(bad(
            "v_ref",
            format!("expected a number > 0, found {v_ref}"),
        ));
    }
    if !(eps4.is_finite() && eps4 >= 0.0) {
        return Err(bad("eps4", format!("expected a number >= 0, found {eps4}")));
    }
    Ok(GaitReward::new(GaitRewardConfig {
        v_ref,
        ts: robot.ts,
        eps4,
        lateral_penalty,
        ..GaitRewardConfig::default()
    }))
}

impl SoftqCore {
    fn with(
        env: Backend,
        reward: GaitReward,
        robot: Robot,
        append_last_action: bool,
        expert_steps: usize,
    ) -> SoftqCore {
        let last = env.env_ref().rest_action();
        SoftqCore {
            env,
            reward,
            mounts: mounts(&robot),
            robot,
            append_last_action,
            expert_steps,
            last,
            k: 0,
            walk: Walk::default(),
        }
    }

    /// Appends the simulator's state to the episode's walk, as `evaluate` records it.
    fn record(&mut self, step: Option<&softq::env::Step>) {
        let Backend::Sim(sim) = &self.env else {
            return; // a learned model has no body to measure
        };
        if let Some(step) = step {
            self.walk.account(step, sim.ts());
        }
        self.walk.sample(&sim.sim().state(), &self.mounts);
    }
}

/// One step of every lane: observations, rewards, terminated.
type BatchStep = (Vec<Vec<f64>>, Vec<f64>, Vec<bool>);

/// `lanes` surrogates stepped with one network call (softq's `SurrogateBatch`), each with its
/// own eq. 12 reward, previous action and noise stream: lane i gives the bits that
/// `SoftqCore.surrogate` gives alone with the same seed and actions (a product's rows are
/// summed independently of each other). `Send`: the batch steps with the GIL released.
#[pyclass]
struct SurrogateBatchCore {
    batch: SurrogateBatch,
    rewards: Vec<GaitReward>,
    append_last_action: bool,
}

#[pymethods]
impl SurrogateBatchCore {
    #[new]
    #[pyo3(signature = (model, data, lanes, robot = None, noise = true, append_last_action = true, v_ref = 0.2, eps4 = 10.0, lateral_penalty = false))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        model: PathBuf,
        data: PathBuf,
        lanes: usize,
        robot: Option<PathBuf>,
        noise: bool,
        append_last_action: bool,
        v_ref: f64,
        eps4: f64,
        lateral_penalty: bool,
    ) -> PyResult<SurrogateBatchCore> {
        if !(1..=1 << 20).contains(&lanes) {
            return Err(bad(
                "num_envs",
                format!("expected 1 to 1048576, found {lanes}"),
            ));
        }
        let (robot, reward, surrogate, s0) =
            load_surrogate(&model, &data, robot, v_ref, eps4, lateral_penalty)?;
        let batch = SurrogateBatch::new(surrogate, &robot, s0, noise, lanes);
        Ok(SurrogateBatchCore {
            batch,
            rewards: vec![reward; lanes],
            append_last_action,
        })
    }

    #[getter]
    fn obs_dim(&self) -> usize {
        softq::surrogate::model::STATE + if self.append_last_action { 4 } else { 0 }
    }

    #[getter]
    fn action_dim(&self) -> usize {
        4
    }

    #[getter]
    fn lanes(&self) -> usize {
        self.batch.lanes()
    }

    /// Starts lane `i`'s episode at the collection's s0; `seed` seeds its observation noise.
    fn reset_lane(&mut self, i: usize, seed: u64) -> PyResult<Vec<f64>> {
        if i >= self.batch.lanes() {
            return Err(bad(
                "lane",
                format!("expected below {}, found {i}", self.batch.lanes()),
            ));
        }
        let obs = self.batch.reset_lane(i, seed);
        self.rewards[i].reset();
        // After a reset the appended previous action is the rest action, as in SoftqCore.
        let rest = softq::gait::REST_TROT;
        Ok(observe(&obs, &rest, self.append_last_action))
    }

    /// One step of every lane: (observations, rewards, terminated). Actions are clipped to
    /// the box before anything sees them, as `SoftqCore.step` does; a non-finite one is an
    /// error. The network runs with the GIL released.
    fn step_all(&mut self, py: Python<'_>, actions: Vec<Vec<f64>>) -> PyResult<BatchStep> {
        if actions.len() != self.batch.lanes() {
            return Err(bad(
                "actions",
                format!(
                    "expected {} rows, found {}",
                    self.batch.lanes(),
                    actions.len()
                ),
            ));
        }
        let mut applied = Vec::with_capacity(actions.len());
        for a in &actions {
            if a.len() != 4 {
                return Err(bad(
                    "actions",
                    format!("expected 4 values a row, found {}", a.len()),
                ));
            }
            if let Some(v) = a.iter().find(|v| !v.is_finite()) {
                return Err(bad("actions", format!("expected finite values, found {v}")));
            }
            applied.push(a.iter().map(|v| v.clamp(0.0, 1.0)).collect::<Vec<f64>>());
        }
        let batch = &mut self.batch;
        let steps = py.detach(|| batch.step_all(&applied));
        let (mut obs, mut rewards, mut done) = (Vec::new(), Vec::new(), Vec::new());
        for (i, (step, a)) in steps.iter().zip(&applied).enumerate() {
            rewards.push(self.rewards[i].reward(step, a));
            obs.push(observe(&step.obs, a, self.append_last_action));
            done.push(step.done);
        }
        Ok((obs, rewards, done))
    }
}

/// The expert trot's action at time `t` (s) [S]: period 0.8 s, four normalised actions.
#[pyfunction]
fn expert_action(t: f64) -> Vec<f64> {
    softq::rl::controller::expert_action(t)
}

#[pymodule]
fn _softq(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<SoftqCore>()?;
    m.add_class::<SurrogateBatchCore>()?;
    m.add_function(wrap_pyfunction!(expert_action, m)?)?;
    m.add("GAIT_TERMS", GAIT_TERMS.to_vec())?;
    m.add("PACKAGED_ROBOT", PACKAGED_ROBOT)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
