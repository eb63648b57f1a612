//! The velocity estimator of the physical SoftQ [P] §5.3: a Kalman filter on the state
//! x = [p, v] (forward position travelled since the start, forward velocity), driven by the
//! IMU's forward acceleration u and corrected by the ToF distance:
//!
//! - predict: x ← F·x + B·u, P ← F·P·Fᵀ + Q, with F = [[1, T_s], [0, 1]], B = [T_s²/2, T_s];
//! - update (when a ToF sample arrived): z = p measured, H = [1, 0], S = H·P·Hᵀ + R,
//!   K = P·Hᵀ/S, x ← x + K·(z − H·x), P ← (I − K·H)·P.
//!
//! Q = diag(0.01, 1), R = 0.1, x0 = 0, P0 = I are the paper's [P] §5.3. The paper prints them
//! without units. Read in metres, R = 0.1 m² is a ToF with 32 cm of noise and the filter's
//! steady-state velocity error is 2.0 m/s (the Riccati test below computes it), useless for a
//! robot walking at 0.1 m/s; read in centimetres, R is 3.2 mm of noise and the velocity error is
//! 0.020 m/s. [A]: the filter works in centimetres (`unit_m` = 0.01).

use nalgebra::{Matrix2, RowVector2, Vector2};
use serde::Serialize;

/// Process noise covariance diag(q_p, q_v) [P] §5.3.
pub const PAPER_Q: [f64; 2] = [0.01, 1.0];
/// Observation noise covariance of the ToF distance [P] §5.3 (0.15 before tuning [T]).
pub const PAPER_R: f64 = 0.1;
/// Length unit of Q and R, m: centimetres [A] (see the module doc).
pub const PAPER_UNIT_M: f64 = 0.01;

/// The filter's settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct KalmanConfig {
    /// Diagonal of Q, in the filter's units (unit², (unit/s)²).
    pub q: [f64; 2],
    /// R, in unit².
    pub r: f64,
    /// The filter's length unit in metres.
    pub unit_m: f64,
}

impl KalmanConfig {
    /// The paper's Q, R with the unit of [`PAPER_UNIT_M`].
    pub fn paper() -> KalmanConfig {
        KalmanConfig {
            q: PAPER_Q,
            r: PAPER_R,
            unit_m: PAPER_UNIT_M,
        }
    }
}

/// A constant-velocity Kalman filter with an acceleration input, in the filter's units.
#[derive(Debug, Clone)]
pub struct Kalman {
    f: Matrix2<f64>,
    b: Vector2<f64>,
    h: RowVector2<f64>,
    q: Matrix2<f64>,
    r: f64,
    /// State estimate [p, v].
    pub x: Vector2<f64>,
    /// Error covariance.
    pub p: Matrix2<f64>,
}

impl Kalman {
    /// x0 = 0, P0 = I [P] §5.3.
    pub fn new(ts: f64, q: [f64; 2], r: f64) -> Kalman {
        Kalman {
            f: Matrix2::new(1.0, ts, 0.0, 1.0),
            b: Vector2::new(ts * ts / 2.0, ts),
            h: RowVector2::new(1.0, 0.0),
            q: Matrix2::new(q[0], 0.0, 0.0, q[1]),
            r,
            x: Vector2::zeros(),
            p: Matrix2::identity(),
        }
    }

    /// One sampling period ahead with the measured acceleration `u`.
    pub fn predict(&mut self, u: f64) {
        self.x = self.f * self.x + self.b * u;
        self.p = self.f * self.p * self.f.transpose() + self.q;
    }

    /// Corrects with a measured position `z`.
    pub fn update(&mut self, z: f64) {
        let s = (self.h * self.p * self.h.transpose())[0] + self.r;
        let k = self.p * self.h.transpose() / s;
        let innovation = z - (self.h * self.x)[0];
        self.x += k * innovation;
        self.p = (Matrix2::identity() - k * self.h) * self.p;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + b.abs())
    }

    #[test]
    fn two_steps_match_the_hand_computation() {
        // T_s = 0.05, Q = diag(0.01, 1), R = 0.1, x0 = 0, P0 = I.
        let mut kf = Kalman::new(0.05, PAPER_Q, PAPER_R);
        // Step 1, u = 2, z = 0.5.
        // Predict: x = [0.05²/2·2, 0.05·2] = [0.0025, 0.1];
        // P = F I Fᵀ + Q = [[1 + 0.0025 + 0.01, 0.05], [0.05, 1 + 1]] = [[1.0125, 0.05], [0.05, 2]].
        kf.predict(2.0);
        assert!(close(kf.x[0], 0.0025, 1e-15) && close(kf.x[1], 0.1, 1e-15));
        assert!(close(kf.p[(0, 0)], 1.0125, 1e-15) && close(kf.p[(1, 1)], 2.0, 1e-15));
        // Update: S = 1.1125, K = [1.0125, 0.05]/1.1125 = [0.910112, 0.0449438];
        // innovation 0.4975; x = [0.0025 + 0.452781, 0.1 + 0.0223596] = [0.455281, 0.122360];
        // P = (I − K H) P: P00 = 0.1·1.0125/1.1125 = 0.0910112, P01 = 0.1·0.05/1.1125 = 0.00449438,
        // P11 = 2 − 0.05²/1.1125 = 1.997753.
        kf.update(0.5);
        assert!(close(kf.x[0], 0.455281, 1e-6), "{}", kf.x);
        assert!(close(kf.x[1], 0.122360, 1e-6), "{}", kf.x);
        assert!(close(kf.p[(0, 0)], 0.0910112, 1e-6));
        assert!(close(kf.p[(0, 1)], 0.00449438, 1e-6));
        assert!(close(kf.p[(1, 1)], 1.997753, 1e-6));
        // Step 2, u = 0, z = 0.6.
        // Predict: x = [0.455281 + 0.05·0.122360, 0.122360] = [0.461399, 0.122360];
        // P00 = 0.0910112 + 2·0.05·0.00449438 + 0.0025·1.997753 + 0.01 = 0.106455,
        // P01 = 0.00449438 + 0.05·1.997753 = 0.104382, P11 = 2.997753.
        kf.predict(0.0);
        assert!(close(kf.x[0], 0.461399, 1e-6), "{}", kf.x);
        assert!(close(kf.p[(0, 0)], 0.106455, 1e-5), "{}", kf.p);
        assert!(close(kf.p[(0, 1)], 0.104382, 1e-5), "{}", kf.p);
        // Update: S = 0.206455, K = [0.515633, 0.505590]; innovation 0.138601;
        // x = [0.461399 + 0.071467, 0.122360 + 0.070075] = [0.532866, 0.192435].
        kf.update(0.6);
        assert!(close(kf.x[0], 0.532866, 1e-5), "{}", kf.x);
        assert!(close(kf.x[1], 0.192435, 1e-5), "{}", kf.x);
        // P11 = 2.997753 − 0.104382²/0.206455 = 2.944978.
        assert!(close(kf.p[(1, 1)], 2.944978, 1e-5), "{}", kf.p);
    }

    /// The steady-state a-priori covariance of the discrete Riccati equation
    /// P = F (P − P Hᵀ (H P Hᵀ + R)⁻¹ H P) Fᵀ + Q, solved by fixed-point iteration written out
    /// in scalars (independent of the filter's matrix code).
    fn riccati(ts: f64, q: [f64; 2], r: f64) -> [f64; 3] {
        let (mut a, mut b, mut d) = (1.0, 0.0, 1.0); // symmetric [[a, b], [b, d]]
        for _ in 0..100_000 {
            // Posterior: P − P Hᵀ H P / (a + r).
            let s = a + r;
            let (pa, pb, pd) = (a - a * a / s, b - a * b / s, d - b * b / s);
            // Prior of the next step: F P Fᵀ + Q.
            let na = pa + 2.0 * ts * pb + ts * ts * pd + q[0];
            let nb = pb + ts * pd;
            let nd = pd + q[1];
            let done = (na - a).abs() + (nb - b).abs() + (nd - d).abs() < 1e-15;
            (a, b, d) = (na, nb, nd);
            if done {
                break;
            }
        }
        [a, b, d]
    }

    #[test]
    fn on_a_constant_acceleration_walk_the_covariance_converges_to_the_riccati_solution() {
        let ts = 0.05;
        let mut kf = Kalman::new(ts, PAPER_Q, PAPER_R);
        // A trajectory with constant acceleration 0.3 (filter units), measured with noise of
        // variance R; the covariance does not depend on the data, the estimate does.
        let accel = 0.3;
        let mut rng = crate::rng::Stream::new(7, "kalman-test");
        let mut err2 = 0.0;
        let steps = 4000;
        for k in 1..=steps {
            let t = k as f64 * ts;
            kf.predict(accel);
            let truth = 0.5 * accel * t * t;
            kf.update(truth + libm::sqrt(PAPER_R) * rng.normal());
            if k > steps / 2 {
                err2 += (kf.x[1] - accel * t).powi(2);
            }
        }
        let [a, b, d] = riccati(ts, PAPER_Q, PAPER_R);
        // The filter's P is the posterior: the prior's after one update.
        let s = a + PAPER_R;
        let post = [a - a * a / s, b - a * b / s, d - b * b / s];
        assert!(close(kf.p[(0, 0)], post[0], 1e-9), "{} vs {post:?}", kf.p);
        assert!(close(kf.p[(0, 1)], post[1], 1e-9), "{} vs {post:?}", kf.p);
        assert!(close(kf.p[(1, 0)], post[1], 1e-9), "{} vs {post:?}", kf.p);
        assert!(close(kf.p[(1, 1)], post[2], 1e-9), "{} vs {post:?}", kf.p);
        // The velocity error of the run matches the covariance it claims (within sampling).
        // With an exact input the process noise is not there, so the actual error is below it.
        let mse = err2 / (steps / 2) as f64;
        assert!(
            mse < post[2],
            "velocity mse {mse} above the filter's {}",
            post[2]
        );
        // The module doc's figures: velocity standard deviation 2.04 filter units/s (in cm: 0.020 m/s).
        assert!(
            close(libm::sqrt(post[2]), 2.0399, 1e-4),
            "{}",
            libm::sqrt(post[2])
        );
    }
}
