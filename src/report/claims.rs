//! The paper's claims (`[[claim]]` in a spec) decided on the run's own artifacts.
//!
//! Each check gives `holds`, `fails` or `inconclusive`; a claim is **reproduced** when every
//! check holds, **not reproduced** when none holds and none is inconclusive, **partly** otherwise
//! (naming the parts), and **not comparable** when the spec says why the run cannot decide it.
//! Order tests decide on the stratified bootstrap interval of the difference of the two groups'
//! means (holds: the interval excludes 0 on the claimed side; inconclusive: only the point
//! estimate does); value, close and threshold tests alike (holds: the whole interval lies in
//! the claimed band or side; inconclusive: only the point estimate does); trend tests on the
//! per-x means (no interval). A check without finite values never makes a claim "partly"
//! reproduced: when nothing else holds, even in direction, the claim is not reproduced.

mod render;
pub use render::{detail_markdown, frame};

use std::collections::BTreeMap;
use std::fmt::Write as _;

use crate::artifact::{Frame, Values};
use crate::error::Result;
use crate::plan::{ExperimentPlan, Plan};
use crate::runner::Store;
use crate::spec::{Check, CheckSpec, ClaimSpec, Experiment, MetricSpec, Stat, Test};
use crate::stats::{self, Estimate};

/// One value of a metric: its stratum (grid point without the seed), x (trend tests) and value.
struct Value {
    stratum: String,
    x: f64,
    v: f64,
}

/// The values of `metric` over the selected grid points, one per distinct stage computation
/// and matching row; non-finite values are dropped and counted.
fn metric_values(
    exp: &Experiment,
    eplan: &ExperimentPlan,
    plan: &Plan,
    store: &Store,
    metric: &MetricSpec,
    x: Option<&str>,
) -> Result<(Vec<Value>, usize, bool)> {
    let stage = metric.stage.get_ref();
    let mut seeded = false;
    let file = metric
        .file
        .as_ref()
        .map_or("table", |f| f.get_ref().as_str());
    let mut seen: Vec<&str> = Vec::new();
    let mut out = Vec::new();
    let mut dropped = 0;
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
        seeded |= node.seeded(plan);
        let frame = Frame::read_parquet(&store.dir_of(node).join(format!("{file}.parquet")))?;
        let column = frame
            .f64(metric.column.get_ref())
            .expect("validated numeric column");
        let xs = x.map(|c| frame.f64(c).expect("validated numeric column"));
        let stratum = super::stratum_of(point);
        for (row, &v) in column.iter().enumerate() {
            let matches = metric.rows.as_ref().is_none_or(|rows| {
                rows.get_ref().iter().all(|(c, want)| {
                    let have = frame.f64(c).expect("validated")[row];
                    (have - want).abs() <= 1e-9 * want.abs().max(1.0)
                })
            });
            if !matches {
                continue;
            }
            if !v.is_finite() {
                dropped += 1;
                continue;
            }
            out.push(Value {
                stratum: stratum.clone(),
                x: xs.map_or(f64::NAN, |xs| xs[row]),
                v,
            });
        }
    }
    Ok((out, dropped, seeded))
}

/// Values grouped by stratum, strata in order of first appearance.
fn strata(values: &[Value]) -> Vec<Vec<f64>> {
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

/// A check's outcome.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CheckOutcome {
    Holds,
    Fails,
    /// The direction holds, the 95 % interval does not exclude the other side.
    Inconclusive,
    /// It would hold, but on one run of a seeded stage: no interval to trust.
    OneRun,
    /// No finite value to decide on.
    NoData,
}

impl CheckOutcome {
    pub fn as_str(self) -> &'static str {
        match self {
            CheckOutcome::Holds => "holds",
            CheckOutcome::Fails => "fails",
            CheckOutcome::Inconclusive => "inconclusive",
            CheckOutcome::OneRun => "holds on one run (no interval)",
            CheckOutcome::NoData => "no data",
        }
    }
}

/// A statistic of one group, with the numbers a reader needs to trust it.
#[derive(Debug, Clone)]
pub struct Group {
    pub est: Estimate,
    pub n: usize,
    pub min: f64,
    pub max: f64,
    pub iqm: f64,
    pub distinct: u64,
    pub dropped: usize,
    /// One value of a seeded stage per stratum: the interval is a point, not a certainty.
    pub single_run: bool,
}

#[derive(Debug, Clone)]
pub struct CheckResult {
    pub part: String,
    /// Whether the check enters the verdict (`decides = false`: shown beside only).
    pub decides: bool,
    pub test: Test,
    pub outcome: CheckOutcome,
    pub a: Option<Group>,
    pub b: Option<Group>,
    /// a − b (order and close tests).
    pub diff: Option<Estimate>,
    /// P(a > b) (order tests with two values or more on each side).
    pub poi: Option<Estimate>,
    /// Per-x means (trend tests).
    pub trend: Vec<(f64, f64)>,
    /// Short form for the claims table.
    pub ours: String,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Verdict {
    Reproduced,
    NotReproduced,
    /// Which parts hold and which do not.
    Partly(String),
    NotComparable(String),
}

impl Verdict {
    pub fn label(&self) -> &'static str {
        match self {
            Verdict::Reproduced => "reproduced",
            Verdict::NotReproduced => "not reproduced",
            Verdict::Partly(_) => "partly",
            Verdict::NotComparable(_) => "not comparable",
        }
    }

    /// The label with its reason (`partly: ...`, `not comparable: ...`).
    pub fn text(&self) -> String {
        match self {
            Verdict::Partly(why) | Verdict::NotComparable(why) => {
                format!("**{}**: {why}", self.label())
            }
            _ => format!("**{}**", self.label()),
        }
    }
}

#[derive(Debug, Clone)]
pub struct ClaimResult {
    pub experiment: String,
    pub spec: ClaimSpec,
    pub checks: Vec<CheckResult>,
    pub verdict: Verdict,
}

impl ClaimResult {
    /// Our numbers, one clause per check.
    pub fn ours(&self) -> String {
        let parts: Vec<String> = self
            .checks
            .iter()
            .map(|c| {
                let shown = if c.decides { "" } else { " (not deciding)" };
                if self.checks.len() > 1 {
                    format!("{}{shown}: {}", c.part, c.ours)
                } else {
                    format!("{}{shown}", c.ours)
                }
            })
            .collect();
        parts.join("; ")
    }
}

/// Evaluates every claim of `exp`. All its stages must be in the store.
pub fn evaluate(
    exp: &Experiment,
    eplan: &ExperimentPlan,
    plan: &Plan,
    store: &Store,
) -> Result<Vec<ClaimResult>> {
    let mut out = Vec::new();
    for claim in &exp.claims {
        let mut checks = Vec::new();
        for (k, check) in claim.checks.iter().enumerate() {
            let mut rng = crate::rng::Stream::indexed(
                0,
                &format!("claim/{}/{}", exp.name, claim.id.0),
                k as u64,
            );
            checks.push(evaluate_check(exp, eplan, plan, store, check, &mut rng)?);
        }
        let verdict = match &claim.not_comparable {
            Some(why) => Verdict::NotComparable(why.trim().to_string()),
            None => verdict_of(&checks),
        };
        out.push(ClaimResult {
            experiment: exp.name.clone(),
            spec: claim.clone(),
            checks,
            verdict,
        });
    }
    Ok(out)
}

/// A value or close test: holds when the whole interval lies in [lo, hi], inconclusive when
/// only the point estimate does (the rule of every test), fails otherwise.
fn band_outcome(e: &Estimate, lo: f64, hi: f64) -> CheckOutcome {
    if e.lo >= lo && e.hi <= hi {
        CheckOutcome::Holds
    } else if e.point >= lo && e.point <= hi {
        CheckOutcome::Inconclusive
    } else {
        CheckOutcome::Fails
    }
}

/// The verdict of a claim's deciding checks (those with `decides = false` are left out).
fn verdict_of(all: &[CheckResult]) -> Verdict {
    let checks: Vec<&CheckResult> = all.iter().filter(|c| c.decides).collect();
    if checks.is_empty() {
        return Verdict::NotComparable("none of its checks decides".to_string());
    }
    let with = |o: CheckOutcome| -> Vec<&str> {
        checks
            .iter()
            .filter(|c| c.outcome == o)
            .map(|c| c.part.as_str())
            .collect()
    };
    let (holds, fails, open, one, none) = (
        with(CheckOutcome::Holds),
        with(CheckOutcome::Fails),
        with(CheckOutcome::Inconclusive),
        with(CheckOutcome::OneRun),
        with(CheckOutcome::NoData),
    );
    if holds.len() == checks.len() {
        return Verdict::Reproduced;
    }
    if none.len() == checks.len() {
        return Verdict::NotComparable(
            "no finite value in this run (e.g. the profile's grid lacks the rows the claim reads)"
                .to_string(),
        );
    }
    // Nothing holds, even in direction: a check without data does not make the claim "partly"
    // reproduced.
    if holds.is_empty() && open.is_empty() && one.is_empty() {
        return Verdict::NotReproduced;
    }
    let mut why = Vec::new();
    for (list, what) in [
        (&holds, "holds"),
        (&open, "direction only, not significant at 95 %"),
        (&one, "holds on one run only (no interval)"),
        (&fails, "fails"),
        (&none, "no data"),
    ] {
        if !list.is_empty() {
            why.push(format!("{} {what}", list.join(", ")));
        }
    }
    Verdict::Partly(why.join("; "))
}

fn group(
    values: &[Value],
    dropped: usize,
    seeded: bool,
    stat: Stat,
    rng: &mut crate::rng::Stream,
) -> Option<Group> {
    let strata = strata(values);
    let all = stats::pooled(&strata);
    if all.is_empty() {
        return None;
    }
    let min = all.iter().copied().fold(f64::INFINITY, f64::min);
    let max = all.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let est = match stat {
        Stat::Mean => stats::bootstrap(&strata, stats::mean, stats::RESAMPLES, rng)?,
        Stat::Max => Estimate {
            point: max,
            lo: max,
            hi: max,
        },
        Stat::Min => Estimate {
            point: min,
            lo: min,
            hi: min,
        },
    };
    Some(Group {
        est,
        n: all.len(),
        min,
        max,
        iqm: stats::iqm(&all),
        distinct: stats::distinct_resamples(&strata),
        dropped,
        single_run: seeded && strata.iter().all(|s| s.len() == 1),
    })
}

/// `point [lo, hi]`, or the point alone when the interval is a point.
pub fn estimate_text(e: &Estimate) -> String {
    if e.lo == e.hi {
        super::sig3(e.point)
    } else {
        format!(
            "{} [{}, {}]",
            super::sig3(e.point),
            super::sig3(e.lo),
            super::sig3(e.hi)
        )
    }
}

fn group_text(g: &Group, stat: Stat) -> String {
    let what = match stat {
        Stat::Mean => "",
        Stat::Max => "max ",
        Stat::Min => "min ",
    };
    format!("{what}{} (n = {})", estimate_text(&g.est), g.n)
}

/// One check decided: the values of `a` (and `b`), their groups with bootstrap intervals, the
/// test by its family, then the one-run guard.
fn evaluate_check(
    exp: &Experiment,
    eplan: &ExperimentPlan,
    plan: &Plan,
    store: &Store,
    check: &CheckSpec,
    rng: &mut crate::rng::Stream,
) -> Result<CheckResult> {
    let test = check.test.kind();
    let x = check.x().map(|x| x.get_ref().as_str());
    let (a_values, a_dropped, a_seeded) = metric_values(exp, eplan, plan, store, &check.a, x)?;
    let b_values = match check.b() {
        Some(b) => Some(metric_values(exp, eplan, plan, store, b, x)?),
        None => None,
    };
    let a = group(&a_values, a_dropped, a_seeded, check.a.stat, rng);
    let b = match (&b_values, check.b()) {
        (Some((v, d, seeded)), Some(spec)) => group(v, *d, *seeded, spec.stat, rng),
        _ => None,
    };
    let mut result = CheckResult {
        part: check
            .part
            .clone()
            .unwrap_or_else(|| default_part(test).to_string()),
        decides: check.decides,
        test,
        outcome: CheckOutcome::NoData,
        a: a.clone(),
        b: b.clone(),
        diff: None,
        poi: None,
        trend: Vec::new(),
        ours: "no finite value".to_string(),
    };
    match &check.test {
        Check::Value { .. } | Check::Above { .. } | Check::Below { .. } => {
            if let Some(a) = &a {
                decide_on_one_group(check, a, &mut result);
            }
        }
        Check::Close { .. } | Check::Greater { .. } | Check::Less { .. } => {
            if let (Some(ga), Some(gb), Some((bv, _, _))) = (&a, &b, &b_values) {
                decide_between_groups(check, (ga, &a_values), (gb, bv), rng, &mut result);
            }
        }
        Check::Trend {
            test,
            tolerance,
            x_range,
            ..
        } => decide_trend((*test, *tolerance, *x_range), &a_values, &mut result),
    }
    // An interval from one run of a seeded stage is a point: nothing to be sure of.
    let one_run = [&result.a, &result.b]
        .iter()
        .any(|g| g.as_ref().is_some_and(|g| g.single_run));
    if one_run && result.outcome == CheckOutcome::Holds && !test.is_trend() {
        result.outcome = CheckOutcome::OneRun;
    }
    Ok(result)
}

/// What a check tests, when its spec gives no `part`.
fn default_part(test: Test) -> &'static str {
    match test {
        Test::Value => "value",
        Test::Close => "a ≈ b",
        Test::Greater => "a > b",
        Test::Less => "a < b",
        Test::Above => "a > threshold",
        Test::Below => "a < threshold",
        Test::Increasing => "rising trend",
        Test::Decreasing => "falling trend",
        Test::Flat => "flat trend",
    }
}

/// An order or threshold test: holds when the whole interval passes, inconclusive when only
/// the point does, fails otherwise.
fn decide(interval_ok: bool, point_ok: bool) -> CheckOutcome {
    if interval_ok {
        CheckOutcome::Holds
    } else if point_ok {
        CheckOutcome::Inconclusive
    } else {
        CheckOutcome::Fails
    }
}

/// `value`, `above`, `below`: one group against the spec's band or threshold.
fn decide_on_one_group(check: &CheckSpec, a: &Group, result: &mut CheckResult) {
    let e = a.est;
    result.outcome = match check.test {
        Check::Value {
            expected,
            tolerance,
        } => {
            let tol = tolerance.around(expected);
            band_outcome(&e, expected - tol, expected + tol)
        }
        Check::Above { threshold: t } => decide(e.lo > t, e.point > t),
        Check::Below { threshold: t } => decide(e.hi < t, e.point < t),
        _ => unreachable!("a test on one group"),
    };
    result.ours = group_text(a, check.a.stat);
}

/// `close`, `greater`, `less`: the difference a − b (a paired bootstrap of the means when both
/// are means, else the point difference), and P(a > b) when both have two runs or more.
fn decide_between_groups(
    check: &CheckSpec,
    (ga, a_values): (&Group, &[Value]),
    (gb, b_values): (&Group, &[Value]),
    rng: &mut crate::rng::Stream,
    result: &mut CheckResult,
) {
    let sa = strata(a_values);
    let sb = strata(b_values);
    let b_stat = check.b().expect("a test between two groups").stat;
    let both_mean = check.a.stat == Stat::Mean && b_stat == Stat::Mean;
    let d = if both_mean {
        stats::bootstrap_pair(&sa, &sb, stats::mean_difference, stats::RESAMPLES, rng)
            .expect("non-empty")
    } else {
        let p = ga.est.point - gb.est.point;
        Estimate {
            point: p,
            lo: p,
            hi: p,
        }
    };
    if both_mean && ga.n >= 2 && gb.n >= 2 {
        result.poi = stats::bootstrap_pair(
            &sa,
            &sb,
            stats::probability_of_improvement,
            stats::RESAMPLES,
            rng,
        );
    }
    result.outcome = match &check.test {
        Check::Greater { .. } => decide(d.lo > 0.0, d.point > 0.0),
        Check::Less { .. } => decide(d.hi < 0.0, d.point < 0.0),
        Check::Close { tolerance, .. } => {
            let tol = tolerance.around(gb.est.point);
            band_outcome(&d, -tol, tol)
        }
        _ => unreachable!("a test between two groups"),
    };
    let mut ours = format!(
        "{} vs {}",
        group_text(ga, check.a.stat),
        group_text(gb, b_stat)
    );
    if let Some(p) = &result.poi {
        write!(ours, ", P(a > b) = {}", estimate_text(p)).expect("string");
    }
    result.ours = ours;
    result.diff = Some(d);
}

/// `increasing`, `decreasing`, `flat`: the mean at each x (within `x_range`), then every step
/// within the tolerance, or the whole band within it.
fn decide_trend(
    (test, tol, x_range): (Test, f64, Option<[f64; 2]>),
    a_values: &[Value],
    result: &mut CheckResult,
) {
    let mut by_x: BTreeMap<u64, (f64, f64, usize)> = BTreeMap::new();
    for v in a_values {
        let in_range = x_range.is_none_or(|[lo, hi]| v.x >= lo && v.x <= hi);
        if in_range && v.x.is_finite() {
            let e = by_x.entry(order_key(v.x)).or_insert((v.x, 0.0, 0));
            e.1 += v.v;
            e.2 += 1;
        }
    }
    result.trend = by_x.values().map(|(x, s, n)| (*x, s / *n as f64)).collect();
    if result.trend.len() < 2 {
        return;
    }
    let steps: Vec<f64> = result.trend.windows(2).map(|w| w[1].1 - w[0].1).collect();
    let ys: Vec<f64> = result.trend.iter().map(|t| t.1).collect();
    let lo = ys.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = ys.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (first, last) = (result.trend[0], *result.trend.last().expect("≥ 2"));
    let ok = match test {
        Test::Increasing => steps.iter().all(|s| *s >= -tol),
        Test::Decreasing => steps.iter().all(|s| *s <= tol),
        _ => hi - lo <= tol,
    };
    result.outcome = if ok {
        CheckOutcome::Holds
    } else {
        CheckOutcome::Fails
    };
    result.ours = match test {
        Test::Flat => format!(
            "means {}–{} (band {}) over x = {}–{}",
            super::sig3(lo),
            super::sig3(hi),
            super::sig3(hi - lo),
            super::sig3(first.0),
            super::sig3(last.0)
        ),
        _ => {
            let rising = steps.iter().filter(|s| **s > 0.0).count();
            format!(
                "{} → {} from x = {} to {}, {rising} of {} steps rise",
                super::sig3(first.1),
                super::sig3(last.1),
                super::sig3(first.0),
                super::sig3(last.0),
                steps.len()
            )
        }
    };
}

/// A key whose unsigned order is the numeric order of finite floats.
fn order_key(x: f64) -> u64 {
    let b = x.to_bits();
    if b >> 63 == 1 {
        !b
    } else {
        b | (1 << 63)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(part: &str, outcome: CheckOutcome) -> CheckResult {
        CheckResult {
            part: part.into(),
            decides: true,
            test: Test::Greater,
            outcome,
            a: None,
            b: None,
            diff: None,
            poi: None,
            trend: Vec::new(),
            ours: String::new(),
        }
    }

    #[test]
    fn value_and_close_tests_decide_on_the_interval() {
        let e = Estimate {
            point: 0.5,
            lo: 0.3,
            hi: 0.7,
        };
        // The point in the band but not the interval: inconclusive (it was "holds").
        assert_eq!(band_outcome(&e, 0.4, 0.6), CheckOutcome::Inconclusive);
        assert_eq!(band_outcome(&e, 0.2, 0.8), CheckOutcome::Holds);
        // The interval overlaps the band, the point does not: fails (it was "inconclusive").
        assert_eq!(band_outcome(&e, 0.6, 0.9), CheckOutcome::Fails);
        assert_eq!(band_outcome(&e, 0.8, 0.9), CheckOutcome::Fails);
    }

    #[test]
    fn verdicts_follow_the_checks() {
        use CheckOutcome::*;
        assert_eq!(
            verdict_of(&[check("x", Holds), check("y", Holds)]),
            Verdict::Reproduced
        );
        assert_eq!(verdict_of(&[check("x", Fails)]), Verdict::NotReproduced);
        assert_eq!(
            verdict_of(&[check("x", Holds), check("y", Fails)]),
            Verdict::Partly("x holds; y fails".into())
        );
        assert_eq!(
            verdict_of(&[check("x", Inconclusive)]),
            Verdict::Partly("x direction only, not significant at 95 %".into())
        );
        assert!(matches!(
            verdict_of(&[check("x", NoData)]),
            Verdict::NotComparable(_)
        ));
        assert_eq!(
            verdict_of(&[check("x", OneRun), check("y", Fails)]).label(),
            "partly"
        );
        // One check fails and the other has no data: nothing holds.
        assert_eq!(
            verdict_of(&[check("x", Fails), check("y", NoData)]),
            Verdict::NotReproduced
        );
        // A check shown beside (another reading) does not move the verdict either way.
        let beside = |outcome| CheckResult {
            decides: false,
            ..check("other reading", outcome)
        };
        assert_eq!(
            verdict_of(&[check("x", Holds), beside(Fails)]),
            Verdict::Reproduced
        );
        assert_eq!(
            verdict_of(&[check("x", Fails), beside(Holds)]),
            Verdict::NotReproduced
        );
        assert!(matches!(
            verdict_of(&[beside(Holds)]),
            Verdict::NotComparable(_)
        ));
    }

    #[test]
    fn order_keys_sort_like_the_numbers() {
        let xs = [-2.5, -0.0, 0.0, 1e-300, 0.05, 1.0, 2500.0];
        for w in xs.windows(2) {
            assert!(order_key(w[0]) <= order_key(w[1]), "{w:?}");
        }
    }
}
