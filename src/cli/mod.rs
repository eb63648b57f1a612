//! The command line: `softq list | check | plan | run | reproduce | verify | diff | migrate | report | clean | bench`.

mod commands;
use commands::*;

use std::path::{Path, PathBuf};

use clap::{Args, Parser, Subcommand};

use crate::bench::CostModel;
use crate::error::{Error, InputError, IoContext, Result};
use crate::input::domain::Domain;
use crate::plan::estimate::Estimate;
use crate::plan::Plan;
use crate::report::diff::Run;
use crate::report::{self, Paths, ReportEntry};
use crate::runner::{self, Lock, Outcome, RunOptions, Store};
use crate::spec::{self, Experiment, Profile};
use crate::stage::EnvConfig;
use crate::stage::{CollectStageConfig, FitStageConfig, Registered, TrainStageConfig};

#[derive(Parser, Debug)]
#[command(
    name = "softq",
    version,
    about = "Reproduce the SoftQ MBRL gait-control paper, deterministically"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
    /// Results folder: the artifact cache, per-experiment tables and REPORT.md.
    #[arg(long, global = true, default_value = "results")]
    pub results: PathBuf,
    /// Figures folder.
    #[arg(long, global = true, default_value = "figures")]
    pub figures: PathBuf,
    /// Folder of experiment specs used by `list`, `reproduce` and `report`.
    #[arg(long, global = true, default_value = "experiments")]
    pub experiments: PathBuf,
    /// Threads inside a stage (products split by output rows; results do not depend on it).
    /// One pool shared by every stage that runs at once (`--jobs`). Default: the cores divided
    /// by the stages running at that moment (at least 1), so that stages running side by side
    /// do not wait on each other's threads.
    #[arg(long, global = true, value_parser = whole_in(flags::THREADS))]
    pub threads: Option<usize>,
}

/// A cluster scheduler `plan --emit` writes a submission script for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Scheduler {
    Slurm,
}

#[derive(Args, Debug, Clone)]
pub struct SpecArgs {
    /// Profile: paper, standard or quick.
    #[arg(long, value_enum, default_value_t = Profile::Standard)]
    pub profile: Profile,
    /// Override a spec value, e.g. `--set stage.gait.periods=3` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
}

#[derive(Args, Debug, Clone)]
pub struct ExecArgs {
    /// Stages run in parallel (default: number of cores).
    #[arg(long, short, value_parser = whole_in(flags::JOBS))]
    pub jobs: Option<usize>,
    /// After a stage fails, finish every stage that does not depend on it.
    #[arg(long)]
    pub keep_going: bool,
    /// Testing aid: abort after this many stages were computed, as a kill would.
    #[arg(long, hide = true, value_parser = whole_in(flags::HALT_AFTER))]
    pub halt_after: Option<usize>,
    /// Training stages save a checkpoint every N episodes (0: never); a stage restarted after
    /// a kill continues from its last one, to the same bits.
    #[arg(long, value_name = "N", default_value_t = runner::DEFAULT_CHECKPOINT_EVERY,
          value_parser = whole_in(flags::CHECKPOINT_EVERY))]
    pub checkpoint_every: usize,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// List the experiments and the paper artifacts they reproduce.
    List,
    /// Validate spec files without running anything.
    Check {
        #[arg(required = true)]
        files: Vec<PathBuf>,
        #[command(flatten)]
        spec: SpecArgs,
    },
    /// Print the stage DAG of one spec or several (`experiments/*.toml`: the whole run, its
    /// shared stages once): each stage, its hash prefix, cached or to run, and the price.
    Plan {
        #[arg(required = true)]
        files: Vec<PathBuf>,
        #[command(flatten)]
        spec: SpecArgs,
        /// Instead, print a script that submits the stages to run to a cluster: `slurm` (one
        /// job array per dependency wave, `afterok` between waves, then a job that renders).
        #[arg(long, value_enum, value_name = "SCHEDULER")]
        emit: Option<Scheduler>,
        /// Price the run for this many jobs at once (default: the cores).
        #[arg(long, short, value_parser = whole_in(flags::JOBS))]
        jobs: Option<usize>,
    },
    /// Run experiments and render their tables and figures.
    Run {
        #[arg(required = true)]
        files: Vec<PathBuf>,
        #[command(flatten)]
        spec: SpecArgs,
        #[command(flatten)]
        exec: ExecArgs,
        /// Run exactly this one stage of the plan (a hash or a unique prefix of one), whose
        /// inputs must be in the store; nothing is rendered. What a cluster job runs: no lock
        /// on the results folder, one lock per stage, so jobs on a shared folder run side by side.
        #[arg(long, value_name = "HASH")]
        stage: Option<String>,
        /// With `--stage`: run only this part of it (a collection's block of 100 sequences,
        /// counted from 0), saved in its checkpoint folder for the stage to find; what a job of
        /// `plan --emit slurm`'s part arrays runs. Nothing is committed.
        #[arg(long, value_name = "K", requires = "stage", value_parser = whole_in(flags::PART))]
        part: Option<usize>,
    },
    /// Run every experiment in the experiments folder, then write the report.
    Reproduce {
        /// Profile: paper, standard or quick.
        #[arg(long, value_enum, default_value_t = Profile::Standard)]
        profile: Profile,
        #[command(flatten)]
        exec: ExecArgs,
        /// Afterwards compare with the reference run (`softq diff`) and exit 1 when a stage
        /// digest or a claim verdict differs.
        #[arg(long)]
        check: bool,
        /// The reference of `--check`: a results folder, or `git:REV` for the results folder as
        /// committed at REV (a results folder outside the repository: ./results as committed).
        #[arg(long, default_value = "git:HEAD", value_name = "RUN")]
        reference: String,
        /// Only this experiment (repeatable); REPORT.md still covers every experiment, the
        /// others as their last render committed them (marked).
        #[arg(long = "experiment", value_name = "NAME")]
        only: Vec<String>,
        /// Only the experiments that reproduce a figure or table of the paper (their
        /// `reproduces` names a Fig., a Table or a §), not the diagnoses and checks.
        #[arg(long)]
        paper: bool,
    },
    /// Recompute a seeded random sample of the reference run's stages (with the inputs they
    /// need) in a fresh folder, within a time budget priced as `plan` prices it, and compare
    /// each digest with the reference's `digests.csv`: exit 1 on any difference.
    Verify {
        /// Wall time to spend, e.g. `30m`, `2h`, `90s` (the estimate, not a deadline).
        #[arg(long, default_value = "30m", value_parser = duration_s)]
        budget: f64,
        /// Seed of the sample (the same seed draws the same stages).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The run to check: a results folder, or `git:REV` for the results folder as
        /// committed at REV.
        #[arg(long, default_value = "git:HEAD", value_name = "RUN")]
        reference: String,
        /// Profile the reference was run with.
        #[arg(long, value_enum, default_value_t = Profile::Standard)]
        profile: Profile,
        /// Folder to recompute in (default: a new folder under the system's temporary one);
        /// it must not hold a cache already.
        #[arg(long, value_name = "DIR")]
        into: Option<PathBuf>,
        #[command(flatten)]
        exec: ExecArgs,
    },
    /// Compare two runs: stage digests, claim verdicts and every table cell, as Markdown.
    Diff {
        /// The reference: a results folder or `git:REV` (default: the committed results).
        #[arg(default_value = "git:HEAD")]
        a: String,
        /// The run compared with it (default: the results folder).
        b: Option<String>,
    },
    /// Rewrite the results folder's `digests.csv` files so that stage digests name data, not
    /// file bytes, from the artifacts in a store (nothing is computed): a cached stage with
    /// the recorded bytes takes its data digest, an uncached one keeps its digest of bytes.
    Migrate {
        /// Results folder whose cache holds the artifacts (default: --results).
        #[arg(long, value_name = "DIR")]
        store: Option<PathBuf>,
    },
    /// Render tables, figures and REPORT.md from what is already computed.
    Report {
        /// Profile: paper, standard or quick.
        #[arg(long, value_enum, default_value_t = Profile::Standard)]
        profile: Profile,
    },
    /// Delete the artifact cache (with --all also rendered tables, figures and REPORT.md).
    Clean {
        #[arg(long)]
        all: bool,
    },
    /// Measure performance (nothing is written to results/).
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
}

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Real-time factor of the simulator under the expert gait, one core.
    Sim {
        /// Robot file.
        #[arg(long, default_value = "robots/softq.toml")]
        robot: PathBuf,
        /// Simulated seconds per repeat.
        #[arg(long, default_value_t = 20.0, value_parser = real_in(flags::SECONDS))]
        seconds: f64,
        /// Repeats (the median is reported).
        #[arg(long, default_value_t = 5, value_parser = whole_in(flags::REPEATS))]
        repeats: usize,
        /// Also measure cheaper physics settings (fewer iterations, segments) beside it.
        #[arg(long)]
        sweep: bool,
        /// One JSON object on stdout instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Surrogate environment steps per second (single and batched) against the simulator's.
    Surrogate {
        /// Robot file.
        #[arg(long, default_value = "robots/softq.toml")]
        robot: PathBuf,
        /// One JSON object on stdout instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Training steps per second of the real training loop (MBRL on a DNN surrogate, MFRL on
    /// the simulator; batch 256, paper networks), one job and several at once, and where each
    /// step's time goes.
    Train {
        /// Robot file.
        #[arg(long, default_value = "robots/softq.toml")]
        robot: PathBuf,
        /// Timed episodes (100 steps each) per regime and job, after 10 warm-up episodes.
        #[arg(long, default_value_t = 20, value_parser = whole_in(flags::EPISODES))]
        episodes: usize,
        /// Jobs of one thread at once, and threads of one job, in the second and third
        /// measurements (default: the cores).
        #[arg(long, value_parser = whole_in(flags::JOBS))]
        jobs: Option<usize>,
        /// One JSON object on stdout instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Milliseconds per SAC update with the paper's networks at batch 256 and 4096, on one
    /// thread and on `--threads` (default all cores).
    Sac {
        /// One JSON object on stdout instead of the table.
        #[arg(long)]
        json: bool,
        /// Also time each product shape of a one-thread update (where the update's time
        /// goes, against the peak).
        #[arg(long)]
        shapes: bool,
        /// Also time the update at batch 256 and 4096 with each of these blocks of rows
        /// (comma-separated; the agents' updates taken in turn, so that a busy host's drift
        /// falls on every size alike; their bits checked equal).
        #[arg(long, value_delimiter = ',', value_parser = whole_in(flags::BLOCK_ROWS))]
        blocks: Vec<usize>,
    },
}

fn load_all(files: &[PathBuf], profile: Profile, sets: &[String]) -> Result<Vec<Experiment>> {
    let mut experiments: Vec<Experiment> = Vec::new();
    for file in files {
        let exp = spec::load(file, profile, sets)?;
        if let Some(other) = experiments.iter().find(|e| e.name == exp.name) {
            return Err(InputError::at_path(
                file,
                format!(
                    "experiment name `{}` is also used by {}, expected unique names",
                    exp.name,
                    other.path.display()
                ),
            )
            .into());
        }
        experiments.push(exp);
    }
    Ok(experiments)
}

/// The experiments `reproduce` runs: those named by `--experiment` (each must exist), or with
/// `--paper` those that reproduce a paper artifact, or all.
/// The experiments `--experiment` and `--paper` choose, and the others.
fn chosen(
    all: Vec<Experiment>,
    only: &[String],
    paper: bool,
) -> Result<(Vec<Experiment>, Vec<Experiment>)> {
    for name in only {
        if !all.iter().any(|e| &e.name == name) {
            let names: Vec<&str> = all.iter().map(|e| e.name.as_str()).collect();
            let hint = crate::input::did_you_mean(name, names.iter().copied())
                .map(|s| format!(" (did you mean `{s}`?)"))
                .unwrap_or_default();
            return Err(InputError::bare(format!(
                "--experiment: no experiment `{name}`{hint}, expected one of {}",
                names.join(", ")
            ))
            .into());
        }
    }
    Ok(all.into_iter().partition(|e| {
        (only.is_empty() || only.contains(&e.name)) && (!paper || reproduces_the_paper(e))
    }))
}

/// Whether an experiment reproduces a figure or table of the paper (not a diagnosis or check).
pub fn reproduces_the_paper(e: &Experiment) -> bool {
    e.reproduces
        .iter()
        .any(|r| r.starts_with("Fig.") || r.starts_with("Table") || r.starts_with('§'))
}

/// Spec files of the experiments folder, sorted by name.
pub fn spec_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| InputError::at_path(dir, format!("cannot read experiments folder: {e}")))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    Ok(files)
}

fn options(exec: &ExecArgs) -> RunOptions {
    let mut opts = RunOptions {
        keep_going: exec.keep_going,
        halt_after: exec.halt_after,
        checkpoint_every: exec.checkpoint_every,
        ..RunOptions::default()
    };
    if let Some(j) = exec.jobs {
        opts.jobs = j; // >= 1: flags::JOBS
    }
    opts
}

/// Writes REPORT.md and, when the results are the default folder of a standard-profile run
/// (what `results/` commits) and `README.md` here has the verdict block's markers, that block
/// (`report::readme`).
fn write_report_and_readme(cli: &Cli, entries: &[ReportEntry]) -> Result<()> {
    println!(
        "wrote {}",
        report::write_report(entries, &paths(cli))?.display()
    );
    let every = spec_files(&cli.experiments)?.len() == entries.len();
    let readme = Path::new("README.md");
    if !every {
        return Ok(());
    }
    let standard = entries
        .iter()
        .all(|e| e.experiment.profile == Profile::Standard);
    if cli.results != Path::new("results") || !standard || !readme.is_file() {
        return Ok(());
    }
    let text = std::fs::read_to_string(readme).ctx(|| "reading README.md".to_string())?;
    let experiments: Vec<Experiment> = entries.iter().map(|e| e.experiment.clone()).collect();
    let block = report::readme::summary(&experiments, &cli.results)?;
    if let Some(new) = report::readme::with_block(&text, &block) {
        if new != text {
            crate::artifact::write_atomic(readme, new.as_bytes())?;
            println!("wrote the verdicts in README.md");
        }
    }
    Ok(())
}

/// Runs the plan of `experiments`, renders each complete experiment, optionally REPORT.md.
fn run_and_render(
    cli: &Cli,
    experiments: Vec<Experiment>,
    exec: &ExecArgs,
    report_with: Option<Vec<Experiment>>,
) -> Result<()> {
    let plan = Plan::build(&experiments);
    let store = Store::new(&cli.results);
    let _lock = Lock::acquire(&cli.results)?;
    let mut opts = options(exec);
    // Priced before it starts; the progress (and its ETA) weighted by the estimate.
    let estimate = Estimate::of(&plan, |n| !store.has(n), &mut CostModel::default());
    for line in estimate.lines(&plan, opts.jobs) {
        println!("{line}");
    }
    opts.weights = Some(estimate.seconds.clone());
    let start = std::time::Instant::now();
    let summary = runner::run(&plan, &store, &opts);
    // Bad input (a corrupt or stale cached artifact): exit code 2 and nothing rendered.
    if matches!(summary.error, Some(Error::Input(_))) {
        return Err(summary.error.expect("an input error"));
    }
    let computed = summary.count(|o| matches!(o, Outcome::Computed { .. }));
    let cached = summary.count(|o| *o == Outcome::Cached);
    println!(
        "{} stage(s): {computed} computed, {cached} cached; wall time {} (estimate {})",
        plan.nodes.len(),
        crate::plan::estimate::duration(start.elapsed().as_secs_f64()),
        crate::plan::estimate::duration(estimate.wall(&plan, opts.jobs))
    );
    for line in measured_beside_estimate(&plan, &summary, &estimate) {
        println!("{line}");
    }
    let entries = render_all(cli, experiments, &plan, &store, false)?;
    if let Some(others) = report_with {
        let entries = with_committed(cli, entries, others)?;
        write_report_and_readme(cli, &entries)?;
    }
    match summary.error {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// `entries` and, for REPORT.md to cover every experiment, `others` (not run now) as their
/// last render committed them, in the experiments folder's order.
fn with_committed(
    cli: &Cli,
    mut entries: Vec<ReportEntry>,
    others: Vec<Experiment>,
) -> Result<Vec<ReportEntry>> {
    let plan = Plan::build(&others);
    for (exp, eplan) in others.into_iter().zip(&plan.experiments) {
        let committed = report::committed(&exp, eplan, &cli.results)?;
        entries.push(ReportEntry {
            experiment: exp,
            rendered: None,
            committed,
        });
    }
    // `spec_files` sorts by path.
    entries.sort_by(|a, b| a.experiment.path.cmp(&b.experiment.path));
    Ok(entries)
}

fn paths(cli: &Cli) -> Paths {
    Paths {
        results: cli.results.clone(),
        figures: cli.figures.clone(),
    }
}

/// Renders every experiment whose stages are all in the store (verifying their artifacts
/// first when `verify`: the runner has not just checked them).
fn render_all(
    cli: &Cli,
    experiments: Vec<Experiment>,
    plan: &Plan,
    store: &Store,
    verify: bool,
) -> Result<Vec<ReportEntry>> {
    let mut entries = Vec::new();
    for (exp, eplan) in experiments.into_iter().zip(&plan.experiments) {
        // Every grid point whose stages are all committed; the others (failed or not run yet)
        // are left out and named in the summary.
        let rendered = match report::complete_part(&exp, eplan, plan, store) {
            Some((part, part_plan, missing)) => {
                if verify {
                    for hash in part_plan.points.iter().flat_map(|p| p.values()) {
                        store.verify(plan.node(hash).expect("planned"))?;
                    }
                }
                let r = report::render_experiment(
                    &part,
                    &part_plan,
                    plan,
                    store,
                    &paths(cli),
                    &missing,
                )?;
                for path in r.tables.iter().chain(&r.figures) {
                    println!("wrote {}", path.display());
                }
                Some(r)
            }
            None => None,
        };
        // Not in this cache: what an earlier render committed stands in REPORT.md, marked.
        let committed = match rendered {
            Some(_) => None,
            None => report::committed(&exp, eplan, &cli.results)?,
        };
        entries.push(ReportEntry {
            experiment: exp,
            rendered,
            committed,
        });
    }
    Ok(entries)
}

/// The domain of every number a flag takes, the rule spec keys follow
/// ([`crate::input::domain`]); `--jobs 0` and `--threads 0` are errors alike.
pub mod flags {
    use crate::input::domain::{Domain, MANY};

    pub const THREADS: Domain = Domain::count(4096);
    pub const JOBS: Domain = Domain::count(4096);
    pub const HALT_AFTER: Domain = Domain::whole(MANY);
    pub const CHECKPOINT_EVERY: Domain = Domain::whole_or_zero(MANY, "never");
    pub const SECONDS: Domain = Domain::POSITIVE;
    pub const REPEATS: Domain = Domain::count(10_000);
    pub const EPISODES: Domain = Domain::count(MANY);
    pub const PART: Domain = Domain::whole(MANY);
    pub const BLOCK_ROWS: Domain = Domain::count(MANY);

    /// Every flag's domain, by name (for the test that walks them).
    pub const ALL: &[(&str, Domain)] = &[
        ("--threads", THREADS),
        ("--jobs", JOBS),
        ("--halt-after", HALT_AFTER),
        ("--checkpoint-every", CHECKPOINT_EVERY),
        ("bench sim --seconds", SECONDS),
        ("bench sim --repeats", REPEATS),
        ("bench train --episodes", EPISODES),
        ("run --part", PART),
        ("bench sac --blocks", BLOCK_ROWS),
    ];
}

/// A flag's whole number, checked against `domain` (clap reports the error, exit code 2).
fn whole_in(domain: Domain) -> impl Fn(&str) -> std::result::Result<usize, String> + Clone {
    move |text| match text.parse::<i64>() {
        Ok(v) if domain.admits(v as f64, true) => Ok(v as usize),
        _ => Err(format!("expected {}, found {text}", domain.describe())),
    }
}

/// A duration flag (`30m`, `2h`, `90s`, `45` = seconds) in seconds, > 0.
fn duration_s(text: &str) -> std::result::Result<f64, String> {
    let (number, unit) = match text.char_indices().find(|(_, c)| c.is_ascii_alphabetic()) {
        Some((i, _)) => text.split_at(i),
        None => (text, "s"),
    };
    let scale = match unit {
        "s" => 1.0,
        "m" | "min" => 60.0,
        "h" => 3600.0,
        _ => {
            return Err(format!(
                "expected a duration such as 30m, 2h or 90s, found {text}"
            ))
        }
    };
    match number.parse::<f64>() {
        Ok(v) if Domain::POSITIVE.admits(v, false) => Ok(v * scale),
        _ => Err(format!(
            "expected a duration > 0 such as 30m, 2h or 90s, found {text}"
        )),
    }
}

/// A flag's real number, checked against `domain`.
fn real_in(domain: Domain) -> impl Fn(&str) -> std::result::Result<f64, String> + Clone {
    move |text| match text.parse::<f64>() {
        Ok(v) if domain.admits(v, false) => Ok(v),
        _ => Err(format!("expected {}, found {text}", domain.describe())),
    }
}

pub fn execute(cli: &Cli) -> Result<()> {
    if let Some(n) = cli.threads {
        crate::tensor::pool::set_threads(n); // >= 1: flags::THREADS
    }
    match &cli.command {
        Command::List => list(cli),
        Command::Check { files, spec } => check(files, spec),
        Command::Migrate { store } => {
            let store = Store::new(store.as_deref().unwrap_or(&cli.results));
            let _lock = Lock::acquire(&cli.results)?;
            let m = report::migrate::migrate(&cli.results, &store)?;
            println!(
                "migrate: {} digests.csv file(s) in {}: {} stage row(s) named by data ({} cached manifest(s) upgraded), {} left with a digest of file bytes (not in {}); no stage computed",
                m.files,
                cli.results.display(),
                m.by_data,
                m.manifests_upgraded,
                m.by_bytes,
                store.cache().display()
            );
            Ok(())
        }
        Command::Plan {
            files,
            spec,
            emit,
            jobs,
        } => match emit {
            None => plan(cli, files, spec, *jobs),
            Some(Scheduler::Slurm) => emit_slurm(cli, files, spec),
        },
        Command::Run {
            files,
            spec,
            exec,
            stage: Some(hash),
            part,
        } => {
            let experiments = load_all(files, spec.profile, &spec.sets)?;
            run_one_stage(cli, &experiments, hash, *part, exec.checkpoint_every)
        }
        Command::Run {
            files,
            spec,
            exec,
            stage: None,
            ..
        } => {
            let experiments = load_all(files, spec.profile, &spec.sets)?;
            run_and_render(cli, experiments, exec, None)
        }
        Command::Reproduce {
            profile,
            exec,
            check,
            reference,
            only,
            paper,
        } => {
            let all = load_all(&spec_files(&cli.experiments)?, *profile, &[])?;
            let (experiments, others) = chosen(all, only, *paper)?;
            // A run of some experiments is checked against those of the reference.
            let subset: Option<Vec<String>> = (!only.is_empty() || *paper)
                .then(|| experiments.iter().map(|e| e.name.clone()).collect());
            // The reference is read before any stage runs (a run of hours should not end on
            // a reference it cannot read), with the results folder made first, as the run
            // would: a new folder inside the repository is compared with its committed self.
            let reference = if *check {
                std::fs::create_dir_all(&cli.results)
                    .ctx(|| format!("creating {}", cli.results.display()))?;
                let reference = Run::parse(reference, &cli.results);
                reference.readable()?;
                Some(reference)
            } else {
                None
            };
            run_and_render(cli, experiments, exec, Some(others))?;
            if let Some(reference) = reference {
                let results = Run::Dir(cli.results.clone());
                let d = report::diff::diff(&reference, &results, subset.as_deref())?;
                print!("{}", d.markdown);
                if d.differs() {
                    return Err(Error::Failed(format!(
                        "reproduce --check: {} stage(s) and {} claim verdict(s) differ from the reference",
                        d.stages_changed, d.verdicts_changed
                    )));
                }
                println!("reproduce --check: identical to the reference");
            }
            Ok(())
        }
        Command::Verify {
            budget,
            seed,
            reference,
            profile,
            into,
            exec,
        } => verify(
            cli,
            *budget,
            *seed,
            reference,
            *profile,
            into.as_deref(),
            exec,
        ),
        Command::Diff { a, b } => {
            let a = Run::parse(a, &cli.results);
            let b = match b {
                Some(b) => Run::parse(b, &cli.results),
                None => Run::Dir(cli.results.clone()),
            };
            print!("{}", report::diff::diff(&a, &b, None)?.markdown);
            Ok(())
        }
        Command::Report { profile } => {
            let experiments = load_all(&spec_files(&cli.experiments)?, *profile, &[])?;
            let plan = Plan::build(&experiments);
            let store = Store::new(&cli.results);
            let _lock = Lock::acquire(&cli.results)?;
            let entries = render_all(cli, experiments, &plan, &store, true)?;
            write_report_and_readme(cli, &entries)
        }
        Command::Bench { what } => bench(what),
        Command::Clean { all } => clean(cli, *all),
    }
}

fn list(cli: &Cli) -> Result<()> {
    for file in spec_files(&cli.experiments)? {
        let exp = spec::load(&file, Profile::Standard, &[])?;
        println!(
            "{:<28} {:<40} {}",
            exp.name,
            exp.reproduces.join(", "),
            exp.title
        );
    }
    Ok(())
}

/// Validates the chosen profile first (its errors are the ones the user asked about), then the
/// others, so that a broken override in `paper` is caught before an hours-long run.
fn check(files: &[PathBuf], spec: &SpecArgs) -> Result<()> {
    let chosen = spec.profile;
    let experiments = load_all(files, chosen, &spec.sets)?;
    for other in Profile::ALL.into_iter().filter(|p| *p != chosen) {
        load_all(files, other, &spec.sets)?;
    }
    for exp in experiments {
        let stages: usize = exp.points.iter().map(|p| p.stages.len()).sum();
        println!(
            "{}: ok ({} grid point(s), {stages} stage instance(s) in profile {}; all profiles valid)",
            exp.path.display(),
            exp.points.len(),
            exp.profile
        );
    }
    Ok(())
}

fn bench(what: &BenchCommand) -> Result<()> {
    match what {
        BenchCommand::Sim {
            robot,
            seconds,
            repeats,
            sweep,
            json,
        } => {
            if !(seconds.is_finite() && *seconds > 0.0) || *repeats == 0 {
                return Err(InputError::bare(
                    "bench sim: expected --seconds > 0 and --repeats >= 1",
                )
                .into());
            }
            crate::bench::bench_sim(robot, *seconds, *repeats, *sweep, *json)
        }
        BenchCommand::Sac {
            json,
            shapes,
            blocks,
        } => crate::bench::bench_sac(*json, *shapes, blocks),
        BenchCommand::Surrogate { robot, json } => crate::bench::bench_surrogate(robot, *json),
        BenchCommand::Train {
            robot,
            episodes,
            jobs,
            json,
        } => {
            let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
            crate::bench::bench_train(robot, *episodes, jobs.unwrap_or(cores), *json)
        }
    }
}

fn clean(cli: &Cli, all: bool) -> Result<()> {
    let _lock = Lock::acquire(&cli.results)?;
    let cache = Store::new(&cli.results).cache();
    if cache.exists() {
        std::fs::remove_dir_all(&cache).ctx(|| format!("removing {}", cache.display()))?;
        println!("removed {}", cache.display());
    }
    if all {
        for file in spec_files(&cli.experiments).unwrap_or_default() {
            if let Ok(exp) = spec::load(&file, Profile::Standard, &[]) {
                for dir in [cli.results.join(&exp.name), cli.figures.join(&exp.name)] {
                    if dir.exists() {
                        std::fs::remove_dir_all(&dir)
                            .ctx(|| format!("removing {}", dir.display()))?;
                        println!("removed {}", dir.display());
                    }
                }
            }
        }
        let report = cli.results.join("REPORT.md");
        if report.exists() {
            std::fs::remove_file(&report).ctx(|| format!("removing {}", report.display()))?;
        }
    }
    Ok(())
}
