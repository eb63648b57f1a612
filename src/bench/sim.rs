//! `bench sim`: real-time factor (simulated seconds per wall second) of a robot under the
//! expert gait on one core, median of several repeats, for the robot file's physics settings
//! and, with `--sweep`, for other settings beside it (fewer and more solver iterations, other
//! substeps, fewer leg segments) with the expert's speed, stability and COT under each and
//! its speed against the finest setting, so the speed–fidelity trade-off is visible.

use super::*;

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
