//! The test oracle of the LSTM: the whole-sequence forward and backward, of which the
//! surrogate's `forward_last` and `backward_last` (it reads only the last step) must give the
//! same bits (`nn/tests.rs`), built from the same directions.

use super::lstm::{Lstm, LstmCache, Step};
use crate::tensor::Matrix;

/// The whole-sequence forward and backward: the test oracle of `forward_last` and
/// `backward_last` (the surrogate reads only the last step), built from the same directions.
impl Lstm {
    /// Runs the sequence `xs` (each batch × inputs); returns per step batch × outputs.
    pub fn forward(&self, xs: &[Matrix]) -> (Vec<Matrix>, LstmCache) {
        let (per_dir_out, steps): (Vec<Vec<Matrix>>, Vec<Vec<Step>>) = self
            .dirs
            .iter()
            .enumerate()
            .map(|(d, dir)| self.forward_direction(dir, d == 1, xs))
            .unzip();
        let outputs = (0..xs.len())
            .map(|t| {
                let mut out = per_dir_out[0][t].clone();
                for dir_out in &per_dir_out[1..] {
                    out = out.hcat(&dir_out[t]);
                }
                out
            })
            .collect();
        (outputs, LstmCache { steps })
    }

    /// Backpropagation through time: `d_out` per step (batch × outputs); returns d_input per
    /// step and adds the weight gradients.
    pub fn backward(&mut self, d_out: &[Matrix], cache: &LstmCache) -> Vec<Matrix> {
        let t_len = d_out.len();
        let batch = d_out.first().map_or(0, |m| m.rows);
        let (h, inputs) = (self.hidden, self.inputs);
        let mut dxs: Vec<Matrix> = vec![Matrix::zeros(batch, inputs); t_len];
        for (d, dir) in self.dirs.iter_mut().enumerate() {
            let dir_dx = super::lstm::backward_direction(dir, h, d, d_out, &cache.steps[d]);
            for (dx, part) in dxs.iter_mut().zip(&dir_dx) {
                dx.add_assign(part);
            }
        }
        dxs
    }
}
