//! Executes a [`Plan`]: stages in dependency order, `--jobs N` independent stages at once,
//! each reused from the store when already computed, committed atomically when not.
//! Scheduling is kept apart from executing one stage ([`execute`]) so that an external
//! scheduler can run single stages.

mod store;
pub mod verify;

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::Path;
use std::sync::{Condvar, Mutex};
use std::time::Instant;

pub use store::{digests, read_manifest, verify_dir, write_manifest, Lock, Store};

use crate::artifact::{Frame, Manifest};
use crate::error::{Error, InputError, IoContext, Result};
use crate::plan::{Node, Plan};
use crate::rng::stage_seed;
use crate::stage::{Input, StageContext};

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
    /// Long stages save a checkpoint every this many episodes (0: never). Not part of any
    /// hash: a resumed stage ends with the bits of an uninterrupted one.
    pub checkpoint_every: usize,
    /// Estimated seconds per node of the plan (`plan::estimate`): the progress and its ETA
    /// count these instead of stages. `None`: every stage counts one.
    pub weights: Option<Vec<f64>>,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            jobs: std::thread::available_parallelism().map_or(1, |n| n.get()),
            keep_going: false,
            halt_after: None,
            checkpoint_every: DEFAULT_CHECKPOINT_EVERY,
            progress: std::io::stderr().is_terminal(),
            weights: None,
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
/// Episodes between checkpoints of a training stage by default: at the paper's budgets one
/// costs about a second (agent, optimiser, a 16384-transition replay), ten episodes minutes.
pub const DEFAULT_CHECKPOINT_EVERY: usize = 10;

pub fn execute(
    store: &Store,
    plan: &Plan,
    node: &Node,
    progress: &(dyn Fn(String) + Sync),
    checkpoint_every: usize,
) -> Result<(Manifest, bool)> {
    let attempt = || -> Result<(Manifest, bool)> {
        let ckpt_dir = checkpoint_dir(store, node);
        let spent = || crate::artifact::checkpoint::remove(&ckpt_dir);
        if store.has(node) {
            // A kill between the commit and this cleanup leaves a spent checkpoint behind.
            spent();
            let manifest = store.verify(node)?;
            reused_declared(node, &store.dir_of(node))?;
            return Ok((manifest, true));
        }
        let tmp = store.temp_dir(node)?;
        let ctx = StageContext {
            out_dir: &tmp,
            seed: stage_seed(&node.hash),
            inputs: inputs_of(store, plan, node),
            progress,
            checkpoint: (checkpoint_every > 0).then(|| crate::stage::Checkpointing {
                dir: ckpt_dir.clone(),
                every: checkpoint_every,
            }),
        };
        let start = Instant::now();
        let _running = crate::tensor::pool::Running::start();
        let ran = node
            .config
            .run(&ctx)
            .and_then(|()| check_declared(node, &tmp));
        if let Err(e) = ran {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
        let manifest = store.commit(node, &tmp, start.elapsed().as_secs_f64())?;
        spent();
        Ok((manifest, false))
    };
    attempt().map_err(|e| naming(node, e))
}

/// Errors other than bad input name the stage: kind, hash and the experiment, stage and grid
/// point that reach it.
fn naming(node: &Node, e: Error) -> Error {
    match e {
        Error::Input(_) => e,
        other => Error::Stage {
            stage: format!("{} {} ({})", node.kind(), node.short(), node.users[0]),
            source: Box::new(other),
        },
    }
}

/// A stage's checkpoint folder, `cache/<kind>/.ckpt-<hash>` (see [`crate::artifact::checkpoint`]).
fn checkpoint_dir(store: &Store, node: &Node) -> std::path::PathBuf {
    store
        .cache()
        .join(node.kind())
        .join(format!(".ckpt-{}", node.hash))
}

/// A stage's inputs by role, from the store.
fn inputs_of<'a>(store: &Store, plan: &'a Plan, node: &Node) -> BTreeMap<String, Input<'a>> {
    node.inputs
        .iter()
        .map(|(role, hash)| {
            let input = plan.node(hash).expect("inputs are in the plan");
            (
                role.clone(),
                Input {
                    dir: store.dir_of(input),
                    config: &input.config,
                },
            )
        })
        .collect()
}

/// Runs part `part` of a stage ([`crate::stage::Stage::parts`]) into its checkpoint folder,
/// where the stage itself finds it; nothing is committed. Inputs must be committed. `false`
/// when there was nothing to do: the stage is already in the store.
pub fn execute_part(
    store: &Store,
    plan: &Plan,
    node: &Node,
    part: usize,
    progress: &(dyn Fn(String) + Sync),
) -> Result<bool> {
    if store.has(node) {
        return Ok(false);
    }
    let ckpt_dir = checkpoint_dir(store, node);
    // A part writes no artifact: its output folder (one per part, as parts run side by side)
    // stays empty and is removed.
    let tmp = ckpt_dir.with_file_name(format!(".tmp-{}-part{part}", node.hash));
    std::fs::create_dir_all(&tmp)
        .ctx(|| format!("creating {}", tmp.display()))
        .map_err(|e| naming(node, e))?;
    let ctx = StageContext {
        out_dir: &tmp,
        seed: stage_seed(&node.hash),
        inputs: inputs_of(store, plan, node),
        progress,
        checkpoint: Some(crate::stage::Checkpointing {
            dir: ckpt_dir,
            every: DEFAULT_CHECKPOINT_EVERY,
        }),
    };
    let _running = crate::tensor::pool::Running::start();
    let ran = node.config.run_part(&ctx, part);
    let _ = std::fs::remove_dir_all(&tmp);
    ran.map(|()| true).map_err(|e| naming(node, e))
}

/// A stage writes what it declares: every declared table, with exactly its declared columns
/// (the report and the spec checks rely on the declaration).
fn check_declared(node: &Node, dir: &Path) -> Result<()> {
    for (table, columns) in node.config.files() {
        let path = dir.join(format!("{table}.parquet"));
        if !path.is_file() {
            return Err(Error::failed(format!(
                "declared table `{table}` was not written"
            )));
        }
        let written = Frame::parquet_columns(&path)?;
        if written != columns {
            return Err(Error::failed(format!(
                "table `{table}` has columns {written:?}, declared {columns:?}"
            )));
        }
    }
    Ok(())
}

/// A reused artifact holds what its kind declares now: a declared table or column it lacks
/// means the code changed its output without bumping the kind's `VERSION` (the hash still
/// names the old result). An input error (exit code 2, the run stops, nothing is rendered)
/// naming the stage, the file and the column, instead of a panic in the report later.
fn reused_declared(node: &Node, dir: &Path) -> Result<()> {
    let stage = format!("{} {} ({})", node.kind(), node.short(), node.users[0]);
    let hint = format!(
        "the code declares more than this cached artifact holds: bump `VERSION` of kind {} \
         (or remove {} to recompute it)",
        node.kind(),
        dir.display()
    );
    for (table, columns) in node.config.files() {
        let path = dir.join(format!("{table}.parquet"));
        if !path.is_file() {
            return Err(InputError::at_path(
                &path,
                format!("stage {stage}: lacks the declared table `{table}`; {hint}"),
            )
            .into());
        }
        let written = Frame::parquet_columns(&path)?;
        if let Some(missing) = columns.iter().find(|c| !written.contains(c)) {
            return Err(InputError::at_path(
                &path,
                format!("stage {stage}: lacks the declared column `{missing}`; {hint}"),
            )
            .into());
        }
    }
    Ok(())
}

#[derive(Clone, Copy, PartialEq)]
enum State {
    Pending,
    Running,
    Done,
    Failed,
}

/// What the workers share, behind one mutex.
struct Shared {
    state: Vec<State>,
    stop: bool,
    computed: usize,
    finished: usize,
    summary: RunSummary,
    first_error: Option<Error>,
}

/// How often a running stage's progress is printed without a terminal.
const STAGE_LINE_EVERY: std::time::Duration = std::time::Duration::from_secs(30);

/// Progress on a terminal (a bar) or as log lines, counted in stages or, with weights, in
/// estimated seconds (so that the ETA of a run whose stages take 10 ms and 10 min means
/// something).
struct Progress {
    bar: Option<indicatif::ProgressBar>,
    /// Milliseconds of estimate per node (1 per node without weights).
    units: Vec<u64>,
    total: u64,
    done: std::sync::atomic::AtomicU64,
}

impl Progress {
    fn new(enabled: bool, stages: usize, weights: Option<&[f64]>) -> Progress {
        let units: Vec<u64> = match weights {
            Some(w) => w
                .iter()
                .map(|s| (s * 1e3).round().max(0.0) as u64)
                .collect(),
            None => vec![1; stages],
        };
        let total = units.iter().sum::<u64>().max(1);
        let bar = enabled.then(|| {
            let bar = indicatif::ProgressBar::new(total);
            let template = if weights.is_some() {
                "{bar:30} {percent} % of the estimate, {elapsed} elapsed, ETA {eta} {msg}"
            } else {
                "{bar:30} {pos}/{len} stages, {elapsed} elapsed, ETA {eta} {msg}"
            };
            bar.set_style(
                indicatif::ProgressStyle::with_template(template).expect("valid template"),
            );
            bar
        });
        Progress {
            bar,
            units,
            total,
            done: std::sync::atomic::AtomicU64::new(0),
        }
    }

    /// Node `i` finished: its share of the whole, in percent of the estimate so far.
    fn finished(&self, i: usize) -> f64 {
        use std::sync::atomic::Ordering;
        let u = self.units.get(i).copied().unwrap_or(0);
        if let Some(bar) = &self.bar {
            bar.inc(u);
        }
        let done = self.done.fetch_add(u, Ordering::SeqCst) + u;
        100.0 * done as f64 / self.total as f64
    }

    fn log(&self, line: String) {
        match &self.bar {
            Some(bar) => bar.set_message(line),
            None => eprintln!("{line}"),
        }
    }

    /// A running stage's own progress: on the bar at once, as a log line at most every
    /// [`STAGE_LINE_EVERY`] (`last`: when this stage last printed one).
    fn stage_line(&self, who: &str, line: &str, last: &Mutex<Instant>) {
        match &self.bar {
            Some(bar) => bar.set_message(format!("{who}: {line}")),
            None => {
                let mut last = last.lock().expect("progress clock");
                if last.elapsed() >= STAGE_LINE_EVERY {
                    *last = Instant::now();
                    eprintln!("         {who}: {line}");
                }
            }
        }
    }
}

/// Runs every node of `plan`. Stops at the first failure unless `keep_going`; failures are in
/// [`RunSummary::error`], so that the caller can still report what finished.
pub fn run(plan: &Plan, store: &Store, opts: &RunOptions) -> RunSummary {
    let n = plan.nodes.len();
    let deps = plan.deps();
    let shared = Mutex::new(Shared {
        state: vec![State::Pending; n],
        stop: false,
        computed: 0,
        finished: 0,
        summary: RunSummary::default(),
        first_error: None,
    });
    let wake = Condvar::new();
    let progress = Progress::new(opts.progress, n, opts.weights.as_deref());
    std::thread::scope(|scope| {
        for _ in 0..opts.jobs.max(1).min(n.max(1)) {
            scope.spawn(|| {
                while let Some(i) = next_ready(&shared, &wake, &deps) {
                    let node = &plan.nodes[i];
                    let who = format!("{} {} {}", node.kind(), node.short(), node.users[0]);
                    let last = Mutex::new(Instant::now());
                    let report = |line: String| progress.stage_line(&who, &line, &last);
                    let result = execute(store, plan, node, &report, opts.checkpoint_every);
                    let mut s = shared.lock().expect("runner state");
                    record(&mut s, plan, i, result, opts, &progress);
                    drop(s);
                    wake.notify_all();
                }
                wake.notify_all();
            });
        }
    });
    if let Some(bar) = &progress.bar {
        bar.finish_and_clear();
    }
    finish(plan, shared.into_inner().expect("runner state"))
}

/// Waits for a pending node whose inputs are done and marks it running; `None` when nothing is
/// left to start (all done, or the run stopped).
fn next_ready(shared: &Mutex<Shared>, wake: &Condvar, deps: &[Vec<usize>]) -> Option<usize> {
    let mut s = shared.lock().expect("runner state");
    loop {
        if s.stop {
            return None;
        }
        let ready = (0..deps.len()).find(|&i| {
            s.state[i] == State::Pending && deps[i].iter().all(|&d| s.state[d] == State::Done)
        });
        if let Some(i) = ready {
            s.state[i] = State::Running;
            return Some(i);
        }
        if !s.state.contains(&State::Running) {
            return None;
        }
        s = wake.wait(s).expect("runner state");
    }
}

/// Records how node `i` ended, logs it, and decides whether the run stops.
fn record(
    s: &mut Shared,
    plan: &Plan,
    i: usize,
    result: Result<(Manifest, bool)>,
    opts: &RunOptions,
    progress: &Progress,
) {
    let node = &plan.nodes[i];
    s.finished += 1;
    let at = format!("[{}/{}]", s.finished, plan.nodes.len());
    let share = progress.finished(i);
    let of_estimate = if opts.weights.is_some() {
        format!(", {share:.0} % of the estimate done")
    } else {
        String::new()
    };
    let who = format!("{} {} {}", node.kind(), node.short(), node.users[0]);
    match result {
        Ok((manifest, cached)) => {
            s.state[i] = State::Done;
            s.summary
                .digests
                .insert(node.hash.clone(), manifest.digest.clone());
            let outcome = if cached {
                progress.log(format!("{at} cached   {who}"));
                Outcome::Cached
            } else {
                s.computed += 1;
                progress.log(format!(
                    "{at} computed {who} ({:.2} s{of_estimate})",
                    manifest.wall_time_s
                ));
                Outcome::Computed {
                    wall_time_s: manifest.wall_time_s,
                }
            };
            s.summary.outcomes.insert(node.hash.clone(), outcome);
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
            progress.log(format!("{at} FAILED   {who}: {}", e.chain()));
            s.summary
                .outcomes
                .insert(node.hash.clone(), Outcome::Failed(e.chain()));
            // Input errors (a corrupt artifact) stop the run whatever --keep-going says.
            if !opts.keep_going || matches!(e, Error::Input(_)) {
                s.stop = true;
            }
            if s.first_error.is_none() {
                s.first_error = Some(e);
            }
        }
    }
}

/// Marks what never ran as skipped and summarises the failures.
fn finish(plan: &Plan, mut s: Shared) -> RunSummary {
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
            first: e.chain(),
        }),
    };
    s.summary
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::{self, Profile};

    /// The gait_table node of the expert-gait spec, and a scratch folder.
    fn gait_node() -> (Node, std::path::PathBuf) {
        let exp = spec::load(
            Path::new("experiments/expert_gait.toml"),
            Profile::Quick,
            &[],
        )
        .expect("the spec loads");
        let plan = Plan::build(&[exp]);
        let node = plan
            .nodes
            .iter()
            .find(|n| n.kind() == "gait_table")
            .expect("a gait_table stage")
            .clone();
        let dir = std::env::temp_dir().join(format!("softq-declared-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        (node, dir)
    }

    #[test]
    fn a_stage_must_write_the_tables_it_declares() {
        let (node, dir) = gait_node();
        let missing = check_declared(&node, &dir).unwrap_err().chain();
        assert_eq!(missing, "declared table `table` was not written");

        let (_, columns) = &node.config.files()[0];
        let mut frame = Frame::new();
        for c in columns.iter().rev() {
            frame.push_f64(c, vec![0.0]);
        }
        frame.write(&dir, "table").unwrap();
        let reordered = check_declared(&node, &dir).unwrap_err().chain();
        assert!(
            reordered.starts_with("table `table` has columns [\"d_c_rl_mm\""),
            "{reordered}"
        );

        let mut frame = Frame::new();
        for c in columns {
            frame.push_f64(c, vec![0.0]);
        }
        frame.write(&dir, "table").unwrap();
        check_declared(&node, &dir).expect("exactly the declared columns");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
