//! One LSTM layer over a whole training window, from the zero state, as a single graph node on
//! the CPU, with its backward written out (backpropagation through time).
//!
//! Why: stepping candle_nn's LSTM through a 10-step window makes ~15 graph nodes per step and
//! layer, and candle's backprop adds every step's weight gradient into a fresh zero tensor (two
//! weight-sized passes per step and matrix, the transposed ones strided). Here the input
//! projection of every step is one matmul outside (so candle differentiates it once), and the
//! recurrence is this node: its weight gradient is one product over all steps. PyTorch's gate
//! order (input, forget, cell, output) and layout (`weight_hh` `[4 hidden, hidden]`).

use std::sync::Mutex;

use candle_core::backend::BackendStorage as _;
use candle_core::{CpuStorage, CustomOp2, DType, Layout, Result, Shape, Tensor};
use faer::{MatMut, MatRef};
use rayon::prelude::*;

use super::cpu_buffers::{CpuFloat, contiguous, lock_slot, matrix, matrix_mut, product, with_slices};

/// The recurrence of one layer: `proj` `[batch, steps, 4 hidden]` (the input projection plus both
/// biases) and `w_hh` `[4 hidden, hidden]` → the hidden states `[batch, steps, hidden]`. The
/// forward pass keeps its tape here for the backward one (each call makes its own op).
#[derive(Default)]
struct LstmRecurrence {
    tape: Mutex<Option<AnyTape>>,
}

/// A tape of either precision.
enum AnyTape {
    F32(Tape<f32>),
    F64(Tape<f64>),
}

/// The sizes of one call.
#[derive(Clone, Copy, Debug)]
struct Sizes {
    batch: usize,
    steps: usize,
    hidden: usize,
}

impl Sizes {
    fn of(proj: &Shape, w_hh: &Shape) -> Result<Self> {
        let (batch, steps, gates) = proj.dims3()?;
        let (rows, hidden) = w_hh.dims2()?;
        if rows != 4 * hidden || gates != rows {
            candle_core::bail!("an LSTM recurrence of {gates} gates with a {rows}x{hidden} weight")
        }
        if batch == 0 || steps == 0 || hidden == 0 {
            candle_core::bail!("an LSTM recurrence over {batch} windows of {steps} steps and {hidden} units")
        }
        Ok(Self { batch, steps, hidden })
    }
}

/// What the forward pass leaves for the backward one, batch-major (`[batch, steps, ...]`, as
/// candle holds the input and the output), so that each thread's rows of the batch are one
/// contiguous block: the rows never meet in the recurrence, so each thread runs every step of
/// its own.
struct Tape<T> {
    /// The gates after their nonlinearities, `[batch, steps, 4 hidden]`.
    gates: Vec<T>,
    /// Cell states.
    cells: Vec<T>,
    /// `tanh` of the cell states.
    tanh_cells: Vec<T>,
    /// Hidden states.
    hidden: Vec<T>,
}

fn sigmoid<T: nalgebra::RealField>(x: T) -> T {
    T::one() / (T::one() + (-x).exp())
}

/// `tanh x = 1 - 2 / (e^2x + 1)`, one `exp`: libm's `tanhf` (an `expm1f` inside) was two thirds
/// of the recurrence's time. Its error is a few units of the last place of 1, which is what the
/// gates' sums carry anyway.
fn tanh<T: nalgebra::RealField + Copy>(x: T) -> T {
    let two = T::one() + T::one();
    T::one() - two / ((two * x).exp() + T::one())
}

/// Rows of the batch per thread ([`Sizes::of`] refuses empty sizes, so no chunk is empty).
fn rows_per_thread(s: Sizes) -> usize {
    s.batch.div_ceil(rayon::current_num_threads()).max(1)
}

/// Step `t` of `rows` rows of a batch-major `[rows, steps, width]` buffer, as a `rows x width`
/// matrix.
fn at_step<T>(data: &[T], rows: usize, s: Sizes, width: usize, t: usize) -> MatRef<'_, T> {
    MatRef::from_row_major_slice_with_stride(&data[t * width..], rows, width, s.steps * width)
}

/// [`at_step`], writable. As the transpose of a column-major view: faer 0.24.4's
/// `from_row_major_slice_with_stride_mut` makes a column-major view with a row-major view's
/// bounds check (unit row stride), which wrote past the buffer (faer-rs pull request #267, open).
fn at_step_mut<T>(data: &mut [T], rows: usize, s: Sizes, width: usize, t: usize) -> MatMut<'_, T> {
    MatMut::from_column_major_slice_with_stride_mut(&mut data[t * width..], width, rows, s.steps * width)
        .transpose_mut()
}

fn run_forward<T: CpuFloat + nalgebra::RealField>(proj: &[T], w_hh: &[T], s: Sizes) -> Tape<T> {
    let (h, g) = (s.hidden, 4 * s.hidden);
    let zeros = || vec![T::zero(); s.batch * s.steps * h];
    let mut tape = Tape { gates: proj.to_vec(), cells: zeros(), tanh_cells: zeros(), hidden: zeros() };
    let rows = rows_per_thread(s);
    let Tape { gates, cells, tanh_cells, hidden } = &mut tape;
    let chunks = gates.par_chunks_mut(rows * s.steps * g).zip(cells.par_chunks_mut(rows * s.steps * h));
    let chunks =
        chunks.zip(tanh_cells.par_chunks_mut(rows * s.steps * h)).zip(hidden.par_chunks_mut(rows * s.steps * h));
    chunks.for_each(|(((gates, cells), tanh_cells), hidden)| {
        let n_rows = cells.len() / (s.steps * h);
        for t in 0..s.steps {
            if t > 0 {
                // gates_t [rows, g] += h_{t-1} [rows, h] x w_hh^T [h, g].
                let previous = at_step(hidden, n_rows, s, h, t - 1);
                product(at_step_mut(gates, n_rows, s, g, t), true, previous, matrix(w_hh, g, h).transpose());
            }
            for n in 0..n_rows {
                let row = &mut gates[(n * s.steps + t) * g..][..g];
                let at = (n * s.steps + t) * h;
                for j in 0..h {
                    let (i, f, c, o) =
                        (sigmoid(row[j]), sigmoid(row[h + j]), tanh(row[2 * h + j]), sigmoid(row[3 * h + j]));
                    (row[j], row[h + j], row[2 * h + j], row[3 * h + j]) = (i, f, c, o);
                    let previous = if t > 0 { cells[at - h + j] } else { T::zero() };
                    let cell = f * previous + i * c;
                    cells[at + j] = cell;
                    tanh_cells[at + j] = tanh(cell);
                    hidden[at + j] = o * tanh_cells[at + j];
                }
            }
        }
    });
    tape
}

/// The gradients of `proj` (`[batch, steps, 4 hidden]`) and `w_hh` given the hidden states',
/// `grad` `[batch, steps, hidden]`, from the forward pass's `tape`.
fn run_backward<T: CpuFloat + nalgebra::RealField>(
    tape: &Tape<T>,
    w_hh: &[T],
    grad: &[T],
    s: Sizes,
) -> (Vec<T>, Vec<T>) {
    let (h, g) = (s.hidden, 4 * s.hidden);
    let one = T::one();
    let rows = rows_per_thread(s);
    let mut d_gates = vec![T::zero(); s.batch * s.steps * g];
    let dw_hh = d_gates
        .par_chunks_mut(rows * s.steps * g)
        .enumerate()
        .map(|(k, d_gates)| {
            let n_rows = d_gates.len() / (s.steps * g);
            let first = k * rows * s.steps;
            let (state, gates) = (first * h..(first + n_rows * s.steps) * h, first * g..(first + n_rows * s.steps) * g);
            let (grad, cells, tanh_cells) =
                (&grad[state.clone()], &tape.cells[state.clone()], &tape.tanh_cells[state.clone()]);
            let (gate_values, hidden) = (&tape.gates[gates], &tape.hidden[state]);
            let mut dh_next = vec![T::zero(); n_rows * h];
            let mut dc_next = vec![T::zero(); n_rows * h];
            for t in (0..s.steps).rev() {
                for n in 0..n_rows {
                    let row = &gate_values[(n * s.steps + t) * g..][..g];
                    let d_row = &mut d_gates[(n * s.steps + t) * g..][..g];
                    let at = (n * s.steps + t) * h;
                    for j in 0..h {
                        let (i, f, c, o) = (row[j], row[h + j], row[2 * h + j], row[3 * h + j]);
                        let dh = grad[at + j] + dh_next[n * h + j];
                        let tanh_cell = tanh_cells[at + j];
                        let dc = dh * o * (one - tanh_cell * tanh_cell) + dc_next[n * h + j];
                        let previous = if t > 0 { cells[at - h + j] } else { T::zero() };
                        d_row[j] = dc * c * i * (one - i);
                        d_row[h + j] = dc * previous * f * (one - f);
                        d_row[2 * h + j] = dc * i * (one - c * c);
                        d_row[3 * h + j] = dh * tanh_cell * o * (one - o);
                        dc_next[n * h + j] = dc * f;
                    }
                }
                if t > 0 {
                    // dh_next [rows, h] = d_gates_t [rows, g] x w_hh [g, h].
                    let d_t = at_step(d_gates, n_rows, s, g, t);
                    product(matrix_mut(&mut dh_next, n_rows, h), false, d_t, matrix(w_hh, g, h));
                }
            }
            // These rows' part of dw_hh [g, h]: the sum over t >= 1 of d_gates_t^T x h_{t-1}, as
            // one product over the rows' steps gathered into contiguous matrices.
            let pairs = n_rows * s.steps.saturating_sub(1);
            let (mut d_later, mut h_earlier) = (Vec::with_capacity(pairs * g), Vec::with_capacity(pairs * h));
            for n in 0..n_rows {
                d_later.extend_from_slice(&d_gates[(n * s.steps + 1) * g..(n + 1) * s.steps * g]);
                h_earlier.extend_from_slice(&hidden[n * s.steps * h..((n + 1) * s.steps - 1) * h]);
            }
            let mut dw_hh = vec![T::zero(); g * h];
            let (d_later, h_earlier) = (matrix(&d_later, pairs, g), matrix(&h_earlier, pairs, h));
            product(matrix_mut(&mut dw_hh, g, h), false, d_later.transpose(), h_earlier);
            dw_hh
        })
        .reduce_with(|mut a, b| {
            a.iter_mut().zip(b).for_each(|(a, b)| *a += b);
            a
        })
        .unwrap_or_else(|| vec![T::zero(); g * h]);
    (d_gates, dw_hh)
}

impl CustomOp2 for LstmRecurrence {
    fn name(&self) -> &'static str {
        "lstm-recurrence"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let s = Sizes::of(l1.shape(), l2.shape())?;
        let shape = Shape::from((s.batch, s.steps, s.hidden));
        let out = match (s1, s2) {
            (CpuStorage::F32(p), CpuStorage::F32(w)) => {
                let tape = run_forward(contiguous(p, l1)?, contiguous(w, l2)?, s);
                let out = CpuStorage::F32(tape.hidden.clone());
                *lock_slot(&self.tape) = Some(AnyTape::F32(tape));
                out
            }
            (CpuStorage::F64(p), CpuStorage::F64(w)) => {
                let tape = run_forward(contiguous(p, l1)?, contiguous(w, l2)?, s);
                let out = CpuStorage::F64(tape.hidden.clone());
                *lock_slot(&self.tape) = Some(AnyTape::F64(tape));
                out
            }
            _ => candle_core::bail!("the LSTM recurrence supports f32 and f64, not {:?}", s1.dtype()),
        };
        Ok((out, shape))
    }

    fn bwd(
        &self,
        proj: &Tensor,
        w_hh: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let tape = lock_slot(&self.tape);
        let (d_proj, d_w) = match (proj.dtype(), tape.as_ref()) {
            (DType::F32, Some(AnyTape::F32(tape))) => gradients(tape, proj, w_hh, grad)?,
            (DType::F64, Some(AnyTape::F64(tape))) => gradients(tape, proj, w_hh, grad)?,
            (other, _) => candle_core::bail!("no {other:?} LSTM tape for this backward (each forward has one)"),
        };
        Ok((Some(d_proj), Some(d_w)))
    }
}

/// The gradients of `proj` and `w_hh`, from the forward pass's `tape`.
fn gradients<T: CpuFloat + nalgebra::RealField>(
    tape: &Tape<T>,
    proj: &Tensor,
    w_hh: &Tensor,
    grad: &Tensor,
) -> Result<(Tensor, Tensor)> {
    let s = Sizes::of(proj.shape(), w_hh.shape())?;
    with_slices::<T, _>(&[w_hh, grad], |v| {
        let (d_proj, d_w) = run_backward(tape, v[0], v[1], s);
        Ok((
            Tensor::from_vec(d_proj, proj.shape(), proj.device())?,
            Tensor::from_vec(d_w, w_hh.shape(), proj.device())?,
        ))
    })
}

/// Whether [`lstm_layer_sequence`] can take `xs`: a CPU tensor of f32 or f64 (elsewhere the
/// layers are stepped).
pub(super) fn runs_as_one_node(xs: &Tensor) -> bool {
    xs.device().is_cpu() && matches!(xs.dtype(), DType::F32 | DType::F64)
}

/// One layer's variables under PyTorch's names (`weight_ih_l{k}`, `weight_hh_l{k}`,
/// `bias_ih_l{k}`, `bias_hh_l{k}`): the same ones `candle_nn::lstm` made (its fields are
/// private), for the whole-window op.
#[derive(Clone, Debug)]
pub(super) struct LstmLayerWeights {
    w_ih: Tensor,
    w_hh: Tensor,
    b_ih: Tensor,
    b_hh: Tensor,
}

impl LstmLayerWeights {
    /// Layer `k`'s variables under `vb`, reading `input` features into `hidden` units.
    pub(super) fn get(vb: &candle_nn::VarBuilder<'_>, k: usize, input: usize, hidden: usize) -> Result<Self> {
        Ok(Self {
            w_ih: vb.get((4 * hidden, input), &format!("weight_ih_l{k}"))?,
            w_hh: vb.get((4 * hidden, hidden), &format!("weight_hh_l{k}"))?,
            b_ih: vb.get(4 * hidden, &format!("bias_ih_l{k}"))?,
            b_hh: vb.get(4 * hidden, &format!("bias_hh_l{k}"))?,
        })
    }

    /// The layer over a window from the zero state ([`lstm_layer_sequence`]).
    pub(super) fn forward_window(&self, xs: &Tensor) -> Result<Tensor> {
        lstm_layer_sequence(xs, &self.w_ih, &self.w_hh, &(&self.b_ih + &self.b_hh)?)
    }
}

/// One layer over `xs` `[batch, steps, in]` from the zero state → its hidden states `[batch,
/// steps, hidden]`, on the CPU (f32 or f64).
pub fn lstm_layer_sequence(xs: &Tensor, w_ih: &Tensor, w_hh: &Tensor, bias: &Tensor) -> Result<Tensor> {
    let (batch, steps, input) = xs.dims3()?;
    let proj = xs.reshape((batch * steps, input))?.matmul(&w_ih.t()?)?.broadcast_add(bias)?;
    proj.reshape((batch, steps, w_ih.dim(0)?))?.apply_op2(&w_hh.contiguous()?, LstmRecurrence::default())
}
