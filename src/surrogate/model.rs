//! Surrogate models f̂(s_t, a_t) → s_{t+1} (paper §3.3, Table structure): 14 inputs (10
//! state, 4 action), 10 outputs, inputs and outputs z-normalised with training-set
//! statistics, or min-max scaled as the authors' preprocessing does [S]
//! (`fit.scaling = "min_max"`).
//!
//! - DNN: 14 → 64 → 128 → 64 → 10, ReLU [P, S].
//! - LSTM: FC64 (ReLU) → LSTM(100) → dropout 0.5 → FC10 [P], on windows of the last W steps;
//!   the prediction for step t is the output at the window's last position. The paper's LSTM
//!   is bidirectional: its backward direction reads the window from its end, so within a
//!   window it sees steps after the one it predicts — in training on whole windows that is the
//!   future of the sequence. In our use the window ends at the step being predicted, so the
//!   backward direction only reorders the past; unidirectional is an option.

use serde::{Deserialize, Serialize};

use crate::nn::lstm::{Lstm, LstmCache};
use crate::nn::{prefixed, Activation, Cache, Linear, Mode, Module, Param, Sequential};
use crate::rng::Stream;
use crate::tensor::Matrix;

pub const STATE: usize = 10;
pub const ACTION: usize = 4;
pub const INPUT: usize = STATE + ACTION;

/// Which network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum Arch {
    Dnn,
    Lstm {
        #[serde(default = "yes")]
        bidirectional: bool,
        /// Steps of history per prediction.
        #[serde(default = "ten")]
        window: usize,
    },
}

fn yes() -> bool {
    true
}

fn ten() -> usize {
    10
}

impl Arch {
    /// Steps of history a prediction needs (1 for the DNN).
    pub fn window(&self) -> usize {
        match self {
            Arch::Dnn => 1,
            Arch::Lstm { window, .. } => *window,
        }
    }
}

/// z-normalisation of inputs and outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normaliser {
    pub in_mean: Vec<f32>,
    pub in_std: Vec<f32>,
    pub out_mean: Vec<f32>,
    pub out_std: Vec<f32>,
}

impl Normaliser {
    /// Mean and standard deviation per column (std 1 where a column is constant).
    pub fn fit(inputs: &[Vec<f64>], outputs: &[Vec<f64>]) -> Normaliser {
        let stats = |rows: &[Vec<f64>]| -> (Vec<f32>, Vec<f32>) {
            let n = rows.len() as f64;
            let dims = rows[0].len();
            let mut mean = vec![0.0f64; dims];
            for r in rows {
                for (m, v) in mean.iter_mut().zip(r) {
                    *m += v / n;
                }
            }
            let mut var = vec![0.0f64; dims];
            for r in rows {
                for ((s, v), m) in var.iter_mut().zip(r).zip(&mean) {
                    *s += (v - m) * (v - m) / n;
                }
            }
            let std = var
                .iter()
                .map(|v| {
                    if *v > 1e-12 {
                        libm::sqrt(*v) as f32
                    } else {
                        1.0
                    }
                })
                .collect();
            (mean.iter().map(|&m| m as f32).collect(), std)
        };
        Normaliser::per_column(inputs, outputs, stats)
    }

    /// Minimum and range per column (range 1 where a column is constant): the min-max
    /// scaling of the authors' preprocessing [S], stored as mean = min, std = range.
    pub fn fit_min_max(inputs: &[Vec<f64>], outputs: &[Vec<f64>]) -> Normaliser {
        let stats = |rows: &[Vec<f64>]| -> (Vec<f32>, Vec<f32>) {
            let dims = rows[0].len();
            let mut lo = vec![f64::INFINITY; dims];
            let mut hi = vec![f64::NEG_INFINITY; dims];
            for r in rows {
                for ((l, h), v) in lo.iter_mut().zip(hi.iter_mut()).zip(r) {
                    *l = l.min(*v);
                    *h = h.max(*v);
                }
            }
            let range = lo
                .iter()
                .zip(&hi)
                .map(|(l, h)| if h - l > 1e-12 { (h - l) as f32 } else { 1.0 })
                .collect();
            (lo.iter().map(|&l| l as f32).collect(), range)
        };
        Normaliser::per_column(inputs, outputs, stats)
    }

    /// The normaliser whose (offset, scale) per column `stats` gives for inputs and outputs.
    fn per_column(
        inputs: &[Vec<f64>],
        outputs: &[Vec<f64>],
        stats: impl Fn(&[Vec<f64>]) -> (Vec<f32>, Vec<f32>),
    ) -> Normaliser {
        let (in_mean, in_std) = stats(inputs);
        let (out_mean, out_std) = stats(outputs);
        Normaliser {
            in_mean,
            in_std,
            out_mean,
            out_std,
        }
    }

    pub fn input(&self, x: &[f64]) -> Vec<f32> {
        x.iter()
            .zip(self.in_mean.iter().zip(&self.in_std))
            .map(|(v, (m, s))| (*v as f32 - m) / s)
            .collect()
    }

    pub fn output(&self, y: &[f64]) -> Vec<f32> {
        y.iter()
            .zip(self.out_mean.iter().zip(&self.out_std))
            .map(|(v, (m, s))| (*v as f32 - m) / s)
            .collect()
    }

    pub fn denormalise(&self, z: &[f32]) -> Vec<f64> {
        z.iter()
            .zip(self.out_mean.iter().zip(&self.out_std))
            .map(|(v, (m, s))| (v * s + m) as f64)
            .collect()
    }
}

/// The LSTM surrogate's layers.
#[derive(Debug, Clone, PartialEq)]
pub struct LstmNet {
    pub embed: Linear,
    pub lstm: Lstm,
    pub dropout: f32,
    pub head: Linear,
}

/// A trained (or training) surrogate.
#[derive(Debug, Clone, PartialEq)]
pub enum Net {
    Dnn(Sequential),
    Lstm(Box<LstmNet>),
}

impl Net {
    pub fn new(arch: Arch, rng: &mut Stream) -> Net {
        match arch {
            Arch::Dnn => Net::Dnn(Sequential::mlp(
                &[INPUT, 64, 128, 64, STATE],
                Activation::Relu,
                false,
                rng,
            )),
            Arch::Lstm { bidirectional, .. } => {
                let embed = Linear::new(INPUT, 64, rng);
                let lstm = Lstm::new(64, 100, bidirectional, rng);
                let head = Linear::new(lstm.outputs(), STATE, rng);
                Net::Lstm(Box::new(LstmNet {
                    embed,
                    lstm,
                    dropout: 0.5,
                    head,
                }))
            }
        }
    }
}

impl Module for Net {
    fn params(&mut self) -> Vec<(String, &mut Param)> {
        match self {
            Net::Dnn(s) => s.params(),
            Net::Lstm(n) => {
                let mut out = vec![
                    ("embed.weight".to_string(), &mut n.embed.weight),
                    ("embed.bias".to_string(), &mut n.embed.bias),
                ];
                out.extend(prefixed("lstm", n.lstm.params()));
                out.push(("head.weight".to_string(), &mut n.head.weight));
                out.push(("head.bias".to_string(), &mut n.head.bias));
                out
            }
        }
    }
}

/// The forward record of either network.
pub enum NetCache {
    Dnn(Vec<Cache>),
    Lstm {
        xs: Vec<Matrix>,
        embedded: Vec<Matrix>,
        lstm: LstmCache,
        last: Matrix,
        mask: Option<Matrix>,
    },
}

impl Net {
    /// Normalised predictions (batch × 10). `xs` holds, per window position (oldest first),
    /// the batch's normalised inputs; the DNN uses only the last.
    pub fn forward(&self, xs: &[Matrix], mode: &mut Mode) -> (Matrix, NetCache) {
        match self {
            Net::Dnn(s) => {
                let (y, c) = s.forward(xs.last().expect("an input"), mode);
                (y, NetCache::Dnn(c))
            }
            Net::Lstm(n) => {
                let embedded: Vec<Matrix> = xs
                    .iter()
                    .map(|x| Activation::Relu.apply(&n.embed.forward(x)))
                    .collect();
                let (last, lstm) = n.lstm.forward_last(&embedded);
                let mask = match mode {
                    Mode::Train(rng) => {
                        let keep = 1.0 / (1.0 - n.dropout);
                        Some(Matrix::from_vec(
                            last.rows,
                            last.cols,
                            (0..last.data.len())
                                .map(|_| {
                                    if rng.uniform() < n.dropout as f64 {
                                        0.0
                                    } else {
                                        keep
                                    }
                                })
                                .collect(),
                        ))
                    }
                    Mode::Eval => None,
                };
                let dropped = match &mask {
                    Some(m) => last.zip(m, |v, k| v * k),
                    None => last.clone(),
                };
                let y = n.head.forward(&dropped);
                (
                    y,
                    NetCache::Lstm {
                        xs: xs.to_vec(),
                        embedded,
                        lstm,
                        last: dropped,
                        mask,
                    },
                )
            }
        }
    }

    /// Adds the parameter gradients for d(loss)/d(prediction) = `dy`.
    pub fn backward(&mut self, dy: &Matrix, cache: &NetCache) {
        match (self, cache) {
            (Net::Dnn(s), NetCache::Dnn(c)) => {
                s.backward_with(dy, c, crate::nn::Grads::Params);
            }
            (
                Net::Lstm(n),
                NetCache::Lstm {
                    xs,
                    embedded,
                    lstm,
                    last,
                    mask,
                },
            ) => {
                let d_last = n.head.backward(dy, last);
                let d_last = match mask {
                    Some(m) => d_last.zip(m, |g, k| g * k),
                    None => d_last,
                };
                let d_emb = n.lstm.backward_last(&d_last, lstm);
                for ((x, e), de) in xs.iter().zip(embedded).zip(&d_emb) {
                    let dz = de.zip(e, |g, v| if v > 0.0 { g } else { 0.0 });
                    n.embed.accumulate(&dz, x);
                }
            }
            _ => panic!("cache does not belong to this network"),
        }
    }
}
