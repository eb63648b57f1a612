//! A claim's metric read from the run's store: one value per distinct computation and row,
//! with the guards that leave computations out (`learned`, `reach`).

use crate::artifact::Frame;
use crate::error::Result;
use crate::plan::{ExperimentPlan, Plan};
use crate::runner::Store;
use crate::spec::{Experiment, MetricSpec};

/// One value of a metric: its stratum (grid point without the seed), x (trend tests) and value.
pub(super) struct Value {
    pub(super) stratum: String,
    pub(super) x: f64,
    pub(super) v: f64,
}

/// What a metric read from the run: its finite values, how many non-finite ones were dropped,
/// how many computations a guard left out (`learned`, `reach`), and whether a seeded stage
/// produced it.
pub(super) struct Read {
    pub(super) values: Vec<Value>,
    pub(super) dropped: usize,
    pub(super) excluded: Excluded,
    pub(super) seeded: bool,
}

/// Computations a metric's guard left out, of how many.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Excluded {
    pub count: usize,
    pub of: usize,
    /// "never learned" or "never reached".
    pub why: &'static str,
}

/// Episodes at each end of a run that [`rose`] compares.
const ROSE_WINDOW: usize = 10;

/// Whether a training run's returns rose: the mean of its last [`ROSE_WINDOW`] episodes above
/// the mean of its first by more than twice the standard error of that difference (Welch's,
/// about a 95 % one-sided margin with 10 + 10 episodes). A run that starts where it ends —
/// a policy frozen from its first episodes, whatever its plateau test says — did not learn.
/// Fewer than two windows of episodes: not decided (false).
pub fn rose(returns: &[f64]) -> bool {
    let w = ROSE_WINDOW;
    if returns.len() < 2 * w || returns.iter().any(|r| !r.is_finite()) {
        return false;
    }
    let moments = |xs: &[f64]| {
        let m = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (xs.len() - 1) as f64;
        (m, var)
    };
    let (m0, v0) = moments(&returns[..w]);
    let (m1, v1) = moments(&returns[returns.len() - w..]);
    let se = ((v0 + v1) / w as f64).sqrt();
    m1 - m0 > 2.0 * se
}

/// The values of `metric` over the selected grid points, one per distinct stage computation
/// and matching row (the first reaching row with `reach`), transformed (`scale`, `offset`);
/// non-finite values are dropped and counted, computations a guard leaves out counted.
pub(super) fn metric_values(
    exp: &Experiment,
    eplan: &ExperimentPlan,
    plan: &Plan,
    store: &Store,
    metric: &MetricSpec,
    x: Option<&str>,
) -> Result<Read> {
    let stage = metric.stage.get_ref();
    let file = metric
        .file
        .as_ref()
        .map_or("table", |f| f.get_ref().as_str());
    let mut seen: Vec<&str> = Vec::new();
    let mut read = Read {
        values: Vec::new(),
        dropped: 0,
        excluded: Excluded::default(),
        seeded: false,
    };
    for (point, hashes) in exp.points.iter().zip(&eplan.points) {
        let wanted = metric.only.as_ref().is_none_or(|only| {
            only.get_ref()
                .iter()
                .all(|(axis, value)| point.label.iter().any(|(a, v)| a == axis && v == value))
        });
        let hash = hashes[stage].as_str();
        if !wanted || seen.contains(&hash) {
            continue;
        }
        seen.push(hash);
        let node = plan.node(hash).expect("planned");
        read.seeded |= node.seeded(plan);
        let dir = store.dir_of(node);
        if metric.learned() || metric.reach.is_some() {
            read.excluded.of += 1;
        }
        if metric.learned() {
            let episodes = Frame::read_parquet(&dir.join("episodes.parquet"))?;
            if !rose(episodes.f64("return").expect("validated: a train stage")) {
                read.excluded.count += 1;
                continue;
            }
        }
        let frame = Frame::read_parquet(&dir.join(format!("{file}.parquet")))?;
        let column = frame
            .f64(metric.column.get_ref())
            .expect("validated numeric column");
        let xs = x.map(|c| frame.f64(c).expect("validated numeric column"));
        let stratum = crate::report::stratum_of(point);
        let reached = match &metric.reach {
            Some(reach) => match crate::report::tables::first_reaching(&frame, reach.get_ref()) {
                Some(row) => Some(row),
                None => {
                    read.excluded.count += 1;
                    continue;
                }
            },
            None => None,
        };
        for (row, &v) in column.iter().enumerate() {
            let matches = reached.is_none_or(|r| r == row)
                && metric.rows.as_ref().is_none_or(|rows| {
                    rows.get_ref().iter().all(|(c, want)| {
                        let have = frame.f64(c).expect("validated")[row];
                        (have - want).abs() <= 1e-9 * want.abs().max(1.0)
                    })
                });
            if !matches {
                continue;
            }
            if !v.is_finite() {
                read.dropped += 1;
                continue;
            }
            read.values.push(Value {
                stratum: stratum.clone(),
                x: xs.map_or(f64::NAN, |xs| xs[row]),
                v: metric.transform(v),
            });
        }
    }
    read.excluded.why = match (metric.learned(), metric.reach.is_some()) {
        (true, true) => "never learned or never reached",
        (true, false) => "never learned",
        _ => "never reached",
    };
    Ok(read)
}

/// Values grouped by stratum, strata in order of first appearance.
pub(super) fn strata(values: &[Value]) -> Vec<Vec<f64>> {
    let mut names: Vec<&str> = Vec::new();
    let mut groups: Vec<Vec<f64>> = Vec::new();
    for v in values {
        match names.iter().position(|n| *n == v.stratum) {
            Some(i) => groups[i].push(v.v),
            None => {
                names.push(&v.stratum);
                groups.push(vec![v.v]);
            }
        }
    }
    groups
}
