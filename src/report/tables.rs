//! The tables of a report: a stage's own rows, the hyperparameters of the configs that ran,
//! and summaries over grid points with the paper's values beside ours.

use super::*;

/// A table straight from a stage: one block of rows per grid point, the grid's columns and
/// `columns` kept (default all), the paper's row below.
pub(super) fn stage_table(
    from: &Sources,
    stage: &toml::Spanned<String>,
    file: Option<&str>,
    columns: Option<&[toml::Spanned<String>]>,
    paper: Option<&BTreeMap<String, f64>>,
) -> Result<Frame> {
    let (exp, eplan, plan, store) = from.parts();
    let mut all = Frame::new();
    for f in stage_frame(exp, eplan, plan, store, stage.get_ref(), file)? {
        all.append(&f);
    }
    if let Some(columns) = columns {
        let grid: Vec<String> = exp.points[0].label.iter().map(|(k, _)| k.clone()).collect();
        let mut keep = Frame::new();
        for name in grid.iter().chain(columns.iter().map(|c| c.get_ref())) {
            keep.push(name, all.get(name).expect("validated column").clone());
        }
        all = keep;
    }
    if let Some(paper) = paper {
        all = with_paper_row(&all, paper);
    }
    Ok(all)
}

/// The resolved configs of `stages` (distinct values over the grid points joined by " / "),
/// each beside the paper's value; `≠` marks ours where they differ.
pub(super) fn config_table(
    exp: &Experiment,
    stages: &[toml::Spanned<String>],
    rows: &[crate::spec::HyperRow],
) -> Frame {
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
/// and per column "[min, max] / mean" and "mean [95 % CI]", the paper's row below each
/// (`Layout::Full`); or per column "mean [95 % CI]" and the paper's value beside it
/// (`Layout::Paper`). Columns of measurement files (wall clock) go to a second frame.
pub(super) fn summary_table(
    from: &Sources,
    name: &str,
    rows: &[crate::spec::SummaryRow],
    columns: &[toml::Spanned<String>],
    layout: crate::spec::Layout,
) -> Result<(Frame, Option<Frame>)> {
    use crate::spec::Layout;
    let columns: Vec<&str> = columns.iter().map(|c| c.get_ref().as_str()).collect();
    let paper_beside =
        |c: &str| layout == Layout::Paper && rows.iter().any(|r| r.paper.contains_key(c));
    // Every output column: its name and the value column it shows (None: row, source, n).
    let mut names: Vec<(String, Option<&str>)> = vec![("row".to_string(), None)];
    if layout == Layout::Full {
        names.push(("source".to_string(), None));
    }
    names.push(("n".to_string(), None));
    let heads = names.len();
    for c in &columns {
        match layout {
            Layout::Full => {
                names.push((format!("{c} [min, max] / mean"), Some(*c)));
                names.push((format!("{c} mean [95 % CI]"), Some(*c)));
            }
            Layout::Paper => {
                names.push((format!("{c} mean [95 % CI]"), Some(*c)));
                if paper_beside(c) {
                    names.push((format!("{c}, paper"), Some(*c)));
                }
            }
        }
    }
    let mut out: Vec<Vec<String>> = Vec::new();
    // Columns read from a measurement file (`timing_*`: wall clock), split off below.
    let mut measured: Vec<&str> = Vec::new();
    for row in rows {
        let (computations, samples) = summary_samples(from, name, row, &columns, &mut measured)?;
        let mut cells = vec![row.label.clone()];
        if layout == Layout::Full {
            cells.push("softq".to_string());
        }
        cells.push(computations.to_string());
        for c in &columns {
            let mut pair = summary_cells(&row.label, c, &samples[c]);
            if row.reach.is_some() {
                // A computation that never reached the value has no sample: say how many.
                let never = samples[c].iter().filter(|(_, x)| !x.is_finite()).count();
                let shown = usize::from(layout == Layout::Paper);
                write!(pair[shown], " (never: {never} of {computations})").expect("string");
            }
            match layout {
                Layout::Full => cells.extend(pair),
                Layout::Paper => {
                    let [_, mean_ci] = pair;
                    cells.push(mean_ci);
                    if paper_beside(c) {
                        cells.push(row.paper.get(*c).cloned().unwrap_or_default());
                    }
                }
            }
        }
        out.push(cells);
        if layout == Layout::Full && !row.paper.is_empty() {
            let mut cells = vec![row.label.clone(), "paper".to_string(), String::new()];
            for c in &columns {
                cells.push(row.paper.get(*c).cloned().unwrap_or_default());
                cells.push(String::new());
            }
            out.push(cells);
        }
    }
    let (mut results, mut timing) = (Frame::new(), Frame::new());
    for (i, (name, shows)) in names.iter().enumerate() {
        let values = Values::Str(out.iter().map(|r| r[i].clone()).collect());
        if i < heads {
            timing.push(name, values.clone());
        }
        if shows.is_some_and(|c| measured.contains(&c)) {
            timing.push(name, values);
        } else {
            results.push(name, values);
        }
    }
    Ok((results, (timing.columns.len() > heads).then_some(timing)))
}

/// Per column, the (grid stratum, value) samples of a summary row.
type Samples<'c> = BTreeMap<&'c str, Vec<(String, f64)>>;

/// A summary row's samples: per column, one (grid stratum, value) per distinct computation
/// of the row's sources (a stage no grid axis reaches is one computation, however many
/// points share it), and how many computations there are. Columns found in a measurement
/// file are added to `measured`.
fn summary_samples<'c>(
    from: &Sources,
    name: &str,
    row: &crate::spec::SummaryRow,
    columns: &[&'c str],
    measured: &mut Vec<&'c str>,
) -> Result<(usize, Samples<'c>)> {
    let (exp, eplan, plan, store) = from.parts();
    let sources = row.sources();
    let mut seen: Vec<Vec<&str>> = Vec::new();
    let mut samples: Samples = BTreeMap::new();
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
            let file = file.as_ref().map_or("table", |f| f.get_ref().as_str());
            let f = Frame::read_parquet(&store.dir_of(node).join(format!("{file}.parquet")))?;
            if crate::artifact::is_measurement(file) {
                measured.extend(columns.iter().filter(|c| f.get(c).is_some()));
            }
            joined.columns.extend(f.columns);
        }
        seen.push(key);
        let stratum = stratum_of(point);
        let at = match (&row.rows, &row.reach) {
            (Some(want), _) => matching_row(&joined, want).map_err(|m| {
                crate::error::Error::failed(format!("table `{name}`, row `{}`: {m}", row.label))
            })?,
            (None, Some(reach)) => first_reaching(&joined, reach.get_ref()),
            (None, None) => Some(0),
        };
        for c in columns {
            let v = joined
                .f64(c)
                .and_then(|v| at.and_then(|i| v.get(i)).copied());
            samples
                .entry(c)
                .or_default()
                .push((stratum.clone(), v.unwrap_or(f64::NAN)));
        }
    }
    Ok((seen.len(), samples))
}

/// A summary cell pair for column `c` of row `label`: "[min, max] / mean" and "mean [95 %
/// CI]" of the finite samples, the interval resampled within each grid stratum.
fn summary_cells(label: &str, c: &str, samples: &[(String, f64)]) -> [String; 2] {
    // One stream per row and column: the same numbers get the same interval in every table.
    let mut rng = crate::rng::Stream::new(0, &format!("bootstrap/{label}/{c}"));
    let mut strata: Vec<(String, Vec<f64>)> = Vec::new();
    for (stratum, x) in samples.iter().filter(|(_, x)| x.is_finite()) {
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
        Some(e) if v.len() > 1 => [
            format!("[{}, {}] / {}", sig3(lo), sig3(hi), sig3(e.point)),
            format!("{} [{}, {}]", sig3(e.point), sig3(e.lo), sig3(e.hi)),
        ],
        Some(e) => [sig3(e.point), format!("{} (one run)", sig3(e.point))],
        None => ["–".to_string(), "–".to_string()],
    }
}

/// The first row of `frame` whose `reach.column` is at least `reach.at_least` (NaN never is);
/// `None` when no row is (or the column is missing: validated before anything ran).
pub(crate) fn first_reaching(frame: &Frame, reach: &crate::spec::Reach) -> Option<usize> {
    frame
        .f64(&reach.column)?
        .iter()
        .position(|&v| v >= reach.at_least)
}

/// The first row of `frame` whose columns `want` hold those values (to 1e-9); `None` when no
/// row does, an error when a column is missing.
fn matching_row(
    frame: &Frame,
    want: &BTreeMap<String, f64>,
) -> std::result::Result<Option<usize>, String> {
    let mut cols = Vec::new();
    for (name, value) in want {
        let col = frame
            .f64(name)
            .ok_or_else(|| format!("no column `{name}` to select rows by"))?;
        cols.push((col, *value));
    }
    let height = cols.first().map_or(0, |(c, _)| c.len());
    Ok((0..height).find(|&i| cols.iter().all(|(c, v)| (c[i] - v).abs() < 1e-9)))
}

/// Three significant digits: plain notation, scientific below 10⁻⁴ (`1.11e-16`).
pub(super) fn sig3(x: f64) -> String {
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

/// `frame` with a `source` column in front (`softq`) and a last row of the paper's values
/// (`paper`; NaN where the paper gives none).
pub(super) fn with_paper_row(
    frame: &Frame,
    paper: &std::collections::BTreeMap<String, f64>,
) -> Frame {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_summary_row_selects_the_source_row_by_its_values() {
        let mut f = Frame::new();
        f.push_f64("horizon_s", vec![0.05, 1.0, 10.0]);
        f.push_f64("r_t", vec![0.9, 0.5, 0.1]);
        let want = |h: f64| BTreeMap::from([("horizon_s".to_string(), h)]);
        assert_eq!(matching_row(&f, &want(1.0)), Ok(Some(1)));
        assert_eq!(matching_row(&f, &want(10.0)), Ok(Some(2)));
        assert_eq!(matching_row(&f, &want(2.0)), Ok(None));
        let typo = BTreeMap::from([("horizon".to_string(), 1.0)]);
        assert!(matching_row(&f, &typo).unwrap_err().contains("`horizon`"));
    }

    #[test]
    fn a_summary_row_reaches_the_first_row_at_or_above_a_value() {
        let mut f = Frame::new();
        // Evaluations every few episodes: NaN between them never counts as reached.
        f.push_f64(
            "eval_speed",
            vec![f64::NAN, 0.05, f64::NAN, 0.09, 0.2, 0.01],
        );
        let reach = |v: f64| crate::spec::Reach {
            column: "eval_speed".into(),
            at_least: v,
        };
        assert_eq!(
            first_reaching(&f, &reach(0.09)),
            Some(3),
            "at least, not above"
        );
        assert_eq!(first_reaching(&f, &reach(0.1)), Some(4));
        assert_eq!(first_reaching(&f, &reach(0.3)), None);
        assert_eq!(first_reaching(&f, &reach(f64::NEG_INFINITY)), Some(1));
    }
}
