//! robomimic's spatial softmax: each keypoint map's softmax over the image, and the expected x
//! and y of that distribution on a [-1, 1] grid. On the CPU it is one graph node with its
//! backward written out.
//!
//! Why: as candle tensor ops (a softmax of five nodes, two broadcast products and two sums) its
//! backward made about fifteen passes over the training batch's 160 x 32 maps, each into a fresh
//! buffer, a tenth of a training step. The gradient has a short closed form: for attention `a`
//! and grid `x`, `d out_x / d m_i = a_i (x_i - out_x)`.

use std::sync::Mutex;

use candle_core::backend::BackendStorage as _;
use candle_core::{CpuStorage, CustomOp1, D, DType, Layout, Result, Shape, Tensor, WithDType};
use rayon::prelude::*;

use super::cpu_buffers::{contiguous, lock_slot, parallel_zeros, with_slices};

/// The expected (x, y) of each channel's softmax over the image, on a [-1, 1] grid:
/// `[batch, k, h, w]` → `[batch, 2k]` (x then y per keypoint).
pub fn spatial_softmax(maps: &Tensor) -> Result<Tensor> {
    if maps.device().is_cpu() && matches!(maps.dtype(), DType::F32 | DType::F64) {
        let (b, k, _, _) = maps.dims4()?;
        let op = SpatialSoftmaxOp { keep: maps.track_op(), attention: Mutex::new(None) };
        return maps.contiguous()?.apply_op1(op)?.reshape((b, 2 * k));
    }
    spatial_softmax_as_tensor_ops(maps)
}

/// [`spatial_softmax`] as candle tensor ops, for every device.
pub fn spatial_softmax_as_tensor_ops(maps: &Tensor) -> Result<Tensor> {
    let (b, k, h, w) = maps.dims4()?;
    let device = maps.device();
    let grid = |n: usize| -> Result<Tensor> {
        if n == 1 {
            return Tensor::zeros(1, maps.dtype(), device);
        }
        (Tensor::arange(0u32, n as u32, device)?.to_dtype(maps.dtype())? * (2.0 / (n - 1) as f64))? - 1.0
    };
    let xs = grid(w)?.reshape((1, 1, 1, w))?;
    let ys = grid(h)?.reshape((1, 1, h, 1))?;
    // `softmax`, not the fused `softmax_last_dim`, which has no backward pass.
    let attention = candle_nn::ops::softmax(&maps.reshape((b, k, h * w))?, D::Minus1)?.reshape((b, k, h, w))?;
    let x = attention.broadcast_mul(&xs)?.sum((2, 3))?;
    let y = attention.broadcast_mul(&ys)?.sum((2, 3))?;
    Tensor::stack(&[x, y], D::Minus1)?.reshape((b, 2 * k))
}

/// Position `i` of `n` on the [-1, 1] grid (0 for a single position).
fn grid<T: WithDType>(i: usize, n: usize) -> T {
    if n == 1 { T::zero() } else { T::from_f64(2.0 * i as f64 / (n - 1) as f64 - 1.0) }
}

/// `[b, k, h, w]` → `[b, k, 2]`.
struct SpatialSoftmaxOp {
    /// Whether a backward will follow, so that the forward keeps the attention for it.
    keep: bool,
    /// The softmax of every map, from the forward to the backward (which turns it into the
    /// maps' gradient in place).
    attention: Mutex<Option<CpuStorage>>,
}

/// Maps per rayon task: a few thousand values each, so that the task overhead stays small.
const MAPS_PER_TASK: usize = 32;

/// The softmax of one map `m` into `attention`, and its expected (x, y) on the grid.
fn attend<T: WithDType + nalgebra::RealField>(m: &[T], attention: &mut [T], (h, w): (usize, usize)) -> [T; 2] {
    let max = m.iter().copied().fold(m[0], |a, b| if b > a { b } else { a });
    let mut sum = T::zero();
    for (a, &v) in attention.iter_mut().zip(m) {
        *a = (v - max).exp();
        sum += *a;
    }
    let scale = T::one() / sum;
    let (mut x, mut y) = (T::zero(), T::zero());
    for (row, values) in attention.chunks_exact_mut(w).enumerate() {
        let mut along = T::zero();
        for (column, a) in values.iter_mut().enumerate() {
            *a *= scale;
            along += *a * grid(column, w);
        }
        x += along;
        y += values.iter().copied().fold(T::zero(), |s, a| s + a) * grid(row, h);
    }
    [x, y]
}

/// The points of every map, and with `keep` the attention of every map (otherwise one map's at a
/// time, per task).
fn forward<T: WithDType + nalgebra::RealField>(
    maps: &[T],
    (h, w): (usize, usize),
    keep: bool,
) -> (Vec<T>, Option<Vec<T>>) {
    let plane = h * w;
    let mut out = vec![T::zero(); 2 * maps.len() / plane];
    let tasks = out.par_chunks_mut(2 * MAPS_PER_TASK).zip(maps.par_chunks(MAPS_PER_TASK * plane));
    if keep {
        let mut attention = parallel_zeros(maps.len());
        tasks.zip(attention.par_chunks_mut(MAPS_PER_TASK * plane)).for_each(|((out, maps), attention)| {
            let maps = maps.chunks_exact(plane).zip(attention.chunks_exact_mut(plane));
            for (point, (m, a)) in out.chunks_exact_mut(2).zip(maps) {
                point.copy_from_slice(&attend(m, a, (h, w)));
            }
        });
        (out, Some(attention))
    } else {
        tasks.for_each_init(
            || vec![T::zero(); plane],
            |a, (out, maps)| {
                for (point, m) in out.chunks_exact_mut(2).zip(maps.chunks_exact(plane)) {
                    point.copy_from_slice(&attend(m, a, (h, w)));
                }
            },
        );
        (out, None)
    }
}

/// The attention `a` of every map turned into the maps' gradient in place, given the points and
/// their gradient: `d m_i = a_i (gx (x_i - x) + gy (y_i - y))`.
fn backward<T: WithDType>(mut attention: Vec<T>, points: &[T], grad: &[T], (h, w): (usize, usize)) -> Vec<T> {
    let plane = h * w;
    let tasks = attention.par_chunks_mut(MAPS_PER_TASK * plane).zip(points.par_chunks(2 * MAPS_PER_TASK));
    tasks.zip(grad.par_chunks(2 * MAPS_PER_TASK)).for_each(|((a, points), grad)| {
        for ((a, p), g) in a.chunks_exact_mut(plane).zip(points.chunks_exact(2)).zip(grad.chunks_exact(2)) {
            for (row, values) in a.chunks_exact_mut(w).enumerate() {
                let dy = g[1] * (grid::<T>(row, h) - p[1]);
                for (column, d) in values.iter_mut().enumerate() {
                    *d *= g[0] * (grid::<T>(column, w) - p[0]) + dy;
                }
            }
        }
    });
    attention
}

/// The maps' gradient, from the kept attention or (a second backward of the same graph) the maps.
fn gradient<T: WithDType + nalgebra::RealField>(
    kept: Option<Vec<T>>,
    maps: &Tensor,
    points: &Tensor,
    grad: &Tensor,
) -> Result<Tensor> {
    let (_, _, h, w) = maps.dims4()?;
    with_slices::<T, _>(&[maps, points, grad], |v| {
        let attention = match kept {
            Some(a) if a.len() == v[0].len() => a,
            _ => forward(v[0], (h, w), true).1.unwrap_or_default(),
        };
        Tensor::from_vec(backward(attention, v[1], v[2], (h, w)), maps.shape(), maps.device())
    })
}

impl CustomOp1 for SpatialSoftmaxOp {
    fn name(&self) -> &'static str {
        "spatial-softmax"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, k, h, w) = layout.shape().dims4()?;
        if h * w == 0 {
            candle_core::bail!("a spatial softmax over empty {h}x{w} maps")
        }
        fn stored<T: WithDType>((out, kept): (Vec<T>, Option<Vec<T>>)) -> (CpuStorage, Option<CpuStorage>) {
            (T::to_cpu_storage_owned(out), kept.map(T::to_cpu_storage_owned))
        }
        let (out, kept) = match storage {
            CpuStorage::F32(maps) => stored(forward(contiguous(maps, layout)?, (h, w), self.keep)),
            CpuStorage::F64(maps) => stored(forward(contiguous(maps, layout)?, (h, w), self.keep)),
            other => candle_core::bail!("the spatial softmax supports f32 and f64, not {:?}", other.dtype()),
        };
        *lock_slot(&self.attention) = kept;
        Ok((out, Shape::from((b, k, 2))))
    }

    fn bwd(&self, maps: &Tensor, points: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let kept = lock_slot(&self.attention).take();
        let dm = match (maps.dtype(), kept) {
            (DType::F32, Some(CpuStorage::F32(kept))) => gradient(Some(kept), maps, points, grad)?,
            (DType::F32, _) => gradient::<f32>(None, maps, points, grad)?,
            (DType::F64, Some(CpuStorage::F64(kept))) => gradient(Some(kept), maps, points, grad)?,
            (DType::F64, _) => gradient::<f64>(None, maps, points, grad)?,
            (other, _) => candle_core::bail!("the spatial softmax supports f32 and f64, not {other:?}"),
        };
        Ok(Some(dm))
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Var};

    use super::*;

    #[test]
    fn the_fused_op_gives_the_tensor_ops_values_and_gradients() {
        // Square, wide, one-row and one-column maps; more maps than one task takes.
        for (b, k, h, w) in [(2, 3, 4, 4), (3, 25, 5, 7), (1, 2, 1, 6), (2, 2, 6, 1)] {
            let device = Device::Cpu;
            let maps = Var::from_tensor(&(Tensor::randn(0f64, 3.0, (b, k, h, w), &device).unwrap())).unwrap();
            let mix = Tensor::randn(0f64, 1.0, (b, 2 * k), &device).unwrap();
            let run = |f: fn(&Tensor) -> Result<Tensor>| {
                let points = f(maps.as_tensor()).unwrap();
                let loss = (&points * &mix).unwrap().sum_all().unwrap();
                // Twice: the first from the kept attention, the second from the maps again.
                let [first, second] = [(); 2].map(|_| {
                    let grads = loss.backward().unwrap();
                    grads.get(maps.as_tensor()).expect("a gradient").flatten_all().unwrap().to_vec1::<f64>().unwrap()
                });
                (points.flatten_all().unwrap().to_vec1::<f64>().unwrap(), first, second)
            };
            let (ours, theirs) = (run(spatial_softmax), run(spatial_softmax_as_tensor_ops));
            let pairs =
                [("points", &ours.0, &theirs.0), ("gradient", &ours.1, &theirs.1), ("again", &ours.2, &theirs.1)];
            for (what, a, b) in pairs {
                assert_eq!(a.len(), b.len());
                for (x, y) in a.iter().zip(b) {
                    assert!((x - y).abs() < 1e-12, "{what} of {:?}: {x} against {y}", maps.shape());
                }
            }
        }
    }
}
