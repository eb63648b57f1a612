//! `softq verify`: recompute a seeded random sample of a committed run's stages, with the
//! inputs they need, in a fresh folder (nothing of the local cache is trusted), within a time
//! budget priced by `plan::estimate`, and compare every recomputed digest with the reference's
//! `digests.csv`. A reviewer who cannot spend hours still checks bits of the committed run.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use crate::artifact::digest::Digests;
use crate::bench::CostModel;
use crate::error::Result;
use crate::plan::estimate::stage_seconds;
use crate::plan::Plan;
use crate::rng::Stream;

use super::{run, RunOptions, Store};

/// What a verification chose and found.
#[derive(Debug, Clone, Default)]
pub struct Verification {
    /// Stages of the plan whose hash the reference records.
    pub candidates: usize,
    /// The sampled stages (hash prefixes), in the order drawn.
    pub sampled: Vec<String>,
    /// Every stage recomputed (the sampled ones and their inputs), with the reference's
    /// digests where it has them: (hash, ours, reference).
    pub recomputed: Vec<(String, Digests, Option<Digests>)>,
    /// The estimate of what was chosen, one-core seconds.
    pub estimate_s: f64,
}

impl Verification {
    /// The recomputed stages whose digest differs from the reference's.
    pub fn differences(&self) -> Vec<&(String, Digests, Option<Digests>)> {
        self.recomputed
            .iter()
            .filter(|(_, ours, theirs)| theirs.as_ref().and_then(|t| t.same(ours)) == Some(false))
            .collect()
    }

    /// How many recomputed stages the reference records a comparable digest of.
    pub fn compared(&self) -> usize {
        self.recomputed
            .iter()
            .filter(|(_, ours, t)| t.as_ref().and_then(|t| t.same(ours)).is_some())
            .count()
    }
}

/// The nodes `hash` needs (itself and its inputs, transitively), as indices of `plan.nodes`.
fn closure(plan: &Plan, index: &BTreeMap<&str, usize>, hash: &str, out: &mut BTreeSet<usize>) {
    let i = index[hash];
    if out.insert(i) {
        for (_, h) in &plan.nodes[i].inputs {
            closure(plan, index, h, out);
        }
    }
}

/// Draws stages of `plan` that `reference` records, in a seeded order, and keeps each whose
/// own price plus that of its inputs not yet kept fits in what is left of `budget_s` (wall
/// seconds on `jobs` workers, priced as one core per stage); then computes them in `scratch`
/// and compares.
pub fn verify(
    plan: &Plan,
    reference: &BTreeMap<String, Digests>,
    budget_s: f64,
    seed: u64,
    scratch: &Path,
    opts: &RunOptions,
) -> Result<Verification> {
    let index = plan.index();
    let mut costs = CostModel::default();
    let seconds: Vec<f64> = plan
        .nodes
        .iter()
        .map(|n| stage_seconds(n, plan, &mut costs))
        .collect();
    let mut candidates: Vec<usize> = (0..plan.nodes.len())
        .filter(|&i| reference.contains_key(&plan.nodes[i].hash))
        .collect();
    // A seeded Fisher–Yates shuffle: the same seed draws the same sample on every machine.
    let mut rng = Stream::new(seed, "verify");
    for i in (1..candidates.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        candidates.swap(i, j);
    }
    let jobs = opts.jobs.max(1) as f64;
    let mut chosen: BTreeSet<usize> = BTreeSet::new();
    let mut v = Verification {
        candidates: candidates.len(),
        ..Verification::default()
    };
    let mut spent = 0.0;
    for &c in &candidates {
        let mut need = BTreeSet::new();
        closure(plan, &index, &plan.nodes[c].hash, &mut need);
        let added: f64 = need.difference(&chosen).map(|&i| seconds[i]).sum();
        if (spent + added) / jobs <= budget_s {
            spent += added;
            chosen.extend(need);
            v.sampled.push(plan.nodes[c].short().to_string());
        }
    }
    v.estimate_s = spent;
    let sub = Plan {
        nodes: chosen.iter().map(|&i| plan.nodes[i].clone()).collect(),
        experiments: Vec::new(),
    };
    let store = Store::new(scratch);
    let summary = run(&sub, &store, opts);
    if let Some(e) = summary.error {
        return Err(e);
    }
    for node in &sub.nodes {
        if summary.digests.contains_key(&node.hash) {
            v.recomputed.push((
                node.hash.clone(),
                super::digests(&store.dir_of(node))?,
                reference.get(&node.hash).cloned(),
            ));
        }
    }
    Ok(v)
}
