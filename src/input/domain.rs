//! The domain of every number a spec can hold, declared where the key is defined and checked
//! on the spec's TOML before anything deserialises it, so that each error names the key, its
//! line and column, what was expected and what was found:
//! `experiments/x.toml:12:40: stage.mbrl.env.reward.v_ref: expected a finite number > 0, found 0`.
//!
//! A stage kind lists its numeric keys as [`Keys`] groups (a prefix and the keys under it;
//! groups such as the reward's or SAC's are declared once beside their config type and shared
//! by every kind that embeds them). `tests/spec_domains.rs` walks every declared key of every
//! kind with bad values, and fails on a numeric field of a resolved config that no group
//! declares, so a new key cannot land without its domain.

use std::ops::Range;

use toml::de::DeValue;
use toml::Spanned;

use super::Source;
use crate::error::InputError;

/// What values a numeric key accepts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Domain {
    /// A finite number between `min` and `max` (each bound inclusive unless open; an infinite
    /// bound is no bound). TOML integers are numbers too.
    Real {
        min: f64,
        min_open: bool,
        max: f64,
        max_open: bool,
    },
    /// A whole number from `min` to `max`; `zero`, when `min` is 0, says what 0 means (e.g.
    /// "never"), as the error message and the docs show it.
    Whole {
        min: u64,
        max: u64,
        zero: Option<&'static str>,
    },
    /// Not a spec's to set: the value comes from elsewhere (`why`, e.g. the robot file).
    Derived(&'static str),
}

/// The largest count a spec may ask for where nothing smaller is known to be needed: a guard
/// against a typo becoming a run that never ends (not a paper number).
pub const MANY: u64 = 1_000_000_000;

/// One numeric key under a group's prefix: a dotted path (`reward.v_ref`); `[]` at its end
/// means every element of an array (`hold[]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Key {
    pub path: &'static str,
    pub domain: Domain,
}

/// A group of keys and the prefix they sit under in a stage's table (`""` for the table
/// itself, `"sac."` for the `sac` table).
pub type Keys = (&'static str, &'static [Key]);

impl Domain {
    /// Any finite number.
    pub const FINITE: Domain = Domain::real(f64::NEG_INFINITY, false, f64::INFINITY, false);
    /// A finite number > 0.
    pub const POSITIVE: Domain = Domain::real(0.0, true, f64::INFINITY, false);
    /// A finite number ≥ 0.
    pub const NON_NEGATIVE: Domain = Domain::real(0.0, false, f64::INFINITY, false);
    /// A number in [0, 1].
    pub const UNIT: Domain = Domain::real(0.0, false, 1.0, false);

    pub const fn real(min: f64, min_open: bool, max: f64, max_open: bool) -> Domain {
        Domain::Real {
            min,
            min_open,
            max,
            max_open,
        }
    }

    /// A whole number from 1 to `max`.
    pub const fn count(max: u64) -> Domain {
        Domain::Whole {
            min: 1,
            max,
            zero: None,
        }
    }

    /// A whole number from 0 to `max`, 0 a plain count (no special meaning).
    pub const fn whole(max: u64) -> Domain {
        Domain::Whole {
            min: 0,
            max,
            zero: None,
        }
    }

    /// A whole number from 0 to `max`, where 0 means `meaning`.
    pub const fn whole_or_zero(max: u64, meaning: &'static str) -> Domain {
        Domain::Whole {
            min: 0,
            max,
            zero: Some(meaning),
        }
    }

    /// The domain as an error message's "expected …".
    pub fn describe(&self) -> String {
        match *self {
            Domain::Real {
                min,
                min_open,
                max,
                max_open,
            } => {
                let lo = if min_open { ">" } else { ">=" };
                let hi = if max_open { "<" } else { "<=" };
                match (min.is_finite(), max.is_finite()) {
                    (false, false) => "a finite number".to_string(),
                    (true, false) => format!("a finite number {lo} {min}"),
                    (false, true) => format!("a finite number {hi} {max}"),
                    (true, true) => format!(
                        "a number in {}{min}, {max}{}",
                        if min_open { "(" } else { "[" },
                        if max_open { ")" } else { "]" }
                    ),
                }
            }
            Domain::Derived(why) => format!("no value here ({why})"),
            Domain::Whole { min, max, zero } => {
                let range = format!("a whole number from {min} to {max}");
                match zero {
                    Some(meaning) => format!("{range} (0: {meaning})"),
                    None => range,
                }
            }
        }
    }

    /// Whether a TOML number (its value, and whether it was written as an integer) lies in
    /// the domain.
    pub fn admits(&self, value: f64, integer: bool) -> bool {
        match *self {
            Domain::Real {
                min,
                min_open,
                max,
                max_open,
            } => {
                value.is_finite()
                    && if min_open { value > min } else { value >= min }
                    && if max_open { value < max } else { value <= max }
            }
            Domain::Whole { min, max, .. } => integer && value >= min as f64 && value <= max as f64,
            Domain::Derived(_) => false,
        }
    }
}

/// A TOML value as a number: (value, written as an integer), or `None` when it is no number
/// (its type is then the deserialiser's to report).
fn number(value: &DeValue<'_>) -> Option<(f64, bool, String)> {
    match value {
        DeValue::Integer(i) => {
            let text = i.as_str().to_string();
            let v = i64::from_str_radix(i.as_str(), i.radix())
                .map(|v| v as f64)
                .unwrap_or(if text.starts_with('-') {
                    f64::NEG_INFINITY
                } else {
                    f64::INFINITY
                });
            Some((v, true, text))
        }
        DeValue::Float(f) => {
            let text = f.as_str().to_string();
            let v = text.replace('_', "").parse::<f64>().unwrap_or(f64::NAN);
            Some((v, false, text))
        }
        _ => None,
    }
}

/// Checks every key of `groups` that `table` (a stage's table, `kind` removed) holds; `stage`
/// names the stage in messages (`stage.<name>.<key>`).
pub fn check(
    src: &Source,
    stage: &str,
    table: &Spanned<DeValue<'_>>,
    groups: &[Keys],
) -> Result<(), InputError> {
    for (prefix, keys) in groups {
        for key in keys.iter() {
            let path = format!("{prefix}{}", key.path);
            let (path, each) = match path.strip_suffix("[]") {
                Some(p) => (p.to_string(), true),
                None => (path, false),
            };
            let Some(value) = lookup(table, &path) else {
                continue;
            };
            let values: Vec<&Spanned<DeValue<'_>>> = match (each, value.get_ref()) {
                (true, DeValue::Array(items)) => items.iter().collect(),
                (true, _) => continue,
                (false, _) => vec![value],
            };
            for v in values {
                check_value(
                    src,
                    &format!("stage.{stage}.{path}"),
                    v.span(),
                    v.get_ref(),
                    key,
                )?;
            }
        }
    }
    Ok(())
}

fn check_value(
    src: &Source,
    name: &str,
    span: Range<usize>,
    value: &DeValue<'_>,
    key: &Key,
) -> Result<(), InputError> {
    let Some((v, integer, text)) = number(value) else {
        return Ok(());
    };
    if key.domain.admits(v, integer) {
        return Ok(());
    }
    Err(src.error(
        Some(span),
        format!("{name}: expected {}, found {text}", key.domain.describe()),
    ))
}

/// The value at dotted `path` inside `table`, if every table on the way and the leaf exist.
fn lookup<'a, 'i>(table: &'a Spanned<DeValue<'i>>, path: &str) -> Option<&'a Spanned<DeValue<'i>>> {
    let mut at = table;
    for part in path.split('.') {
        let DeValue::Table(t) = at.get_ref() else {
            return None;
        };
        at = t.get(part)?;
    }
    Some(at)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn domains_describe_and_admit_what_they_say() {
        assert_eq!(Domain::POSITIVE.describe(), "a finite number > 0");
        assert_eq!(Domain::UNIT.describe(), "a number in [0, 1]");
        assert_eq!(
            Domain::whole_or_zero(9, "never").describe(),
            "a whole number from 0 to 9 (0: never)"
        );
        for (v, ok) in [
            (f64::NAN, false),
            (f64::INFINITY, false),
            (0.0, false),
            (1e300, true),
        ] {
            assert_eq!(Domain::POSITIVE.admits(v, false), ok, "{v}");
        }
        assert!(Domain::count(3).admits(3.0, true));
        assert!(
            !Domain::count(3).admits(3.0, false),
            "a float is no whole number"
        );
        assert!(!Domain::count(3).admits(4.0, true));
        assert!(Domain::real(0.0, false, 1.0, true).admits(0.0, false));
        assert!(!Domain::real(0.0, false, 1.0, true).admits(1.0, false));
    }
}
