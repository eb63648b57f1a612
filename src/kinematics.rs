//! Tendon kinematics of a CTSA leg: the paper's inverse kinematics (eq. 2) from a leg pose
//! (α_b, α_r, z_l) to the three tendon displacements (d_A, d_B, d_C), and its inverse.

use std::f64::consts::PI;

use crate::robot::LegGeometry;

/// Pose of one leg: bending angle α_b (rad), bending direction α_r (rad), compression z_l (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegPose {
    pub alpha_b: f64,
    pub alpha_r: f64,
    pub z_l: f64,
}

/// Angular positions of tendons A, B, C around the leg axis: 0, 2π/3, 4π/3 [P] eq. 2.
pub const TENDON_PHASES: [f64; 3] = [0.0, 2.0 * PI / 3.0, 4.0 * PI / 3.0];

/// [P] eq. 2: d_i = R_d·(c·α_b)·cos(α_r + φ_i) + z_l, with φ = (0, 2π/3, 4π/3) and c the
/// tendon correction factor of the SimScape code (c = 1 is the paper's equation). Metres.
pub fn tendon_displacements(pose: LegPose, geom: &LegGeometry) -> [f64; 3] {
    let bend = geom.r_d * geom.bend_correction * pose.alpha_b;
    TENDON_PHASES.map(|phi| bend * libm::cos(pose.alpha_r + phi) + pose.z_l)
}

/// The inverse of eq. 2: the pose that produces the tendon displacements `d`.
///
/// Since Σ cos(α_r + φ_i) = 0 over the three phases, z_l is the mean of d; and with
/// e_i = d_i − z_l, Σ e_i cos φ_i = (3/2)·R·α_b·cos α_r and Σ e_i sin φ_i = −(3/2)·R·α_b·sin α_r,
/// where R = R_d·c. α_b ≥ 0 is returned with α_r in (−π, π]; α_b = 0 gives α_r = 0.
pub fn pose_from_tendons(d: [f64; 3], geom: &LegGeometry) -> LegPose {
    let z_l = (d[0] + d[1] + d[2]) / 3.0;
    let mut c = 0.0;
    let mut s = 0.0;
    for (di, phi) in d.iter().zip(TENDON_PHASES) {
        c += (di - z_l) * libm::cos(phi);
        s -= (di - z_l) * libm::sin(phi);
    }
    let scale = 2.0 / (3.0 * geom.r_d * geom.bend_correction);
    let (x, y) = (c * scale, s * scale);
    let alpha_b = libm::hypot(x, y);
    let alpha_r = if alpha_b == 0.0 {
        0.0
    } else {
        libm::atan2(y, x)
    };
    LegPose {
        alpha_b,
        alpha_r,
        z_l,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_geometry() -> LegGeometry {
        LegGeometry {
            r_d: 0.017,
            bend_correction: 1.0,
            alpha_r: 0.0,
        }
    }

    // Hand computations of eq. 2 with R_d = 17 mm (cos 2π/3 = cos 4π/3 = −1/2,
    // cos(π/2 + 2π/3) = −sin 2π/3 = −√3/2, cos(π/2 + 4π/3) = +√3/2).
    #[test]
    fn eq2_matches_hand_computed_poses() {
        let g = paper_geometry();
        let mm = |d: [f64; 3]| d.map(|x| x * 1000.0);
        let close = |a: [f64; 3], b: [f64; 3]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9);

        // 1. straight, compressed 5 mm: every tendon pulls 5 mm.
        let d = mm(tendon_displacements(
            LegPose {
                alpha_b: 0.0,
                alpha_r: 0.0,
                z_l: 0.005,
            },
            &g,
        ));
        assert!(close(d, [5.0, 5.0, 5.0]), "{d:?}");

        // 2. α_b = π/5 forward, no compression: d_A = 17·π/5 = 10.681415 mm, d_B = d_C = −5.340708.
        let d = mm(tendon_displacements(
            LegPose {
                alpha_b: PI / 5.0,
                alpha_r: 0.0,
                z_l: 0.0,
            },
            &g,
        ));
        assert!(
            close(
                d,
                [10.681415022205297, -5.340707511102648, -5.340707511102648]
            ),
            "{d:?}"
        );

        // 3. α_b = 0.3 rad towards α_r = π/2, z_l = 8 mm: d_A = 8, d_B = 8 − 5.1·√3/2 = 3.583270,
        //    d_C = 8 + 5.1·√3/2 = 12.416730 (17 mm · 0.3 = 5.1 mm, 5.1·√3/2 = 4.416730).
        let d = mm(tendon_displacements(
            LegPose {
                alpha_b: 0.3,
                alpha_r: PI / 2.0,
                z_l: 0.008,
            },
            &g,
        ));
        assert!(close(d, [8.0, 3.583270440699, 12.416729559301]), "{d:?}");
    }

    #[test]
    fn correction_factor_scales_only_bending() {
        let mut g = paper_geometry();
        g.bend_correction = 1.158;
        let d = tendon_displacements(
            LegPose {
                alpha_b: 0.2,
                alpha_r: 0.0,
                z_l: 0.001,
            },
            &g,
        );
        assert!((d[0] - (0.017 * 1.158 * 0.2 + 0.001)).abs() < 1e-15);
        assert!((d[1] - (-0.5 * 0.017 * 1.158 * 0.2 + 0.001)).abs() < 1e-15);
    }

    #[test]
    fn inverse_recovers_the_pose() {
        let g = LegGeometry {
            r_d: 0.017,
            bend_correction: 1.158,
            alpha_r: 0.0,
        };
        for &(alpha_b, alpha_r, z_l) in &[(0.5, 0.0, 0.004), (0.2, 2.0, 0.0), (0.62, -1.0, 0.008)] {
            let pose = LegPose {
                alpha_b,
                alpha_r,
                z_l,
            };
            let back = pose_from_tendons(tendon_displacements(pose, &g), &g);
            assert!((back.alpha_b - alpha_b).abs() < 1e-12, "{back:?}");
            assert!((back.alpha_r - alpha_r).abs() < 1e-12, "{back:?}");
            assert!((back.z_l - z_l).abs() < 1e-15, "{back:?}");
        }
    }
}
