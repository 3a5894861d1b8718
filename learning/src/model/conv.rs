//! Convolution as im2col + matrix product, with the exact adjoint (col2im) as its backward.
//!
//! Why not candle's `conv2d`: on the CPU its backward is a transposed convolution that took 2.6 s
//! of a 3.1 s training step of the light image encoder (issue 7), and it fails with a shape
//! mismatch whenever `(size + 2 padding - kernel)` is not a multiple of the stride (candle issue
//! #1212). Here a convolution is `weight [out, in*kh*kw] x im2col(x) [n, in*kh*kw, oh*ow]`: the
//! product and its gradients are candle's own (gemm, threaded), and the only custom kernels are
//! im2col and col2im, each the other's gradient, so every size works. On other devices the layer
//! uses candle's `conv2d` (cuDNN on CUDA).

use candle_core::backend::BackendStorage as _;
use candle_core::{CpuStorage, CustomOp1, DType, Layout, Result, Shape, Tensor, WithDType};
use candle_nn::{Init, VarBuilder};
use rayon::prelude::*;

/// A convolution's geometry (kernel, stride and zero padding per axis, as (rows, columns)).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGeometry {
    /// Kernel size.
    pub kernel: (usize, usize),
    /// Stride.
    pub stride: (usize, usize),
    /// Zero padding on each side.
    pub padding: (usize, usize),
}

impl ConvGeometry {
    /// A square kernel with the same stride and padding on both axes.
    pub fn square(kernel: usize, stride: usize, padding: usize) -> Self {
        Self { kernel: (kernel, kernel), stride: (stride, stride), padding: (padding, padding) }
    }

    /// Output size of an input of `(height, width)`, or `None` when the kernel does not fit.
    pub fn output(&self, (h, w): (usize, usize)) -> Option<(usize, usize)> {
        let axis = |size: usize, k: usize, s: usize, p: usize| (size + 2 * p).checked_sub(k).map(|d| d / s + 1);
        Some((
            axis(h, self.kernel.0, self.stride.0, self.padding.0)?,
            axis(w, self.kernel.1, self.stride.1, self.padding.1)?,
        ))
    }
}

/// `[n, c, h, w]` → columns `[n, c*kh*kw, oh*ow]`.
struct Im2Col {
    geometry: ConvGeometry,
}

/// The adjoint of [`Im2Col`]: columns `[n, c*kh*kw, oh*ow]` → `[n, c, h, w]`, overlapping
/// patches summed.
struct Col2Im {
    geometry: ConvGeometry,
    input: (usize, usize),
}

/// For one input channel plane and one kernel offset: the (column index, input index) pairs of
/// the output positions that read inside the image.
fn for_each_tap(
    g: &ConvGeometry,
    (h, w): (usize, usize),
    (oh, ow): (usize, usize),
    (ki, kj): (usize, usize),
    mut f: impl FnMut(usize, usize),
) {
    for y in 0..oh {
        let Some(iy) = (y * g.stride.0 + ki).checked_sub(g.padding.0).filter(|&iy| iy < h) else { continue };
        for x in 0..ow {
            let Some(ix) = (x * g.stride.1 + kj).checked_sub(g.padding.1).filter(|&ix| ix < w) else { continue };
            f(y * ow + x, iy * w + ix);
        }
    }
}

fn im2col<T: WithDType>(src: &[T], (n, c, h, w): (usize, usize, usize, usize), g: &ConvGeometry) -> Vec<T> {
    let Some((oh, ow)) = g.output((h, w)) else { return Vec::new() };
    let (kh, kw) = g.kernel;
    let plane = oh * ow;
    let mut cols = vec![T::zero(); n * c * kh * kw * plane];
    // One chunk per (image, channel): its kh*kw rows of columns.
    cols.par_chunks_mut(kh * kw * plane).enumerate().for_each(|(nc, rows)| {
        let image = &src[nc * h * w..(nc + 1) * h * w];
        for ki in 0..kh {
            for kj in 0..kw {
                let row = &mut rows[(ki * kw + kj) * plane..(ki * kw + kj + 1) * plane];
                for_each_tap(g, (h, w), (oh, ow), (ki, kj), |o, i| row[o] = image[i]);
            }
        }
    });
    cols
}

fn col2im<T: WithDType>(cols: &[T], (n, c): (usize, usize), (h, w): (usize, usize), g: &ConvGeometry) -> Vec<T> {
    let Some((oh, ow)) = g.output((h, w)) else { return vec![T::zero(); n * c * h * w] };
    let (kh, kw) = g.kernel;
    let plane = oh * ow;
    let mut out = vec![T::zero(); n * c * h * w];
    out.par_chunks_mut(h * w).enumerate().for_each(|(nc, image)| {
        let rows = &cols[nc * kh * kw * plane..(nc + 1) * kh * kw * plane];
        for ki in 0..kh {
            for kj in 0..kw {
                let row = &rows[(ki * kw + kj) * plane..(ki * kw + kj + 1) * plane];
                for_each_tap(g, (h, w), (oh, ow), (ki, kj), |o, i| image[i] += row[o]);
            }
        }
    });
    out
}

/// The storage's values when contiguous (the layer makes its inputs so).
fn contiguous<'a, T: WithDType>(values: &'a [T], layout: &Layout) -> Result<&'a [T]> {
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&values[start..end]),
        None => candle_core::bail!("im2col/col2im need a contiguous input"),
    }
}

impl CustomOp1 for Im2Col {
    fn name(&self) -> &'static str {
        "im2col"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, c, h, w) = layout.shape().dims4()?;
        let Some((oh, ow)) = self.geometry.output((h, w)) else {
            candle_core::bail!("a {:?} kernel does not fit a {h}x{w} input", self.geometry.kernel)
        };
        let (kh, kw) = self.geometry.kernel;
        let shape = Shape::from((n, c * kh * kw, oh * ow));
        let dims = (n, c, h, w);
        let out = match storage {
            CpuStorage::F32(v) => CpuStorage::F32(im2col(contiguous(v, layout)?, dims, &self.geometry)),
            CpuStorage::F64(v) => CpuStorage::F64(im2col(contiguous(v, layout)?, dims, &self.geometry)),
            other => candle_core::bail!("im2col supports f32 and f64, not {:?}", other.dtype()),
        };
        Ok((out, shape))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let (_, _, h, w) = arg.dims4()?;
        let op = Col2Im { geometry: self.geometry, input: (h, w) };
        Ok(Some(grad_res.contiguous()?.apply_op1(op)?))
    }
}

impl CustomOp1 for Col2Im {
    fn name(&self) -> &'static str {
        "col2im"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, rows, _) = layout.shape().dims3()?;
        let (kh, kw) = self.geometry.kernel;
        let c = rows / (kh * kw);
        let (h, w) = self.input;
        let out = match storage {
            CpuStorage::F32(v) => CpuStorage::F32(col2im(contiguous(v, layout)?, (n, c), (h, w), &self.geometry)),
            CpuStorage::F64(v) => CpuStorage::F64(col2im(contiguous(v, layout)?, (n, c), (h, w), &self.geometry)),
            other => candle_core::bail!("col2im supports f32 and f64, not {:?}", other.dtype()),
        };
        Ok((out, Shape::from((n, c, h, w))))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad_res.contiguous()?.apply_op1(Im2Col { geometry: self.geometry })?))
    }
}

/// A 2-D convolution layer with PyTorch's weight layout and names (`weight` `[out, in, kh, kw]`,
/// `bias` `[out]`) and candle_nn's initialisation.
#[derive(Clone, Debug)]
pub struct Conv {
    weight: Tensor,
    bias: Option<Tensor>,
    geometry: ConvGeometry,
}

impl Conv {
    /// `input` → `output` channels, with a bias unless `bias` is false (before a batch norm).
    pub fn new(input: usize, output: usize, geometry: ConvGeometry, bias: bool, vb: VarBuilder<'_>) -> Result<Self> {
        let (kh, kw) = geometry.kernel;
        let weight = vb.get_with_hints((output, input, kh, kw), "weight", candle_nn::init::DEFAULT_KAIMING_NORMAL)?;
        let bias = if bias {
            let bound = 1.0 / ((input * kh * kw) as f64).sqrt();
            Some(vb.get_with_hints(output, "bias", Init::Uniform { lo: -bound, up: bound })?)
        } else {
            None
        };
        Ok(Self { weight, bias, geometry })
    }

    /// Its geometry.
    pub fn geometry(&self) -> ConvGeometry {
        self.geometry
    }

    /// `[n, in, h, w]` → `[n, out, oh, ow]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (n, _, h, w) = x.dims4()?;
        let g = self.geometry;
        let out = if x.device().is_cpu() && matches!(x.dtype(), DType::F32 | DType::F64) {
            let Some((oh, ow)) = g.output((h, w)) else {
                candle_core::bail!("a {:?} kernel does not fit a {h}x{w} input", g.kernel)
            };
            let cols = x.contiguous()?.apply_op1(Im2Col { geometry: g })?;
            let (o, c, kh, kw) = self.weight.dims4()?;
            let weight = self.weight.reshape((o, c * kh * kw))?;
            weight.broadcast_left(n)?.matmul(&cols)?.reshape((n, o, oh, ow))?
        } else {
            if g.kernel.0 != g.kernel.1 || g.stride.0 != g.stride.1 || g.padding.0 != g.padding.1 {
                candle_core::bail!("off the CPU only square convolutions are supported, got {g:?}")
            }
            x.conv2d(&self.weight, g.padding.0, g.stride.0, 1, 1)?
        };
        match &self.bias {
            Some(b) => out.broadcast_add(&b.reshape((1, (), 1, 1))?),
            None => Ok(out),
        }
    }
}
