//! Reports: an experiment's tables (CSV + Markdown) and figures (SVG + PNG) rendered from the
//! artifact store, its summary, and `results/REPORT.md` over every experiment.

mod figure;

use std::fmt::Write as _;
use std::path::PathBuf;

use crate::artifact::{Frame, Values};

use crate::artifact::write_atomic;
use crate::error::{IoContext, Result};
use crate::plan::{ExperimentPlan, Plan};
use crate::runner::Store;
use crate::spec::Experiment;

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
    };
    let mut md = String::new();

    for spec in &exp.tables {
        let mut all = Frame::new();
        let file = spec.file.as_ref().map(|f| f.get_ref().as_str());
        for f in stage_frame(exp, eplan, plan, store, spec.stage.get_ref(), file)? {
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
        let csv = results_dir.join(format!("{}.csv", spec.name.0));
        let tmp = results_dir.join(format!(".{}.csv.tmp", spec.name.0));
        all.write_csv(&tmp)?;
        std::fs::rename(&tmp, &csv).ctx(|| format!("renaming {}", tmp.display()))?;
        let table_md = all.to_markdown();
        write_atomic(
            &results_dir.join(format!("{}.md", spec.name.0)),
            table_md.as_bytes(),
        )?;
        writeln!(md, "\n### Table `{}`\n\n{table_md}", spec.name.0).expect("string");
        rendered.tables.push(csv);
    }

    for spec in &exp.figures {
        let file = spec.file.as_ref().map(|f| f.get_ref().as_str());
        let frames = stage_frame(exp, eplan, plan, store, spec.stage.get_ref(), file)?;
        let mut panels = figure::Panels { panels: Vec::new() };
        for panel in &spec.panel {
            let lines = match &spec.aggregate {
                None => point_lines(exp, spec, panel, &frames),
                Some(agg) => aggregate_lines(exp, spec, panel, &frames, agg),
            };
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
    }

    rendered.summary_md = summary_text(exp, eplan, plan, store, &md)?;
    write_atomic(&rendered.summary, rendered.summary_md.as_bytes())?;
    Ok(rendered)
}

/// One line per series and grid point.
fn point_lines(
    exp: &Experiment,
    spec: &crate::spec::FigureSpec,
    panel: &crate::spec::PanelSpec,
    frames: &[Frame],
) -> Vec<figure::Line> {
    let mut lines = Vec::new();
    for (i, frame) in frames.iter().enumerate() {
        let x = frame
            .f64(spec.x.column.get_ref())
            .expect("validated column");
        for (k, series) in panel.series.iter().enumerate() {
            let y = frame
                .f64(series.column.get_ref())
                .expect("validated column");
            let x = match &series.x {
                Some(c) => frame.f64(c.get_ref()).expect("validated column"),
                None => x,
            };
            lines.push(figure::Line {
                label: format!("{}{}", series.label, point_suffix(exp, i)),
                points: x.iter().copied().zip(y.iter().copied()).collect(),
                style: series.line,
                color: series.color.unwrap_or(k) + i * panel.series.len(),
                band: None,
            });
        }
    }
    lines
}

/// Per series and value of the `lines_by` axes: the mean over every pooled row at each x
/// (ascending), with the min–max band. NaN values are left out.
fn aggregate_lines(
    exp: &Experiment,
    spec: &crate::spec::FigureSpec,
    panel: &crate::spec::PanelSpec,
    frames: &[Frame],
    agg: &crate::spec::AggregateSpec,
) -> Vec<figure::Line> {
    let by: Vec<&str> = agg.lines_by.iter().map(|a| a.get_ref().as_str()).collect();
    let key = |i: usize| -> Vec<String> {
        exp.points[i]
            .label
            .iter()
            .filter(|(a, _)| by.contains(&a.as_str()))
            .map(|(a, v)| format!("{a}={v}"))
            .collect()
    };
    let mut groups: Vec<(Vec<String>, Vec<usize>)> = Vec::new();
    for i in 0..frames.len() {
        let k = key(i);
        match groups.iter_mut().find(|(g, _)| *g == k) {
            Some((_, members)) => members.push(i),
            None => groups.push((k, vec![i])),
        }
    }
    let mut lines = Vec::new();
    for (gi, (k, members)) in groups.iter().enumerate() {
        for (si, series) in panel.series.iter().enumerate() {
            let mut pooled: Vec<(f64, f64)> = Vec::new();
            for &i in members {
                let f = &frames[i];
                let x = match &series.x {
                    Some(c) => f.f64(c.get_ref()),
                    None => f.f64(spec.x.column.get_ref()),
                }
                .expect("validated column");
                let y = f.f64(series.column.get_ref()).expect("validated column");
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
                format!(" [{}]", k.join(", "))
            };
            lines.push(figure::Line {
                label: format!("{}{suffix}", series.label),
                points,
                style: series.line,
                color: series.color.unwrap_or(si) + gi * panel.series.len(),
                band: Some(band),
            });
        }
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

fn summary_text(
    exp: &Experiment,
    eplan: &ExperimentPlan,
    plan: &Plan,
    store: &Store,
    body: &str,
) -> Result<String> {
    let mut s = String::new();
    writeln!(s, "# {}\n", exp.title).expect("string");
    writeln!(s, "- experiment: `{}` ({})", exp.name, exp.path.display()).expect("string");
    writeln!(s, "- reproduces: {}", exp.reproduces.join(", ")).expect("string");
    writeln!(s, "- profile: `{}`", exp.profile).expect("string");
    if !exp.description.is_empty() {
        writeln!(s, "\n{}", exp.description.trim()).expect("string");
    }
    writeln!(s, "\n## Stages\n\n| stage | grid point | kind | hash | result digest |\n|---|---|---|---|---|").expect("string");
    for (i, hashes) in eplan.points.iter().enumerate() {
        for (name, hash) in hashes {
            let node = plan.node(hash).expect("planned");
            let manifest = store.manifest(node)?;
            let point = point_suffix(exp, i);
            writeln!(
                s,
                "| {name} | {} | {} | `{}` | `{}` |",
                point.trim(),
                node.kind(),
                node.short(),
                &manifest.digest[..16]
            )
            .expect("string");
        }
    }
    s.push_str(body);
    Ok(s)
}

/// One line of REPORT.md per experiment.
pub struct ReportEntry {
    pub experiment: Experiment,
    /// `None` when some stage is not computed yet.
    pub rendered: Option<Rendered>,
}

/// Writes `results/REPORT.md`: every experiment, what it reproduces, and its outputs.
pub fn write_report(entries: &[ReportEntry], paths: &Paths) -> Result<PathBuf> {
    let mut s = String::from(
        "# softq reproduction report\n\nGenerated by `softq report`. Each experiment's summary holds its stage hashes,\n\
         result digests, tables and figures.\n\n| experiment | reproduces | profile | status |\n|---|---|---|---|\n",
    );
    for e in entries {
        let exp = &e.experiment;
        let status = match &e.rendered {
            Some(r) => format!(
                "[summary]({}/summary.md): {} table(s), {} figure(s)",
                exp.name,
                r.tables.len(),
                r.figures.len()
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
        if let Some(r) = &e.rendered {
            // Figure links in a summary are relative to results/<experiment>/.
            let summary = r.summary_md.replace("](../../figures/", "](../figures/");
            writeln!(s, "\n---\n\n{}", summary.replacen("# ", "## ", 1)).expect("string");
        }
    }
    let path = paths.results.join("REPORT.md");
    write_atomic(&path, s.as_bytes())?;
    Ok(path)
}

/// Whether every stage of an experiment is committed.
pub fn complete(eplan: &ExperimentPlan, plan: &Plan, store: &Store) -> bool {
    eplan
        .points
        .iter()
        .flat_map(|p| p.values())
        .all(|h| plan.node(h).is_some_and(|n| store.has(n)))
}
