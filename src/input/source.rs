//! The text a spec (or robot file) was read from, with `--set` overrides appended as a virtual
//! section, so that every value, wherever it came from, has a span we can turn into a place:
//! `file:line:col` for the file, `--set key=value:col` for the command line.

use std::ops::Range;
use std::path::{Path, PathBuf};

use crate::error::{InputError, Place};

/// Name of the virtual table that carries `--set` values. Not a valid spec key, so a file that
/// uses it is rejected like any other unknown key.
pub const SET_TABLE: &str = "__set__";

pub struct Source {
    pub path: PathBuf,
    /// The file's text followed by the virtual `--set` section.
    pub text: String,
    file_len: usize,
    sets: Vec<SetArg>,
}

struct SetArg {
    /// The argument as the user typed it (`key=value`).
    arg: String,
    /// Dotted key path (before `=`).
    pub key: String,
    /// Byte range of the whole virtual line, and where the value starts inside it.
    line: Range<usize>,
    value_start: usize,
    /// Byte offset of the value inside `arg`.
    value_col: usize,
}

impl Source {
    /// Reads a file. A missing or unreadable file is an input error.
    pub fn read(path: &Path) -> Result<Source, InputError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| InputError::at_path(path, format!("cannot read file: {e}")))?;
        Ok(Source::from_text(path, text))
    }

    pub fn from_text(path: &Path, text: String) -> Source {
        let file_len = text.len();
        Source {
            path: path.to_path_buf(),
            text,
            file_len,
            sets: Vec::new(),
        }
    }

    /// The file's own text, without the virtual section.
    pub fn file_text(&self) -> &str {
        &self.text[..self.file_len]
    }

    /// Appends `--set key=value` arguments as a virtual `[__set__]` table whose keys are the
    /// argument indices. A value that is not valid TOML is taken as a bare string, so
    /// `--set stage.gait.gait=expert_trot` works without shell quoting.
    pub fn append_sets(&mut self, args: &[String]) -> Result<(), InputError> {
        if args.is_empty() {
            return Ok(());
        }
        self.text.push_str(&format!("\n[{SET_TABLE}]\n"));
        for (i, arg) in args.iter().enumerate() {
            let Some((key, value)) = arg.split_once('=') else {
                return Err(InputError::new(
                    Some(Place::Arg {
                        arg: arg.clone(),
                        col: 1,
                    }),
                    "expected `key.path=value`",
                ));
            };
            let key = key.trim();
            if key.is_empty() || key.split('.').any(str::is_empty) {
                return Err(InputError::new(
                    Some(Place::Arg {
                        arg: arg.clone(),
                        col: 1,
                    }),
                    "expected a dotted key path such as `stage.gait.periods` before `=`",
                ));
            }
            let value_trimmed = value.trim();
            let toml_value = if toml::de::DeValue::parse(value_trimmed).is_ok() {
                value_trimmed.to_string()
            } else {
                toml::Value::String(value_trimmed.to_string()).to_string()
            };
            let line_start = self.text.len();
            let prefix = format!("\"{i}\" = ");
            let value_start = line_start + prefix.len();
            self.text.push_str(&prefix);
            self.text.push_str(&toml_value);
            self.text.push('\n');
            let value_col = arg.len() - value.trim_start().len();
            self.sets.push(SetArg {
                arg: arg.clone(),
                key: key.to_string(),
                line: line_start..self.text.len(),
                value_start,
                value_col,
            });
        }
        Ok(())
    }

    /// Key path of the `i`-th `--set` argument.
    pub fn set_key(&self, i: usize) -> &str {
        &self.sets[i].key
    }

    /// The place of a byte offset.
    pub fn place(&self, offset: usize) -> Place {
        if offset <= self.file_len {
            let before = &self.text[..offset.min(self.file_len)];
            let line = before.matches('\n').count() + 1;
            let line_start = before.rfind('\n').map_or(0, |i| i + 1);
            let col = before[line_start..].chars().count() + 1;
            return Place::File {
                path: self.path.clone(),
                line,
                col,
            };
        }
        for set in &self.sets {
            if set.line.contains(&offset) {
                let col = if offset >= set.value_start {
                    set.value_col + (offset - set.value_start) + 1
                } else {
                    1
                };
                return Place::Arg {
                    arg: set.arg.clone(),
                    col,
                };
            }
        }
        Place::Path(self.path.clone())
    }

    /// An error at a span (or at the file as a whole).
    pub fn error(&self, span: Option<Range<usize>>, message: impl Into<String>) -> InputError {
        let place = match span {
            Some(span) => self.place(span.start),
            None => Place::Path(self.path.clone()),
        };
        InputError::new(Some(place), message)
    }

    /// Converts a toml parse or deserialisation error into our one-line form, with a
    /// "did you mean" for unknown keys.
    pub fn toml_error(&self, e: &toml::de::Error) -> InputError {
        self.error(e.span(), tidy_message(e.message()))
    }
}

/// One line from a toml/serde message; unknown keys get a suggestion.
fn tidy_message(message: &str) -> String {
    let one_line = message
        .trim()
        .lines()
        .map(str::trim)
        .collect::<Vec<_>>()
        .join("; ");
    if let Some(rest) = one_line.strip_prefix("unknown field `") {
        if let Some((found, tail)) = rest.split_once('`') {
            let expected: Vec<&str> = tail
                .split('`')
                .skip(1)
                .step_by(2)
                .filter(|s| !s.is_empty())
                .collect();
            let hint = did_you_mean(found, expected.iter().copied())
                .map(|s| format!(" (did you mean `{s}`?)"))
                .unwrap_or_default();
            let expected = if expected.is_empty() {
                "no keys here".to_string()
            } else {
                format!(
                    "expected one of {}",
                    expected
                        .iter()
                        .map(|s| format!("`{s}`"))
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            };
            return format!("unknown key `{found}`{hint}, {expected}");
        }
    }
    if let Some(rest) = one_line.strip_prefix("unknown variant `") {
        return format!("unknown value `{rest}");
    }
    one_line
}

/// The closest candidate within an edit distance of a third of the word (at least 1).
pub fn did_you_mean<'a>(
    found: &str,
    candidates: impl IntoIterator<Item = &'a str>,
) -> Option<&'a str> {
    let limit = (found.chars().count() / 3).max(1);
    candidates
        .into_iter()
        .map(|c| (strsim::levenshtein(found, c), c))
        .filter(|(d, _)| *d <= limit)
        .min_by_key(|(d, c)| (*d, *c))
        .map(|(_, c)| c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn places_are_one_based_lines_and_columns() {
        let s = Source::from_text(Path::new("x.toml"), "a = 1\nbb = 2\n".into());
        assert_eq!(
            s.place(0),
            Place::File {
                path: "x.toml".into(),
                line: 1,
                col: 1
            }
        );
        assert_eq!(
            s.place(11),
            Place::File {
                path: "x.toml".into(),
                line: 2,
                col: 6
            }
        );
    }

    #[test]
    fn set_values_map_back_to_their_argument() {
        let mut s = Source::from_text(Path::new("x.toml"), "a = 1\n".into());
        s.append_sets(&["stage.g.periods=-3".to_string()]).unwrap();
        let at = s.text.find("-3").unwrap();
        assert_eq!(
            s.place(at),
            Place::Arg {
                arg: "stage.g.periods=-3".into(),
                col: 17
            }
        );
    }

    #[test]
    fn suggestions_need_a_close_key() {
        assert_eq!(
            did_you_mean("perods", ["periods", "ts", "kind"]),
            Some("periods")
        );
        assert_eq!(did_you_mean("zzz", ["periods", "ts"]), None);
    }
}
