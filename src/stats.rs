//! Statistics over seeds for the report, after the rliable recommendations for few-run RL
//! (Agarwal et al. 2021): point estimates with 95 % percentile-bootstrap intervals, stratified
//! by grid point; the interquartile mean; the probability of improvement between two groups.
//!
//! A *sample* is a list of strata (one per grid cell, e.g. per `v_ref`), each holding the values
//! of its seeds. A bootstrap resample draws, in each stratum, as many values as it has, with
//! replacement, strata in order and values drawn from one ChaCha stream: the same sample and
//! stream give the same interval, bit for bit.

use crate::rng::Stream;

/// Resamples of every interval in the report.
pub const RESAMPLES: usize = 10_000;

/// A point estimate with its 95 % interval (`lo == hi == point` for a constant sample).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub point: f64,
    pub lo: f64,
    pub hi: f64,
}

/// Values of all strata, in order.
pub fn pooled(strata: &[Vec<f64>]) -> Vec<f64> {
    strata.iter().flatten().copied().collect()
}

pub fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Interquartile mean: the mean of the values left after cutting ⌊n/4⌋ from each end of the
/// sorted sample (scipy's `trim_mean(x, 0.25)`, which rliable uses).
pub fn iqm(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let cut = s.len() / 4;
    mean(&s[cut..s.len() - cut])
}

/// P(X > Y) + ½ P(X = Y) for X drawn from `x` and Y from `y`: the Mann–Whitney U statistic
/// over n·m, rliable's probability of improvement of `x` over `y`.
pub fn probability_of_improvement(x: &[f64], y: &[f64]) -> f64 {
    let mut wins = 0.0;
    for a in x {
        for b in y {
            wins += if a > b {
                1.0
            } else if a == b {
                0.5
            } else {
                0.0
            };
        }
    }
    wins / (x.len() * y.len()) as f64
}

/// One stratified resample of `strata` into `out` (cleared first).
fn resample(strata: &[Vec<f64>], rng: &mut Stream, out: &mut Vec<f64>) {
    out.clear();
    for s in strata {
        if let [only] = s.as_slice() {
            out.push(*only); // nothing to draw
            continue;
        }
        for _ in 0..s.len() {
            out.push(s[rng.below(s.len() as u64) as usize]);
        }
    }
}

/// The 2.5th and 97.5th percentiles (nearest rank) of `stats`, sorted here.
fn percentiles(mut stats: Vec<f64>) -> (f64, f64) {
    stats.sort_by(f64::total_cmp);
    let n = stats.len();
    let rank = |q: f64| stats[((q * n as f64).ceil() as usize).clamp(1, n) - 1];
    (rank(0.025), rank(0.975))
}

/// `stat` of the pooled sample with its stratified percentile-bootstrap interval. `None` for an
/// empty sample.
pub fn bootstrap(
    strata: &[Vec<f64>],
    stat: fn(&[f64]) -> f64,
    resamples: usize,
    rng: &mut Stream,
) -> Option<Estimate> {
    let all = pooled(strata);
    if all.is_empty() {
        return None;
    }
    let mut buf = Vec::with_capacity(all.len());
    let stats = (0..resamples)
        .map(|_| {
            resample(strata, rng, &mut buf);
            stat(&buf)
        })
        .collect();
    let (lo, hi) = percentiles(stats);
    Some(Estimate {
        point: stat(&all),
        lo,
        hi,
    })
}

/// `stat(a, b)` of two independent samples with its interval: each resample redraws `a`'s
/// strata, then `b`'s, from the one stream. `None` when either is empty.
pub fn bootstrap_pair(
    a: &[Vec<f64>],
    b: &[Vec<f64>],
    stat: fn(&[f64], &[f64]) -> f64,
    resamples: usize,
    rng: &mut Stream,
) -> Option<Estimate> {
    let (pa, pb) = (pooled(a), pooled(b));
    if pa.is_empty() || pb.is_empty() {
        return None;
    }
    let (mut ra, mut rb) = (Vec::new(), Vec::new());
    let stats = (0..resamples)
        .map(|_| {
            resample(a, rng, &mut ra);
            resample(b, rng, &mut rb);
            stat(&ra, &rb)
        })
        .collect();
    let (lo, hi) = percentiles(stats);
    Some(Estimate {
        point: stat(&pa, &pb),
        lo,
        hi,
    })
}

/// Difference of means, `a − b`.
pub fn mean_difference(a: &[f64], b: &[f64]) -> f64 {
    mean(a) - mean(b)
}

/// How many distinct resamples a stratified bootstrap can draw: per stratum of n values the
/// multisets of size n, C(2n − 1, n), multiplied over strata (saturating). Three seeds give 10:
/// the interval is then one of a handful of values, coarse by construction.
pub fn distinct_resamples(strata: &[Vec<f64>]) -> u64 {
    strata.iter().fold(1u64, |acc, s| {
        let n = s.len() as u64;
        // C(2n − 1, n), built as a product of exact binomial steps.
        let mut c = 1u64;
        for k in 1..=n {
            c = c.saturating_mul(n - 1 + k) / k;
        }
        acc.saturating_mul(c)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_statistics() {
        assert_eq!(iqm(&[7.0, 1.0, 100.0, 2.0, 3.0, 4.0, 5.0, 6.0]), 4.5);
        assert_eq!(iqm(&[1.0, 2.0, 3.0]), 2.0);
        // x = [1, 2, 3] over y = [0, 2]: 1>0, 1<2, 2>0, 2=2 (½), 3>0, 3>2 → 4.5 / 6.
        assert_eq!(
            probability_of_improvement(&[1.0, 2.0, 3.0], &[0.0, 2.0]),
            0.75
        );
        assert_eq!(distinct_resamples(&[vec![0.0; 3]]), 10);
        assert_eq!(distinct_resamples(&vec![vec![0.0; 3]; 3]), 1000);
        assert_eq!(distinct_resamples(&[vec![0.0; 1]]), 1);
    }

    /// Two values: a resample mean is 0, ½ or 1 with probabilities ¼, ½, ¼, so the 95 % interval
    /// is [0, 1] and half the resamples sit at ½.
    #[test]
    fn bootstrap_of_two_values_matches_the_enumeration() {
        let mut rng = Stream::new(0, "test/bootstrap");
        let e = bootstrap(&[vec![0.0, 1.0]], mean, RESAMPLES, &mut rng).unwrap();
        assert_eq!((e.point, e.lo, e.hi), (0.5, 0.0, 1.0));
        let mut buf = Vec::new();
        let halves = (0..RESAMPLES)
            .filter(|_| {
                resample(&[vec![0.0, 1.0]], &mut rng, &mut buf);
                mean(&buf) == 0.5
            })
            .count();
        assert!(
            (halves as f64 / RESAMPLES as f64 - 0.5).abs() < 0.02,
            "{halves}"
        );
    }

    /// Stratification: strata that are constant within themselves leave nothing to resample,
    /// so the interval collapses on the pooled mean (an unstratified bootstrap would not).
    #[test]
    fn stratified_bootstrap_collapses_for_constant_strata() {
        let mut rng = Stream::new(0, "test/bootstrap");
        let strata = [vec![1.0, 1.0], vec![3.0, 3.0, 3.0, 3.0]];
        let e = bootstrap(&strata, mean, 1000, &mut rng).unwrap();
        assert_eq!((e.point, e.lo, e.hi), (7.0 / 3.0, 7.0 / 3.0, 7.0 / 3.0));
        let unstratified = bootstrap(&[pooled(&strata)], mean, 1000, &mut rng).unwrap();
        assert!(unstratified.lo < e.lo && unstratified.hi > e.hi);
    }

    #[test]
    fn intervals_are_bit_identical_for_the_same_stream() {
        let a = [vec![0.3, 0.1, 0.7], vec![0.2, 0.9, 0.4]];
        let b = [vec![0.25, 0.05, 0.5]];
        let run = || {
            let mut rng = Stream::new(7, "claim/x");
            (
                bootstrap(&a, iqm, 2000, &mut rng).unwrap(),
                bootstrap_pair(&a, &b, probability_of_improvement, 2000, &mut rng).unwrap(),
                bootstrap_pair(&a, &b, mean_difference, 2000, &mut rng).unwrap(),
            )
        };
        let (x, y) = (run(), run());
        for (p, q) in [(x.0, y.0), (x.1, y.1), (x.2, y.2)] {
            assert_eq!(
                [p.point, p.lo, p.hi].map(f64::to_bits),
                [q.point, q.lo, q.hi].map(f64::to_bits)
            );
        }
        assert!(x.1.lo <= x.1.point && x.1.point <= x.1.hi);
        // A sample against a constant: the difference's interval is the sample's, shifted.
        let mut rng = Stream::new(0, "t");
        let d = bootstrap_pair(&a, &[vec![0.5]], mean_difference, 2000, &mut rng).unwrap();
        let mut rng = Stream::new(0, "t");
        let m = bootstrap(&a, mean, 2000, &mut rng).unwrap();
        assert!((d.lo - (m.lo - 0.5)).abs() < 1e-12 && (d.hi - (m.hi - 0.5)).abs() < 1e-12);
    }
}
