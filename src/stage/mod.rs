//! Stage kinds: what each stage of the pipeline is configured with and how it runs. A stage is a
//! pure function of (resolved config, input artifacts, trial seed) that writes files into its
//! output folder; the runner takes care of caching, hashing and atomic commits.
//!
//! Adding a kind: a module with its raw serde struct, its resolved config (`Serialize`: the
//! JSON of it is hashed) and its `run`; a variant in [`StageConfig`]; a line in [`parse`].

mod evaluate;
mod gait_table;
mod surrogate;
mod tendon_inverse;
mod train;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use toml::de::DeValue;
use toml::Spanned;

pub use evaluate::{evaluate, EvaluateConfig};
pub use gait_table::GaitTableConfig;
pub use surrogate::{read_sequences, CollectStageConfig, FitStageConfig, ValidateStageConfig};
pub use tendon_inverse::TendonInverseConfig;
pub use train::{EnvConfig, TrainStageConfig};

use crate::error::{InputError, Result};
use crate::spec::{did_you_mean, Source};

/// Every stage kind, with its resolved config.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum StageConfig {
    /// The expert gait as actions, poses and tendon displacements (paper Fig. expert).
    GaitTable(GaitTableConfig),
    /// Leg poses recovered from a gait table's tendon displacements (inverse of eq. 2).
    TendonInverse(TendonInverseConfig),
    /// A controller walking the simulated robot: trace, metrics, pictures (paper §5.2).
    Evaluate(Box<EvaluateConfig>),
    /// SAC on an environment, optionally from another stage's agent.
    Train(Box<TrainStageConfig>),
    /// Sequences on the simulator for the surrogate (paper §3.3).
    Collect(Box<CollectStageConfig>),
    /// A DNN or LSTM surrogate fitted on collected sequences.
    Fit(FitStageConfig),
    /// A surrogate's accuracy on a validation set (eqs. 6–9).
    Validate(ValidateStageConfig),
}

/// Names of the stage kinds, as written in specs.
pub const KINDS: &[&str] = &[
    "collect",
    "evaluate",
    "fit",
    "gait_table",
    "tendon_inverse",
    "train",
    "validate",
];

/// A parsed stage: its config and its input references `(role, stage name)`.
pub struct Parsed {
    pub config: StageConfig,
    pub inputs: Vec<(String, Spanned<String>)>,
}

/// Parses `[stage.<name>]` into its kind's config.
pub fn parse(src: &Source, name: &str, table: Spanned<DeValue<'_>>) -> Result<Parsed, InputError> {
    if !matches!(table.get_ref(), DeValue::Table(_)) {
        return Err(src.error(
            Some(table.span()),
            format!("stage `{name}` must be a table"),
        ));
    }
    let span = table.span();
    let kind = match table.get_ref().get("kind") {
        Some(_) => {
            KindOnly::deserialize(toml::de::ValueDeserializer::from(table.clone()))
                .map_err(|e| src.toml_error(&e))?
                .kind
        }
        None => {
            return Err(src.error(
                Some(span),
                format!(
                    "stage `{name}` has no `kind`, expected one of {}",
                    KINDS.join(", ")
                ),
            ))
        }
    };
    let de = toml::de::ValueDeserializer::from(table);
    match kind.get_ref().as_str() {
        "gait_table" => gait_table::parse(src, de),
        "tendon_inverse" => tendon_inverse::parse(src, de),
        "evaluate" => evaluate::parse(src, de),
        "train" => train::parse(src, de),
        "collect" => surrogate::parse_collect(src, de),
        "fit" => surrogate::parse_fit(src, de),
        "validate" => surrogate::parse_validate(src, de),
        other => {
            let hint = did_you_mean(other, KINDS.iter().copied())
                .map(|s| format!(" (did you mean `{s}`?)"))
                .unwrap_or_default();
            Err(src.error(
                Some(kind.span()),
                format!(
                    "unknown stage kind `{other}`{hint}, expected one of {}",
                    KINDS.join(", ")
                ),
            ))
        }
    }
}

/// Reads only `kind`, ignoring the other keys (the kind's own struct rejects unknown ones).
#[derive(Deserialize)]
struct KindOnly {
    kind: Spanned<String>,
}

/// What a running stage sees.
pub struct StageContext<'a> {
    /// Empty folder to write artifacts into (renamed into the cache when the stage succeeds).
    pub out_dir: &'a Path,
    /// Trial seed for [`crate::rng::Stream`]s (only meaningful if the kind uses randomness).
    pub seed: u64,
    /// Artifact folder of every input, by role.
    pub inputs: BTreeMap<String, PathBuf>,
}

impl StageConfig {
    pub fn kind(&self) -> &'static str {
        match self {
            StageConfig::GaitTable(_) => "gait_table",
            StageConfig::TendonInverse(_) => "tendon_inverse",
            StageConfig::Evaluate(_) => "evaluate",
            StageConfig::Train(_) => "train",
            StageConfig::Collect(_) => "collect",
            StageConfig::Fit(_) => "fit",
            StageConfig::Validate(_) => "validate",
        }
    }

    /// Version of the kind's algorithm and output format. Bump it when a change to the code
    /// changes the stage's results: it goes into the stage hash, so old artifacts are not reused.
    pub fn version(&self) -> u32 {
        match self {
            StageConfig::GaitTable(_) => gait_table::VERSION,
            StageConfig::TendonInverse(_) => tendon_inverse::VERSION,
            StageConfig::Evaluate(_) => evaluate::VERSION,
            StageConfig::Train(_) => train::VERSION,
            StageConfig::Collect(_) | StageConfig::Fit(_) | StageConfig::Validate(_) => {
                surrogate::VERSION
            }
        }
    }

    /// Whether the trial seed affects the result. Deterministic stages leave the seed out of
    /// their hash, so every grid seed shares one artifact.
    pub fn uses_seed(&self) -> bool {
        match self {
            StageConfig::GaitTable(_) | StageConfig::TendonInverse(_) => false,
            StageConfig::Evaluate(c) => c.options.noise,
            StageConfig::Train(_) => true,
            StageConfig::Collect(c) => c.data_seed.is_none(),
            StageConfig::Fit(_) => true,
            StageConfig::Validate(_) => false,
        }
    }

    /// The stage's tables (`<file>.parquet`) with their columns, for validating outputs
    /// before anything runs. The first is the default, `table`.
    pub fn files(&self) -> Vec<(&'static str, Vec<String>)> {
        match self {
            StageConfig::GaitTable(_) => vec![("table", gait_table::columns())],
            StageConfig::TendonInverse(_) => vec![("table", tendon_inverse::columns())],
            StageConfig::Evaluate(_) => evaluate::files(),
            StageConfig::Train(_) => train::files(),
            StageConfig::Collect(_) => surrogate::collect_files(),
            StageConfig::Fit(_) => surrogate::fit_files(),
            StageConfig::Validate(_) => surrogate::validate_files(),
        }
    }

    pub fn run(&self, ctx: &StageContext) -> Result<()> {
        match self {
            StageConfig::GaitTable(c) => gait_table::run(c, ctx),
            StageConfig::TendonInverse(c) => tendon_inverse::run(c, ctx),
            StageConfig::Evaluate(c) => evaluate::run(c, ctx),
            StageConfig::Train(c) => train::run(c, ctx),
            StageConfig::Collect(c) => surrogate::run_collect(c, ctx),
            StageConfig::Fit(c) => surrogate::run_fit(c, ctx),
            StageConfig::Validate(c) => surrogate::run_validate(c, ctx),
        }
    }
}
