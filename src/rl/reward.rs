//! The paper's gait reward, eq. 12, as the thesis code implements it [S]:
//!
//! r = ε1·T_s/T_f + (1 − ε2·|v_x − v_ref|) − ε3·Σ|a_t − 2a_{t−1} + a_{t−2}|
//!     − ε4·max(|b1 + b2 − 1| − 0.4, 0)² − ε5·[(0.5 − MA16(b1))² + (MA16(b2) − 0.5)²]
//!     (− v_y² in the post-training model)
//!
//! with ε = [5, 1/v_ref, 0.25, 10, 3] (ε4 = 100 in post-training [P]), b1, b2 the normalised
//! bending actions of the two diagonal pairs ([`crate::env::Info::pair_bends`]: a[0], a[2] in
//! the trot space, the bends the 12 tendon commands produce in the 12-motor space) and MA16 the mean of the last 16 (up to 16 at the start of an
//! episode) values, the current one included. The jerk term needs two earlier actions and is
//! zero before. v_x, v_y are the step's noise-free heading-frame velocities. The 0.4 band is
//! the code's σ_threshold (the paper gives no number).

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::env::Step;
use crate::input::domain::{Domain, Key};

/// Turns environment steps into rewards.
pub trait Reward {
    /// Called at the start of every episode.
    fn reset(&mut self);
    /// The reward for having applied `action` and reached `step`.
    fn reward(&mut self, step: &Step, action: &[f64]) -> f64;
    /// Names of the terms the reward is the sum of, in the order they are added (none for a
    /// reward without parts).
    fn term_names(&self) -> &'static [&'static str] {
        &[]
    }
    /// The last reward's terms, in the order of [`Reward::term_names`], each as it was added
    /// (penalties negative).
    fn last_terms(&self) -> &[f64] {
        &[]
    }
}

/// Settings of eq. 12.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GaitRewardConfig {
    /// Reference speed v_ref, m/s (0.2, 0.3, 0.5 in the paper's runs).
    pub v_ref: f64,
    /// Episode length T_f, s (5 [P]).
    pub t_f: f64,
    /// Sampling time T_s, s.
    pub ts: f64,
    pub eps1: f64,
    pub eps3: f64,
    pub eps4: f64,
    pub eps5: f64,
    /// Subtract v_y² (the post-training model [S]).
    pub lateral_penalty: bool,
}

impl Default for GaitRewardConfig {
    fn default() -> GaitRewardConfig {
        GaitRewardConfig {
            v_ref: 0.3,
            t_f: 5.0,
            ts: 0.05,
            eps1: 5.0,
            eps3: 0.25,
            eps4: 10.0,
            eps5: 3.0,
            lateral_penalty: false,
        }
    }
}

impl GaitRewardConfig {
    /// The domains of its spec keys (under `env.reward.`): v_ref > 0, as ε2 = 1/v_ref (a
    /// negative v_ref turns the speed term's sign, 0 divides by zero); every ε ≥ 0, the signs
    /// eq. 12 gives them (each term is added or subtracted as printed) [P] eq. 12.
    pub const DOMAINS: &'static [Key] = &[
        Key {
            path: "v_ref",
            domain: Domain::POSITIVE,
        },
        Key {
            path: "t_f",
            domain: Domain::POSITIVE,
        },
        Key {
            path: "ts",
            domain: Domain::Derived("T_s is the robot file's control period"),
        },
        Key {
            path: "eps1",
            domain: Domain::NON_NEGATIVE,
        },
        Key {
            path: "eps3",
            domain: Domain::NON_NEGATIVE,
        },
        Key {
            path: "eps4",
            domain: Domain::NON_NEGATIVE,
        },
        Key {
            path: "eps5",
            domain: Domain::NON_NEGATIVE,
        },
    ];
}

/// Names of eq. 12's terms in the order they are added: ε1·T_s/T_f (staying up), the speed
/// term, the jerk, the pair-sum band, the MA16 balance of the pairs, −v_y² (zero when off).
pub const GAIT_TERMS: [&str; 6] = ["alive", "speed", "jerk", "band", "ma16", "lateral"];

/// Eq. 12 with its action history.
#[derive(Debug, Clone)]
pub struct GaitReward {
    pub config: GaitRewardConfig,
    /// The last step's terms, in the order of [`GAIT_TERMS`].
    terms: [f64; 6],
    history: VecDeque<Vec<f64>>,
    /// The last 16 pair bends (b1, b2), newest first.
    bends: VecDeque<[f64; 2]>,
}

impl GaitReward {
    pub fn new(config: GaitRewardConfig) -> GaitReward {
        GaitReward {
            config,
            terms: [0.0; 6],
            history: VecDeque::new(),
            bends: VecDeque::new(),
        }
    }
}

impl Reward for GaitReward {
    fn reset(&mut self) {
        self.history.clear();
        self.bends.clear();
    }

    fn reward(&mut self, step: &Step, action: &[f64]) -> f64 {
        let c = &self.config;
        self.history.push_front(action.to_vec());
        self.history.truncate(3);
        let v = step.info.velocity;
        let mut t = [0.0; 6];
        t[0] = c.eps1 * c.ts / c.t_f;
        t[1] = 1.0 - (v[0] - c.v_ref).abs() / c.v_ref;
        if self.history.len() >= 3 {
            let (a0, a1, a2) = (&self.history[0], &self.history[1], &self.history[2]);
            let jerk: f64 = (0..a0.len())
                .map(|i| (a0[i] - 2.0 * a1[i] + a2[i]).abs())
                .sum();
            t[2] = -(c.eps3 * jerk);
        }
        let [b1, b2] = step.info.pair_bends;
        self.bends.push_front([b1, b2]);
        self.bends.truncate(16);
        let band = ((b1 + b2 - 1.0).abs() - 0.4).max(0.0);
        t[3] = -(c.eps4 * band * band);
        let n = self.bends.len() as f64;
        let ma1 = self.bends.iter().map(|b| b[0]).sum::<f64>() / n;
        let ma2 = self.bends.iter().map(|b| b[1]).sum::<f64>() / n;
        let (d1, d2) = (0.5 - ma1, ma2 - 0.5);
        t[4] = -(c.eps5 * (d1 * d1 + d2 * d2));
        if c.lateral_penalty {
            t[5] = -(v[1] * v[1]);
        }
        self.terms = t;
        // Added in order (x + (−y) is x − y exactly); a term that is zero adds nothing
        // (x + (−0) = x), so the sum is eq. 12's.
        t.iter().skip(1).fold(t[0], |r, term| r + term)
    }

    fn term_names(&self) -> &'static [&'static str] {
        &GAIT_TERMS
    }

    fn last_terms(&self) -> &[f64] {
        &self.terms
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Info;

    fn step(vx: f64, vy: f64, a: &[f64]) -> Step {
        Step {
            obs: vec![],
            done: false,
            info: Info {
                t: 0.0,
                rpy: [0.0; 3],
                rates: [0.0; 3],
                velocity: [vx, vy, 0.0],
                foot_force: [0.0; 4],
                pair_bends: [a[0], a[2]],
                body: None,
                termination: None,
            },
        }
    }

    #[test]
    fn eq12_matches_a_hand_computation() {
        let mut r = GaitReward::new(GaitRewardConfig::default());
        // Step 1, a = [0.5, 0, 0.5, 0], v_x = v_ref: 5·0.05/5 + 1 = 1.05 (no jerk yet, b1 + b2 = 1,
        // MA = 0.5).
        assert!(
            (r.reward(
                &step(0.3, 0.0, &[0.5, 0.0, 0.5, 0.0]),
                &[0.5, 0.0, 0.5, 0.0]
            ) - 1.05)
                .abs()
                < 1e-12
        );
        // Step 2, a = [1, 1, 1, 1], v_x = 0.15: speed term 1 − 0.15/0.3 = 0.5;
        // band: |1 + 1 − 1| − 0.4 = 0.6 → −10·0.36 = −3.6; MA16(b1) = MA16(b2) = 0.75 →
        // −3·(0.0625 + 0.0625) = −0.375. Total 0.05 + 0.5 − 3.6 − 0.375 = −3.425.
        let got = r.reward(&step(0.15, 0.0, &[1.0; 4]), &[1.0; 4]);
        assert!((got + 3.425).abs() < 1e-12, "{got}");
        // Step 3, a = [0, 0, 0, 0]: jerk Σ|0 − 2 + 0.5| or |0 − 2 + 0| = 1.5 + 2 + 1.5 + 2 = 7
        // → −1.75; band |0 − 1| − 0.4 = 0.6 → −3.6; MA = 0.5 → 0; v_x = 0.3 → 1.
        // With the lateral penalty on and v_y = 0.1: −0.01 more.
        r.config.lateral_penalty = true;
        let got = r.reward(&step(0.3, 0.1, &[0.0; 4]), &[0.0; 4]);
        assert!(
            (got - (0.05 + 1.0 - 1.75 - 3.6 - 0.01)).abs() < 1e-12,
            "{got}"
        );
        // The same step term by term, and their sum is the reward, bit for bit.
        let want = [0.05, 1.0, -1.75, -3.6, 0.0, -0.01];
        for (name, (t, w)) in GAIT_TERMS.iter().zip(r.last_terms().iter().zip(want)) {
            assert!((t - w).abs() < 1e-12, "{name}: {t} vs {w}");
        }
        assert_eq!(r.last_terms().iter().sum::<f64>().to_bits(), got.to_bits());
    }
}
