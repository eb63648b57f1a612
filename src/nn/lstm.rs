//! LSTM with PyTorch's gate order (i, f, g, o), tensor names (`weight_ih_l0`, `weight_hh_l0`,
//! `bias_ih_l0`, `bias_hh_l0`, `_reverse` for the backward direction) and initialisation
//! (every tensor uniform in ±1/√hidden), one layer, unidirectional or bidirectional, with full
//! backpropagation through time.
//!
//! A sequence is a list over time of batch × features matrices (batch-first data is split by
//! time step). h₀ = c₀ = 0. Per step: z = (x·W_ih + b_ih) + (h·W_hh + b_hh);
//! i = σ(z_i), f = σ(z_f), g = tanh(z_g), o = σ(z_o); c = f⊙c₋ + i⊙g; h = o⊙tanh(c).
//! A bidirectional layer outputs [h_forward | h_backward] at every step.

use super::{Module, Param, TorchLayout};
use crate::rng::Stream;
use crate::tensor::{sigmoid, Matrix};

/// One direction's weights (ours: x·W, so W_ih is in × 4H; PyTorch stores the transposes).
#[derive(Debug, Clone, PartialEq)]
pub struct Direction {
    pub w_ih: Param,
    pub w_hh: Param,
    pub b_ih: Param,
    pub b_hh: Param,
}

/// An LSTM layer.
#[derive(Debug, Clone, PartialEq)]
pub struct Lstm {
    pub inputs: usize,
    pub hidden: usize,
    /// `[forward]` or `[forward, reverse]`.
    pub dirs: Vec<Direction>,
}

/// Per step and direction: what backpropagation needs.
#[derive(Debug, Clone)]
pub(super) struct Step {
    x: Matrix,
    h_prev: Matrix,
    c_prev: Matrix,
    /// Gate activations i, f, g, o side by side (batch × 4H).
    gates: Matrix,
    tanh_c: Matrix,
}

/// The forward pass's record.
#[derive(Debug, Clone)]
pub struct LstmCache {
    /// Per direction, the steps in processing order.
    pub(super) steps: Vec<Vec<Step>>,
}

impl Lstm {
    /// PyTorch's initialisation, tensors drawn in its order: per direction W_ih, W_hh, b_ih,
    /// b_hh, each in PyTorch's (4H × in) row-major order.
    pub fn new(inputs: usize, hidden: usize, bidirectional: bool, rng: &mut Stream) -> Lstm {
        let bound = 1.0 / (hidden as f64).sqrt();
        let mut draw = |rows: usize, cols: usize| {
            let data = (0..rows * cols)
                .map(|_| rng.uniform_in(-bound, bound) as f32)
                .collect();
            Matrix::from_vec(rows, cols, data)
        };
        let mut dirs = Vec::new();
        for _ in 0..if bidirectional { 2 } else { 1 } {
            let w_ih = draw(4 * hidden, inputs).transpose();
            let w_hh = draw(4 * hidden, hidden).transpose();
            let b_ih = draw(1, 4 * hidden);
            let b_hh = draw(1, 4 * hidden);
            dirs.push(Direction {
                w_ih: Param::new(w_ih, TorchLayout::Transposed),
                w_hh: Param::new(w_hh, TorchLayout::Transposed),
                b_ih: Param::new(b_ih, TorchLayout::Vector),
                b_hh: Param::new(b_hh, TorchLayout::Vector),
            });
        }
        Lstm {
            inputs,
            hidden,
            dirs,
        }
    }

    /// Output width per step: hidden × directions.
    pub fn outputs(&self) -> usize {
        self.hidden * self.dirs.len()
    }

    /// The output at the last step only (batch × outputs), as a many-to-one network reads it
    /// (the surrogate, [P] §3.3): the same numbers as the last of the whole sequence's outputs (the oracle
    /// `Lstm::forward` of the tests). The
    /// reverse direction's output there is its first step, so it runs that one step only.
    pub fn forward_last(&self, xs: &[Matrix]) -> (Matrix, LstmCache) {
        let last = xs.len() - 1;
        let (mut hs, record) = self.forward_direction(&self.dirs[0], false, xs);
        let mut out = hs.swap_remove(last);
        let mut steps = vec![record];
        if let Some(reverse) = self.dirs.get(1) {
            let (h_rev, record) = self.forward_direction(reverse, true, &xs[last..]);
            out = out.hcat(&h_rev[0]);
            steps.push(record);
        }
        (out, LstmCache { steps })
    }

    /// One direction over the sequence (from its end if `reversed`): h per time step (in
    /// time order) and the steps' records (in processing order).
    pub(super) fn forward_direction(
        &self,
        dir: &Direction,
        reversed: bool,
        xs: &[Matrix],
    ) -> (Vec<Matrix>, Vec<Step>) {
        let t_len = xs.len();
        let batch = xs.first().map_or(0, |x| x.rows);
        let h = self.hidden;
        let mut hs = vec![Matrix::zeros(batch, h); t_len];
        let mut record = Vec::with_capacity(t_len);
        let mut h_prev = Matrix::zeros(batch, h);
        let mut c_prev = Matrix::zeros(batch, h);
        for k in 0..t_len {
            let t = if reversed { t_len - 1 - k } else { k };
            let x = &xs[t];
            let mut z = x.matmul(&dir.w_ih.value);
            z.add_row(&dir.b_ih.value.data);
            let mut zh = h_prev.matmul(&dir.w_hh.value);
            zh.add_row(&dir.b_hh.value.data);
            z.add_assign(&zh);
            let mut gates = Matrix::zeros(batch, 4 * h);
            let mut c = Matrix::zeros(batch, h);
            let mut tanh_c = Matrix::zeros(batch, h);
            let mut h_new = Matrix::zeros(batch, h);
            for r in 0..batch {
                let zr = z.row(r);
                for j in 0..h {
                    let i_g = sigmoid(zr[j]);
                    let f_g = sigmoid(zr[h + j]);
                    let g_g = libm::tanhf(zr[2 * h + j]);
                    let o_g = sigmoid(zr[3 * h + j]);
                    let g_row = gates.row_mut(r);
                    g_row[j] = i_g;
                    g_row[h + j] = f_g;
                    g_row[2 * h + j] = g_g;
                    g_row[3 * h + j] = o_g;
                    let cv = f_g * c_prev.data[r * h + j] + i_g * g_g;
                    let tc = libm::tanhf(cv);
                    c.data[r * h + j] = cv;
                    tanh_c.data[r * h + j] = tc;
                    h_new.data[r * h + j] = o_g * tc;
                }
            }
            record.push(Step {
                x: x.clone(),
                h_prev: h_prev.clone(),
                c_prev: c_prev.clone(),
                gates,
                tanh_c,
            });
            hs[t] = h_new.clone();
            h_prev = h_new;
            c_prev = c;
        }
        (hs, record)
    }

    /// Backpropagation through time after [`Lstm::forward_last`], for `d_last` (batch × outputs) at the
    /// last step and zero at the others; returns d_input per step. The same bits as
    /// the whole sequence's backward (the tests' `Lstm::backward`) with those zeros: there, the reverse direction's steps before its first
    /// add products of zeros, which the kernels sum from +0 to +0, and x + (+0) is x for
    /// every x a gradient sum can hold (the sums start from +0, so never hold −0).
    pub fn backward_last(&mut self, d_last: &Matrix, cache: &LstmCache) -> Vec<Matrix> {
        let t_len = cache.steps[0].len();
        let (h, inputs) = (self.hidden, self.inputs);
        let mut d_out = vec![Matrix::zeros(d_last.rows, d_last.cols); t_len];
        d_out[t_len - 1] = d_last.clone();
        let mut dxs = vec![Matrix::zeros(d_last.rows, inputs); t_len];
        let forward = backward_direction(&mut self.dirs[0], h, 0, &d_out, &cache.steps[0]);
        for (dx, part) in dxs.iter_mut().zip(&forward) {
            dx.add_assign(part);
        }
        if let Some(reverse) = self.dirs.get_mut(1) {
            let dx = backward_direction(reverse, h, 1, &d_out[t_len - 1..], &cache.steps[1]);
            dxs[t_len - 1].add_assign(&dx[0]);
        }
        dxs
    }
}

/// Direction `d`'s backward through time (`record` in its processing order): adds its
/// weight gradients and returns its share of d_input per time step (in time order).
pub(super) fn backward_direction(
    dir: &mut Direction,
    h: usize,
    d: usize,
    d_out: &[Matrix],
    record: &[Step],
) -> Vec<Matrix> {
    let t_len = d_out.len();
    let batch = d_out.first().map_or(0, |m| m.rows);
    let mut dxs: Vec<Matrix> = vec![Matrix::zeros(0, 0); t_len];
    let mut dh_next = Matrix::zeros(batch, h);
    let mut dc_next = Matrix::zeros(batch, h);
    for k in (0..t_len).rev() {
        let t = if d == 0 { k } else { t_len - 1 - k };
        let s = &record[k];
        let dh_out = d_out[t].columns(d * h, (d + 1) * h);
        let mut dz = Matrix::zeros(batch, 4 * h);
        for r in 0..batch {
            let g = s.gates.row(r);
            for j in 0..h {
                let idx = r * h + j;
                let (i_g, f_g, g_g, o_g) = (g[j], g[h + j], g[2 * h + j], g[3 * h + j]);
                let tc = s.tanh_c.data[idx];
                let dh = dh_out.data[idx] + dh_next.data[idx];
                let d_o = dh * tc;
                let dc = dc_next.data[idx] + dh * o_g * (1.0 - tc * tc);
                let d_i = dc * g_g;
                let d_g = dc * i_g;
                let d_f = dc * s.c_prev.data[idx];
                dc_next.data[idx] = dc * f_g;
                let dzr = dz.row_mut(r);
                dzr[j] = d_i * i_g * (1.0 - i_g);
                dzr[h + j] = d_f * f_g * (1.0 - f_g);
                dzr[2 * h + j] = d_g * (1.0 - g_g * g_g);
                dzr[3 * h + j] = d_o * o_g * (1.0 - o_g);
            }
        }
        dir.w_ih.d.add_assign(&s.x.t_matmul(&dz));
        dir.w_hh.d.add_assign(&s.h_prev.t_matmul(&dz));
        let db = dz.column_sums();
        for (a, b) in dir.b_ih.d.data.iter_mut().zip(&db) {
            *a += b;
        }
        for (a, b) in dir.b_hh.d.data.iter_mut().zip(&db) {
            *a += b;
        }
        dxs[t] = dz.matmul_t(&dir.w_ih.value);
        dh_next = dz.matmul_t(&dir.w_hh.value);
    }
    dxs
}

impl Module for Lstm {
    fn params(&mut self) -> Vec<(String, &mut Param)> {
        let mut out = Vec::new();
        for (d, dir) in self.dirs.iter_mut().enumerate() {
            let suffix = if d == 0 { "" } else { "_reverse" };
            out.push((format!("weight_ih_l0{suffix}"), &mut dir.w_ih));
            out.push((format!("weight_hh_l0{suffix}"), &mut dir.w_hh));
            out.push((format!("bias_ih_l0{suffix}"), &mut dir.b_ih));
            out.push((format!("bias_hh_l0{suffix}"), &mut dir.b_hh));
        }
        out
    }
}
