//! `bench surrogate`: surrogate environment steps per second against the simulator's.

use super::*;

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
pub(crate) fn fit_step_ms(arch: Arch, batch: usize, threads: usize) -> (f64, f64) {
    use crate::nn::adam::{Adam, AdamConfig};
    use crate::nn::{zero_grad, Mode, Module, Param};
    use crate::surrogate::model::{Net, INPUT, STATE};
    use crate::tensor::Matrix;
    let _keep = crate::tensor::pool::keep_setting();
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
    (1e3 / train, 1e3 / eval)
}

/// Steps per second of `step` run for at least 0.5 s.
pub(crate) fn rate(mut step: impl FnMut() -> usize) -> f64 {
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
