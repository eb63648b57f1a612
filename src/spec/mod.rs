//! Experiment specs: the TOML format, its profiles and `--set` overrides, resolved once into
//! validated configs ([`Experiment`]). Nothing downstream re-validates.
//!
//! Resolution order, each step keeping every value's position for error messages:
//! 1. parse the file (syntax errors with line and column);
//! 2. apply the chosen profile's overrides (`[profile.quick]`), then `--set key.path=value`;
//! 3. expand `[grid]` (cartesian product, seeds included) and apply each point's values;
//! 4. deserialise every table into its raw serde struct (unknown keys rejected) and resolve it
//!    into a stage config (robot files loaded, defaults filled, ranges checked).

mod claim;
mod experiment;
mod figure;
mod grid;
mod outputs;
mod profile;

pub use claim::{Check, CheckSpec, ClaimSpec, MetricSpec, Reach, Stat, Test, Tolerance};
pub use experiment::{load, Experiment};
pub use figure::{AggregateSpec, AxisSpec, FigureSpec, LineStyle, MarkSpec, PanelSpec, SeriesSpec};
pub use grid::{GridPoint, StageInstance};
pub use outputs::{HyperRow, Layout, SummaryRow, TableKind, TableSpec};
pub use profile::Profile;
