//! Validation of a spec's outputs before anything runs: every figure, table and claim names
//! stages, tables, columns and grid axes that exist. Each reference that does not exist is an
//! error at its line and column, with the names that do.

use toml::Spanned;

use super::claim::{
    Check, CheckSpec, ClaimSpec, MetricSpec, RawCheck, RawClaim, Reach, Test, Tolerance,
};
use std::collections::BTreeMap;

use serde::Deserialize;

use super::figure::FigureSpec;
use super::grid::GridPoint;
use crate::error::InputError;
use crate::input::value::Name;
use crate::input::{did_you_mean, Source};

/// A table output, written as `results/<experiment>/<name>.csv` and `.md`, of one of three
/// kinds (see [`TableKind`]).
#[derive(Debug, Clone)]
pub struct TableSpec {
    pub name: Name,
    pub kind: TableKind,
    /// Markdown written under the table (e.g. why a paper value cannot be what it says).
    pub note: Option<String>,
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
        layout: Layout,
    },
    /// Resolved stage configs (the paper's Table hyperpara or structure rendered from what
    /// ran): these stages, one column each beside the paper's value, a row per key.
    Config {
        stages: Vec<Spanned<String>>,
        hyperparameters: Vec<HyperRow>,
    },
}

/// How a summary table sets its cells.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    /// Per column "[min, max] / mean" and "mean [95 % CI]"; the paper's values a row below.
    #[default]
    Full,
    /// As the paper prints a table: one row per method, per column "mean [95 % CI]" and the
    /// paper's value beside it (a second table with `layout = "full"` keeps the ranges).
    Paper,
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
    pub note: Option<String>,
    pub layout: Option<Spanned<Layout>>,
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
    /// For sources with several rows: the first row where `column` reaches `at_least` (e.g. the
    /// first evaluation at 0.09 m/s or faster); a computation that never does counts as never
    /// (its cells say how many of how many). Not with `rows`.
    pub reach: Option<Spanned<Reach>>,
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

/// Checks every figure, table and claim against the stages of the first grid point (every
/// point has the same stages and tables) and the grid's axes; the tables and claims as
/// written become [`TableSpec`]s of their kind and [`ClaimSpec`]s of complete checks.
pub(super) fn check(
    src: &Source,
    points: &[GridPoint],
    figures: &[FigureSpec],
    tables: Vec<RawTable>,
    claims: Vec<RawClaim>,
) -> Result<(Vec<TableSpec>, Vec<ClaimSpec>), InputError> {
    let names = Names {
        src,
        points,
        axes: points[0].label.iter().map(|(a, _)| a.clone()).collect(),
    };
    for figure in figures {
        names.figure(figure)?;
    }
    let tables = tables
        .into_iter()
        .map(|t| names.table(t))
        .collect::<Result<Vec<_>, _>>()?;
    let claims = names.claims(claims)?;
    Ok((tables, claims))
}

/// What a spec's outputs may name: the stages (with their tables' columns) and grid axes.
struct Names<'a> {
    src: &'a Source,
    points: &'a [GridPoint],
    axes: Vec<String>,
}

impl Names<'_> {
    /// The columns of `stage`'s table `file` (default `table`), or an error at the reference.
    fn columns(
        &self,
        stage: &Spanned<String>,
        file: &Option<Spanned<String>>,
    ) -> Result<Vec<String>, InputError> {
        let stages = &self.points[0].stages;
        let Some(st) = stages.iter().find(|st| &st.name == stage.get_ref()) else {
            let names: Vec<&str> = stages.iter().map(|s| s.name.as_str()).collect();
            return Err(self.src.error(
                Some(stage.span()),
                format!(
                    "unknown stage `{}`, expected one of {}",
                    stage.get_ref(),
                    quoted(&names)
                ),
            ));
        };
        let files = st.config.files();
        let wanted = file.as_ref().map_or("table", |f| f.get_ref().as_str());
        match files.iter().find(|(name, _)| *name == wanted) {
            Some((_, columns)) => Ok(columns.clone()),
            None => {
                let names: Vec<&str> = files.iter().map(|(n, _)| *n).collect();
                Err(self.src.error(
                    file.as_ref().map(|f| f.span()),
                    format!(
                        "stage `{}` ({}) has no table `{wanted}`, expected one of {}",
                        stage.get_ref(),
                        st.config.kind(),
                        quoted(&names)
                    ),
                ))
            }
        }
    }

    /// `column` is among `columns`, or an error with a "did you mean".
    fn column(&self, columns: &[String], column: &Spanned<String>) -> Result<(), InputError> {
        if columns.iter().any(|k| k == column.get_ref()) {
            return Ok(());
        }
        let hint = did_you_mean(column.get_ref(), columns.iter().map(String::as_str))
            .map(|s| format!(" (did you mean `{s}`?)"))
            .unwrap_or_default();
        Err(self.src.error(
            Some(column.span()),
            format!("unknown column `{}`{hint}", column.get_ref()),
        ))
    }

    /// `axis` is a grid axis; `what` says where it was named.
    fn axis(
        &self,
        axis: &str,
        at: Option<std::ops::Range<usize>>,
        what: &str,
    ) -> Result<(), InputError> {
        if self.axes.iter().any(|a| a == axis) {
            return Ok(());
        }
        let names: Vec<&str> = self.axes.iter().map(String::as_str).collect();
        Err(self.src.error(
            at,
            format!(
                "{what}unknown grid axis `{axis}`, expected one of {}",
                quoted(&names)
            ),
        ))
    }

    fn figure(&self, fig: &FigureSpec) -> Result<(), InputError> {
        for axis in fig.aggregate.iter().flat_map(|a| &a.lines_by) {
            self.axis(axis.get_ref(), Some(axis.span()), "")?;
        }
        for axis in fig.only.keys().chain(fig.labels.keys()) {
            let what = format!("figure `{}`: `only` or `labels` names ", fig.name.0);
            self.axis(axis, None, &what)?;
        }
        let columns = self.columns(&fig.stage, &fig.file)?;
        self.column(&columns, &fig.x.column)?;
        let number =
            |v: &Option<Spanned<f64>>, key: &str, ok: &dyn Fn(f64) -> bool, want: &str| match v {
                Some(v) if !ok(*v.get_ref()) => Err(self.src.error(
                    Some(v.span()),
                    format!(
                        "figure `{}`: {key}: expected {want}, found {}",
                        fig.name.0,
                        v.get_ref()
                    ),
                )),
                _ => Ok(()),
            };
        for panel in &fig.panel {
            let finite = |x: f64| x.is_finite();
            number(&panel.y_min, "y_min", &finite, "a finite number")?;
            number(&panel.y_max, "y_max", &finite, "a finite number")?;
            if let Some(lo) = &panel.y_min {
                let above = |x: f64| x > *lo.get_ref();
                let want = format!("a number above y_min = {}", lo.get_ref());
                number(&panel.y_max, "y_max", &above, &want)?;
            }
        }
        for series in fig.panel.iter().flat_map(|p| &p.series) {
            let nonzero = |x: f64| x.is_finite() && x != 0.0;
            number(
                &series.x_scale,
                "x_scale",
                &nonzero,
                "a finite number other than 0",
            )?;
            number(
                &series.x_offset,
                "x_offset",
                &|x: f64| x.is_finite(),
                "a finite number",
            )?;
            let columns = match &series.stage {
                Some(stage) => self.columns(stage, &fig.file)?,
                None => columns.clone(),
            };
            self.column(&columns, &series.column)?;
            if let Some(x) = &series.x {
                self.column(&columns, x)?;
            }
            if let Some(best) = &series.best {
                let stage = series.stage.as_ref().unwrap_or(&fig.stage);
                self.column(&self.columns(stage, &None)?, best)?;
            }
        }
        Ok(())
    }

    /// A table as written becomes one of three kinds — a stage's table, summary `rows`, or a
    /// `config` table — by the key it gives, and is checked as such.
    fn table(&self, raw: RawTable) -> Result<TableSpec, InputError> {
        let kind = self.table_kind(&raw)?;
        let name = raw.name.0.clone();
        // A key that belongs to another kind would be silently ignored: an error at it.
        let stray = |key: &str, at: Option<std::ops::Range<usize>>| -> Result<(), InputError> {
            match at {
                None => Ok(()),
                Some(at) => Err(self.src.error(
                    Some(at),
                    format!("table `{name}`: `{key}` does not go with `{kind}`"),
                )),
            }
        };
        let hyper_at = raw.hyperparameters.as_ref().map(|h| h.span());
        if kind != "rows" {
            stray("layout", raw.layout.as_ref().map(|l| l.span()))?;
        }
        let kind = match kind {
            "config" => {
                stray("file", raw.file.as_ref().map(|f| f.span()))?;
                stray("columns", raw.columns.as_ref().map(|c| c.span()))?;
                stray("paper", raw.paper.as_ref().map(|p| p.span()))?;
                let Some(rows) = raw.hyperparameters else {
                    return Err(self.src.error(
                        None,
                        format!("table `{name}`: `config` needs `hyperparameters`"),
                    ));
                };
                let stages = raw.config.expect("the kind").into_inner();
                let rows = rows.into_inner();
                self.config_table(&stages, &rows)?;
                TableKind::Config {
                    stages,
                    hyperparameters: rows,
                }
            }
            "rows" => {
                stray("file", raw.file.as_ref().map(|f| f.span()))?;
                stray("paper", raw.paper.as_ref().map(|p| p.span()))?;
                stray("hyperparameters", hyper_at)?;
                let rows = raw.rows.expect("the kind");
                let Some(columns) = raw.columns else {
                    return Err(self.src.error(
                        Some(rows.span()),
                        format!("table `{name}`: `rows` needs `columns`"),
                    ));
                };
                let (rows, columns) = (rows.into_inner(), columns.into_inner());
                self.summary_table(&rows, &columns)?;
                let layout = raw.layout.map(Spanned::into_inner).unwrap_or_default();
                TableKind::Summary {
                    rows,
                    columns,
                    layout,
                }
            }
            _ => {
                stray("hyperparameters", hyper_at)?;
                let stage = raw.stage.expect("the kind");
                let columns = raw.columns.map(Spanned::into_inner);
                self.stage_table(&stage, &raw.file, columns.as_deref(), &raw.paper)?;
                TableKind::Stage {
                    stage,
                    file: raw.file,
                    columns,
                    paper: raw.paper,
                }
            }
        };
        Ok(TableSpec {
            name: raw.name,
            kind,
            note: raw.note.map(|n| n.trim().to_string()),
        })
    }

    /// The key that says a table's kind: exactly one of `stage`, `rows` and `config` (two
    /// together would render one and leave the other unchecked: an error at the second).
    fn table_kind(&self, table: &RawTable) -> Result<&'static str, InputError> {
        // (name, its position where it has one), for those the table gives.
        let given: Vec<(&'static str, Option<std::ops::Range<usize>>)> = [
            table.stage.as_ref().map(|s| ("stage", Some(s.span()))),
            table.rows.as_ref().map(|r| ("rows", Some(r.span()))),
            table.config.as_ref().map(|c| {
                let first = c.get_ref().first().map(|s| s.span());
                ("config", first.or(Some(c.span())))
            }),
        ]
        .into_iter()
        .flatten()
        .collect();
        match given.as_slice() {
            [(kind, _)] => Ok(kind),
            [] => Err(self.src.error(
                None,
                format!(
                    "table `{}`: expected `stage`, `rows` or `config`",
                    table.name.0
                ),
            )),
            _ => {
                let names: Vec<String> = given.iter().map(|(n, _)| format!("`{n}`")).collect();
                Err(self.src.error(
                    given[1].1.clone(),
                    format!(
                        "table `{}`: expected one of `stage`, `rows` or `config`, found {}",
                        table.name.0,
                        names.join(" and ")
                    ),
                ))
            }
        }
    }

    /// Every stage exists, and every row has one paper value per stage and a key each has.
    fn config_table(
        &self,
        stages: &[Spanned<String>],
        rows: &[HyperRow],
    ) -> Result<(), InputError> {
        for stage in stages {
            self.columns(stage, &None)?;
        }
        for row in rows {
            if row.paper.get_ref().len() != stages.len() {
                return Err(self.src.error(
                    Some(row.paper.span()),
                    format!(
                        "expected {} paper value(s), one per stage of `config`, found {}",
                        stages.len(),
                        row.paper.get_ref().len()
                    ),
                ));
            }
            for stage in stages {
                if self.points[0]
                    .config_value(stage.get_ref(), row.key.get_ref())
                    .is_none()
                {
                    return Err(self.src.error(
                        Some(row.key.span()),
                        format!(
                            "stage `{}` has no config key `{}`",
                            stage.get_ref(),
                            row.key.get_ref()
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Every wanted column comes from some row's source (a row without it shows "–").
    fn summary_table(
        &self,
        rows: &[SummaryRow],
        wanted: &[Spanned<String>],
    ) -> Result<(), InputError> {
        let mut have = Vec::new();
        for row in rows {
            for (stage, file) in row.sources() {
                have.extend(self.columns(&stage, &file)?);
            }
        }
        for c in wanted {
            self.column(&have, c)?;
        }
        for row in rows {
            let Some(reach) = &row.reach else { continue };
            let at = Some(reach.span());
            if row.rows.is_some() {
                return Err(self.src.error(
                    at,
                    format!("row `{}`: `reach` does not go with `rows`", row.label),
                ));
            }
            if !reach.get_ref().at_least.is_finite() {
                return Err(self.src.error(
                    at,
                    format!(
                        "row `{}`: reach.at_least: expected a finite number, found {}",
                        row.label,
                        reach.get_ref().at_least
                    ),
                ));
            }
            let column = Spanned::new(reach.span(), reach.get_ref().column.clone());
            self.column(&have, &column)?;
        }
        Ok(())
    }

    /// The kept columns exist, and the paper's values name columns the table shows.
    fn stage_table(
        &self,
        stage: &Spanned<String>,
        file: &Option<Spanned<String>>,
        kept: Option<&[Spanned<String>]>,
        paper: &Option<Spanned<std::collections::BTreeMap<String, f64>>>,
    ) -> Result<(), InputError> {
        let columns = self.columns(stage, file)?;
        for c in kept.into_iter().flatten() {
            self.column(&columns, c)?;
        }
        let Some(paper) = paper else {
            return Ok(());
        };
        for key in paper.get_ref().keys() {
            let shown = match kept {
                Some(cols) => cols.iter().any(|c| c.get_ref() == key),
                None => columns.contains(key),
            };
            if !shown {
                return Err(self.src.error(
                    Some(paper.span()),
                    format!("`paper` names column `{key}`, which the table does not show"),
                ));
            }
        }
        Ok(())
    }

    /// Ids are unique, every claim has a check or says why it is not comparable, and each
    /// check is complete for its test and names metrics that exist; the claims as written
    /// become [`ClaimSpec`]s.
    fn claims(&self, claims: Vec<RawClaim>) -> Result<Vec<ClaimSpec>, InputError> {
        let mut done: Vec<ClaimSpec> = Vec::new();
        for raw in claims {
            if done.iter().any(|c| c.id.0 == raw.id.0) {
                return Err(self
                    .src
                    .error(None, format!("two claims have the id `{}`", raw.id.0)));
            }
            if raw.checks.is_empty() && raw.not_comparable.is_none() {
                return Err(self.src.error(
                    None,
                    format!(
                        "claim `{}` has no `[[claim.check]]`, expected at least one (or `not_comparable = \"why\"`)",
                        raw.id.0
                    ),
                ));
            }
            let checks = raw
                .checks
                .into_iter()
                .map(|check| self.check(&raw.id.0, check))
                .collect::<Result<Vec<_>, _>>()?;
            done.push(ClaimSpec {
                id: raw.id,
                says: raw.says,
                at: raw.at,
                paper: raw.paper,
                not_comparable: raw.not_comparable,
                checks,
            });
        }
        Ok(done)
    }

    /// A check as written becomes its test with the fields that test needs: a missing one is
    /// an error at the test, a field the test does not use an error at that field. Its
    /// metrics (and trend column) must exist.
    fn check(&self, claim: &str, raw: RawCheck) -> Result<CheckSpec, InputError> {
        self.unused_fields(claim, &raw)?;
        let test = self.test(claim, &raw)?;
        if let Some(m) = &raw.moving {
            if !(m.get_ref().is_finite() && *m.get_ref() > 0.0) {
                return Err(self.src.error(
                    Some(m.span()),
                    format!(
                        "claim `{claim}`: moving: expected a speed > 0 (m/s), found {}",
                        m.get_ref()
                    ),
                ));
            }
            if test.kind().is_trend() {
                return Err(self.src.error(
                    Some(m.span()),
                    format!(
                        "claim `{claim}`: test `{}` does not use `moving`",
                        test.kind().as_str()
                    ),
                ));
            }
        }
        let check = CheckSpec {
            part: raw.part,
            decides: raw.decides,
            a: raw.a,
            test,
            moving: raw.moving.map(|m| *m.get_ref()),
        };
        for metric in std::iter::once(&check.a).chain(check.b()) {
            self.metric(metric)?;
            if let Some(x) = check.x() {
                self.column(&self.columns(&metric.stage, &metric.file)?, x)?;
            }
        }
        Ok(check)
    }

    /// A field the check's test would ignore: an error at it, with the fields it uses.
    fn unused_fields(&self, claim: &str, raw: &RawCheck) -> Result<(), InputError> {
        let test = *raw.test.get_ref();
        let uses: &[&str] = match test {
            Test::Value => &["expected", "tolerance", "rel_tolerance"],
            Test::Close => &["b", "tolerance", "rel_tolerance"],
            Test::Greater | Test::Less => &["b"],
            Test::Above | Test::Below => &["threshold"],
            Test::Increasing | Test::Decreasing | Test::Flat => &["x", "tolerance", "x_range"],
        };
        let span = |v: &Option<Spanned<f64>>| v.as_ref().map(|v| v.span());
        let given = [
            ("b", raw.b.as_ref().map(|b| b.span())),
            ("expected", span(&raw.expected)),
            ("tolerance", span(&raw.tolerance)),
            ("rel_tolerance", span(&raw.rel_tolerance)),
            ("threshold", span(&raw.threshold)),
            ("x", raw.x.as_ref().map(|x| x.span())),
            ("x_range", raw.x_range.as_ref().map(|r| r.span())),
        ];
        for (key, place) in given {
            if let (Some(place), false) = (place, uses.contains(&key)) {
                return Err(self.src.error(
                    Some(place),
                    format!(
                        "claim `{claim}`: test `{}` does not use `{key}`, expected only {}",
                        test.as_str(),
                        quoted(uses)
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The check's test with the numbers it needs; a missing one is an error at the test.
    fn test(&self, claim: &str, raw: &RawCheck) -> Result<Check, InputError> {
        let test = *raw.test.get_ref();
        let needs = |what: &str| {
            self.src.error(
                Some(raw.test.span()),
                format!("claim `{claim}`: test `{}` needs {what}", test.as_str()),
            )
        };
        let value = |v: &Option<Spanned<f64>>| v.as_ref().map(|v| *v.get_ref());
        let tolerance = match (value(&raw.tolerance), value(&raw.rel_tolerance)) {
            (Some(t), None) => Some(Tolerance::Absolute(t)),
            (None, Some(r)) => Some(Tolerance::Relative(r)),
            (None, None) => None,
            (Some(_), Some(_)) => {
                return Err(needs("one of `tolerance` or `rel_tolerance`, not both"))
            }
        };
        let band = || tolerance.ok_or_else(|| needs("one of `tolerance` or `rel_tolerance`"));
        let b = || {
            raw.b
                .as_ref()
                .map(|b| b.get_ref().clone())
                .ok_or_else(|| needs("`b`, the group to compare with"))
        };
        let threshold = || value(&raw.threshold).ok_or_else(|| needs("`threshold`"));
        Ok(match test {
            Test::Value => Check::Value {
                expected: value(&raw.expected).ok_or_else(|| needs("`expected`"))?,
                tolerance: band()?,
            },
            Test::Close => Check::Close {
                b: b()?,
                tolerance: band()?,
            },
            Test::Greater => Check::Greater { b: b()? },
            Test::Less => Check::Less { b: b()? },
            Test::Above => Check::Above {
                threshold: threshold()?,
            },
            Test::Below => Check::Below {
                threshold: threshold()?,
            },
            Test::Increasing | Test::Decreasing | Test::Flat => Check::Trend {
                test,
                x: raw
                    .x
                    .clone()
                    .ok_or_else(|| needs("`x`, the column the trend runs along"))?,
                // Absolute only (`rel_tolerance` is not among the fields a trend uses);
                // rising or falling without one: every step, exactly.
                tolerance: match (test, tolerance) {
                    (_, Some(Tolerance::Absolute(t))) => t,
                    (Test::Flat, _) => return Err(needs("`tolerance`")),
                    _ => 0.0,
                },
                x_range: raw.x_range.as_ref().map(|r| *r.get_ref()),
            },
        })
    }

    /// A claim's metric names an existing stage, table, column, grid axis values and row
    /// columns; `learned` a `train` stage, `reach` a column of the same table (not with
    /// `rows`); `scale` and `offset` are finite.
    fn metric(&self, metric: &MetricSpec) -> Result<(), InputError> {
        let columns = self.columns(&metric.stage, &metric.file)?;
        self.column(&columns, &metric.column)?;
        if let Some(rows) = &metric.rows {
            for key in rows.get_ref().keys() {
                self.column(&columns, &Spanned::new(rows.span(), key.clone()))?;
            }
        }
        if let Some(learned) = metric.learned.as_ref().filter(|l| *l.get_ref()) {
            let stage = &metric.stage;
            let episodes = Some(Spanned::new(learned.span(), "episodes".to_string()));
            let has_returns = self
                .columns(stage, &episodes)
                .is_ok_and(|c| c.iter().any(|c| c == "return"));
            if !has_returns {
                return Err(self.src.error(
                    Some(learned.span()),
                    format!(
                        "`learned` reads a train stage's episode returns; stage `{}` has none",
                        stage.get_ref()
                    ),
                ));
            }
        }
        if let Some(reach) = &metric.reach {
            if metric.rows.is_some() {
                return Err(self
                    .src
                    .error(Some(reach.span()), "`reach` does not go with `rows`"));
            }
            if !reach.get_ref().at_least.is_finite() {
                return Err(self.src.error(
                    Some(reach.span()),
                    format!(
                        "reach.at_least: expected a finite number, found {}",
                        reach.get_ref().at_least
                    ),
                ));
            }
            let column = Spanned::new(reach.span(), reach.get_ref().column.clone());
            self.column(&columns, &column)?;
        }
        for (key, v) in [("scale", &metric.scale), ("offset", &metric.offset)] {
            if let Some(v) = v.as_ref().filter(|v| !v.get_ref().is_finite()) {
                return Err(self.src.error(
                    Some(v.span()),
                    format!("{key}: expected a finite number, found {}", v.get_ref()),
                ));
            }
        }
        let Some(only) = &metric.only else {
            return Ok(());
        };
        for axis in only.get_ref().keys() {
            self.axis(axis, Some(only.span()), "`only` names ")?;
        }
        let matches = self.points.iter().any(|p| {
            only.get_ref()
                .iter()
                .all(|(axis, value)| p.label.iter().any(|(a, v)| a == axis && v == value))
        });
        if matches {
            return Ok(());
        }
        Err(self.src.error(
            Some(only.span()),
            "`only` matches no grid point, expected values as the grid writes them (e.g. \"0.2\")",
        ))
    }
}

/// `a`, `b`, `c` as an error message lists names.
pub(super) fn quoted(names: &[&str]) -> String {
    names
        .iter()
        .map(|n| format!("`{n}`"))
        .collect::<Vec<_>>()
        .join(", ")
}
