//! Action spaces and gaits: the 4-action trot space of the paper (§3.2), its mapping to leg
//! poses, and the expert trot gait (paper Fig. expert).

mod expert;

pub use expert::{expert_trot, EXPERT_PERIOD_S};

use crate::kinematics::LegPose;
use crate::robot::{ActionGains, LegGeometry};

/// The four legs in the paper's order of the contact forces: front left, front right,
/// rear right, rear left [P] §3.2.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Leg {
    FL,
    FR,
    RR,
    RL,
}

impl Leg {
    pub const ALL: [Leg; 4] = [Leg::FL, Leg::FR, Leg::RR, Leg::RL];

    pub fn name(self) -> &'static str {
        match self {
            Leg::FL => "FL",
            Leg::FR => "FR",
            Leg::RR => "RR",
            Leg::RL => "RL",
        }
    }

    /// Diagonal pair of the trot gait: 1 for FL and RR, 2 for FR and RL [P] §3.2.
    pub fn pair(self) -> usize {
        match self {
            Leg::FL | Leg::RR => 1,
            Leg::FR | Leg::RL => 2,
        }
    }
}

/// A normalised trot action a = [α_b1, z_l1, α_b2, z_l2] ∈ [0, 1]⁴ [P] §3.2; subscript 1 is
/// the FL+RR pair, 2 the FR+RL pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trot4(pub [f64; 4]);

/// The trot action that holds the settled start s0: straight, uncompressed legs.
pub const REST_TROT: [f64; 4] = [0.5, 0.0, 0.5, 0.0];

impl Trot4 {
    /// Normalised (bending, compression) of a leg's pair.
    pub fn of_leg(&self, leg: Leg) -> (f64, f64) {
        let i = 2 * (leg.pair() - 1);
        (self.0[i], self.0[i + 1])
    }

    /// Physical pose of every leg (order [`Leg::ALL`]) through the action mapping [T, S]:
    /// α_b = 2·gain_b·(a_b − 0.5), z_l = gain_z·a_z, α_r from the robot.
    pub fn leg_poses(&self, gains: &ActionGains, geom: &LegGeometry) -> [LegPose; 4] {
        Leg::ALL.map(|leg| {
            let (a_b, a_z) = self.of_leg(leg);
            LegPose {
                alpha_b: 2.0 * gains.gain_b * (a_b - 0.5),
                alpha_r: geom.alpha_r,
                z_l: gains.gain_z * a_z,
            }
        })
    }
}
