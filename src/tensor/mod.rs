//! f32 matrices, row-major and batch-first, with products in a fixed summation order
//! ([`gemm`]) and the few reductions a network needs. Transcendental functions go through
//! `libm`, so results do not depend on the platform's maths library.

pub mod flops;
pub mod gemm;
pub mod lanes;
pub mod pool;
#[cfg(target_arch = "x86_64")]
pub(crate) mod simd;
pub mod wide;

use std::mem::MaybeUninit;

use gemm::{Epilogue, Gemm, Kernel};
use pool::threads;

/// A row-major matrix: `rows` samples (batch) × `cols` features.
#[derive(Debug, Clone, PartialEq)]
pub struct Matrix {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f32>,
}

impl Matrix {
    pub fn zeros(rows: usize, cols: usize) -> Matrix {
        Matrix {
            rows,
            cols,
            data: vec![0.0; rows * cols],
        }
    }

    pub fn from_vec(rows: usize, cols: usize, data: Vec<f32>) -> Matrix {
        assert_eq!(data.len(), rows * cols, "matrix data length");
        Matrix { rows, cols, data }
    }

    pub fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }

    pub fn row_mut(&mut self, i: usize) -> &mut [f32] {
        &mut self.data[i * self.cols..(i + 1) * self.cols]
    }

    /// The rows in `range`: the matrix itself when that is all of them, else a copy.
    pub fn row_block(&self, range: std::ops::Range<usize>) -> std::borrow::Cow<'_, Matrix> {
        if range == (0..self.rows) {
            return std::borrow::Cow::Borrowed(self);
        }
        let data = self.data[range.start * self.cols..range.end * self.cols].to_vec();
        std::borrow::Cow::Owned(Matrix::from_vec(range.len(), self.cols, data))
    }

    /// A new rows × cols matrix whose every element `fill` writes (a product's output),
    /// without zeroing it first.
    pub(crate) fn filled(
        rows: usize,
        cols: usize,
        fill: impl FnOnce(&mut [MaybeUninit<f32>]),
    ) -> Matrix {
        let len = rows * cols;
        let mut data = Vec::with_capacity(len);
        fill(&mut data.spare_capacity_mut()[..len]);
        // SAFETY: `fill` is a product, which writes each of its m·n = len outputs
        // ([`Gemm::run_into`]); had it panicked, the vector would still be empty.
        unsafe { data.set_len(len) };
        Matrix { rows, cols, data }
    }

    /// `self · other`.
    pub fn matmul(&self, other: &Matrix) -> Matrix {
        self.matmul_fused(other, Epilogue::NONE)
    }

    /// `self · other` with `epi` (bias, ReLU) applied as each element is stored: the bits of
    /// [`Matrix::matmul`], [`Matrix::add_row`] and a ReLU in turn, in one pass.
    pub fn matmul_fused(&self, other: &Matrix, epi: Epilogue) -> Matrix {
        assert_eq!(self.cols, other.rows, "matmul shapes");
        let g = Gemm::nn(self.rows, self.cols, other.cols);
        Matrix::filled(self.rows, other.cols, |c| {
            g.run_into(Kernel::best(), threads(), &self.data, &other.data, c, epi)
        })
    }

    /// `selfᵀ · other`.
    pub fn t_matmul(&self, other: &Matrix) -> Matrix {
        assert_eq!(self.rows, other.rows, "t_matmul shapes");
        let g = Gemm::tn(self.cols, self.rows, other.cols);
        Matrix::filled(self.cols, other.cols, |c| {
            g.run_into(
                Kernel::best(),
                threads(),
                &self.data,
                &other.data,
                c,
                Epilogue::NONE,
            )
        })
    }

    /// `self · otherᵀ`.
    pub fn matmul_t(&self, other: &Matrix) -> Matrix {
        self.matmul_t_fused(other, Epilogue::NONE)
    }

    /// `self · otherᵀ` with `epi` applied as each element is stored.
    pub fn matmul_t_fused(&self, other: &Matrix, epi: Epilogue) -> Matrix {
        assert_eq!(self.cols, other.cols, "matmul_t shapes");
        let g = Gemm::nt(self.rows, self.cols, other.rows);
        Matrix::filled(self.rows, other.rows, |c| {
            g.run_into(Kernel::best(), threads(), &self.data, &other.data, c, epi)
        })
    }

    /// Adds `bias` (one value per column) to every row.
    pub fn add_row(&mut self, bias: &[f32]) {
        assert_eq!(bias.len(), self.cols, "bias length");
        for row in self.data.chunks_exact_mut(self.cols) {
            for (x, b) in row.iter_mut().zip(bias) {
                *x += b;
            }
        }
    }

    /// Column sums, rows added top to bottom (the gradient of a bias).
    pub fn column_sums(&self) -> Vec<f32> {
        wide::column_sums(&self.data, self.cols)
    }

    /// Elementwise map.
    pub fn map(&self, f: impl Fn(f32) -> f32) -> Matrix {
        Matrix {
            rows: self.rows,
            cols: self.cols,
            data: self.data.iter().map(|&x| f(x)).collect(),
        }
    }

    /// Elementwise combination of two matrices of one shape.
    pub fn zip(&self, other: &Matrix, f: impl Fn(f32, f32) -> f32) -> Matrix {
        assert_eq!(
            (self.rows, self.cols),
            (other.rows, other.cols),
            "zip shapes"
        );
        Matrix {
            rows: self.rows,
            cols: self.cols,
            data: self
                .data
                .iter()
                .zip(&other.data)
                .map(|(&a, &b)| f(a, b))
                .collect(),
        }
    }

    /// `self += other`, elementwise.
    pub fn add_assign(&mut self, other: &Matrix) {
        assert_eq!(
            (self.rows, self.cols),
            (other.rows, other.cols),
            "add shapes"
        );
        wide::add_assign(&mut self.data, &other.data);
    }

    /// Columns `[self | other]` side by side.
    pub fn hcat(&self, other: &Matrix) -> Matrix {
        assert_eq!(self.rows, other.rows, "hcat rows");
        let cols = self.cols + other.cols;
        let mut data = Vec::with_capacity(self.rows * cols);
        for i in 0..self.rows {
            data.extend_from_slice(self.row(i));
            data.extend_from_slice(other.row(i));
        }
        Matrix::from_vec(self.rows, cols, data)
    }

    /// Columns `from..to`.
    pub fn columns(&self, from: usize, to: usize) -> Matrix {
        assert!(from <= to && to <= self.cols, "column range");
        let mut data = Vec::with_capacity(self.rows * (to - from));
        for i in 0..self.rows {
            data.extend_from_slice(&self.row(i)[from..to]);
        }
        Matrix::from_vec(self.rows, to - from, data)
    }

    /// The transpose.
    pub fn transpose(&self) -> Matrix {
        let mut out = Matrix::zeros(self.cols, self.rows);
        for i in 0..self.rows {
            for j in 0..self.cols {
                out.data[j * self.rows + i] = self.data[i * self.cols + j];
            }
        }
        out
    }
}

/// Keeps the NN core's large buffers in the process instead of returning them to the kernel
/// after every use. The layers allocate their activations and gradients per update (several MB
/// each at batch 4096); with glibc's defaults each comes from a fresh mapping or a re-grown
/// heap, and `softq bench sac` counted 7136 minor page faults per update at batch 4096 (the
/// kernel zeroing 28 MB of pages, about 6 % of the update). With buffers up to 32 MB served
/// from the heap and the heap never trimmed below 1 GiB of free space it counted 64. Only
/// where memory comes from changes, never a value. Call it first thing in `main` (the CLI and
/// the benches do).
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        extern "C" {
            fn mallopt(param: i32, value: i32) -> i32;
        }
        const M_TRIM_THRESHOLD: i32 = -1;
        const M_MMAP_THRESHOLD: i32 = -3;
        // SAFETY: mallopt only sets glibc allocator parameters; the binaries call this first,
        // before any thread starts, as glibc's manual asks.
        unsafe {
            mallopt(M_MMAP_THRESHOLD, 32 << 20);
            mallopt(M_TRIM_THRESHOLD, 1 << 30);
        }
    }
}

/// Logistic sigmoid 1/(1 + e^−x).
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + libm::expf(-x))
}

/// PyTorch's softplus (β = 1, threshold 20): ln(1 + eˣ), or x above 20.
pub fn softplus(x: f32) -> f32 {
    if x > 20.0 {
        x
    } else {
        libm::log1pf(libm::expf(x))
    }
}

/// Derivative of [`softplus`]: the sigmoid (1 above the threshold).
pub fn softplus_grad(x: f32) -> f32 {
    if x > 20.0 {
        1.0
    } else {
        sigmoid(x)
    }
}
