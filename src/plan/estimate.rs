//! What a plan will cost on this machine before it runs: every stage kind that takes time
//! priced from its config and costs measured now (SAC updates, simulator steps, surrogate
//! training steps), then the stages to run laid on `jobs` workers in dependency order.
//!
//! The prices are one-core upper bounds: no episode or sequence ends early, a stage that runs
//! alone gets every core for its products but is priced on one (except a collection, whose
//! sequences split over the cores it gets), surrogate steps (microseconds) are not counted. The kinds that take milliseconds (`gait_table`, `tendon_inverse`) are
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
        return validate_samples(v, fit, d) * per_sample_ms / 1e3;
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

/// The predicted samples of a validation: for each horizon T, T per rollout, one rollout from
/// every `stride`-th start with T steps after it, of every sequence; or, with `held_out`, from
/// every `stride`-th of the transitions the fit held out (its `holdout` share of the sequences
/// it used; priced at that share: pricing every start made the authors' D_val validations
/// 4-7x their measured time).
fn validate_samples(v: &ValidateStageConfig, fit: &FitStageConfig, d: &CollectStageConfig) -> f64 {
    let (steps, stride) = (d.collect.steps as u64, v.stride.max(1));
    let rollouts = |h: u64| -> f64 {
        if v.held_out {
            let transitions = fit_sequences(fit, d) as f64 * (steps - h + 1) as f64;
            fit.fit.holdout * transitions / stride as f64
        } else {
            (((steps - h) / stride + 1) * d.collect.sequences as u64) as f64
        }
    };
    v.horizons
        .iter()
        .filter(|&&h| h <= steps)
        .map(|&h| rollouts(h) * h as f64)
        .sum()
}

/// The sequences of its collection a fit uses (its `sequences`, at most all).
fn fit_sequences(fit: &FitStageConfig, data: &CollectStageConfig) -> usize {
    fit.sequences.map_or(data.collect.sequences, |n| {
        (n as usize).min(data.collect.sequences)
    })
}

/// Control steps a reset spends settling the robot.
fn settle_steps(robot: &Robot) -> f64 {
    (robot.physics.settle_time / robot.ts).round()
}

/// A fit's minibatches per epoch on its training transitions and on its held-out ones (the
/// transitions of whole sequences, an upper bound: no sequence ends early).
fn fit_minibatches(fit: &FitStageConfig, data: &CollectStageConfig) -> (f64, f64) {
    let sequences = fit_sequences(fit, data);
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
    /// Per node: whether the stage takes the cores the other running stages leave (a
    /// collection reads its thread count every block of sequences, and its sequences split
    /// over threads nearly perfectly: 500 sequences 151.7 s on one thread, 79.5 s on two).
    pub elastic: Vec<bool>,
    /// The one-thread FMA peak measured beside the costs, GFLOP/s (none if nothing was priced).
    pub fma_peak: Option<f64>,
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
            e.elastic
                .push(CollectStageConfig::of(&node.config).is_some());
        }
        e.fma_peak = costs.fma_peak();
        e
    }

    /// One-core seconds in all.
    pub fn total(&self) -> f64 {
        self.seconds.iter().sum()
    }

    /// Wall seconds on `jobs` workers on this machine's cores (see [`Estimate::wall_on`]).
    pub fn wall(&self, plan: &Plan, jobs: usize) -> f64 {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        self.wall_on(plan, jobs, cores)
    }

    /// Wall seconds on `jobs` workers and `cores` cores, as the runner schedules: whenever a
    /// worker is free it takes the first stage in the plan's dependency order whose inputs are
    /// done (a stage not to run is done as soon as its inputs are). Each stage runs at its
    /// one-core price, except that an elastic one (a collection) runs as many times faster as
    /// it has threads: the cores divided among the stages running, as the runner gives them
    /// ([`crate::tensor::pool::threads`]), read again whenever a stage starts or ends.
    pub fn wall_on(&self, plan: &Plan, jobs: usize, cores: usize) -> f64 {
        let deps = plan.deps();
        let n = plan.nodes.len();
        let mut finish: Vec<Option<f64>> = vec![None; n];
        let mut left = self.seconds.clone();
        let mut pending: Vec<usize> = (0..n).collect();
        let mut running: Vec<usize> = Vec::new();
        let mut t = 0.0f64;
        loop {
            // Start what is ready, in the plan's order, while a worker is free; a stage of
            // no cost ends where it starts, which may make the next one ready.
            while let Some(k) = pending
                .iter()
                .position(|&i| deps[i].iter().all(|&d| finish[d].is_some()))
                .filter(|_| running.len() < jobs.max(1))
            {
                let i = pending.remove(k);
                if left[i] > 0.0 {
                    running.push(i);
                } else {
                    finish[i] = Some(t);
                }
            }
            if running.is_empty() {
                assert!(
                    pending.is_empty(),
                    "a pending stage waits on nothing running"
                );
                return finish.into_iter().flatten().fold(0.0, f64::max);
            }
            let threads = (cores / running.len()).max(1) as f64;
            let speed = |i: usize| {
                if self.elastic.get(i) == Some(&true) {
                    threads
                } else {
                    1.0
                }
            };
            let dt = running
                .iter()
                .map(|&i| left[i] / speed(i))
                .fold(f64::INFINITY, f64::min);
            t += dt;
            running.retain(|&i| {
                left[i] -= dt * speed(i);
                let done = left[i] <= 1e-9 * self.seconds[i].max(1.0);
                if done {
                    finish[i] = Some(t);
                }
                !done
            });
        }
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
        let h = duration;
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
        let peak = self.fma_peak.map_or(String::new(), |p| {
            format!(" at an FMA peak of {p:.0} GFLOP/s on one thread, lower on a busy host")
        });
        out.push(format!(
            "estimate: {} on one core, about {} of wall time with {jobs} job(s) (costs measured \
             now{peak}; upper bounds: no episode ends early, a stage alone is priced on one \
             core, a collection on the cores it gets)",
            h(self.total()),
            h(self.wall(plan, jobs))
        ));
        out
    }
}

/// A duration for people: seconds below a minute and a half, minutes below an hour and a half,
/// hours above (a small experiment's price is not "0.01 h").
pub fn duration(seconds: f64) -> String {
    if seconds < 90.0 {
        format!("{seconds:.0} s")
    } else if seconds < 5400.0 {
        format!("{:.1} min", seconds / 60.0)
    } else {
        format!("{:.2} h", seconds / 3600.0)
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
    fn a_validation_is_priced_at_the_samples_it_predicts() {
        // 10 sequences of 100 steps, the fit on the first 8 holding out 15 % of their
        // transitions; horizons 1 and 40 (and 200, longer than a sequence: no rollout).
        let robot = crate::robot::Robot::nominal();
        let data = CollectStageConfig {
            collect: crate::surrogate::data::CollectConfig {
                options: crate::sim::EnvOptions::training(&robot),
                robot,
                sequences: 10,
                steps: 100,
                expert_fraction: 0.02,
                hold_min: 2,
                hold_max: 10,
            },
            data_seed: None,
        };
        let fit = FitStageConfig {
            arch: crate::surrogate::model::Arch::Dnn,
            sequences: Some(8),
            fit: crate::surrogate::FitConfig {
                holdout: 0.15,
                ..Default::default()
            },
        };
        let every = |stride, held_out| ValidateStageConfig {
            horizons: vec![1, 40, 200],
            stride,
            held_out,
        };
        // Every start with T steps after it: 100 and 61 per sequence, at stride 3 34 and 21.
        let all = validate_samples(&every(1, false), &fit, &data);
        assert_eq!(all, 10.0 * (100.0 * 1.0 + 61.0 * 40.0));
        let strided = validate_samples(&every(3, false), &fit, &data);
        assert_eq!(strided, 10.0 * (34.0 * 1.0 + 21.0 * 40.0));
        // Held out: 15 % of the fit's 8 sequences' starts, every stride-th of them.
        let held = validate_samples(&every(1, true), &fit, &data);
        assert!((held - 0.15 * 8.0 * (100.0 * 1.0 + 61.0 * 40.0)).abs() < 1e-9);
        let held3 = validate_samples(&every(3, true), &fit, &data);
        assert!((held3 - held / 3.0).abs() < 1e-9);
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
            elastic: vec![false; 4],
            fma_peak: None,
        };
        assert_eq!(e.total(), 22.0);
        // One worker: everything in a row.
        assert_eq!(e.wall_on(&plan, 1, 2), 22.0);
        // Two: a on one (0–10, then c 10–13); b on the other (0–4, then d 4–9): the runner
        // takes d when b ends, not after a.
        assert_eq!(e.wall_on(&plan, 2, 2), 13.0);
        // A cached input (0 s) is ready at once.
        let cached = Estimate {
            seconds: vec![0.0, 4.0, 3.0, 5.0],
            by_kind: BTreeMap::new(),
            elastic: vec![false; 4],
            fma_peak: None,
        };
        assert_eq!(cached.wall_on(&plan, 2, 2), 9.0);
        // The last line names the FMA peak the costs were measured at, when there is one; a
        // cost model that priced nothing has none (and measures none).
        let last = |e: &Estimate| e.lines(&plan, 2).pop().unwrap();
        assert!(!last(&cached).contains("FMA peak"));
        let measured = Estimate {
            fma_peak: Some(117.4),
            ..cached
        };
        assert!(last(&measured).contains("at an FMA peak of 117 GFLOP/s on one thread"));
        assert_eq!(CostModel::default().fma_peak(), None);
    }

    #[test]
    fn durations_read_in_seconds_minutes_or_hours() {
        assert_eq!(duration(39.4), "39 s");
        assert_eq!(duration(488.0), "8.1 min");
        assert_eq!(duration(7092.0), "1.97 h");
    }

    #[test]
    fn a_collection_takes_the_cores_the_other_stages_leave() {
        // A collection a (12 one-core s) beside b (4 s), c (3 s) after a, on 2 workers and
        // 2 cores: a has one thread while b runs (0–4: 4 s of its work), two after (8 s left
        // in 4 s): a ends at 8, c at 11. Alone on 2 cores it would take 6 s.
        let plan = Plan {
            nodes: vec![node("a", &[]), node("b", &[]), node("c", &["a"])],
            experiments: Vec::new(),
        };
        let e = Estimate {
            seconds: vec![12.0, 4.0, 3.0],
            by_kind: BTreeMap::new(),
            elastic: vec![true, false, false],
            fma_peak: None,
        };
        assert_eq!(e.wall_on(&plan, 2, 2), 11.0);
        // On one worker: a alone with both cores (0–6), then b, then c: 13.
        assert_eq!(e.wall_on(&plan, 1, 2), 13.0);
        // On one core it is priced as before: 12 + 3 beside 4 on the other worker.
        assert_eq!(e.wall_on(&plan, 2, 1), 15.0);
    }
}
