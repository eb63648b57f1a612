//! The robot file (`robots/*.toml`): every physical parameter of a SoftQ, with unit and source.
//! Read and validated like a spec (unknown keys rejected, errors with file, line and column).

use std::path::Path;

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use toml::Spanned;

use crate::error::InputError;
use crate::input::value::{Count, Finite, Limit, NonNegative, Positive, Probability};
use crate::input::Source;

/// A validated robot description.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Robot {
    pub name: String,
    pub body: Body,
    pub leg: LegGeometry,
    pub mech: LegMechanics,
    pub servo: Servo,
    pub actions: ActionGains,
    /// Action gains used when collecting surrogate training data [S].
    pub collect_actions: ActionGains,
    /// Foot–ground friction coefficient.
    pub friction: f64,
    pub sensing: Sensing,
    pub termination: Termination,
    /// Control sampling time T_s in seconds (default 0.05 [P]).
    pub ts: f64,
    pub physics: Physics,
    /// Foot–ground contact softness of rapier's contacts with the fixed ground: natural
    /// frequency (Hz) and damping ratio. Left out of the serialised robot (and so of stage
    /// hashes) at rapier's default, [`RAPIER_CONTACT`].
    #[serde(skip_serializing_if = "is_rapier_contact")]
    pub contact_softness: [f64; 2],
    /// The robot's sensors as the physical robot has them (`[sensors]`); `None` for a robot
    /// that is only simulated with its true state.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sensors: Option<Sensors>,
    /// The deviations from a base robot applied to this one (`[[deviation]]` of a file with
    /// `robot.base`), by name.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub deviations: Vec<String>,
}

/// Sensors of the physical robot, sampled every control step T_s [P] §5.3. Noise is
/// Gaussian with these standard deviations, drawn from the named stream `sensors`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Sensors {
    /// IMU accelerometer: noise σ (m/s²) and constant bias (body x, y, z, m/s²).
    pub accel_noise: f64,
    pub accel_bias: [f64; 3],
    /// IMU attitude: noise σ (rad) and bias (roll, pitch, yaw, rad).
    pub angle_noise: f64,
    pub angle_bias: [f64; 3],
    /// ToF distance sensor at the front of the torso, facing forward: noise σ (m), range (m),
    /// and the probability that a sample is missing.
    pub tof_noise: f64,
    pub tof_range: f64,
    pub tof_dropout: f64,
    /// Foot force sensors: noise σ (N) before the contact threshold.
    pub force_noise: f64,
    /// Time constant (s) of the leaky integration of the lateral and vertical accelerations
    /// into v_y, v_z (no distance sensor bounds their drift).
    pub velocity_leak: f64,
}

/// The torso (SI units).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Body {
    /// Leg mounts at (±mount_length/2, ±mount_width/2).
    pub mount_length: f64,
    pub mount_width: f64,
    pub start_height: f64,
    /// Collision box (x, y, z) in metres.
    pub box_size: [f64; 3],
    /// Sum of the point masses carried by the torso, kg (with `unlisted_g`).
    pub mass: f64,
}

/// Mechanics of one CTSA leg (SI units: m, kg, rad, N).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LegMechanics {
    pub thigh_length: f64,
    pub thigh_mass: f64,
    pub segments: u64,
    pub core_radius: f64,
    pub core_length: f64,
    pub core_mass: f64,
    pub disk_side: f64,
    pub disk_thickness: f64,
    pub disk_mass: f64,
    pub foot_radius: f64,
    pub foot_mass: f64,
    /// Per-joint limits: bending (rad) and axial compression (m).
    pub bend_limit: f64,
    pub axial_limit: f64,
    /// Per-joint passive spring-dampers: N·m/rad, N·m·s/rad, N/m, N·s/m.
    pub bend_stiffness: f64,
    pub bend_damping: f64,
    pub axial_stiffness: f64,
    pub axial_damping: f64,
    /// Axial stiffness of one tendon, N/m.
    pub tendon_stiffness: f64,
}

/// One TS-411MG servo winding a tendon on its spool.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Servo {
    pub stall_torque: f64,
    pub no_load_speed: f64,
    pub p_gain: f64,
    pub voltage: f64,
    pub spool_radius: f64,
    /// Control steps between the controller's command and the servos receiving it (0 in
    /// simulation; left out of the serialised robot when 0).
    #[serde(skip_serializing_if = "is_zero_u64")]
    pub latency_steps: u64,
    /// Dead band of the position loop at the spool, rad: errors below it are not corrected
    /// (0 in simulation; left out of the serialised robot when 0).
    #[serde(skip_serializing_if = "is_zero_f64")]
    pub dead_band: f64,
    /// Travel of each servo about its centre (the straight, uncompressed leg), rad at the
    /// spool: commands beyond ±travel are clipped (`None`: no limit; left out of the
    /// serialised robot then).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub travel: Option<f64>,
}

/// rapier's softness of contacts with fixed bodies: 60 Hz, ζ = 10
/// (`SpringCoefficients::contact_static_defaults`).
pub const RAPIER_CONTACT: [f64; 2] = [60.0, 10.0];

/// `robots/softq.toml`, the robot every committed experiment uses, compiled in (the Python
/// package's default robot: an installed wheel or a built sdist needs no checkout).
pub const SOFTQ_ROBOT_TOML: &str = include_str!("../robots/softq.toml");

fn is_rapier_contact(v: &[f64; 2]) -> bool {
    *v == RAPIER_CONTACT
}

fn is_zero_u64(v: &u64) -> bool {
    *v == 0
}

fn is_zero_f64(v: &f64) -> bool {
    *v == 0.0
}

/// Observation normalisation and noise.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Sensing {
    pub gain_angle: [f64; 3],
    pub gain_velocity: f64,
    pub gain_force: f64,
    pub contact_threshold: f64,
    pub noise_var_angle: f64,
    pub noise_var_velocity: f64,
    pub noise_var_force: f64,
}

/// When an episode ends.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Termination {
    pub max_roll: f64,
    pub max_pitch: f64,
    pub max_bend: f64,
}

/// Physics step settings.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Physics {
    pub substep: f64,
    pub solver_iterations: u64,
    pub settle_time: f64,
    /// Factor on the leg segments' rotational inertia (not their mass).
    pub segment_inertia_scale: f64,
}

impl LegMechanics {
    /// Length of one (core, disk) segment, m.
    pub fn segment_length(&self) -> f64 {
        self.core_length + self.disk_thickness
    }

    /// Mass of one leg below the mount, kg.
    pub fn mass(&self) -> f64 {
        self.thigh_mass + self.segments as f64 * (self.core_mass + self.disk_mass) + self.foot_mass
    }
}

impl Robot {
    /// Total mass, kg.
    pub fn mass(&self) -> f64 {
        self.body.mass + 4.0 * self.mech.mass()
    }
}

/// Tendon geometry of one CTSA leg, as eq. 2 sees it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LegGeometry {
    /// Tendon radius R_d in metres (default 0.017 [S]).
    pub r_d: f64,
    /// Factor on α_b in the tendon displacements (default 1.158 [S]; 1 is the paper's eq. 2).
    pub bend_correction: f64,
    /// Bending direction α_r in radians (default 0, towards +x [T, S]).
    pub alpha_r: f64,
}

/// Maps a normalised action a ∈ [0, 1] to a leg pose [T, S]:
/// α_b = 2·gain_b·(a − 0.5), z_l = gain_z·a.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ActionGains {
    /// Bending gain in radians (default π/5 [S]).
    pub gain_b: f64,
    /// Compression gain in metres (default 0.008 [S]).
    pub gain_z: f64,
}

/// The deviations that `choice` selects; a name defined twice is an error at its second
/// definition, an unknown choice the caller's error (`unknown`).
fn chosen_deviations<'a>(
    src: &Source,
    deviations: &'a [RawDeviation],
    choice: &Deviations,
    path: &Path,
    unknown: &dyn Fn(String) -> InputError,
) -> Result<Vec<&'a RawDeviation>, InputError> {
    let names: Vec<&str> = deviations
        .iter()
        .map(|d| d.name.get_ref().as_str())
        .collect();
    for (i, d) in deviations.iter().enumerate() {
        if names[..i].contains(&d.name.get_ref().as_str()) {
            return Err(src.error(
                Some(d.name.span()),
                format!("deviation `{}` is defined twice", d.name.get_ref()),
            ));
        }
    }
    Ok(match choice {
        Deviations::All => deviations.iter().collect(),
        Deviations::None => Vec::new(),
        Deviations::Only(name) => match deviations.iter().find(|d| d.name.get_ref() == name) {
            Some(d) => vec![d],
            None => {
                return Err(unknown(format!(
                    "{} has no deviation `{name}`, expected `all`, `none` or one of {}",
                    path.display(),
                    names
                        .iter()
                        .map(|n| format!("`{n}`"))
                        .collect::<Vec<_>>()
                        .join(", ")
                )))
            }
        },
    })
}

/// The robot of a parsed file (units converted, cross-key rules checked).
fn build(raw: RawRobotFile, path: &Path) -> Result<Robot, InputError> {
    let g = 1e-3; // grams to kg
    let (l, b) = (raw.leg, raw.body);
    let robot = Robot {
        name: raw.robot.name,
        body: Body {
            mount_length: b.mount_length.0,
            mount_width: b.mount_width.0,
            start_height: b.start_height.0,
            box_size: b.box_size.map(|v| v.0),
            mass: b
                .masses_g
                .iter()
                .map(|m| m.count.0 as f64 * m.grams.0 * g)
                .sum::<f64>()
                + b.unlisted_g.map_or(0.0, |m| m.0 * g),
        },
        leg: LegGeometry {
            r_d: l.r_d.0,
            bend_correction: l.bend_correction.0,
            alpha_r: l.alpha_r.0,
        },
        mech: l.mechanics(),
        servo: Servo {
            stall_torque: raw.servo.stall_torque.0,
            no_load_speed: raw.servo.no_load_speed.0,
            p_gain: raw.servo.p_gain.0,
            voltage: raw.servo.voltage.0,
            spool_radius: raw.servo.spool_radius.0,
            latency_steps: raw.servo.latency_steps.unwrap_or(0),
            dead_band: raw.servo.dead_band.map_or(0.0, |v| v.0),
            travel: raw.servo.travel.and_then(|v| v.0),
        },
        actions: ActionGains {
            gain_b: raw.actions.gain_b.0,
            gain_z: raw.actions.gain_z.0,
        },
        collect_actions: ActionGains {
            gain_b: raw.actions.collect_gain_b.0,
            gain_z: raw.actions.collect_gain_z.0,
        },
        friction: raw.contact.friction.0,
        contact_softness: [
            raw.contact
                .natural_frequency
                .map_or(RAPIER_CONTACT[0], |v| v.0),
            raw.contact.damping_ratio.map_or(RAPIER_CONTACT[1], |v| v.0),
        ],
        sensors: raw.sensors.map(|s| s.sensors()),
        deviations: Vec::new(),
        sensing: raw.sensing.sensing(),
        termination: Termination {
            max_roll: raw.termination.max_roll.0,
            max_pitch: raw.termination.max_pitch.0,
            max_bend: raw.termination.max_bend.0,
        },
        ts: raw.control.ts.0,
        physics: Physics {
            substep: raw.physics.substep.0,
            solver_iterations: raw.physics.solver_iterations.0,
            settle_time: raw.physics.settle_time.0,
            segment_inertia_scale: raw.physics.segment_inertia_scale.0,
        },
    };
    // Rules that span keys: reported at the file, naming the keys.
    let steps = robot.ts / robot.physics.substep;
    if (steps - steps.round()).abs() > 1e-6 {
        return Err(InputError::at_path(
            path,
            format!(
                "control.ts = {} s is not a whole number of physics.substep = {} s",
                robot.ts, robot.physics.substep
            ),
        ));
    }
    Ok(robot)
}

impl RawLeg {
    /// The leg's masses, sizes, limits and joint constants in SI units (grams to kg, degrees
    /// to radians).
    fn mechanics(&self) -> LegMechanics {
        let g = 1e-3;
        let deg = std::f64::consts::PI / 180.0;
        LegMechanics {
            thigh_length: self.thigh_length.0,
            thigh_mass: self.thigh_g.0 * g,
            segments: self.segments.0,
            core_radius: self.core_radius.0,
            core_length: self.core_length.0,
            core_mass: self.core_g.0 * g,
            disk_side: self.disk_side.0,
            disk_thickness: self.disk_thickness.0,
            disk_mass: self.disk_g.0 * g,
            foot_radius: self.foot_radius.0,
            foot_mass: self.foot_g.0 * g,
            bend_limit: self.bend_limit.0 * deg,
            axial_limit: self.axial_limit.0,
            bend_stiffness: self.bend_stiffness.0 / deg,
            bend_damping: self.bend_damping.0 / deg,
            axial_stiffness: self.axial_stiffness.0,
            axial_damping: self.axial_damping.0,
            tendon_stiffness: self.tendon_stiffness.0,
        }
    }
}

impl RawSensors {
    fn sensors(&self) -> Sensors {
        Sensors {
            accel_noise: self.accel_noise.0,
            accel_bias: self.accel_bias.map(|v| v.0),
            angle_noise: self.angle_noise.0,
            angle_bias: self.angle_bias.map(|v| v.0),
            tof_noise: self.tof_noise.0,
            tof_range: self.tof_range.0,
            tof_dropout: self.tof_dropout.0,
            force_noise: self.force_noise.0,
            velocity_leak: self.velocity_leak.0,
        }
    }
}

impl RawSensing {
    fn sensing(&self) -> Sensing {
        Sensing {
            gain_angle: self.gain_angle.map(|v| v.0),
            gain_velocity: self.gain_velocity.0,
            gain_force: self.gain_force.0,
            contact_threshold: self.contact_threshold.0,
            noise_var_angle: self.noise_var_angle.0,
            noise_var_velocity: self.noise_var_velocity.0,
            noise_var_force: self.noise_var_force.0,
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRobotFile {
    robot: RawRobot,
    body: RawBody,
    leg: RawLeg,
    servo: RawServo,
    actions: RawActions,
    contact: RawContact,
    sensing: RawSensing,
    termination: RawTermination,
    control: RawControl,
    physics: RawPhysics,
    sensors: Option<RawSensors>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRobot {
    name: String,
    #[serde(default)]
    #[expect(
        dead_code,
        reason = "for the reader of the file: checked to be text, not used"
    )]
    description: String,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBody {
    mount_length: Positive,
    mount_width: Positive,
    start_height: Positive,
    #[serde(rename = "box")]
    box_size: [Positive; 3],
    masses_g: Vec<RawMass>,
    #[serde(default)]
    unlisted_g: Option<NonNegative>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMass {
    #[expect(
        dead_code,
        reason = "for the reader of the file: checked to be text, not used"
    )]
    what: String,
    count: Count,
    grams: Positive,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLeg {
    r_d: Positive,
    bend_correction: Positive,
    alpha_r: Finite,
    thigh_length: Positive,
    thigh_g: Positive,
    segments: Count,
    core_radius: Positive,
    core_length: Positive,
    core_g: Positive,
    disk_side: Positive,
    disk_thickness: Positive,
    disk_g: Positive,
    foot_radius: Positive,
    foot_g: Positive,
    bend_limit: Positive,
    axial_limit: Positive,
    bend_stiffness: Positive,
    bend_damping: Positive,
    axial_stiffness: Positive,
    axial_damping: Positive,
    tendon_stiffness: Positive,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawServo {
    stall_torque: Positive,
    no_load_speed: Positive,
    p_gain: Positive,
    voltage: Positive,
    spool_radius: Positive,
    #[serde(default)]
    latency_steps: Option<u64>,
    #[serde(default)]
    dead_band: Option<NonNegative>,
    #[serde(default)]
    travel: Option<Limit>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawActions {
    gain_b: Positive,
    gain_z: Positive,
    collect_gain_b: Positive,
    collect_gain_z: Positive,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawContact {
    friction: Positive,
    natural_frequency: Option<Positive>,
    damping_ratio: Option<Positive>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSensors {
    accel_noise: NonNegative,
    accel_bias: [Finite; 3],
    angle_noise: NonNegative,
    angle_bias: [Finite; 3],
    tof_noise: NonNegative,
    tof_range: Positive,
    tof_dropout: Probability,
    force_noise: NonNegative,
    velocity_leak: Positive,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSensing {
    gain_angle: [Positive; 3],
    gain_velocity: Positive,
    gain_force: Positive,
    contact_threshold: Positive,
    noise_var_angle: NonNegative,
    noise_var_velocity: NonNegative,
    noise_var_force: NonNegative,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTermination {
    max_roll: Positive,
    max_pitch: Positive,
    max_bend: Positive,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawControl {
    ts: Positive,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPhysics {
    substep: Positive,
    solver_iterations: Count,
    settle_time: NonNegative,
    segment_inertia_scale: Positive,
}

/// Which `[[deviation]]`s of a robot file with a `robot.base` to apply (a plain robot file has
/// none, and every choice but `Only` reads it as it is).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub enum Deviations {
    #[default]
    All,
    None,
    Only(String),
}

/// A robot file written as deviations from another: `[robot] base = "softq.toml"` (relative
/// to this file) and `[[deviation]]`s, each a named, explained set of keys of the base file.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawOverlay {
    robot: RawOverlayHead,
    #[serde(default)]
    deviation: Vec<RawDeviation>,
    sensors: Option<RawSensors>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawOverlayHead {
    name: String,
    #[serde(default)]
    #[expect(
        dead_code,
        reason = "for the reader of the file: checked to be text, not used"
    )]
    description: String,
    base: Spanned<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDeviation {
    name: Spanned<String>,
    /// Which cause of the reality gap it stands for (the paper's words where it names one).
    #[expect(
        dead_code,
        reason = "for the reader of the file: checked to be text, not used"
    )]
    cause: String,
    /// Why these values.
    #[expect(
        dead_code,
        reason = "for the reader of the file: checked to be text, not used"
    )]
    why: String,
    /// Dotted keys of the base file and their values here.
    set: BTreeMap<Spanned<String>, Spanned<toml::Value>>,
}

impl Robot {
    /// Reads and validates a robot file (with every deviation, if it has a base).
    pub fn load(path: &Path) -> Result<Robot, InputError> {
        Robot::load_with(path, &Deviations::All, &|m| InputError::at_path(path, m))
    }

    /// Reads a robot file with the chosen deviations; `unknown` makes the error for a choice
    /// the file does not have (the caller knows where the choice was written).
    pub fn load_with(
        path: &Path,
        choice: &Deviations,
        unknown: &dyn Fn(String) -> InputError,
    ) -> Result<Robot, InputError> {
        Robot::from_source(Source::read(path)?, choice, unknown)
    }

    /// A robot file's `text`, named `path` in errors (e.g. a file compiled into a program:
    /// the Python package carries `robots/softq.toml` so). A `robot.base` is read relative
    /// to `path`.
    pub fn load_text(path: &Path, text: String) -> Result<Robot, InputError> {
        Robot::from_source(Source::from_text(path, text), &Deviations::All, &|m| {
            InputError::at_path(path, m)
        })
    }

    fn from_source(
        src: Source,
        choice: &Deviations,
        unknown: &dyn Fn(String) -> InputError,
    ) -> Result<Robot, InputError> {
        let path = &src.path.clone();
        let table: toml::Table = toml::from_str(src.file_text()).map_err(|e| src.toml_error(&e))?;
        let has_base = table
            .get("robot")
            .and_then(|r| r.as_table())
            .is_some_and(|r| r.contains_key("base"));
        if !has_base {
            if let Deviations::Only(name) = choice {
                return Err(unknown(format!(
                    "{} has no deviations (no `robot.base`), so none named `{name}`",
                    path.display()
                )));
            }
            let raw: RawRobotFile =
                toml::from_str(src.file_text()).map_err(|e| src.toml_error(&e))?;
            return build(raw, path);
        }
        let overlay: RawOverlay =
            toml::from_str(src.file_text()).map_err(|e| src.toml_error(&e))?;
        let chosen = chosen_deviations(&src, &overlay.deviation, choice, path, unknown)?;
        let base = &overlay.robot.base;
        let base_path = path.parent().unwrap_or(Path::new(".")).join(base.get_ref());
        let base_src = Source::read(&base_path).map_err(|e| {
            src.error(
                Some(base.span()),
                format!("base robot `{}`: {e}", base.get_ref()),
            )
        })?;
        let mut merged: toml::Table =
            toml::from_str(base_src.file_text()).map_err(|e| base_src.toml_error(&e))?;
        // The base must be a valid robot file on its own (errors at its line and column).
        toml::from_str::<RawRobotFile>(base_src.file_text())
            .map_err(|e| base_src.toml_error(&e))?;
        let base_raw = |t: &toml::Table| toml::Value::Table(t.clone()).try_into::<RawRobotFile>();
        for d in &chosen {
            for (key, value) in &d.set {
                let at = |m: String| {
                    src.error(
                        Some(key.span()),
                        format!("deviation `{}`: {m}", d.name.get_ref()),
                    )
                };
                set_key(&mut merged, key.get_ref(), value.get_ref().clone())
                    .map_err(|m| at(format!("{m} in the base robot {}", base_path.display())))?;
                if let Err(e) = base_raw(&merged) {
                    return Err(at(format!("`{}`: {}", key.get_ref(), e.message().trim())));
                }
            }
        }
        let mut raw = base_raw(&merged).expect("checked after every key");
        if overlay.sensors.is_some() {
            raw.sensors = overlay.sensors;
        }
        raw.robot.name = overlay.robot.name;
        let mut robot = build(raw, path)?;
        robot.deviations = chosen.iter().map(|d| d.name.get_ref().clone()).collect();
        Ok(robot)
    }

    /// The nominal robot, `robots/softq.toml` (for tests and benchmarks run from the repository).
    pub fn nominal() -> Robot {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("robots/softq.toml");
        Robot::load(&path).unwrap_or_else(|e| panic!("{e}"))
    }

    /// Physics substeps per control step.
    pub fn substeps(&self) -> usize {
        (self.ts / self.physics.substep).round() as usize
    }
}

/// Sets a dotted key of a parsed robot file to `value`: the key must exist there, with a value
/// of the same type (an integer may replace a float).
fn set_key(table: &mut toml::Table, key: &str, value: toml::Value) -> Result<(), String> {
    let parts: Vec<&str> = key.split('.').collect();
    let (last, parents) = parts.split_last().expect("split gives one part at least");
    let mut t = table;
    let mut path = String::new();
    for p in parents {
        let keys: Vec<String> = t.keys().cloned().collect();
        path.push_str(p);
        t = match t.get_mut(*p).and_then(toml::Value::as_table_mut) {
            Some(t) => t,
            None => return Err(no_key(&path, p, &keys)),
        };
        path.push('.');
    }
    let keys: Vec<String> = t.keys().cloned().collect();
    let Some(old) = t.get(*last) else {
        return Err(no_key(key, last, &keys));
    };
    let same = std::mem::discriminant(old) == std::mem::discriminant(&value)
        || (old.is_float() && value.is_integer());
    if !same {
        return Err(format!(
            "`{key}` is {} there, not {}",
            old.type_str(),
            value.type_str()
        ));
    }
    let value = match (old.is_float(), value.as_integer()) {
        (true, Some(i)) => toml::Value::Float(i as f64),
        _ => value,
    };
    t.insert(last.to_string(), value);
    Ok(())
}

fn no_key(key: &str, last: &str, keys: &[String]) -> String {
    let hint = crate::input::did_you_mean(last, keys.iter().map(String::as_str))
        .map(|s| format!(" (did you mean `{s}`?)"))
        .unwrap_or_default();
    format!("no key `{key}`{hint}")
}
