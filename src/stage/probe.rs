//! `probe`: fixed open-loop controllers from s0, the noise off, on the simulated SoftQ or a
//! `fit` stage's surrogate of it: does the environment reward a gait, and is standing a local
//! optimum of eq. 12? The controllers are the expert trot [S] scaled about the rest action by
//! an amplitude A, a(t) = a_rest + A·(a_expert(t) − a_rest): A = 0 is the rest action (the pose
//! of s0), A = 1 the expert trot. Writes
//! - `table`: one row per amplitude, for one episode of `steps` control steps (100 = 5 s, the
//!   training episode [P] Table 2): A, the mean forward speed v_x over the steps (as the
//!   training's evaluation measures it), the eq. 12 return and each of its terms' sums;
//! - `trace`: v_x and the reward at every step, per amplitude (`a_<k>_...`, k the amplitude's
//!   index).

use std::ops::ControlFlow;

use serde::{Deserialize, Serialize};
use toml::Spanned;

use super::schema::{table, Table, Writes};
use super::train::{build, resolve_env, EnvConfig, RawEnv};
use super::{episode_steps, Resolved, Stage, StageContext, Tables};
use crate::artifact::Frame;
use crate::error::{InputError, Result};
use crate::input::domain::{Domain, Key, Keys};
use crate::input::Source;
use crate::rl::controller::{rollout, Controller};
use crate::rl::reward::GAIT_TERMS;
use crate::sim::ActionSpace;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Raw {
    /// As a `train` stage's `env` (the simulator or a surrogate, with eq. 12's settings); the
    /// noise is off whatever it says.
    env: Spanned<RawEnv>,
    /// Amplitudes A about the rest action (default 0, 0.1, 0.25, 0.5, 0.75, 1).
    amplitudes: Option<Spanned<Vec<f64>>>,
    /// Control steps per episode (default 100 = 5 s at T_s = 0.05 s).
    steps: Option<Spanned<usize>>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ProbeConfig {
    pub env: EnvConfig,
    pub amplitudes: Vec<f64>,
    pub steps: usize,
}

const DEFAULT_AMPLITUDES: [f64; 6] = [0.0, 0.1, 0.25, 0.5, 0.75, 1.0];

table! {
    /// One controller's probe: the scaled expert at `amplitude`, its mean forward speed, eq.
    /// 12 return and steps, and each term's sum (in the order of [`GAIT_TERMS`]).
    pub struct ProbeRow in "table" {
        amplitude,
        speed_m_s,
        episode_return as "return",
        steps,
        term_alive,
        term_speed,
        term_jerk,
        term_band,
        term_ma16,
        term_lateral,
    }
}

impl Writes<ProbeRow> for ProbeConfig {}

impl Stage for ProbeConfig {
    const KIND: &'static str = "probe";
    const VERSION: u32 = 1;
    type Raw = Raw;
    const DOMAINS: &'static [Keys] = &[
        (
            "",
            &[
                Key {
                    path: "amplitudes[]",
                    domain: Domain::FINITE,
                },
                Key {
                    path: "steps",
                    domain: Domain::count(100_000),
                },
            ],
        ),
        super::train::ENV_DOMAINS[0],
        super::train::ENV_DOMAINS[1],
    ];

    fn resolve(raw: Raw, src: &Source) -> Result<Resolved<Self>, InputError> {
        let env_span = raw.env.span();
        let (mut env, inputs) = resolve_env(raw.env, src)?;
        match &mut env {
            EnvConfig::Softq { options, .. } => {
                if options.action_space != ActionSpace::Trot4 {
                    return Err(src.error(
                        Some(env_span),
                        "expected the trot action space (the probe scales the expert trot)",
                    ));
                }
                options.noise = false;
            }
            EnvConfig::Surrogate { noise, .. } => *noise = false,
            EnvConfig::PointMass { .. } => {
                return Err(src.error(
                    Some(env_span),
                    "expected env kind \"softq\" or \"surrogate\" (the probe drives the robot)",
                ))
            }
        }
        let amplitudes = match raw.amplitudes {
            Some(a) if a.get_ref().is_empty() || a.get_ref().iter().any(|v| !v.is_finite()) => {
                return Err(src.error(
                    Some(a.span()),
                    "expected a non-empty list of finite amplitudes",
                ))
            }
            Some(a) => a.into_inner(),
            None => DEFAULT_AMPLITUDES.to_vec(),
        };
        let steps = episode_steps(raw.steps, src)?;
        Ok(Resolved {
            config: ProbeConfig {
                env,
                amplitudes,
                steps,
            },
            inputs,
        })
    }

    /// Noise off, open-loop controllers: nothing is random.
    fn uses_seed(&self) -> bool {
        false
    }

    fn tables(&self) -> Tables {
        let mut trace = vec!["step".to_string(), "t_s".to_string()];
        for k in 0..self.amplitudes.len() {
            trace.push(format!("a_{k}_v_x_m_s"));
            trace.push(format!("a_{k}_reward"));
        }
        vec![ProbeRow::declared(), ("trace", trace)]
    }

    fn run(&self, ctx: &StageContext) -> Result<()> {
        let (mut env, mut reward) = build(&self.env, ctx)?;
        let ts = env.ts();
        let rest = env.rest_action();
        let mut rows: Vec<ProbeRow> = Vec::new();
        let mut trace = Frame::new();
        trace.push_f64("step", (0..self.steps).map(|k| k as f64).collect());
        trace.push_f64("t_s", (0..self.steps).map(|k| k as f64 * ts).collect());
        for (k, &amp) in self.amplitudes.iter().enumerate() {
            let obs = env.reset(0);
            reward.reset();
            let mut terms = [0.0; GAIT_TERMS.len()];
            let (mut ret, mut speed) = (0.0, 0.0);
            let (mut v_x, mut r_step) = (vec![f64::NAN; self.steps], vec![f64::NAN; self.steps]);
            let mut controller = Controller::Scaled {
                amplitude: amp,
                rest: rest.clone(),
            };
            let n = rollout(
                env.as_mut(),
                &mut controller,
                obs,
                self.steps,
                |_, i, a, s| {
                    let r = reward.reward(s, a);
                    for (sum, t) in terms.iter_mut().zip(reward.last_terms()) {
                        *sum += t;
                    }
                    ret += r;
                    speed += s.info.velocity[0];
                    v_x[i] = s.info.velocity[0];
                    r_step[i] = r;
                    ControlFlow::Continue(())
                },
            );
            let [alive, speed_term, jerk, band, ma16, lateral] = terms;
            rows.push(ProbeRow {
                amplitude: amp,
                speed_m_s: speed / n as f64,
                episode_return: ret,
                steps: n as f64,
                term_alive: alive,
                term_speed: speed_term,
                term_jerk: jerk,
                term_band: band,
                term_ma16: ma16,
                term_lateral: lateral,
            });
            trace.push_f64(&format!("a_{k}_v_x_m_s"), v_x);
            trace.push_f64(&format!("a_{k}_reward"), r_step);
        }
        ProbeRow::write(&rows, ctx.out_dir)?;
        trace.write(ctx.out_dir, "trace")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_term_columns_follow_the_reward_terms() {
        let terms: Vec<String> = GAIT_TERMS.iter().map(|t| format!("term_{t}")).collect();
        assert_eq!(ProbeRow::COLUMNS[4..], terms);
    }
}
