//! The commands that plan, price, verify and submit: `plan` (the DAG and its price), `plan
//! --emit slurm`, `run --stage`, `verify`.

use super::*;

pub(super) fn plan(
    cli: &Cli,
    files: &[PathBuf],
    spec: &SpecArgs,
    jobs: Option<usize>,
) -> Result<()> {
    let experiments = load_all(files, spec.profile, &spec.sets)?;
    let plan = Plan::build(&experiments);
    let store = Store::new(&cli.results);
    let to_run = plan.nodes.iter().filter(|n| !store.has(n)).count();
    let names: Vec<&str> = experiments.iter().map(|e| e.name.as_str()).collect();
    println!(
        "{} (profile {}): {} stage(s), {to_run} to run, {} cached",
        names.join(", "),
        experiments[0].profile,
        plan.nodes.len(),
        plan.nodes.len() - to_run
    );
    // One measurement of the costs behind every line, so that the lines agree.
    let mut costs = CostModel::default();
    let estimate = Estimate::of(&plan, |n| !store.has(n), &mut costs);
    for (node, seconds) in plan.nodes.iter().zip(&estimate.seconds) {
        let state = if store.has(node) {
            "cached".to_string()
        } else {
            format!("to run {:>9}", crate::plan::estimate::duration(*seconds))
        };
        let why = if store.has(node) {
            String::new()
        } else {
            format!("\n      why: {}", store.why_run(node))
        };
        let inputs: Vec<String> = node
            .inputs
            .iter()
            .map(|(r, h)| format!("{r}={}", &h[..12]))
            .collect();
        let inputs = if inputs.is_empty() {
            String::new()
        } else {
            format!(" ← {}", inputs.join(", "))
        };
        println!(
            "  {:<12} {}  {:<16} {}{inputs}{why}",
            node.kind(),
            node.short(),
            state,
            node.users.join("; ")
        );
    }
    let training: Vec<&TrainStageConfig> = plan
        .nodes
        .iter()
        .filter(|n| !store.has(n))
        .filter_map(|n| TrainStageConfig::of(&n.config))
        .collect();
    if !training.is_empty() {
        print_training_estimate(&training, &mut costs);
    }
    // A fit and the collection it reads (`from`, always a collect stage of the plan).
    let fits: Vec<(&FitStageConfig, &CollectStageConfig)> = plan
        .nodes
        .iter()
        .filter(|n| !store.has(n))
        .filter_map(|n| {
            let fit = FitStageConfig::of(&n.config)?;
            let (_, from) = n.inputs.iter().find(|(role, _)| role == "from")?;
            Some((fit, CollectStageConfig::of(&plan.node(from)?.config)?))
        })
        .collect();
    if !fits.is_empty() {
        print_fit_estimate(&fits, &mut costs);
    }
    let jobs = jobs.unwrap_or_else(|| RunOptions::default().jobs);
    for line in estimate.lines(&plan, jobs) {
        println!("{line}");
    }
    Ok(())
}

/// The time the surrogate fits still to run will take on this machine: per fit, its epochs
/// × its minibatches (the transitions of its training sequences, an upper bound: no
/// sequence ends early) × a training step, plus the held-out forward passes, at costs
/// measured now.
pub(super) fn print_fit_estimate(
    fits: &[(&FitStageConfig, &CollectStageConfig)],
    costs: &mut CostModel,
) {
    let (mut steps, mut seconds) = (0.0, 0.0);
    for (fit, data) in fits {
        steps += crate::plan::estimate::fit_steps(fit, data);
        seconds += crate::plan::estimate::fit_seconds(fit, data, costs);
    }
    let hours = seconds / 3600.0;
    let (spread, cores) = spread_over_cores(hours, fits.len());
    println!(
        "estimate for the {} surrogate fit(s) to run, from costs measured now on one core: \
         {steps:.0} training steps: {hours:.1} h on one core, about {spread:.1} h with one job \
         per core on {cores} cores",
        fits.len(),
    );
}

/// `hours` of one-core work in `stages` stages spread one job per core, as far as there are
/// stages (dependencies ignored), and the machine's cores.
pub(super) fn spread_over_cores(hours: f64, stages: usize) -> (f64, usize) {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    (hours / cores.min(stages).max(1) as f64, cores)
}

/// `softq verify` (see [`runner::verify`]).
pub(super) fn verify(
    cli: &Cli,
    budget_s: f64,
    seed: u64,
    reference: &str,
    profile: Profile,
    into: Option<&Path>,
    exec: &ExecArgs,
) -> Result<()> {
    let experiments = load_all(&spec_files(&cli.experiments)?, profile, &[])?;
    let plan = Plan::build(&experiments);
    let reference_run = Run::parse(reference, &cli.results);
    let digests = report::diff::stage_digests(&reference_run)?;
    let scratch = match into {
        Some(d) => d.to_path_buf(),
        None => std::env::temp_dir().join(format!(
            "softq-verify-{}-{}",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs())
        )),
    };
    if scratch.join("cache").exists() {
        return Err(InputError::at_path(
            &scratch,
            "holds a cache already, expected a fresh folder (verify trusts no cached artifact)",
        )
        .into());
    }
    std::fs::create_dir_all(&scratch).ctx(|| format!("creating {}", scratch.display()))?;
    let _lock = Lock::acquire(&scratch)?;
    let opts = options(exec);
    let start = std::time::Instant::now();
    let v = runner::verify::verify(&plan, &digests, budget_s, seed, &scratch, &opts)?;
    println!(
        "verify: {} of {} recorded stages sampled (seed {seed}; estimate {:.1} min on {} job(s), budget {:.1} min); {} stage(s) recomputed with their inputs in {:.1} min in {}",
        v.sampled.len(),
        v.candidates,
        v.estimate_s / 60.0 / opts.jobs.max(1) as f64,
        opts.jobs,
        budget_s / 60.0,
        v.recomputed.len(),
        start.elapsed().as_secs_f64() / 60.0,
        scratch.display()
    );
    let differences = v.differences();
    let uncompared = v.recomputed.iter().filter(|(_, _, t)| t.is_some()).count() - v.compared();
    if uncompared > 0 {
        println!(
            "{uncompared} recomputed stage(s) not compared: the reference names them by the bytes of files an older writer wrote (`softq migrate` with that run's cache names them by data)"
        );
    }
    if differences.is_empty() {
        println!(
            "{} of {} stages recomputed, all identical to {reference}",
            v.compared(),
            v.candidates
        );
        return Ok(());
    }
    for (hash, ours, theirs) in &differences {
        let theirs = theirs.clone().unwrap_or_default();
        // Shown as compared: by data where the reference has a data digest, else by bytes.
        let ours = match theirs.data {
            Some(_) => ours.shown(),
            None => format!("files:{}", ours.files.clone().unwrap_or_default()),
        };
        println!(
            "  differs: {} ours {} reference {}",
            &hash[..12],
            &ours[..18.min(ours.len())],
            &theirs.shown()[..18.min(theirs.shown().len())]
        );
    }
    Err(Error::Failed(format!(
        "verify: {} of {} recomputed stage(s) differ from {reference}",
        differences.len(),
        v.compared()
    )))
}

/// `run --stage HASH`: the one stage, under a lock of its own (a job that finds it locked waits,
/// then finds it committed), its inputs already in the store.
pub(super) fn run_one_stage(
    cli: &Cli,
    experiments: &[Experiment],
    hash: &str,
    part: Option<usize>,
    checkpoint_every: usize,
) -> Result<()> {
    let plan = Plan::build(experiments);
    let matches: Vec<&crate::plan::Node> = plan
        .nodes
        .iter()
        .filter(|n| n.hash.starts_with(hash))
        .collect();
    let node = match matches.as_slice() {
        [one] => *one,
        [] => {
            return Err(InputError::bare(format!(
            "--stage {hash}: no stage of this plan has that hash, expected one `softq plan` lists"
        ))
            .into())
        }
        _ => {
            return Err(InputError::bare(format!(
                "--stage {hash}: {} stages start with it, expected a longer prefix",
                matches.len()
            ))
            .into())
        }
    };
    let store = Store::new(&cli.results);
    for (role, input) in &node.inputs {
        let input = plan.node(input).expect("inputs are planned");
        if !store.has(input) {
            return Err(InputError::bare(format!(
                "--stage {}: input `{role}` ({} {}) is not in {}, expected it computed first (its job must end before this one starts)",
                node.short(),
                input.kind(),
                input.short(),
                store.cache().display()
            ))
            .into());
        }
    }
    let progress = |line: String| eprintln!("{line}");
    if let Some(part) = part {
        let parts = node.config.parts();
        if part >= parts {
            return Err(InputError::bare(format!(
                "--part {part}: {} {} has {parts} part(s), expected 0 to {}",
                node.kind(),
                node.short(),
                parts - 1
            ))
            .into());
        }
        let _lock = Lock::acquire_part(&store, node, part)?;
        let ran = runner::execute_part(&store, &plan, node, part, &progress)?;
        println!(
            "{} {} {}: part {part} of {parts} {}",
            node.kind(),
            node.short(),
            node.users[0],
            if ran {
                "done"
            } else {
                "not needed (stage cached)"
            }
        );
        return Ok(());
    }
    let _lock = Lock::acquire_stage(&store, node)?;
    let (manifest, cached) = runner::execute(&store, &plan, node, &progress, checkpoint_every)?;
    println!(
        "{} {} {}: {} (digest {})",
        node.kind(),
        node.short(),
        node.users[0],
        if cached { "cached" } else { "computed" },
        &manifest.digest[..16]
    );
    Ok(())
}

/// `plan --emit slurm`: a bash script that submits the uncached stages as one job array per
/// dependency wave (a stage's wave is one more than its latest uncached input's), each wave
/// `afterok` on the one before, then one job that renders the experiment. Paths are the ones
/// of this invocation, so run the script from the same folder on a shared file system. Job
/// commands are POSIX sh (`sbatch --wrap` runs `/bin/sh`): the wave's hashes are the positional
/// parameters, shifted by the array index. A stage of several parts ([`Stage::parts`], a
/// collection's blocks) runs them as a job array of their own before its wave.
///
/// [`Stage::parts`]: crate::stage::Stage::parts
pub(super) fn emit_slurm(cli: &Cli, files: &[PathBuf], spec: &SpecArgs) -> Result<()> {
    let experiments = load_all(files, spec.profile, &spec.sets)?;
    let plan = Plan::build(&experiments);
    let store = Store::new(&cli.results);
    let waves = plan.waves(|n| !store.has(n));
    let quote = |s: &str| format!("'{}'", s.replace('\'', "'\\''"));
    let mut args = vec![
        "--results".to_string(),
        quote(&cli.results.display().to_string()),
        "--figures".to_string(),
        quote(&cli.figures.display().to_string()),
        "run".to_string(),
    ];
    args.extend(files.iter().map(|f| quote(&f.display().to_string())));
    args.extend(["--profile".to_string(), spec.profile.to_string()]);
    for set in &spec.sets {
        args.push("--set".to_string());
        args.push(quote(set));
    }
    let args = args.join(" ");
    let mut s = String::new();
    use std::fmt::Write as _;
    // One job array after the previous one: task i takes its `per_task` words of the listed
    // tasks (POSIX sh: `set --`, then `shift`) into `stage_args`.
    let job_array = |s: &mut String,
                     name: &str,
                     tasks: &[String],
                     per_task: usize,
                     stage_args: &str| {
        let shift = match per_task {
            1 => "\\$SLURM_ARRAY_TASK_ID".to_string(),
            k => format!("\\$(({k} * \\$SLURM_ARRAY_TASK_ID))"),
        };
        writeln!(
            s,
            "prev=$(sbatch --parsable $SBATCH_ARGS ${{prev:+--dependency=afterok:$prev}} --job-name=softq-{name} \\\n  --cpus-per-task=\"$CPUS\" --array=0-{} --output=\"$LOGS/softq-{name}-%a.log\" \\\n  --wrap=\"set -- {}; shift {shift}; exec $SOFTQ --threads $CPUS {args} {stage_args}\")",
            tasks.len() - 1,
            tasks.join(" ")
        )
        .expect("string");
    };
    let names = |nodes: &[&crate::plan::Node]| {
        nodes
            .iter()
            .map(|n| format!("{} {}", n.kind(), n.short()))
            .collect::<Vec<_>>()
            .join(", ")
    };
    writeln!(
        s,
        "#!/usr/bin/env bash\n# softq plan {} --profile {} --emit slurm: {} stage(s) to run in {} wave(s).\n\
         # Submit from this folder on a shared file system: `bash this-script`. Set SOFTQ to the\n\
         # binary, SBATCH_ARGS for partition, time and memory (e.g. \"--partition=cpu --time=24:00:00\"),\n\
         # CPUS for the threads of each stage (results do not depend on it), LOGS for job logs.\n\
         set -euo pipefail\nSOFTQ=${{SOFTQ:-softq}}\nCPUS=${{CPUS:-2}}\nSBATCH_ARGS=${{SBATCH_ARGS:-}}\nLOGS=${{LOGS:-.}}\nprev=\"\"",
        files
            .iter()
            .map(|f| f.display().to_string())
            .collect::<Vec<_>>()
            .join(" "),
        spec.profile,
        waves.iter().map(Vec::len).sum::<usize>(),
        waves.len()
    )
    .expect("string");
    for (w, nodes) in waves.iter().enumerate() {
        // Stages of several parts (a collection's blocks) run them first, one job each; the
        // stage's own job then finds them in its checkpoint folder and only assembles.
        let parted: Vec<_> = nodes
            .iter()
            .copied()
            .filter(|n| n.config.parts() > 1)
            .collect();
        let parts: Vec<String> = parted
            .iter()
            .flat_map(|n| (0..n.config.parts()).map(move |k| format!("{} {k}", &n.hash[..16])))
            .collect();
        if !parts.is_empty() {
            writeln!(
                s,
                "\n# wave {}, its stages' parts first: {} part(s) of {}",
                w + 1,
                parts.len(),
                names(&parted)
            )
            .expect("string");
            let name = format!("wave{}-parts", w + 1);
            job_array(&mut s, &name, &parts, 2, "--stage \\$1 --part \\$2");
        }
        let hashes: Vec<String> = nodes.iter().map(|n| n.hash[..16].to_string()).collect();
        writeln!(
            s,
            "\n# wave {}: {} stage(s): {}",
            w + 1,
            nodes.len(),
            names(nodes)
        )
        .expect("string");
        job_array(
            &mut s,
            &format!("wave{}", w + 1),
            &hashes,
            1,
            "--stage \\$1",
        );
    }
    writeln!(
        s,
        "\n# every stage done: render the tables and figures\nsbatch --parsable $SBATCH_ARGS ${{prev:+--dependency=afterok:$prev}} --job-name=softq-render \\\n  --output=\"$LOGS/softq-render.log\" --wrap=\"exec $SOFTQ {args}\""
    )
    .expect("string");
    print!("{s}");
    Ok(())
}

/// The time the training stages still to run will take on this machine: their simulator
/// steps and SAC updates (upper bounds: no episode ends early) times costs measured now.
pub(super) fn print_training_estimate(stages: &[&TrainStageConfig], costs: &mut CostModel) {
    let (mut sim_steps, mut model_steps, mut updates) = (0.0, 0.0, 0.0);
    let (mut sim_s, mut update_s) = (0.0, 0.0);
    for t in stages {
        let w = t.workload();
        let (obs, act) = t.agent_dims();
        let per_update = costs.update_ms(&t.sac, obs, act);
        update_s += w.updates * per_update / 1e3;
        if let EnvConfig::Softq { robot, .. } = &t.env {
            sim_s += w.sim_steps * costs.sim_step_ms(robot) / 1e3;
        }
        sim_steps += w.sim_steps;
        model_steps += w.model_steps;
        updates += w.updates;
    }
    let hours = (sim_s + update_s) / 3600.0;
    let (spread, cores) = spread_over_cores(hours, stages.len());
    println!(
        "estimate for the {} training stage(s) to run, from costs measured now on one core: \
         {updates:.0} SAC updates ({:.2} h), {sim_steps:.0} simulator steps ({:.2} h), \
         {model_steps:.0} surrogate steps (not timed, microseconds each): {hours:.1} h on one \
         core, about {spread:.1} h with one job per core on {cores} cores",
        stages.len(),
        update_s / 3600.0,
        sim_s / 3600.0,
    );
}

/// Per stage kind, the stages computed now: their wall times summed beside their one-core
/// estimate, so that a mispriced kind shows (a collection's wall time is on the threads it
/// had, so its ratio reads below 1 on several cores).
pub(super) fn measured_beside_estimate(
    plan: &Plan,
    summary: &runner::RunSummary,
    estimate: &Estimate,
) -> Vec<String> {
    let mut by_kind: std::collections::BTreeMap<&str, (usize, f64, f64)> = Default::default();
    for (node, est) in plan.nodes.iter().zip(&estimate.seconds) {
        if let Some(Outcome::Computed { wall_time_s }) = summary.outcomes.get(&node.hash) {
            let k = by_kind.entry(node.kind()).or_default();
            k.0 += 1;
            k.1 += wall_time_s;
            k.2 += est;
        }
    }
    let h = crate::plan::estimate::duration;
    by_kind
        .into_iter()
        .map(|(kind, (n, measured, est))| {
            let ratio = if est > 0.0 {
                format!(" ({:.2} of it)", measured / est)
            } else {
                String::new()
            };
            format!(
                "  {kind:<12} {n:>4} computed: {} of stage time, estimate {}{ratio}",
                h(measured),
                h(est)
            )
        })
        .collect()
}
