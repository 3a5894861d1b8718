//! The custom CPU ops' plumbing (the convolution, the LSTM recurrence, the spatial softmax): a
//! candle tensor read as a contiguous slice, and row-major buffers multiplied as faer matrices.

use candle_core::{Layout, Result, Storage, Tensor, WithDType};
use faer::{Accum, MatMut, MatRef, Par};

/// The custom CPU ops' element types: candle's, with faer's arithmetic.
pub(crate) trait CpuFloat: WithDType + faer::traits::ComplexField {}
impl<T: WithDType + faer::traits::ComplexField> CpuFloat for T {}

/// A row-major `[rows, cols]` buffer as a `rows x cols` matrix (its `.transpose()` reads it as the
/// transpose, with no copy).
pub(crate) fn matrix<T>(data: &[T], rows: usize, cols: usize) -> MatRef<'_, T> {
    MatRef::from_row_major_slice(data, rows, cols)
}

/// [`matrix`], writable.
pub(crate) fn matrix_mut<T>(data: &mut [T], rows: usize, cols: usize) -> MatMut<'_, T> {
    MatMut::from_row_major_slice_mut(data, rows, cols)
}

/// `out = a b`, or `out += a b` when `accumulate`: faer's product, on one thread (the convolution
/// runs one per rayon task; the LSTM's are too small to split). Why faer: it reads operands of any strides at full speed, where
/// matrixmultiply (nalgebra's) packs an operand contiguous along the summed dimension one value
/// at a time; on the Winograd form's products it measured 1.1-1.6x faster.
pub(crate) fn product<T: CpuFloat>(out: MatMut<'_, T>, accumulate: bool, a: MatRef<'_, T>, b: MatRef<'_, T>) {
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
