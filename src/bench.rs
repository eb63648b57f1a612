//! `softq bench ...`: performance figures measured the same way on every machine.
//!
//! `bench sim`: real-time factor (simulated seconds per wall second) of a robot under the
//! expert gait on one core, median of several repeats, for the robot file's physics settings
//! and, with `--sweep`, for cheaper settings beside it (fewer solver iterations, fewer leg
//! segments) with the expert's speed under each, so the speed–fidelity trade-off is visible.

use std::path::Path;
use std::time::Instant;

use serde::Serialize;

use crate::env::Env;
use crate::error::Result;
use crate::gait::{expert_trot, EXPERT_PERIOD_S};
use crate::robot::Robot;
use crate::sim::{EnvOptions, SoftqEnv};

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
    /// Forward speed of the expert over the run, m/s (the fidelity check beside the speed).
    pub expert_speed_m_s: f64,
    /// Whether a termination rule fired during the run.
    pub failed: bool,
}

/// Runs the expert gait for `seconds` on `robot` `repeats` times.
pub fn sim_run(robot: &Robot, seconds: f64, repeats: usize) -> SimRun {
    let steps = (seconds / robot.ts).round() as usize;
    let mut rtf = Vec::new();
    let mut speed = 0.0;
    let mut failed = false;
    for _ in 0..repeats {
        // Building and settling the robot is not part of the timed loop.
        let mut env = SoftqEnv::new(robot, EnvOptions::training(robot));
        env.reset(0);
        let start = Instant::now();
        let mut last = None;
        for k in 0..steps {
            let a = expert_trot(k as f64 * robot.ts, EXPERT_PERIOD_S);
            let step = env.step(&a.0);
            failed |= step.done;
            last = Some(step);
        }
        let wall = start.elapsed().as_secs_f64();
        rtf.push(steps as f64 * robot.ts / wall);
        let x = last
            .and_then(|s| s.info.body)
            .map_or(0.0, |b| b.position[0]);
        speed = x / (steps as f64 * robot.ts);
    }
    let mut sorted = rtf.clone();
    sorted.sort_by(f64::total_cmp);
    SimRun {
        segments: robot.mech.segments,
        solver_iterations: robot.physics.solver_iterations,
        substep_s: robot.physics.substep,
        real_time_factor: sorted[sorted.len() / 2],
        repeats: rtf,
        expert_speed_m_s: speed,
        failed,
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
        let variants: [(u64, u64, f64); 6] = [
            (5, 4, 0.002),
            (5, 2, 0.002),
            (5, 8, 0.001),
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
        println!(
            "{}",
            serde_json::to_string(&report).expect("plain data serialises")
        );
        return Ok(());
    }
    println!(
        "softq bench sim: {}, expert trot, {} s simulated, median of {} (one core)\n",
        report.robot, seconds, repeats
    );
    println!("| segments | solver iterations | substep (ms) | real-time factor | vs SimScape (1/30) | expert speed (m/s) |");
    println!("|---|---|---|---|---|---|");
    for (i, r) in report.runs.iter().enumerate() {
        println!(
            "| {}{} | {} | {} | {:.1}x | {:.0}x | {:.4}{} |",
            r.segments,
            if i == 0 { " (robot file)" } else { "" },
            r.solver_iterations,
            r.substep_s * 1000.0,
            r.real_time_factor,
            r.real_time_factor * 30.0,
            r.expert_speed_m_s,
            if r.failed { " (fell)" } else { "" }
        );
    }
    Ok(())
}
