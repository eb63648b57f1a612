//! Reinforcement learning: Soft Actor-Critic ([`sac`]), its replay buffer, the generic training
//! loop on any [`crate::env::Env`] ([`train`]), the controllers that drive an environment
//! outside training and their one loop ([`controller`]), the paper's gait reward (eq. 12, [`reward`]) and
//! a small test task ([`point_mass`]).

pub mod checkpoint;
pub mod controller;
pub mod point_mass;
pub mod replay;
pub mod reward;
pub mod sac;
pub mod train;

#[cfg(test)]
mod tests;
