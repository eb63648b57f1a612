//! `tendon_inverse`: reads a `gait_table` and recovers every leg's pose from its three tendon
//! displacements with the inverse of eq. 2 — a check that the kinematics the simulator will
//! drive its legs with are consistent in both directions, and the first stage with an input.

use serde::{Deserialize, Serialize};
use toml::Spanned;

use super::{GaitTableConfig, InputRef, Resolved, Stage, StageContext, Tables};
use crate::artifact::Frame;
use crate::error::{InputError, Result};
use crate::gait::Leg;
use crate::input::domain::Keys;
use crate::input::Source;
use crate::kinematics::pose_from_tendons;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Raw {
    /// The `gait_table` stage to read.
    from: Spanned<String>,
}

/// Resolved config: nothing but the input (the geometry comes with the gait table's config).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TendonInverseConfig {}

impl Stage for TendonInverseConfig {
    const KIND: &'static str = "tendon_inverse";
    const VERSION: u32 = 1;
    type Raw = Raw;
    const DOMAINS: &'static [Keys] = &[];

    fn resolve(raw: Raw, _src: &Source) -> Result<Resolved<Self>, InputError> {
        Ok(Resolved {
            config: TendonInverseConfig {},
            inputs: vec![InputRef::new("from", raw.from, &[GaitTableConfig::KIND])],
        })
    }

    fn uses_seed(&self) -> bool {
        false
    }

    fn tables(&self) -> Tables {
        vec![("table", columns())]
    }

    fn run(&self, ctx: &StageContext) -> Result<()> {
        let (dir, gait_config) = ctx.input::<GaitTableConfig>("from")?;
        inverse(dir, &gait_config.leg)?.write(ctx.out_dir, "table")
    }
}

fn columns() -> Vec<String> {
    let mut c = vec!["t_s".to_string()];
    for leg in Leg::ALL {
        let l = leg.name().to_lowercase();
        c.extend([
            format!("alpha_b_{l}_rad"),
            format!("alpha_r_{l}_rad"),
            format!("z_l_{l}_mm"),
        ]);
    }
    c.extend(["max_err_alpha_b_rad", "max_err_z_l_mm"].map(String::from));
    c
}

/// Every leg's pose from the gait table in `dir`, and the largest error against the poses the
/// table was made from.
fn inverse(dir: &std::path::Path, leg: &crate::robot::LegGeometry) -> Result<Frame> {
    let gait = Frame::read_parquet(&dir.join("table.parquet"))?;
    let col = |name: &str| {
        gait.f64(name)
            .ok_or_else(|| InputError::at_path(dir, format!("gait table has no column `{name}`")))
    };
    let t = col("t_s")?;
    let mut out: Vec<Vec<f64>> = vec![Vec::with_capacity(t.len()); 3 * Leg::ALL.len()];
    let mut max_err_alpha = vec![0.0f64; t.len()];
    let mut max_err_z = vec![0.0f64; t.len()];
    for (li, leg_id) in Leg::ALL.iter().enumerate() {
        let l = leg_id.name().to_lowercase();
        let (da, db, dc) = (
            col(&format!("d_a_{l}_mm"))?,
            col(&format!("d_b_{l}_mm"))?,
            col(&format!("d_c_{l}_mm"))?,
        );
        let pair = leg_id.pair();
        let (want_b, want_z) = (
            col(&format!("alpha_b{pair}_rad"))?,
            col(&format!("z_l{pair}_mm"))?,
        );
        for k in 0..t.len() {
            let pose = pose_from_tendons([da[k] / 1000.0, db[k] / 1000.0, dc[k] / 1000.0], leg);
            // A negative bend in direction α_r is a positive bend in direction α_r + π.
            let signed_b = if libm::cos(pose.alpha_r - leg.alpha_r) < 0.0 {
                -pose.alpha_b
            } else {
                pose.alpha_b
            };
            out[3 * li].push(pose.alpha_b);
            out[3 * li + 1].push(pose.alpha_r);
            out[3 * li + 2].push(pose.z_l * 1000.0);
            max_err_alpha[k] = max_err_alpha[k].max((signed_b - want_b[k]).abs());
            max_err_z[k] = max_err_z[k].max((pose.z_l * 1000.0 - want_z[k]).abs());
        }
    }
    let names = columns();
    let mut frame = Frame::new();
    frame.push_f64(&names[0], t.to_vec());
    for (name, values) in names[1..]
        .iter()
        .zip(out.into_iter().chain([max_err_alpha, max_err_z]))
    {
        frame.push_f64(name, values);
    }
    Ok(frame)
}
