//! The custom CPU ops' plumbing (the convolution, the LSTM recurrence): a candle tensor read as a
//! contiguous slice, and row-major buffers multiplied as faer (the convolution) and nalgebra (the
//! LSTM) matrices.

use candle_core::{Layout, Result, Storage, Tensor, WithDType};
use faer::{Accum, MatMut, MatRef, Par};
use nalgebra::{DMatrixView, DMatrixViewMut};

// The LSTM's products use nalgebra's column-major views: a row-major `[r, c]` buffer is read as
// its transpose, a column-major `c x r` matrix, with the standard strides. (nalgebra 0.35
// multiplies matrices with a side of 5 or fewer column by column, and there reads a left operand
// with a row stride other than 1 past its end.)

/// A row-major `[cols, rows]` buffer as the column-major `rows x cols` matrix.
pub(crate) fn view<T: nalgebra::Scalar>(data: &[T], rows: usize, cols: usize) -> DMatrixView<'_, T> {
    DMatrixView::from_slice(data, rows, cols)
}

/// [`view`], writable.
pub(crate) fn view_mut<T: nalgebra::Scalar>(data: &mut [T], rows: usize, cols: usize) -> DMatrixViewMut<'_, T> {
    DMatrixViewMut::from_slice(data, rows, cols)
}

/// The convolution's element types: candle's, with faer's arithmetic.
pub(crate) trait ConvFloat: WithDType + faer::traits::ComplexField {}
impl<T: WithDType + faer::traits::ComplexField> ConvFloat for T {}

/// A row-major `[rows, cols]` buffer as a `rows x cols` matrix (its `.transpose()` reads it as the
/// transpose, with no copy).
pub(crate) fn matrix<T>(data: &[T], rows: usize, cols: usize) -> MatRef<'_, T> {
    MatRef::from_row_major_slice(data, rows, cols)
}

/// [`matrix`], writable.
pub(crate) fn matrix_mut<T>(data: &mut [T], rows: usize, cols: usize) -> MatMut<'_, T> {
    MatMut::from_row_major_slice_mut(data, rows, cols)
}

/// `out = a b`, or `out += a b` when `accumulate`: faer's product, on one thread (its callers run
/// one per rayon task). Why faer: it reads operands of any strides at full speed, where
/// matrixmultiply (nalgebra's) packs an operand contiguous along the summed dimension one value
/// at a time; on the Winograd form's products it measured 1.1-1.6x faster.
pub(crate) fn product<T: ConvFloat>(out: MatMut<'_, T>, accumulate: bool, a: MatRef<'_, T>, b: MatRef<'_, T>) {
    let accum = if accumulate { Accum::Add } else { Accum::Replace };
    faer::linalg::matmul::matmul(out, accum, a, b, T::from_f64(1.0), Par::Seq);
}

/// A storage's values when contiguous (the ops make their inputs so).
pub(crate) fn contiguous<'a, T: WithDType>(values: &'a [T], layout: &Layout) -> Result<&'a [T]> {
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&values[start..end]),
        None => candle_core::bail!("a custom CPU op needs contiguous inputs"),
    }
}

/// The values of CPU tensors (each made contiguous), as slices in the same order.
pub(crate) fn with_slices<T: WithDType, R>(tensors: &[&Tensor], f: impl FnOnce(&[&[T]]) -> Result<R>) -> Result<R> {
    let tensors = tensors.iter().map(|t| t.contiguous()).collect::<Result<Vec<_>>>()?;
    let storages: Vec<_> = tensors.iter().map(|t| t.storage_and_layout()).collect();
    let slices = storages
        .iter()
        .map(|(storage, layout)| match &**storage {
            Storage::Cpu(cpu) => contiguous(cpu.as_slice::<T>()?, layout),
            _ => candle_core::bail!("a custom CPU op got a tensor on another device"),
        })
        .collect::<Result<Vec<_>>>()?;
    f(&slices)
}

/// Transposes a row-major `[rows, cols]` buffer into `out` (`[cols, rows]`), in square tiles so
/// that the scattered writes stay within a few cache lines (an element-wise loop with a division
/// per element took a tenth of a training step).
pub(crate) fn transpose<T: Copy>(data: &[T], rows: usize, cols: usize, out: &mut [T]) {
    const TILE: usize = 16;
    assert!(
        data.len() == rows * cols && out.len() == rows * cols,
        "a {rows}x{cols} transpose of {} values",
        data.len()
    );
    for r0 in (0..rows).step_by(TILE) {
        for c0 in (0..cols).step_by(TILE) {
            for r in r0..(r0 + TILE).min(rows) {
                let row = &data[r * cols..(r + 1) * cols];
                for c in c0..(c0 + TILE).min(cols) {
                    out[c * rows + r] = row[c];
                }
            }
        }
    }
}

/// The sum of `values` in eight interleaved partial sums, which the compiler vectorises (a fold
/// in order cannot be: it took a fifth of the first layer's backward as the bias gradient).
pub(crate) fn lane_sum<T: WithDType>(values: &[T]) -> T {
    let mut lanes = [T::zero(); 8];
    let chunks = values.chunks_exact(8);
    let rest = chunks.remainder();
    for chunk in chunks {
        for (lane, &v) in lanes.iter_mut().zip(chunk) {
            *lane += v;
        }
    }
    lanes.iter().chain(rest).fold(T::zero(), |acc, &v| acc + v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lane_sums_equal_the_plain_sum_for_every_length_and_remainder() {
        for n in [0, 1, 7, 8, 9, 16, 23, 100] {
            // Integers in f64: every order of summation gives the exact same value.
            let values: Vec<f64> = (0..n).map(|i| (i as f64) * 3.0 - 40.0).collect();
            assert_eq!(lane_sum(&values), values.iter().sum::<f64>(), "{n} values");
        }
    }
}
