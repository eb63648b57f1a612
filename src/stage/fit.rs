//! `fit`: a DNN or LSTM surrogate on the first N sequences of a `collect` stage →
//! `model.safetensors`, `surrogate.toml`, `table` (loss curve), `summary`, `initial`.

use serde::{Deserialize, Serialize};
use toml::Spanned;

use super::collect::{initial_columns, read_sequences};
use super::{names, CollectStageConfig, InputRef, Resolved, Stage, StageContext, Tables};
use crate::artifact::Frame;
use crate::error::{Error, InputError, Result};
use crate::input::value::Count;
use crate::input::Source;
use crate::surrogate::model::Arch;
use crate::surrogate::{fit, FitConfig};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawFit {
    from: Spanned<String>,
    #[serde(default = "dnn")]
    arch: Arch,
    /// Train on the first N sequences of the input (default: all).
    sequences: Option<Count>,
    #[serde(default)]
    fit: FitConfig,
}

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

    fn resolve(raw: RawFit, src: &Source) -> Result<Resolved<Self>, InputError> {
        let f = &raw.fit;
        if f.epochs == 0 || f.batch == 0 || f.lr <= 0.0 || !(0.0..1.0).contains(&f.holdout) {
            return Err(src.error(
                Some(raw.from.span()),
                "fit: expected epochs >= 1, batch >= 1, lr > 0 and 0 <= holdout < 1",
            ));
        }
        if raw.arch.window() == 0 {
            return Err(src.error(Some(raw.from.span()), "fit: expected an LSTM window >= 1"));
        }
        Ok(Resolved {
            config: FitStageConfig {
                arch: raw.arch,
                sequences: raw.sequences.map(|c| c.0),
                fit: raw.fit,
            },
            inputs: vec![InputRef::new("from", raw.from, &[CollectStageConfig::KIND])],
        })
    }

    fn uses_seed(&self) -> bool {
        true
    }

    fn tables(&self) -> Tables {
        vec![
            ("table", names(&["epoch", "train_loss", "val_loss"])),
            (
                "summary",
                names(&["sequences", "samples", "final_train_loss", "final_val_loss"]),
            ),
            ("initial", initial_columns()),
        ]
    }

    fn run(&self, ctx: &StageContext) -> Result<()> {
        run(self, ctx)
    }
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
    let (mut model, curve) = fit(&data, config.arch, &config.fit, ctx.seed);
    model.save(ctx.out_dir)?;
    let mut t = Frame::new();
    t.push_f64("epoch", curve.iter().map(|e| e.epoch as f64).collect());
    t.push_f64("train_loss", curve.iter().map(|e| e.train_loss).collect());
    t.push_f64("val_loss", curve.iter().map(|e| e.val_loss).collect());
    t.write(ctx.out_dir, "table")?;
    let last = curve.last().copied();
    let mut s = Frame::new();
    s.push_f64("sequences", vec![data.len() as f64]);
    s.push_f64(
        "samples",
        vec![data.iter().map(|q| q.act.len()).sum::<usize>() as f64],
    );
    s.push_f64(
        "final_train_loss",
        vec![last.map_or(f64::NAN, |e| e.train_loss)],
    );
    s.push_f64(
        "final_val_loss",
        vec![last.map_or(f64::NAN, |e| e.val_loss)],
    );
    s.write(ctx.out_dir, "summary")?;
    let initial = Frame::read_parquet(&dir.join("initial.parquet"))?;
    initial.write(ctx.out_dir, "initial")
}
