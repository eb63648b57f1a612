//! `softq bench ...`: performance figures measured the same way on every machine.
//!
//! `bench sim`: real-time factor (simulated seconds per wall second) of a robot under the
//! expert gait on one core, median of several repeats, for the robot file's physics settings
//! and, with `--sweep`, for other settings beside it (fewer and more solver iterations, other
//! substeps, fewer leg segments) with the expert's speed, stability and COT under each and
//! its speed against the finest setting, so the speed–fidelity trade-off is visible.

use std::path::Path;
use std::time::Instant;

use serde::Serialize;

use crate::env::Env;
use crate::error::Result;
use crate::gait::{expert_trot, EXPERT_PERIOD_S};
use crate::rl::replay::Replay;
use crate::rl::sac::{Sac, SacConfig};
use crate::rng::Stream;
use crate::robot::Robot;
use crate::sim::{EnvOptions, SoftqEnv};
use crate::surrogate::model::Arch;

/// Prints a report as one JSON object.
fn print_json(report: &impl Serialize) -> Result<()> {
    println!(
        "{}",
        serde_json::to_string(report).expect("plain data serialises")
    );
    Ok(())
}

/// One measured configuration.
#[derive(Debug, Clone, Serialize)]
pub struct SimRun {
    pub segments: u64,
    pub solver_iterations: u64,
    pub substep_s: f64,
    /// Median over the repeats.
    pub real_time_factor: f64,
    /// Every repeat's real-time factor, in run order.
    pub repeats: Vec<f64>,
    /// Physics solver steps per control step: substeps × solver iterations (rapier runs one
    /// joint and contact solve per iteration), the unit of the simulator's cost.
    pub solver_steps_per_control_step: u64,
    /// The expert's walk over the run (the fidelity beside the speed): forward speed, m/s;
    /// stability, eq. 13 and the authors' script's [S]; COT, J/(kg·m) and [S]'s J/m.
    pub expert_speed_m_s: f64,
    pub stability: f64,
    pub stability_s: f64,
    pub cot: f64,
    pub cot_s: f64,
    /// Whether a termination rule fired during the run.
    pub failed: bool,
}

/// Runs the expert gait for `seconds` on `robot` `repeats` times (every repeat walks the same
/// bits; only the environment steps are timed).
pub fn sim_run(robot: &Robot, seconds: f64, repeats: usize) -> SimRun {
    let steps = (seconds / robot.ts).round() as usize;
    let mounts = crate::sim::mounts(robot);
    let mut rtf = Vec::new();
    let mut metrics = None;
    for _ in 0..repeats {
        // Building and settling the robot is not part of the timed loop.
        let mut env = SoftqEnv::new(robot, EnvOptions::training(robot));
        env.reset(0);
        let mut walk = crate::metrics::Walk::of_mass(robot.mass());
        walk.sample(&env.sim().state(), &mounts);
        let mut wall = 0.0;
        for k in 0..steps {
            let a = expert_trot(k as f64 * robot.ts, EXPERT_PERIOD_S);
            let start = Instant::now();
            let step = env.step(&a.0);
            wall += start.elapsed().as_secs_f64();
            walk.account(&step, robot.ts);
            walk.sample(&env.sim().state(), &mounts);
        }
        rtf.push(steps as f64 * robot.ts / wall);
        metrics = Some(walk.metrics());
    }
    let m = metrics.expect("at least one repeat");
    let mut sorted = rtf.clone();
    sorted.sort_by(f64::total_cmp);
    SimRun {
        segments: robot.mech.segments,
        solver_iterations: robot.physics.solver_iterations,
        substep_s: robot.physics.substep,
        real_time_factor: sorted[sorted.len() / 2],
        repeats: rtf,
        solver_steps_per_control_step: robot.substeps() as u64 * robot.physics.solver_iterations,
        expert_speed_m_s: m.speed_m_s,
        stability: m.stability,
        stability_s: m.stability_s,
        cot: m.cot,
        cot_s: m.cot_s,
        failed: m.failed,
    }
}

/// The report of `softq bench sim`.
#[derive(Debug, Clone, Serialize)]
pub struct SimBench {
    pub robot: String,
    pub simulated_s: f64,
    pub repeats: usize,
    /// Median real-time factor of the robot file's own settings.
    pub real_time_factor: f64,
    /// The paper's SimScape model: 30 s of computation per simulated second [P] §1.
    pub simscape_real_time_factor: f64,
    pub runs: Vec<SimRun>,
}

/// `softq bench sim`.
pub fn bench_sim(
    robot_path: &Path,
    seconds: f64,
    repeats: usize,
    sweep: bool,
    json: bool,
) -> Result<()> {
    let robot = Robot::load(robot_path)?;
    let mut configs = vec![robot.clone()];
    if sweep {
        // Cheaper solves, finer ones (the finest is the fidelity reference), the same solver
        // steps split otherwise (longer substeps, more iterations each), and fewer segments.
        let variants: [(u64, u64, f64); 9] = [
            (5, 4, 0.002),
            (5, 2, 0.002),
            (5, 8, 0.001),
            (5, 16, 0.001),
            (5, 16, 0.0005),
            (5, 20, 0.005),
            (3, 8, 0.002),
            (2, 8, 0.002),
            (1, 8, 0.002),
        ];
        for (segments, iterations, substep) in variants {
            let mut r = robot.clone();
            r.mech.segments = segments;
            r.physics.solver_iterations = iterations;
            r.physics.substep = substep;
            configs.push(r);
        }
    }
    let mut runs = Vec::new();
    for r in &configs {
        if !json {
            eprintln!(
                "running {} segments, {} iterations, {} ms substep...",
                r.mech.segments,
                r.physics.solver_iterations,
                r.physics.substep * 1000.0
            );
        }
        runs.push(sim_run(r, seconds, repeats));
    }
    let report = SimBench {
        robot: robot_path.display().to_string(),
        simulated_s: seconds,
        repeats,
        real_time_factor: runs[0].real_time_factor,
        simscape_real_time_factor: 1.0 / 30.0,
        runs,
    };
    if json {
        return print_json(&report);
    }
    println!(
        "softq bench sim: {}, expert trot, {} s simulated, median of {} (one core)\n",
        report.robot, seconds, repeats
    );
    // The fidelity reference: the most solver steps with the robot file's segments.
    let finest = report
        .runs
        .iter()
        .filter(|r| r.segments == robot.mech.segments)
        .max_by_key(|r| r.solver_steps_per_control_step)
        .expect("the robot file's run");
    println!("| segments | solver iterations | substep (ms) | solver steps per control step | real-time factor | vs SimScape (1/30) | expert speed (m/s) | vs finest | stability (eq. 13) | stability [S] | COT (J/(kg·m)) | COT [S] (J/m) |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (i, r) in report.runs.iter().enumerate() {
        println!(
            "| {}{} | {} | {} | {} | {:.1}x | {:.0}x | {:.4}{} | {:+.1} % | {:.3} | {:.3} | {:.1} | {:.0} |",
            r.segments,
            if i == 0 { " (robot file)" } else { "" },
            r.solver_iterations,
            r.substep_s * 1000.0,
            r.solver_steps_per_control_step,
            r.real_time_factor,
            r.real_time_factor * 30.0,
            r.expert_speed_m_s,
            if r.failed { " (fell)" } else { "" },
            (r.expert_speed_m_s / finest.expert_speed_m_s - 1.0) * 100.0,
            r.stability,
            r.stability_s,
            r.cot,
            r.cot_s
        );
    }
    if sweep {
        println!(
            "\nvs finest: the expert's speed against the run with the most solver steps per \
             control step at the robot file's segments ({} iterations of {} ms).",
            finest.solver_iterations,
            finest.substep_s * 1000.0
        );
    }
    Ok(())
}

/// One measured configuration of `softq bench sac`.
#[derive(Debug, Clone, Serialize)]
pub struct SacRow {
    pub batch: usize,
    pub threads: usize,
    /// Median over the timed updates.
    pub ms_per_update: f64,
    /// The fastest timed update: on a shared host, the least disturbed one.
    pub best_ms: f64,
    pub updates_per_s: f64,
    /// Minor page faults per update (allocations the kernel had to map), mean.
    pub page_faults_per_update: f64,
    /// The products' arithmetic of one update (2·m·k·n summed over its products), MFLOP.
    pub mflop_per_update: f64,
    /// Those FLOPs over the median update time, GFLOP/s, and that as a share of the FMA
    /// peak of `threads` threads.
    pub gflops: f64,
    pub share_of_peak: f64,
    /// The products alone at the FMA peak, ms: no update with these networks can be faster
    /// on this machine.
    pub floor_ms: f64,
}

/// The report of `softq bench sac`.
#[derive(Debug, Clone, Serialize)]
pub struct SacBench {
    pub kernel: &'static str,
    /// GFLOP/s of fused multiply-adds on registers only, one thread and the rows' largest
    /// thread count ([`crate::tensor::gemm::fma_peak_gflops`]).
    pub fma_peak_gflops: f64,
    pub fma_peak_gflops_threads: f64,
    pub rows: Vec<SacRow>,
}

/// Minor page faults of this process so far (`getrusage`'s `ru_minflt`; 0 where unknown).
fn minor_faults() -> u64 {
    // SAFETY: getrusage writes one `rusage` into the zeroed struct it is given, nothing else.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let ok = unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) } == 0;
    if ok {
        u64::try_from(usage.ru_minflt).unwrap_or(0)
    } else {
        0
    }
}

/// What [`update_times`] measured.
struct UpdateTimes {
    /// Each timed update's wall time, ms, in run order.
    ms: Vec<f64>,
    /// Minor page faults per update.
    faults: f64,
    /// The products' FLOPs per update.
    flops: f64,
}

/// Observations and actions of the `bench sac` update: the gait task's 10 observations with
/// the last action appended, and its 4 actions.
pub const BENCH_SAC_DIMS: (usize, usize) = (14, 4);

/// One SAC update (critics, actor, temperature and targets, the actor every update) with the
/// paper's networks ([`SacConfig::default`]) at `batch` on `threads` threads: (median ms,
/// fastest ms, minor page faults per update, the products' FLOPs per update).
pub fn sac_update_ms(batch: usize, updates: usize, threads: usize) -> (f64, f64, f64, f64) {
    let config = SacConfig {
        batch,
        policy_every: 1,
        ..SacConfig::default()
    };
    let (obs, act) = BENCH_SAC_DIMS;
    let t = update_times(config, obs, act, updates, threads);
    let mut sorted = t.ms.clone();
    sorted.sort_by(f64::total_cmp);
    (sorted[sorted.len() / 2], sorted[0], t.faults, t.flops)
}

/// Wall times (ms) of `updates` SAC updates of `config` on a full replay buffer of random
/// transitions, after one untimed update, the minor page faults and the products' FLOPs per
/// update.
fn update_times(
    config: SacConfig,
    obs_dim: usize,
    act_dim: usize,
    updates: usize,
    threads: usize,
) -> UpdateTimes {
    let before = crate::tensor::pool::threads();
    crate::tensor::pool::set_threads(threads);
    let mut agent = Sac::new(obs_dim, act_dim, config, 0);
    let mut replay = Replay::new(config.replay_capacity, obs_dim, act_dim);
    let mut rng = Stream::new(0, "bench-replay");
    for _ in 0..config.replay_capacity {
        let mut v = |n: usize| {
            (0..n)
                .map(|_| rng.uniform_in(-1.0, 1.0))
                .collect::<Vec<_>>()
        };
        let (o, a, n) = (
            v(obs_dim),
            v(act_dim).iter().map(|x| x.abs()).collect::<Vec<_>>(),
            v(obs_dim),
        );
        replay.push(&o, &a, 0.5, &n, false);
    }
    agent.update(&replay);
    let faults = minor_faults();
    let flops = crate::tensor::gemm::flops_so_far();
    let mut ms = Vec::with_capacity(updates);
    for _ in 0..updates {
        let start = Instant::now();
        agent.update(&replay);
        ms.push(start.elapsed().as_secs_f64() * 1e3);
    }
    let per = |n: u64| n as f64 / updates as f64;
    let flops = per(crate::tensor::gemm::flops_so_far() - flops);
    let faults = per(minor_faults() - faults);
    crate::tensor::pool::set_threads(before);
    UpdateTimes { ms, faults, flops }
}

/// Measured costs behind a time estimate of training stages, on this machine now.
#[derive(Default)]
pub struct CostModel {
    /// Mean ms per update on one thread (actor updates included at their rate), by agent
    /// shape and config.
    update_ms: Vec<((usize, usize, String), f64)>,
    /// ms per simulator control step (physics and observation), by robot.
    sim_step_ms: Vec<(String, f64)>,
    /// ms per surrogate training step and per held-out forward, by network and minibatch.
    fit_step_ms: Vec<((Arch, usize), (f64, f64))>,
}

impl CostModel {
    /// Mean ms per update of agents with `config` and these dimensions (measured once).
    pub fn update_ms(&mut self, config: &SacConfig, obs_dim: usize, act_dim: usize) -> f64 {
        let key = (obs_dim, act_dim, format!("{config:?}"));
        if let Some((_, ms)) = self.update_ms.iter().find(|(k, _)| *k == key) {
            return *ms;
        }
        // Whole cycles of the actor's period, so its share is counted at its rate.
        let n = 2 * config.policy_every.max(1);
        let ms = update_times(*config, obs_dim, act_dim, n, 1).ms;
        let mean = ms.iter().sum::<f64>() / n as f64;
        self.update_ms.push((key, mean));
        mean
    }

    /// ms per simulator control step of `robot` under the expert trot (measured once).
    pub fn sim_step_ms(&mut self, robot: &Robot) -> f64 {
        let key = format!("{robot:?}");
        if let Some((_, ms)) = self.sim_step_ms.iter().find(|(k, _)| *k == key) {
            return *ms;
        }
        let ms = robot.ts * 1e3 / sim_run(robot, 1.0, 1).real_time_factor;
        self.sim_step_ms.push((key, ms));
        ms
    }

    /// ms per training step (with its Adam step) and per held-out forward of a surrogate of
    /// `arch` on minibatches of `batch`, on one thread (measured once).
    pub fn fit_step_ms(&mut self, arch: Arch, batch: usize) -> (f64, f64) {
        if let Some((_, ms)) = self.fit_step_ms.iter().find(|(k, _)| *k == (arch, batch)) {
            return *ms;
        }
        let ms = fit_step_ms(arch, batch, 1);
        self.fit_step_ms.push(((arch, batch), ms));
        ms
    }
}

/// `softq bench sac`: batch 256 and 4096, on one thread and on the `--threads` count (all
/// cores by default), in this run. PyTorch's figures come from `benches/sac_torch.py`, which
/// runs this command and times the same update in PyTorch beside it.
pub fn bench_sac(json: bool) -> Result<()> {
    let mut counts = vec![1, crate::tensor::pool::threads()];
    counts.dedup();
    let kernel = crate::tensor::gemm::Kernel::best();
    let peaks: Vec<f64> = counts
        .iter()
        .map(|&t| crate::tensor::gemm::fma_peak_gflops(kernel, t))
        .collect();
    let mut rows = Vec::new();
    for (&threads, &peak) in counts.iter().zip(&peaks) {
        for (batch, updates) in [(256, 41), (4096, 9)] {
            let (ms, best_ms, faults, flops) = sac_update_ms(batch, updates, threads);
            rows.push(SacRow {
                batch,
                threads,
                ms_per_update: ms,
                best_ms,
                updates_per_s: 1e3 / ms,
                page_faults_per_update: faults,
                mflop_per_update: flops / 1e6,
                gflops: flops / ms / 1e6,
                share_of_peak: flops / ms / 1e6 / peak,
                floor_ms: flops / peak / 1e6,
            });
        }
    }
    let report = SacBench {
        kernel: kernel.name(),
        fma_peak_gflops: peaks[0],
        fma_peak_gflops_threads: peaks[peaks.len() - 1],
        rows,
    };
    if json {
        return print_json(&report);
    }
    println!(
        "softq bench sac: one SAC update (twin critics, actor and temperature every update, \
         Polyak targets), the paper's networks, 14 observations, 4 actions, {} kernel, median\n",
        report.kernel
    );
    println!(
        "FMA peak (registers only): {:.1} GFLOP/s on one thread, {:.1} on {}\n",
        report.fma_peak_gflops,
        report.fma_peak_gflops_threads,
        counts[counts.len() - 1]
    );
    println!("| batch | threads | ms/update | fastest ms | updates/s | page faults/update | MFLOP/update | GFLOP/s | of peak | ms at peak |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for r in &report.rows {
        println!(
            "| {} | {} | {:.2} | {:.2} | {:.1} | {:.0} | {:.0} | {:.1} | {:.0} % | {:.2} |",
            r.batch,
            r.threads,
            r.ms_per_update,
            r.best_ms,
            r.updates_per_s,
            r.page_faults_per_update,
            r.mflop_per_update,
            r.gflops,
            r.share_of_peak * 100.0,
            r.floor_ms
        );
    }
    let one = |batch| {
        report
            .rows
            .iter()
            .find(|r| r.batch == batch && r.threads == 1)
            .map(|r| r.ms_per_update)
    };
    for r in report.rows.iter().filter(|r| r.threads > 1) {
        if let Some(base) = one(r.batch) {
            println!(
                "batch {}: {} threads are {:.2}x one thread",
                r.batch,
                r.threads,
                base / r.ms_per_update
            );
        }
    }
    println!(
        "\nms at peak: the update's products alone at the FMA peak, the least time any \
         implementation of this update needs here (elementwise work, Adam and sampling not \
         counted)."
    );
    println!("PyTorch beside it: python3 benches/sac_torch.py --softq <path of this binary>");
    Ok(())
}

/// The report of `softq bench surrogate`.
#[derive(Debug, Clone, Serialize)]
pub struct SurrogateBench {
    /// One DNN surrogate environment, steps per second.
    pub surrogate_steps_per_s: f64,
    /// 256 DNN surrogate environments stepped together, environment steps per second.
    pub surrogate_batched_steps_per_s: f64,
    /// One LSTM (window 10, bidirectional) surrogate environment, steps per second.
    pub lstm_steps_per_s: f64,
    /// The simulator under the same actions, steps per second.
    pub sim_steps_per_s: f64,
    pub speedup_single: f64,
    pub speedup_batched: f64,
    /// One training step of the LSTM surrogate (forward with dropout, backward through time,
    /// the Adam step; batch 512 [S], window 10), ms, on one thread and on `lstm_fit_threads`.
    pub lstm_fit_step_ms_1_thread: f64,
    pub lstm_fit_step_ms: f64,
    pub lstm_fit_threads: usize,
}

/// ms per training step of a surrogate of `arch` on a minibatch of `batch` (forward with
/// dropout, backward through time, the Adam step) and per forward of a held-out minibatch,
/// on `threads` threads.
fn fit_step_ms(arch: Arch, batch: usize, threads: usize) -> (f64, f64) {
    use crate::nn::adam::{Adam, AdamConfig};
    use crate::nn::{zero_grad, Mode, Module, Param};
    use crate::surrogate::model::{Net, INPUT, STATE};
    use crate::tensor::Matrix;
    let before = crate::tensor::pool::threads();
    crate::tensor::pool::set_threads(threads);
    let mut net = Net::new(arch, &mut Stream::new(0, "bench-init"));
    let mut data = Stream::new(0, "bench-data");
    let mut normal = |rows: usize, cols: usize| {
        let v = (0..rows * cols).map(|_| data.normal() as f32).collect();
        Matrix::from_vec(rows, cols, v)
    };
    let xs: Vec<Matrix> = (0..arch.window()).map(|_| normal(batch, INPUT)).collect();
    let dy = normal(batch, STATE);
    let mut dropout = Stream::new(0, "bench-dropout");
    let mut adam = Adam::new(AdamConfig::default());
    let train = rate(|| {
        let (_, cache) = net.forward(&xs, &mut Mode::Train(&mut dropout));
        zero_grad(&mut net);
        net.backward(&dy, &cache);
        let mut params: Vec<&mut Param> = net.params().into_iter().map(|(_, p)| p).collect();
        adam.step(&mut params);
        1
    });
    let eval = rate(|| {
        net.forward(&xs, &mut Mode::Eval);
        1
    });
    crate::tensor::pool::set_threads(before);
    (1e3 / train, 1e3 / eval)
}

/// Steps per second of `step` run for at least 0.5 s.
fn rate(mut step: impl FnMut() -> usize) -> f64 {
    let start = Instant::now();
    let mut n = 0;
    while start.elapsed().as_secs_f64() < 0.5 {
        n += step();
    }
    n as f64 / start.elapsed().as_secs_f64()
}

/// `softq bench surrogate`.
pub fn bench_surrogate(robot_path: &Path, json: bool) -> Result<()> {
    use crate::surrogate::env::{SurrogateBatch, SurrogateEnv};
    let robot = Robot::load(robot_path)?;
    // Both sides with the training noise on, as in MBRL.
    let mut options = EnvOptions::training(&robot);
    options.noise = true;
    let mut sim = SoftqEnv::new(&robot, options);
    let s0 = sim.reset(0);
    let mut k = 0usize;
    let sim_rate = rate(|| {
        sim.step(&expert_trot(k as f64 * robot.ts, EXPERT_PERIOD_S).0);
        k += 1;
        1
    });
    let model = bench_surrogate_model;
    let action = vec![0.6, 0.3, 0.4, 0.5];
    let mut single = SurrogateEnv::new(model(Arch::Dnn), &robot, s0.clone(), true);
    single.reset(0);
    let single_rate = rate(|| {
        single.step(&action);
        1
    });
    let lstm = Arch::Lstm {
        bidirectional: true,
        window: 10,
    };
    let mut lstm_env = SurrogateEnv::new(model(lstm), &robot, s0.clone(), true);
    lstm_env.reset(0);
    let lstm_rate = rate(|| {
        lstm_env.step(&action);
        1
    });
    let lanes = 256;
    let mut batch = SurrogateBatch::new(model(Arch::Dnn), &robot, s0, true, lanes);
    let actions = vec![action.clone(); lanes];
    let batched_rate = rate(|| {
        batch.step_all(&actions);
        lanes
    });
    let lstm_fit_threads = crate::tensor::pool::threads();
    let report = SurrogateBench {
        lstm_fit_step_ms_1_thread: fit_step_ms(lstm, 512, 1).0,
        lstm_fit_step_ms: fit_step_ms(lstm, 512, lstm_fit_threads).0,
        lstm_fit_threads,
        surrogate_steps_per_s: single_rate,
        surrogate_batched_steps_per_s: batched_rate,
        lstm_steps_per_s: lstm_rate,
        sim_steps_per_s: sim_rate,
        speedup_single: single_rate / sim_rate,
        speedup_batched: batched_rate / sim_rate,
    };
    if json {
        return print_json(&report);
    }
    println!(
        "softq bench surrogate: environment steps per second, observation noise on, one thread, same run\n"
    );
    println!("| environment | steps/s | vs the simulator |");
    println!("|---|---|---|");
    println!(
        "| simulator ({}) | {:.0} | 1x |",
        robot_path.display(),
        sim_rate
    );
    println!(
        "| DNN surrogate, one env | {single_rate:.0} | {:.0}x |",
        report.speedup_single
    );
    println!(
        "| DNN surrogate, {lanes} envs batched | {batched_rate:.0} | {:.0}x |",
        report.speedup_batched
    );
    println!(
        "| LSTM surrogate (window 10), one env | {lstm_rate:.0} | {:.0}x |",
        lstm_rate / sim_rate
    );
    println!(
        "\nLSTM surrogate training step (batch 512, window 10, with its Adam step): \
         {:.1} ms on 1 thread, {:.1} ms on {} thread(s)",
        report.lstm_fit_step_ms_1_thread, report.lstm_fit_step_ms, lstm_fit_threads
    );
    Ok(())
}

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
    /// The least time a step can take here: its products at the FMA peak of one job's
    /// threads, plus the simulator's measured step on the simulator (its time is rapier's,
    /// not products), ms; and the steps per second that allows.
    pub floor_ms_per_step: f64,
    pub bound_steps_per_s: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct TrainBench {
    pub kernel: &'static str,
    /// GFLOP/s of fused multiply-adds on registers only, one thread, and on all the
    /// `--jobs` threads at once ([`crate::tensor::gemm::fma_peak_gflops`]).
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
fn bench_surrogate_model(arch: crate::surrogate::model::Arch) -> crate::surrogate::Surrogate {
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
    use crate::rl::train::{train, Checkpoint, LoopTimes, TrainConfig};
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
    train(
        env.as_mut(),
        &mut reward,
        &mut agent,
        &mut replay,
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
    let mut checkpoint = crate::stage::StageCheckpoint::new(checkpoints.to_path_buf(), 10);
    let start = Instant::now();
    let updates0 = agent.updates;
    let flops = crate::tensor::gemm::flops_so_far();
    train(
        env.as_mut(),
        &mut reward,
        &mut agent,
        &mut replay,
        &timed,
        1,
        &mut |r| {
            let line = crate::stage::progress_line(r, episodes, 0, start, updates0);
            std::hint::black_box(line);
        },
        None,
        Some(&mut checkpoint as &mut dyn Checkpoint),
        &mut times,
    )
    .map_err(|e| crate::error::Error::failed(format!("bench train: {e:?}")))?;
    let flops = crate::tensor::gemm::flops_so_far() - flops;
    let _ = std::fs::remove_dir_all(checkpoints);
    Ok((times, flops))
}

/// One row of `bench train`: the slowest of the jobs' `times`, the products' `flops_per_step`
/// and the FMA `peak` of one job's threads, GFLOP/s.
fn train_row(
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
        floor_ms_per_step: floor,
        bound_steps_per_s: 1e3 / floor,
    }
}

/// `softq bench train`: each regime with one job of one thread, `jobs` jobs at once of one
/// thread each, and one job of `jobs` threads, in this run: the two ways to use the cores.
pub fn bench_train(robot_path: &Path, episodes: usize, jobs: usize, json: bool) -> Result<()> {
    let robot = Robot::load(robot_path)?;
    let before = crate::tensor::pool::threads();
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
            // Each job has one core of the two-job peak; a job of all the threads has all.
            let job_peak = if n == 1 && threads == 1 {
                peak
            } else if n > 1 {
                peak_jobs / n as f64
            } else {
                peak_jobs
            };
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
    crate::tensor::pool::set_threads(before);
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
    println!("| regime | jobs × threads | steps/s per job | ms/step | update | (sampling) | env | act | reward+replay | eval | checkpoint | progress | rest | MFLOP/step | floor ms/step | bound steps/s |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in &report.rows {
        println!(
            "| {} | {} × {} | {:.0} | {:.2} | {:.2} | {:.3} | {:.2} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.0} | {:.2} | {:.0} |",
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
            r.floor_ms_per_step,
            r.bound_steps_per_s
        );
    }
    println!(
        "\nfloor: a step's products at the FMA peak of one job's cores, plus the simulator's \
         measured step on the simulator (rapier's, not products); no loop with these networks \
         and this simulator runs more steps per second here than the bound."
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{sac_update_ms, BENCH_SAC_DIMS};
    use crate::nn::actor_critic::Widths;

    /// The FLOPs of one SAC update (actor every update), counted by the products, are the minimum
    /// the networks need, by hand from the layer widths: a Linear of `i` inputs and `o` outputs
    /// costs i·o multiply-adds per sample forward, i·o for its weight gradient and i·o for its
    /// input gradient, and no input gradient is formed where nothing reads it (a network's first
    /// layers, the critics' observation branch in the actor step). One thread or two: the same
    /// count. This count is the `bench sac` floor's numerator.
    #[test]
    fn one_update_runs_the_products_its_networks_need_and_no_more() {
        let (obs, act) = BENCH_SAC_DIMS;
        let w = Widths::PAPER;
        let [c1, c2] = w.critic_obs;
        let [a1, a2] = w.actor_body;
        let (ca, ch, br) = (w.critic_act, w.critic_head, w.actor_branch);
        // Forward multiply-adds per sample of one critic and of the actor.
        let critic = obs * c1 + c1 * c2 + act * ca + (c2 + ca) * ch + ch;
        let actor = obs * a1 + a1 * a2 + 2 * (a2 * br + br * act);
        // Input gradients the critic step needs (head, then the observation branch's second
        // layer) and the actor step needs (head, then the action branch, towards the action).
        let critic_dx = ch + (c2 + ca) * ch + c1 * c2;
        let action_dx = ch + (c2 + ca) * ch + act * ca;
        let per_sample = (actor + 2 * critic) // targets: π(s'), two target critics
            + 2 * (critic + critic + critic_dx) // critic step: forward, weights, inputs
            + actor + 2 * critic + 2 * action_dx + actor + (actor - obs * a1); // actor step
        let batch = 32;
        let expected = (2 * batch * per_sample) as f64;
        for threads in [1, 2] {
            let (_, _, _, flops) = sac_update_ms(batch, 1, threads);
            assert_eq!(flops, expected, "{threads} thread(s)");
        }
    }
}
