//! robomimic's spatial softmax: each keypoint map's softmax over the image, and the expected x
//! and y of that distribution on a [-1, 1] grid. On the CPU it is one graph node with its
//! backward written out.
//!
//! Why: as candle tensor ops (a softmax of five nodes, two broadcast products and two sums) its
//! backward made about fifteen passes over the training batch's 160 x 32 maps, each into a fresh
//! buffer, a tenth of a training step. The gradient has a short closed form: for attention `a`
//! and grid `x`, `d out_x / d m_i = a_i (x_i - out_x)`.

use candle_core::backend::BackendStorage as _;
use candle_core::{CpuStorage, CustomOp1, D, DType, Layout, Result, Shape, Tensor, WithDType};
use rayon::prelude::*;

use super::cpu_buffers::{contiguous, with_slices};

/// The expected (x, y) of each channel's softmax over the image, on a [-1, 1] grid:
/// `[batch, k, h, w]` → `[batch, 2k]` (x then y per keypoint).
pub fn spatial_softmax(maps: &Tensor) -> Result<Tensor> {
    if maps.device().is_cpu() && matches!(maps.dtype(), DType::F32 | DType::F64) {
        let (b, k, _, _) = maps.dims4()?;
        return maps.contiguous()?.apply_op1(SpatialSoftmaxOp)?.reshape((b, 2 * k));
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
struct SpatialSoftmaxOp;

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

fn forward<T: WithDType + nalgebra::RealField>(maps: &[T], (h, w): (usize, usize)) -> Vec<T> {
    let plane = h * w;
    let mut out = vec![T::zero(); 2 * maps.len() / plane.max(1)];
    out.par_chunks_mut(2 * MAPS_PER_TASK).zip(maps.par_chunks(MAPS_PER_TASK * plane)).for_each_init(
        || vec![T::zero(); plane],
        |attention, (out, maps)| {
            for (point, m) in out.chunks_exact_mut(2).zip(maps.chunks_exact(plane)) {
                point.copy_from_slice(&attend(m, attention, (h, w)));
            }
        },
    );
    out
}

/// `d m_i = a_i (gx (x_i - x) + gy (y_i - y))` for every map, the attention computed again.
fn backward<T: WithDType + nalgebra::RealField>(maps: &[T], grad: &[T], (h, w): (usize, usize)) -> Vec<T> {
    let plane = h * w;
    let mut dm = vec![T::zero(); maps.len()];
    dm.par_chunks_mut(MAPS_PER_TASK * plane)
        .zip(maps.par_chunks(MAPS_PER_TASK * plane))
        .zip(grad.par_chunks(2 * MAPS_PER_TASK))
        .for_each(|((dm, maps), grad)| {
            for ((dm, m), g) in dm.chunks_exact_mut(plane).zip(maps.chunks_exact(plane)).zip(grad.chunks_exact(2)) {
                let [x, y] = attend(m, dm, (h, w));
                for (row, values) in dm.chunks_exact_mut(w).enumerate() {
                    let dy = g[1] * (grid::<T>(row, h) - y);
                    for (column, d) in values.iter_mut().enumerate() {
                        *d *= g[0] * (grid::<T>(column, w) - x) + dy;
                    }
                }
            }
        });
    dm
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
        let out = match storage {
            CpuStorage::F32(maps) => CpuStorage::F32(forward(contiguous(maps, layout)?, (h, w))),
            CpuStorage::F64(maps) => CpuStorage::F64(forward(contiguous(maps, layout)?, (h, w))),
            other => candle_core::bail!("the spatial softmax supports f32 and f64, not {:?}", other.dtype()),
        };
        Ok((out, Shape::from((b, k, 2))))
    }

    fn bwd(&self, maps: &Tensor, _points: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let (_, _, h, w) = maps.dims4()?;
        let dm = match maps.dtype() {
            DType::F32 => with_slices::<f32, _>(&[maps, grad], |v| {
                Tensor::from_vec(backward(v[0], v[1], (h, w)), maps.shape(), maps.device())
            })?,
            DType::F64 => with_slices::<f64, _>(&[maps, grad], |v| {
                Tensor::from_vec(backward(v[0], v[1], (h, w)), maps.shape(), maps.device())
            })?,
            other => candle_core::bail!("the spatial softmax supports f32 and f64, not {other:?}"),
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
                let grads = (&points * &mix).unwrap().sum_all().unwrap().backward().unwrap();
                let dm = grads.get(maps.as_tensor()).expect("a gradient").flatten_all().unwrap();
                (points.flatten_all().unwrap().to_vec1::<f64>().unwrap(), dm.to_vec1::<f64>().unwrap())
            };
            let (ours, theirs) = (run(spatial_softmax), run(spatial_softmax_as_tensor_ops));
            for (what, a, b) in [("points", &ours.0, &theirs.0), ("gradient", &ours.1, &theirs.1)] {
                assert_eq!(a.len(), b.len());
                for (x, y) in a.iter().zip(b) {
                    assert!((x - y).abs() < 1e-12, "{what} of {:?}: {x} against {y}", maps.shape());
                }
            }
        }
    }
}
