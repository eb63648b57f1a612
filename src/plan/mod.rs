//! The stage DAG: every (experiment, grid point, stage) becomes a node identified by a content
//! hash; identical stages reached from different experiments or grid points are one node.
//!
//! **What the hash covers** (SHA-256 of this text, hex; the same on every machine and run):
//! ```text
//! softq-stage-v2
//! kind=<stage kind>
//! kind_version=<Stage::VERSION of the kind>
//! code=softq <crate version>
//! config=<the kind's resolved config as compact JSON: struct field order, shortest
//!         round-trip floats; the kind is not repeated in it>
//! seed=<trial seed, or "none" for kinds that use no randomness>
//! input.<role>=<input stage hash>      (one line per input, sorted by role)
//! ```
//! File paths, profile names and grid labels are not in it: a stage is what it computes.
//! Robot files enter through the values the stage resolved from them.

pub mod estimate;

use std::collections::BTreeMap;
use std::fmt::Write as _;

use sha2::{Digest, Sha256};

use crate::spec::Experiment;
use crate::stage::StageConfig;

/// Code version recorded in every stage hash and manifest.
pub const CODE_VERSION: &str = concat!("softq ", env!("CARGO_PKG_VERSION"));

/// One stage to compute.
#[derive(Debug, Clone)]
pub struct Node {
    /// Hex SHA-256 (64 characters).
    pub hash: String,
    pub config: StageConfig,
    /// The trial seed if the kind uses one.
    pub seed: Option<u64>,
    /// `(role, node hash)`, sorted by role.
    pub inputs: Vec<(String, String)>,
    /// Every `experiment/stage [grid point]` that reaches this node.
    pub users: Vec<String>,
}

impl Node {
    pub fn kind(&self) -> &'static str {
        self.config.kind()
    }
    /// Whether this stage's result depends on a trial seed: its own, or one of any stage it
    /// reads (an evaluation without noise of a seeded agent is one draw of that agent).
    pub fn seeded(&self, plan: &Plan) -> bool {
        self.seed.is_some()
            || self
                .inputs
                .iter()
                .any(|(_, h)| plan.node(h).is_some_and(|n| n.seeded(plan)))
    }
    pub fn short(&self) -> &str {
        &self.hash[..12]
    }
}

/// Where each experiment's stages landed: per grid point, stage name → node hash.
#[derive(Debug, Clone)]
pub struct ExperimentPlan {
    pub name: String,
    pub points: Vec<BTreeMap<String, String>>,
}

#[derive(Debug, Clone, Default)]
pub struct Plan {
    /// Nodes in dependency order (every input before its users).
    pub nodes: Vec<Node>,
    pub experiments: Vec<ExperimentPlan>,
}

impl Plan {
    /// Each node's position in `nodes`, by hash.
    pub fn index(&self) -> BTreeMap<&str, usize> {
        self.nodes
            .iter()
            .enumerate()
            .map(|(i, n)| (n.hash.as_str(), i))
            .collect()
    }

    /// Per node, the positions in `nodes` of its inputs.
    pub fn deps(&self) -> Vec<Vec<usize>> {
        let index = self.index();
        self.nodes
            .iter()
            .map(|node| node.inputs.iter().map(|(_, h)| index[h.as_str()]).collect())
            .collect()
    }

    /// The nodes `pending` selects, grouped into dependency waves: a node's wave is one more
    /// than the latest wave among its pending inputs (0 when it has none), so every wave
    /// depends only on earlier ones (what a cluster submits as one job array per wave).
    pub fn waves(&self, pending: impl Fn(&Node) -> bool) -> Vec<Vec<&Node>> {
        let mut wave: BTreeMap<&str, usize> = BTreeMap::new();
        let mut waves: Vec<Vec<&Node>> = Vec::new();
        for node in self.nodes.iter().filter(|n| pending(n)) {
            // Nodes come in dependency order: every pending input's wave is known.
            let w = node
                .inputs
                .iter()
                .filter_map(|(_, h)| wave.get(h.as_str()))
                .map(|w| w + 1)
                .max()
                .unwrap_or(0);
            wave.insert(&node.hash, w);
            if waves.len() <= w {
                waves.resize(w + 1, Vec::new());
            }
            waves[w].push(node);
        }
        waves
    }
}

/// The hash preimage of a stage (see the module docs).
pub fn hash_text(config: &StageConfig, seed: Option<u64>, inputs: &[(String, String)]) -> String {
    let json = serde_json::to_string(config).expect("stage configs serialise");
    let mut text = format!(
        "softq-stage-v2\nkind={}\nkind_version={}\ncode={CODE_VERSION}\nconfig={json}\nseed={}\n",
        config.kind(),
        config.version(),
        seed.map_or("none".to_string(), |s| s.to_string()),
    );
    let mut sorted = inputs.to_vec();
    sorted.sort();
    for (role, hash) in sorted {
        writeln!(text, "input.{role}={hash}").expect("writing to a String");
    }
    text
}

pub fn stage_hash(config: &StageConfig, seed: Option<u64>, inputs: &[(String, String)]) -> String {
    let digest = Sha256::digest(hash_text(config, seed, inputs).as_bytes());
    crate::artifact::hex(&digest)
}

impl Plan {
    pub fn build(experiments: &[Experiment]) -> Plan {
        let mut plan = Plan::default();
        let mut index: BTreeMap<String, usize> = BTreeMap::new();
        for exp in experiments {
            let mut points = Vec::new();
            for point in &exp.points {
                let mut hashes: BTreeMap<String, String> = BTreeMap::new();
                let label = point
                    .label
                    .iter()
                    .map(|(k, v)| format!("{k}={v}"))
                    .collect::<Vec<_>>()
                    .join(", ");
                for stage in &point.stages {
                    let mut inputs: Vec<(String, String)> = stage
                        .inputs
                        .iter()
                        .map(|(role, name)| (role.clone(), hashes[name].clone()))
                        .collect();
                    inputs.sort();
                    let seed = stage.config.uses_seed().then_some(point.seed);
                    let hash = stage_hash(&stage.config, seed, &inputs);
                    let user = if label.is_empty() {
                        format!("{}/{}", exp.name, stage.name)
                    } else {
                        format!("{}/{} [{label}]", exp.name, stage.name)
                    };
                    match index.get(&hash) {
                        Some(&i) => {
                            if !plan.nodes[i].users.contains(&user) {
                                plan.nodes[i].users.push(user);
                            }
                        }
                        None => {
                            index.insert(hash.clone(), plan.nodes.len());
                            plan.nodes.push(Node {
                                hash: hash.clone(),
                                config: stage.config.clone(),
                                seed,
                                inputs,
                                users: vec![user],
                            });
                        }
                    }
                    hashes.insert(stage.name.clone(), hash);
                }
                points.push(hashes);
            }
            plan.experiments.push(ExperimentPlan {
                name: exp.name.clone(),
                points,
            });
        }
        plan
    }

    pub fn node(&self, hash: &str) -> Option<&Node> {
        self.nodes.iter().find(|n| n.hash == hash)
    }
}
