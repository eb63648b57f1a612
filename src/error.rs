//! Error types: user mistakes ([`InputError`], exit code 2) apart from failures of a stage or of
//! the machine (exit code 1). Exit codes are mapped only in `main`.

use std::fmt;
use std::path::{Path, PathBuf};

/// Where in the user's input something went wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Place {
    /// A position in a file (1-based line and column).
    File {
        path: PathBuf,
        line: usize,
        col: usize,
    },
    /// A file as a whole (no position, e.g. a missing or corrupt artifact).
    Path(PathBuf),
    /// A command-line argument such as `--set stage.gait.periods=3` (1-based column in it).
    Arg { arg: String, col: usize },
}

impl fmt::Display for Place {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Place::File { path, line, col } => write!(f, "{}:{line}:{col}", path.display()),
            Place::Path(path) => write!(f, "{}", path.display()),
            Place::Arg { arg, col } => write!(f, "--set {arg}:{col}"),
        }
    }
}

/// A mistake in what the user gave us: a spec, a robot file, a flag, a results folder.
/// Displayed as one line, `place: what was wrong, what was expected`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InputError {
    pub place: Option<Place>,
    pub message: String,
}

impl InputError {
    pub fn new(place: Option<Place>, message: impl Into<String>) -> Self {
        InputError {
            place,
            message: message.into(),
        }
    }
    pub fn at_path(path: &Path, message: impl Into<String>) -> Self {
        Self::new(Some(Place::Path(path.to_path_buf())), message)
    }
    pub fn bare(message: impl Into<String>) -> Self {
        Self::new(None, message)
    }
}

impl fmt::Display for InputError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.place {
            Some(place) => write!(f, "{place}: {}", self.message),
            None => write!(f, "{}", self.message),
        }
    }
}

impl std::error::Error for InputError {}

/// Every error softq returns. Each variant's message is its own; causes hang off
/// [`std::error::Error::source`], and [`Error::chain`] joins them into the one line users see.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Bad input: exit code 2, nothing written.
    #[error(transparent)]
    Input(#[from] InputError),
    /// A stage's computation failed (a NaN, a diverging loss, inputs that do not fit): exit
    /// code 1. Stages say what went wrong; the runner wraps it in [`Error::Stage`] with the name.
    #[error("{0}")]
    Failed(String),
    /// Which stage failed, with why as the source.
    #[error("stage {stage} failed")]
    Stage {
        stage: String,
        #[source]
        source: Box<Error>,
    },
    /// Several stages failed under `--keep-going`.
    #[error("{count} stage(s) failed; first: {first}")]
    Stages { count: usize, first: String },
    #[error("{context}")]
    Io {
        context: String,
        #[source]
        source: std::io::Error,
    },
}

impl Error {
    pub fn io(context: impl Into<String>, source: std::io::Error) -> Self {
        Error::Io {
            context: context.into(),
            source,
        }
    }
    pub fn failed(message: impl Into<String>) -> Self {
        Error::Failed(message.into())
    }
    /// The process exit code `main` uses for this error.
    pub fn exit_code(&self) -> i32 {
        match self {
            Error::Input(_) => 2,
            _ => 1,
        }
    }
    /// The error and its causes on one line: `stage train 1a2b… failed: reading x: not found`.
    pub fn chain(&self) -> String {
        let mut text = self.to_string();
        let mut cause = std::error::Error::source(self);
        while let Some(c) = cause {
            text.push_str(": ");
            text.push_str(&c.to_string());
            cause = c.source();
        }
        text
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// `std::io` results with a context line.
pub trait IoContext<T> {
    fn ctx(self, context: impl FnOnce() -> String) -> Result<T>;
}

impl<T> IoContext<T> for std::io::Result<T> {
    fn ctx(self, context: impl FnOnce() -> String) -> Result<T> {
        self.map_err(|e| Error::io(context(), e))
    }
}
