//! The paper's evaluation metrics (§5.2) on a walking trace: average forward speed, distance,
//! stability (eq. 13), cost of transport COT = E/(m·d), swing period, time before failure.
//!
//! Two of them the authors' analysis script computes otherwise than the text reads, and the
//! paper's numbers are the script's [S] (code/RQ2/analyze.m on the validation model
//! RLvali_2021bold.slx); both readings are here, and the specs say which one a claim uses:
//! - COT [S]: the mean over the run's samples (every T_s from t = 0) of the signal
//!   E(t) / max(|x(t)|, 1 mm), with E(t) the energy of every servo's terminal power |V·I| since
//!   t = 0 and x(t) the forward displacement; no division by the mass, so J/m (the paper labels
//!   it J/kg/m), and early samples, where the robot has barely moved, weigh heavily. (The
//!   script's sum reads the front-left leg's power twice and the rear-left leg's not at all; we
//!   count every servo once.)
//! - stability [S]: w_time·(the time from the first to the last sample with v_x > 0.01 m/s)
//!   − w_θ̇·max|θ̇_z| − w_v·|v_y at the end|, where eq. 13 reads the time before failure and
//!   max|v_y|.

use serde::Serialize;

/// Weights of eq. 13: [w_time, w_θ̇, w_v] = [0.2, 1, 1] [P].
pub const STABILITY_WEIGHTS: [f64; 3] = [0.2, 1.0, 1.0];

/// What the metrics need from one evaluation run, sampled every control step (index 0 is the
/// initial state at t = 0).
#[derive(Debug, Clone, Default)]
pub struct Walk {
    pub t: Vec<f64>,
    /// Body position along the initial heading (x) and across it (y), m.
    pub x: Vec<f64>,
    /// Lateral velocity v_y in the heading frame, m/s.
    pub v_y: Vec<f64>,
    /// Yaw rate θ̇_z, rad/s.
    pub yaw_rate: Vec<f64>,
    /// Each foot's forward position relative to the body, m (FL, FR, RR, RL).
    pub feet_x: [Vec<f64>; 4],
    /// Forward velocity v_x in the heading frame, m/s.
    pub v_x: Vec<f64>,
    /// Energy drawn over the run, J (total and its mechanical part).
    pub energy: f64,
    pub energy_mech: f64,
    /// Energy of the servos' terminal power Σ|V·I| from t = 0 to each sample, J.
    pub energy_terminal: Vec<f64>,
    /// Robot mass, kg.
    pub mass: f64,
    /// Time at which a termination rule fired, if one did.
    pub failed_at: Option<f64>,
}

/// Metrics of one run. NaN where a metric is undefined (no forward distance, no swing).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Metrics {
    /// Time walked before failure (the whole run if nothing failed), s.
    pub time_s: f64,
    pub failed: bool,
    /// Forward distance x(T) − x(0), m.
    pub distance_m: f64,
    /// distance / time walked, m/s.
    pub speed_m_s: f64,
    /// Eq. 13: w_time·t − w_θ̇·max|θ̇_z| − w_v·max|v_y|.
    pub stability: f64,
    /// E/(m·d), J/(kg·m), with all the energy drawn and with its mechanical part only.
    pub cot: f64,
    pub cot_mech: f64,
    /// The authors' script's COT [S] (module doc), J/m.
    pub cot_s: f64,
    /// The authors' script's stability [S] (module doc).
    pub stability_s: f64,
    /// Mean swing period of the four feet, s.
    pub swing_period_s: f64,
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |m: f64, x| m.max(x.abs()))
}

impl Walk {
    /// The walk of a robot of mass `mass`, kg, with no samples yet.
    pub fn of_mass(mass: f64) -> Walk {
        Walk {
            mass,
            ..Walk::default()
        }
    }

    /// Appends the simulator's state `s` as the next sample; `mounts` are the leg mounts
    /// ([`crate::sim::mounts`]) the feet are measured from.
    pub fn sample(&mut self, s: &crate::sim::State, mounts: &[[f64; 3]; 4]) {
        self.t.push(s.t);
        self.x.push(s.position[0]);
        self.v_x.push(s.velocity[0]);
        self.v_y.push(s.velocity[1]);
        self.yaw_rate.push(s.rates[2]);
        for (i, foot) in s.feet_body.iter().enumerate() {
            self.feet_x[i].push(foot[0] - mounts[i][0]);
        }
        self.energy = s.energy;
        self.energy_terminal.push(s.energy_terminal);
    }

    /// Accounts for the step of `ts` seconds that led to the next sample: its mechanical
    /// energy, and the failure if a termination rule fired.
    pub fn account(&mut self, step: &crate::env::Step, ts: f64) {
        self.energy_mech += step.info.body.as_ref().map_or(0.0, |b| b.power_mech) * ts;
        if step.done {
            self.failed_at = Some(step.info.t);
        }
    }

    pub fn metrics(&self) -> Metrics {
        let n = self.t.len();
        assert!(n >= 2, "a walk needs at least two samples");
        let time = self.failed_at.unwrap_or(self.t[n - 1]) - self.t[0];
        let distance = self.x[n - 1] - self.x[0];
        let [w_t, w_r, w_v] = STABILITY_WEIGHTS;
        let stability = w_t * time - w_r * max_abs(&self.yaw_rate) - w_v * max_abs(&self.v_y);
        let cot = |e: f64| {
            if distance > 0.0 {
                e / (self.mass * distance)
            } else {
                f64::NAN
            }
        };
        let swing = self.swing_period_after(f64::NEG_INFINITY);
        Metrics {
            time_s: time,
            failed: self.failed_at.is_some(),
            distance_m: distance,
            speed_m_s: if time > 0.0 { distance / time } else { 0.0 },
            stability,
            cot: cot(self.energy),
            cot_mech: cot(self.energy_mech),
            cot_s: self.cot_script(),
            stability_s: self.stability_script(),
            swing_period_s: swing,
        }
    }

    /// COT as the authors' script computes it [S] (module doc): the mean over samples of
    /// E(t_k) / max(|x(t_k) − x(0)|, 1 mm), J/m; NaN without terminal energies.
    fn cot_script(&self) -> f64 {
        if self.energy_terminal.len() != self.x.len() {
            return f64::NAN;
        }
        let floor = 1e-3; // m, the Switch threshold of the [S] COT subsystem
        let sum: f64 = self
            .energy_terminal
            .iter()
            .zip(&self.x)
            .map(|(e, x)| e / (x - self.x[0]).abs().max(floor))
            .sum();
        sum / self.x.len() as f64
    }

    /// Stability as the authors' script computes it [S] (module doc); the time term is 0 when
    /// no sample moves forward faster than 0.01 m/s (the script would fail there); NaN
    /// without forward velocities.
    fn stability_script(&self) -> f64 {
        if self.v_x.len() != self.t.len() {
            return f64::NAN;
        }
        let moving = |v: &&f64| **v > 0.01;
        let first = self.v_x.iter().position(|v| moving(&v));
        let last = self.v_x.iter().rposition(|v| moving(&v));
        let span = match (first, last) {
            (Some(a), Some(b)) => self.t[b] - self.t[a],
            _ => 0.0,
        };
        let [w_t, w_r, w_v] = STABILITY_WEIGHTS;
        let v_y_end = self.v_y.last().map_or(0.0, |v| v.abs());
        w_t * span - w_r * max_abs(&self.yaw_rate) - w_v * v_y_end
    }

    /// The feet's mean swing period ([`swing_period`] of each foot that has one) over the
    /// samples at or after `t0`, s (the agent's own gait after an expert prefix); NaN when no
    /// foot has one. With t0 = −∞ it is [`Metrics::swing_period_s`].
    pub fn swing_period_after(&self, t0: f64) -> f64 {
        let first = self
            .t
            .iter()
            .position(|&t| t + 1e-9 >= t0)
            .unwrap_or(self.t.len());
        let t = &self.t[first..];
        if t.len() < 2 {
            return f64::NAN;
        }
        let periods: Vec<f64> = self
            .feet_x
            .iter()
            .filter_map(|x| swing_period(t, &x[first..]))
            .collect();
        if periods.is_empty() {
            f64::NAN
        } else {
            periods.iter().sum::<f64>() / periods.len() as f64
        }
    }

    /// Mean forward speed from the first sample at or after `t0` to the end of the walk
    /// (its failure, if it failed): (x(T) − x(t0)) / (T − t0), m/s; NaN when no time is left
    /// after `t0`. With t0 = 0 it is [`Metrics::speed_m_s`] of a walk that did not fail.
    pub fn speed_after(&self, t0: f64) -> f64 {
        let end = self.t.len() - 1;
        let t_end = self.failed_at.unwrap_or(self.t[end]).min(self.t[end]);
        match self.t.iter().position(|&t| t + 1e-9 >= t0) {
            Some(i) if t_end > self.t[i] => (self.x[end] - self.x[i]) / (t_end - self.t[i]),
            _ => f64::NAN,
        }
    }
}

/// Period of a foot's fore–aft oscillation: mean time between its upward crossings of its
/// mean position, with hysteresis (the signal must dip below mean − h between two crossings,
/// h = 25 % of its standard deviation) so that jitter does not count. Crossing times are
/// interpolated linearly. `None` with fewer than two crossings.
pub fn swing_period(t: &[f64], x: &[f64]) -> Option<f64> {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let sd = libm::sqrt(x.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n);
    if sd == 0.0 {
        return None;
    }
    let h = 0.25 * sd;
    let mut armed = false;
    let mut crossings = Vec::new();
    for i in 1..x.len() {
        let (a, b) = (x[i - 1] - mean, x[i] - mean);
        if a < -h || b < -h {
            armed = true;
        }
        if armed && a < 0.0 && b >= 0.0 {
            crossings.push(t[i - 1] + (t[i] - t[i - 1]) * (-a) / (b - a));
            armed = false;
        }
    }
    if crossings.len() < 2 {
        return None;
    }
    Some((crossings[crossings.len() - 1] - crossings[0]) / (crossings.len() - 1) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A hand-made walk: 2 s at T_s = 0.05, x = 0.1·t, v_y peaking at 0.03, yaw rate at −0.2,
    /// feet swinging sinusoidally with period 0.8 s, 40 J drawn (10 J mechanical), m = 2 kg.
    fn walk(failed_at: Option<f64>) -> Walk {
        let t: Vec<f64> = (0..=40).map(|k| k as f64 * 0.05).collect();
        let mut v_y = vec![0.0; t.len()];
        v_y[7] = 0.03;
        v_y[9] = -0.01;
        let mut yaw_rate = vec![0.01; t.len()];
        yaw_rate[20] = -0.2;
        let foot = |phase: f64| {
            t.iter()
                .map(|&t| 0.02 * libm::sin(2.0 * std::f64::consts::PI * t / 0.8 + phase))
                .collect::<Vec<_>>()
        };
        // Forward from t = 0.25 s to t = 1.75 s (samples 5 to 35), 20 W at the terminals.
        let v_x = (0..t.len())
            .map(|k| if (5..=35).contains(&k) { 0.1 } else { 0.0 })
            .collect();
        Walk {
            x: t.iter().map(|t| 0.1 * t).collect(),
            v_x,
            v_y,
            yaw_rate,
            feet_x: [foot(0.0), foot(3.0), foot(0.0), foot(3.0)],
            energy_terminal: t.iter().map(|t| 20.0 * t).collect(),
            t,
            energy: 40.0,
            energy_mech: 10.0,
            mass: 2.0,
            failed_at,
        }
    }

    #[test]
    fn metrics_match_hand_computed_values() {
        let m = walk(None).metrics();
        assert_eq!(m.time_s, 2.0);
        assert!((m.distance_m - 0.2).abs() < 1e-12);
        assert!((m.speed_m_s - 0.1).abs() < 1e-12);
        // x = 0.1 t: 0.1 m/s after any instant, the whole walk's speed from 0, none after
        // its end.
        let w = walk(None);
        assert!((w.speed_after(1.2) - 0.1).abs() < 1e-12);
        assert_eq!(w.speed_after(0.0).to_bits(), m.speed_m_s.to_bits());
        assert!(w.speed_after(2.5).is_nan());
        // Eq. 13: 0.2·2 − 0.2 − 0.03 = 0.17.
        assert!((m.stability - 0.17).abs() < 1e-12, "{}", m.stability);
        // COT = 40 J / (2 kg · 0.2 m) = 100 J/kg/m; mechanical 25.
        assert!((m.cot - 100.0).abs() < 1e-9);
        assert!((m.cot_mech - 25.0).abs() < 1e-9);
        // [S] stability: 0.2·(1.75 − 0.25) − 0.2 − |v_y(end)| = 0.3 − 0.2 − 0 = 0.1.
        assert!((m.stability_s - 0.1).abs() < 1e-12, "{}", m.stability_s);
        // [S] COT: E(t)/x(t) = 20 t / (0.1 t) = 200 J/m at every sample with x ≥ 1 mm (all
        // but t = 0, where E = 0): the mean of 40 × 200 and one 0 over 41 samples.
        assert!((m.cot_s - 200.0 * 40.0 / 41.0).abs() < 1e-9, "{}", m.cot_s);
        // Sampled sinusoids of period 0.8 s: crossings interpolated within a few ms.
        assert!(
            (m.swing_period_s - 0.8).abs() < 0.01,
            "{}",
            m.swing_period_s
        );
    }

    #[test]
    fn failure_shortens_the_time_and_no_progress_has_no_cot() {
        let mut w = walk(Some(1.0));
        let m = w.metrics();
        assert_eq!(m.time_s, 1.0);
        assert!(m.failed);
        // Eq. 13 with t = 1: 0.2 − 0.2 − 0.03.
        assert!((m.stability + 0.03).abs() < 1e-12);
        w.x = vec![0.0; w.t.len()];
        assert!(w.metrics().cot.is_nan());
        // [S] COT without progress: E(t) over the 1 mm floor, mean of 20·t/0.001 over t.
        let mean_t = (0..=40).map(|k| k as f64 * 0.05).sum::<f64>() / 41.0;
        assert!((w.metrics().cot_s - 20.0 * mean_t / 1e-3).abs() < 1e-6);
        // [S] stability when nothing moves forward: no time term, and v_y at the end counts.
        w.v_x = vec![0.0; w.t.len()];
        *w.v_y.last_mut().unwrap() = -0.05;
        assert!((w.metrics().stability_s - (-0.2 - 0.05)).abs() < 1e-12);
    }

    #[test]
    fn swing_period_ignores_jitter_around_the_mean() {
        let t: Vec<f64> = (0..200).map(|k| k as f64 * 0.01).collect();
        // A 0.5 s square-ish wave with tiny jitter at every sample.
        let x: Vec<f64> = t
            .iter()
            .enumerate()
            .map(|(k, &t)| {
                let base = if (t / 0.25).floor() as i64 % 2 == 0 {
                    1.0
                } else {
                    -1.0
                };
                base + if k % 2 == 0 { 0.01 } else { -0.01 }
            })
            .collect();
        let p = swing_period(&t, &x).expect("periodic");
        assert!((p - 0.5).abs() < 0.011, "{p}");
        assert_eq!(swing_period(&t, &vec![1.0; 200]), None);
    }

    /// The expert trots at 0.8 s until the hand-over at 1.6 s, the agent at 0.3 s after it
    /// (the case that changed: the period over the whole run mixed the two): from 1.6 s on
    /// the feet's period is the agent's; from −∞ it is the whole run's `swing_period_s`.
    #[test]
    fn the_swing_period_after_the_hand_over_is_the_agents() {
        let t: Vec<f64> = (0..=100).map(|k| k as f64 * 0.05).collect();
        let foot = |phase: f64| -> Vec<f64> {
            t.iter()
                .map(|&t| {
                    let (period, t0) = if t < 1.6 { (0.8, 0.0) } else { (0.3, 1.6) };
                    libm::sin(2.0 * std::f64::consts::PI * (t - t0) / period + phase)
                })
                .collect()
        };
        let w = Walk {
            x: t.iter().map(|t| 0.1 * t).collect(),
            feet_x: [foot(0.0), foot(3.0), foot(0.0), foot(3.0)],
            t: t.clone(),
            mass: 2.0,
            ..Walk::default()
        };
        let after = w.swing_period_after(1.6);
        assert!((after - 0.3).abs() < 0.02, "{after}");
        let whole = w.swing_period_after(f64::NEG_INFINITY);
        assert!(whole > after + 0.05, "{whole} mixes the expert's 0.8 s");
        assert!(w.swing_period_after(5.0).is_nan());
    }
}
