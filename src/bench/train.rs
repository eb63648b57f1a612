//! `bench train`: steps per second of the real training loop and where a step's time goes.

use super::*;

/// One measured regime of `softq bench train`: the real training loop (SAC at batch 256 with
/// the paper's networks, the actor every 3 critic updates, one evaluation episode every 10,
/// a checkpoint every 10 episodes, the progress line), for one split of jobs and threads.
#[derive(Debug, Clone, Serialize)]
pub struct TrainRow {
    pub regime: String,
    /// Jobs running the same loop at once, and threads inside each job's products.
    pub jobs: usize,
    pub threads: usize,
    /// Training steps per second of each job (the slowest job's when several ran).
    pub steps_per_s: f64,
    /// Per training step, ms: the SAC update (replay sampling inside it), environment step,
    /// acting, reward and replay push, evaluation, checkpoint, progress, the rest.
    pub ms_per_step: f64,
    pub ms_update: f64,
    pub ms_sample: f64,
    pub ms_env: f64,
    pub ms_act: f64,
    pub ms_reward_replay: f64,
    pub ms_eval: f64,
    pub ms_checkpoint: f64,
    pub ms_progress: f64,
    pub ms_bookkeeping: f64,
    /// The products' arithmetic of one step (the update's, acting's and a surrogate's),
    /// MFLOP.
    pub mflop_per_step: f64,
    /// The FMA peak of one job's threads, GFLOP/s, measured just before this row (all the
    /// row's threads at once, divided among its jobs): the host's load drifts over a run of
    /// minutes, and a two-thread peak read once at the start (205 GFLOP/s beside 203 on one
    /// thread: one core's worth) once priced a row at 133 % of its bound.
    pub fma_peak_gflops: f64,
    /// The least time a step can take here: its products at that FMA peak, plus the
    /// simulator's measured step on the simulator (its time is rapier's, not products), ms;
    /// and the steps per second that allows.
    pub floor_ms_per_step: f64,
    pub bound_steps_per_s: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct TrainBench {
    pub kernel: &'static str,
    /// GFLOP/s of fused multiply-adds on registers only, one thread, and on all the
    /// `--jobs` threads at once ([`crate::tensor::gemm::fma_peak_gflops`]), at the start
    /// (each row prices itself against its own, measured just before it).
    pub fma_peak_gflops: f64,
    pub fma_peak_gflops_jobs: f64,
    /// Timed episodes of 100 steps per regime and job, after 10 warm-up episodes.
    pub episodes: usize,
    pub rows: Vec<TrainRow>,
}

/// The two regimes the gait training spends its time in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Regime {
    /// MBRL: the DNN surrogate (paper widths), training noise, eq. 12.
    Surrogate,
    /// MFRL: the simulator, training noise, eq. 12.
    Simulator,
}

impl Regime {
    fn name(self) -> &'static str {
        match self {
            Regime::Surrogate => "MBRL (DNN surrogate)",
            Regime::Simulator => "MFRL (simulator)",
        }
    }
}

/// A freshly initialised surrogate of the paper's shape with identity normalisation
/// (throughput does not depend on the weights).
pub(crate) fn bench_surrogate_model(
    arch: crate::surrogate::model::Arch,
) -> crate::surrogate::Surrogate {
    use crate::surrogate::model::{Net, Normaliser, INPUT, STATE};
    crate::surrogate::Surrogate {
        arch,
        net: Net::new(arch, &mut Stream::new(0, "bench-init")),
        norm: Normaliser {
            in_mean: vec![0.0; INPUT],
            in_std: vec![1.0; INPUT],
            out_mean: vec![0.0; STATE],
            out_std: vec![1.0; STATE],
        },
    }
}

/// Where `episodes` timed episodes of the real training loop spend their time, after ten
/// untimed ones (1000 random warm-up steps fill the replay buffer, as in the specs), and the
/// FLOPs of their products. `checkpoints` is a scratch folder for the every-10-episodes
/// checkpoint.
pub fn train_loop_times(
    regime: Regime,
    robot: &Robot,
    episodes: usize,
    checkpoints: &Path,
) -> Result<(crate::rl::train::LoopTimes, u64)> {
    use crate::rl::reward::{GaitReward, GaitRewardConfig};
    use crate::rl::train::{train, Checkpoint, Learner, LoopTimes, TrainConfig};
    let mut options = EnvOptions::training(robot);
    options.noise = true;
    let mut sim = SoftqEnv::new(robot, options);
    let mut env: Box<dyn Env> = match regime {
        Regime::Simulator => Box::new(sim),
        Regime::Surrogate => {
            let s0 = sim.reset(0);
            Box::new(crate::surrogate::env::SurrogateEnv::new(
                bench_surrogate_model(crate::surrogate::model::Arch::Dnn),
                robot,
                s0,
                true,
            ))
        }
    };
    let mut reward = GaitReward::new(GaitRewardConfig {
        v_ref: 0.2,
        ..GaitRewardConfig::default()
    });
    let config = SacConfig {
        batch: 256,
        ..SacConfig::default()
    };
    let obs_dim = env.obs_dim() + env.action_dim();
    let mut agent = Sac::new(obs_dim, env.action_dim(), config, 0);
    let mut replay = Replay::new(config.replay_capacity, obs_dim, env.action_dim());
    let warm = TrainConfig {
        episodes: 10,
        ..TrainConfig::default()
    };
    let learner = Learner {
        env: env.as_mut(),
        reward: &mut reward,
        agent: &mut agent,
        replay: &mut replay,
    };
    train(
        learner,
        &warm,
        0,
        &mut |_| {},
        None,
        None,
        &mut LoopTimes::default(),
    )
    .map_err(|e| crate::error::Error::failed(format!("bench train warm-up: {e:?}")))?;
    let timed = TrainConfig {
        episodes,
        warmup_steps: 0,
        ..TrainConfig::default()
    };
    let mut times = LoopTimes::default();
    let mut checkpoint =
        crate::rl::checkpoint::FolderCheckpoint::new(checkpoints.to_path_buf(), 10);
    let start = Instant::now();
    let updates0 = agent.updates;
    let flops = crate::tensor::flops::so_far();
    let learner = Learner {
        env: env.as_mut(),
        reward: &mut reward,
        agent: &mut agent,
        replay: &mut replay,
    };
    train(
        learner,
        &timed,
        1,
        &mut |r| {
            let line = crate::rl::train::progress_line(r, episodes, 0, start, updates0);
            std::hint::black_box(line);
        },
        None,
        Some(&mut checkpoint as &mut dyn Checkpoint),
        &mut times,
    )
    .map_err(|e| crate::error::Error::failed(format!("bench train: {e:?}")))?;
    let flops = crate::tensor::flops::so_far() - flops;
    let _ = std::fs::remove_dir_all(checkpoints);
    Ok((times, flops))
}

/// One row of `bench train`: the slowest of the jobs' `times`, the products' `flops_per_step`
/// and the FMA `peak` of one job's threads, GFLOP/s.
pub(crate) fn train_row(
    regime: Regime,
    jobs: usize,
    threads: usize,
    times: &[crate::rl::train::LoopTimes],
    flops_per_step: f64,
    peak: f64,
) -> TrainRow {
    // The slowest job sets the pace of a run whose jobs wait for each other.
    let t = times
        .iter()
        .copied()
        .max_by(|a, b| a.total.total_cmp(&b.total))
        .expect("a job");
    let per = |s: f64| s * 1e3 / t.steps as f64;
    let env = match regime {
        Regime::Simulator => per(t.env),
        // The surrogate's step is products, already in the FLOPs.
        Regime::Surrogate => 0.0,
    };
    let floor = flops_per_step / peak / 1e6 + env;
    TrainRow {
        regime: regime.name().to_string(),
        jobs,
        threads,
        steps_per_s: t.steps as f64 / t.total,
        ms_per_step: per(t.total),
        ms_update: per(t.update),
        ms_sample: per(t.sample),
        ms_env: per(t.env),
        ms_act: per(t.act),
        ms_reward_replay: per(t.reward_replay),
        ms_eval: per(t.eval),
        ms_checkpoint: per(t.checkpoint),
        ms_progress: per(t.progress),
        ms_bookkeeping: per(t.bookkeeping()),
        mflop_per_step: flops_per_step / 1e6,
        fma_peak_gflops: peak,
        floor_ms_per_step: floor,
        bound_steps_per_s: 1e3 / floor,
    }
}

/// `softq bench train`: each regime with one job of one thread, `jobs` jobs at once of one
/// thread each, and one job of `jobs` threads, in this run: the two ways to use the cores.
pub fn bench_train(robot_path: &Path, episodes: usize, jobs: usize, json: bool) -> Result<()> {
    let robot = Robot::load(robot_path)?;
    let _keep = crate::tensor::pool::keep_setting();
    let scratch = std::env::temp_dir().join(format!("softq-bench-train-{}", std::process::id()));
    let mut splits = vec![(1, 1)];
    if jobs > 1 {
        splits.extend([(jobs, 1), (1, jobs)]);
    }
    let kernel = crate::tensor::gemm::Kernel::best();
    let peak = crate::tensor::gemm::fma_peak_gflops(kernel, 1);
    let peak_jobs = crate::tensor::gemm::fma_peak_gflops(kernel, jobs);
    let mut rows = Vec::new();
    for regime in [Regime::Surrogate, Regime::Simulator] {
        for &(n, threads) in &splits {
            crate::tensor::pool::set_threads(threads);
            // Each job has its share of the peak of all the row's threads at once, read now.
            let job_peak = crate::tensor::gemm::fma_peak_gflops(kernel, n * threads) / n as f64;
            let times: Vec<Result<_>> = std::thread::scope(|s| {
                let handles: Vec<_> = (0..n)
                    .map(|j| {
                        let dir = scratch.join(format!("{regime:?}-{n}-{j}"));
                        let robot = &robot;
                        s.spawn(move || train_loop_times(regime, robot, episodes, &dir))
                    })
                    .collect();
                handles
                    .into_iter()
                    .map(|h| h.join().expect("bench job"))
                    .collect()
            });
            let (times, flops): (Vec<_>, Vec<u64>) = times
                .into_iter()
                .collect::<Result<Vec<_>>>()?
                .into_iter()
                .unzip();
            // Every job runs the same products (the count is each job's own).
            let flops_per_step = flops[0] as f64 / times[0].steps as f64;
            rows.push(train_row(
                regime,
                n,
                threads,
                &times,
                flops_per_step,
                job_peak,
            ));
            if !json {
                eprintln!(
                    "  {} with {n} job(s) of {threads} thread(s): {:.0} steps/s",
                    regime.name(),
                    rows.last().expect("pushed").steps_per_s
                );
            }
        }
    }
    let _ = std::fs::remove_dir_all(&scratch);
    let report = TrainBench {
        kernel: kernel.name(),
        fma_peak_gflops: peak,
        fma_peak_gflops_jobs: peak_jobs,
        episodes,
        rows,
    };
    if json {
        return print_json(&report);
    }
    println!(
        "softq bench train: the training loop, batch 256, paper networks, actor every 3 updates, \
         {episodes} episodes of 100 steps per job after 10 warm-up episodes, kernel {}\n",
        report.kernel
    );
    println!(
        "FMA peak (registers only): {:.1} GFLOP/s on one thread, {:.1} on {jobs}\n",
        report.fma_peak_gflops, report.fma_peak_gflops_jobs
    );
    println!("| regime | jobs × threads | steps/s per job | ms/step | update | (sampling) | env | act | reward+replay | eval | checkpoint | progress | rest | MFLOP/step | peak GFLOP/s | floor ms/step | bound steps/s |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in &report.rows {
        println!(
            "| {} | {} × {} | {:.0} | {:.2} | {:.2} | {:.3} | {:.2} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.0} | {:.0} | {:.2} | {:.0} |",
            r.regime,
            r.jobs,
            r.threads,
            r.steps_per_s,
            r.ms_per_step,
            r.ms_update,
            r.ms_sample,
            r.ms_env,
            r.ms_act,
            r.ms_reward_replay,
            r.ms_eval,
            r.ms_checkpoint,
            r.ms_progress,
            r.ms_bookkeeping,
            r.mflop_per_step,
            r.fma_peak_gflops,
            r.floor_ms_per_step,
            r.bound_steps_per_s
        );
    }
    println!(
        "\npeak: one job's share of the FMA peak of the row's threads, measured just before \
         the row; floor: a step's products at that peak, plus the simulator's \
         measured step on the simulator (rapier's, not products); no loop with these networks \
         and this simulator runs more steps per second here than the bound."
    );
    Ok(())
}
