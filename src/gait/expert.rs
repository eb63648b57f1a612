//! The expert trot gait of the authors' SimScape model [S] (paper Fig. expert).

use super::Trot4;

/// Period of the expert trot gait, T_exp = 0.8 s [P] §3.2.
pub const EXPERT_PERIOD_S: f64 = 0.8;

/// Knot values at t = 0, T/4, T/2, 3T/4, T (0, 0.2, 0.4, 0.6, 0.8 s for T = 0.8 s) [S].
/// Pair 2 is pair 1 delayed by T/2 [P]: a leg is compressed (z_l = 1) while it swings forward.
const ALPHA_B1: [f64; 5] = [0.5, 1.0, 0.5, 0.0, 0.5];
const Z_L1: [f64; 5] = [0.0, 1.0, 1.0, 1.0, 0.0];
const ALPHA_B2: [f64; 5] = [0.5, 0.0, 0.5, 1.0, 0.5];
const Z_L2: [f64; 5] = [1.0, 1.0, 0.0, 1.0, 1.0];

/// The expert action at time `t` (s) for a gait of period `period` (s): linear interpolation
/// between the knots [S], repeating every period.
pub fn expert_trot(t: f64, period: f64) -> Trot4 {
    let quarter = period / 4.0;
    // Position in quarters, in [0, 4). Knot times like 0.6 s are not exact multiples of 0.2 in
    // binary (0.6 / 0.2 = 2.9999999999999996), so a position within 1e-9 of a knot snaps to it.
    let mut x = (t - period * (t / period).floor()) / quarter;
    if (x - x.round()).abs() < 1e-9 {
        x = x.round();
    }
    if x >= 4.0 {
        x -= 4.0;
    }
    let segment = (x.floor() as usize).min(3);
    let frac = x - segment as f64;
    let lerp = |k: &[f64; 5]| k[segment] + (k[segment + 1] - k[segment]) * frac;
    Trot4([lerp(&ALPHA_B1), lerp(&Z_L1), lerp(&ALPHA_B2), lerp(&Z_L2)])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn knots_are_hit_exactly() {
        assert_eq!(expert_trot(0.0, 0.8).0, [0.5, 0.0, 0.5, 1.0]);
        assert_eq!(expert_trot(0.2, 0.8).0, [1.0, 1.0, 0.0, 1.0]);
        assert_eq!(expert_trot(0.6, 0.8).0, [0.0, 1.0, 1.0, 1.0]);
        // Half-way between the knots at 0.2 s and 0.4 s.
        let mid = expert_trot(0.3, 0.8).0;
        for (m, want) in mid.iter().zip([0.75, 1.0, 0.25, 0.5]) {
            assert!((m - want).abs() < 1e-12, "{mid:?}");
        }
    }

    #[test]
    fn pair_two_is_pair_one_half_a_period_later() {
        for k in 0..32 {
            let t = k as f64 * 0.05;
            let now = expert_trot(t, 0.8).0;
            let later = expert_trot(t + 0.4, 0.8).0;
            assert!(
                (now[0] - later[2]).abs() < 1e-12 && (now[1] - later[3]).abs() < 1e-12,
                "t = {t}"
            );
        }
    }

    #[test]
    fn gait_repeats_every_period() {
        for k in 0..16 {
            let t = k as f64 * 0.05;
            let (a, b) = (expert_trot(t, 0.8).0, expert_trot(t + 0.8, 0.8).0);
            assert!(
                a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12),
                "t = {t}"
            );
        }
    }
}
