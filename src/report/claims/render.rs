//! The decided claims as the summary shows them: each check in Markdown, and the
//! `claims.csv` table of every check's numbers.

use super::*;

/// `claims.md`: every claim with its checks in full (groups, intervals, IQM, how coarse).
pub fn detail_markdown(results: &[ClaimResult]) -> String {
    let mut s = String::new();
    for r in results {
        writeln!(
            s,
            "\n#### `{}`: {}\n\n> “{}” ({}; paper: {})\n",
            r.spec.id.0,
            r.verdict_line(),
            r.spec.says,
            r.spec.at,
            r.spec.paper
        )
        .expect("string");
        for c in &r.checks {
            writeln!(
                s,
                "- **{}** (`{}`): {}{}",
                c.part,
                c.test.as_str(),
                c.outcome.as_str(),
                if c.decides {
                    ""
                } else {
                    " (shown beside; does not decide)"
                }
            )
            .expect("string");
            for (name, g) in [("a", &c.a), ("b", &c.b)] {
                if let Some(g) = g {
                    let mut line = format!(
                        "  - {name}: {} over n = {}, range [{}, {}]",
                        estimate_text(&g.est),
                        g.n,
                        crate::report::sig3(g.min),
                        crate::report::sig3(g.max)
                    );
                    if g.n >= 4 {
                        write!(line, ", IQM {}", crate::report::sig3(g.iqm)).expect("string");
                    }
                    if g.n > 1 && g.distinct < 1000 {
                        write!(
                            line,
                            "; the bootstrap can draw only {} distinct resamples, so the interval is coarse",
                            g.distinct
                        )
                        .expect("string");
                    }
                    if g.dropped > 0 {
                        write!(line, "; {} non-finite value(s) left out", g.dropped)
                            .expect("string");
                    }
                    let e = g.excluded;
                    if e.count > 0 {
                        write!(line, "; {} of {} agents left out: {}", e.count, e.of, e.why)
                            .expect("string");
                    }
                    writeln!(s, "{line}").expect("string");
                }
            }
            if c.a.is_none() || (c.b.is_none() && c.test.needs_b()) {
                writeln!(s, "  - {}", c.ours).expect("string");
            }
            if let Some(d) = &c.diff {
                writeln!(s, "  - a − b: {}", estimate_text(d)).expect("string");
            }
            if let Some(p) = &c.poi {
                writeln!(
                    s,
                    "  - probability of improvement P(a > b): {}",
                    estimate_text(p)
                )
                .expect("string");
            }
            if !c.trend.is_empty() {
                let pts: Vec<String> = c
                    .trend
                    .iter()
                    .map(|(x, y)| {
                        format!("{}: {}", crate::report::sig3(*x), crate::report::sig3(*y))
                    })
                    .collect();
                writeln!(s, "  - mean per x: {}", pts.join(", ")).expect("string");
            }
        }
    }
    s
}

/// `claims.csv`: one row per check, every number of its decision (NaN where a test has none).
pub fn frame(results: &[ClaimResult]) -> Frame {
    let mut cols: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
    let mut text: Vec<(&str, Vec<String>)> = [
        "id", "verdict", "rests_on", "part", "test", "outcome", "decides",
    ]
    .iter()
    .map(|n| (*n, Vec::new()))
    .collect();
    let names = [
        "a", "a_lo", "a_hi", "a_n", "b", "b_lo", "b_hi", "b_n", "diff", "diff_lo", "diff_hi",
        "poi", "poi_lo", "poi_hi",
    ];
    for r in results {
        let rows: Vec<Option<&CheckResult>> = if r.checks.is_empty() {
            vec![None]
        } else {
            r.checks.iter().map(Some).collect()
        };
        let rests_on = r.rests_on();
        for c in rows {
            let strings = [
                r.spec.id.0.clone(),
                r.verdict.label().to_string(),
                rests_on.clone(),
                c.map_or(String::new(), |c| c.part.clone()),
                c.map_or(String::new(), |c| c.test.as_str().to_string()),
                c.map_or(String::new(), |c| c.outcome.as_str().to_string()),
                c.map_or(String::new(), |c| {
                    if c.decides { "yes" } else { "no" }.to_string()
                }),
            ];
            for ((_, col), v) in text.iter_mut().zip(strings) {
                col.push(v);
            }
            let g = |g: Option<&Group>| match g {
                Some(g) => [g.est.point, g.est.lo, g.est.hi, g.n as f64],
                None => [f64::NAN; 4],
            };
            let e = |e: Option<&Estimate>| match e {
                Some(e) => [e.point, e.lo, e.hi],
                None => [f64::NAN; 3],
            };
            let mut values = Vec::new();
            values.extend(g(c.and_then(|c| c.a.as_ref())));
            values.extend(g(c.and_then(|c| c.b.as_ref())));
            values.extend(e(c.and_then(|c| c.diff.as_ref())));
            values.extend(e(c.and_then(|c| c.poi.as_ref())));
            for (name, v) in names.iter().zip(values) {
                cols.entry(name).or_default().push(v);
            }
        }
    }
    let mut f = Frame::new();
    for (name, col) in text {
        f.push(name, Values::Str(col));
    }
    for name in names {
        f.push(name, Values::F64(cols.remove(name).unwrap_or_default()));
    }
    f
}
