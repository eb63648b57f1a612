//! The three profiles every spec may tune: `paper` (the paper's budgets, hours), `standard`
//! (the default: every claim testable, the whole paper within about an hour on 2 cores) and
//! `quick` (CI snapshots: minutes). A profile is a table of overrides inside the spec.

use std::fmt;
use std::str::FromStr;

use crate::error::InputError;

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, clap::ValueEnum)]
pub enum Profile {
    Paper,
    #[default]
    Standard,
    Quick,
}

impl Profile {
    pub const ALL: [Profile; 3] = [Profile::Paper, Profile::Standard, Profile::Quick];

    pub fn as_str(self) -> &'static str {
        match self {
            Profile::Paper => "paper",
            Profile::Standard => "standard",
            Profile::Quick => "quick",
        }
    }
}

impl fmt::Display for Profile {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Profile {
    type Err = InputError;
    fn from_str(s: &str) -> Result<Self, InputError> {
        Profile::ALL
            .into_iter()
            .find(|p| p.as_str() == s)
            .ok_or_else(|| {
                let hint = crate::input::did_you_mean(s, Profile::ALL.map(Profile::as_str))
                    .map(|p| format!(" (did you mean `{p}`?)"))
                    .unwrap_or_default();
                InputError::bare(format!(
                    "unknown profile `{s}`{hint}, expected one of paper, standard, quick"
                ))
            })
    }
}
