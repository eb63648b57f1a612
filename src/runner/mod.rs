//! Executes a [`Plan`]: stages in dependency order, `--jobs N` independent stages at once,
//! each reused from the store when already computed, committed atomically when not.
//! Scheduling is kept apart from executing one stage ([`execute`]) so that an external
//! scheduler can run single stages.

mod store;

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::sync::{Condvar, Mutex};
use std::time::Instant;

pub use store::{file_sha256, write_atomic, Lock, Manifest, Store, MANIFEST};

use crate::error::{Error, Result};
use crate::plan::{Node, Plan};
use crate::stage::StageContext;

#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Independent stages run at once (default: number of cores).
    pub jobs: usize,
    /// On a failure, finish every stage that does not depend on it.
    pub keep_going: bool,
    /// Testing aid: abort the process (as a kill would) after this many stages were computed.
    pub halt_after: Option<usize>,
    /// Progress bar (on a terminal) instead of log lines.
    pub progress: bool,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            jobs: std::thread::available_parallelism().map_or(1, |n| n.get()),
            keep_going: false,
            halt_after: None,
            progress: std::io::stderr().is_terminal(),
        }
    }
}

/// How each node ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    Computed {
        wall_time_s: f64,
    },
    Cached,
    Failed(String),
    /// Not run because an input failed (or the run stopped).
    Skipped,
}

#[derive(Debug, Default)]
pub struct RunSummary {
    /// Outcome per node hash.
    pub outcomes: BTreeMap<String, Outcome>,
    /// Manifest digest per node hash, for every node that is in the store now.
    pub digests: BTreeMap<String, String>,
    /// The first failure (several under `--keep-going` are summarised).
    pub error: Option<Error>,
}

impl RunSummary {
    pub fn count(&self, f: impl Fn(&Outcome) -> bool) -> usize {
        self.outcomes.values().filter(|o| f(o)).count()
    }
}

/// Runs one stage into the store (or checks its cached artifact). Inputs must be committed.
/// Errors other than bad input (a corrupt artifact) come back as [`Error::Stage`] naming it.
pub fn execute(store: &Store, plan: &Plan, node: &Node) -> Result<(Manifest, bool)> {
    let attempt = || -> Result<(Manifest, bool)> {
        if store.has(node) {
            return Ok((store.verify(node)?, true));
        }
        let tmp = store.temp_dir(node)?;
        let inputs = node
            .inputs
            .iter()
            .map(|(role, hash)| {
                (
                    role.clone(),
                    store.dir_of(plan.node(hash).expect("inputs are in the plan")),
                )
            })
            .collect();
        let ctx = StageContext {
            out_dir: &tmp,
            seed: node.seed.unwrap_or(0),
            inputs,
        };
        let start = Instant::now();
        if let Err(e) = node.config.run(&ctx) {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
        Ok((
            store.commit(node, &tmp, start.elapsed().as_secs_f64())?,
            false,
        ))
    };
    attempt().map_err(|e| match e {
        Error::Input(_) => e,
        other => Error::Stage {
            stage: format!("{} {}", node.kind(), node.short()),
            message: other.to_string(),
        },
    })
}

#[derive(Clone, Copy, PartialEq)]
enum State {
    Pending,
    Running,
    Done,
    Failed,
}

struct Shared {
    state: Vec<State>,
    stop: bool,
    computed: usize,
    finished: usize,
    summary: RunSummary,
    first_error: Option<Error>,
}

/// Runs every node of `plan`. Stops at the first failure unless `keep_going`; failures are in
/// [`RunSummary::error`], so that the caller can still report what finished.
pub fn run(plan: &Plan, store: &Store, opts: &RunOptions) -> RunSummary {
    let n = plan.nodes.len();
    let index: BTreeMap<&str, usize> = plan
        .nodes
        .iter()
        .enumerate()
        .map(|(i, n)| (n.hash.as_str(), i))
        .collect();
    let deps: Vec<Vec<usize>> = plan
        .nodes
        .iter()
        .map(|node| node.inputs.iter().map(|(_, h)| index[h.as_str()]).collect())
        .collect();
    let shared = Mutex::new(Shared {
        state: vec![State::Pending; n],
        stop: false,
        computed: 0,
        finished: 0,
        summary: RunSummary::default(),
        first_error: None,
    });
    let wake = Condvar::new();
    let bar = opts.progress.then(|| {
        let bar = indicatif::ProgressBar::new(n as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:30} {pos}/{len} stages, {elapsed} elapsed, ETA {eta} {msg}",
            )
            .expect("valid template"),
        );
        bar
    });
    let log = |line: String| match &bar {
        Some(bar) => bar.set_message(line),
        None => eprintln!("{line}"),
    };

    std::thread::scope(|scope| {
        for _ in 0..opts.jobs.max(1).min(n.max(1)) {
            scope.spawn(|| loop {
                let next = {
                    let mut s = shared.lock().expect("runner state");
                    loop {
                        if s.stop {
                            break None;
                        }
                        let ready = (0..n).find(|&i| {
                            s.state[i] == State::Pending
                                && deps[i].iter().all(|&d| s.state[d] == State::Done)
                        });
                        if let Some(i) = ready {
                            s.state[i] = State::Running;
                            break Some(i);
                        }
                        if !s.state.contains(&State::Running) {
                            break None;
                        }
                        s = wake.wait(s).expect("runner state");
                    }
                };
                let Some(i) = next else {
                    wake.notify_all();
                    return;
                };
                let node = &plan.nodes[i];
                let result = execute(store, plan, node);
                let mut s = shared.lock().expect("runner state");
                s.finished += 1;
                let at = format!("[{}/{n}]", s.finished);
                match result {
                    Ok((manifest, cached)) => {
                        s.state[i] = State::Done;
                        s.summary
                            .digests
                            .insert(node.hash.clone(), manifest.digest.clone());
                        let outcome = if cached {
                            log(format!(
                                "{at} cached   {} {} {}",
                                node.kind(),
                                node.short(),
                                node.users[0]
                            ));
                            Outcome::Cached
                        } else {
                            s.computed += 1;
                            log(format!(
                                "{at} computed {} {} {} ({:.2} s)",
                                node.kind(),
                                node.short(),
                                node.users[0],
                                manifest.wall_time_s
                            ));
                            Outcome::Computed {
                                wall_time_s: manifest.wall_time_s,
                            }
                        };
                        s.summary.outcomes.insert(node.hash.clone(), outcome);
                        if let Some(bar) = &bar {
                            bar.inc(1);
                        }
                        if !cached && opts.halt_after == Some(s.computed) {
                            eprintln!(
                                "halting after {} computed stage(s) (--halt-after)",
                                s.computed
                            );
                            std::process::abort();
                        }
                    }
                    Err(e) => {
                        s.state[i] = State::Failed;
                        log(format!(
                            "{at} FAILED   {} {} {}: {e}",
                            node.kind(),
                            node.short(),
                            node.users[0]
                        ));
                        s.summary
                            .outcomes
                            .insert(node.hash.clone(), Outcome::Failed(e.to_string()));
                        // Input errors (a corrupt artifact) stop the run whatever --keep-going says.
                        if !opts.keep_going || matches!(e, Error::Input(_)) {
                            s.stop = true;
                        }
                        if s.first_error.is_none() {
                            s.first_error = Some(e);
                        }
                    }
                }
                drop(s);
                wake.notify_all();
            });
        }
    });
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }
    let mut s = shared.into_inner().expect("runner state");
    for (i, node) in plan.nodes.iter().enumerate() {
        if s.state[i] != State::Done && s.state[i] != State::Failed {
            s.summary
                .outcomes
                .insert(node.hash.clone(), Outcome::Skipped);
        }
    }
    let failures = s.summary.count(|o| matches!(o, Outcome::Failed(_)));
    s.summary.error = match s.first_error {
        None => None,
        Some(e @ Error::Input(_)) => Some(e),
        Some(e) if failures == 1 => Some(e),
        Some(e) => Some(Error::Stages {
            count: failures,
            first: e.to_string(),
        }),
    };
    s.summary
}
