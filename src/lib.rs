//! softq: a deterministic harness that reproduces "Optimal Gait Control for a Tendon-driven Soft
//! Quadruped Robot by Model-based Reinforcement Learning" (Niu, Tan, Feng).
//!
//! The pipeline reads top to bottom in the module tree:
//! [`spec`] (TOML experiments) → [`plan`] (stage DAG with content hashes) → [`runner`] (cached,
//! parallel execution) → [`stage`] (one file per stage kind) calling the domain modules
//! ([`sim`], [`surrogate`], [`rl`], ...) → [`report`] (tables, figures, REPORT.md).
//!
//! The modules form three layers; a module imports only its own layer and those below
//! (`tests/layers.rs` checks it):
//! 0. leaf — [`error`], [`rng`], [`artifact`] (tables, atomic writes, hashes, manifests),
//!    [`input`] (source positions for errors, validated values);
//! 1. domain — [`tensor`], [`nn`], [`gait`], [`kinematics`], [`robot`], [`env`], [`metrics`],
//!    [`stats`], [`sim`], [`real`] (sensors and the Kalman filter of the physical robot), [`surrogate`],
//!    [`rl`];
//! 2. orchestration — [`spec`], [`plan`], [`runner`], [`stage`], [`report`], [`bench`], [`cli`].

pub mod artifact;
pub mod bench;
pub mod cli;
pub mod env;
pub mod error;
pub mod gait;
pub mod input;
pub mod kinematics;
pub mod metrics;
pub mod nn;
pub mod plan;
pub mod real;
pub mod report;
pub mod rl;
pub mod rng;
pub mod robot;
pub mod runner;
pub mod sim;
pub mod spec;
pub mod stage;
pub mod stats;
pub mod surrogate;
pub mod tensor;

pub use error::{Error, InputError, Result};
