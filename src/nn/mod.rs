//! Neural-network layers with explicit forward and backward passes, bit-identical on every
//! machine (products from [`crate::tensor::gemm`], `libm` for transcendental functions, fixed
//! summation orders, randomness from named [`Stream`]s).
//!
//! Each layer's `forward` returns its output and a cache; `backward(d_output, cache)` returns
//! d_input and *adds* the parameter gradients into each [`Param`]'s `d` buffer (call
//! [`zero_grad`] between steps), or, with [`Store::Set`], overwrites them (a step whose one
//! backward pass gives every gradient, as SAC's do, then needs no [`zero_grad`]). Parameters carry their PyTorch names and layouts, so a model
//! saved with [`safetensors`] loads into the equivalent PyTorch module and back.

pub mod actor_critic;
pub mod adam;
pub mod gaussian;
pub mod lstm;
pub mod safetensors;

use std::sync::Arc;

use crate::rng::Stream;
use crate::tensor::gemm::{Epilogue, Gemm, Kernel};
use crate::tensor::pool::threads;
use crate::tensor::{softplus, softplus_grad, Matrix};

/// How PyTorch stores a parameter that we store as a `rows × cols` matrix.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TorchLayout {
    /// A 1-D tensor of `cols` values (biases; we keep them as 1 × cols).
    Vector,
    /// The transpose: PyTorch's `cols × rows` (weights: we compute x·W, PyTorch x·Wᵀ).
    Transposed,
}

/// A trainable tensor and its gradient buffer.
#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    pub value: Matrix,
    /// Accumulated gradient, same shape as `value`.
    pub d: Matrix,
    pub layout: TorchLayout,
}

/// Below this magnitude (2⁻⁶⁴ ≈ 5.4e-20) a weight is set to zero by [`flush_tiny`].
pub const TINY: f32 = 5.421_011e-20;

/// Sets every weight of `params` with |w| < [`TINY`] to zero (keeping its sign).
///
/// SAC's critics carry L2 weight decay: the weights of units whose gradient is zero (dead
/// ReLUs) decay geometrically towards zero, and once a unit's weights and bias are all below
/// about 1e-30 its pre-activation sums run in the subnormal range, where every fused
/// multiply-add takes a microcode assist. Measured on an MBRL run (batch 256, paper
/// networks): 8 ms per step at episode 10, 20 ms at episode 39 with 12 042 subnormal critic
/// weights; flushing only the subnormal ones still gave 20 ms (the tiny weights feed subnormal
/// sums). A weight below 2⁻⁶⁴ changes no output by more than 2⁻⁶⁴·|x|, far below f32's
/// resolution of any activation it is summed with, so zeroing it is, to f32 precision, no
/// change; unlike the CPU's flush-to-zero modes it is explicit arithmetic, the same on every
/// machine.
pub fn flush_tiny(params: &mut [(String, &mut Param)]) {
    for (_, p) in params.iter_mut() {
        for v in p.value.data.iter_mut() {
            *v = flushed(*v);
        }
    }
}

/// `v`, or a zero of its sign when |v| < [`TINY`] (see [`flush_tiny`]). A select, not a
/// conditional store, so that loops over it vectorise.
#[inline(always)]
pub fn flushed(v: f32) -> f32 {
    if v.abs() < TINY {
        0.0_f32.copysign(v)
    } else {
        v
    }
}

impl Param {
    pub fn new(value: Matrix, layout: TorchLayout) -> Param {
        let d = Matrix::zeros(value.rows, value.cols);
        Param { value, d, layout }
    }

    /// The shape PyTorch gives this tensor.
    pub fn torch_shape(&self) -> Vec<usize> {
        match self.layout {
            TorchLayout::Vector => vec![self.value.cols],
            TorchLayout::Transposed => vec![self.value.cols, self.value.rows],
        }
    }

    /// The values in PyTorch's layout (row-major of its shape).
    pub fn torch_data(&self) -> Vec<f32> {
        match self.layout {
            TorchLayout::Vector => self.value.data.clone(),
            TorchLayout::Transposed => self.value.transpose().data,
        }
    }

    /// Sets the values from PyTorch's layout.
    pub fn set_torch_data(&mut self, data: &[f32]) {
        assert_eq!(data.len(), self.value.data.len(), "parameter size");
        match self.layout {
            TorchLayout::Vector => self.value.data.copy_from_slice(data),
            TorchLayout::Transposed => {
                let t = Matrix::from_vec(self.value.cols, self.value.rows, data.to_vec());
                self.value = t.transpose();
            }
        }
    }
}

/// Anything with named parameters.
pub trait Module {
    /// Every parameter with its PyTorch name, in a fixed order.
    fn params(&mut self) -> Vec<(String, &mut Param)>;

    /// The parameters of [`Module::params`], in its order, without building their names
    /// (the training step's optimiser, gradient norm and Polyak averaging take them every
    /// update).
    fn param_refs(&mut self) -> Vec<&mut Param> {
        self.params().into_iter().map(|(_, p)| p).collect()
    }
}

/// Sets every gradient buffer of `module` to zero.
pub fn zero_grad(module: &mut dyn Module) {
    for p in module.param_refs() {
        p.d.data.iter_mut().for_each(|x| *x = 0.0);
    }
}

/// Uniform values in [−bound, bound) from `rng`.
fn uniform(rows: usize, cols: usize, bound: f64, rng: &mut Stream) -> Matrix {
    let data = (0..rows * cols)
        .map(|_| rng.uniform_in(-bound, bound) as f32)
        .collect();
    Matrix::from_vec(rows, cols, data)
}

/// A fully connected layer y = x·W + b (PyTorch `nn.Linear`, which stores Wᵀ).
#[derive(Debug, Clone, PartialEq)]
pub struct Linear {
    /// in × out.
    pub weight: Param,
    /// 1 × out.
    pub bias: Param,
}

impl Linear {
    /// PyTorch's default initialisation: Kaiming-uniform weights with a = √5, i.e. bound
    /// 1/√fan_in, and biases uniform in ±1/√fan_in. Weights are drawn first, in PyTorch's
    /// (out × in) order, then the biases.
    pub fn new(inputs: usize, outputs: usize, rng: &mut Stream) -> Linear {
        let bound = 1.0 / (inputs as f64).sqrt();
        let w = uniform(outputs, inputs, bound, rng).transpose();
        let b = uniform(1, outputs, bound, rng);
        Linear {
            weight: Param::new(w, TorchLayout::Transposed),
            bias: Param::new(b, TorchLayout::Vector),
        }
    }

    pub fn inputs(&self) -> usize {
        self.weight.value.rows
    }

    pub fn outputs(&self) -> usize {
        self.weight.value.cols
    }

    pub fn forward(&self, x: &Matrix) -> Matrix {
        self.forward_relu(x, false)
    }

    /// y = x·W + b, then ReLU(y) if `relu`, both applied as the product stores each element
    /// (the bits of the separate passes).
    pub fn forward_relu(&self, x: &Matrix, relu: bool) -> Matrix {
        let epi = Epilogue {
            bias: Some(&self.bias.value.data),
            relu,
            gate: None,
        };
        x.matmul_fused(&self.weight.value, epi)
    }

    /// Gradients for input `x` (the forward's input): dW += xᵀ·dy, db += Σ_rows dy;
    /// returns dx = dy·Wᵀ.
    pub fn backward(&mut self, dy: &Matrix, x: &Matrix) -> Matrix {
        self.accumulate(dy, x);
        self.input_gradient(dy, None)
    }

    /// dx = dy·Wᵀ; if `relu_input` is given, the backward of a ReLU before this layer
    /// applied as dx is stored: dx where that ReLU's input is > 0, else 0 (the bits of the
    /// separate ReLU backward).
    fn input_gradient(&self, dy: &Matrix, relu_input: Option<&Matrix>) -> Matrix {
        let epi = Epilogue {
            gate: relu_input.map(|x| {
                assert_eq!((x.rows, x.cols), (dy.rows, self.inputs()), "gate shape");
                &x.data[..]
            }),
            ..Epilogue::NONE
        };
        dy.matmul_t_fused(&self.weight.value, epi)
    }

    /// [`Linear::forward_relu`] of x = [x₁ | x₂] given as its two column blocks, without
    /// building x: x₁·W₁, then x₂·W₂ continuing each element's sum ([`Gemm::continued`]; W₁
    /// and W₂ the matching row blocks of W), then the bias and the ReLU: the bits of the
    /// product over x.
    pub fn forward_parts(&self, x1: &Matrix, x2: &Matrix, relu: bool) -> Matrix {
        let (m, k1, n) = (x1.rows, x1.cols, self.outputs());
        assert_eq!(x2.rows, m, "parts' rows");
        assert_eq!(k1 + x2.cols, self.inputs(), "parts' widths");
        let (w1, w2) = self.weight.value.data.split_at(k1 * n);
        let mut y = Matrix::filled(m, n, |c| {
            let g = Gemm::nn(m, k1, n);
            g.run_into(Kernel::best(), threads(), &x1.data, w1, c, Epilogue::NONE)
        });
        let epi = Epilogue {
            bias: Some(&self.bias.value.data),
            relu,
            gate: None,
        };
        Gemm::nn(m, x2.cols, n)
            .continued()
            .run_fused(&x2.data, w2, &mut y.data, epi);
        y
    }

    /// The backward of [`Linear::forward_parts`] whose parts are ReLU outputs (a ReLU before
    /// this layer, folded into the products that made them): with `params`, dW₁ += x₁ᵀ·dy,
    /// dW₂ += x₂ᵀ·dy (the row blocks of dW) and db += Σ_rows dy; for each part asked for in
    /// `inputs`, its gradient dy·Wᵢᵀ where the part is > 0, else 0 (the ReLU's backward;
    /// relu(v) > 0 iff v > 0). The bits of the backward over x = [x₁ | x₂].
    pub fn backward_parts(
        &mut self,
        dy: &Matrix,
        (x1, x2): (&Matrix, &Matrix),
        params: Option<Store>,
        inputs: (bool, bool),
    ) -> (Option<Matrix>, Option<Matrix>) {
        let (k1, n) = (x1.cols, self.outputs());
        if let Some(store) = params {
            let (d1, d2) = self.weight.d.data.split_at_mut(k1 * n);
            weight_gradient(d1, x1, dy, store);
            weight_gradient(d2, x2, dy, store);
            bias_gradient(&mut self.bias.d.data, dy, store);
        }
        let (w1, w2) = self.weight.value.data.split_at(k1 * n);
        let part = |x: &Matrix, w: &[f32]| {
            assert_eq!(x.rows, dy.rows, "gate shape");
            let epi = Epilogue {
                gate: Some(&x.data),
                ..Epilogue::NONE
            };
            let g = Gemm::nt(dy.rows, n, x.cols);
            Matrix::filled(dy.rows, x.cols, |c| {
                g.run_into(Kernel::best(), threads(), &dy.data, w, c, epi)
            })
        };
        (
            inputs.0.then(|| part(x1, w1)),
            inputs.1.then(|| part(x2, w2)),
        )
    }

    /// Only the parameter gradients (dW += xᵀ·dy, db += Σ_rows dy), for a first layer whose
    /// input gradient nobody needs.
    pub fn accumulate(&mut self, dy: &Matrix, x: &Matrix) {
        self.param_gradients(dy, x, Store::Add);
    }

    /// The parameter gradients xᵀ·dy and Σ_rows dy, stored as `store` says.
    pub fn param_gradients(&mut self, dy: &Matrix, x: &Matrix, store: Store) {
        assert_eq!(self.weight.d.rows, x.cols, "input width");
        weight_gradient(&mut self.weight.d.data, x, dy, store);
        bias_gradient(&mut self.bias.d.data, dy, store);
    }
}

/// `d` (x.cols × dy.cols, row-major) += or = 0 + xᵀ·dy. Set: the product stored straight into
/// `d` with +0 added to each element as it is stored (a bias of zeros: the bits of 0 + g);
/// Rows: the same, split over blocks of rows (continued sums; the +0 on the last block).
fn weight_gradient(d: &mut [f32], x: &Matrix, dy: &Matrix, store: Store) {
    assert_eq!(x.rows, dy.rows, "one gradient row an input row");
    let Some((first, last)) = store.sum_ends() else {
        crate::tensor::wide::add_assign(d, &x.t_matmul(dy).data);
        return;
    };
    let zeros = vec![0.0f32; if last { dy.cols } else { 0 }];
    let epi = Epilogue {
        bias: last.then_some(&zeros[..]),
        ..Epilogue::NONE
    };
    let g = Gemm::tn(x.cols, x.rows, dy.cols);
    let g = if first { g } else { g.continued() };
    g.run_threads_with(Kernel::best(), threads(), &x.data, &dy.data, d, epi);
}

/// `d` += or = 0 + Σ_rows dy. Set: the column sums written into `d` (a sum from +0 by
/// additions is never −0, so it is its own 0 + g); Rows: a later block's rows go on adding
/// to the sums d holds, top to bottom as over the whole batch.
fn bias_gradient(d: &mut [f32], dy: &Matrix, store: Store) {
    match store.sum_ends() {
        None => crate::tensor::wide::add_assign(d, &dy.column_sums()),
        Some((true, _)) => crate::tensor::wide::column_sums_to(&dy.data, dy.cols, d),
        Some((false, _)) => crate::tensor::wide::column_sums_on(&dy.data, dy.cols, d),
    }
}

/// max(v, 0) with NaN and −0 mapped to +0 (the products' fused ReLU gives the same bits).
fn relu(v: f32) -> f32 {
    if v > 0.0 {
        v
    } else {
        0.0
    }
}

/// Elementwise activations.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    Relu,
    Tanh,
    Softplus,
}

impl Activation {
    pub fn apply(self, x: &Matrix) -> Matrix {
        match self {
            Activation::Relu => x.map(relu),
            Activation::Tanh => x.map(libm::tanhf),
            Activation::Softplus => x.map(softplus),
        }
    }

    /// d_input from d_output, the input `x` and the output `y`.
    pub fn backward(self, dy: &Matrix, x: &Matrix, y: &Matrix) -> Matrix {
        let mut d = dy.clone();
        self.backward_in_place(&mut d, x, y);
        d
    }

    /// [`Activation::backward`] overwriting d_output with d_input (no new matrix).
    pub fn backward_in_place(self, d: &mut Matrix, x: &Matrix, y: &Matrix) {
        /// `d = g(d, v)` elementwise, `g` inlined into the loop.
        fn each(d: &mut Matrix, by: &Matrix, g: impl Fn(f32, f32) -> f32) {
            assert_eq!((d.rows, d.cols), (by.rows, by.cols), "activation shapes");
            for (d, &v) in d.data.iter_mut().zip(&by.data) {
                *d = g(*d, v);
            }
        }
        match self {
            Activation::Relu => {
                assert_eq!((d.rows, d.cols), (x.rows, x.cols), "activation shapes");
                crate::tensor::wide::relu_backward(&mut d.data, &x.data)
            }
            Activation::Tanh => each(d, y, |d, t| d * (1.0 - t * t)),
            Activation::Softplus => each(d, x, |d, v| d * softplus_grad(v)),
        }
    }
}

/// One layer of a [`Sequential`].
#[derive(Debug, Clone, PartialEq)]
pub enum Layer {
    Linear(Linear),
    Act(Activation),
    /// Dropout with drop probability p: in training, each element is zeroed with probability
    /// p (mask from the caller's rng stream) and the rest scaled by 1/(1 − p); off in
    /// evaluation.
    Dropout(f32),
}

/// What one layer keeps for its backward pass. Activations are shared between the layer
/// that produced them and the one that reads them (`Arc`), not copied.
#[derive(Debug, Clone)]
pub enum Cache {
    /// The layer's input.
    Linear(Arc<Matrix>),
    /// Input and output.
    Act(Arc<Matrix>, Arc<Matrix>),
    /// The mask times 1/(1 − p), or `None` in evaluation.
    Dropout(Option<Matrix>),
}

/// How a backward pass stores the parameter gradients it computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Store {
    /// d += g: passes add up in the buffers (zeroed by [`zero_grad`] before the first).
    Add,
    /// d = 0 + g, whatever d held: the bits of [`zero_grad`] then [`Store::Add`] (0 + g is g
    /// but for g = −0, which becomes +0), without writing the buffers twice or making g in a
    /// matrix of its own first.
    Set,
    /// One block of a batch's rows, the blocks run in order, whose gradient over the whole
    /// batch is [`Store::Set`]: the first block starts each sum (from +0), the others go on
    /// from the sums d holds (a weight gradient's sum over rows is k-ordered, and a later k
    /// block continues it: [`Gemm::continued`]), and the last adds the +0. The blocks' sums
    /// are the whole batch's, step for step, so the bits are Set's over all the rows at once.
    Rows { first: bool, last: bool },
}

impl Store {
    /// (starts the sums, ends them) for Set and Rows; `None` for Add.
    fn sum_ends(self) -> Option<(bool, bool)> {
        match self {
            Store::Add => None,
            Store::Set => Some((true, true)),
            Store::Rows { first, last } => Some((first, last)),
        }
    }
}

/// Which gradients a backward pass computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Grads {
    /// Parameter gradients and the input gradient.
    All,
    /// Parameter gradients only.
    Params,
    /// The input gradient only.
    Input,
}

/// Training (dropout on, masks from the stream) or evaluation.
pub enum Mode<'a> {
    Train(&'a mut Stream),
    Eval,
}

/// Layers applied in order; parameters named like PyTorch's `nn.Sequential` (`<index>.weight`).
#[derive(Debug, Clone, PartialEq)]
pub struct Sequential {
    pub layers: Vec<Layer>,
}

impl Sequential {
    /// An MLP through `widths` (input first): Linear layers with `act` between them, and after
    /// the last one too if `act_last`.
    pub fn mlp(widths: &[usize], act: Activation, act_last: bool, rng: &mut Stream) -> Sequential {
        assert!(
            widths.len() >= 2,
            "an MLP needs an input and an output width"
        );
        let mut layers = Vec::new();
        for (i, w) in widths.windows(2).enumerate() {
            layers.push(Layer::Linear(Linear::new(w[0], w[1], rng)));
            if i + 2 < widths.len() || act_last {
                layers.push(Layer::Act(act));
            }
        }
        Sequential { layers }
    }

    pub fn forward(&self, x: &Matrix, mode: &mut Mode) -> (Matrix, Vec<Cache>) {
        let (out, caches) = self.forward_rc(Arc::new(x.clone()), mode);
        let out = Arc::try_unwrap(out).unwrap_or_else(|shared| (*shared).clone());
        (out, caches)
    }

    /// [`Sequential::forward`] on a shared input, returning a shared output: the first layer's
    /// cache keeps `x` itself and a last activation's cache its output itself, where
    /// `forward` copies them (a 4096 × 256 activation is 4 MB).
    pub fn forward_rc(&self, x: Arc<Matrix>, mode: &mut Mode) -> (Arc<Matrix>, Vec<Cache>) {
        self.forward_layers(0, x, mode, false)
    }

    /// [`Sequential::forward_rc`] of the layers from `from` on (their caches, in order), with
    /// a ReLU folded into the last layer's product if `relu_out` (it must be a Linear): the
    /// output is then ReLU'd, and the caches are those of the layers without that ReLU.
    pub fn forward_layers(
        &self,
        from: usize,
        x: Arc<Matrix>,
        mode: &mut Mode,
        relu_out: bool,
    ) -> (Arc<Matrix>, Vec<Cache>) {
        let last = self.layers.len() - 1;
        assert!(
            !relu_out || matches!(self.layers[last], Layer::Linear(_)),
            "a ReLU folds into a Linear"
        );
        let mut caches = Vec::with_capacity(self.layers.len() - from);
        let mut h = x;
        let mut fused_relu = false;
        for (i, layer) in self.layers.iter().enumerate().skip(from) {
            if fused_relu {
                // This ReLU ran in the previous Linear's product. Its backward needs only
                // where the input was > 0, which is where the output is > 0 (relu(x) > 0 iff
                // x > 0, NaN included), so the output stands in for the input.
                fused_relu = false;
                caches.push(Cache::Act(h.clone(), h.clone()));
                continue;
            }
            let (out, cache) = match layer {
                Layer::Linear(l) => {
                    fused_relu =
                        matches!(self.layers.get(i + 1), Some(Layer::Act(Activation::Relu)));
                    let relu = fused_relu || (relu_out && i == last);
                    (Arc::new(l.forward_relu(&h, relu)), Cache::Linear(h))
                }
                Layer::Act(Activation::Relu) if Arc::get_mut(&mut h).is_some() => {
                    // An input nothing else holds is overwritten by its ReLU; the output
                    // stands in for the input in the cache, as for a fused ReLU above.
                    let x = Arc::get_mut(&mut h).expect("checked in the guard");
                    crate::tensor::wide::relu_in_place(&mut x.data);
                    (h.clone(), Cache::Act(h.clone(), h))
                }
                Layer::Act(a) => {
                    let y = Arc::new(a.apply(&h));
                    (y.clone(), Cache::Act(h, y))
                }
                Layer::Dropout(p) => match mode {
                    Mode::Eval => (h, Cache::Dropout(None)),
                    Mode::Train(rng) => {
                        let keep = 1.0 / (1.0 - p);
                        let mask = Matrix::from_vec(
                            h.rows,
                            h.cols,
                            (0..h.data.len())
                                .map(|_| if rng.uniform() < *p as f64 { 0.0 } else { keep })
                                .collect(),
                        );
                        (
                            Arc::new(h.zip(&mask, |v, m| v * m)),
                            Cache::Dropout(Some(mask)),
                        )
                    }
                },
            };
            caches.push(cache);
            h = out;
        }
        (h, caches)
    }

    /// Backward pass: adds every parameter gradient and returns d_input.
    pub fn backward(&mut self, dy: &Matrix, caches: &[Cache]) -> Matrix {
        self.backward_with(dy, caches, Grads::All)
            .expect("the input gradient was asked for")
    }

    /// Backward pass that computes only what `want` asks for: parameter gradients and the
    /// input gradient ([`Grads::All`]), only the parameter gradients (the first layer's input
    /// gradient is skipped; returns `None`), or only the input gradient (no parameter gradient
    /// is touched — e.g. a critic's action gradient for the actor's update).
    pub fn backward_with(&mut self, dy: &Matrix, caches: &[Cache], want: Grads) -> Option<Matrix> {
        self.backward_layers(0, dy, caches, want, Store::Add)
    }

    /// [`Sequential::backward_with`] of the layers from `from` on, with their `caches` (from
    /// [`Sequential::forward_layers`] with the same `from`), storing the parameter gradients
    /// as `store` says: returns the gradient at the input of layer `from` (`None` only for
    /// [`Grads::Params`] from layer 0).
    pub fn backward_layers(
        &mut self,
        from: usize,
        dy: &Matrix,
        caches: &[Cache],
        want: Grads,
        store: Store,
    ) -> Option<Matrix> {
        assert_eq!(caches.len(), self.layers.len() - from, "one cache a layer");
        let layers = &mut self.layers[from..];
        // The gradient flowing down: `dy` itself until the first layer makes a new one (no copy
        // of `dy`).
        let mut owned: Option<Matrix> = None;
        // A ReLU right below a Linear runs its backward in that layer's dx product (its
        // input, the gate, is in its cache); element-wise layers otherwise overwrite a
        // gradient this pass owns instead of making a new one.
        let relu_below = |i: usize| match i.checked_sub(1).map(|b| (&layers[b], &caches[b])) {
            Some((Layer::Act(Activation::Relu), Cache::Act(x, _))) => Some(x.clone()),
            _ => None,
        };
        let gates: Vec<Option<Arc<Matrix>>> = (0..layers.len()).map(relu_below).collect();
        let mut done_below = false;
        for (i, (layer, cache)) in layers.iter_mut().zip(caches).enumerate().rev() {
            if std::mem::take(&mut done_below) {
                continue;
            }
            let next = match (layer, cache) {
                (Layer::Linear(l), Cache::Linear(x)) => {
                    let d = owned.as_ref().unwrap_or(dy);
                    let gate = gates[i].as_deref();
                    done_below = gate.is_some();
                    if want != Grads::Input {
                        l.param_gradients(d, x, store);
                    }
                    if want == Grads::Params && i + from == 0 {
                        return None;
                    }
                    l.input_gradient(d, gate)
                }
                (Layer::Act(a), Cache::Act(x, y)) => match owned.take() {
                    Some(mut d) => {
                        a.backward_in_place(&mut d, x, y);
                        d
                    }
                    None => a.backward(dy, x, y),
                },
                (Layer::Dropout(_), Cache::Dropout(mask)) => match mask {
                    Some(m) => {
                        let mut d = owned.take().unwrap_or_else(|| dy.clone());
                        for (g, m) in d.data.iter_mut().zip(&m.data) {
                            *g *= m;
                        }
                        d
                    }
                    None => continue,
                },
                _ => panic!("cache does not belong to this layer"),
            };
            owned = Some(next);
        }
        Some(owned.unwrap_or_else(|| dy.clone()))
    }

    pub fn outputs(&self) -> usize {
        self.layers
            .iter()
            .rev()
            .find_map(|l| match l {
                Layer::Linear(l) => Some(l.outputs()),
                _ => None,
            })
            .expect("a Sequential has a Linear layer")
    }
}

impl Module for Sequential {
    fn params(&mut self) -> Vec<(String, &mut Param)> {
        let mut out = Vec::new();
        for (i, layer) in self.layers.iter_mut().enumerate() {
            if let Layer::Linear(l) = layer {
                out.push((format!("{i}.weight"), &mut l.weight));
                out.push((format!("{i}.bias"), &mut l.bias));
            }
        }
        out
    }

    fn param_refs(&mut self) -> Vec<&mut Param> {
        let mut out = Vec::new();
        for layer in &mut self.layers {
            if let Layer::Linear(l) = layer {
                out.push(&mut l.weight);
                out.push(&mut l.bias);
            }
        }
        out
    }
}

/// Prefixes every parameter name of `module` with `prefix.`.
pub fn prefixed<'a>(
    prefix: &str,
    params: Vec<(String, &'a mut Param)>,
) -> Vec<(String, &'a mut Param)> {
    params
        .into_iter()
        .map(|(n, p)| (format!("{prefix}.{n}"), p))
        .collect()
}

/// Mean squared error over every element (paper eq. 5) and its gradient 2(y − t)/N.
/// The sum runs in f64, row-major.
pub fn mse(y: &Matrix, target: &Matrix) -> (f64, Matrix) {
    assert_eq!((y.rows, y.cols), (target.rows, target.cols), "mse shapes");
    let n = y.data.len() as f64;
    let mut sum = 0.0f64;
    for (a, b) in y.data.iter().zip(&target.data) {
        let e = (*a - *b) as f64;
        sum += e * e;
    }
    let scale = (2.0 / n) as f32;
    (sum / n, y.zip(target, |a, b| scale * (a - b)))
}

#[cfg(test)]
pub(crate) mod check;
#[cfg(test)]
mod lstm_oracle;
#[cfg(test)]
mod tests;
