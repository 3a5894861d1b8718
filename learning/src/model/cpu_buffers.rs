//! The custom CPU ops' plumbing (the convolution, the LSTM recurrence): a candle tensor read as a
//! contiguous slice, and row-major buffers multiplied as nalgebra matrices.

use candle_core::{Layout, Result, Storage, Tensor, WithDType};
use nalgebra::{DMatrixView, DMatrixViewMut, Dyn, Matrix};

// The products use nalgebra's column-major views: a row-major `[r, c]` buffer is read as its
// transpose, a column-major `c x r` matrix. Operands may be read through any strides
// ([`strided`]: matrixmultiply packs them either way); results are written with the standard
// ones.

/// A row-major `[cols, rows]` buffer as the column-major `rows x cols` matrix.
pub(crate) fn view<T: nalgebra::Scalar>(data: &[T], rows: usize, cols: usize) -> DMatrixView<'_, T> {
    DMatrixView::from_slice(data, rows, cols)
}

/// `data` as the `rows x cols` matrix whose entry `(i, j)` is `data[i * steps.0 + j * steps.1]`.
pub(crate) fn strided<T: nalgebra::Scalar>(
    data: &[T],
    rows: usize,
    cols: usize,
    steps: (usize, usize),
) -> DMatrixView<'_, T, Dyn, Dyn> {
    DMatrixView::from_slice_with_strides_generic(data, Dyn(rows), Dyn(cols), Dyn(steps.0), Dyn(steps.1))
}

/// `out = alpha a b + beta out`, `out` a row-major `[cols, rows]` buffer read as [`view`] does.
/// nalgebra 0.35 multiplies matrices with a side of 5 or fewer column by column, and there
/// reads a column of `a` with a row stride other than 1 past its end (`axcpy_uninit` takes the
/// underlying slice's length for the column's): such an `a` is copied to standard strides first.
pub(crate) fn gemm<T, SA, SB>(
    out: &mut [T],
    (rows, cols): (usize, usize),
    alpha: T,
    a: &Matrix<T, Dyn, Dyn, SA>,
    b: &Matrix<T, Dyn, Dyn, SB>,
    beta: T,
) where
    T: nalgebra::RealField + Copy,
    SA: nalgebra::Storage<T, Dyn, Dyn>,
    SB: nalgebra::Storage<T, Dyn, Dyn>,
{
    const NALGEBRA_SMALL_DIM: usize = 5;
    let mut out = view_mut(out, rows, cols);
    if rows.min(cols).min(a.ncols()) <= NALGEBRA_SMALL_DIM && a.strides().0 != 1 {
        out.gemm(alpha, &a.clone_owned(), b, beta);
    } else {
        out.gemm(alpha, a, b, beta);
    }
}

/// [`view`], writable.
pub(crate) fn view_mut<T: nalgebra::Scalar>(data: &mut [T], rows: usize, cols: usize) -> DMatrixViewMut<'_, T> {
    DMatrixViewMut::from_slice(data, rows, cols)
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
