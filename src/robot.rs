//! The robot file (`robots/*.toml`): every physical parameter of a SoftQ, with unit and source.
//! Read and validated like a spec (unknown keys rejected, errors with file, line and column).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::InputError;
use crate::spec::value::{Finite, Positive};
use crate::spec::Source;

/// A validated robot description.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Robot {
    pub name: String,
    pub leg: LegGeometry,
    pub actions: ActionGains,
    /// Action gains used when collecting surrogate training data [S].
    pub collect_actions: ActionGains,
    /// Control sampling time T_s in seconds (default 0.05 [P]).
    pub ts: f64,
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

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRobotFile {
    robot: RawRobot,
    leg: RawLeg,
    actions: RawActions,
    control: RawControl,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRobot {
    name: String,
    #[serde(default)]
    #[allow(dead_code)]
    description: String,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLeg {
    r_d: Positive,
    bend_correction: Positive,
    alpha_r: Finite,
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
struct RawControl {
    ts: Positive,
}

impl Robot {
    /// Reads and validates a robot file.
    pub fn load(path: &Path) -> Result<Robot, InputError> {
        let src = Source::read(path)?;
        let raw: RawRobotFile = toml::from_str(src.file_text()).map_err(|e| src.toml_error(&e))?;
        Ok(Robot {
            name: raw.robot.name,
            leg: LegGeometry {
                r_d: raw.leg.r_d.0,
                bend_correction: raw.leg.bend_correction.0,
                alpha_r: raw.leg.alpha_r.0,
            },
            actions: ActionGains {
                gain_b: raw.actions.gain_b.0,
                gain_z: raw.actions.gain_z.0,
            },
            collect_actions: ActionGains {
                gain_b: raw.actions.collect_gain_b.0,
                gain_z: raw.actions.collect_gain_z.0,
            },
            ts: raw.control.ts.0,
        })
    }
}
