//! The `env` table of a `train` (or `probe`) stage: as written, its numeric keys, resolved
//! (robot values included, so they are hashed), and built into an environment and reward.

use super::*;

#[derive(Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub(crate) enum RawEnv {
    /// The test task of [`crate::rl::point_mass`].
    PointMass {
        #[serde(default = "one")]
        target: f64,
    },
    /// A `fit` stage's surrogate of SoftQ (MBRL [P] §4.2) with the gait reward, started from
    /// the noise-free s0 of the `data` collection the model learned from.
    Surrogate {
        model: String,
        data: String,
        #[serde(default)]
        noise: bool,
        #[serde(default)]
        reward: GaitRewardConfig,
    },
    /// The simulated SoftQ with the paper's gait reward (eq. 12).
    Softq {
        robot: String,
        #[serde(default)]
        action_space: ActionSpace,
        #[serde(default)]
        noise: bool,
        #[serde(default)]
        binary_contacts: bool,
        #[serde(default)]
        reward: GaitRewardConfig,
    },
}

/// The environment of a spec's `env` table and the inputs it names (a surrogate's `model` and
/// `data`).
pub(crate) fn resolve_env(
    raw: Spanned<RawEnv>,
    src: &Source,
) -> Result<(EnvConfig, Vec<InputRef>), InputError> {
    let mut inputs = Vec::new();
    let env_span = raw.span();
    let env = match raw.into_inner() {
        RawEnv::PointMass { target } => EnvConfig::PointMass { target },
        RawEnv::Surrogate {
            model,
            data,
            noise,
            reward,
        } => {
            // Spans inside an internally tagged enum are lost: point at the env table.
            let at = |name: String| Spanned::new(env_span.clone(), name);
            inputs.push(InputRef::new("model", at(model), &[FitStageConfig::KIND]));
            inputs.push(InputRef::new("data", at(data), &[CollectStageConfig::KIND]));
            EnvConfig::Surrogate { noise, reward }
        }
        RawEnv::Softq {
            robot,
            action_space,
            noise,
            binary_contacts,
            mut reward,
        } => {
            // Spans inside an internally tagged enum are lost: point at the env table.
            let robot = crate::stage::named_file(
                src,
                Some(env_span.clone()),
                "env.robot",
                Robot::load(&PathBuf::from(&robot)),
            )?;
            let mut options = EnvOptions::training(&robot);
            options.action_space = action_space;
            options.noise = noise;
            options.binary_contacts = binary_contacts;
            reward.ts = robot.ts;
            EnvConfig::Softq {
                robot: Box::new(robot),
                options,
                reward,
            }
        }
    };
    Ok((env, inputs))
}

/// The numeric keys of an `env` table: the point mass's target, eq. 12's settings.
pub(crate) const ENV_DOMAINS: [Keys; 2] = [
    (
        "env.",
        &[Key {
            path: "target",
            domain: Domain::FINITE,
        }],
    ),
    ("env.reward.", GaitRewardConfig::DOMAINS),
];

fn one() -> f64 {
    1.0
}

/// The environment, resolved (robot values included, so they are hashed).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EnvConfig {
    PointMass {
        target: f64,
    },
    Softq {
        robot: Box<Robot>,
        options: EnvOptions,
        reward: GaitRewardConfig,
    },
    /// Robot, gains and T_s come from the `data` collection (inputs `model` and `data`).
    Surrogate {
        noise: bool,
        reward: GaitRewardConfig,
    },
}

/// The environment and its reward.
pub(crate) fn build(
    env: &EnvConfig,
    ctx: &StageContext,
) -> Result<(Box<dyn Env>, Box<dyn Reward>)> {
    Ok(match env {
        EnvConfig::PointMass { target } => {
            (Box::new(PointMass::new(*target)), Box::new(DistanceReward))
        }
        EnvConfig::Softq {
            robot,
            options,
            reward,
        } => (
            Box::new(SoftqEnv::new(robot, *options)),
            Box::new(GaitReward::new(*reward)),
        ),
        EnvConfig::Surrogate { noise, reward } => {
            let (model_dir, _) = ctx.input::<FitStageConfig>("model")?;
            let (data_dir, data) = ctx.input::<CollectStageConfig>("data")?;
            let robot = &data.collect.robot;
            let s0 = collection_s0(data_dir)?;
            let mut reward = *reward;
            reward.ts = robot.ts;
            (
                Box::new(SurrogateEnv::new(
                    Surrogate::load(model_dir)?,
                    robot,
                    s0,
                    *noise,
                )),
                Box::new(GaitReward::new(reward)),
            )
        }
    })
}

/// The noise-free initial observation s0 of a `collect` stage's sequences (its `initial`
/// table): where a surrogate environment starts.
pub fn collection_s0(data_dir: &Path) -> Result<Vec<f64>> {
    let initial = Frame::read_parquet(&data_dir.join("initial.parquet"))?;
    initial_columns()
        .iter()
        .map(|c| initial.f64(c).map(|v| v[0]))
        .collect::<Option<_>>()
        .ok_or_else(|| Error::failed("the collection's `initial` table lacks s0"))
}
