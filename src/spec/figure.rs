//! The `[[figure]]` of a spec: line figures of stage tables, their panels and series (checked
//! with the other outputs in `outputs.rs`, drawn by the report).

use std::collections::BTreeMap;

use serde::Deserialize;
use toml::Spanned;

use crate::input::value::Name;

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
    /// The y range drawn (default: every value's); values beyond it are cut at the frame,
    /// e.g. the first episodes' returns far below the rest.
    pub y_min: Option<Spanned<f64>>,
    pub y_max: Option<Spanned<f64>>,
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
    /// Drawn at x · `x_scale` + `x_offset` (default 1 and 0): a column in other units, e.g.
    /// environment steps as simulated seconds (`x_scale = 0.05`, T_s), after a cost paid
    /// before the stage ran (`x_offset`: a collection's simulated seconds).
    pub x_scale: Option<Spanned<f64>>,
    pub x_offset: Option<Spanned<f64>>,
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
