//! Line figures with plotters: stacked panels sharing an x axis, solid or dashed series,
//! SVG and PNG. Text uses an embedded DejaVu Sans, so no system fonts are needed.

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::error::{Error, Result};
use crate::spec::{FigureSpec, LineStyle};

/// Colour-blind-friendly palette (Okabe–Ito).
pub(super) const PALETTE: [RGBColor; 8] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(240, 228, 66),
    RGBColor(0, 0, 0),
];

const WIDTH: u32 = 900;
const PANEL_HEIGHT: u32 = 260;

pub(super) fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular())
            .unwrap_or_else(|_| panic!("embedded DejaVu Sans is a valid font"));
    });
}

/// One line to draw.
pub struct Line {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub style: LineStyle,
    pub color: usize,
    /// A shaded band (x, low, high) behind the line (aggregated figures).
    pub band: Option<Vec<(f64, f64, f64)>>,
}

/// One panel: its y label, whether both axes share a scale, its lines.
pub struct Panel {
    pub y_label: String,
    pub equal_aspect: bool,
    /// The y range the spec fixes (low, high), where it does; values beyond are cut.
    pub y_range: (Option<f64>, Option<f64>),
    pub lines: Vec<Line>,
}

impl Panel {
    /// The y label, with what the fixed range cuts where it cuts a line or band: "episode
    /// return (cut below -100)", so a reader knows that curves go on beyond the axis.
    pub fn y_label_marked(&self) -> String {
        let values = || {
            self.lines
                .iter()
                .flat_map(|l| {
                    let band = l.band.iter().flatten().flat_map(|&(_, lo, hi)| [lo, hi]);
                    l.points.iter().map(|p| p.1).chain(band)
                })
                .filter(|v| v.is_finite())
        };
        let (lo, hi) = self.y_range;
        let mut cut = Vec::new();
        if let Some(lo) = lo.filter(|&lo| values().any(|v| v < lo)) {
            cut.push(format!("cut below {}", crate::artifact::sig4(lo)));
        }
        if let Some(hi) = hi.filter(|&hi| values().any(|v| v > hi)) {
            cut.push(format!("cut above {}", crate::artifact::sig4(hi)));
        }
        if cut.is_empty() {
            self.y_label.clone()
        } else {
            format!("{} ({})", self.y_label, cut.join(", "))
        }
    }
}

/// Panels of lines, in the order of the figure's panels.
pub struct Panels {
    pub panels: Vec<Panel>,
}

/// Splits a line at non-finite points (NaN separates the polylines of a picture).
fn pieces(points: &[(f64, f64)]) -> Vec<Vec<(f64, f64)>> {
    let mut out = vec![Vec::new()];
    for &(x, y) in points {
        if x.is_finite() && y.is_finite() {
            out.last_mut().expect("non-empty").push((x, y));
        } else if !out.last().expect("non-empty").is_empty() {
            out.push(Vec::new());
        }
    }
    out.retain(|p| !p.is_empty());
    out
}

/// Index ranges (inclusive ends shared) that split a polyline of pixel positions where it
/// turns back sharply: segments in and out less than 60° apart. plotters draws a line wider
/// than one pixel on a bitmap as a polygon whose corners are the miters of the vertices; at
/// such a turn the miter on the inner side lies far off the line (it caps only the outer
/// one), which drew stray straight lines across Fig. gait (b) wherever a foot reversed. Each
/// piece drawn as its own path has no corner at the turn. Repeated pixels are one vertex.
fn split_at_sharp_turns(px: &[(i32, i32)]) -> Vec<std::ops::RangeInclusive<usize>> {
    let mut kept: Vec<usize> = Vec::with_capacity(px.len());
    for (i, p) in px.iter().enumerate() {
        if kept.last().is_none_or(|&j| px[j] != *p) {
            kept.push(i);
        }
    }
    let mut out = Vec::new();
    let mut start = 0;
    for w in kept.windows(3) {
        let (a, b, c) = (px[w[0]], px[w[1]], px[w[2]]);
        let back = ((a.0 - b.0) as f64, (a.1 - b.1) as f64);
        let ahead = ((c.0 - b.0) as f64, (c.1 - b.1) as f64);
        let cos =
            (back.0 * ahead.0 + back.1 * ahead.1) / (back.0.hypot(back.1) * ahead.0.hypot(ahead.1));
        if cos > 0.5 {
            out.push(start..=w[1]);
            start = w[1];
        }
    }
    if !px.is_empty() {
        out.push(start..=px.len() - 1);
    }
    out
}

fn plot_error(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::io(
        format!("drawing {}", path.display()),
        std::io::Error::other(e.to_string()),
    )
}

/// Renders `spec` to `<stem>.svg` and `<stem>.png` (each written atomically).
pub fn render(spec: &FigureSpec, panels: &Panels, stem: &Path) -> Result<()> {
    register_font();
    let height = PANEL_HEIGHT * panels.panels.len() as u32 + 50;
    let svg_path = stem.with_extension("svg");
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, height)).into_drawing_area();
        draw(root, spec, panels).map_err(|e| plot_error(&svg_path, e))?;
    }
    crate::artifact::write_atomic(&svg_path, svg.as_bytes())?;

    let png_path = stem.with_extension("png");
    // A full disk leaves half an image: nothing half-written stays behind.
    crate::artifact::write_atomic_with(&png_path, |tmp| {
        let root =
            super::text::Glyphs::new(BitMapBackend::new(tmp, (WIDTH, height))).into_drawing_area();
        draw(root, spec, panels).map_err(|e| plot_error(&png_path, e))
    })
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    spec: &FigureSpec,
    panels: &Panels,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let size = title_size(&root, &spec.title);
    let root = root.titled(&spec.title, ("sans-serif", size))?;
    let areas = root.split_evenly((panels.panels.len(), 1));
    for (area, panel) in areas.iter().zip(&panels.panels) {
        let lines = &panel.lines;
        let band_points: Vec<(f64, f64)> = lines
            .iter()
            .flat_map(|l| l.band.iter().flatten())
            .flat_map(|&(x, lo, hi)| [(x, lo), (x, hi)])
            .collect();
        let all = lines
            .iter()
            .flat_map(|l| l.points.iter())
            .chain(&band_points)
            .filter(|(x, y)| x.is_finite() && y.is_finite());
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(x, y) in all {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if x0 > x1 {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        let pad = ((y1 - y0) * 0.08).max(1e-9);
        let (mut y0, mut y1) = (y0 - pad, y1 + pad);
        match panel.y_range {
            (Some(lo), Some(hi)) => (y0, y1) = (lo, hi),
            (Some(lo), None) => (y0, y1) = (lo, y1.max(lo + 1e-9)),
            (None, Some(hi)) => (y0, y1) = (y0.min(hi - 1e-9), hi),
            (None, None) => {}
        }
        if panel.equal_aspect {
            // Widen the shorter range so that a metre is as long on both axes (the plotting
            // area is the panel minus the label areas and margins below).
            let (w, h) = area.dim_in_pixel();
            let (pw, ph) = ((w as f64 - 92.0).max(1.0), (h as f64 - 56.0).max(1.0));
            let scale = ((x1 - x0) / pw).max((y1 - y0) / ph);
            let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
            (x0, x1) = (cx - scale * pw / 2.0, cx + scale * pw / 2.0);
            (y0, y1) = (cy - scale * ph / 2.0, cy + scale * ph / 2.0);
        }
        let mut builder = ChartBuilder::on(area);
        // A right margin wide enough for the last tick label's second half.
        builder
            .margin(8)
            .margin_right(24)
            .x_label_area_size(40)
            .y_label_area_size(60);
        if spec.x.log && x0 > 0.0 {
            let chart = builder.build_cartesian_2d((x0..x1).log_scale(), y0..y1)?;
            draw_panel(chart, spec, panel)?;
        } else {
            let chart = builder.build_cartesian_2d(x0..x1, y0..y1)?;
            draw_panel(chart, spec, panel)?;
        }
    }
    root.present()
}

/// The largest title font size, from 20 down to 11 points, at which `title` fits the figure's
/// width with a margin on each side (a long title is made smaller, never cut at the edges).
fn title_size<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, title: &str) -> u32 {
    (11..=20)
        .rev()
        .find(|&size| {
            root.estimate_text_size(title, &("sans-serif", size).into_text_style(root))
                .is_ok_and(|(w, _)| w + 2 * TITLE_MARGIN <= WIDTH)
        })
        .unwrap_or(11)
}

/// Pixels kept free on each side of a title.
const TITLE_MARGIN: u32 = 12;

/// A tick label: at most 4 significant digits, no trailing zeros (`100`, not `100.0`); a tick
/// within a billionth of the axis' `span` of zero is 0 (plotters steps ticks in floating
/// point, so the tick at zero can come out as -6.9e-17).
fn tick(v: f64, span: f64) -> String {
    if v.abs() <= 1e-9 * span.abs() {
        return "0".to_string();
    }
    crate::artifact::sig4(v)
}

/// Axes, bands, lines and legend of one panel, on a linear or logarithmic x axis.
fn draw_panel<'a, DB, X>(
    mut chart: ChartContext<'a, DB, Cartesian2d<X, plotters::coord::types::RangedCoordf64>>,
    spec: &FigureSpec,
    panel: &Panel,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>>
where
    DB: DrawingBackend + 'a,
    X: Ranged<ValueType = f64> + plotters::coord::ranged1d::ValueFormatter<f64>,
{
    let (x, y) = (chart.x_range(), chart.y_range());
    let (x_span, y_span) = (x.end - x.start, y.end - y.start);
    let y_label = panel.y_label_marked();
    chart
        .configure_mesh()
        .x_desc(spec.x.label.as_str())
        .y_desc(y_label.as_str())
        .x_label_formatter(&|x| tick(*x, x_span))
        .y_label_formatter(&|y| tick(*y, y_span))
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 14))
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    for line in &panel.lines {
        if let Some(band) = &line.band {
            let color = PALETTE[line.color % PALETTE.len()];
            let mut poly: Vec<(f64, f64)> = band.iter().map(|&(x, lo, _)| (x, lo)).collect();
            poly.extend(band.iter().rev().map(|&(x, _, hi)| (x, hi)));
            chart.draw_series(std::iter::once(Polygon::new(poly, color.mix(0.2).filled())))?;
        }
    }
    for line in &panel.lines {
        let color = PALETTE[line.color % PALETTE.len()];
        let style = color.stroke_width(2);
        // Every piece but the first is drawn unlabelled; the first carries the legend.
        let mut parts: Vec<Vec<(f64, f64)>> = Vec::new();
        for piece in pieces(&line.points) {
            let px: Vec<(i32, i32)> = piece.iter().map(|p| chart.backend_coord(p)).collect();
            parts.extend(
                split_at_sharp_turns(&px)
                    .into_iter()
                    .map(|r| piece[r].to_vec()),
            );
        }
        let first = if parts.is_empty() {
            Vec::new()
        } else {
            parts.remove(0)
        };
        for points in parts {
            match line.style {
                LineStyle::Solid => chart.draw_series(LineSeries::new(points, style))?,
                LineStyle::Dashed => {
                    chart.draw_series(DashedLineSeries::new(points, 7, 5, style))?
                }
            };
        }
        let anno = match line.style {
            LineStyle::Solid => chart.draw_series(LineSeries::new(first, style))?,
            LineStyle::Dashed => chart.draw_series(DashedLineSeries::new(first, 7, 5, style))?,
        };
        // Two segments, touching for a solid line and apart for a dashed one.
        let gap = if line.style == LineStyle::Dashed {
            5
        } else {
            0
        };
        anno.label(line.label.as_str()).legend(move |(x, y)| {
            EmptyElement::at((x, y))
                + PathElement::new(vec![(0, 0), (8, 0)], style)
                + PathElement::new(vec![(8 + gap, 0), (20, 0)], style)
        });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .label_font(("sans-serif", 12))
        .draw()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_long_title_is_set_smaller_to_fit_and_ticks_read_as_numbers() {
        register_font();
        let mut svg = String::new();
        let root = SVGBackend::with_string(&mut svg, (WIDTH, PANEL_HEIGHT)).into_drawing_area();
        let short = "Fig. train (a)";
        assert_eq!(title_size(&root, short), 20);
        let long = "Fig. simu (a): forward speed of every agent on the simulator and on the \
                    surrogate at each v_ref, per seed, beside the paper's";
        let size = title_size(&root, long);
        assert!(size < 20, "{size}");
        let (w, _) = root
            .estimate_text_size(long, &("sans-serif", size).into_text_style(&root))
            .unwrap();
        assert!(w + 2 * TITLE_MARGIN <= WIDTH, "{w} px at {size} pt");
        assert_eq!(tick(100.0, 600.0), "100");
        assert_eq!(tick(0.25, 1.0), "0.25");
        assert_eq!(tick(-1600.0, 1700.0), "-1600");
        assert_eq!(tick(12500.0, 15000.0), "12500");
        // The tick at zero as plotters steps it (Fig. simu, quick profile), and a small tick
        // on a small axis kept.
        assert_eq!(tick(-6.88e-17, 0.3), "0");
        assert_eq!(tick(0.0005, 0.01), "0.0005");
    }

    #[test]
    fn a_fixed_y_range_marks_what_it_cuts() {
        let line = |points: Vec<(f64, f64)>, band| Line {
            label: "MFRL".into(),
            points,
            style: LineStyle::Solid,
            color: 0,
            band,
        };
        let panel = |y_range, lines| Panel {
            y_label: "(a) episode return".into(),
            equal_aspect: false,
            y_range,
            lines,
        };
        // Fig. train (a): the first episodes near -1600 below y_min = -100.
        let returns = vec![(0.0, -1600.0), (1.0, -80.0), (599.0, 65.0)];
        let cut = panel((Some(-100.0), None), vec![line(returns.clone(), None)]);
        assert_eq!(cut.y_label_marked(), "(a) episode return (cut below -100)");
        // Nothing beyond the range (a NaN gap is not a value): the label as written.
        let gap = vec![(0.0, f64::NAN), (1.0, -80.0)];
        let inside = panel((Some(-100.0), Some(100.0)), vec![line(gap, None)]);
        assert_eq!(inside.y_label_marked(), "(a) episode return");
        // A band beyond the range is cut too, above and below.
        let band = Some(vec![(0.0, -120.0, 230.0)]);
        let both = panel(
            (Some(-100.0), Some(220.0)),
            vec![line(vec![(0.0, 0.0)], band)],
        );
        assert_eq!(
            both.y_label_marked(),
            "(a) episode return (cut below -100, cut above 220)"
        );
        // No fixed range: the axis holds everything.
        assert_eq!(
            panel((None, None), vec![line(returns, None)]).y_label_marked(),
            "(a) episode return"
        );
    }

    #[test]
    fn a_polyline_splits_where_it_turns_back() {
        // Three vertices of Fig. gait (b) whose inner miter plotters put at (-1347, 984).
        let spike = [(718, 386), (808, 360), (739, 380)];
        assert_eq!(split_at_sharp_turns(&spike), vec![0..=1, 1..=2]);
        // A right angle and a straight run stay one path; a repeated pixel is one vertex.
        let corner = [(0, 0), (10, 0), (10, 0), (10, 10), (10, 20)];
        assert_eq!(split_at_sharp_turns(&corner), vec![0..=4]);
        // Out and back along the same pixels, after a repeat.
        let back = [(0, 0), (5, 0), (5, 0), (0, 0)];
        assert_eq!(split_at_sharp_turns(&back), vec![0..=1, 1..=3]);
        assert_eq!(split_at_sharp_turns(&[(1, 1)]), vec![0..=0]);
        assert!(split_at_sharp_turns(&[]).is_empty());
    }
}
