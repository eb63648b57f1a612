//! `validate`: a `fit` model on a `collect` validation set D_val → `table`: R^T and NRMSE^T
//! (eqs. 8, 9; for T = 1 these are R and NRMSE, eqs. 6, 7) for each horizon.

use serde::{Deserialize, Serialize};
use toml::Spanned;

use super::collect::read_sequences;
use super::fit::{FitSummary, HeldOut};
use super::schema::{table, Table, Writes};
use super::{CollectStageConfig, FitStageConfig, InputRef, Resolved, Stage, StageContext, Tables};
use crate::error::{Error, InputError, Result};
use crate::input::domain::{Domain, Key, Keys, MANY};
use crate::input::value::Count;
use crate::input::Source;
use crate::surrogate::data::Sequence;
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
    /// Start every this many steps (default 1: every start); with `held_out`, every this
    /// many held-out transitions.
    stride: Option<Count>,
    /// Roll out from the transitions the fit held out (its `held_out` table: the authors'
    /// D_val [S]) instead of every step; `data` is then the fit's own collection.
    #[serde(default)]
    held_out: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ValidateStageConfig {
    pub horizons: Vec<u64>,
    pub stride: u64,
    /// Left out of the hash when false (every stage before the option keeps its hash).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub held_out: bool,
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
                held_out: raw.held_out,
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
    let held_out: Vec<(usize, usize)> = if config.held_out {
        held_out_starts(ctx, &data)?
    } else {
        Vec::new()
    };
    let mut rows: Vec<Validation> = Vec::new();
    for &h in &config.horizons {
        let h_steps = h as usize;
        let (truth, pred) = if config.held_out {
            let starts: Vec<(usize, usize)> = held_out
                .iter()
                .filter(|&&(s, t)| t + h_steps <= data[s].act.len())
                .step_by(config.stride.max(1) as usize)
                .copied()
                .collect();
            model.rollouts_from(&data, &starts, h_steps)
        } else {
            model.rollouts(&data, h_steps, config.stride as usize)
        };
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

/// The fit's held-out transitions (its `held_out` table), each inside `data`.
fn held_out_starts(ctx: &StageContext, data: &[Sequence]) -> Result<Vec<(usize, usize)>> {
    let (_, fit) = ctx.input::<FitStageConfig>("model")?;
    if !fit.records_split() {
        return Err(Error::failed(
            "validate: held_out = true needs a fit that records its split (fit.holdout_by = \
             \"sample\" or fit.outliers); this one holds out whole sequences"
                .to_string(),
        ));
    }
    let rows = ctx.table::<FitStageConfig, HeldOut>("model")?;
    rows.iter()
        .map(|r| {
            let (s, t) = (r.sequence as usize, r.step as usize);
            if data.get(s).is_some_and(|q| t < q.act.len()) {
                Ok((s, t))
            } else {
                Err(Error::failed(format!(
                    "validate: held-out transition (sequence {s}, step {t}) is not in the \
                     data; with held_out = true, `data` must be the fit's own collection"
                )))
            }
        })
        .collect()
}
