//! The experiment spec: raw serde mirror of the file, and its resolution into an [`Experiment`].

use std::collections::BTreeMap;
use std::ops::Range;
use std::path::{Path, PathBuf};

use serde::de::IgnoredAny;
use serde::Deserialize;
use toml::de::{DeTable, DeValue};
use toml::Spanned;

use super::claim::{ClaimSpec, RawClaim};
use super::figure::FigureSpec;
use super::grid::{
    cartesian, flatten, grid_axes, value_label, Axis, GridPoint, StageInstance, Val,
    MAX_GRID_POINTS,
};
use super::outputs::{quoted, RawTable, TableSpec};
use super::Profile;
use crate::error::InputError;
use crate::input::value::Name;
use crate::input::{did_you_mean, Source, SET_TABLE};
use crate::stage;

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
    #[expect(
        dead_code,
        reason = "required here, read by the stage loader from the same file"
    )]
    stage: IgnoredAny,
    #[serde(default)]
    figure: Vec<FigureSpec>,
    #[serde(default)]
    table: Vec<RawTable>,
    #[serde(default)]
    claim: Vec<RawClaim>,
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
