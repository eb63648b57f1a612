//! The `[grid]` of a spec: its axes (plain `"stage.x.y" = [...]` or named `{ values, sets }`)
//! and their cartesian product, seeds included.

use std::ops::Range;

use toml::de::{DeTable, DeValue};
use toml::Spanned;

use crate::error::InputError;
use crate::input::Source;
use crate::stage::StageConfig;

/// A TOML value with its position in the source.
pub(super) type Val<'i> = Spanned<DeValue<'i>>;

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

/// A grid axis: its name (the label in tables and figures), its key's span, its values, and
/// the stage keys each value is written to (the name itself for a plain `"stage.x.y" = [...]`
/// axis; several for a named axis `v_ref = { values = [...], sets = ["stage.a.v", ...] }`).
pub(super) struct Axis<'i> {
    pub(super) name: String,
    pub(super) span: Range<usize>,
    pub(super) values: Vec<Val<'i>>,
    pub(super) sets: Vec<String>,
}

/// `{ values = [...], sets = [...] }` (or a wrong attempt at one, reported by `grid_axes`).
pub(super) fn is_named_axis(t: &DeTable<'_>) -> bool {
    t.contains_key("values") || t.contains_key("sets")
}

pub(super) fn grid_axes<'i>(
    src: &Source,
    grid: Option<Val<'i>>,
) -> Result<Vec<Axis<'i>>, InputError> {
    let Some(grid) = grid else {
        return Ok(Vec::new());
    };
    let DeValue::Table(table) = grid.get_ref() else {
        return Err(src.error(Some(grid.span()), "`grid` must be a table of arrays"));
    };
    let mut leaves = Vec::new();
    let mut named = Vec::new();
    for (key, value) in table.iter() {
        match value.get_ref() {
            DeValue::Table(t) if is_named_axis(t) => {
                named.push((key.get_ref().to_string(), key.span(), value.clone()))
            }
            DeValue::Table(t) => flatten(&format!("{}.", key.get_ref()), t, &mut leaves),
            _ => leaves.push((key.get_ref().to_string(), key.span(), value.clone())),
        }
    }
    let array = |key: &str, value: &Val<'i>| -> Result<Vec<Val<'i>>, InputError> {
        let DeValue::Array(values) = value.get_ref() else {
            return Err(src.error(
                Some(value.span()),
                format!("grid axis `{key}`: expected an array of values"),
            ));
        };
        if values.is_empty() {
            return Err(src.error(
                Some(value.span()),
                format!("grid axis `{key}` is empty, expected at least one value"),
            ));
        }
        Ok(values.iter().cloned().collect())
    };
    let mut axes = Vec::new();
    for (key, key_span, value) in leaves {
        axes.push(Axis {
            values: array(&key, &value)?,
            sets: vec![key.clone()],
            name: key,
            span: key_span,
        });
    }
    for (key, key_span, value) in named {
        let DeValue::Table(t) = value.get_ref() else {
            unreachable!("matched a table")
        };
        let expected = || {
            src.error(
                Some(value.span()),
                format!(
                    "grid axis `{key}`: expected {{ values = [...], sets = [\"stage.<name>.<key>\", ...] }}"
                ),
            )
        };
        if t.len() != 2 {
            return Err(expected());
        }
        let (Some(values), Some(sets)) = (t.get("values"), t.get("sets")) else {
            return Err(expected());
        };
        let mut paths = Vec::new();
        for p in array(&key, sets)? {
            match p.get_ref() {
                DeValue::String(path) => paths.push(path.to_string()),
                _ => return Err(expected()),
            }
        }
        axes.push(Axis {
            name: key.clone(),
            span: key_span,
            values: array(&key, values)?,
            sets: paths,
        });
    }
    axes.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(axes)
}

/// The most grid points a spec may expand to (the paper's sweep has 9).
pub(super) const MAX_GRID_POINTS: usize = 100_000;

/// Every combination of axis values (axis index, value); the last axis varies fastest.
pub(super) fn cartesian<'i>(axes: &[Axis<'i>]) -> Vec<Vec<(usize, Val<'i>)>> {
    let mut points = vec![Vec::new()];
    for (i, axis) in axes.iter().enumerate() {
        let mut next = Vec::new();
        for point in &points {
            for v in &axis.values {
                let mut p: Vec<(usize, Val<'i>)> = point.clone();
                p.push((i, v.clone()));
                next.push(p);
            }
        }
        points = next;
    }
    points
}

pub(super) fn value_label(v: &DeValue<'_>) -> String {
    match v {
        DeValue::String(s) => s.to_string(),
        DeValue::Integer(i) => i.as_str().to_string(),
        DeValue::Float(f) => f.as_str().to_string(),
        DeValue::Boolean(b) => b.to_string(),
        other => other.type_str().to_string(),
    }
}
