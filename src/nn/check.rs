//! Finite-difference gradient checks for the tests: a scalar loss L = Σ w·y with fixed random
//! weights w (summed in f64), central differences on chosen entries, compared with the
//! analytic gradient.

use super::Module;
use crate::rng::Stream;
use crate::tensor::Matrix;

/// Fixed weights for a weighted-sum loss over `n` outputs.
pub fn weights(n: usize, seed: u64) -> Vec<f64> {
    let mut rng = Stream::new(seed, "test-loss-weights");
    (0..n).map(|_| rng.uniform_in(-1.0, 1.0)).collect()
}

/// Σ w·y in f64.
pub fn weighted(y: &Matrix, w: &[f64]) -> f64 {
    y.data.iter().zip(w).map(|(&a, b)| a as f64 * b).sum()
}

/// dL/dy of [`weighted`].
pub fn weighted_grad(y: &Matrix, w: &[f64]) -> Matrix {
    Matrix::from_vec(
        y.rows,
        y.cols,
        w[..y.data.len()].iter().map(|&v| v as f32).collect(),
    )
}

/// Asserts that an analytic gradient matches a central difference.
pub fn close(analytic: f32, fd: f64, what: &str) {
    let a = analytic as f64;
    let tol = 2e-3 + 3e-2 * a.abs().max(fd.abs());
    assert!(
        (a - fd).abs() <= tol,
        "{what}: analytic {a}, finite difference {fd}"
    );
}

/// Entries of a tensor of `len` values to probe: up to `count`, spread over it.
fn probes(len: usize, count: usize) -> Vec<usize> {
    let n = count.min(len);
    (0..n).map(|j| (j * len + len / (2 * n)) / n).collect()
}

/// Central difference of `loss` in one entry of `values`, with step h (the step actually
/// taken in f32 divides).
fn central(values: &mut [f32], e: usize, h: f32, loss: &mut dyn FnMut(&[f32]) -> f64) -> f64 {
    let v = values[e];
    values[e] = v + h;
    let up = values[e];
    let lp = loss(values);
    values[e] = v - h;
    let down = values[e];
    let lm = loss(values);
    values[e] = v;
    (lp - lm) / (up as f64 - down as f64)
}

/// Checks every parameter of `with_grads` (whose `d` buffers hold the analytic gradient of
/// `loss`) at up to `count` entries each.
pub fn check_params<M: Module + Clone>(
    with_grads: &mut M,
    loss: &dyn Fn(&M) -> f64,
    h: f32,
    count: usize,
) {
    let grads: Vec<(String, Vec<f32>)> = with_grads
        .params()
        .into_iter()
        .map(|(n, p)| (n, p.d.data.clone()))
        .collect();
    for (pi, (name, grad)) in grads.iter().enumerate() {
        for e in probes(grad.len(), count) {
            let mut probe = with_grads.clone();
            let mut values = probe.params()[pi].1.value.data.clone();
            let fd = central(&mut values, e, h, &mut |vals| {
                let mut m = with_grads.clone();
                m.params()[pi].1.value.data.copy_from_slice(vals);
                loss(&m)
            });
            close(grad[e], fd, &format!("{name}[{e}]"));
            probe.params()[pi].1.value.data.copy_from_slice(&values);
        }
    }
}

/// Checks the analytic input gradient `grad` of `loss` at `x`.
pub fn check_input(x: &Matrix, grad: &Matrix, loss: &dyn Fn(&Matrix) -> f64, h: f32, what: &str) {
    for e in probes(x.data.len(), 12) {
        let mut values = x.data.clone();
        let fd = central(&mut values, e, h, &mut |vals| {
            loss(&Matrix::from_vec(x.rows, x.cols, vals.to_vec()))
        });
        close(grad.data[e], fd, &format!("{what}[{e}]"));
    }
}
