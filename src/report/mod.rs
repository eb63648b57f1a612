//! Reports: an experiment's tables (CSV + Markdown) and figures (SVG + PNG) rendered from the
//! artifact store, its summary, and `results/REPORT.md` over every experiment.

pub mod claims;
pub mod diff;
mod figure;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;

use crate::artifact::{Frame, Values};

use crate::artifact::write_atomic;
use crate::error::{IoContext, Result};
use crate::plan::{ExperimentPlan, Plan};
use crate::runner::Store;
use crate::spec::Experiment;
use crate::stats;

/// The folder, inside an experiment's results, of the wall-clock columns of its summary tables
/// (ignored by git, reported apart by `softq diff`).
pub const MEASURED_DIR: &str = "measured";

/// Writes `frame` as CSV at `path` through a temporary file (nothing half-written stays).
fn write_csv_atomic(frame: &Frame, path: &std::path::Path) -> Result<()> {
    let name = path.file_name().expect("a file").to_string_lossy();
    let tmp = path.with_file_name(format!(".{name}.tmp"));
    frame.write_csv(&tmp).inspect_err(|_| {
        let _ = std::fs::remove_file(&tmp);
    })?;
    std::fs::rename(&tmp, path).ctx(|| format!("renaming {}", tmp.display()))
}

/// Where reports go: `results/<experiment>/` and `figures/<experiment>/`.
#[derive(Debug, Clone)]
pub struct Paths {
    pub results: PathBuf,
    pub figures: PathBuf,
}

/// What was rendered for one experiment.
#[derive(Debug, Clone)]
pub struct Rendered {
    pub tables: Vec<PathBuf>,
    pub figures: Vec<PathBuf>,
    pub summary: PathBuf,
    /// The summary's Markdown, as written to `summary`.
    pub summary_md: String,
    /// The experiment's claims, decided.
    pub claims: Vec<claims::ClaimResult>,
    /// Per table: its name, Markdown and number of rows (REPORT.md inlines short ones).
    pub tables_md: Vec<(String, String, usize)>,
    /// Per figure: its name and title.
    pub figure_titles: Vec<(String, String)>,
    /// Grid points left out because a stage of theirs failed or has not run (empty: none).
    pub missing: Vec<String>,
}

/// The table `file` (default `table`) of stage `stage` for every grid point of an experiment, grid columns in front
/// (only when the experiment has a grid).
fn stage_frame(
    exp: &Experiment,
    eplan: &ExperimentPlan,
    plan: &Plan,
    store: &Store,
    stage: &str,
    file: Option<&str>,
) -> Result<Vec<Frame>> {
    let file = format!("{}.parquet", file.unwrap_or("table"));
    let mut frames = Vec::new();
    for (point, hashes) in exp.points.iter().zip(&eplan.points) {
        let node = plan.node(&hashes[stage]).expect("planned");
        let mut frame = Frame::read_parquet(&store.dir_of(node).join(&file))?;
        if !point.label.is_empty() {
            let rows = frame.n_rows();
            let mut with_grid = Frame::new();
            for (axis, value) in &point.label {
                with_grid.push(axis, Values::Str(vec![value.clone(); rows]));
            }
            with_grid.columns.extend(frame.columns);
            frame = with_grid;
        }
        frames.push(frame);
    }
    Ok(frames)
}

fn point_suffix(exp: &Experiment, i: usize) -> String {
    if exp.points.len() == 1 {
        return String::new();
    }
    let label: Vec<String> = exp.points[i]
        .label
        .iter()
        .map(|(k, v)| format!("{k}={v}"))
        .collect();
    format!(" [{}]", label.join(", "))
}

/// Renders every table and figure of `exp`. All its stages must be in the store.
pub fn render_experiment(
    exp: &Experiment,
    eplan: &ExperimentPlan,
    plan: &Plan,
    store: &Store,
    paths: &Paths,
    missing: &[String],
) -> Result<Rendered> {
    let results_dir = paths.results.join(&exp.name);
    let figures_dir = paths.figures.join(&exp.name);
    std::fs::create_dir_all(&results_dir).ctx(|| format!("creating {}", results_dir.display()))?;
    std::fs::create_dir_all(&figures_dir).ctx(|| format!("creating {}", figures_dir.display()))?;
    let mut rendered = Rendered {
        tables: Vec::new(),
        figures: Vec::new(),
        summary: results_dir.join("summary.md"),
        summary_md: String::new(),
        claims: Vec::new(),
        tables_md: Vec::new(),
        figure_titles: Vec::new(),
        missing: Vec::new(),
    };
    rendered.missing = missing.to_vec();
    let mut md = String::new();
    if !missing.is_empty() {
        writeln!(
            md,
            "\n**Incomplete: {} grid point(s) left out** — a stage of theirs failed or has not run; every table, figure and claim below is over the other {}: {}.",
            missing.len(),
            exp.points.len(),
            missing.join("; ")
        )
        .expect("string");
    }

    for spec in &exp.tables {
        let (all, measured) = match (&spec.rows, &spec.config) {
            (Some(rows), _) => summary_table(exp, eplan, plan, store, spec, rows.get_ref())?,
            (None, Some(stages)) => (config_table(exp, stages, spec), None),
            (None, None) => (stage_table(exp, eplan, plan, store, spec)?, None),
        };
        let csv = results_dir.join(format!("{}.csv", spec.name.0));
        write_csv_atomic(&all, &csv)?;
        let table_md = all.to_markdown();
        write_atomic(
            &results_dir.join(format!("{}.md", spec.name.0)),
            table_md.as_bytes(),
        )?;
        writeln!(md, "\n### Table `{}`\n\n{table_md}", spec.name.0).expect("string");
        if let Some(measured) = measured {
            // Wall-clock columns go beside the results, into a folder git ignores: they differ
            // from run to run and machine to machine, so a correct reproduction leaves every
            // committed file as it was.
            let dir = results_dir.join(MEASURED_DIR);
            std::fs::create_dir_all(&dir).ctx(|| format!("creating {}", dir.display()))?;
            write_csv_atomic(&measured, &dir.join(format!("{}.csv", spec.name.0)))?;
            write_atomic(
                &dir.join(format!("{}.md", spec.name.0)),
                measured.to_markdown().as_bytes(),
            )?;
            let names: Vec<String> = measured.names()[3..]
                .iter()
                .filter(|n| n.ends_with(" mean [95 % CI]"))
                .map(|n| format!("`{}`", n.trim_end_matches(" mean [95 % CI]")))
                .collect();
            writeln!(
                md,
                "Wall-clock columns ({}) are measurements of the machine that ran, not results: \
                 they are in `{MEASURED_DIR}/{}.md` beside this file (not committed, as they \
                 differ between runs).\n",
                names.join(", "),
                spec.name.0
            )
            .expect("string");
        }
        rendered.tables.push(csv);
        rendered
            .tables_md
            .push((spec.name.0.clone(), table_md, all.n_rows()));
    }

    for spec in &exp.figures {
        let file = spec.file.as_ref().map(|f| f.get_ref().as_str());
        let points = selected_points(exp, &spec.only);
        let mut frames: BTreeMap<String, Vec<Frame>> = BTreeMap::new();
        let mut stages = vec![spec.stage.get_ref().clone()];
        stages.extend(
            spec.panel
                .iter()
                .flat_map(|p| &p.series)
                .filter_map(|s| s.stage.as_ref().map(|s| s.get_ref().clone())),
        );
        for stage in stages {
            if let std::collections::btree_map::Entry::Vacant(e) = frames.entry(stage) {
                let f = stage_frame(exp, eplan, plan, store, e.key(), file)?;
                e.insert(f);
            }
        }
        // The best point of each (stage, column), its `table` read once per figure.
        let mut best: BTreeMap<(String, String), Option<usize>> = BTreeMap::new();
        let mut panels = figure::Panels { panels: Vec::new() };
        for panel in &spec.panel {
            let mut lines = Vec::new();
            for (k, series) in panel.series.iter().enumerate() {
                let stage = series.stage.as_ref().unwrap_or(&spec.stage).get_ref();
                let mut members = points.clone();
                if let Some(column) = &series.best {
                    let key = (stage.clone(), column.get_ref().clone());
                    let pick = match best.get(&key) {
                        Some(pick) => *pick,
                        None => {
                            let tables = stage_frame(exp, eplan, plan, store, stage, None)?;
                            let pick = best_point(&tables, &points, column.get_ref());
                            best.insert(key, pick);
                            pick
                        }
                    };
                    members = pick.into_iter().collect();
                }
                let ctx = SeriesContext {
                    exp,
                    spec,
                    series,
                    frames: &frames[stage],
                    members: &members,
                    index: k,
                    per_panel: panel.series.len(),
                };
                match &spec.aggregate {
                    None => lines.extend(point_lines(&ctx)),
                    Some(agg) => lines.extend(aggregate_lines(&ctx, agg)),
                }
            }
            // Reference marks span the x range of the panel's lines.
            let xs = lines
                .iter()
                .flat_map(|l| l.points.iter().map(|p| p.0))
                .filter(|x| x.is_finite());
            let (x0, x1) = xs.fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(x), b.max(x)));
            if x0 <= x1 {
                for mark in &panel.marks {
                    lines.push(figure::Line {
                        label: mark.label.clone(),
                        points: vec![(x0, mark.y), (x1, mark.y)],
                        style: crate::spec::LineStyle::Dashed,
                        color: mark.color.unwrap_or(7),
                        band: None,
                    });
                }
            }
            panels.panels.push(figure::Panel {
                y_label: panel.y_label.clone(),
                equal_aspect: panel.equal_aspect,
                lines,
            });
        }
        let stem = figures_dir.join(&spec.name.0);
        figure::render(spec, &panels, &stem)?;
        writeln!(
            md,
            "\n### Figure `{}`\n\n![{}](../../figures/{}/{}.svg)",
            spec.name.0, spec.title, exp.name, spec.name.0
        )
        .expect("string");
        rendered.figures.push(stem.with_extension("svg"));
        rendered
            .figure_titles
            .push((spec.name.0.clone(), spec.title.clone()));
    }

    if !exp.claims.is_empty() {
        rendered.claims = claims::evaluate(exp, eplan, plan, store)?;
        write_csv_atomic(
            &claims::frame(&rendered.claims),
            &results_dir.join("claims.csv"),
        )?;
        let mut claims_md = String::from("\n## Claims\n\n");
        claims_md.push_str(&claims_table(
            &rendered.claims.iter().collect::<Vec<_>>(),
            false,
        ));
        claims_md.push_str(&claims::detail_markdown(&rendered.claims));
        md.insert_str(0, &claims_md);
    }
    // One pass over the manifests: the digests file and the summary's stage table.
    let digests = digests_frame(exp, eplan, plan, store)?;
    rendered.summary_md = summary_text(exp, &digests, &md);
    write_csv_atomic(&digests, &results_dir.join("digests.csv"))?;
    write_atomic(&rendered.summary, rendered.summary_md.as_bytes())?;
    Ok(rendered)
}

/// A table straight from a stage: one block of rows per grid point.
fn stage_table(
    exp: &Experiment,
    eplan: &ExperimentPlan,
    plan: &Plan,
    store: &Store,
    spec: &crate::spec::TableSpec,
) -> Result<Frame> {
    let stage = spec.stage.as_ref().expect("validated: stage or rows");
    let mut all = Frame::new();
    let file = spec.file.as_ref().map(|f| f.get_ref().as_str());
    for f in stage_frame(exp, eplan, plan, store, stage.get_ref(), file)? {
        all.append(&f);
    }
    if let Some(columns) = &spec.columns {
        let grid: Vec<String> = exp.points[0].label.iter().map(|(k, _)| k.clone()).collect();
        let mut keep = Frame::new();
        for name in grid.iter().chain(columns.iter().map(|c| c.get_ref())) {
            keep.push(name, all.get(name).expect("validated column").clone());
        }
        all = keep;
    }
    if let Some(paper) = &spec.paper {
        all = with_paper_row(&all, paper.get_ref());
    }
    Ok(all)
}

/// The resolved configs of `stages` (distinct values over the grid points joined by " / "),
/// each beside the paper's value; `≠` marks ours where they differ.
fn config_table(
    exp: &Experiment,
    stages: &[toml::Spanned<String>],
    spec: &crate::spec::TableSpec,
) -> Frame {
    let rows = spec
        .hyperparameters
        .as_deref()
        .expect("validated: config has rows");
    let mut frame = Frame::new();
    frame.push(
        "parameter",
        Values::Str(rows.iter().map(|r| r.label.clone()).collect()),
    );
    frame.push(
        "key",
        Values::Str(rows.iter().map(|r| r.key.get_ref().clone()).collect()),
    );
    for (j, stage) in stages.iter().enumerate() {
        let mut ours = Vec::new();
        let mut paper = Vec::new();
        for row in rows {
            let mut values: Vec<String> = Vec::new();
            for point in &exp.points {
                let leaf = point
                    .config_value(stage.get_ref(), row.key.get_ref())
                    .map_or("–".to_string(), |v| {
                        v.to_string().trim_matches('"').to_string()
                    });
                if !values.contains(&leaf) {
                    values.push(leaf);
                }
            }
            let theirs = row.paper.get_ref()[j].clone();
            let same = theirs.is_empty()
                || values
                    .iter()
                    .all(|v| match (v.parse::<f64>(), theirs.parse::<f64>()) {
                        (Ok(a), Ok(b)) => a == b,
                        _ => *v == theirs,
                    });
            let mut text = values.join(" / ");
            if !same {
                text.push_str(" ≠");
            }
            ours.push(text);
            paper.push(theirs);
        }
        frame.push(stage.get_ref(), Values::Str(ours));
        frame.push(&format!("{} (paper)", stage.get_ref()), Values::Str(paper));
    }
    frame
}

/// A grid point's label without its seed: the stratum its runs are resampled in.
pub(crate) fn stratum_of(point: &crate::spec::GridPoint) -> String {
    let parts: Vec<String> = point
        .label
        .iter()
        .filter(|(a, _)| a != "seed")
        .map(|(a, v)| format!("{a}={v}"))
        .collect();
    parts.join(", ")
}

/// A summary table: per row, every distinct computation of its sources over the grid points,
/// and per column "[min, max] / mean" and "mean [95 % CI]"; the paper's row below each.
fn summary_table(
    exp: &Experiment,
    eplan: &ExperimentPlan,
    plan: &Plan,
    store: &Store,
    spec: &crate::spec::TableSpec,
    rows: &[crate::spec::SummaryRow],
) -> Result<(Frame, Option<Frame>)> {
    let columns: Vec<&str> = spec
        .columns
        .iter()
        .flatten()
        .map(|c| c.get_ref().as_str())
        .collect();
    let mut out: Vec<Vec<String>> = Vec::new();
    // Columns read from a measurement file (`timing_*`: wall clock), split off below.
    let mut measured: Vec<&str> = Vec::new();
    for row in rows {
        let sources = row.sources();
        // One sample per distinct set of source stages (a stage no grid axis reaches is one
        // computation, however many points share it).
        let mut seen: Vec<Vec<&str>> = Vec::new();
        let mut samples: BTreeMap<&str, Vec<(String, f64)>> = BTreeMap::new();
        for (point, hashes) in exp.points.iter().zip(&eplan.points) {
            let key: Vec<&str> = sources
                .iter()
                .map(|(stage, _)| hashes[stage.get_ref()].as_str())
                .collect();
            if seen.contains(&key) {
                continue;
            }
            let mut joined = Frame::new();
            for ((_, file), hash) in sources.iter().zip(&key) {
                let node = plan.node(hash).expect("planned");
                let name = file.as_ref().map_or("table", |f| f.get_ref().as_str());
                let f = Frame::read_parquet(&store.dir_of(node).join(format!("{name}.parquet")))?;
                if crate::artifact::is_measurement(name) {
                    measured.extend(columns.iter().filter(|c| f.get(c).is_some()));
                }
                joined.columns.extend(f.columns);
            }
            seen.push(key);
            let stratum = stratum_of(point);
            for c in &columns {
                let v = joined.f64(c).and_then(|v| v.first().copied());
                samples
                    .entry(c)
                    .or_default()
                    .push((stratum.clone(), v.unwrap_or(f64::NAN)));
            }
        }
        let mut cells = vec![
            row.label.clone(),
            "softq".to_string(),
            seen.len().to_string(),
        ];
        for c in &columns {
            // One stream per row and column: the same numbers get the same interval in
            // every table. Resampled within each grid cell (seeds of one v_ref together).
            let mut rng = crate::rng::Stream::new(0, &format!("bootstrap/{}/{c}", row.label));
            let mut strata: Vec<(String, Vec<f64>)> = Vec::new();
            for (stratum, x) in samples[c].iter().filter(|(_, x)| x.is_finite()) {
                match strata.iter_mut().find(|(s, _)| s == stratum) {
                    Some((_, v)) => v.push(*x),
                    None => strata.push((stratum.clone(), vec![*x])),
                }
            }
            let strata: Vec<Vec<f64>> = strata.into_iter().map(|(_, v)| v).collect();
            let v = stats::pooled(&strata);
            let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            match stats::bootstrap(&strata, stats::mean, stats::RESAMPLES, &mut rng) {
                Some(e) if v.len() > 1 => {
                    cells.push(format!("[{}, {}] / {}", sig3(lo), sig3(hi), sig3(e.point)));
                    cells.push(format!(
                        "{} [{}, {}]",
                        sig3(e.point),
                        sig3(e.lo),
                        sig3(e.hi)
                    ));
                }
                Some(e) => {
                    cells.push(sig3(e.point));
                    cells.push(format!("{} (one run)", sig3(e.point)));
                }
                None => cells.extend(["–".to_string(), "–".to_string()]),
            }
        }
        out.push(cells);
        if !row.paper.is_empty() {
            let mut cells = vec![row.label.clone(), "paper".to_string(), String::new()];
            for c in &columns {
                cells.push(row.paper.get(*c).cloned().unwrap_or_default());
                cells.push(String::new());
            }
            out.push(cells);
        }
    }
    let mut names = vec!["row".to_string(), "source".to_string(), "n".to_string()];
    for c in &columns {
        names.push(format!("{c} [min, max] / mean"));
        names.push(format!("{c} mean [95 % CI]"));
    }
    // Columns 0..3 (row, source, n) head both tables; each value column is two columns.
    let is_measured = |i: usize| i >= 3 && measured.contains(&columns[(i - 3) / 2]);
    let (mut results, mut timing) = (Frame::new(), Frame::new());
    for (i, name) in names.iter().enumerate() {
        let values = Values::Str(out.iter().map(|r| r[i].clone()).collect());
        if i < 3 {
            timing.push(name, values.clone());
        }
        if is_measured(i) {
            timing.push(name, values);
        } else {
            results.push(name, values);
        }
    }
    Ok((results, (timing.columns.len() > 3).then_some(timing)))
}

/// Three significant digits: plain notation, scientific below 10⁻⁴ (`1.11e-16`).
fn sig3(x: f64) -> String {
    if x == 0.0 || !x.is_finite() {
        return format!("{x}");
    }
    if x.abs() < 1e-4 {
        return format!("{x:.2e}");
    }
    // libm: the same digits on every machine (the report is compared byte for byte).
    let digits = (2 - libm::floor(libm::log10(x.abs())) as i32).max(0) as usize;
    format!("{x:.digits$}")
}

/// Indices of the grid points whose labels match `only`.
fn selected_points(exp: &Experiment, only: &BTreeMap<String, String>) -> Vec<usize> {
    (0..exp.points.len())
        .filter(|&i| {
            only.iter().all(|(axis, value)| {
                exp.points[i]
                    .label
                    .iter()
                    .any(|(a, v)| a == axis && v == value)
            })
        })
        .collect()
}

/// The member whose one-row `table` has the largest `column` (the first on ties; NaN never).
fn best_point(tables: &[Frame], members: &[usize], column: &str) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for &i in members {
        let v = tables[i].f64(column).and_then(|v| v.first().copied());
        if let Some(v) = v.filter(|v| !v.is_nan()) {
            if best.is_none_or(|(_, b)| v > b) {
                best = Some((i, v));
            }
        }
    }
    best.map(|(i, _)| i)
}

/// One series of a figure, with the grid points it draws.
struct SeriesContext<'a> {
    exp: &'a Experiment,
    spec: &'a crate::spec::FigureSpec,
    series: &'a crate::spec::SeriesSpec,
    /// The series' stage's frames, one per grid point.
    frames: &'a [Frame],
    members: &'a [usize],
    /// Position of the series in its panel, and the panel's number of series (colours).
    index: usize,
    per_panel: usize,
}

impl SeriesContext<'_> {
    fn xy(&self, i: usize) -> (&[f64], &[f64]) {
        let f = &self.frames[i];
        let x = match &self.series.x {
            Some(c) => f.f64(c.get_ref()),
            None => f.f64(self.spec.x.column.get_ref()),
        }
        .expect("validated column");
        (
            x,
            f.f64(self.series.column.get_ref())
                .expect("validated column"),
        )
    }
}

/// A grid point in a legend: its axes' values, named by the figure's `labels` where it has
/// them (`DNN, seed 0`).
fn legend_suffix(exp: &Experiment, spec: &crate::spec::FigureSpec, i: usize) -> String {
    let parts: Vec<String> = exp.points[i]
        .label
        .iter()
        .map(
            |(axis, value)| match spec.labels.get(axis).and_then(|m| m.get(value)) {
                Some(name) => name.clone(),
                None if axis == "seed" => format!("seed {value}"),
                None => format!("{axis} = {value}"),
            },
        )
        .collect();
    format!(" ({})", parts.join(", "))
}

/// One line per grid point.
fn point_lines(c: &SeriesContext) -> Vec<figure::Line> {
    c.members
        .iter()
        .enumerate()
        .map(|(j, &i)| {
            let (x, y) = c.xy(i);
            let suffix = if c.series.best.is_some() || c.members.len() > 1 {
                legend_suffix(c.exp, c.spec, i)
            } else {
                String::new()
            };
            figure::Line {
                label: format!("{}{suffix}", c.series.label),
                points: x.iter().copied().zip(y.iter().copied()).collect(),
                style: c.series.line,
                color: c.series.color.unwrap_or(c.index) + j * c.per_panel,
                band: None,
            }
        })
        .collect()
}

/// Per value of the `lines_by` axes: the mean over every pooled row at each x (ascending),
/// with the min–max band. NaN values are left out.
fn aggregate_lines(c: &SeriesContext, agg: &crate::spec::AggregateSpec) -> Vec<figure::Line> {
    let by: Vec<&str> = agg.lines_by.iter().map(|a| a.get_ref().as_str()).collect();
    let key = |i: usize| -> Vec<String> {
        c.exp.points[i]
            .label
            .iter()
            .filter(|(a, _)| by.contains(&a.as_str()))
            .map(|(a, v)| match c.spec.labels.get(a).and_then(|m| m.get(v)) {
                Some(name) => name.clone(),
                None => format!("{a} = {v}"),
            })
            .collect()
    };
    let mut groups: Vec<(Vec<String>, Vec<usize>)> = Vec::new();
    for &i in c.members {
        let k = key(i);
        match groups.iter_mut().find(|(g, _)| *g == k) {
            Some((_, members)) => members.push(i),
            None => groups.push((k, vec![i])),
        }
    }
    let mut lines = Vec::new();
    for (gi, (k, members)) in groups.iter().enumerate() {
        let mut pooled: Vec<(f64, f64)> = Vec::new();
        for &i in members {
            let (x, y) = c.xy(i);
            pooled.extend(
                x.iter()
                    .copied()
                    .zip(y.iter().copied())
                    .filter(|(_, v)| !v.is_nan()),
            );
        }
        pooled.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut points = Vec::new();
        let mut band = Vec::new();
        let mut j = 0;
        while j < pooled.len() {
            let x0 = pooled[j].0;
            let group: Vec<f64> = pooled[j..]
                .iter()
                .take_while(|(x, _)| *x == x0)
                .map(|(_, y)| *y)
                .collect();
            j += group.len();
            let mean = group.iter().sum::<f64>() / group.len() as f64;
            let lo = group.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = group.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            points.push((x0, mean));
            band.push((x0, lo, hi));
        }
        let suffix = if k.is_empty() {
            String::new()
        } else {
            format!(" ({})", k.join(", "))
        };
        lines.push(figure::Line {
            label: format!("{}{suffix}", c.series.label),
            points,
            style: c.series.line,
            color: c.series.color.unwrap_or(c.index) + gi * c.per_panel,
            band: Some(band),
        });
    }
    lines
}

/// `frame` with a `source` column in front (`softq`) and a last row of the paper's values
/// (`paper`; NaN where the paper gives none).
fn with_paper_row(frame: &Frame, paper: &std::collections::BTreeMap<String, f64>) -> Frame {
    let rows = frame.n_rows();
    let mut out = Frame::new();
    let mut source = vec!["softq".to_string(); rows];
    source.push("paper".to_string());
    out.push("source", Values::Str(source));
    for (name, values) in &frame.columns {
        let values = match values {
            Values::F64(v) => {
                let mut v = v.clone();
                v.push(paper.get(name).copied().unwrap_or(f64::NAN));
                Values::F64(v)
            }
            Values::Str(v) => {
                let mut v = v.clone();
                v.push(String::new());
                Values::Str(v)
            }
        };
        out.push(name, values);
    }
    out
}

fn summary_text(exp: &Experiment, digests: &Frame, body: &str) -> String {
    let mut s = String::new();
    writeln!(s, "# {}\n", exp.title).expect("string");
    writeln!(s, "- experiment: `{}` ({})", exp.name, exp.path.display()).expect("string");
    writeln!(s, "- reproduces: {}", exp.reproduces.join(", ")).expect("string");
    writeln!(s, "- profile: `{}`", exp.profile).expect("string");
    if !exp.description.is_empty() {
        writeln!(s, "\n{}", exp.description.trim()).expect("string");
    }
    writeln!(s, "\n## Stages\n\n| stage | grid point | kind | hash | result digest |\n|---|---|---|---|---|").expect("string");
    let col = |name: &str| match digests.get(name) {
        Some(Values::Str(v)) => v.as_slice(),
        _ => unreachable!("digests_frame writes text columns"),
    };
    let (stage, point, kind, hash, digest) = (
        col("stage"),
        col("point"),
        col("kind"),
        col("hash"),
        col("digest"),
    );
    for r in 0..stage.len() {
        writeln!(
            s,
            "| {} | {} | {} | `{}` | `{}` |",
            stage[r],
            point[r],
            kind[r],
            &hash[r][..12],
            &digest[r][..16]
        )
        .expect("string");
    }
    s.push_str(body);
    s
}

/// Every stage of an experiment with its hash and result digest (what `softq diff` compares).
fn digests_frame(
    exp: &Experiment,
    eplan: &ExperimentPlan,
    plan: &Plan,
    store: &Store,
) -> Result<Frame> {
    let mut cols: [Vec<String>; 5] = Default::default();
    for (i, hashes) in eplan.points.iter().enumerate() {
        for (name, hash) in hashes {
            let node = plan.node(hash).expect("planned");
            let manifest = store.manifest(node)?;
            let row = [
                name.clone(),
                point_suffix(exp, i).trim().to_string(),
                node.kind().to_string(),
                hash.clone(),
                manifest.digest.clone(),
            ];
            for (c, v) in cols.iter_mut().zip(row) {
                c.push(v);
            }
        }
    }
    let mut f = Frame::new();
    for (name, c) in ["stage", "point", "kind", "hash", "digest"]
        .iter()
        .zip(cols)
    {
        f.push(name, Values::Str(c));
    }
    Ok(f)
}

/// Markdown-safe table cell.
fn cell(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// The claims table: claim, the paper's words, where, the paper's figure, ours, verdict; with
/// `linked`, an experiment column in front linking to each experiment's claims in detail.
fn claims_table(results: &[&claims::ClaimResult], linked: bool) -> String {
    let mut s = String::new();
    if linked {
        s.push_str("| experiment ");
    }
    s.push_str("| claim | paper says | where | paper | ours | verdict |\n");
    if linked {
        s.push_str("|---");
    }
    s.push_str("|---|---|---|---|---|---|\n");
    for r in results {
        if linked {
            write!(s, "| [{0}]({0}/summary.md#claims) ", r.experiment).expect("string");
        }
        writeln!(
            s,
            "| `{}` | “{}” | {} | {} | {} | {} |",
            r.spec.id.0,
            cell(&r.spec.says),
            cell(&r.spec.at),
            cell(&r.spec.paper),
            cell(&r.ours()),
            cell(&r.verdict.text())
        )
        .expect("string");
    }
    s
}

/// Rows of a table REPORT.md shows inline; longer ones are linked.
const INLINE_ROWS: usize = 15;

/// One experiment of REPORT.md.
pub struct ReportEntry {
    pub experiment: Experiment,
    /// `None` when some stage is not computed yet.
    pub rendered: Option<Rendered>,
}

/// Writes `results/REPORT.md`, first screen first: the claims and their verdicts over every
/// experiment, then per experiment its figures, its key table and links to the rest.
pub fn write_report(entries: &[ReportEntry], paths: &Paths) -> Result<PathBuf> {
    let mut s = String::from("# softq reproduction report\n\n");
    let all: Vec<&claims::ClaimResult> = entries
        .iter()
        .filter_map(|e| e.rendered.as_ref())
        .flat_map(|r| &r.claims)
        .collect();
    let profiles: Vec<String> = {
        let mut p: Vec<String> = entries
            .iter()
            .map(|e| format!("`{}`", e.experiment.profile))
            .collect();
        p.dedup();
        p
    };
    writeln!(
        s,
        "Generated by `softq report` from the run's artifacts (profile {}). Each claim of the paper is \
         decided on our numbers: means with 95 % percentile-bootstrap intervals (10 000 resamples, \
         stratified by grid point, seeded from the spec, so this file is bit-identical across \
         renders); order claims on the interval of the difference of means, with the probability of \
         improvement P(a > b). With 3 seeds per cell an interval is coarse: details under each \
         experiment's summary.\n",
        profiles.join(", ")
    )
    .expect("string");
    let count = |label: &str| all.iter().filter(|c| c.verdict.label() == label).count();
    writeln!(
        s,
        "## Claims\n\n{} claims: **{} reproduced**, {} partly, {} not reproduced, {} not comparable.\n",
        all.len(),
        count("reproduced"),
        count("partly"),
        count("not reproduced"),
        count("not comparable")
    )
    .expect("string");
    s.push_str(&claims_table(&all, true));
    s.push_str(
        "\n## Experiments\n\n| experiment | reproduces | profile | outputs |\n|---|---|---|---|\n",
    );
    for e in entries {
        let exp = &e.experiment;
        let status = match &e.rendered {
            Some(r) => format!(
                "[summary]({}/summary.md) (stage hashes, digests, every table): {} table(s), {} figure(s), {} claim(s){}",
                exp.name,
                r.tables.len(),
                r.figures.len(),
                r.claims.len(),
                if r.missing.is_empty() {
                    String::new()
                } else {
                    format!(
                        "; **incomplete: {} grid point(s) failed or not run**",
                        r.missing.len()
                    )
                }
            ),
            None => "not run yet".to_string(),
        };
        writeln!(
            s,
            "| `{}` | {} | `{}` | {status} |",
            exp.name,
            exp.reproduces.join(", "),
            exp.profile
        )
        .expect("string");
    }
    for e in entries {
        let Some(r) = &e.rendered else { continue };
        let exp = &e.experiment;
        writeln!(s, "\n---\n\n## {}\n\nReproduces {}. [Summary]({}/summary.md): stage hashes, result digests, every table, claims in detail.\n", exp.title, exp.reproduces.join(", "), exp.name).expect("string");
        for (name, title) in &r.figure_titles {
            writeln!(s, "![{title}](../figures/{}/{name}.svg)\n", exp.name).expect("string");
        }
        if let Some((name, md, rows)) = r.tables_md.first() {
            if *rows <= INLINE_ROWS {
                writeln!(s, "Table `{name}`:\n\n{md}").expect("string");
            }
        }
        let links: Vec<String> = r
            .tables_md
            .iter()
            .map(|(name, _, rows)| {
                format!(
                    "`{name}` ([csv]({0}/{name}.csv), [md]({0}/{name}.md), {rows} rows)",
                    exp.name
                )
            })
            .collect();
        writeln!(s, "Tables: {}.", links.join(", ")).expect("string");
    }
    let path = paths.results.join("REPORT.md");
    write_atomic(&path, s.as_bytes())?;
    Ok(path)
}

/// An experiment cut to its grid points whose every stage is committed (after a run with
/// failed trials under `--keep-going`), with the labels of the points left out; `None` when
/// no point is complete.
pub fn complete_part(
    exp: &Experiment,
    eplan: &ExperimentPlan,
    plan: &Plan,
    store: &Store,
) -> Option<(Experiment, ExperimentPlan, Vec<String>)> {
    let done: Vec<bool> = eplan
        .points
        .iter()
        .map(|p| {
            p.values()
                .all(|h| plan.node(h).is_some_and(|n| store.has(n)))
        })
        .collect();
    if !done.contains(&true) {
        return None;
    }
    fn kept<T: Clone>(all: &[T], done: &[bool]) -> Vec<T> {
        all.iter()
            .zip(done)
            .filter(|(_, d)| **d)
            .map(|(p, _)| p.clone())
            .collect()
    }
    let mut part = exp.clone();
    let mut part_plan = eplan.clone();
    part.points = kept(&exp.points, &done);
    part_plan.points = kept(&eplan.points, &done);
    let missing = (0..exp.points.len())
        .filter(|&i| !done[i])
        .map(|i| point_suffix(exp, i).trim().to_string())
        .collect();
    Some((part, part_plan, missing))
}
