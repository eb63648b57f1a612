//! The surrogate stages (paper §3.3):
//! - `collect`: sequences on the simulator → `table` (seq, step, expert, s_t, a_t, s_{t+1}),
//!   `sequences` (per sequence: expert flag, length) and `initial` (the noise-free s0);
//! - `fit`: a DNN or LSTM surrogate on the first N sequences of a `collect` stage →
//!   `model.safetensors`, `surrogate.toml`, `table` (loss curve), `summary`, `initial`;
//! - `validate`: a `fit` model on a `collect` validation set D_val → `table`: R^T and
//!   NRMSE^T (eqs. 8, 9; for T = 1 these are R and NRMSE, eqs. 6, 7) for each horizon.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use toml::Spanned;

use super::{Parsed, StageContext};
use crate::env::Env;
use crate::error::{InputError, Result};
use crate::report::frame::{Frame, Values};
use crate::robot::Robot;
use crate::sim::{EnvOptions, SoftqEnv};
use crate::spec::value::Count;
use crate::spec::Source;
use crate::surrogate::data::{collect, CollectConfig, Sequence};
use crate::surrogate::metrics::{multi_step, ranges};
use crate::surrogate::model::{Arch, ACTION, STATE};
use crate::surrogate::{fit, FitConfig, Surrogate};

pub const VERSION: u32 = 2;

/// Names of the 10 state and 4 action components.
pub const STATE_NAMES: [&str; STATE] = [
    "roll", "pitch", "yaw", "vx", "vy", "vz", "f_fl", "f_fr", "f_rr", "f_rl",
];
pub const ACTION_NAMES: [&str; ACTION] = ["b1", "z1", "b2", "z2"];

fn transition_columns() -> Vec<String> {
    let mut c: Vec<String> = ["seq", "step", "expert"].map(String::from).to_vec();
    c.extend(STATE_NAMES.iter().map(|n| format!("s_{n}")));
    c.extend(ACTION_NAMES.iter().map(|n| format!("a_{n}")));
    c.extend(STATE_NAMES.iter().map(|n| format!("next_{n}")));
    c
}

fn initial_columns() -> Vec<String> {
    STATE_NAMES.iter().map(|n| format!("s_{n}")).collect()
}

// ---- collect ----------------------------------------------------------------------------

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCollect {
    #[allow(dead_code)]
    kind: String,
    robot: String,
    sequences: Count,
    /// Control steps per sequence at most (100 = the paper's 5 s episodes).
    steps: Count,
    /// Fraction of expert-gait sequences (0.02 [P]).
    expert_fraction: Option<f64>,
    /// Hold time of each random action value, in control steps [min, max].
    hold: Option<[Count; 2]>,
    /// Sensor noise on (default true [P]).
    noise: Option<bool>,
    /// A fixed data seed (default: the trial seed).
    data_seed: Option<u64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CollectStageConfig {
    pub collect: CollectConfig,
    pub data_seed: Option<u64>,
}

pub(super) fn parse_collect(
    src: &Source,
    de: toml::de::ValueDeserializer<'_>,
) -> Result<Parsed, InputError> {
    let raw = RawCollect::deserialize(de).map_err(|e| src.toml_error(&e))?;
    let robot = Robot::load(&PathBuf::from(&raw.robot))?;
    let fraction = raw.expert_fraction.unwrap_or(0.02);
    let [lo, hi] = raw
        .hold
        .map_or([2, 10], |[a, b]| [a.0 as usize, b.0 as usize]);
    if !(0.0..=1.0).contains(&fraction) || lo > hi {
        return Err(src.error(
            None,
            "collect: expected 0 <= expert_fraction <= 1 and hold = [min, max] with min <= max",
        ));
    }
    // Data collection uses the collection gains [S].
    let mut options = EnvOptions::training(&robot);
    options.gains = robot.collect_actions;
    options.noise = raw.noise.unwrap_or(true);
    Ok(Parsed {
        config: super::StageConfig::Collect(Box::new(CollectStageConfig {
            collect: CollectConfig {
                robot,
                sequences: raw.sequences.0 as usize,
                steps: raw.steps.0 as usize,
                expert_fraction: fraction,
                hold_min: lo,
                hold_max: hi,
                options,
            },
            data_seed: raw.data_seed,
        })),
        inputs: Vec::new(),
    })
}

pub(super) fn collect_files() -> Vec<(&'static str, Vec<String>)> {
    vec![
        ("table", transition_columns()),
        (
            "sequences",
            ["seq", "expert", "length"].map(String::from).to_vec(),
        ),
        ("initial", initial_columns()),
    ]
}

pub(super) fn run_collect(config: &CollectStageConfig, ctx: &StageContext) -> Result<()> {
    let seed = config.data_seed.unwrap_or(ctx.seed);
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let data = collect(&config.collect, seed, threads);
    let names = transition_columns();
    let mut cols: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
    for (i, seq) in data.iter().enumerate() {
        for t in 0..seq.act.len() {
            let mut row = vec![i as f64, t as f64, f64::from(u8::from(seq.expert))];
            row.extend(&seq.obs[t]);
            row.extend(&seq.act[t]);
            row.extend(&seq.obs[t + 1]);
            for (c, v) in cols.iter_mut().zip(row) {
                c.push(v);
            }
        }
    }
    let mut table = Frame::new();
    for (n, c) in names.iter().zip(cols) {
        table.push_f64(n, c);
    }
    table.write(ctx.out_dir, "table")?;
    let mut seqs = Frame::new();
    seqs.push_f64("seq", (0..data.len()).map(|i| i as f64).collect());
    seqs.push_f64(
        "expert",
        data.iter().map(|s| f64::from(u8::from(s.expert))).collect(),
    );
    seqs.push_f64("length", data.iter().map(|s| s.act.len() as f64).collect());
    seqs.write(ctx.out_dir, "sequences")?;
    // The noise-free s0 every episode starts from (for environments built on a surrogate).
    let mut clean = config.collect.options;
    clean.noise = false;
    let s0 = SoftqEnv::new(&config.collect.robot, clean).reset(0);
    let mut initial = Frame::new();
    for (n, v) in initial_columns().iter().zip(s0) {
        initial.push_f64(n, vec![v]);
    }
    initial.write(ctx.out_dir, "initial")
}

/// Reads the sequences of a `collect` artifact.
pub fn read_sequences(dir: &Path) -> Result<Vec<Sequence>> {
    let t = Frame::read_parquet(&dir.join("table.parquet"))?;
    let col = |n: &str| -> Result<&[f64]> {
        t.f64(n).ok_or_else(|| {
            InputError::at_path(&dir.join("table.parquet"), format!("no column `{n}`")).into()
        })
    };
    let seq = col("seq")?;
    let expert = col("expert")?;
    let s: Vec<&[f64]> = STATE_NAMES
        .iter()
        .map(|n| col(&format!("s_{n}")))
        .collect::<Result<_>>()?;
    let a: Vec<&[f64]> = ACTION_NAMES
        .iter()
        .map(|n| col(&format!("a_{n}")))
        .collect::<Result<_>>()?;
    let next: Vec<&[f64]> = STATE_NAMES
        .iter()
        .map(|n| col(&format!("next_{n}")))
        .collect::<Result<_>>()?;
    let mut out: Vec<Sequence> = Vec::new();
    for r in 0..seq.len() {
        let i = seq[r] as usize;
        if out.len() <= i {
            out.push(Sequence {
                obs: vec![s.iter().map(|c| c[r]).collect()],
                act: Vec::new(),
                expert: expert[r] == 1.0,
            });
        }
        out[i].act.push(a.iter().map(|c| c[r]).collect());
        out[i].obs.push(next.iter().map(|c| c[r]).collect());
    }
    Ok(out)
}

// ---- fit --------------------------------------------------------------------------------

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFit {
    #[allow(dead_code)]
    kind: String,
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

pub(super) fn parse_fit(
    src: &Source,
    de: toml::de::ValueDeserializer<'_>,
) -> Result<Parsed, InputError> {
    let raw = RawFit::deserialize(de).map_err(|e| src.toml_error(&e))?;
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
    Ok(Parsed {
        config: super::StageConfig::Fit(FitStageConfig {
            arch: raw.arch,
            sequences: raw.sequences.map(|c| c.0),
            fit: raw.fit,
        }),
        inputs: vec![("from".to_string(), raw.from)],
    })
}

pub(super) fn fit_files() -> Vec<(&'static str, Vec<String>)> {
    let s = |c: &[&str]| c.iter().map(|x| x.to_string()).collect();
    vec![
        ("table", s(&["epoch", "train_loss", "val_loss"])),
        (
            "summary",
            s(&["sequences", "samples", "final_train_loss", "final_val_loss"]),
        ),
        ("initial", initial_columns()),
    ]
}

pub(super) fn run_fit(config: &FitStageConfig, ctx: &StageContext) -> Result<()> {
    let dir = &ctx.inputs["from"];
    let mut data = read_sequences(dir)?;
    if let Some(n) = config.sequences {
        if n as usize > data.len() {
            return Err(crate::error::Error::Stage {
                stage: "fit".into(),
                message: format!("asked for {n} sequences, the input has {}", data.len()),
            });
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

/// The sampling time of a `collect` artifact (from its manifest's robot).
fn collection_ts(dir: &Path) -> Result<f64> {
    let path = dir.join(crate::runner::MANIFEST);
    let text = std::fs::read_to_string(&path)
        .map_err(|e| crate::error::Error::io(format!("reading {}", path.display()), e))?;
    let manifest: toml::Value = toml::from_str(&text)
        .map_err(|e| InputError::at_path(&path, format!("not a manifest: {e}")))?;
    manifest
        .get("config")
        .and_then(|c| c.get("collect"))
        .and_then(|c| c.get("robot"))
        .and_then(|r| r.get("ts"))
        .and_then(toml::Value::as_float)
        .ok_or_else(|| {
            InputError::at_path(&path, "the `data` input is not a `collect` stage").into()
        })
}

// ---- validate ---------------------------------------------------------------------------

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawValidate {
    #[allow(dead_code)]
    kind: String,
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

pub(super) fn parse_validate(
    src: &Source,
    de: toml::de::ValueDeserializer<'_>,
) -> Result<Parsed, InputError> {
    let raw = RawValidate::deserialize(de).map_err(|e| src.toml_error(&e))?;
    if raw.horizons.is_empty() {
        return Err(src.error(
            Some(raw.model.span()),
            "validate: expected at least one horizon",
        ));
    }
    Ok(Parsed {
        config: super::StageConfig::Validate(ValidateStageConfig {
            horizons: raw.horizons.iter().map(|c| c.0).collect(),
            stride: raw.stride.map_or(1, |c| c.0),
        }),
        inputs: vec![
            ("model".to_string(), raw.model),
            ("data".to_string(), raw.data),
        ],
    })
}

pub(super) fn validate_files() -> Vec<(&'static str, Vec<String>)> {
    let s = |c: &[&str]| c.iter().map(|x| x.to_string()).collect();
    vec![(
        "table",
        s(&[
            "horizon_steps",
            "horizon_s",
            "train_sequences",
            "r_t",
            "nrmse_t",
            "starts",
        ]),
    )]
}

pub(super) fn run_validate(config: &ValidateStageConfig, ctx: &StageContext) -> Result<()> {
    let model = Surrogate::load(&ctx.inputs["model"])?;
    let summary = Frame::read_parquet(&ctx.inputs["model"].join("summary.parquet"))?;
    let train_sequences = summary.f64("sequences").map_or(f64::NAN, |v| v[0]);
    let data = read_sequences(&ctx.inputs["data"])?;
    let targets: Vec<Vec<f64>> = data.iter().flat_map(|s| s.obs[1..].to_vec()).collect();
    let range = ranges(&targets);
    let ts = collection_ts(&ctx.inputs["data"])?;
    let mut rows: Vec<[f64; 6]> = Vec::new();
    for &h in &config.horizons {
        let (truth, pred) = model.rollouts(&data, h as usize, config.stride as usize);
        let (r, e) = if truth.is_empty() {
            (f64::NAN, f64::NAN)
        } else {
            multi_step(&truth, &pred, &range)
        };
        rows.push([
            h as f64,
            h as f64 * ts,
            train_sequences,
            r,
            e,
            truth.len() as f64,
        ]);
    }
    let mut t = Frame::new();
    for (k, name) in validate_files()[0].1.iter().enumerate() {
        t.push(name, Values::F64(rows.iter().map(|r| r[k]).collect()));
    }
    t.write(ctx.out_dir, "table")
}
