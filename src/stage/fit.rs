//! `fit`: a DNN or LSTM surrogate on the first N sequences of a `collect` stage →
//! `model.safetensors`, `surrogate.toml`, `table` (loss curve), `summary`, `initial`.

use std::path::Path;

use serde::{Deserialize, Serialize};
use toml::Spanned;

use super::collect::{initial_columns, read_sequences};
use super::schema::{table, Table, Writes};
use super::{names, CollectStageConfig, InputRef, Resolved, Stage, StageContext, Tables};
use crate::artifact::Frame;
use crate::error::{Error, InputError, Result};
use crate::input::domain::{Domain, Key, Keys, MANY};
use crate::input::value::Count;
use crate::input::Source;
use crate::nn::safetensors;
use crate::surrogate::model::Arch;
use crate::surrogate::split::split_for;
use crate::surrogate::{fit_resumable, Epoch, FitConfig, FitState, Surrogate};

table! {
    /// `summary`: the size of the data fitted on and the last epoch's losses.
    pub struct FitSummary in "summary" {
        sequences,
        /// Transitions (sequence steps).
        samples,
        final_train_loss,
        final_val_loss,
    }
}

impl Writes<FitSummary> for FitStageConfig {}

table! {
    /// `held_out`: the transitions a fit held out (sequence index, step), written when the
    /// split is not ours (by sample, or after outlier removal): the authors' D_val [S], which
    /// a `validate` stage with `held_out = true` rolls out from.
    pub struct HeldOut in "held_out" {
        sequence,
        step,
    }
}

impl Writes<HeldOut> for FitStageConfig {}

table! {
    /// `split`: how many transitions were trained on, held out and removed as outliers
    /// (written with `held_out`).
    pub struct SplitSummary in "split" {
        trained,
        held_out,
        outliers,
    }
}

impl Writes<SplitSummary> for FitStageConfig {}

impl FitStageConfig {
    /// Whether the split is other than whole sequences held out with nothing removed.
    pub(crate) fn records_split(&self) -> bool {
        !self.fit.holdout_by.is_sequence() || self.fit.outliers.is_some()
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawFit {
    from: Spanned<String>,
    #[serde(default = "dnn")]
    arch: Arch,
    /// Train on the first N sequences of the input (default: all).
    sequences: Option<Count>,
    /// More `collect` stages whose sequences are all appended after those (iterated MBRL:
    /// each round's own sequences), in the order given.
    #[serde(default)]
    also: Vec<Spanned<String>>,
    #[serde(default)]
    fit: FitConfig,
}

/// The input roles of `also`'s stages, in order.
const ALSO: [&str; 8] = [
    "also.0", "also.1", "also.2", "also.3", "also.4", "also.5", "also.6", "also.7",
];

fn dnn() -> Arch {
    Arch::Dnn
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FitStageConfig {
    pub arch: Arch,
    pub sequences: Option<u64>,
    pub fit: FitConfig,
}

impl Stage for FitStageConfig {
    const KIND: &'static str = "fit";
    const VERSION: u32 = 4;
    type Raw = RawFit;
    const DOMAINS: &'static [Keys] = &[
        (
            "",
            &[
                Key {
                    path: "sequences",
                    domain: Domain::count(MANY),
                },
                Key {
                    path: "arch.window",
                    domain: Domain::count(100_000),
                },
            ],
        ),
        ("fit.", FitConfig::DOMAINS),
    ];

    fn resolve(raw: RawFit, src: &Source) -> Result<Resolved<Self>, InputError> {
        // Every `fit.` key and `arch.window` has its range in DOMAINS, checked already.
        if raw.also.len() > ALSO.len() {
            return Err(src.error(
                Some(raw.also[ALSO.len()].span()),
                format!("fit: expected at most {} stages in `also`", ALSO.len()),
            ));
        }
        let mut inputs = vec![InputRef::new("from", raw.from, &[CollectStageConfig::KIND])];
        for (role, stage) in ALSO.iter().zip(raw.also) {
            inputs.push(InputRef::new(role, stage, &[CollectStageConfig::KIND]));
        }
        Ok(Resolved {
            config: FitStageConfig {
                arch: raw.arch,
                sequences: raw.sequences.map(|c| c.0),
                fit: raw.fit,
            },
            inputs,
        })
    }

    fn uses_seed(&self) -> bool {
        true
    }

    fn tables(&self) -> Tables {
        let mut tables = vec![
            ("table", names(&["epoch", "train_loss", "val_loss"])),
            FitSummary::declared(),
            ("initial", initial_columns()),
        ];
        if self.records_split() {
            tables.extend([HeldOut::declared(), SplitSummary::declared()]);
        }
        tables
    }

    fn run(&self, ctx: &StageContext) -> Result<()> {
        run(self, ctx)
    }
}

/// Saves a fit's state (the model, Adam's moments and the sample order, then `fit.toml`)
/// through the checkpoint protocol of [`crate::artifact::checkpoint`].
fn save_checkpoint(dir: &Path, state: &mut FitState) -> Result<()> {
    let marker = FitToml {
        epochs: state.epochs,
        adam_steps: state.adam_steps,
        moments: state.adam_moments.len(),
        streams: state.streams,
        curve: state.curve.clone(),
    };
    crate::artifact::checkpoint::save(dir, "fit.toml", &marker, |new| {
        state.model.save(new)?;
        let mut t = safetensors::Tensors::new();
        for (i, (m, v)) in state.adam_moments.iter().enumerate() {
            t.insert(format!("{i:03}.exp_avg"), (vec![m.len()], m.clone()));
            t.insert(format!("{i:03}.exp_avg_sq"), (vec![v.len()], v.clone()));
        }
        // Sample indices are exact in f32 below 2^24 (16.7 million samples).
        assert!(state.order.len() < 1 << 24, "sample order fits f32 exactly");
        t.insert(
            "order".into(),
            (
                vec![state.order.len()],
                state.order.iter().map(|&i| i as f32).collect(),
            ),
        );
        safetensors::write(&new.join("fit_state.safetensors"), &t)
    })
}

#[derive(Serialize, Deserialize)]
struct FitToml {
    epochs: usize,
    adam_steps: u64,
    moments: usize,
    #[serde(with = "crate::artifact::checkpoint::positions")]
    streams: [u128; 2],
    curve: Vec<Epoch>,
}

/// The newest complete fit checkpoint in `dir` (or `<dir>.new`), restored.
fn load_checkpoint(dir: &Path) -> Result<Option<FitState>> {
    let Some((dir, saved)) = crate::artifact::checkpoint::load::<FitToml>(dir, "fit.toml")? else {
        return Ok(None);
    };
    let model = Surrogate::load(&dir)?;
    let tpath = dir.join("fit_state.safetensors");
    let t = safetensors::read(&tpath)?;
    let get = |key: &str| -> Result<Vec<f32>> {
        t.get(key)
            .map(|(_, v)| v.clone())
            .ok_or_else(|| InputError::at_path(&tpath, format!("no tensor `{key}`")).into())
    };
    let mut adam_moments = Vec::new();
    for i in 0..saved.moments {
        adam_moments.push((
            get(&format!("{i:03}.exp_avg"))?,
            get(&format!("{i:03}.exp_avg_sq"))?,
        ));
    }
    let order = get("order")?.into_iter().map(|x| x as usize).collect();
    Ok(Some(FitState {
        epochs: saved.epochs,
        model,
        adam_steps: saved.adam_steps,
        adam_moments,
        streams: saved.streams,
        order,
        curve: saved.curve,
    }))
}

fn run(config: &FitStageConfig, ctx: &StageContext) -> Result<()> {
    let (dir, _) = ctx.input::<CollectStageConfig>("from")?;
    let mut data = read_sequences(dir)?;
    if let Some(n) = config.sequences {
        if n as usize > data.len() {
            return Err(Error::failed(format!(
                "asked for {n} sequences, the input has {}",
                data.len()
            )));
        }
        data.truncate(n as usize);
    }
    for role in ALSO.iter().filter(|r| ctx.inputs.contains_key(**r)) {
        let (more, _) = ctx.input::<CollectStageConfig>(role)?;
        data.extend(read_sequences(more)?);
    }
    let resume = match &ctx.checkpoint {
        Some(c) => load_checkpoint(&c.dir)?,
        None => None,
    };
    if let (Some(state), Some(c)) = (&resume, &ctx.checkpoint) {
        eprintln!(
            "         resuming from {} after epoch {} of {}",
            c.dir.display(),
            state.epochs,
            config.fit.epochs
        );
    }
    let split = split_for(&data, &config.fit, ctx.seed);
    let mut save = |state: &mut FitState| -> Result<()> {
        match &ctx.checkpoint {
            Some(c) if c.every > 0 && state.epochs.is_multiple_of(c.every) => {
                save_checkpoint(&c.dir, state)
            }
            _ => Ok(()),
        }
    };
    let (mut model, curve) = fit_resumable(
        &data,
        &split,
        config.arch,
        &config.fit,
        ctx.seed,
        resume,
        &mut save,
    )?;
    model.save(ctx.out_dir)?;
    let mut t = Frame::new();
    t.push_f64("epoch", curve.iter().map(|e| e.epoch as f64).collect());
    t.push_f64("train_loss", curve.iter().map(|e| e.train_loss).collect());
    t.push_f64("val_loss", curve.iter().map(|e| e.val_loss).collect());
    t.write(ctx.out_dir, "table")?;
    let last = curve.last().copied();
    let summary = FitSummary {
        sequences: data.len() as f64,
        samples: data.iter().map(|q| q.act.len()).sum::<usize>() as f64,
        final_train_loss: last.map_or(f64::NAN, |e| e.train_loss),
        final_val_loss: last.map_or(f64::NAN, |e| e.val_loss),
    };
    FitSummary::write(&[summary], ctx.out_dir)?;
    if config.records_split() {
        let rows: Vec<HeldOut> = split
            .held_out
            .iter()
            .map(|&(s, t)| HeldOut {
                sequence: s as f64,
                step: t as f64,
            })
            .collect();
        HeldOut::write(&rows, ctx.out_dir)?;
        let summary = SplitSummary {
            trained: split.train.len() as f64,
            held_out: split.held_out.len() as f64,
            outliers: split.outliers as f64,
        };
        SplitSummary::write(&[summary], ctx.out_dir)?;
    }
    let initial = Frame::read_parquet(&dir.join("initial.parquet"))?;
    initial.write(ctx.out_dir, "initial")
}
