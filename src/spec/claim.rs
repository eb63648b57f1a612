//! `[[claim]]`: a statement of the paper, where it is, what it says in numbers, and the checks
//! that decide on the run's own artifacts whether it holds (evaluated by `report::claims`).
//!
//! ```toml
//! [[claim]]
//! id = "pt_faster_than_mfrl"
//! says = "MBRL+PT outperformed MFRL in terms of walking speed"
//! at = "§5.2, Table comp_benchmark"
//! paper = "0.26 vs 0.003 m/s (means)"
//! [[claim.check]]
//! test = "greater"
//! a = { stage = "eval_pt", column = "speed_m_s" }
//! b = { stage = "eval_mfrl", column = "speed_m_s" }
//! ```

use std::collections::BTreeMap;

use serde::Deserialize;
use toml::Spanned;

use crate::input::value::Name;

/// A `[[claim]]`, checked: its checks are complete for their tests (see [`Check`]).
#[derive(Debug, Clone)]
pub struct ClaimSpec {
    pub id: Name,
    /// The paper's words, quoted short.
    pub says: String,
    /// Where in the paper (section, figure or table).
    pub at: String,
    /// The paper's figure as it prints it.
    pub paper: String,
    /// Why the run cannot decide this claim (e.g. a metric defined differently); the checks,
    /// if any, are still shown.
    pub not_comparable: Option<String>,
    pub checks: Vec<CheckSpec>,
}

/// A `[[claim]]` as written; `spec::outputs` turns it into a [`ClaimSpec`].
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawClaim {
    pub id: Name,
    pub says: String,
    pub at: String,
    pub paper: String,
    pub not_comparable: Option<String>,
    #[serde(default, rename = "check")]
    pub checks: Vec<RawCheck>,
}

/// The tests a check can make. Each decides `holds`, `fails` or `inconclusive` (the direction
/// holds but the 95 % interval does not exclude the other side).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Test {
    /// `a`'s statistic within `tolerance` (absolute) or `rel_tolerance` of `expected`.
    Value,
    /// `a` and `b` within `tolerance` of each other (or `rel_tolerance` × |b|).
    Close,
    /// `a` > `b` (difference of the statistics, bootstrap interval above 0).
    Greater,
    /// `a` < `b`.
    Less,
    /// `a` > `threshold`.
    Above,
    /// `a` < `threshold`.
    Below,
    /// The mean of `a` at each value of column `x` rises (each step ≥ −`tolerance`).
    Increasing,
    /// ... falls (each step ≤ `tolerance`).
    Decreasing,
    /// ... stays within a band of width `tolerance` over `x_range`.
    Flat,
}

impl Test {
    pub fn as_str(self) -> &'static str {
        match self {
            Test::Value => "value",
            Test::Close => "close",
            Test::Greater => "greater",
            Test::Less => "less",
            Test::Above => "above",
            Test::Below => "below",
            Test::Increasing => "increasing",
            Test::Decreasing => "decreasing",
            Test::Flat => "flat",
        }
    }

    pub fn is_trend(self) -> bool {
        matches!(self, Test::Increasing | Test::Decreasing | Test::Flat)
    }

    pub fn needs_b(self) -> bool {
        matches!(self, Test::Close | Test::Greater | Test::Less)
    }
}

/// One check of a claim: a test on the metric `a`, with what that test needs and nothing
/// else (the spec's fields are sorted into [`Check`] when it loads).
#[derive(Debug, Clone)]
pub struct CheckSpec {
    /// What this part of the claim is ("at 1 s", "stability"); shown when a claim holds in part.
    pub part: Option<String>,
    /// `false`: the check is evaluated and shown beside the others (another reading of the
    /// paper, for example) but does not enter the verdict. Default `true`.
    pub decides: bool,
    pub a: MetricSpec,
    pub test: Check,
    /// For speeds: below this (m/s) an agent stands. When both groups stand (order and close
    /// tests) or `a` does (value and threshold tests), the check cannot tell methods apart and
    /// is not comparable (e.g. a reality gap between two agents that do not walk).
    pub moving: Option<f64>,
}

impl CheckSpec {
    /// The group `a` is compared with, for the tests between two groups.
    pub fn b(&self) -> Option<&MetricSpec> {
        match &self.test {
            Check::Close { b, .. } | Check::Greater { b } | Check::Less { b } => Some(b),
            _ => None,
        }
    }

    /// The column a trend runs along, for the trend tests.
    pub fn x(&self) -> Option<&Spanned<String>> {
        match &self.test {
            Check::Trend { x, .. } => Some(x),
            _ => None,
        }
    }
}

/// A test with the numbers it needs.
#[derive(Debug, Clone)]
pub enum Check {
    /// `a`'s statistic within the tolerance of `expected`.
    Value { expected: f64, tolerance: Tolerance },
    /// `a` and `b` within the tolerance of each other (relative to |b|).
    Close { b: MetricSpec, tolerance: Tolerance },
    /// `a` > `b` (difference of the statistics, bootstrap interval above 0).
    Greater { b: MetricSpec },
    /// `a` < `b`.
    Less { b: MetricSpec },
    /// `a` > `threshold`.
    Above { threshold: f64 },
    /// `a` < `threshold`.
    Below { threshold: f64 },
    /// The mean of `a` at each value of column `x` (within `x_range`, inclusive; default
    /// all): rises (`Test::Increasing`, each step ≥ −`tolerance`), falls (each step ≤
    /// `tolerance`) or stays within a band of width `tolerance` (`Test::Flat`).
    Trend {
        test: Test,
        x: Spanned<String>,
        tolerance: f64,
        x_range: Option<[f64; 2]>,
    },
}

impl Check {
    /// Which test this is.
    pub fn kind(&self) -> Test {
        match self {
            Check::Value { .. } => Test::Value,
            Check::Close { .. } => Test::Close,
            Check::Greater { .. } => Test::Greater,
            Check::Less { .. } => Test::Less,
            Check::Above { .. } => Test::Above,
            Check::Below { .. } => Test::Below,
            Check::Trend { test, .. } => *test,
        }
    }
}

/// A band's half-width: absolute, or relative to the size of what it is compared with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Tolerance {
    Absolute(f64),
    Relative(f64),
}

impl Tolerance {
    /// The half-width around `reference`.
    pub fn around(self, reference: f64) -> f64 {
        match self {
            Tolerance::Absolute(t) => t,
            Tolerance::Relative(r) => r * reference.abs(),
        }
    }
}

/// A `[[claim.check]]` as written: the fields of every test.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawCheck {
    pub part: Option<String>,
    #[serde(default = "deciding")]
    pub decides: bool,
    pub test: Spanned<Test>,
    pub a: MetricSpec,
    pub b: Option<Spanned<MetricSpec>>,
    pub expected: Option<Spanned<f64>>,
    pub tolerance: Option<Spanned<f64>>,
    pub rel_tolerance: Option<Spanned<f64>>,
    pub threshold: Option<Spanned<f64>>,
    pub x: Option<Spanned<String>>,
    pub x_range: Option<Spanned<[f64; 2]>>,
    pub moving: Option<Spanned<f64>>,
}

fn deciding() -> bool {
    true
}

/// A set of numbers from the run: column `column` of stage `stage`'s table `file` (default
/// `table`), over the grid points matching `only`, the rows matching `rows` (column = value),
/// one value per distinct computation and row, times `scale` plus `offset`; `stat` of them is
/// what a test compares.
///
/// Two guards leave computations out, counted and named in the verdict (what it rests on):
/// `learned` keeps only the `train` agents whose returns rose (a plateau reached from a flat
/// start is "never learned", see `report::claims::rose`); `reach` takes, per computation, the
/// first row where a column reaches a value (the time to a speed), a computation that never
/// does counting as "never reached".
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MetricSpec {
    pub stage: Spanned<String>,
    pub file: Option<Spanned<String>>,
    pub column: Spanned<String>,
    pub only: Option<Spanned<BTreeMap<String, String>>>,
    pub rows: Option<Spanned<BTreeMap<String, f64>>>,
    #[serde(default)]
    pub stat: Stat,
    pub learned: Option<Spanned<bool>>,
    pub reach: Option<Spanned<Reach>>,
    pub scale: Option<Spanned<f64>>,
    pub offset: Option<Spanned<f64>>,
}

impl MetricSpec {
    /// Whether only agents that learned count.
    pub fn learned(&self) -> bool {
        self.learned.as_ref().is_some_and(|l| *l.get_ref())
    }

    /// `v · scale + offset`.
    pub fn transform(&self, v: f64) -> f64 {
        let scale = self.scale.as_ref().map_or(1.0, |s| *s.get_ref());
        let offset = self.offset.as_ref().map_or(0.0, |o| *o.get_ref());
        v.mul_add(scale, offset)
    }
}

/// The first row of a table where a column reaches a value (a summary row's `reach`, a
/// metric's).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Reach {
    pub column: String,
    pub at_least: f64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stat {
    /// The mean, with its stratified bootstrap interval.
    #[default]
    Mean,
    /// The largest value (the best agent); a point, no interval.
    Max,
    /// The smallest value; a point, no interval.
    Min,
}
