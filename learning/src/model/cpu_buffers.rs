//! The custom CPU ops' plumbing (the convolution, the LSTM recurrence, the spatial softmax): a
//! candle tensor read as a contiguous slice, and row-major buffers multiplied as faer matrices.

use std::sync::{Mutex, MutexGuard};

use candle_core::{CpuStorage, Layout, Result, Storage, Tensor, WithDType};
use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

/// The custom CPU ops' element types: candle's, with faer's arithmetic and a [`BufferPool`].
pub(crate) trait CpuFloat: WithDType + faer::traits::ComplexField + Pooled {}
impl<T: WithDType + faer::traits::ComplexField + Pooled> CpuFloat for T {}

/// Large buffers kept for reuse. Why: the Winograd form keeps its transformed inputs from the
/// forward to the backward, about 140 MB a training step, and a fresh allocation of that size
/// is faulted in and zeroed by the kernel every time (a sixth of the second layer's forward).
/// A buffer taken holds what its last user left: the taker writes every value it reads.
pub(crate) struct BufferPool<T> {
    free: Mutex<Vec<Vec<T>>>,
}

/// Buffers a pool keeps at most: a training step's four kept transforms (two cameras, two
/// layers), with room for a second model.
const POOLED_BUFFERS: usize = 8;

impl<T: WithDType> BufferPool<T> {
    const fn new() -> Self {
        Self { free: Mutex::new(Vec::new()) }
    }

    /// A buffer of `len` values, reused when one large enough is free (the smallest such).
    pub(crate) fn take(&self, len: usize) -> Vec<T> {
        let reused = self.free.lock().ok().and_then(|mut free| {
            let (i, _) =
                free.iter().enumerate().filter(|(_, b)| b.capacity() >= len).min_by_key(|(_, b)| b.capacity())?;
            Some(free.swap_remove(i))
        });
        match reused {
            Some(mut buffer) => {
                buffer.resize(len, T::zero());
                buffer
            }
            None => vec![T::zero(); len],
        }
    }

    /// Keeps `buffer` for a later [`BufferPool::take`], or frees it when the pool is full.
    pub(crate) fn give(&self, buffer: Vec<T>) {
        if let Ok(mut free) = self.free.lock()
            && free.len() < POOLED_BUFFERS
        {
            free.push(buffer);
        }
    }
}

/// The element types with a [`BufferPool`] each.
pub(crate) trait Pooled: Sized + 'static {
    fn pool() -> &'static BufferPool<Self>;
}

impl Pooled for f32 {
    fn pool() -> &'static BufferPool<f32> {
        static POOL: BufferPool<f32> = BufferPool::new();
        &POOL
    }
}

impl Pooled for f64 {
    fn pool() -> &'static BufferPool<f64> {
        static POOL: BufferPool<f64> = BufferPool::new();
        &POOL
    }
}

/// Gives a storage's buffer to its type's pool (other types are freed).
pub(crate) fn recycle(storage: CpuStorage) {
    match storage {
        CpuStorage::F32(buffer) => f32::pool().give(buffer),
        CpuStorage::F64(buffer) => f64::pool().give(buffer),
        _ => {}
    }
}

/// Fewest values that [`parallel_zeros`] writes in parallel: a rollout's single image is zeroed
/// faster by one thread than a parallel loop starts.
const MIN_PARALLEL_ZEROS: usize = 1 << 18;

/// `len` zeros written by every rayon thread. Why: a training step's outputs and input gradients
/// are tens of MB, and `vec![zero; len]` is one thread's `memset` (of memory the allocator
/// reuses) while the others wait: 1.5% of a step's samples, all at the serial start of an op.
pub(crate) fn parallel_zeros<T: WithDType>(len: usize) -> Vec<T> {
    if len < MIN_PARALLEL_ZEROS {
        return vec![T::zero(); len];
    }
    let mut zeros = Vec::with_capacity(len);
    zeros.par_extend(rayon::iter::repeat_n(T::zero(), len));
    zeros
}

/// The slot in which a custom op keeps what its forward leaves for its backward. A panic while
/// holding it leaves the slot whole or empty (each op sets it in one assignment), so a poisoned
/// lock is taken as it is.
pub(crate) fn lock_slot<T>(slot: &Mutex<T>) -> MutexGuard<'_, T> {
    slot.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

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
/// and the LSTM run one per rayon task). Why faer: it reads operands of any strides at full
/// speed, where matrixmultiply (nalgebra's) packs an operand contiguous along the summed
/// dimension one value at a time; on the Winograd form's products it measured 1.1-1.6x faster.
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

/// [`contiguous`], writable (an in-place op's destination).
pub(crate) fn contiguous_mut<'a, T: WithDType>(values: &'a mut [T], layout: &Layout) -> Result<&'a mut [T]> {
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&mut values[start..end]),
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
