//! One LSTM layer over a whole training window, from the zero state, as a single graph node on
//! the CPU, with its backward written out (backpropagation through time).
//!
//! Why: stepping candle_nn's LSTM through a 10-step window makes ~15 graph nodes per step and
//! layer, and candle's backprop adds every step's weight gradient into a fresh zero tensor (two
//! weight-sized passes per step and matrix, the transposed ones strided). Here the input
//! projection of every step is one matmul outside (so candle differentiates it once), and the
//! recurrence is this node: its weight gradient is one product over all steps. PyTorch's gate
//! order (input, forget, cell, output) and layout (`weight_hh` `[4 hidden, hidden]`).

use std::sync::{Mutex, MutexGuard};

use super::cpu_buffers::{CpuFloat, contiguous, matrix, matrix_mut, product, with_slices};
use candle_core::backend::BackendStorage as _;
use candle_core::{CpuStorage, CustomOp2, DType, Layout, Result, Shape, Tensor, WithDType};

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
        Ok(Self { batch, steps, hidden })
    }
}

/// What the forward pass leaves for the backward one, time-major (`[steps, batch, ...]`).
struct Tape<T> {
    /// The gates after their nonlinearities, `[steps, batch, 4 hidden]`.
    gates: Vec<T>,
    /// Cell states.
    cells: Vec<T>,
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

fn run_forward<T: CpuFloat + nalgebra::RealField>(proj: &[T], w_hh: &[T], s: Sizes) -> Tape<T> {
    let (b, h) = (s.batch, s.hidden);
    let g = 4 * h;
    let mut tape = Tape {
        gates: vec![T::zero(); s.steps * b * g],
        cells: vec![T::zero(); s.steps * b * h],
        hidden: vec![T::zero(); s.steps * b * h],
    };
    for t in 0..s.steps {
        let pre = &mut tape.gates[t * b * g..(t + 1) * b * g];
        for (n, row) in pre.chunks_exact_mut(g).enumerate() {
            row.copy_from_slice(&proj[(n * s.steps + t) * g..(n * s.steps + t + 1) * g]);
        }
        if t > 0 {
            // pre [b, g] += h_{t-1} [b, h] x w_hh^T [h, g].
            let previous = matrix(&tape.hidden[(t - 1) * b * h..t * b * h], b, h);
            product(matrix_mut(pre, b, g), true, previous, matrix(w_hh, g, h).transpose());
        }
        for n in 0..b {
            let row = &mut pre[n * g..(n + 1) * g];
            let at = (t * b + n) * h;
            for j in 0..h {
                let (i, f, c, o) =
                    (sigmoid(row[j]), sigmoid(row[h + j]), tanh(row[2 * h + j]), sigmoid(row[3 * h + j]));
                (row[j], row[h + j], row[2 * h + j], row[3 * h + j]) = (i, f, c, o);
                let previous = if t > 0 { tape.cells[at - b * h + j] } else { T::zero() };
                let cell = f * previous + i * c;
                tape.cells[at + j] = cell;
                tape.hidden[at + j] = o * tanh(cell);
            }
        }
    }
    tape
}

/// Time-major `[steps, batch, width]` → batch-major `[batch, steps, width]`.
fn batch_major<T: WithDType>(data: &[T], s: Sizes, width: usize) -> Vec<T> {
    let mut out = vec![T::zero(); data.len()];
    for t in 0..s.steps {
        for n in 0..s.batch {
            let from = (t * s.batch + n) * width;
            let to = (n * s.steps + t) * width;
            out[to..to + width].copy_from_slice(&data[from..from + width]);
        }
    }
    out
}

/// The gradients of `proj` and `w_hh` given the hidden states', `grad` `[batch, steps, hidden]`,
/// from the forward pass's `tape`.
fn run_backward<T: CpuFloat + nalgebra::RealField>(
    tape: &Tape<T>,
    w_hh: &[T],
    grad: &[T],
    s: Sizes,
) -> (Vec<T>, Vec<T>) {
    let (b, h) = (s.batch, s.hidden);
    let g = 4 * h;
    let mut d_gates = vec![T::zero(); s.steps * b * g];
    let mut dh_next = vec![T::zero(); b * h];
    let mut dc_next = vec![T::zero(); b * h];
    let one = T::one();
    for t in (0..s.steps).rev() {
        for n in 0..b {
            let row = &tape.gates[(t * b + n) * g..(t * b + n + 1) * g];
            let d_row = &mut d_gates[(t * b + n) * g..(t * b + n + 1) * g];
            let at = (t * b + n) * h;
            for j in 0..h {
                let (i, f, c, o) = (row[j], row[h + j], row[2 * h + j], row[3 * h + j]);
                let dh = grad[(n * s.steps + t) * h + j] + dh_next[n * h + j];
                let tanh_cell = tanh(tape.cells[at + j]);
                let dc = dh * o * (one - tanh_cell * tanh_cell) + dc_next[n * h + j];
                let previous = if t > 0 { tape.cells[at - b * h + j] } else { T::zero() };
                d_row[j] = dc * c * i * (one - i);
                d_row[h + j] = dc * previous * f * (one - f);
                d_row[2 * h + j] = dc * i * (one - c * c);
                d_row[3 * h + j] = dh * tanh_cell * o * (one - o);
                dc_next[n * h + j] = dc * f;
            }
        }
        if t > 0 {
            // dh_next [b, h] = d_gates_t [b, g] x w_hh [g, h].
            let d_t = &d_gates[t * b * g..(t + 1) * b * g];
            product(matrix_mut(&mut dh_next, b, h), false, matrix(d_t, b, g), matrix(w_hh, g, h));
        }
    }
    // dw_hh [g, h] = sum over t >= 1 of d_gates_t^T x h_{t-1}: one product over every step.
    let mut dw_hh = vec![T::zero(); g * h];
    let rows = s.steps.saturating_sub(1) * b;
    if rows > 0 {
        let d_gates = matrix(&d_gates[b * g..], rows, g);
        let previous = matrix(&tape.hidden[..rows * h], rows, h);
        product(matrix_mut(&mut dw_hh, g, h), false, d_gates.transpose(), previous);
    }
    (batch_major(&d_gates, s, g), dw_hh)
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
                let out = CpuStorage::F32(batch_major(&tape.hidden, s, s.hidden));
                *lock(&self.tape) = Some(AnyTape::F32(tape));
                out
            }
            (CpuStorage::F64(p), CpuStorage::F64(w)) => {
                let tape = run_forward(contiguous(p, l1)?, contiguous(w, l2)?, s);
                let out = CpuStorage::F64(batch_major(&tape.hidden, s, s.hidden));
                *lock(&self.tape) = Some(AnyTape::F64(tape));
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
        let tape = lock(&self.tape);
        let (d_proj, d_w) = match (proj.dtype(), tape.as_ref()) {
            (DType::F32, Some(AnyTape::F32(tape))) => gradients(tape, proj, w_hh, grad)?,
            (DType::F64, Some(AnyTape::F64(tape))) => gradients(tape, proj, w_hh, grad)?,
            (other, _) => candle_core::bail!("no {other:?} LSTM tape for this backward (each forward has one)"),
        };
        Ok((Some(d_proj), Some(d_w)))
    }
}

fn lock(tape: &Mutex<Option<AnyTape>>) -> MutexGuard<'_, Option<AnyTape>> {
    // A panic while holding the lock leaves the tape whole or absent (set in one assignment).
    tape.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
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
