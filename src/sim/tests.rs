//! Plausibility checks: the simulated robot behaves like SoftQ.

use super::*;
use crate::gait::{expert_trot, EXPERT_PERIOD_S};
use crate::rng::Stream;

const G: f64 = 9.81;

fn run(sim: &mut Sim, seconds: f64) {
    let steps = (seconds / sim.robot().ts).round() as usize;
    for _ in 0..steps {
        sim.step_control();
    }
}

#[test]
fn standing_robot_puts_its_weight_on_the_feet_and_settles() {
    let robot = Robot::nominal();
    let mut sim = Sim::new(&robot);
    run(&mut sim, 2.0);
    let s = sim.state();
    let weight = robot.mass() * G;
    let total: f64 = s.foot_force.iter().sum();
    eprintln!("feet {:?} sum {total} weight {weight}", s.foot_force);
    assert!(
        (total - weight).abs() < 0.02 * weight,
        "feet carry {total} N, m·g = {weight} N"
    );
    let speed = libm::sqrt(s.velocity.iter().map(|v| v * v).sum::<f64>());
    eprintln!("speed {speed} pos {:?} rpy {:?}", s.position, s.rpy);
    assert!(speed < 1e-3, "still moving at {speed} m/s");
}

#[test]
fn unloaded_leg_takes_the_commanded_shape() {
    let robot = Robot::nominal();
    let mut sim = Sim::with_options(&robot, Options { hold_in_air: true });
    let alpha_b = std::f64::consts::PI / 5.0;
    for (alpha_r, z_l) in [(0.0, 0.004), (std::f64::consts::FRAC_PI_2, 0.004)] {
        let pose = LegPose {
            alpha_b,
            alpha_r,
            z_l,
        };
        sim.set_pose_command([pose; 4]);
        run(&mut sim, 1.5);
        for shape in sim.leg_shapes() {
            eprintln!("commanded {pose:?} got {shape:?}");
            assert!((shape.alpha_b - alpha_b).abs() < 0.1 * alpha_b, "{shape:?}");
            assert!((shape.alpha_r - alpha_r).abs() < 0.05, "{shape:?}");
            assert!((shape.z_l - z_l).abs() < 0.1 * z_l, "{shape:?}");
        }
        // The foot moves opposite to the tendon-A side: towards −(cos α_r, sin α_r).
        let s = sim.state();
        let mount = mounts(&robot)[0];
        let dx = s.feet_body[0][0] - mount[0];
        let dy = s.feet_body[0][1] - mount[1];
        let dir = libm::atan2(-dy, -dx);
        assert!((dir - alpha_r).abs() < 0.05, "foot offset ({dx}, {dy})");
    }
}

/// The expert trot as leg poses at time t.
fn expert_poses(robot: &Robot, t: f64) -> [LegPose; 4] {
    expert_trot(t, EXPERT_PERIOD_S).leg_poses(&robot.actions, &robot.leg)
}

#[test]
fn expert_gait_walks_forward_for_ten_seconds() {
    let robot = Robot::nominal();
    let mut sim = Sim::new(&robot);
    let x0 = sim.state().position[0];
    let mut worst: f64 = 0.0;
    for k in 0..200 {
        sim.set_pose_command(expert_poses(&robot, k as f64 * robot.ts));
        sim.step_control();
        let s = sim.state();
        worst = worst.max(s.rpy[0].abs()).max(s.rpy[1].abs());
    }
    let s = sim.state();
    let speed = (s.position[0] - x0) / s.t;
    eprintln!(
        "expert: speed {speed} m/s, worst roll/pitch {worst}, energy {} J",
        s.energy
    );
    assert!((0.03..0.3).contains(&speed), "speed {speed} m/s");
    assert!(worst < 0.15, "|roll| or |pitch| reached {worst} rad");
}

#[test]
fn random_actions_stay_finite_and_above_ground() {
    let robot = Robot::nominal();
    let mut sim = Sim::new(&robot);
    let mut rng = Stream::new(7, "test-random-actions");
    let mut deepest: f64 = 0.0;
    for _ in 0..1000 {
        let a = crate::gait::Trot4([0; 4].map(|_| rng.uniform()));
        sim.set_pose_command(a.leg_poses(&robot.actions, &robot.leg));
        sim.step_control();
        let s = sim.state();
        assert!(s.position.iter().chain(&s.velocity).all(|v| v.is_finite()));
        deepest = deepest.max(s.penetration);
    }
    eprintln!("deepest penetration {deepest}");
    assert!(deepest < 0.005, "a foot went {deepest} m into the ground");
}

#[test]
fn same_commands_give_bit_identical_states() {
    let robot = Robot::nominal();
    let trace = || {
        let mut sim = Sim::new(&robot);
        let mut bits = Vec::new();
        for k in 0..20 {
            sim.set_pose_command(expert_poses(&robot, k as f64 * robot.ts));
            sim.step_control();
            let s = sim.state();
            bits.extend(s.position.iter().chain(&s.rpy).map(|v| v.to_bits()));
        }
        bits
    };
    assert_eq!(trace(), trace());
}

#[test]
fn servos_stall_where_the_tendons_reach_the_stall_torque() {
    // Hand computation: a straight leg compressed by z_l needs T = k_a·(z_l/N)/3 per tendon;
    // the servos stop at T = τ_stall/r_spool = 1.0987/0.021 = 52.32 N, i.e. at
    // z_l = N·3·T/k_a = 5·3·52.32/135000 = 5.813 mm — short of the 8 mm the gains ask for.
    let robot = Robot::nominal();
    let stall = robot.mech.segments as f64 * 3.0 * robot.servo.stall_torque
        / robot.servo.spool_radius
        / robot.mech.axial_stiffness;
    assert!((stall - 0.005813).abs() < 1e-6, "{stall}");
    let mut sim = Sim::with_options(&robot, Options { hold_in_air: true });
    let pose = LegPose {
        alpha_b: 0.0,
        alpha_r: 0.0,
        z_l: robot.actions.gain_z,
    };
    sim.set_pose_command([pose; 4]);
    run(&mut sim, 3.0);
    for shape in sim.leg_shapes() {
        assert!(
            (shape.z_l - stall).abs() < 0.03 * stall,
            "{shape:?}, stall at {stall}"
        );
    }
}
