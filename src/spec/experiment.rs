//! The experiment spec: raw serde mirror of the file, and its resolution into an [`Experiment`].

use std::collections::BTreeMap;
use std::ops::Range;
use std::path::{Path, PathBuf};

use serde::de::IgnoredAny;
use serde::Deserialize;
use toml::de::{DeTable, DeValue};
use toml::Spanned;

use super::claim::{ClaimSpec, RawClaim};
use super::grid::{cartesian, grid_axes, is_named_axis, value_label, Axis, MAX_GRID_POINTS};
use super::outputs::quoted;
use super::Profile;
use crate::error::InputError;
use crate::input::value::Name;
use crate::input::{did_you_mean, Source, SET_TABLE};
use crate::stage::{self, StageConfig};

pub(super) type Val<'i> = Spanned<DeValue<'i>>;

/// A resolved, validated experiment: every grid point with its stage configs.
#[derive(Debug, Clone)]
pub struct Experiment {
    /// Folder name under `results/` and `figures/`.
    pub name: String,
    pub title: String,
    /// Paper artifacts reproduced, e.g. `["Fig. expert"]`.
    pub reproduces: Vec<String>,
    pub description: String,
    pub path: PathBuf,
    pub profile: Profile,
    /// Grid points in a fixed order (axes sorted by name, the last axis varying fastest).
    pub points: Vec<GridPoint>,
    pub figures: Vec<FigureSpec>,
    pub tables: Vec<TableSpec>,
    /// The paper's claims this experiment decides, in spec order.
    pub claims: Vec<ClaimSpec>,
}

#[derive(Debug, Clone)]
pub struct GridPoint {
    /// `(axis, value)` for every grid axis, `seed` included.
    pub label: Vec<(String, String)>,
    /// The trial seed every rng stream of this point derives from (default 0).
    pub seed: u64,
    /// Stages in dependency order (ties broken by name).
    pub stages: Vec<StageInstance>,
}

impl GridPoint {
    /// The value at dotted `key` (e.g. `sac.batch`) of stage `stage`'s resolved config here;
    /// `None` when the stage or the key is not there.
    pub fn config_value(&self, stage: &str, key: &str) -> Option<toml::Value> {
        let st = self.stages.iter().find(|s| s.name == stage)?;
        let value = toml::Value::try_from(&st.config).expect("configs serialise");
        key.split('.').try_fold(&value, |v, k| v.get(k)).cloned()
    }
}

#[derive(Debug, Clone)]
pub struct StageInstance {
    /// Name in the spec (`[stage.<name>]`).
    pub name: String,
    pub config: StageConfig,
    /// `(role, stage name)` for every input.
    pub inputs: Vec<(String, String)>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawExperiment {
    name: Name,
    title: String,
    reproduces: Vec<String>,
    #[serde(default)]
    description: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDoc {
    experiment: RawExperiment,
    #[allow(dead_code)]
    stage: IgnoredAny,
    #[serde(default)]
    figure: Vec<FigureSpec>,
    #[serde(default)]
    table: Vec<RawTable>,
    #[serde(default)]
    claim: Vec<RawClaim>,
}

/// A line figure: panels stacked vertically sharing the x axis, each with a list of series.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FigureSpec {
    /// File name under `figures/<experiment>/` (`.svg` and `.png`).
    pub name: Name,
    /// Stage whose table is plotted.
    pub stage: Spanned<String>,
    /// Which of the stage's tables (default `table`; e.g. `trace` of an `evaluate` stage).
    pub file: Option<Spanned<String>>,
    pub title: String,
    pub x: AxisSpec,
    pub panel: Vec<PanelSpec>,
    /// Pool the rows of every grid point and draw, per value of the `lines_by` axes, the mean
    /// over the rest (e.g. seeds) at each x, with a band from the minimum to the maximum.
    pub aggregate: Option<AggregateSpec>,
    /// Only the grid points with these axis values (`{ v_ref = "0.2" }`; default: all).
    #[serde(default)]
    pub only: BTreeMap<String, String>,
    /// Legend names of grid values, per axis: `{ "stage.fit.arch.kind" = { dnn = "DNN" } }`
    /// (default `axis=value`).
    #[serde(default)]
    pub labels: BTreeMap<String, BTreeMap<String, String>>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AggregateSpec {
    /// Grid axes that make separate lines (default: none, one line per series).
    #[serde(default)]
    pub lines_by: Vec<Spanned<String>>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisSpec {
    pub column: Spanned<String>,
    /// Axis label, with its unit.
    pub label: String,
    /// Logarithmic scale (e.g. dataset sizes from 25 to 2500).
    #[serde(default)]
    pub log: bool,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PanelSpec {
    /// y-axis label, with its unit.
    pub y_label: String,
    /// Same scale on both axes (for pictures of the robot).
    #[serde(default)]
    pub equal_aspect: bool,
    pub series: Vec<SeriesSpec>,
    /// Horizontal reference lines, e.g. the paper's values: `{ y = 0.36, label = "paper" }`.
    #[serde(default)]
    pub marks: Vec<MarkSpec>,
}

/// A horizontal dashed line across the panel (a value the paper reports).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarkSpec {
    pub y: f64,
    pub label: String,
    /// Index into the report palette (default 7, black).
    pub color: Option<usize>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SeriesSpec {
    /// Stage of this series (default: the figure's); same table `file`.
    pub stage: Option<Spanned<String>>,
    /// Draw only the grid point whose `best` column of this stage's `table` is largest (e.g.
    /// the fastest agent: `best = "speed_m_s"`).
    pub best: Option<Spanned<String>>,
    pub column: Spanned<String>,
    /// x column of this series (default: the figure's).
    pub x: Option<Spanned<String>>,
    pub label: String,
    #[serde(default)]
    pub line: LineStyle,
    /// Index into the report palette (default: the series' position in its panel).
    pub color: Option<usize>,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LineStyle {
    #[default]
    Solid,
    Dashed,
}

/// A table output, written as `results/<experiment>/<name>.csv` and `.md`, of one of three
/// kinds (see [`TableKind`]).
#[derive(Debug, Clone)]
pub struct TableSpec {
    pub name: Name,
    pub kind: TableKind,
}

/// What a table shows. A spec's `[[table]]` is one of these by the key it gives — `stage`,
/// `rows` or `config` — and a key of another kind beside it is an error at its position.
#[derive(Debug, Clone)]
pub enum TableKind {
    /// A stage's table, one block of rows per grid point (grid columns added).
    Stage {
        stage: Spanned<String>,
        /// Which of the stage's tables (default `table`).
        file: Option<Spanned<String>>,
        /// Columns to keep, in this order (default: all).
        columns: Option<Vec<Spanned<String>>>,
        /// The paper's values for some columns: written as a last row with `source = "paper"`
        /// (computed rows say `softq`), so every table shows the paper's numbers beside ours.
        paper: Option<Spanned<BTreeMap<String, f64>>>,
    },
    /// A summary over the grid points: per row and column "[min, max] / mean" and the mean
    /// with its 95 % bootstrap interval.
    Summary {
        rows: Vec<SummaryRow>,
        columns: Vec<Spanned<String>>,
    },
    /// Resolved stage configs (the paper's Table hyperpara or structure rendered from what
    /// ran): these stages, one column each beside the paper's value, a row per key.
    Config {
        stages: Vec<Spanned<String>>,
        hyperparameters: Vec<HyperRow>,
    },
}

/// A `[[table]]` as written: the keys of every kind, sorted out into a [`TableSpec`] when the
/// outputs are checked.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawTable {
    pub name: Name,
    pub stage: Option<Spanned<String>>,
    pub rows: Option<Spanned<Vec<SummaryRow>>>,
    pub file: Option<Spanned<String>>,
    pub columns: Option<Spanned<Vec<Spanned<String>>>>,
    pub paper: Option<Spanned<BTreeMap<String, f64>>>,
    pub config: Option<Spanned<Vec<Spanned<String>>>>,
    pub hyperparameters: Option<Spanned<Vec<HyperRow>>>,
}

/// One row of a config table.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HyperRow {
    /// Dotted key in the stage's resolved config, e.g. `sac.batch`.
    pub key: Spanned<String>,
    /// The paper's name for it, e.g. `batch size`.
    pub label: String,
    /// The paper's value for each stage of `config`, as it prints it ("" where it gives none).
    pub paper: Spanned<Vec<String>>,
}

/// One row of a summary table: the one-row tables of `from` (`"stage"` for its `table`,
/// `"stage:file"` for another), side by side, over every grid point (stages that do not
/// depend on a grid axis count once per distinct stage).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SummaryRow {
    pub label: String,
    pub from: Vec<Spanned<String>>,
    /// The paper's figures for this row, as it prints them (a row `source = "paper"` below).
    #[serde(default)]
    pub paper: BTreeMap<String, String>,
    /// For sources with several rows: the row whose columns have these values (e.g.
    /// `{ horizon_s = 1.0 }`); default the first row.
    pub rows: Option<BTreeMap<String, f64>>,
}

impl SummaryRow {
    /// `(stage, file)` of every source.
    pub fn sources(&self) -> Vec<(Spanned<String>, Option<Spanned<String>>)> {
        self.from
            .iter()
            .map(|f| match f.get_ref().split_once(':') {
                Some((stage, file)) => (
                    Spanned::new(f.span(), stage.to_string()),
                    Some(Spanned::new(f.span(), file.to_string())),
                ),
                None => (f.clone(), None),
            })
            .collect()
    }
}

/// Reads, overrides, expands and validates one spec file (the phases of the module docs).
pub fn load(path: &Path, profile: Profile, sets: &[String]) -> Result<Experiment, InputError> {
    // 1. parse (the file alone first, so its syntax errors point into it), 2. overrides.
    let mut src = Source::read(path)?;
    DeTable::parse(src.file_text()).map_err(|e| src.toml_error(&e))?;
    src.append_sets(sets)?;
    let text = src.text.clone();
    let doc = DeTable::parse(&text).map_err(|e| src.toml_error(&e))?;
    let doc_span = doc.span();
    let mut root = doc.into_inner();
    apply_overrides(&src, &mut root, profile)?;

    // 3. the grid (after the overrides, which may change it: `grid.seed = [0]`).
    let axes = grid_axes(&src, root.remove("grid"))?;
    for axis in &axes {
        if axis.name != "seed" {
            for path in &axis.sets {
                check_path_prefix(&src, &root, path, axis.span.clone())?;
            }
        }
    }

    // 4. typed tables: the document, then every grid point's stages.
    check_stage_tables(&src, &root)?;
    let raw: RawDoc = RawDoc::deserialize(toml::de::Deserializer::from(Spanned::new(
        doc_span,
        root.clone(),
    )))
    .map_err(|e| src.toml_error(&e))?;
    // Each grid point is a set of resolved stages: a grid is bounded before it is expanded.
    let size = axes
        .iter()
        .try_fold(1usize, |n, a| n.checked_mul(a.values.len()))
        .filter(|&n| n <= MAX_GRID_POINTS);
    if size.is_none() {
        let sizes: Vec<String> = axes.iter().map(|a| a.values.len().to_string()).collect();
        return Err(src.error(
            axes.first().map(|a| a.span.clone()),
            format!(
                "the grid has {} points, expected at most {MAX_GRID_POINTS}",
                sizes.join(" × ")
            ),
        ));
    }
    let points = cartesian(&axes)
        .iter()
        .map(|assignment| resolve_point(&src, &root, &axes, assignment))
        .collect::<Result<Vec<_>, _>>()?;
    let (tables, claims) = super::outputs::check(&src, &points, &raw.figure, raw.table, raw.claim)?;

    Ok(Experiment {
        name: raw.experiment.name.0,
        title: raw.experiment.title,
        reproduces: raw.experiment.reproduces,
        description: raw.experiment.description,
        path: path.to_path_buf(),
        profile,
        points,
        figures: raw.figure,
        tables,
        claims,
    })
}

/// Applies the chosen profile's overrides (`[profile.<name>]`), then `--set key.path=value`.
fn apply_overrides(
    src: &Source,
    root: &mut DeTable<'_>,
    profile: Profile,
) -> Result<(), InputError> {
    let set_values = root.remove(SET_TABLE).map(|v| v.into_inner());
    if let Some(profiles) = root.remove("profile") {
        let DeValue::Table(profiles) = profiles.into_inner() else {
            return Err(src.error(None, "`profile` must be a table of profiles"));
        };
        for (name, table) in profiles.iter() {
            if name.get_ref().parse::<Profile>().is_err() {
                return Err(src.error(
                    Some(name.span()),
                    format!(
                        "unknown profile `{}`, expected one of paper, standard, quick",
                        name.get_ref()
                    ),
                ));
            }
            if name.get_ref() != profile.as_str() {
                continue;
            }
            let DeValue::Table(table) = table.get_ref() else {
                return Err(src.error(Some(table.span()), "expected a table of overrides"));
            };
            let mut leaves = Vec::new();
            flatten("", table, &mut leaves);
            for (key, key_span, value) in leaves {
                set_path(src, root, &key, key_span, value)?;
            }
        }
    }
    if let Some(DeValue::Table(sets)) = set_values {
        for (index, value) in sets.iter() {
            let i: usize = index
                .get_ref()
                .parse()
                .expect("virtual --set keys are indices");
            let key = src.set_key(i).to_string();
            set_path(src, root, &key, value.span(), value.clone())?;
        }
    }
    Ok(())
}

/// The document has a non-empty table of stages.
fn check_stage_tables(src: &Source, root: &DeTable<'_>) -> Result<(), InputError> {
    match root.get("stage") {
        Some(v) => match v.get_ref() {
            DeValue::Table(t) if t.is_empty() => Err(src.error(
                None,
                "no stages, expected at least one `[stage.<name>]` table",
            )),
            DeValue::Table(_) => Ok(()),
            _ => Err(src.error(Some(v.span()), "`stage` must be a table of stages")),
        },
        None => Err(src.error(
            None,
            "missing `[stage.<name>]` tables, expected at least one stage",
        )),
    }
}

/// One grid point: its values applied to the stage tables, every stage resolved, inputs
/// checked (they exist and have an accepted kind), stages in dependency order.
fn resolve_point<'i>(
    src: &Source,
    root: &DeTable<'i>,
    axes: &[Axis<'i>],
    assignment: &[(usize, Val<'i>)],
) -> Result<GridPoint, InputError> {
    let mut tree = root.clone();
    let mut seed = 0u64;
    let mut label = Vec::new();
    for (i, value) in assignment {
        let axis = &axes[*i];
        label.push((axis.name.clone(), value_label(value.get_ref())));
        if axis.name == "seed" {
            seed = value
                .get_ref()
                .as_integer()
                .and_then(|i| i.as_str().parse::<u64>().ok())
                .ok_or_else(|| {
                    src.error(Some(value.span()), "expected a seed: a whole number ≥ 0")
                })?;
        } else {
            for path in &axis.sets {
                set_path(src, &mut tree, path, axis.span.clone(), value.clone())?;
            }
        }
    }
    let Some(DeValue::Table(stage_tables)) = tree.get("stage").map(|v| v.get_ref()) else {
        unreachable!("checked by check_stage_tables")
    };
    let mut stages = Vec::new();
    for (name, table) in stage_tables.iter() {
        let parsed = stage::parse(src, name.get_ref(), table.clone())?;
        stages.push((name.get_ref().to_string(), parsed));
    }
    let names: Vec<&str> = stages.iter().map(|(n, _)| n.as_str()).collect();
    let kind_of: BTreeMap<&str, &str> = stages
        .iter()
        .map(|(n, p)| (n.as_str(), p.config.kind()))
        .collect();
    for input in stages.iter().flat_map(|(_, p)| &p.inputs) {
        let target = input.stage.get_ref();
        if !kind_of.contains_key(target.as_str()) {
            let hint = did_you_mean(target, names.iter().copied())
                .map(|s| format!(" (did you mean `{s}`?)"))
                .unwrap_or_default();
            return Err(src.error(
                Some(input.stage.span()),
                format!(
                    "unknown stage `{target}`{hint}, expected one of {}",
                    quoted(&names)
                ),
            ));
        }
    }
    // Cycles before kinds: a cycle is the first thing to fix.
    let mut wrong_kind = None;
    for (user, parsed) in &stages {
        for input in &parsed.inputs {
            let target = input.stage.get_ref();
            let kind = kind_of[target.as_str()];
            if wrong_kind.is_none() && !input.kinds.contains(&kind) {
                wrong_kind = Some(src.error(
                    Some(input.stage.span()),
                    format!(
                        "input `{}` of stage `{user}` is `{target}`, a stage of kind {kind}, expected one of kind {}",
                        input.role,
                        input.kinds.join(" or ")
                    ),
                ));
            }
        }
    }
    let ordered = order_stages(src, stages)?;
    if let Some(e) = wrong_kind {
        return Err(e);
    }
    Ok(GridPoint {
        label,
        seed,
        stages: ordered,
    })
}

/// Leaf values of a nested override table as `(dotted.path, key span, value)`.
pub(super) fn flatten<'i>(
    prefix: &str,
    table: &DeTable<'i>,
    out: &mut Vec<(String, Range<usize>, Val<'i>)>,
) {
    for (key, value) in table.iter() {
        let path = format!("{prefix}{}", key.get_ref());
        match value.get_ref() {
            // A named grid axis is one value (a profile may replace it whole).
            DeValue::Table(inner) if !is_named_axis(inner) => {
                flatten(&format!("{path}."), inner, out)
            }
            _ => out.push((path, key.span(), value.clone())),
        }
    }
}

/// Sets `path` (dotted) in `root`. Every table on the way must exist; the leaf may be new, in
/// which case typed deserialisation decides whether it is a known key.
fn set_path<'i>(
    src: &Source,
    root: &mut DeTable<'i>,
    path: &str,
    key_span: Range<usize>,
    value: Val<'i>,
) -> Result<(), InputError> {
    // Grid axes are themselves dotted paths (`grid."stage.gait.ts"`): everything after
    // `grid.` is one key.
    let segments: Vec<&str> = match path.split_once('.') {
        Some(("grid", axis)) => vec!["grid", axis],
        _ => path.split('.').collect(),
    };
    let (leaf, parents) = segments.split_last().expect("split yields one segment");
    let mut table = root;
    for (depth, segment) in parents.iter().enumerate() {
        let so_far = segments[..=depth].join(".");
        let keys: Vec<String> = table.keys().map(|k| k.get_ref().to_string()).collect();
        match table.get_mut(*segment).map(|v| v.get_mut()) {
            Some(DeValue::Table(inner)) => table = inner,
            Some(_) => {
                return Err(src.error(
                    Some(key_span),
                    format!("cannot set `{path}`: `{so_far}` is not a table"),
                ))
            }
            None => {
                let hint = did_you_mean(segment, keys.iter().map(String::as_str))
                    .map(|s| format!(" (did you mean `{s}`?)"))
                    .unwrap_or_default();
                return Err(src.error(
                    Some(key_span),
                    format!("cannot set `{path}`: there is no key `{so_far}`{hint}"),
                ));
            }
        }
    }
    table.insert(
        Spanned::new(key_span, std::borrow::Cow::Owned(leaf.to_string())),
        value,
    );
    Ok(())
}

/// Checks that a grid axis points into an existing table (its leaf is checked by the stage).
fn check_path_prefix(
    src: &Source,
    root: &DeTable<'_>,
    path: &str,
    span: Range<usize>,
) -> Result<(), InputError> {
    let segments: Vec<&str> = path.split('.').collect();
    if segments.len() < 3 || segments[0] != "stage" {
        return Err(src.error(
            Some(span),
            format!(
                "grid axis `{path}` must be `seed` or a stage key such as `stage.<name>.<key>`"
            ),
        ));
    }
    let mut scratch = root.clone();
    set_path(
        src,
        &mut scratch,
        path,
        span,
        Spanned::new(0..0, DeValue::Boolean(false)),
    )
}

/// Kahn's algorithm, smallest name first among ready stages; a cycle is an error at the input
/// reference that closes it.
fn order_stages(
    src: &Source,
    stages: Vec<(String, stage::Parsed)>,
) -> Result<Vec<StageInstance>, InputError> {
    let mut pending: BTreeMap<String, stage::Parsed> = stages.into_iter().collect();
    let mut done: Vec<StageInstance> = Vec::new();
    while !pending.is_empty() {
        let ready = pending
            .iter()
            .find(|(_, p)| {
                p.inputs
                    .iter()
                    .all(|i| done.iter().any(|d| &d.name == i.stage.get_ref()))
            })
            .map(|(n, _)| n.clone());
        match ready {
            Some(name) => {
                let parsed = pending.remove(&name).expect("found above");
                done.push(StageInstance {
                    name,
                    config: parsed.config,
                    inputs: parsed
                        .inputs
                        .into_iter()
                        .map(|i| (i.role.to_string(), i.stage.into_inner()))
                        .collect(),
                });
            }
            None => {
                let (name, parsed) = pending.iter().next().expect("non-empty");
                let chain = cycle_from(&pending, name);
                let input = parsed
                    .inputs
                    .iter()
                    .find(|i| pending.contains_key(i.stage.get_ref()))
                    .expect("a blocked stage waits on a pending one");
                return Err(src.error(
                    Some(input.stage.span()),
                    format!(
                        "cycle between stages: {}, expected stages to form a DAG",
                        chain.join(" → ")
                    ),
                ));
            }
        }
    }
    Ok(done)
}

fn cycle_from(pending: &BTreeMap<String, stage::Parsed>, start: &str) -> Vec<String> {
    let mut chain = vec![start.to_string()];
    let mut current = start.to_string();
    loop {
        let next = pending[&current]
            .inputs
            .iter()
            .map(|i| i.stage.get_ref().clone())
            .find(|i| pending.contains_key(i))
            .expect("blocked");
        if let Some(pos) = chain.iter().position(|c| c == &next) {
            let mut cycle = chain[pos..].to_vec();
            cycle.push(next);
            return cycle;
        }
        chain.push(next.clone());
        current = next;
    }
}
