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
//!
//! What a verdict rests on is said with it: a metric's guards (`learned`, `reach`, see
//! [`read`]) leave agents out and are counted ("on 4 of 9 agents (5 never learned)"), a side
//! they empty decides the check ([`guarded_out`]); a maximum that favours the claim is "the
//! best of n" ([`basis_of`]); agents that stand on both sides of a check with `moving` are
//! not comparable ([`stands`]).

mod read;
mod render;
use read::{metric_values, strata, Read, Value};
pub use read::{rose, Excluded};
pub use render::{detail_markdown, frame};

use std::collections::BTreeMap;
use std::fmt::Write as _;

use crate::artifact::{Frame, Values};
use crate::error::Result;
use crate::plan::{ExperimentPlan, Plan};
use crate::runner::Store;
use crate::spec::{Check, CheckSpec, ClaimSpec, Experiment, Stat, Test};
use crate::stats::{self, Estimate};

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
    /// The agents compared do not move (slower than the check's `moving` speed on both
    /// sides): a difference between them says nothing about the methods.
    Stands,
}

impl CheckOutcome {
    pub fn as_str(self) -> &'static str {
        match self {
            CheckOutcome::Holds => "holds",
            CheckOutcome::Fails => "fails",
            CheckOutcome::Inconclusive => "inconclusive",
            CheckOutcome::OneRun => "holds on one run (no interval)",
            CheckOutcome::NoData => "no data",
            CheckOutcome::Stands => "not comparable (the agents stand)",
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
    /// Computations a guard left out (`learned`, `reach`).
    pub excluded: Excluded,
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
    /// What the outcome rests on, when it is not every agent's mean: "best of 9",
    /// "4 of 9 agents (5 never learned)".
    pub basis: Vec<String>,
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
    /// The verdict with what it rests on when that is not every agent's mean (the deciding
    /// checks' maxima and guards): "**reproduced** (on the best of 9)".
    pub fn verdict_line(&self) -> String {
        match self.rests_on() {
            basis if basis.is_empty() => self.verdict.text(),
            basis => format!("{} (on {basis})", self.verdict.text()),
        }
    }

    /// What the verdict rests on when it is not every agent's mean ("the best of 9; 4 of 9
    /// agents (5 never learned)"), empty otherwise and for a claim not comparable. No commas:
    /// `claims.csv` carries it as a cell.
    pub fn rests_on(&self) -> String {
        if matches!(self.verdict, Verdict::NotComparable(_)) {
            return String::new();
        }
        let mut basis: Vec<&str> = Vec::new();
        for c in self.checks.iter().filter(|c| c.decides) {
            for b in &c.basis {
                if !basis.contains(&b.as_str()) {
                    basis.push(b);
                }
            }
        }
        basis.join("; ")
    }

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
    let (holds, fails, open, one, none, stands) = (
        with(CheckOutcome::Holds),
        with(CheckOutcome::Fails),
        with(CheckOutcome::Inconclusive),
        with(CheckOutcome::OneRun),
        with(CheckOutcome::NoData),
        with(CheckOutcome::Stands),
    );
    if holds.len() == checks.len() {
        return Verdict::Reproduced;
    }
    if !stands.is_empty() && stands.len() + none.len() == checks.len() {
        let why: Vec<String> = checks
            .iter()
            .filter(|c| c.outcome == CheckOutcome::Stands)
            .map(|c| format!("{}: {}", c.part, c.ours))
            .collect();
        return Verdict::NotComparable(format!(
            "the agents compared do not walk, on either side ({})",
            why.join("; ")
        ));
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
        (&stands, "not comparable (the agents stand)"),
    ] {
        if !list.is_empty() {
            why.push(format!("{} {what}", list.join(", ")));
        }
    }
    Verdict::Partly(why.join("; "))
}

fn group(read: &Read, stat: Stat, rng: &mut crate::rng::Stream) -> Option<Group> {
    let strata = strata(&read.values);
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
        dropped: read.dropped,
        single_run: read.seeded && strata.iter().all(|s| s.len() == 1),
        excluded: read.excluded,
    })
}

/// Which group of a check a metric is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    A,
    B,
}

/// What a group's number rests on when it is not every agent's mean: a maximum where the
/// claim favours large values (`a` above, within a band, or `b` as the bar `a` must stay
/// under) is one agent, the best of n; a maximum `a` must stay below speaks for all of them
/// and needs no word (likewise minima, mirrored).
fn basis_of(g: &Group, stat: Stat, test: Test, side: Side) -> Vec<String> {
    use Test::*;
    let mut out = Vec::new();
    let one_agent = match (stat, side) {
        (Stat::Max, Side::A) => matches!(test, Greater | Above | Value | Close),
        (Stat::Max, Side::B) => matches!(test, Less | Close),
        (Stat::Min, Side::A) => matches!(test, Less | Below | Value | Close),
        (Stat::Min, Side::B) => matches!(test, Greater | Close),
        (Stat::Mean, _) => false,
    };
    if one_agent {
        let what = if stat == Stat::Max { "best" } else { "lowest" };
        out.push(format!("the {what} of {}", g.n));
    }
    let e = g.excluded;
    if e.count > 0 {
        out.push(format!(
            "{} of {} ({} {})",
            e.of - e.count,
            agents(e.of),
            e.count,
            e.why
        ));
    }
    out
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
    let e = g.excluded;
    let left = if e.count > 0 {
        format!("; {} {}", e.count, e.why)
    } else {
        String::new()
    };
    format!("{what}{} (n = {}{left})", estimate_text(&g.est), g.n)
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
    let a_read = metric_values(exp, eplan, plan, store, &check.a, x)?;
    let b_read = match check.b() {
        Some(b) => Some(metric_values(exp, eplan, plan, store, b, x)?),
        None => None,
    };
    let a = group(&a_read, check.a.stat, rng);
    let b = match (&b_read, check.b()) {
        (Some(read), Some(spec)) => group(read, spec.stat, rng),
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
        basis: Vec::new(),
    };
    if let Some(g) = &a {
        result
            .basis
            .extend(basis_of(g, check.a.stat, test, Side::A));
    }
    if let (Some(g), Some(spec)) = (&b, check.b()) {
        result.basis.extend(basis_of(g, spec.stat, test, Side::B));
    }
    match &check.test {
        Check::Value { .. } | Check::Above { .. } | Check::Below { .. } => {
            if let Some(a) = &a {
                decide_on_one_group(check, a, &mut result);
            }
        }
        Check::Close { .. } | Check::Greater { .. } | Check::Less { .. } => {
            if let (Some(ga), Some(gb), Some(br)) = (&a, &b, &b_read) {
                decide_between_groups(
                    check,
                    (ga, &a_read.values),
                    (gb, &br.values),
                    rng,
                    &mut result,
                );
            }
        }
        Check::Trend {
            test,
            tolerance,
            x_range,
            ..
        } => decide_trend((*test, *tolerance, *x_range), &a_read.values, &mut result),
    }
    let b_excluded = b_read.as_ref().map(|r| r.excluded);
    guarded_out(check, a_read.excluded, b_excluded, &mut result);
    if let Some(speed) = check.moving {
        stands(check, speed, &mut result);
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

/// A side whose every computation a guard left out: `a` never learned (or never reached
/// the value) fails; `b` never did while `a` did: `a` comes first (`less` holds, as for the
/// time to a speed or the episodes to convergence), is not above it (`greater` fails), is not
/// close to it.
fn guarded_out(check: &CheckSpec, a: Excluded, b: Option<Excluded>, result: &mut CheckResult) {
    let all_out = |e: Excluded| e.count > 0 && e.count == e.of;
    if all_out(a) {
        result.outcome = CheckOutcome::Fails;
        result.ours = format!("none of {}: {}", agents(a.of), a.why);
        result.basis.clear();
        return;
    }
    let (Some(b), Some(ga)) = (b, &result.a) else {
        return;
    };
    if !all_out(b) {
        return;
    }
    result.outcome = match check.test {
        Check::Less { .. } => CheckOutcome::Holds,
        _ => CheckOutcome::Fails,
    };
    result.ours = format!(
        "{} vs none of {} ({})",
        group_text(ga, check.a.stat),
        agents(b.of),
        b.why
    );
}

/// "1 agent", "9 agents".
fn agents(n: usize) -> String {
    format!("{n} agent{}", if n == 1 { "" } else { "s" })
}

/// The `moving` rule: a check between agents that stand (both groups' values below the
/// speed; for a test on one group, `a`'s) is not comparable, whatever it found.
fn stands(check: &CheckSpec, speed: f64, result: &mut CheckResult) {
    let slow = |g: &Option<Group>| g.as_ref().is_some_and(|g| g.est.point.abs() < speed);
    let both = match check.test {
        Check::Close { .. } | Check::Greater { .. } | Check::Less { .. } => {
            slow(&result.a) && slow(&result.b)
        }
        _ => slow(&result.a),
    };
    if both {
        result.outcome = CheckOutcome::Stands;
        result.ours = format!("{}, all below {} m/s", result.ours, super::sig3(speed));
    }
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
mod tests;
