//! `collect`: sequences on the simulator for the surrogate (paper §3.3) → `table` (seq, step,
//! expert, s_t, a_t, s_{t+1}), `sequences` (per sequence: expert flag, length) and `initial`
//! (the noise-free s0 every surrogate episode starts from).

use std::path::Path;

use serde::{Deserialize, Serialize};
use toml::Spanned;

use super::{InputRef, Resolved, Stage, StageContext, Tables, TrainStageConfig};
use crate::artifact::Frame;
use crate::env::Env;
use crate::error::{InputError, Result};
use crate::input::domain::{Domain, Key, Keys, MANY};
use crate::input::value::Count;
use crate::input::Source;
use crate::rl::controller::observe;
use crate::rl::sac::Sac;
use crate::sim::{EnvOptions, SoftqEnv};
use crate::surrogate::data::{collect_range, Chooser, CollectConfig, MakeChooser, Sequence};
use crate::surrogate::model::{ACTION, STATE};

/// Names of the 10 state and 4 action components.
pub const STATE_NAMES: [&str; STATE] = [
    "roll", "pitch", "yaw", "vx", "vy", "vz", "f_fl", "f_fr", "f_rr", "f_rl",
];
pub const ACTION_NAMES: [&str; ACTION] = ["b1", "z1", "b2", "z2"];

pub(super) fn transition_columns() -> Vec<String> {
    let mut c: Vec<String> = ["seq", "step", "expert"].map(String::from).to_vec();
    c.extend(STATE_NAMES.iter().map(|n| format!("s_{n}")));
    c.extend(ACTION_NAMES.iter().map(|n| format!("a_{n}")));
    c.extend(STATE_NAMES.iter().map(|n| format!("next_{n}")));
    c
}

pub(super) fn initial_columns() -> Vec<String> {
    STATE_NAMES.iter().map(|n| format!("s_{n}")).collect()
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawCollect {
    robot: Spanned<String>,
    sequences: Count,
    /// Control steps per sequence at most (100 = the paper's 5 s episodes).
    steps: Count,
    /// Fraction of expert-gait sequences (0.02 [P]).
    expert_fraction: Option<f64>,
    /// Hold time of each random action value, in control steps [min, max].
    hold: Option<[Count; 2]>,
    /// Sensor noise on (default true [P]).
    noise: Option<bool>,
    /// A fixed data seed: it replaces the trial seed in the stage hash (and so in the stage's
    /// streams), so every grid seed shares one collection (default: the trial seed).
    data_seed: Option<u64>,
    /// A `train` stage whose agent drives the non-expert sequences (actions sampled from its
    /// policy, as in training) instead of the random holds: the policy's own data for
    /// iterated MBRL.
    agent: Option<Spanned<String>>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CollectStageConfig {
    pub collect: CollectConfig,
    pub data_seed: Option<u64>,
}

impl Stage for CollectStageConfig {
    const KIND: &'static str = "collect";
    const VERSION: u32 = 3;
    type Raw = RawCollect;
    const DOMAINS: &'static [Keys] = &[(
        "",
        &[
            Key {
                path: "sequences",
                domain: Domain::count(MANY),
            },
            Key {
                path: "steps",
                domain: Domain::count(MANY),
            },
            Key {
                path: "expert_fraction",
                domain: Domain::UNIT,
            },
            Key {
                path: "hold[]",
                domain: Domain::count(MANY),
            },
            Key {
                path: "data_seed",
                domain: Domain::whole(i64::MAX as u64),
            },
        ],
    )];

    fn resolve(raw: RawCollect, src: &Source) -> Result<Resolved<Self>, InputError> {
        let robot = super::load_robot(src, &raw.robot)?;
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
        Ok(Resolved {
            config: CollectStageConfig {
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
            },
            inputs: raw
                .agent
                .map(|a| InputRef::new("agent", a, &[TrainStageConfig::KIND]))
                .into_iter()
                .collect(),
        })
    }

    /// A fixed `data_seed` makes the data the same at every trial seed (e.g. one D_val).
    fn uses_seed(&self) -> bool {
        self.data_seed.is_none()
    }

    fn tables(&self) -> Tables {
        vec![
            ("table", transition_columns()),
            (
                "sequences",
                ["seq", "expert", "length"].map(String::from).to_vec(),
            ),
            ("initial", initial_columns()),
        ]
    }

    fn run(&self, ctx: &StageContext) -> Result<()> {
        run(self, ctx)
    }

    /// One part per checkpoint block of sequences.
    fn parts(&self) -> usize {
        self.collect.sequences.div_ceil(CHECKPOINT_BLOCK).max(1)
    }

    fn run_part(&self, ctx: &StageContext, part: usize) -> Result<()> {
        with_chooser(ctx, |chooser| collect_block(self, ctx, chooser, part)).map(drop)
    }
}

/// Sequences per checkpoint block of a collection (and per part under a cluster).
const CHECKPOINT_BLOCK: usize = 100;

/// Block `k` of a collection of `n` sequences.
fn block(n: usize, k: usize) -> BlockToml {
    let start = k * CHECKPOINT_BLOCK;
    BlockToml {
        start,
        end: (start + CHECKPOINT_BLOCK).min(n),
    }
}

/// The sequences of block `k`: read from its save in the checkpoint folder when there is one
/// (then `true`), collected (and saved, with checkpoints on) when not. Each finished block is
/// saved once, through the checkpoint protocol of [`crate::artifact::checkpoint`], as
/// `block-<k>/table.parquet` with `block.toml` (its sequences). The thread count is read for
/// every block, so a collection started beside another stage takes the cores that stage
/// leaves when it ends.
fn collect_block(
    config: &CollectStageConfig,
    ctx: &StageContext,
    chooser: Option<MakeChooser>,
    k: usize,
) -> Result<(Vec<Sequence>, bool)> {
    let block = block(config.collect.sequences, k);
    let saved_at = ctx
        .checkpoint
        .as_ref()
        .map(|c| c.dir.join(format!("block-{k:05}")));
    if let Some(dir) = &saved_at {
        if let Some((saved_dir, saved)) =
            crate::artifact::checkpoint::load::<BlockToml>(dir, "block.toml")?
        {
            if saved == block {
                return Ok((read_sequences(&saved_dir)?, true));
            }
        }
    }
    let threads = crate::tensor::pool::threads();
    let sequences = collect_range(
        &config.collect,
        ctx.seed,
        threads,
        block.start..block.end,
        chooser,
    );
    if let Some(dir) = &saved_at {
        crate::artifact::checkpoint::save(dir, "block.toml", &block, |new| {
            sequences_frame(&sequences).write(new, "table")
        })?;
    }
    Ok((sequences, false))
}

/// The collection, block by block ([`collect_block`]). Sequences depend only on their index
/// (each its own streams from the stage seed), so the result is the same bits whatever the
/// blocks, threads, restarts, and whether parts ran as separate tasks first.
fn collect_blocks(
    config: &CollectStageConfig,
    ctx: &StageContext,
    chooser: Option<MakeChooser>,
) -> Result<Vec<Sequence>> {
    let n = config.collect.sequences;
    let mut data = Vec::with_capacity(n);
    let mut resumed = 0;
    for k in 0..config.parts() {
        let (sequences, saved) = collect_block(config, ctx, chooser, k)?;
        if saved {
            resumed += sequences.len();
        }
        data.extend(sequences);
        (ctx.progress)(format!("sequence {}/{n}", data.len()));
    }
    if let (true, Some(c)) = (resumed > 0, &ctx.checkpoint) {
        eprintln!(
            "         resumed {resumed} of {n} sequences from {}",
            c.dir.display()
        );
    }
    Ok(data)
}

/// Runs `f` with the chooser of the collection's actions: the input agent's sampled policy
/// (one loaded per thread) when the stage names one, the random holds when not.
fn with_chooser<R>(
    ctx: &StageContext,
    f: impl FnOnce(Option<MakeChooser>) -> Result<R>,
) -> Result<R> {
    if !ctx.inputs.contains_key("agent") {
        return f(None);
    }
    let (dir, train) = ctx.input::<TrainStageConfig>("agent")?;
    // Loaded once here so that a bad artifact is an error, not a panic in a thread.
    Sac::load(dir, 0)?;
    let append = train.schedule.append_last_action;
    let make = || -> Box<dyn Chooser> {
        let agent = Sac::load(dir, 0).expect("loaded above");
        Box::new(AgentChooser { agent, append })
    };
    f(Some(&make))
}

/// A trained agent choosing a collection's actions: sampled from its policy (its `policy`
/// stream started from each sequence's own seed), on the observation with the previous
/// action appended when it was trained so.
struct AgentChooser {
    agent: Sac,
    append: bool,
}

impl Chooser for AgentChooser {
    fn start(&mut self, seed: u64) {
        self.agent.reseed(seed);
    }

    fn act(&mut self, obs: &[f64], last: &[f64]) -> Vec<f64> {
        self.agent.act(&observe(obs, last, self.append), false).0
    }
}

/// The marker of a saved block of a collection: its sequences `start..end`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct BlockToml {
    start: usize,
    end: usize,
}

/// The transition table of `data` (sequence numbers from 0).
fn sequences_frame(data: &[Sequence]) -> Frame {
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
    table
}

fn run(config: &CollectStageConfig, ctx: &StageContext) -> Result<()> {
    // The stage seed covers `data_seed` when it is set (through the hash), the trial seed when
    // not.
    let data = with_chooser(ctx, |chooser| collect_blocks(config, ctx, chooser))?;
    sequences_frame(&data).write(ctx.out_dir, "table")?;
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
