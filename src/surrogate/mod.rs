//! Surrogate models of the simulator (paper §3.3): data collection ([`data`]), the DNN and
//! LSTM networks ([`model`]), training, one-step and open-loop predictions, accuracy
//! ([`metrics`], eqs. 6–9) and the surrogate as a fast [`crate::env::Env`] ([`env`]).

pub mod data;
pub mod env;
pub mod metrics;
pub mod model;
pub mod split;

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::input::domain::{Domain, Key};
use crate::nn::adam::{Adam, AdamConfig};
use crate::nn::{mse, safetensors, zero_grad, Mode, Module, Param};
use crate::rng::{streams, Stream};
use crate::tensor::Matrix;
use data::Sequence;
use model::{Arch, Net, Normaliser, INPUT, STATE};
use split::{HoldoutBy, Outliers};

/// Training settings ([S]: Adam lr 1e-3, minibatch 512, 30 epochs, 15 % of sequences held out).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FitConfig {
    pub epochs: usize,
    pub batch: usize,
    pub lr: f64,
    /// Fraction of sequences (or, by sample, of transitions) held out for the validation
    /// loss.
    pub holdout: f64,
    /// Whole sequences held out (ours) or single transitions (the authors' code [S]); left
    /// out of the serialised config, and so of stage hashes, by sequence.
    #[serde(skip_serializing_if = "HoldoutBy::is_sequence")]
    pub holdout_by: HoldoutBy,
    /// The authors' outlier removal before the split [S] (none by default, left out of the
    /// hash then).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub outliers: Option<Outliers>,
    /// How inputs and outputs are scaled (left out of the serialised config, and so of stage
    /// hashes, at the default z-score).
    #[serde(skip_serializing_if = "Scaling::is_z_score")]
    pub scaling: Scaling,
}

/// How a surrogate's inputs and outputs are scaled with training-set statistics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scaling {
    /// (x − mean) / std per column.
    #[default]
    ZScore,
    /// (x − min) / (max − min) per column, as the authors' preprocessing does [S]
    /// (code/RQ1/preprocessData.m).
    MinMax,
}

impl Scaling {
    fn is_z_score(&self) -> bool {
        *self == Scaling::ZScore
    }
}

impl FitConfig {
    /// The domains of its spec keys (under `fit.`).
    pub const DOMAINS: &'static [Key] = &[
        Key {
            path: "epochs",
            domain: Domain::count(1_000_000),
        },
        Key {
            path: "batch",
            domain: Domain::count(1 << 20),
        },
        Key {
            path: "lr",
            domain: Domain::POSITIVE,
        },
        Key {
            path: "holdout",
            domain: Domain::real(0.0, false, 1.0, true),
        },
        Key {
            path: "outliers.window",
            domain: Domain::count(100_000),
        },
    ];
}

impl Default for FitConfig {
    fn default() -> FitConfig {
        FitConfig {
            epochs: 30,
            batch: 512,
            lr: 1e-3,
            holdout: 0.15,
            holdout_by: HoldoutBy::Sequence,
            outliers: None,
            scaling: Scaling::ZScore,
        }
    }
}

/// Open-loop rollouts: (true states, predicted states), each a list per start of the states
/// after each step.
pub type Rollouts = (Vec<Vec<Vec<f64>>>, Vec<Vec<Vec<f64>>>);

/// A surrogate: network, normalisation, and what an environment built on it needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Surrogate {
    pub arch: Arch,
    pub net: Net,
    pub norm: Normaliser,
}

/// The model inputs of sequence `seq` at step t: the last `w` (s, a) rows ending at t, the
/// first row repeated where the sequence is shorter.
fn window(seq: &Sequence, t: usize, w: usize) -> Vec<Vec<f64>> {
    (0..w)
        .map(|k| {
            let i = (t + k + 1).saturating_sub(w);
            let mut x = seq.obs[i].clone();
            x.extend_from_slice(&seq.act[i]);
            x
        })
        .collect()
}

impl Surrogate {
    /// Normalised inputs of a batch of windows, one matrix per window position.
    fn inputs(&self, windows: &[Vec<Vec<f64>>]) -> Vec<Matrix> {
        let w = windows[0].len();
        (0..w)
            .map(|k| {
                let data = windows
                    .iter()
                    .flat_map(|win| self.norm.input(&win[k]))
                    .collect();
                Matrix::from_vec(windows.len(), INPUT, data)
            })
            .collect()
    }

    /// Next states (raw observation units) for a batch of windows of (s, a) rows.
    pub fn predict(&self, windows: &[Vec<Vec<f64>>]) -> Vec<Vec<f64>> {
        let (y, _) = self.net.forward(&self.inputs(windows), &mut Mode::Eval);
        (0..y.rows)
            .map(|r| self.norm.denormalise(y.row(r)))
            .collect()
    }

    /// Open-loop rollouts of `horizon` steps from starts (sequence, t) with t + horizon within
    /// the sequence: ŝ_t = s_t, ŝ_{t+i} = f̂(ŝ_{t+i−1}, a_{t+i−1}) with the true actions and,
    /// for windows, true states before the start. Returns (truth, prediction), start-major.
    pub fn rollouts(&self, data: &[Sequence], horizon: usize, stride: usize) -> Rollouts {
        let mut starts = Vec::new();
        for (s, seq) in data.iter().enumerate() {
            let n = seq.act.len();
            let mut t = 0;
            while t + horizon <= n {
                starts.push((s, t));
                t += stride.max(1);
            }
        }
        self.rollouts_from(data, &starts, horizon)
    }

    /// [`Surrogate::rollouts`] from the given starts (sequence, step), each with `horizon`
    /// steps of its sequence after it.
    pub fn rollouts_from(
        &self,
        data: &[Sequence],
        starts: &[(usize, usize)],
        horizon: usize,
    ) -> Rollouts {
        let w = self.arch.window();
        let mut histories: Vec<Vec<Vec<f64>>> = starts
            .iter()
            .map(|&(s, t)| window(&data[s], t, w))
            .collect();
        let mut truth = vec![Vec::with_capacity(horizon); starts.len()];
        let mut pred = vec![Vec::with_capacity(horizon); starts.len()];
        for i in 0..horizon {
            let next = if histories.is_empty() {
                Vec::new()
            } else {
                self.predict(&histories)
            };
            for (j, &(s, t)) in starts.iter().enumerate() {
                let seq = &data[s];
                truth[j].push(seq.obs[t + i + 1].clone());
                pred[j].push(next[j].clone());
                if i + 1 < horizon {
                    let mut row = next[j].clone();
                    row.extend_from_slice(&seq.act[t + i + 1]);
                    histories[j].remove(0);
                    histories[j].push(row);
                }
            }
        }
        (truth, pred)
    }

    /// Writes `model.safetensors` (PyTorch names) and `surrogate.toml` (architecture and
    /// normalisation) into `dir`.
    pub fn save(&mut self, dir: &Path) -> Result<()> {
        safetensors::save(
            &dir.join("model.safetensors"),
            &mut self.net,
            &BTreeMap::new(),
        )?;
        let text = toml::to_string(&SurrogateToml {
            arch: self.arch,
            norm: self.norm.clone(),
        })
        .expect("surrogate description serialises");
        crate::artifact::write_atomic(&dir.join("surrogate.toml"), text.as_bytes())
    }

    pub fn load(dir: &Path) -> Result<Surrogate> {
        let d: SurrogateToml =
            crate::artifact::read_toml(&dir.join("surrogate.toml"), "a surrogate description")?;
        let mut net = Net::new(d.arch, &mut Stream::new(0, streams::INIT));
        safetensors::load(&dir.join("model.safetensors"), &mut net)?;
        Ok(Surrogate {
            arch: d.arch,
            net,
            norm: d.norm,
        })
    }
}

#[derive(Serialize, Deserialize)]
struct SurrogateToml {
    arch: Arch,
    norm: Normaliser,
}

/// One epoch of the loss curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Epoch {
    pub epoch: usize,
    pub train_loss: f64,
    pub val_loss: f64,
}

/// Fits a surrogate on `data` (paper eq. 5: mean squared error on normalised states).
pub fn fit(data: &[Sequence], arch: Arch, cfg: &FitConfig, seed: u64) -> (Surrogate, Vec<Epoch>) {
    let split = split::split_for(data, cfg, seed);
    fit_resumable(data, &split, arch, cfg, seed, None, &mut |_| Ok(()))
        .expect("no checkpoint callback to fail")
}

/// Where a fit stands after an epoch: with it, a fit continues to the same bits.
pub struct FitState {
    /// Epochs done.
    pub epochs: usize,
    pub model: Surrogate,
    pub adam_steps: u64,
    pub adam_moments: Vec<(Vec<f32>, Vec<f32>)>,
    /// Positions of the `fit-shuffle` and dropout streams.
    pub streams: [u128; 2],
    /// The training-sample order, shuffled in place every epoch.
    pub order: Vec<usize>,
    pub curve: Vec<Epoch>,
}

/// [`fit`] on the transitions `split` ([`split::split_for`] of `data`, `cfg` and `seed`) draws,
/// continuing from `resume` when given, calling `on_epoch` after every epoch but the last with
/// the state to save (a checkpoint).
pub fn fit_resumable(
    data: &[Sequence],
    split: &split::Split,
    arch: Arch,
    cfg: &FitConfig,
    seed: u64,
    resume: Option<FitState>,
    on_epoch: &mut dyn FnMut(&mut FitState) -> Result<()>,
) -> Result<(Surrogate, Vec<Epoch>)> {
    let w = arch.window();
    let samples = Samples::new(data, w, split);
    // The normaliser sees each sample's last window step.
    let flat: Vec<Vec<f64>> = samples
        .train_x
        .iter()
        .map(|win| win[w - 1].clone())
        .collect();
    let norm = match cfg.scaling {
        Scaling::ZScore => Normaliser::fit(&flat, &samples.train_y),
        Scaling::MinMax => Normaliser::fit_min_max(&flat, &samples.train_y),
    };
    let mut init = Stream::new(seed, streams::INIT);
    let mut model = Surrogate {
        arch,
        net: Net::new(arch, &mut init),
        norm,
    };
    let mut adam = Adam::new(AdamConfig {
        lr: cfg.lr,
        ..AdamConfig::default()
    });
    let mut shuffle = Stream::new(seed, "fit-shuffle");
    let mut dropout = Stream::new(seed, streams::DROPOUT);
    let mut curve = Vec::new();
    let mut idx: Vec<usize> = (0..samples.train_x.len()).collect();
    let mut first = 0;
    if let Some(state) = resume {
        model = state.model;
        adam.set_state(state.adam_steps, state.adam_moments);
        shuffle.seek(state.streams[0]);
        dropout.seek(state.streams[1]);
        idx = state.order;
        curve = state.curve;
        first = state.epochs;
    }
    let batch = cfg.batch.max(1);
    for epoch in first..cfg.epochs {
        for i in (1..idx.len()).rev() {
            let j = shuffle.below(i as u64 + 1) as usize;
            idx.swap(i, j);
        }
        let mut sum = 0.0;
        for chunk in idx.chunks(batch) {
            sum += samples.train_step(&mut model, &mut adam, chunk, &mut dropout);
        }
        curve.push(Epoch {
            epoch,
            train_loss: sum / samples.train_x.len().max(1) as f64,
            val_loss: samples.validation_loss(&model, batch),
        });
        if epoch + 1 < cfg.epochs {
            let mut state = FitState {
                epochs: epoch + 1,
                model,
                adam_steps: adam.steps,
                adam_moments: adam
                    .moments()
                    .map(|(m, v)| (m.to_vec(), v.to_vec()))
                    .collect(),
                streams: [shuffle.position(), dropout.position()],
                order: idx,
                curve,
            };
            on_epoch(&mut state)?;
            (model, idx, curve) = (state.model, state.order, state.curve);
        }
    }
    // The trained model carries no stale gradients (so saved and loaded models compare equal).
    zero_grad(&mut model.net);
    Ok((model, curve))
}

/// A fit's training and held-out samples: input windows and the next states.
struct Samples {
    train_x: Vec<Vec<Vec<f64>>>,
    train_y: Vec<Vec<f64>>,
    val_x: Vec<Vec<Vec<f64>>>,
    val_y: Vec<Vec<f64>>,
}

impl Samples {
    /// The input windows (of `w` steps) and next states of `split`'s transitions.
    fn new(data: &[Sequence], w: usize, split: &split::Split) -> Samples {
        let samples = |steps: &[split::Step]| -> (Vec<Vec<Vec<f64>>>, Vec<Vec<f64>>) {
            let xs = steps.iter().map(|&(s, t)| window(&data[s], t, w)).collect();
            let ys = steps
                .iter()
                .map(|&(s, t)| data[s].obs[t + 1].clone())
                .collect();
            (xs, ys)
        };
        let (train_x, train_y) = samples(&split.train);
        let (val_x, val_y) = samples(&split.held_out);
        Samples {
            train_x,
            train_y,
            val_x,
            val_y,
        }
    }

    /// One Adam step of the model on the training samples `chunk`; returns their summed loss.
    fn train_step(
        &self,
        model: &mut Surrogate,
        adam: &mut Adam,
        chunk: &[usize],
        dropout: &mut Stream,
    ) -> f64 {
        let wins: Vec<Vec<Vec<f64>>> = chunk.iter().map(|&i| self.train_x[i].clone()).collect();
        let inputs = model.inputs(&wins);
        let (y, cache) = model.net.forward(&inputs, &mut Mode::Train(dropout));
        let (l, dy) = mse(&y, &targets(&self.train_y, chunk, &model.norm));
        zero_grad(&mut model.net);
        model.net.backward(&dy, &cache);
        let mut params: Vec<&mut Param> = model.net.params().into_iter().map(|(_, p)| p).collect();
        adam.step(&mut params);
        l * chunk.len() as f64
    }

    /// The model's mean loss on the held-out samples, in batches (NaN without any).
    fn validation_loss(&self, model: &Surrogate, batch: usize) -> f64 {
        if self.val_x.is_empty() {
            return f64::NAN;
        }
        let mut sum = 0.0;
        let all: Vec<usize> = (0..self.val_x.len()).collect();
        for chunk in all.chunks(batch) {
            let wins: Vec<Vec<Vec<f64>>> = chunk.iter().map(|&i| self.val_x[i].clone()).collect();
            let (y, _) = model.net.forward(&model.inputs(&wins), &mut Mode::Eval);
            let (l, _) = mse(&y, &targets(&self.val_y, chunk, &model.norm));
            sum += l * chunk.len() as f64;
        }
        sum / self.val_x.len() as f64
    }
}

/// The normalised next states of samples `idx`, a row each.
fn targets(ys: &[Vec<f64>], idx: &[usize], norm: &Normaliser) -> Matrix {
    Matrix::from_vec(
        idx.len(),
        STATE,
        idx.iter().flat_map(|&i| norm.output(&ys[i])).collect(),
    )
}

#[cfg(test)]
mod tests;
