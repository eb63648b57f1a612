//! What a plan will cost on this machine before it runs: every stage kind that takes time
//! priced from its config and costs measured now (SAC updates, simulator steps, surrogate
//! training steps), then the stages to run laid on `jobs` workers in dependency order.
//!
//! The prices are one-core upper bounds: no episode or sequence ends early, a stage that runs
//! alone gets every core for its products but is priced on one, surrogate steps (microseconds)
//! are not counted. The kinds that take milliseconds (`gait_table`, `tendon_inverse`) are
//! priced at 0.

use std::collections::BTreeMap;

use super::{Node, Plan};
use crate::bench::CostModel;
use crate::robot::Robot;
use crate::stage::{
    CollectStageConfig, EnvConfig, EvaluateConfig, FitStageConfig, ProbeConfig, Registered,
    TrainStageConfig, TransferConfig, TraverseConfig, ValidateStageConfig,
};

/// The input `role` of `node`, as kind `S`.
fn input<'p, S: Registered>(node: &Node, plan: &'p Plan, role: &str) -> Option<&'p S> {
    node.inputs
        .iter()
        .find(|(r, _)| r == role)
        .and_then(|(_, h)| plan.node(h))
        .and_then(|n| S::of(&n.config))
}

/// One-core seconds of `node`, at `costs` (measured on first use, then reused).
pub fn stage_seconds(node: &Node, plan: &Plan, costs: &mut CostModel) -> f64 {
    let c = &node.config;
    if let Some(t) = TrainStageConfig::of(c) {
        let w = t.workload();
        let (obs, act) = t.agent_dims();
        let mut s = w.updates * costs.update_ms(&t.sac, obs, act) / 1e3;
        if let EnvConfig::Softq { robot, .. } = &t.env {
            s += w.sim_steps * costs.sim_step_ms(robot) / 1e3;
        }
        return s;
    }
    if let Some(fit) = FitStageConfig::of(c) {
        let data = input::<CollectStageConfig>(node, plan, "from");
        return data.map_or(0.0, |d| fit_seconds(fit, d, costs));
    }
    if let Some(d) = CollectStageConfig::of(c) {
        let r = &d.collect.robot;
        let per_sequence = d.collect.steps as f64 + settle_steps(r);
        return d.collect.sequences as f64 * per_sequence * costs.sim_step_ms(r) / 1e3;
    }
    if let Some(p) = ProbeConfig::of(c) {
        return match &p.env {
            EnvConfig::Softq { robot, .. } => {
                let runs = p.amplitudes.len() as f64;
                runs * (p.steps as f64 + settle_steps(robot)) * costs.sim_step_ms(robot) / 1e3
            }
            _ => 0.0,
        };
    }
    if let Some(e) = EvaluateConfig::of(c) {
        let steps = e.duration_s / e.robot.ts + settle_steps(&e.robot);
        return steps * costs.sim_step_ms(&e.robot) / 1e3;
    }
    if let Some(t) = TraverseConfig::of(c) {
        let steps = (t.max_duration_s + t.hold_s) / t.robot.ts + settle_steps(&t.robot);
        return steps * costs.sim_step_ms(&t.robot) / 1e3;
    }
    if let Some(v) = ValidateStageConfig::of(c) {
        // Open-loop rollouts of every horizon from every `stride`-th start of every sequence
        // (batched: priced per predicted sample at a forward pass of 512).
        let (Some(fit), Some(d)) = (
            input::<FitStageConfig>(node, plan, "model"),
            input::<CollectStageConfig>(node, plan, "data"),
        ) else {
            return 0.0;
        };
        let per_sample_ms = costs.fit_step_ms(fit.arch, 512).1 / 512.0;
        let (steps, stride) = (d.collect.steps as u64, v.stride.max(1));
        let samples: u64 = v
            .horizons
            .iter()
            .filter(|&&h| h <= steps)
            .map(|&h| ((steps - h) / stride + 1) * h)
            .sum();
        return (samples * d.collect.sequences as u64) as f64 * per_sample_ms / 1e3;
    }
    if let Some(t) = TransferConfig::of(c) {
        // The closed loop and the open loop on the simulator, at the collection's robot.
        let robot = input::<CollectStageConfig>(node, plan, "data").map(|d| &d.collect.robot);
        return robot.map_or(0.0, |r| {
            2.0 * (t.steps as f64 + settle_steps(r)) * costs.sim_step_ms(r) / 1e3
        });
    }
    0.0
}

/// Control steps a reset spends settling the robot.
fn settle_steps(robot: &Robot) -> f64 {
    (robot.physics.settle_time / robot.ts).round()
}

/// A fit's minibatches per epoch on its training transitions and on its held-out ones (the
/// transitions of whole sequences, an upper bound: no sequence ends early).
fn fit_minibatches(fit: &FitStageConfig, data: &CollectStageConfig) -> (f64, f64) {
    let sequences = fit.sequences.map_or(data.collect.sequences, |n| {
        (n as usize).min(data.collect.sequences)
    });
    let f = &fit.fit;
    // Whole sequences are held out, as `Samples::split` holds them out.
    let held_out =
        ((f.holdout * sequences as f64).round() as usize).min(sequences.saturating_sub(1));
    let steps_of = |n: usize| (n * data.collect.steps) as f64;
    let (train, held) = (steps_of(sequences - held_out), steps_of(held_out));
    let batch = f.batch as f64; // >= 1, checked when the spec loads
    ((train / batch).ceil(), (held / batch).ceil())
}

/// A fit's training steps: epochs × minibatches.
pub fn fit_steps(fit: &FitStageConfig, data: &CollectStageConfig) -> f64 {
    fit.fit.epochs as f64 * fit_minibatches(fit, data).0
}

/// A fit's seconds: its training steps, plus the held-out forward passes of every epoch.
pub fn fit_seconds(fit: &FitStageConfig, data: &CollectStageConfig, costs: &mut CostModel) -> f64 {
    let (train, held) = fit_minibatches(fit, data);
    let (step_ms, forward_ms) = costs.fit_step_ms(fit.arch, fit.fit.batch);
    fit.fit.epochs as f64 * (train * step_ms + held * forward_ms) / 1e3
}

/// The price of the stages `pending` selects.
#[derive(Debug, Clone, Default)]
pub struct Estimate {
    /// One-core seconds per node of the plan (0 for a node not to run).
    pub seconds: Vec<f64>,
    /// Per kind: stages to run and their one-core seconds.
    pub by_kind: BTreeMap<&'static str, (usize, f64)>,
}

impl Estimate {
    pub fn of(plan: &Plan, pending: impl Fn(&Node) -> bool, costs: &mut CostModel) -> Estimate {
        let mut e = Estimate::default();
        for node in &plan.nodes {
            let s = if pending(node) {
                let s = stage_seconds(node, plan, costs);
                let k = e.by_kind.entry(node.kind()).or_default();
                k.0 += 1;
                k.1 += s;
                s
            } else {
                0.0
            };
            e.seconds.push(s);
        }
        e
    }

    /// One-core seconds in all.
    pub fn total(&self) -> f64 {
        self.seconds.iter().sum()
    }

    /// Wall seconds on `jobs` workers, as the runner schedules: whenever a worker is free it
    /// takes the first stage in the plan's dependency order whose inputs are done; each stage
    /// at its one-core price (a stage not to run is done as soon as its inputs are).
    pub fn wall(&self, plan: &Plan, jobs: usize) -> f64 {
        let deps = plan.deps();
        let mut finish: Vec<Option<f64>> = vec![None; plan.nodes.len()];
        let mut free = vec![0.0f64; jobs.max(1)];
        let mut pending: Vec<usize> = (0..plan.nodes.len()).collect();
        while !pending.is_empty() {
            let (w, t) = free
                .iter()
                .copied()
                .enumerate()
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .expect("at least one worker");
            let done = |i: usize| finish[i].is_some_and(|f| f <= t);
            match pending
                .iter()
                .position(|&i| deps[i].iter().all(|&d| done(d)))
            {
                Some(k) => {
                    let i = pending.remove(k);
                    finish[i] = Some(t + self.seconds[i]);
                    if self.seconds[i] > 0.0 {
                        free[w] = t + self.seconds[i];
                    }
                }
                // Nothing ready at t: this worker waits for the next stage to finish.
                None => {
                    free[w] = finish
                        .iter()
                        .flatten()
                        .copied()
                        .filter(|&f| f > t)
                        .fold(f64::INFINITY, f64::min);
                    assert!(
                        free[w].is_finite(),
                        "a pending stage waits on nothing running"
                    );
                }
            }
        }
        finish.into_iter().flatten().fold(0.0, f64::max)
    }

    /// One-core seconds of the stages whose first user is each experiment.
    pub fn by_experiment(&self, plan: &Plan) -> BTreeMap<String, f64> {
        let mut out = BTreeMap::new();
        for (node, s) in plan.nodes.iter().zip(&self.seconds) {
            let experiment = node.users[0].split('/').next().unwrap_or("").to_string();
            *out.entry(experiment).or_insert(0.0) += s;
        }
        out
    }

    /// The estimate as lines for `plan` and `reproduce`.
    pub fn lines(&self, plan: &Plan, jobs: usize) -> Vec<String> {
        let h = |s: f64| format!("{:.2} h", s / 3600.0);
        let mut out = Vec::new();
        for (kind, (n, s)) in &self.by_kind {
            out.push(format!(
                "  {kind:<12} {n:>4} stage(s) to run  {:>9} on one core",
                h(*s)
            ));
        }
        let per: Vec<String> = self
            .by_experiment(plan)
            .into_iter()
            .filter(|(_, s)| *s > 0.0)
            .map(|(e, s)| format!("{e} {}", h(s)))
            .collect();
        if !per.is_empty() {
            out.push(format!("  by experiment (one core): {}", per.join(", ")));
        }
        out.push(format!(
            "estimate: {} on one core, about {} of wall time with {jobs} job(s) (costs measured \
             now; upper bounds: no episode ends early, a stage alone is priced on one core)",
            h(self.total()),
            h(self.wall(plan, jobs))
        ));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::Node;
    use crate::stage::{StageConfig, TendonInverseConfig};

    fn node(hash: &str, inputs: &[&str]) -> Node {
        Node {
            hash: hash.to_string(),
            config: StageConfig::TendonInverse(Box::new(TendonInverseConfig {})),
            seed: None,
            inputs: inputs
                .iter()
                .map(|h| ("from".to_string(), h.to_string()))
                .collect(),
            users: vec![format!("x/{hash}")],
        }
    }

    #[test]
    fn wall_time_lays_the_stages_on_the_workers_in_dependency_order() {
        // a (10 s) and b (4 s) independent, c (3 s) after a, d (5 s) after b.
        let plan = Plan {
            nodes: vec![
                node("a", &[]),
                node("b", &[]),
                node("c", &["a"]),
                node("d", &["b"]),
            ],
            experiments: Vec::new(),
        };
        let e = Estimate {
            seconds: vec![10.0, 4.0, 3.0, 5.0],
            by_kind: BTreeMap::new(),
        };
        assert_eq!(e.total(), 22.0);
        // One worker: everything in a row.
        assert_eq!(e.wall(&plan, 1), 22.0);
        // Two: a on one (0–10, then c 10–13); b on the other (0–4, then d 4–9): the runner
        // takes d when b ends, not after a.
        assert_eq!(e.wall(&plan, 2), 13.0);
        // A cached input (0 s) is ready at once.
        let cached = Estimate {
            seconds: vec![0.0, 4.0, 3.0, 5.0],
            by_kind: BTreeMap::new(),
        };
        assert_eq!(cached.wall(&plan, 2), 9.0);
    }
}
