//! Leaf layer: where user input came from, so that every error can name `file:line:col`
//! ([`Source`], [`did_you_mean`]), and the validated scalar types specs and robot files are
//! deserialised into ([`value`]). Imports nothing of softq but [`crate::error`].

pub mod domain;
mod source;
pub mod value;

pub use source::{did_you_mean, Source, SET_TABLE};
