//! Stage kinds: what each stage of the pipeline is configured with and how it runs. A stage is a
//! pure function of (resolved config, input artifacts, stage seed) that writes files into its
//! output folder; the runner takes care of caching, hashing, atomic commits, and checking that
//! the stage wrote the tables it declares.
//!
//! **Adding a kind** is one file and one line: a module whose resolved config implements
//! [`Stage`] (kind name, version, spec table, inputs, tables, `run`), and its line
//! `Variant => module::Config,` in the `registry!` call below, which also declares the module.
//! Spec parsing, hashing, the list of kinds in error messages and the runner all go through
//! the registry.

use std::collections::BTreeMap;
use std::fmt::Debug;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use toml::de::DeValue;
use toml::Spanned;

pub use collect::read_sequences;
pub use evaluate::evaluate;
pub use train::{collection_s0, EnvConfig};

use crate::error::{Error, InputError, Result};
use crate::input::domain::Keys;
use crate::input::{did_you_mean, Source};

pub mod schema;
use schema::{Table, Writes};

/// The tables a stage writes (`<name>.parquet` and `.csv`), each with its columns in order.
/// The first is the default one, `table`.
pub type Tables = Vec<(&'static str, Vec<String>)>;

/// Column names as owned strings, for [`Stage::tables`].
pub(crate) fn names(columns: &[&str]) -> Vec<String> {
    columns.iter().map(|c| c.to_string()).collect()
}

/// A spec's `steps` of control steps for one run of a fixed controller or an agent: 1 to
/// 100 000, default 100 (5 s at T_s = 0.05 s, the paper's episode [P] Table 2).
pub(crate) fn episode_steps(
    steps: Option<Spanned<usize>>,
    src: &Source,
) -> Result<usize, InputError> {
    match steps {
        Some(s) if !(1..=100_000).contains(s.get_ref()) => {
            Err(src.error(Some(s.span()), "expected 1 <= steps <= 100000"))
        }
        Some(s) => Ok(s.into_inner()),
        None => Ok(100),
    }
}

/// `result` of reading a file the spec names at `at` (a robot file): an error about the file
/// as a whole (it cannot be read) is placed at the spec's key, one inside the file keeps its
/// own line and column and says where the spec named it.
pub(crate) fn named_file<T>(
    src: &Source,
    at: Option<std::ops::Range<usize>>,
    key: &str,
    result: Result<T, InputError>,
) -> Result<T, InputError> {
    result.map_err(|e| match &e.place {
        Some(crate::error::Place::Path(path)) => {
            src.error(at, format!("{key}: {}: {}", path.display(), e.message))
        }
        // Already at a place in the spec (a choice the spec made about the file).
        Some(crate::error::Place::File { path, .. }) if *path == src.path => e,
        _ => {
            let named = src.error(at, "");
            let place = named.place.map(|p| p.to_string()).unwrap_or_default();
            InputError::new(
                e.place,
                format!("{} (the file named by `{key}` at {place})", e.message),
            )
        }
    })
}

/// The robot file a stage's `robot` key names, errors placed as [`named_file`] places them.
pub(crate) fn load_robot(
    src: &Source,
    robot: &Spanned<String>,
) -> Result<crate::robot::Robot, InputError> {
    named_file(
        src,
        Some(robot.span()),
        "robot",
        crate::robot::Robot::load(Path::new(robot.get_ref())),
    )
}

/// One stage kind. Implemented by the kind's resolved config, whose JSON is hashed.
pub trait Stage: Debug + Clone + PartialEq + Serialize + Sized {
    /// The name in specs (`kind = "..."`) and in the cache (`results/cache/<kind>/`).
    const KIND: &'static str;
    /// Version of the kind's algorithm and output format. Bump it when a change to the code
    /// changes the stage's results: it goes into the stage hash, so old artifacts are not
    /// reused. `tests/cache_contract.rs` fails when a result changes under an unchanged hash.
    const VERSION: u32;
    /// The `[stage.<name>]` table as written, without `kind` (unknown keys are rejected).
    type Raw: DeserializeOwned;
    /// The domain of every numeric key of the spec table, checked before `Raw` is
    /// deserialised ([`crate::input::domain`]; `tests/spec_domains.rs` fails on a numeric
    /// config field no group declares).
    const DOMAINS: &'static [Keys];

    /// Validates the raw table into the config (robot files loaded, defaults filled) and names
    /// its inputs.
    fn resolve(raw: Self::Raw, src: &Source) -> Result<Resolved<Self>, InputError>;

    /// Whether the trial seed affects the result. Deterministic stages leave the seed out of
    /// their hash, so every grid seed shares one artifact.
    fn uses_seed(&self) -> bool;

    /// The tables this stage writes, for validating specs' outputs before anything runs (and
    /// checked by the runner after the stage ran).
    fn tables(&self) -> Tables;

    fn run(&self, ctx: &StageContext) -> Result<()>;

    /// Parts of the stage that can run as separate tasks before it (`run --stage HASH --part
    /// K`, one job of a cluster's array each): a part saves its result in the stage's
    /// checkpoint folder, where [`Stage::run`] finds it instead of computing it again. The
    /// stage's bits do not depend on how its parts ran. 1: the stage runs whole.
    fn parts(&self) -> usize {
        1
    }

    /// Runs part `part` (`< parts()`) into `ctx.checkpoint` (always set for a part).
    fn run_part(&self, _ctx: &StageContext, _part: usize) -> Result<()> {
        unreachable!("a stage of one part runs whole")
    }
}

/// A kind's config with the inputs its spec table names.
pub struct Resolved<S> {
    pub config: S,
    pub inputs: Vec<InputRef>,
}

impl<S> Resolved<S> {
    /// A stage without inputs.
    pub fn alone(config: S) -> Self {
        Resolved {
            config,
            inputs: Vec::new(),
        }
    }
}

/// One input as written in a spec: its role, the stage it names, and the kinds it accepts.
#[derive(Debug, Clone)]
pub struct InputRef {
    pub role: &'static str,
    pub stage: Spanned<String>,
    pub kinds: &'static [&'static str],
}

impl InputRef {
    pub fn new(role: &'static str, stage: Spanned<String>, kinds: &'static [&'static str]) -> Self {
        InputRef { role, stage, kinds }
    }
}

/// A stage's input as the runner hands it over: its artifact folder and its resolved config.
pub struct Input<'a> {
    pub dir: PathBuf,
    pub config: &'a StageConfig,
}

/// What a running stage sees.
pub struct StageContext<'a> {
    /// Empty folder to write artifacts into (renamed into the cache when the stage succeeds).
    pub out_dir: &'a Path,
    /// Seed of this stage's [`crate::rng::Stream`]s: [`crate::rng::stage_seed`] of its hash.
    pub seed: u64,
    /// Every input, by role.
    pub inputs: BTreeMap<String, Input<'a>>,
    /// Where a long stage says how far it is (one line; the runner shows it on its progress
    /// bar on a terminal, or prints it at most every 30 s otherwise).
    pub progress: &'a (dyn Fn(String) + Sync),
    /// Where a long stage keeps its checkpoints, and how often (a runner setting, not part of
    /// the stage hash); `None`: no checkpoints.
    pub checkpoint: Option<Checkpointing>,
}

/// A stage's checkpoint folder (`cache/<kind>/.ckpt-<hash>`, replaced atomically by each
/// save) and cadence (every `every` episodes, for `train`).
#[derive(Debug, Clone)]
pub struct Checkpointing {
    pub dir: std::path::PathBuf,
    pub every: usize,
}

impl StageContext<'_> {
    /// Input `role` as its kind's config, with its artifact folder.
    pub fn input<S: Registered>(&self, role: &str) -> Result<(&Path, &S)> {
        let input = self.input_ref(role);
        match S::of(input.config) {
            Some(config) => Ok((&input.dir, config)),
            None => Err(Error::failed(format!(
                "input `{role}` is a {} stage, expected {}",
                input.config.kind(),
                S::KIND
            ))),
        }
    }

    /// The rows of table `T` of input `role`, a stage of kind `S`, which writes it.
    pub fn table<S: Registered + Writes<T>, T: Table>(&self, role: &str) -> Result<Vec<T>> {
        let (dir, _) = self.input::<S>(role)?;
        T::read(dir)
    }

    fn input_ref(&self, role: &str) -> &Input<'_> {
        self.inputs
            .get(role)
            .unwrap_or_else(|| panic!("the spec checks that input `{role}` exists"))
    }
}

/// A parsed stage: its config and its inputs.
pub struct Parsed {
    pub config: StageConfig,
    pub inputs: Vec<InputRef>,
}

/// A kind in the registry: its config can be taken back out of a [`StageConfig`].
pub trait Registered: Stage {
    fn of(config: &StageConfig) -> Option<&Self>;
}

/// Deserialises a stage table (without `kind`) into `S::Raw` and resolves it.
fn parse_as<S: Stage>(
    src: &Source,
    name: &str,
    table: Spanned<DeValue<'_>>,
) -> Result<Resolved<S>, InputError> {
    crate::input::domain::check(src, name, &table, S::DOMAINS)?;
    let raw = S::Raw::deserialize(toml::de::ValueDeserializer::from(table))
        .map_err(|e| src.toml_error(&e))?;
    S::resolve(raw, src)
}

/// Generates, from one list, the kinds' modules (`mod <module>;`, config re-exported),
/// [`StageConfig`] (one variant per kind) and its dispatch.
macro_rules! registry {
    ($($(#[doc = $doc:literal])* $variant:ident => $module:ident :: $config:ident,)+) => {
        $(
            mod $module;
            pub use $module::$config;
        )+

        /// Every stage kind, with its resolved config. Serialises as the kind's config alone
        /// (the kind is hashed on its own line, see the hash text in `src/plan/mod.rs`).
        #[derive(Debug, Clone, PartialEq, Serialize)]
        #[serde(untagged)]
        pub enum StageConfig {
            $($(#[doc = $doc])* $variant(Box<$config>),)+
        }

        /// Every kind's numeric spec keys ([`Stage::DOMAINS`]), by kind, sorted by kind.
        pub fn domains() -> Vec<(&'static str, &'static [Keys])> {
            let mut d = vec![$((<$config as Stage>::KIND, <$config as Stage>::DOMAINS)),+];
            d.sort_unstable_by_key(|(k, _)| *k);
            d
        }

        /// Names of the stage kinds as written in specs, sorted.
        pub fn kinds() -> Vec<&'static str> {
            let mut k = vec![$(<$config as Stage>::KIND),+];
            k.sort_unstable();
            k
        }

        fn dispatch(
            kind: &str,
            src: &Source,
            name: &str,
            table: Spanned<DeValue<'_>>,
        ) -> Option<Result<Parsed, InputError>> {
            $(
                if kind == <$config as Stage>::KIND {
                    return Some(parse_as::<$config>(src, name, table).map(|r| Parsed {
                        config: StageConfig::$variant(Box::new(r.config)),
                        inputs: r.inputs,
                    }));
                }
            )+
            None
        }

        impl StageConfig {
            pub fn kind(&self) -> &'static str {
                match self { $(StageConfig::$variant(_) => <$config as Stage>::KIND,)+ }
            }
            /// See [`Stage::VERSION`].
            pub fn version(&self) -> u32 {
                match self { $(StageConfig::$variant(_) => <$config as Stage>::VERSION,)+ }
            }
            /// See [`Stage::uses_seed`].
            pub fn uses_seed(&self) -> bool {
                match self { $(StageConfig::$variant(c) => c.uses_seed(),)+ }
            }
            /// See [`Stage::tables`].
            pub fn files(&self) -> Tables {
                match self { $(StageConfig::$variant(c) => c.tables(),)+ }
            }
            pub fn run(&self, ctx: &StageContext) -> Result<()> {
                match self { $(StageConfig::$variant(c) => c.run(ctx),)+ }
            }
            /// See [`Stage::parts`].
            pub fn parts(&self) -> usize {
                match self { $(StageConfig::$variant(c) => c.parts(),)+ }
            }
            /// See [`Stage::run_part`].
            pub fn run_part(&self, ctx: &StageContext, part: usize) -> Result<()> {
                match self { $(StageConfig::$variant(c) => c.run_part(ctx, part),)+ }
            }
        }

        $(
            impl Registered for $config {
                fn of(config: &StageConfig) -> Option<&Self> {
                    match config {
                        StageConfig::$variant(c) => Some(c),
                        #[allow(unreachable_patterns)]
                        _ => None,
                    }
                }
            }
        )+
    };
}

registry! {
    /// The expert gait as actions, poses and tendon displacements (paper Fig. expert).
    GaitTable => gait_table::GaitTableConfig,
    /// Leg poses recovered from a gait table's tendon displacements (inverse of eq. 2).
    TendonInverse => tendon_inverse::TendonInverseConfig,
    /// A controller walking the simulated robot: trace, metrics, pictures (paper §5.2).
    Evaluate => evaluate::EvaluateConfig,
    /// Sequences on the simulator for the surrogate (paper §3.3).
    Collect => collect::CollectStageConfig,
    /// A DNN or LSTM surrogate fitted on collected sequences.
    Fit => fit::FitStageConfig,
    /// A surrogate's accuracy on a validation set (eqs. 6–9).
    Validate => validate::ValidateStageConfig,
    /// SAC on an environment, optionally from another stage's agent.
    Train => train::TrainStageConfig,
    /// Fixed controllers (the expert trot scaled about the rest action) and eq. 12's terms.
    Probe => probe::ProbeConfig,
    /// A surrogate-trained agent on the simulator and on its surrogate, step by step.
    Transfer => transfer::TransferConfig,
    Traverse => traverse::TraverseConfig,
}

/// Parses `[stage.<name>]` into its kind's config: reads `kind`, strips it, and hands the rest
/// of the table to the kind.
pub fn parse(src: &Source, name: &str, table: Spanned<DeValue<'_>>) -> Result<Parsed, InputError> {
    let span = table.span();
    let DeValue::Table(mut fields) = table.into_inner() else {
        return Err(src.error(Some(span), format!("stage `{name}` must be a table")));
    };
    let Some(kind) = fields.remove("kind") else {
        return Err(src.error(
            Some(span),
            format!(
                "stage `{name}` has no `kind`, expected one of {}",
                kinds().join(", ")
            ),
        ));
    };
    let kind_span = kind.span();
    let kind: String = String::deserialize(toml::de::ValueDeserializer::from(kind))
        .map_err(|e| src.toml_error(&e))?;
    match dispatch(&kind, src, name, Spanned::new(span, DeValue::Table(fields))) {
        Some(parsed) => parsed,
        None => {
            let hint = did_you_mean(&kind, kinds())
                .map(|s| format!(" (did you mean `{s}`?)"))
                .unwrap_or_default();
            Err(src.error(
                Some(kind_span),
                format!(
                    "unknown stage kind `{kind}`{hint}, expected one of {}",
                    kinds().join(", ")
                ),
            ))
        }
    }
}
