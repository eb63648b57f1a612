//! Reports: an experiment's tables (CSV + Markdown) and figures (SVG + PNG) rendered from the
//! artifact store, its summary, and `results/REPORT.md` over every experiment.

pub mod claims;
pub mod diff;
mod figure;
pub mod migrate;
pub mod picture;
pub mod readme;
mod series;
mod summary;
mod tables;
mod text;

use series::*;
use summary::*;
pub use summary::{committed, complete_part, write_report, Committed, ReportEntry};
use tables::*;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::artifact::{Frame, Values};

use crate::artifact::write_atomic;
use crate::error::{IoContext, Result};
use crate::plan::{ExperimentPlan, Plan};
use crate::runner::Store;
use crate::spec::{Experiment, FigureSpec, TableKind, TableSpec};
use crate::stats;

/// The folder, inside an experiment's results, of the wall-clock columns of its summary tables
/// (ignored by git, reported apart by `softq diff`).
pub const MEASURED_DIR: &str = "measured";

/// Writes `frame` as CSV at `path` through a temporary file (nothing half-written stays).
fn write_csv_atomic(frame: &Frame, path: &std::path::Path) -> Result<()> {
    crate::artifact::write_atomic_with(path, |tmp| frame.write_csv(tmp))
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
    let from = Sources {
        exp,
        eplan,
        plan,
        store,
    };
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
        missing: missing.to_vec(),
    };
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
        render_table(&from, spec, &results_dir, &mut md, &mut rendered)?;
    }
    for spec in &exp.figures {
        let panels = figure_panels(&from, spec)?;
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

/// Where an experiment's outputs read from: its spec, plan and the store of artifacts.
pub(super) struct Sources<'a> {
    exp: &'a Experiment,
    eplan: &'a ExperimentPlan,
    plan: &'a Plan,
    store: &'a Store,
}

impl<'a> Sources<'a> {
    /// The four, for functions that take them apart.
    fn parts(&self) -> (&'a Experiment, &'a ExperimentPlan, &'a Plan, &'a Store) {
        (self.exp, self.eplan, self.plan, self.store)
    }
}

/// One table: computed by its kind, written as CSV and Markdown (wall-clock columns apart,
/// under `measured/`), and added to the summary.
fn render_table(
    from: &Sources,
    spec: &TableSpec,
    results_dir: &Path,
    md: &mut String,
    rendered: &mut Rendered,
) -> Result<()> {
    let (all, measured) = match &spec.kind {
        TableKind::Summary {
            rows,
            columns,
            layout,
        } => summary_table(from, &spec.name.0, rows, columns, *layout)?,
        TableKind::Config {
            stages,
            hyperparameters,
        } => (config_table(from.exp, stages, hyperparameters), None),
        TableKind::Stage {
            stage,
            file,
            columns,
            paper,
        } => {
            let file = file.as_ref().map(|f| f.get_ref().as_str());
            let columns = columns.as_deref();
            let paper = paper.as_ref().map(|p| p.get_ref());
            let frame = stage_table(from, stage, file, columns, paper)?;
            (frame, None)
        }
    };
    let csv = results_dir.join(format!("{}.csv", spec.name.0));
    write_csv_atomic(&all, &csv)?;
    let mut table_md = all.to_markdown();
    if let Some(note) = &spec.note {
        write!(table_md, "\n{note}\n").expect("string");
    }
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
    Ok(())
}

/// A figure's panels: each series' lines over the selected grid points (or the best one),
/// then the panel's reference marks across its x range.
fn figure_panels(from: &Sources, spec: &FigureSpec) -> Result<figure::Panels> {
    let (exp, eplan, plan, store) = from.parts();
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
        add_marks(&mut lines, &panel.marks);
        panels.panels.push(figure::Panel {
            y_label: panel.y_label.clone(),
            equal_aspect: panel.equal_aspect,
            y_range: (
                panel.y_min.as_ref().map(|v| *v.get_ref()),
                panel.y_max.as_ref().map(|v| *v.get_ref()),
            ),
            lines,
        });
    }
    Ok(panels)
}

/// Reference marks (dashed, the paper's values) spanning the x range of the panel's lines.
fn add_marks(lines: &mut Vec<figure::Line>, marks: &[crate::spec::MarkSpec]) {
    let xs = lines
        .iter()
        .flat_map(|l| l.points.iter().map(|p| p.0))
        .filter(|x| x.is_finite());
    let (x0, x1) = xs.fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(x), b.max(x)));
    if x0 > x1 {
        return;
    }
    for mark in marks {
        lines.push(figure::Line {
            label: mark.label.clone(),
            points: vec![(x0, mark.y), (x1, mark.y)],
            style: crate::spec::LineStyle::Dashed,
            color: mark.color.unwrap_or(7),
            band: None,
        });
    }
}
