//! The lines of a figure: which grid points a series draws, and per point or pooled over the
//! other axes (mean with a min–max band).

use super::*;

/// Indices of the grid points whose labels match `only`.
pub(super) fn selected_points(exp: &Experiment, only: &BTreeMap<String, String>) -> Vec<usize> {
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
pub(super) fn best_point(tables: &[Frame], members: &[usize], column: &str) -> Option<usize> {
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
pub(super) struct SeriesContext<'a> {
    pub(super) exp: &'a Experiment,
    pub(super) spec: &'a crate::spec::FigureSpec,
    pub(super) series: &'a crate::spec::SeriesSpec,
    /// The series' stage's frames, one per grid point.
    pub(super) frames: &'a [Frame],
    pub(super) members: &'a [usize],
    /// Position of the series in its panel, and the panel's number of series (colours).
    pub(super) index: usize,
    pub(super) per_panel: usize,
}

impl SeriesContext<'_> {
    /// The series' points at grid point `i`: x (scaled and offset as the spec says), y.
    fn xy(&self, i: usize) -> Vec<(f64, f64)> {
        let f = &self.frames[i];
        let x = match &self.series.x {
            Some(c) => f.f64(c.get_ref()),
            None => f.f64(self.spec.x.column.get_ref()),
        }
        .expect("validated column");
        let y = f
            .f64(self.series.column.get_ref())
            .expect("validated column");
        let points = x.iter().copied().zip(y.iter().copied());
        match (&self.series.x_scale, &self.series.x_offset) {
            (None, None) => points.collect(),
            (scale, offset) => {
                let scale = scale.as_ref().map_or(1.0, |s| *s.get_ref());
                let offset = offset.as_ref().map_or(0.0, |s| *s.get_ref());
                points.map(|(x, y)| (x * scale + offset, y)).collect()
            }
        }
    }
}

/// A grid point in a legend: its axes' values, named by the figure's `labels` where it has
/// them (`DNN, seed 0`).
pub(super) fn legend_suffix(exp: &Experiment, spec: &crate::spec::FigureSpec, i: usize) -> String {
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
pub(super) fn point_lines(c: &SeriesContext) -> Vec<figure::Line> {
    c.members
        .iter()
        .enumerate()
        .map(|(j, &i)| {
            let points = c.xy(i);
            let suffix = if c.series.best.is_some() || c.members.len() > 1 {
                legend_suffix(c.exp, c.spec, i)
            } else {
                String::new()
            };
            figure::Line {
                label: format!("{}{suffix}", c.series.label),
                points,
                style: c.series.line,
                color: c.series.color.unwrap_or(c.index) + j * c.per_panel,
                band: None,
            }
        })
        .collect()
}

/// Per value of the `lines_by` axes: the mean over every pooled row at each x (ascending),
/// with the min–max band. NaN values are left out.
pub(super) fn aggregate_lines(
    c: &SeriesContext,
    agg: &crate::spec::AggregateSpec,
) -> Vec<figure::Line> {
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
            pooled.extend(c.xy(i).into_iter().filter(|(_, v)| !v.is_nan()));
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
