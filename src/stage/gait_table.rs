//! `gait_table`: the expert trot gait sampled at T_s, as normalised actions, physical leg poses
//! (α_b in rad, z_l in mm) and tendon displacements d_A, d_B, d_C of every leg (eq. 2) —
//! the data of paper Fig. expert.

use serde::{Deserialize, Serialize};
use toml::Spanned;

use super::{Resolved, Stage, StageContext, Tables};
use crate::artifact::Frame;
use crate::error::{InputError, Result};
use crate::gait::{expert_trot, Leg, EXPERT_PERIOD_S};
use crate::input::domain::{Domain, Key, Keys, MANY};
use crate::input::value::{Count, Positive};
use crate::input::Source;
use crate::kinematics::tendon_displacements;
use crate::robot::{ActionGains, LegGeometry};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Raw {
    /// Robot file, relative to the working directory.
    robot: Spanned<String>,
    /// Which gait; only the expert trot exists so far.
    #[serde(default)]
    gait: Gait,
    /// Gait period in s (default 0.8 [P]).
    period: Option<Positive>,
    /// Number of periods sampled (default 2, as paper Fig. expert).
    periods: Option<Count>,
    /// Sampling time in s (default: the robot's T_s, 0.05 [P]).
    ts: Option<Positive>,
    /// Which action gains map the normalised actions: RL training (default) or data collection.
    #[serde(default)]
    gains: GainSet,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Gait {
    #[default]
    ExpertTrot,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GainSet {
    #[default]
    Training,
    Collection,
}

/// Resolved config. Only the robot values this stage uses are part of it (and of its hash).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GaitTableConfig {
    pub gait: Gait,
    /// Gait period in seconds.
    pub period_s: f64,
    pub periods: u64,
    /// Sampling time in seconds.
    pub ts_s: f64,
    pub gains: ActionGains,
    pub leg: LegGeometry,
}

impl Stage for GaitTableConfig {
    const KIND: &'static str = "gait_table";
    const VERSION: u32 = 1;
    type Raw = Raw;
    const DOMAINS: &'static [Keys] = &[(
        "",
        &[
            Key {
                path: "period",
                domain: Domain::POSITIVE,
            },
            Key {
                path: "periods",
                domain: Domain::count(MANY),
            },
            Key {
                path: "ts",
                domain: Domain::POSITIVE,
            },
        ],
    )];

    fn resolve(raw: Raw, src: &Source) -> Result<Resolved<Self>, InputError> {
        let robot = super::load_robot(src, &raw.robot)?;
        Ok(Resolved::alone(GaitTableConfig {
            gait: raw.gait,
            period_s: raw.period.map_or(EXPERT_PERIOD_S, |p| p.0),
            periods: raw.periods.map_or(2, |c| c.0),
            ts_s: raw.ts.map_or(robot.ts, |t| t.0),
            gains: match raw.gains {
                GainSet::Training => robot.actions,
                GainSet::Collection => robot.collect_actions,
            },
            leg: robot.leg,
        }))
    }

    fn uses_seed(&self) -> bool {
        false
    }

    fn tables(&self) -> Tables {
        vec![("table", columns())]
    }

    fn run(&self, ctx: &StageContext) -> Result<()> {
        table(self).write(ctx.out_dir, "table")
    }
}

fn columns() -> Vec<String> {
    let mut c: Vec<String> = [
        "t_s",
        "a_alpha_b1",
        "a_z_l1",
        "a_alpha_b2",
        "a_z_l2",
        "alpha_b1_rad",
        "z_l1_mm",
        "alpha_b2_rad",
        "z_l2_mm",
    ]
    .map(String::from)
    .to_vec();
    for leg in Leg::ALL {
        for tendon in ["a", "b", "c"] {
            c.push(format!("d_{tendon}_{}_mm", leg.name().to_lowercase()));
        }
    }
    c
}

/// The table itself (also used by tests and the report).
pub fn table(config: &GaitTableConfig) -> Frame {
    // Control steps k = 0..=n with t_k = k·T_s (not accumulated), n = ⌊periods·T / T_s⌋.
    let n = ((config.periods as f64 * config.period_s) / config.ts_s + 1e-9).floor() as usize;
    let mut cols: Vec<Vec<f64>> = vec![Vec::with_capacity(n + 1); columns().len()];
    for k in 0..=n {
        let t = k as f64 * config.ts_s;
        let action = expert_trot(t, config.period_s);
        let poses = action.leg_poses(&config.gains, &config.leg);
        let mut row = vec![t];
        row.extend_from_slice(&action.0);
        // Pair 1 is FL (index 0), pair 2 is FR (index 1).
        for pose in [poses[0], poses[1]] {
            row.push(pose.alpha_b);
            row.push(pose.z_l * 1000.0);
        }
        for pose in poses {
            row.extend(tendon_displacements(pose, &config.leg).map(|d| d * 1000.0));
        }
        for (col, v) in cols.iter_mut().zip(row) {
            col.push(v);
        }
    }
    let mut frame = Frame::new();
    for (name, values) in columns().iter().zip(cols) {
        frame.push_f64(name, values);
    }
    frame
}
