//! Convolution on the CPU as im2col + matrix product, one image at a time, with its backward.
//!
//! Why not candle's `conv2d`: on the CPU its backward is a transposed convolution that took 2.6 s
//! of a 3.1 s training step of the light image encoder (issue 7), and it fails with a shape
//! mismatch whenever `(size + 2 padding - kernel)` is not a multiple of the stride (candle issue
//! #1212). And not im2col over the whole batch as candle tensors: its columns are ~200 MB per
//! layer at batch 8 x 10, and allocating, zeroing and summing such buffers (candle's backprop
//! adds every gradient into a fresh zero tensor) spent more time in page faults than in
//! arithmetic. Here each image's patches live in a per-thread buffer of about a megabyte, and the
//! products are faer's (`cpu_buffers::product`): forward `out = patches x W^T`, backward
//! `dW += dout^T x patches` and `dx = scatter(dout x W)`. Every size works.
//!
//! Activations are either channels-first (`[n, c, h, w]`, PyTorch's and candle's) or
//! channels-last (`[n, h, w, c]`), per layer input and output ([`ChannelOrder`]): the light
//! trunk runs channels-last, so that the Winograd form of its 4x4 stride-2 kernels
//! (`winograd_conv.rs`, 2.1x fewer multiplications) transforms whole vectors of channels. Either
//! order is only a matter of strides for the products. On other devices the layer uses candle's
//! `conv2d` (cuDNN on CUDA).

use std::borrow::Cow;
use std::sync::Mutex;

use candle_core::backend::BackendStorage as _;
use candle_core::{CpuStorage, CustomOp3, DType, Layout, Result, Shape, Tensor, WithDType};
use candle_nn::{Init, VarBuilder};
use faer::{MatMut, MatRef};
use rayon::prelude::*;

use super::cpu_buffers::{
    CpuFloat, contiguous, lane_sum, matrix, matrix_mut, parallel_zeros, product, recycle, with_slices,
};
use super::winograd_conv;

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

/// How an activation's values are ordered.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ChannelOrder {
    /// `[n, c, h, w]`: PyTorch's and candle's.
    #[default]
    First,
    /// `[n, h, w, c]`: each pixel's channels contiguous.
    Last,
}

/// The sizes of one call.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Dims {
    pub(crate) channels: usize,
    pub(crate) input: (usize, usize),
    pub(crate) output: (usize, usize),
    pub(crate) out_channels: usize,
    pub(crate) input_order: ChannelOrder,
    pub(crate) output_order: ChannelOrder,
}

impl Dims {
    /// Values of one patch: `c * kh * kw`.
    fn rows(&self, g: &ConvGeometry) -> usize {
        self.channels * g.kernel.0 * g.kernel.1
    }
    fn plane(&self) -> usize {
        self.output.0 * self.output.1
    }
    pub(crate) fn image(&self) -> usize {
        self.channels * self.input.0 * self.input.1
    }
}

/// One image's `pixels x features` matrix (features: its channels, or its patches' values) as
/// stored in `order` (channels-first: `[features][pixels]`).
fn pixel_matrix<T>(data: &[T], order: ChannelOrder, pixels: usize, features: usize) -> MatRef<'_, T> {
    match order {
        ChannelOrder::First => matrix(data, features, pixels).transpose(),
        ChannelOrder::Last => matrix(data, pixels, features),
    }
}

/// [`pixel_matrix`], writable.
fn pixel_matrix_mut<T>(data: &mut [T], order: ChannelOrder, pixels: usize, features: usize) -> MatMut<'_, T> {
    match order {
        ChannelOrder::First => matrix_mut(data, features, pixels).transpose_mut(),
        ChannelOrder::Last => matrix_mut(data, pixels, features),
    }
}

/// The output positions `o` along one axis whose input `o * stride + k - pad` lies in `0..size`.
fn valid_range(size: usize, out: usize, stride: usize, k: usize, pad: usize) -> std::ops::Range<usize> {
    let lo = pad.saturating_sub(k).div_ceil(stride);
    let hi = if size + pad > k { ((size + pad - k - 1) / stride + 1).min(out) } else { 0 };
    lo..hi.max(lo)
}

/// For one kernel offset, each output row's run of positions that read inside the image: `f(out,
/// input, len)` for the columns `out..out + len`, which read the input `input, input + stride, ...`
/// (the valid ranges computed once, so the copies have no branches or bounds checks inside).
fn for_each_run(g: &ConvGeometry, d: &Dims, (ki, kj): (usize, usize), mut f: impl FnMut(usize, usize, usize)) {
    let ((h, w), (oh, ow)) = (d.input, d.output);
    let xs = valid_range(w, ow, g.stride.1, kj, g.padding.1);
    if xs.is_empty() {
        return;
    }
    for y in valid_range(h, oh, g.stride.0, ki, g.padding.0) {
        let iy = y * g.stride.0 + ki - g.padding.0;
        f(y * ow + xs.start, iy * w + xs.start * g.stride.1 + kj - g.padding.1, xs.len());
    }
}

/// `out[j] = input[j * step]`. Strides 1 and 2 (every convolution of the presets) have their own
/// loops: with the stride known at compile time the copy vectorises (measured 2x faster than
/// `step_by` with a runtime stride).
fn gather<T: WithDType>(input: &[T], out: &mut [T], step: usize) {
    let Some(last) = out.len().checked_sub(1) else { return };
    match step {
        1 => out.copy_from_slice(&input[..out.len()]),
        2 => {
            for (o, pair) in out[..last].iter_mut().zip(input[..2 * last].chunks_exact(2)) {
                *o = pair[0];
            }
            out[last] = input[2 * last];
        }
        _ => out.iter_mut().zip(input.iter().step_by(step)).for_each(|(o, &v)| *o = v),
    }
}

/// `input[j * step] += values[j]`, the adjoint of [`gather`].
fn scatter_add<T: WithDType>(values: &[T], input: &mut [T], step: usize) {
    let Some(last) = values.len().checked_sub(1) else { return };
    match step {
        1 => input[..values.len()].iter_mut().zip(values).for_each(|(x, &v)| *x += v),
        2 => {
            for (pair, &v) in input[..2 * last].chunks_exact_mut(2).zip(&values[..last]) {
                pair[0] += v;
            }
            input[2 * last] += values[last];
        }
        _ => input.iter_mut().step_by(step).zip(values).for_each(|(x, &v)| *x += v),
    }
}

/// One channels-first image `[c, h, w]` → its patches `[c*kh*kw][oh*ow]` (every entry written,
/// once).
fn im2col<T: WithDType>(image: &[T], cols: &mut [T], g: &ConvGeometry, d: &Dims) {
    let (kh, kw) = g.kernel;
    let plane = d.plane();
    let (h, w) = d.input;
    let step = g.stride.1;
    for c in 0..d.channels {
        let channel = &image[c * h * w..(c + 1) * h * w];
        for ki in 0..kh {
            for kj in 0..kw {
                let r = (c * kh + ki) * kw + kj;
                let row = &mut cols[r * plane..(r + 1) * plane];
                // The runs come in order; what lies between them reads the zero padding.
                let mut written = 0;
                for_each_run(g, d, (ki, kj), |o, i, len| {
                    row[written..o].fill(T::zero());
                    gather(&channel[i..], &mut row[o..o + len], step);
                    written = o + len;
                });
                row[written..].fill(T::zero());
            }
        }
    }
}

/// The adjoint of [`im2col`]: patches `[c*kh*kw][oh*ow]` added back into one image's gradient
/// `[c, h, w]`.
fn col2im<T: WithDType>(cols: &[T], image: &mut [T], g: &ConvGeometry, d: &Dims) {
    let (kh, kw) = g.kernel;
    let plane = d.plane();
    let (h, w) = d.input;
    let step = g.stride.1;
    for c in 0..d.channels {
        let channel = &mut image[c * h * w..(c + 1) * h * w];
        for ki in 0..kh {
            for kj in 0..kw {
                let r = (c * kh + ki) * kw + kj;
                let row = &cols[r * plane..(r + 1) * plane];
                for_each_run(g, d, (ki, kj), |o, i, len| scatter_add(&row[o..o + len], &mut channel[i..], step));
            }
        }
    }
}

/// For every output pixel and kernel offset, `f(patch offset, input pixel)` of a channels-last
/// patch `[oh*ow][kh*kw*c]` (offsets in `(ki, kj, c)` order), the pixel `None` in the padding.
fn for_each_tap(g: &ConvGeometry, d: &Dims, mut f: impl FnMut(usize, Option<usize>)) {
    let ((h, w), (oh, ow), (kh, kw)) = (d.input, d.output, g.kernel);
    let inside = |o: usize, stride: usize, k: usize, pad: usize, size: usize| {
        (o * stride + k).checked_sub(pad).filter(|&i| i < size)
    };
    for oy in 0..oh {
        for ox in 0..ow {
            let patch = (oy * ow + ox) * kh * kw;
            for ki in 0..kh {
                let iy = inside(oy, g.stride.0, ki, g.padding.0, h);
                for kj in 0..kw {
                    let ix = inside(ox, g.stride.1, kj, g.padding.1, w);
                    f(patch + ki * kw + kj, iy.zip(ix).map(|(y, x)| y * w + x));
                }
            }
        }
    }
}

/// One channels-last image `[h, w, c]` → its patches `[oh*ow][kh*kw*c]`, each tap's channels
/// one contiguous copy.
fn im2row<T: WithDType>(image: &[T], cols: &mut [T], g: &ConvGeometry, d: &Dims) {
    let c = d.channels;
    for_each_tap(g, d, |tap, pixel| {
        let out = &mut cols[tap * c..(tap + 1) * c];
        match pixel {
            Some(p) => out.copy_from_slice(&image[p * c..(p + 1) * c]),
            None => out.fill(T::zero()),
        }
    });
}

/// The adjoint of [`im2row`].
fn row2im<T: WithDType>(cols: &[T], image: &mut [T], g: &ConvGeometry, d: &Dims) {
    let c = d.channels;
    for_each_tap(g, d, |tap, pixel| {
        if let Some(p) = pixel {
            let values = &cols[tap * c..(tap + 1) * c];
            image[p * c..(p + 1) * c].iter_mut().zip(values).for_each(|(x, &v)| *x += v);
        }
    });
}

/// One image's patches in the input's order: `[c*kh*kw][oh*ow]` channels-first,
/// `[oh*ow][kh*kw*c]` channels-last.
fn patches<T: WithDType>(image: &[T], cols: &mut [T], g: &ConvGeometry, d: &Dims) {
    match d.input_order {
        ChannelOrder::First => im2col(image, cols, g, d),
        ChannelOrder::Last => im2row(image, cols, g, d),
    }
}

/// The adjoint of [`patches`].
fn add_patches<T: WithDType>(cols: &[T], image: &mut [T], g: &ConvGeometry, d: &Dims) {
    match d.input_order {
        ChannelOrder::First => col2im(cols, image, g, d),
        ChannelOrder::Last => row2im(cols, image, g, d),
    }
}

/// Where entry `i` of a weight row in `(c, ki, kj)` order (PyTorch's) stands in `(ki, kj, c)`
/// order (channels-last patches').
fn tap_major(i: usize, g: &ConvGeometry, d: &Dims) -> usize {
    let taps = g.kernel.0 * g.kernel.1;
    (i % taps) * d.channels + i / taps
}

/// The weights `[o][c*kh*kw]` with each row in the patches' order: as they are for
/// channels-first inputs, `(ki, kj, c)` for channels-last ones.
fn patch_weights<'a, T: WithDType>(weight: &'a [T], g: &ConvGeometry, d: &Dims) -> Cow<'a, [T]> {
    if d.input_order == ChannelOrder::First {
        return Cow::Borrowed(weight);
    }
    let mut out = vec![T::zero(); weight.len()];
    for (w, o) in weight.chunks_exact(d.rows(g)).zip(out.chunks_exact_mut(d.rows(g))) {
        w.iter().enumerate().for_each(|(i, &v)| o[tap_major(i, g, d)] = v);
    }
    Cow::Owned(out)
}

/// The adjoint of [`patch_weights`]: a gradient in the patches' order back to the weights'.
fn weight_order<T: WithDType>(dw: Vec<T>, g: &ConvGeometry, d: &Dims) -> Vec<T> {
    if d.input_order == ChannelOrder::First {
        return dw;
    }
    let mut out = vec![T::zero(); dw.len()];
    for (o, w) in out.chunks_exact_mut(d.rows(g)).zip(dw.chunks_exact(d.rows(g))) {
        o.iter_mut().enumerate().for_each(|(i, v)| *v = w[tap_major(i, g, d)]);
    }
    out
}

/// `out += bias`, then the ReLU if asked for, over one image's output in `order`.
fn add_bias<T: WithDType>(out: &mut [T], bias: &[T], relu: bool, order: ChannelOrder) {
    let finish = |v: T| if relu && v < T::zero() { T::zero() } else { v };
    match order {
        ChannelOrder::First => {
            let plane = out.len() / bias.len().max(1);
            for (channel, &b) in out.chunks_exact_mut(plane.max(1)).zip(bias) {
                channel.iter_mut().for_each(|v| *v = finish(*v + b));
            }
        }
        ChannelOrder::Last => {
            for pixel in out.chunks_exact_mut(bias.len().max(1)) {
                pixel.iter_mut().zip(bias).for_each(|(v, &b)| *v = finish(*v + b));
            }
        }
    }
}

/// Images (or groups of them) per rayon task: one task per thread, so that each allocates its
/// scratch buffers once.
pub(crate) fn per_thread(images: usize) -> usize {
    images.div_ceil(rayon::current_num_threads()).max(1)
}

/// `out[i] = patches(x[i]) x W^T + bias` for every image, then the ReLU if asked for.
pub(crate) fn forward_im2col<T: CpuFloat>(
    x: &[T],
    weight: &[T],
    bias: &[T],
    relu: bool,
    g: &ConvGeometry,
    d: &Dims,
) -> Vec<T> {
    let (rows, plane, o) = (d.rows(g), d.plane(), d.out_channels);
    let wk = patch_weights(weight, g, d);
    let mut out = parallel_zeros(x.len() / d.image() * o * plane);
    out.par_chunks_mut(o * plane)
        .zip(x.par_chunks(d.image()))
        .with_min_len(per_thread(x.len() / d.image()))
        .for_each_init(
            || vec![T::zero(); rows * plane],
            |cols, (out, image)| {
                patches(image, cols, g, d);
                let out_matrix = pixel_matrix_mut(out, d.output_order, plane, o);
                product(
                    out_matrix,
                    false,
                    pixel_matrix(cols, d.input_order, plane, rows),
                    matrix(&wk, o, rows).transpose(),
                );
                add_bias(out, bias, relu, d.output_order);
            },
        );
    out
}

/// The gradients of one call.
pub(crate) struct Gradients<T> {
    /// `None` when nothing needs it (the first layer's input images).
    pub(crate) x: Option<Vec<T>>,
    pub(crate) weight: Vec<T>,
    pub(crate) bias: Vec<T>,
}

/// Per-thread sums and scratch buffers of [`backward_im2col`].
struct BackwardScratch<T> {
    /// The weights' gradient in the patches' order, `[o][c*kh*kw]`.
    dw: Vec<T>,
    db: Vec<T>,
    cols: Vec<T>,
    dcols: Vec<T>,
    grad: Vec<T>,
}

/// The ReLU's mask on one image's output gradient (`relu_out`: the output) into `masked`, and
/// the bias sums added into `db`.
pub(crate) fn masked_gradient<T: WithDType>(
    grad: &[T],
    relu_out: Option<&[T]>,
    masked: &mut [T],
    db: &mut [T],
    order: ChannelOrder,
) {
    match relu_out {
        Some(out) => {
            for ((m, &g), &y) in masked.iter_mut().zip(grad).zip(out) {
                *m = if y > T::zero() { g } else { T::zero() };
            }
        }
        None => masked.copy_from_slice(grad),
    }
    let channels = db.len().max(1);
    match order {
        ChannelOrder::First => {
            let plane = (masked.len() / channels).max(1);
            for (b, channel) in db.iter_mut().zip(masked.chunks_exact(plane)) {
                *b += lane_sum(channel);
            }
        }
        ChannelOrder::Last => {
            for pixel in masked.chunks_exact(channels) {
                db.iter_mut().zip(pixel).for_each(|(b, &g)| *b += g);
            }
        }
    }
}

/// The gradients given the output's, `grad` (and the output `relu_out` when a ReLU followed):
/// per image, the ReLU's mask and the bias sums in one pass, `dW += dout^T x patches` and
/// `dpatches = dout x W`, every operand read as stored. (candle's `sum((0, 2, 3))` for the bias and
/// the mask as three tensor ops took 15% of a step.)
pub(crate) fn backward_im2col<T: CpuFloat>(
    x: &[T],
    weight: &[T],
    grad: &[T],
    relu_out: Option<&[T]>,
    need_dx: bool,
    g: &ConvGeometry,
    d: &Dims,
) -> Gradients<T> {
    let (rows, plane, o) = (d.rows(g), d.plane(), d.out_channels);
    let images = x.len() / d.image();
    let wk = patch_weights(weight, g, d);
    let zeros = |n| vec![T::zero(); n];
    let scratch = || BackwardScratch {
        dw: zeros(o * rows),
        db: zeros(o),
        cols: zeros(rows * plane),
        dcols: if need_dx { zeros(rows * plane) } else { Vec::new() },
        grad: zeros(o * plane),
    };
    let step = |mut s: BackwardScratch<T>, (i, dx): (usize, Option<&mut [T]>)| {
        let outputs = i * o * plane..(i + 1) * o * plane;
        let relu_out = relu_out.map(|y| &y[outputs.clone()]);
        masked_gradient(&grad[outputs], relu_out, &mut s.grad, &mut s.db, d.output_order);
        patches(&x[i * d.image()..(i + 1) * d.image()], &mut s.cols, g, d);
        let dout = pixel_matrix(&s.grad, d.output_order, plane, o);
        let dw = matrix_mut(&mut s.dw, o, rows);
        product(dw, true, dout.transpose(), pixel_matrix(&s.cols, d.input_order, plane, rows));
        if let Some(dx) = dx {
            let dcols = pixel_matrix_mut(&mut s.dcols, d.input_order, plane, rows);
            product(dcols, false, dout, matrix(&wk, o, rows));
            add_patches(&s.dcols, dx, g, d);
        }
        s
    };
    let dx_len = need_dx.then_some((x.len(), d.image()));
    let (dx, (dw, db)) = parallel_backward(images, dx_len, scratch, step, |s| (s.dw, s.db));
    Gradients { x: dx, weight: weight_order(dw, g, d), bias: db }
}

/// The weight- and bias-gradient sums of a backward.
pub(crate) type GradientSums<T> = (Vec<T>, Vec<T>);

/// The parallel part of both backwards: `step` over `tasks` tasks (images, or groups of them),
/// each given its chunk of the input gradient when `dx` is `Some((length, chunk))`, one task run
/// per thread with its scratch buffers from `scratch`. What `sums` takes out of each thread's
/// scratch (the weight and bias gradients) is added up; the reduction carries only those, since
/// an identity element would allocate a whole scratch. Returns the input gradient and the sums.
pub(crate) fn parallel_backward<T: WithDType, S: Send>(
    tasks: usize,
    dx: Option<(usize, usize)>,
    scratch: impl Fn() -> S + Sync + Send,
    step: impl Fn(S, (usize, Option<&mut [T]>)) -> S + Sync + Send,
    sums: impl Fn(S) -> GradientSums<T> + Sync + Send,
) -> (Option<Vec<T>>, GradientSums<T>) {
    let add = |(mut w, mut b): GradientSums<T>, (w2, b2): GradientSums<T>| {
        w.iter_mut().zip(w2).for_each(|(a, b)| *a += b);
        b.iter_mut().zip(b2).for_each(|(a, b)| *a += b);
        (w, b)
    };
    let min_len = per_thread(tasks);
    let mut dx = dx.map(|(length, chunk)| (parallel_zeros(length), chunk));
    let totals = match dx.as_mut() {
        Some((dx, chunk)) => dx
            .par_chunks_mut(*chunk)
            .enumerate()
            .map(|(k, dx)| (k, Some(dx)))
            .with_min_len(min_len)
            .fold(&scratch, &step)
            .map(&sums)
            .reduce_with(add),
        None => (0..tasks)
            .into_par_iter()
            .map(|k| (k, None))
            .with_min_len(min_len)
            .fold(&scratch, &step)
            .map(&sums)
            .reduce_with(add),
    };
    (dx.map(|(dx, _)| dx), totals.unwrap_or_else(|| sums(scratch())))
}

/// The forward pass in the faster form: Winograd's for the light trunk's 4x4 stride-2 kernels
/// over enough channels and images, im2col + gemm for every other.
/// With `keep`, the Winograd form also returns its transformed inputs for the backward.
fn forward<T: CpuFloat>(
    x: &[T],
    weight: &[T],
    bias: &[T],
    relu: bool,
    keep: bool,
    g: &ConvGeometry,
    d: &Dims,
) -> (Vec<T>, Option<Vec<T>>) {
    if winograd_conv::applies(g, d, x.len() / d.image()) {
        winograd_conv::forward(x, weight, bias, relu, keep, g, d)
    } else {
        (forward_im2col(x, weight, bias, relu, g, d), None)
    }
}

/// The backward pass in the same form as [`forward`]'s.
#[allow(clippy::too_many_arguments)] // the im2col backward's, and what the forward kept
fn backward<T: CpuFloat>(
    x: &[T],
    weight: &[T],
    grad: &[T],
    relu_out: Option<&[T]>,
    kept: Option<&[T]>,
    need_dx: bool,
    g: &ConvGeometry,
    d: &Dims,
) -> Gradients<T> {
    if winograd_conv::applies(g, d, x.len() / d.image()) {
        winograd_conv::backward(x, weight, grad, relu_out, kept, need_dx, g, d)
    } else {
        backward_im2col(x, weight, grad, relu_out, need_dx, g, d)
    }
}

/// `conv(x [n, c, h, w], weight [o, c*kh*kw]) + bias [o]` → `[n, o, oh, ow]`, optionally
/// through a ReLU: one graph node per layer, so that candle's backprop (which adds every gradient
/// into a fresh zero tensor) touches each large activation once.
struct Conv2dOp {
    geometry: ConvGeometry,
    relu: bool,
    /// The orders of the input and of the output.
    orders: (ChannelOrder, ChannelOrder),
    /// Whether a backward will follow, so that the forward keeps what it can give it.
    keep: bool,
    /// The Winograd form's transformed inputs, from the forward to the backward: transforming
    /// them again was 7% of a training step (`winograd_conv::forward`).
    kept: Mutex<Option<CpuStorage>>,
}

impl Conv2dOp {
    fn dims(&self, x: &Shape, weight: &Shape) -> Result<Dims> {
        let (channels, h, w) = match self.orders.0 {
            ChannelOrder::First => x.dims4().map(|(_, c, h, w)| (c, h, w))?,
            ChannelOrder::Last => x.dims4().map(|(_, h, w, c)| (c, h, w))?,
        };
        let (out_channels, rows) = weight.dims2()?;
        let g = self.geometry;
        if rows != channels * g.kernel.0 * g.kernel.1 {
            candle_core::bail!("a {rows}-row weight for {channels} channels and a {:?} kernel", g.kernel)
        }
        let Some(output) = g.output((h, w)) else {
            candle_core::bail!("a {:?} kernel does not fit a {h}x{w} input", g.kernel)
        };
        let (input_order, output_order) = self.orders;
        Ok(Dims { channels, input: (h, w), output, out_channels, input_order, output_order })
    }
}

impl Drop for Conv2dOp {
    /// A forward with no backward (a validation batch's) gives its kept transforms back too.
    fn drop(&mut self) {
        if let Some(kept) = self.kept.get_mut().ok().and_then(Option::take) {
            recycle(kept);
        }
    }
}

impl CustomOp3 for Conv2dOp {
    fn name(&self) -> &'static str {
        "im2col-conv2d"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let d = self.dims(l1.shape(), l2.shape())?;
        let n = l1.shape().dims()[0];
        let shape = match d.output_order {
            ChannelOrder::First => Shape::from((n, d.out_channels, d.output.0, d.output.1)),
            ChannelOrder::Last => Shape::from((n, d.output.0, d.output.1, d.out_channels)),
        };
        let (g, relu, keep) = (&self.geometry, self.relu, self.keep);
        fn stored<T: WithDType>((out, kept): (Vec<T>, Option<Vec<T>>)) -> (CpuStorage, Option<CpuStorage>) {
            (T::to_cpu_storage_owned(out), kept.map(T::to_cpu_storage_owned))
        }
        let (out, kept) = match (s1, s2, s3) {
            (CpuStorage::F32(x), CpuStorage::F32(w), CpuStorage::F32(b)) => {
                stored(forward(contiguous(x, l1)?, contiguous(w, l2)?, contiguous(b, l3)?, relu, keep, g, &d))
            }
            (CpuStorage::F64(x), CpuStorage::F64(w), CpuStorage::F64(b)) => {
                stored(forward(contiguous(x, l1)?, contiguous(w, l2)?, contiguous(b, l3)?, relu, keep, g, &d))
            }
            _ => candle_core::bail!("the convolution supports f32 and f64, not {:?}", s1.dtype()),
        };
        // A poisoned lock only costs the backward the transforms again.
        if let Ok(mut slot) = self.kept.lock() {
            *slot = kept;
        }
        Ok((out, shape))
    }

    fn bwd(
        &self,
        x: &Tensor,
        weight: &Tensor,
        bias: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let d = self.dims(x.shape(), weight.shape())?;
        let relu_out = self.relu.then_some(res);
        // An input that is no variable and comes from none (the images) needs no gradient.
        let need_dx = x.track_op();
        // Taken, so that a second backward of the same graph transforms again.
        let kept = self.kept.lock().ok().and_then(|mut slot| slot.take());
        let grads = match x.dtype() {
            DType::F32 => gradients::<f32>(x, weight, grad, relu_out, kept.as_ref(), need_dx, &self.geometry, &d),
            DType::F64 => gradients::<f64>(x, weight, grad, relu_out, kept.as_ref(), need_dx, &self.geometry, &d),
            other => Err(candle_core::Error::Msg(format!("the convolution supports f32 and f64, not {other:?}"))),
        };
        if let Some(kept) = kept {
            recycle(kept);
        }
        let (dx, dw, db) = grads?;
        Ok((dx, Some(dw.reshape(weight.shape())?), Some(db.reshape(bias.shape())?)))
    }
}

/// The gradients of `x` (when `need_dx`), `weight` and `bias`, on the CPU.
#[allow(clippy::too_many_arguments)] // the backward's, as tensors
fn gradients<T: CpuFloat>(
    x: &Tensor,
    weight: &Tensor,
    grad: &Tensor,
    relu_out: Option<&Tensor>,
    kept: Option<&CpuStorage>,
    need_dx: bool,
    g: &ConvGeometry,
    d: &Dims,
) -> Result<(Option<Tensor>, Tensor, Tensor)> {
    let device = x.device();
    let kept = kept.map(T::cpu_storage_as_slice).transpose()?;
    let tensors: Vec<&Tensor> = [x, weight, grad].into_iter().chain(relu_out).collect();
    with_slices::<T, _>(&tensors, |v| {
        let grads = backward(v[0], v[1], v[2], v.get(3).copied(), kept, need_dx, g, d);
        let dx = grads.x.map(|dx| Tensor::from_vec(dx, x.shape(), device)).transpose()?;
        let dw = Tensor::from_vec(grads.weight, v[1].len(), device)?;
        let db = Tensor::from_vec(grads.bias, d.out_channels, device)?;
        Ok((dx, dw, db))
    })
}

/// A 2-D convolution layer with PyTorch's weight layout and names (`weight` `[out, in, kh, kw]`,
/// `bias` `[out]`) and candle_nn's initialisation, optionally followed by a ReLU.
#[derive(Clone, Debug)]
pub struct Conv {
    weight: Tensor,
    bias: Option<Tensor>,
    geometry: ConvGeometry,
    relu: bool,
}

impl Conv {
    /// `input` → `output` channels, with a bias unless `bias` is false (before a batch norm), and
    /// a ReLU after it when `relu`.
    pub fn new(
        input: usize,
        output: usize,
        geometry: ConvGeometry,
        bias: bool,
        relu: bool,
        vb: VarBuilder<'_>,
    ) -> Result<Self> {
        let (kh, kw) = geometry.kernel;
        let weight = vb.get_with_hints((output, input, kh, kw), "weight", candle_nn::init::DEFAULT_KAIMING_NORMAL)?;
        let bias = if bias {
            let bound = 1.0 / ((input * kh * kw) as f64).sqrt();
            Some(vb.get_with_hints(output, "bias", Init::Uniform { lo: -bound, up: bound })?)
        } else {
            None
        };
        Ok(Self { weight, bias, geometry, relu })
    }

    /// Its geometry.
    pub fn geometry(&self) -> ConvGeometry {
        self.geometry
    }

    /// `[n, in, h, w]` → `[n, out, oh, ow]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_ordered(x, (ChannelOrder::First, ChannelOrder::First))
    }

    /// [`Conv::forward`] with the input read and the output written in `orders` (`[n, h, w, in]`
    /// and `[n, oh, ow, out]` channels-last).
    pub fn forward_ordered(&self, x: &Tensor, orders: (ChannelOrder, ChannelOrder)) -> Result<Tensor> {
        let g = self.geometry;
        if x.device().is_cpu() && matches!(x.dtype(), DType::F32 | DType::F64) {
            let (o, c, kh, kw) = self.weight.dims4()?;
            let weight = self.weight.reshape((o, c * kh * kw))?;
            let bias = match &self.bias {
                Some(b) => b.clone(),
                None => Tensor::zeros(o, x.dtype(), x.device())?,
            };
            let keep = x.track_op() || weight.track_op() || bias.track_op();
            let op = Conv2dOp { geometry: g, relu: self.relu, orders, keep, kept: Mutex::new(None) };
            return x.contiguous()?.apply_op3(&weight, &bias, op);
        }
        if g.kernel.0 != g.kernel.1 || g.stride.0 != g.stride.1 || g.padding.0 != g.padding.1 {
            candle_core::bail!("off the CPU only square convolutions are supported, got {g:?}")
        }
        let x = match orders.0 {
            ChannelOrder::First => x.clone(),
            ChannelOrder::Last => x.permute((0, 3, 1, 2))?.contiguous()?,
        };
        let mut out = x.conv2d(&self.weight, g.padding.0, g.stride.0, 1, 1)?;
        if let Some(b) = &self.bias {
            out = out.broadcast_add(&b.reshape((1, (), 1, 1))?)?;
        }
        if self.relu {
            out = out.relu()?;
        }
        match orders.1 {
            ChannelOrder::First => Ok(out),
            ChannelOrder::Last => out.permute((0, 2, 3, 1))?.contiguous(),
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A deterministic pseudo-random sequence in [-1, 1].
    pub(crate) fn values(n: usize, seed: u64) -> Vec<f64> {
        let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (state >> 11) as f64 / (1u64 << 52) as f64 * 2.0 - 1.0
            })
            .collect()
    }

    pub(crate) fn assert_close(a: &[f64], b: &[f64], what: &str) {
        assert_eq!(a.len(), b.len(), "{what}: lengths");
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!((x - y).abs() <= 1e-10 * (1.0 + y.abs()), "{what}[{i}]: {x} against the reference's {y}");
        }
    }

    /// `n` images of `channels` channels and `size` pixels, from the other order into `order`.
    pub(crate) fn reordered(
        values: &[f64],
        n: usize,
        channels: usize,
        (h, w): (usize, usize),
        order: ChannelOrder,
    ) -> Vec<f64> {
        let mut out = vec![0.0; values.len()];
        for i in 0..n {
            for c in 0..channels {
                for p in 0..h * w {
                    let (first, last) = ((i * channels + c) * h * w + p, (i * h * w + p) * channels + c);
                    match order {
                        ChannelOrder::First => out[first] = values[last],
                        ChannelOrder::Last => out[last] = values[first],
                    }
                }
            }
        }
        out
    }

    #[test]
    fn every_pair_of_channel_orders_gives_the_channels_first_values_and_gradients() {
        use ChannelOrder::{First, Last};
        // Square and non-square kernels, strides 1 and 2, paddings 0-2, a 1x1 and a 1xk (the scan
        // encoder's) kernel.
        let cases = [
            (ConvGeometry::square(4, 2, 1), 3, 2, 5, (9, 10)),
            (ConvGeometry::square(3, 1, 1), 2, 4, 3, (6, 7)),
            (ConvGeometry::square(1, 1, 0), 2, 6, 3, (4, 5)),
            (ConvGeometry { kernel: (1, 3), stride: (1, 2), padding: (0, 0) }, 2, 3, 4, (1, 11)),
            (ConvGeometry { kernel: (3, 2), stride: (2, 1), padding: (2, 1) }, 3, 2, 2, (5, 4)),
        ];
        for (g, n, c, o, (h, w)) in cases {
            let output = g.output((h, w)).expect("fits");
            let (kh, kw) = g.kernel;
            let reference =
                Dims { channels: c, input: (h, w), output, out_channels: o, input_order: First, output_order: First };
            let x = values(n * c * h * w, 1);
            let weight = values(o * c * kh * kw, 2);
            let bias = values(o, 3);
            let y = forward_im2col(&x, &weight, &bias, true, &g, &reference);
            let grad = values(y.len(), 4);
            let theirs = backward_im2col(&x, &weight, &grad, Some(&y), true, &g, &reference);
            for (input_order, output_order) in [(First, Last), (Last, Last), (Last, First), (First, First)] {
                let d = Dims { input_order, output_order, ..reference };
                let what = format!("{g:?}, {input_order:?} -> {output_order:?}");
                let input = |v: &[f64]| if input_order == Last { reordered(v, n, c, (h, w), Last) } else { v.to_vec() };
                let output_of =
                    |v: &[f64]| if output_order == Last { reordered(v, n, o, output, Last) } else { v.to_vec() };
                let back = |v: &[f64], channels: usize, size: (usize, usize), order: ChannelOrder| {
                    if order == Last { reordered(v, n, channels, size, First) } else { v.to_vec() }
                };
                let ours = forward_im2col(&input(&x), &weight, &bias, true, &g, &d);
                assert_close(&back(&ours, o, output, output_order), &y, &format!("{what}: forward"));
                let grads = backward_im2col(&input(&x), &weight, &output_of(&grad), Some(&ours), true, &g, &d);
                let dx = back(grads.x.as_ref().expect("dx"), c, (h, w), input_order);
                assert_close(&dx, theirs.x.as_ref().expect("dx"), &format!("{what}: dx"));
                assert_close(&grads.weight, &theirs.weight, &format!("{what}: dW"));
                assert_close(&grads.bias, &theirs.bias, &format!("{what}: db"));
            }
        }
    }
}
