//! `validate`: a `fit` model on a `collect` validation set D_val → `table`: R^T and NRMSE^T
//! (eqs. 8, 9; for T = 1 these are R and NRMSE, eqs. 6, 7) for each horizon.

use serde::{Deserialize, Serialize};
use toml::Spanned;

use super::collect::read_sequences;
use super::fit::FitSummary;
use super::schema::{table, Table, Writes};
use super::{CollectStageConfig, FitStageConfig, InputRef, Resolved, Stage, StageContext, Tables};
use crate::error::{InputError, Result};
use crate::input::domain::{Domain, Key, Keys, MANY};
use crate::input::value::Count;
use crate::input::Source;
use crate::surrogate::metrics::{multi_step, ranges};
use crate::surrogate::Surrogate;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawValidate {
    /// The `fit` stage.
    model: Spanned<String>,
    /// The `collect` stage holding D_val.
    data: Spanned<String>,
    /// Horizons T in control steps (1 = one-step prediction).
    horizons: Vec<Count>,
    /// Start every this many steps (default 1: every start).
    stride: Option<Count>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ValidateStageConfig {
    pub horizons: Vec<u64>,
    pub stride: u64,
}

impl Stage for ValidateStageConfig {
    const KIND: &'static str = "validate";
    const VERSION: u32 = 4;
    type Raw = RawValidate;
    const DOMAINS: &'static [Keys] = &[(
        "",
        &[
            Key {
                path: "horizons[]",
                domain: Domain::count(MANY),
            },
            Key {
                path: "stride",
                domain: Domain::count(MANY),
            },
        ],
    )];

    fn resolve(raw: RawValidate, src: &Source) -> Result<Resolved<Self>, InputError> {
        if raw.horizons.is_empty() {
            return Err(src.error(
                Some(raw.model.span()),
                "validate: expected at least one horizon",
            ));
        }
        Ok(Resolved {
            config: ValidateStageConfig {
                horizons: raw.horizons.iter().map(|c| c.0).collect(),
                stride: raw.stride.map_or(1, |c| c.0),
            },
            inputs: vec![
                InputRef::new("model", raw.model, &[FitStageConfig::KIND]),
                InputRef::new("data", raw.data, &[CollectStageConfig::KIND]),
            ],
        })
    }

    fn uses_seed(&self) -> bool {
        false
    }

    fn tables(&self) -> Tables {
        files()
    }

    fn run(&self, ctx: &StageContext) -> Result<()> {
        run(self, ctx)
    }
}

table! {
    /// The surrogate's accuracy at one horizon T, a row per horizon.
    pub struct Validation in "table" {
        horizon_steps,
        horizon_s,
        /// Sequences the model was fitted on (its fit summary).
        train_sequences,
        /// R^T of the open-loop rollouts (eq. 8; eq. 6 at T = 1).
        r_t,
        /// NRMSE^T of the open-loop rollouts (eq. 9; eq. 7 at T = 1).
        nrmse_t,
        /// Rollouts of this horizon (their starts in the validation data).
        starts,
    }
}

impl Writes<Validation> for ValidateStageConfig {}

fn files() -> Tables {
    vec![Validation::declared()]
}

fn run(config: &ValidateStageConfig, ctx: &StageContext) -> Result<()> {
    let (model_dir, _) = ctx.input::<FitStageConfig>("model")?;
    let (data_dir, collection) = ctx.input::<CollectStageConfig>("data")?;
    let model = Surrogate::load(model_dir)?;
    let summary = ctx.table::<FitStageConfig, FitSummary>("model")?;
    let train_sequences = summary.first().map_or(f64::NAN, |s| s.sequences);
    let data = read_sequences(data_dir)?;
    let targets: Vec<Vec<f64>> = data.iter().flat_map(|s| s.obs[1..].to_vec()).collect();
    let range = ranges(&targets);
    let ts = collection.collect.robot.ts;
    let mut rows: Vec<Validation> = Vec::new();
    for &h in &config.horizons {
        let (truth, pred) = model.rollouts(&data, h as usize, config.stride as usize);
        let (r, e) = if truth.is_empty() {
            (f64::NAN, f64::NAN)
        } else {
            multi_step(&truth, &pred, &range)
        };
        rows.push(Validation {
            horizon_steps: h as f64,
            horizon_s: h as f64 * ts,
            train_sequences,
            r_t: r,
            nrmse_t: e,
            starts: truth.len() as f64,
        });
    }
    Validation::write(&rows, ctx.out_dir)
}
