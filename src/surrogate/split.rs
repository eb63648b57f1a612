//! Which transitions a fit trains on and which it holds out: whole sequences held out (ours),
//! or single samples as the authors' code splits them [S], after their outlier removal
//! (MATLAB's `rmoutliers(X, "movmean", window)` [S]) when asked for.

use serde::{Deserialize, Serialize};

use super::data::Sequence;
use crate::rng::Stream;

/// What a fit's holdout draws.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HoldoutBy {
    /// Whole sequences: no held-out transition shares a sequence with a trained one.
    #[default]
    Sequence,
    /// Single transitions drawn from all sequences, as the authors' code does [S]: the steps
    /// before and after a held-out one are mostly trained on.
    Sample,
}

impl HoldoutBy {
    pub fn is_sequence(&self) -> bool {
        *self == HoldoutBy::Sequence
    }
}

/// The authors' outlier removal [S]: a transition is dropped when any value of its row
/// (s_t, a_t, s_{t+1}) lies more than three local standard deviations from the local mean,
/// both over a moving window of `window` transitions of its sequence — MATLAB's
/// `rmoutliers(X, "movmean", window)` with X a sequence's transitions, one row each (our
/// reading of where the authors apply it: per sequence, on the rows the model learns from).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Outliers {
    /// Transitions in the moving window.
    pub window: usize,
}

/// A transition: sequence s, step t (s_t, a_t → s_{t+1}).
pub type Step = (usize, usize);

/// The transitions trained on and held out, in the order the fit reads them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Split {
    pub train: Vec<Step>,
    pub held_out: Vec<Step>,
    /// Transitions the outlier removal dropped.
    pub outliers: usize,
}

/// Splits the transitions of `data` with the `split` stream of `seed`: a fraction `holdout`
/// of the sequences (or, by sample, of the transitions) held out, at least one left to
/// train on; outliers removed first when `outliers` is given. Held out by sequence without
/// outlier removal, this is the split every fit before the option made (same stream, same
/// order).
pub fn split(
    data: &[Sequence],
    holdout: f64,
    by: HoldoutBy,
    outliers: Option<Outliers>,
    seed: u64,
) -> Split {
    let kept: Vec<Vec<bool>> = data
        .iter()
        .map(|seq| match outliers {
            Some(o) => outlier_rows(seq, o.window).iter().map(|&x| !x).collect(),
            None => vec![true; seq.act.len()],
        })
        .collect();
    let dropped = kept.iter().flatten().filter(|&&k| !k).count();
    let kept = &kept;
    let steps_of = move |s: usize| (0..data[s].act.len()).filter(move |&t| kept[s][t]);
    let mut split = Stream::new(seed, "split");
    let mut shuffle = |items: &mut [usize]| {
        for i in (1..items.len()).rev() {
            let j = split.below(i as u64 + 1) as usize;
            items.swap(i, j);
        }
    };
    let held_of = |n: usize| ((holdout * n as f64).round() as usize).min(n.saturating_sub(1));
    let (train, held_out) = match by {
        HoldoutBy::Sequence => {
            let mut order: Vec<usize> = (0..data.len()).collect();
            shuffle(&mut order);
            let (val, train) = order.split_at(held_of(data.len()));
            let steps = |idx: &[usize]| -> Vec<Step> {
                idx.iter()
                    .flat_map(|&s| steps_of(s).map(move |t| (s, t)))
                    .collect()
            };
            (steps(train), steps(val))
        }
        HoldoutBy::Sample => {
            let all: Vec<Step> = (0..data.len())
                .flat_map(|s| steps_of(s).map(move |t| (s, t)))
                .collect();
            let mut order: Vec<usize> = (0..all.len()).collect();
            shuffle(&mut order);
            let (val, train) = order.split_at(held_of(all.len()));
            let steps = |idx: &[usize]| -> Vec<Step> { idx.iter().map(|&i| all[i]).collect() };
            (steps(train), steps(val))
        }
    };
    Split {
        train,
        held_out,
        outliers: dropped,
    }
}

/// The split a fit with `cfg` makes of `data` (its first N sequences) with `seed`.
pub fn split_for(data: &[Sequence], cfg: &super::FitConfig, seed: u64) -> Split {
    split(data, cfg.holdout, cfg.holdout_by, cfg.outliers, seed)
}

/// Which transitions of `seq` `rmoutliers(X, "movmean", window)` removes, X's row t being
/// (s_t, a_t, s_{t+1}): a row goes when any of its values is more than 3 local standard
/// deviations (normalised by N − 1) from the local mean. The window is MATLAB's: centred on
/// t, for an even length one more step before than after, shrunk at the ends; a window of
/// one value has no spread and flags nothing.
pub fn outlier_rows(seq: &Sequence, window: usize) -> Vec<bool> {
    let n = seq.act.len();
    let rows: Vec<Vec<f64>> = (0..n)
        .map(|t| {
            let mut row = seq.obs[t].clone();
            row.extend_from_slice(&seq.act[t]);
            row.extend_from_slice(&seq.obs[t + 1]);
            row
        })
        .collect();
    let mut out = vec![false; n];
    for (t, flag) in out.iter_mut().enumerate() {
        let (lo, hi) = window_at(t, n, window);
        let k = (hi - lo + 1) as f64;
        *flag = (0..rows[t].len()).any(|c| {
            let mean = (lo..=hi).map(|i| rows[i][c]).sum::<f64>() / k;
            let var = (lo..=hi).map(|i| (rows[i][c] - mean).powi(2)).sum::<f64>() / (k - 1.0);
            k > 1.0 && (rows[t][c] - mean).abs() > 3.0 * var.sqrt()
        });
    }
    out
}

/// The steps lo..=hi of MATLAB's moving window of `window` values at step t of n: centred
/// on t, for an even length one more step before than after, shrunk at the ends.
fn window_at(t: usize, n: usize, window: usize) -> (usize, usize) {
    let before = window / 2;
    let after = window.saturating_sub(1) - before;
    (t.saturating_sub(before), (t + after).min(n - 1))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seq(values: &[f64]) -> Sequence {
        Sequence {
            obs: (0..=values.len()).map(|t| vec![t as f64]).collect(),
            act: values.iter().map(|&v| vec![v]).collect(),
            expert: false,
        }
    }

    #[test]
    fn a_spike_beyond_three_local_deviations_is_an_outlier_and_its_neighbours_are_not() {
        // One spike among k values lies at most (k − 1)/√k local deviations (normalised by
        // N − 1) from their mean: beyond 3 only for k ≥ 11. A spike of 100 in a 0/1 signal.
        let v: Vec<f64> = (0..40)
            .map(|t| if t == 20 { 100.0 } else { (t % 2) as f64 })
            .collect();
        let flags = outlier_rows(&seq(&v), 21);
        assert!(flags[20]);
        assert_eq!(flags.iter().filter(|&&f| f).count(), 1, "{flags:?}");
        // The deviations are normalised by N − 1, as MATLAB's: a spike of 100 in a 0/10
        // signal at window 11 (steps 10..=20: six 0s, four 10s, the 100) has mean 12.73 and
        // standard deviation 29.36, so |100 − 12.73| = 87.27 < 88.07 = 3 std: no outlier
        // (normalised by N, 3 std would be 83.97 and it would be one).
        let loud: Vec<f64> = (0..30)
            .map(|t| {
                if t == 15 {
                    100.0
                } else {
                    10.0 * (t % 2) as f64
                }
            })
            .collect();
        assert!(!outlier_rows(&seq(&loud), 11).iter().any(|&f| f));
        // A window of 10 cannot flag a lone spike: (10 − 1)/√10 = 2.85 deviations at most.
        assert!(!outlier_rows(&seq(&v), 10).iter().any(|&f| f));
        // Nor a window of one value, which has no spread.
        assert!(!outlier_rows(&seq(&v), 1).iter().any(|&f| f));
    }

    #[test]
    fn matlab_windows_are_centred_with_one_more_step_before_for_even_lengths() {
        assert_eq!(window_at(5, 10, 4), (3, 6));
        assert_eq!(window_at(5, 10, 5), (3, 7));
        assert_eq!(window_at(0, 10, 4), (0, 1));
        assert_eq!(window_at(9, 10, 4), (7, 9));
        assert_eq!(window_at(4, 10, 1), (4, 4));
    }

    #[test]
    fn the_sequence_holdout_keeps_whole_sequences_apart_and_the_sample_holdout_mixes_them() {
        let data: Vec<Sequence> = (0..20).map(|_| seq(&[0.0; 10])).collect();
        let by_seq = split(&data, 0.15, HoldoutBy::Sequence, None, 3);
        assert_eq!(by_seq.held_out.len(), 3 * 10);
        let held: std::collections::BTreeSet<usize> =
            by_seq.held_out.iter().map(|&(s, _)| s).collect();
        assert!(by_seq.train.iter().all(|(s, _)| !held.contains(s)));
        let by_sample = split(&data, 0.15, HoldoutBy::Sample, None, 3);
        assert_eq!(by_sample.held_out.len(), 30);
        assert_eq!(by_sample.train.len(), 170);
        let mixed = by_sample
            .held_out
            .iter()
            .filter(|(s, _)| by_sample.train.iter().any(|(u, _)| u == s))
            .count();
        assert!(
            mixed > 20,
            "held-out samples share sequences with trained ones"
        );
        // Every transition once, on one side.
        let mut all: Vec<Step> = by_sample
            .train
            .iter()
            .chain(&by_sample.held_out)
            .copied()
            .collect();
        all.sort();
        assert_eq!(
            all,
            (0..20)
                .flat_map(|s| (0..10).map(move |t| (s, t)))
                .collect::<Vec<_>>()
        );
    }
}
