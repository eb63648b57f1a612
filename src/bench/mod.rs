//! `softq bench ...`: performance figures measured the same way on every machine, one module
//! by what it measures — `sim` (the simulator's real-time factor and its physics-settings
//! sweep), `sac` (one SAC update against the FMA peak), `surrogate` (surrogate environment
//! steps against the simulator's), `train` (the real training loop) — and `cost`, the costs
//! `plan` prices stages with.

mod cost;
mod sac;
mod sim;
mod surrogate;
mod train;

pub use cost::*;
pub use sac::*;
pub use sim::*;
pub use surrogate::*;
pub use train::*;

use std::path::Path;
use std::time::Instant;

use serde::Serialize;

use crate::env::Env;
use crate::error::Result;
use crate::gait::{expert_trot, EXPERT_PERIOD_S};
use crate::rl::replay::Replay;
use crate::rl::sac::{Sac, SacConfig};
use crate::rng::Stream;
use crate::robot::Robot;
use crate::sim::{EnvOptions, SoftqEnv};
use crate::surrogate::model::Arch;

/// Prints a report as one JSON object.
pub(crate) fn print_json(report: &impl Serialize) -> Result<()> {
    println!(
        "{}",
        serde_json::to_string(report).expect("plain data serialises")
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{sac_update_ms, BENCH_SAC_DIMS};
    use crate::nn::actor_critic::Widths;

    /// The FLOPs of one SAC update (actor every update), counted by the products, are the minimum
    /// the networks need, by hand from the layer widths: a Linear of `i` inputs and `o` outputs
    /// costs i·o multiply-adds per sample forward, i·o for its weight gradient and i·o for its
    /// input gradient, and no input gradient is formed where nothing reads it (a network's first
    /// layers, the critics' observation branch in the actor step). One thread or two: the same
    /// count. This count is the `bench sac` floor's numerator.
    #[test]
    fn one_update_runs_the_products_its_networks_need_and_no_more() {
        let (obs, act) = BENCH_SAC_DIMS;
        let w = Widths::PAPER;
        let [c1, c2] = w.critic_obs;
        let [a1, a2] = w.actor_body;
        let (ca, ch, br) = (w.critic_act, w.critic_head, w.actor_branch);
        // Forward multiply-adds per sample of one critic and of the actor.
        let critic = obs * c1 + c1 * c2 + act * ca + (c2 + ca) * ch + ch;
        let actor = obs * a1 + a1 * a2 + 2 * (a2 * br + br * act);
        // Input gradients the critic step needs (head, then the observation branch's second
        // layer) and the actor step needs (head, towards the action's part of the join only,
        // then the action branch).
        let critic_dx = ch + (c2 + ca) * ch + c1 * c2;
        let action_dx = ch + ca * ch + act * ca;
        let per_sample = (actor + 2 * critic) // targets: π(s'), two target critics
            + 2 * (critic + critic + critic_dx) // critic step: forward, weights, inputs
            + actor + 2 * critic + 2 * action_dx + actor + (actor - obs * a1); // actor step
        let batch = 32;
        let expected = (2 * batch * per_sample) as f64;
        let _lock = crate::tensor::pool::SETTING_LOCK.lock();
        for threads in [1, 2] {
            let (_, _, _, flops) = sac_update_ms(batch, 1, threads);
            assert_eq!(flops, expected, "{threads} thread(s)");
        }
    }

    /// `bench sac --blocks` times every block size it is given on the thread count it is
    /// given, the fastest update no slower than the median, and leaves the thread setting as
    /// it was; its agents end with the same weights (it asserts that itself: blocks of 7 rows,
    /// an uneven last block, of 16, and the whole batch).
    #[test]
    fn a_block_comparison_times_every_size_and_its_agents_agree() {
        use crate::tensor::pool::{set_threads, setting, SETTING_LOCK};
        let _lock = SETTING_LOCK.lock();
        set_threads(0);
        for threads in [1, 2] {
            let rows = super::block_comparison(48, &[7, 16, 48], threads, 3, 100.0);
            let sizes: Vec<usize> = rows.iter().map(|r| r.block_rows).collect();
            assert_eq!(sizes, [7, 16, 48]);
            for r in &rows {
                assert_eq!((r.batch, r.threads), (48, threads));
                assert!(r.best_ms > 0.0 && r.best_ms <= r.ms_per_update, "{r:?}");
                assert!(r.share_of_peak > 0.0, "{r:?}");
            }
            assert_eq!(setting(), 0);
        }
    }

    /// Pricing a run measures updates and fits on set thread counts; afterwards the setting
    /// is the one before, not the thread count in effect then. `reproduce` without
    /// `--threads` once left it at 2 after its estimate, so that its two stages shared one
    /// 2-thread pool for the whole run (MFRL 43 updates/s beside MBRL, 163 in `bench train`).
    #[test]
    fn pricing_a_run_leaves_the_thread_setting_as_it_found_it() {
        use crate::tensor::pool::{set_threads, setting, threads, SETTING_LOCK};
        let _lock = SETTING_LOCK.lock();
        set_threads(0);
        assert_eq!(threads(), crate::tensor::pool::cores_shared_now());
        let mut costs = super::cost::CostModel::default();
        let config = crate::rl::sac::SacConfig {
            batch: 8,
            ..Default::default()
        };
        assert!(costs.update_ms(&config, 6, 2) > 0.0);
        assert_eq!(setting(), 0, "after an update's cost");
        let (step, _) = costs.fit_step_ms(crate::surrogate::model::Arch::Dnn, 4);
        assert!(step > 0.0);
        assert_eq!(setting(), 0, "after a fit's cost");
        set_threads(3);
        costs.fit_step_ms(crate::surrogate::model::Arch::Dnn, 2);
        assert_eq!(setting(), 3, "an explicit setting is kept too");
        set_threads(0);
    }
}
