//! Surrogate accuracy, paper eqs. 6–9, implemented as written.
//!
//! How we read what the paper leaves open:
//! - R (eq. 6) is a Pearson correlation; states are 10-dimensional, so we compute it for each
//!   state dimension over all validation samples and report the mean over dimensions.
//! - NRMSE (eq. 7) divides each dimension's error by that dimension's range max − min over the
//!   validation targets, then takes the squared Euclidean norm over the dimensions (so it grows
//!   with √dims, as the equation says), the mean over samples and the square root.
//! - T-step versions (eqs. 8, 9): from every start t of a validation sequence with t + T within
//!   it, ŝ_t = s_t and ŝ_{t+i} = f̂(ŝ_{t+i−1}, a_{t+i−1}); NRMSE^T averages the normalised
//!   squared error over i = 1..T and the starts; R^T is the mean over i of the correlation
//!   ρ_i between s_{t+i} and ŝ_{t+i} over the starts.

/// Pearson correlation of two equally long series (NaN if either is constant).
pub fn pearson(x: &[f64], y: &[f64]) -> f64 {
    assert_eq!(x.len(), y.len(), "pearson lengths");
    let n = x.len() as f64;
    let mx = x.iter().sum::<f64>() / n;
    let my = y.iter().sum::<f64>() / n;
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    sxy / libm::sqrt(sxx * syy)
}

/// Eq. 6, mean over dimensions: `truth` and `pred` are samples × dims.
pub fn r_value(truth: &[Vec<f64>], pred: &[Vec<f64>]) -> f64 {
    let dims = truth[0].len();
    let mut sum = 0.0;
    let mut count = 0;
    for d in 0..dims {
        let x: Vec<f64> = truth.iter().map(|s| s[d]).collect();
        let y: Vec<f64> = pred.iter().map(|s| s[d]).collect();
        let r = pearson(&x, &y);
        if r.is_finite() {
            sum += r;
            count += 1;
        }
    }
    sum / count as f64
}

/// Per-dimension range max − min of `states` (1 where a dimension is constant).
pub fn ranges(states: &[Vec<f64>]) -> Vec<f64> {
    let dims = states[0].len();
    (0..dims)
        .map(|d| {
            let (lo, hi) = states.iter().fold((f64::MAX, f64::MIN), |(lo, hi), s| {
                (lo.min(s[d]), hi.max(s[d]))
            });
            if hi > lo {
                hi - lo
            } else {
                1.0
            }
        })
        .collect()
}

/// ‖(a − b)/range‖².
fn normalised_sq(a: &[f64], b: &[f64], range: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .zip(range)
        .map(|((x, y), r)| ((x - y) / r) * ((x - y) / r))
        .sum()
}

/// Eq. 7 with the given per-dimension ranges.
pub fn nrmse(truth: &[Vec<f64>], pred: &[Vec<f64>], range: &[f64]) -> f64 {
    let sum: f64 = truth
        .iter()
        .zip(pred)
        .map(|(t, p)| normalised_sq(t, p, range))
        .sum();
    libm::sqrt(sum / truth.len() as f64)
}

/// T-step open-loop errors (eqs. 8, 9) for rollouts: `truth[j][i]` and `pred[j][i]` are the
/// true and predicted states i + 1 steps after start j (i = 0..T−1). Returns (R^T, NRMSE^T).
pub fn multi_step(truth: &[Vec<Vec<f64>>], pred: &[Vec<Vec<f64>>], range: &[f64]) -> (f64, f64) {
    let t_len = truth[0].len();
    let mut rho = 0.0;
    for i in 0..t_len {
        let x: Vec<Vec<f64>> = truth.iter().map(|s| s[i].clone()).collect();
        let y: Vec<Vec<f64>> = pred.iter().map(|s| s[i].clone()).collect();
        rho += r_value(&x, &y);
    }
    let mut sum = 0.0;
    for (t, p) in truth.iter().zip(pred) {
        let per_start: f64 = (0..t_len).map(|i| normalised_sq(&t[i], &p[i], range)).sum();
        sum += per_start / t_len as f64;
    }
    (rho / t_len as f64, libm::sqrt(sum / truth.len() as f64))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eqs_6_to_9_match_hand_computations() {
        // Two dimensions, three samples. Dimension 0: truth (0, 1, 2), prediction (0, 1, 2.5);
        // dimension 1: truth (1, 1, 4), prediction (2, 0, 4).
        let truth = vec![vec![0.0, 1.0], vec![1.0, 1.0], vec![2.0, 4.0]];
        let pred = vec![vec![0.0, 2.0], vec![1.0, 0.0], vec![2.5, 4.0]];
        // ρ₀: means 1 and 7/6; Σxy = (−1)(−7/6) + 0 + (1)(4/3) = 2.5;
        // Σx² = 2, Σy² = 49/36 + 1/36 + 16/9 = 114/36; ρ₀ = 2.5/√(2·114/36) = 0.993399.
        // ρ₁: truth (1, 1, 4) mean 2, pred (2, 0, 4) mean 2: Σxy = 0 + 1·... = (−1)(0) + (−1)(−2)
        // + (2)(2) = 6; Σx² = 6, Σy² = 8; ρ₁ = 6/√48 = 0.866025. R = mean = 0.929712.
        let r = r_value(&truth, &pred);
        assert!((r - 0.5 * (0.993399 + 0.866025)).abs() < 1e-5, "{r}");
        // Ranges 2 and 3. Squared normalised errors per sample: (0 + 1/9), (0 + 1/9),
        // (0.25/4 + 0) → mean = (2/9 + 1/16)/3; NRMSE = √ of it = 0.308132.
        let range = ranges(&truth);
        assert_eq!(range, vec![2.0, 3.0]);
        let e = nrmse(&truth, &pred, &range);
        assert!(
            (e - ((2.0 / 9.0 + 1.0 / 16.0) / 3.0f64).sqrt()).abs() < 1e-12,
            "{e}"
        );
        // T = 2 from two starts, one dimension, range 1: errors (0, 1) and (1, 1) →
        // NRMSE^T = √(((0 + 1)/2 + (1 + 1)/2)/2) = √0.75; ρ_1 over starts: truth (0, 1),
        // pred (0, 2) → 1; ρ_2: truth (1, 2), pred (2, 3) → 1; R^T = 1.
        let t = vec![vec![vec![0.0], vec![1.0]], vec![vec![1.0], vec![2.0]]];
        let p = vec![vec![vec![0.0], vec![2.0]], vec![vec![2.0], vec![3.0]]];
        let (rt, et) = multi_step(&t, &p, &[1.0]);
        assert!((rt - 1.0).abs() < 1e-12);
        assert!((et - 0.75f64.sqrt()).abs() < 1e-12);
    }
}
