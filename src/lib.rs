//! softq: a deterministic harness that reproduces "Optimal Gait Control for a Tendon-driven Soft
//! Quadruped Robot by Model-based Reinforcement Learning" (Niu, Tan, Feng).
//!
//! The pipeline reads top to bottom in the module tree:
//! [`spec`] (TOML experiments) → [`plan`] (stage DAG with content hashes) → [`runner`] (cached,
//! parallel execution) → stages ([`gait`], [`kinematics`], later `sim`, `surrogate`, `rl`) →
//! [`report`] (tables, figures, REPORT.md).

pub mod bench;
pub mod cli;
pub mod env;
pub mod error;
pub mod gait;
pub mod kinematics;
pub mod metrics;
pub mod nn;
pub mod plan;
pub mod report;
pub mod rl;
pub mod rng;
pub mod robot;
pub mod runner;
pub mod sim;
pub mod spec;
pub mod stage;
pub mod surrogate;
pub mod tensor;

pub use error::{Error, InputError, Result};
