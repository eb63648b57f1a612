//! Data collection for the surrogate (paper §3.3, and the authors' collection code [S]):
//! sequences of up to L control steps from the fixed initial state s0 on the simulator, with
//! the data-collection
//! action gains and sensor noise, under stochastic actions, a fraction of them the expert gait.
//!
//! The random process (our choice; the [S] code draws each channel from its own random source):
//! every action channel is piecewise constant, a uniform value in [0, 1] held for a whole
//! number of steps drawn uniformly from [hold_min, hold_max]. Holds of a few control steps
//! (0.1–0.5 s with the defaults) are slower than the servos (time constant ≈ 42 ms) and as fast
//! as a gait (a trot half-period is 0.4 s), so the legs reach the commanded shapes and the data
//! covers both stance and swing; channels switch independently, so pairs are not synchronised
//! the way the expert's are.
//!
//! Sequence i uses the stream `collect/i` (actions) and its own observation-noise seed, so
//! any number of threads gives the same data. A sequence ends early when the robot trips a
//! termination rule [S].

use serde::Serialize;

use crate::env::Env;
use crate::gait::{expert_trot, EXPERT_PERIOD_S};
use crate::rng::{streams, Stream};
use crate::robot::Robot;
use crate::sim::{EnvOptions, SoftqEnv};

/// One collected sequence: observations s_0..s_n and actions a_0..a_{n−1}.
#[derive(Debug, Clone, PartialEq)]
pub struct Sequence {
    pub obs: Vec<Vec<f64>>,
    pub act: Vec<Vec<f64>>,
    pub expert: bool,
}

/// What to collect.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CollectConfig {
    pub robot: Robot,
    pub sequences: usize,
    /// Control steps per sequence at most (L).
    pub steps: usize,
    /// Fraction of expert-gait sequences (0.02 [P]), spread evenly (see [`Self::is_expert`]).
    pub expert_fraction: f64,
    pub hold_min: usize,
    pub hold_max: usize,
    pub options: EnvOptions,
}

impl CollectConfig {
    /// Whether sequence i is an expert sequence: where ⌊(i + 1)·f⌋ steps up, i.e. every
    /// 1/f-th sequence. Spread this way, the first N sequences of any collection (which is
    /// how `fit` takes smaller datasets) hold ⌊N·f⌋ expert sequences, the same fraction.
    pub fn is_expert(&self, i: usize) -> bool {
        let f = self.expert_fraction;
        ((i + 1) as f64 * f + 1e-9).floor() > (i as f64 * f + 1e-9).floor()
    }
}

/// What chooses the actions of a collection's non-expert sequences instead of the random
/// holds: a trained agent (iterated MBRL: the policy's own sequences on the simulator).
pub trait Chooser {
    /// Starts a sequence: the chooser's randomness from `seed` (the sequence's own).
    fn start(&mut self, seed: u64);
    /// The action on observation `obs` after action `last` (the rest action first).
    fn act(&mut self, obs: &[f64], last: &[f64]) -> Vec<f64>;
}

/// Makes one [`Chooser`] per collecting thread.
pub type MakeChooser<'a> = &'a (dyn Fn() -> Box<dyn Chooser> + Sync);

/// Collects sequence `i` on `env`: the expert, `chooser`'s actions, or random holds.
fn sequence(
    env: &mut SoftqEnv,
    config: &CollectConfig,
    seed: u64,
    i: usize,
    chooser: &mut Option<Box<dyn Chooser>>,
) -> Sequence {
    let mut rng = Stream::indexed(seed, streams::COLLECT, i as u64);
    let expert = config.is_expert(i);
    let mut obs = vec![env.reset(rng.next_u64())];
    if let Some(c) = chooser {
        c.start(rng.next_u64());
    }
    let mut last = env.rest_action();
    let mut act = Vec::new();
    let channels = env.action_dim();
    let mut value: Vec<f64> = vec![0.0; channels];
    let mut left = vec![0usize; channels];
    let span = (config.hold_max - config.hold_min + 1) as u64;
    for k in 0..config.steps {
        let a = if expert {
            expert_trot(k as f64 * env.ts(), EXPERT_PERIOD_S).0.to_vec()
        } else if let Some(c) = chooser {
            c.act(obs.last().expect("s_0 first"), &last)
        } else {
            for c in 0..channels {
                if left[c] == 0 {
                    value[c] = rng.uniform();
                    left[c] = config.hold_min + rng.below(span) as usize;
                }
                left[c] -= 1;
            }
            value.clone()
        };
        let step = env.step(&a);
        last.clone_from(&a);
        act.push(a);
        obs.push(step.obs);
        if step.done {
            break;
        }
    }
    Sequence { obs, act, expert }
}

/// Collects every sequence, splitting them over `threads` threads (results do not depend on
/// the number of threads).
pub fn collect(config: &CollectConfig, seed: u64, threads: usize) -> Vec<Sequence> {
    collect_range(config, seed, threads, 0..config.sequences, None)
}

/// Sequences `range` of [`collect`] (each depends only on its index: a collection can be
/// done in blocks, e.g. between checkpoints, with the same result), the non-expert ones
/// driven by a chooser from `chooser` when given (one per thread, started afresh for every
/// sequence from the sequence's own stream).
pub fn collect_range(
    config: &CollectConfig,
    seed: u64,
    threads: usize,
    range: std::ops::Range<usize>,
    chooser: Option<MakeChooser>,
) -> Vec<Sequence> {
    let n = range.len();
    let threads = threads.clamp(1, n.max(1));
    let mut out: Vec<Option<Sequence>> = vec![None; n];
    std::thread::scope(|scope| {
        let per = n.div_ceil(threads).max(1);
        for (c, chunk) in out.chunks_mut(per).enumerate() {
            let first = range.start + c * per;
            scope.spawn(move || {
                let mut env = SoftqEnv::new(&config.robot, config.options);
                let mut own = chooser.map(|make| make());
                for (j, slot) in chunk.iter_mut().enumerate() {
                    *slot = Some(sequence(&mut env, config, seed, first + j, &mut own));
                }
            });
        }
    });
    out.into_iter().map(|s| s.expect("collected")).collect()
}
