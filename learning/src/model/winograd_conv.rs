//! 4x4 stride-2 convolutions (the light image trunk's second and third) in Winograd's
//! minimal-filtering form F(3x3, 2x2): 16 products for every 9 outputs where im2col + gemm needs
//! 36, on the CPU, over channels-last activations.
//!
//! Why: the products of im2col + gemm were half of a training step, at the machine's best gemm
//! speed, so the goal (1.5x robomimic) needs fewer multiplications, not faster ones.
//!
//! A 4x4 stride-2 convolution over C channels is a 2x2 stride-1 convolution over 4C polyphase
//! channels ("space to depth"): the weight `w[2a+p][2b+q]` meets the input `x[2(y+a)+p][2(x+b)+q]`,
//! channel `(p, q, c)` holding the rows of parity `p` and the columns of parity `q`. Each 3x3
//! tile of that output is `Y = A^T [(G g G^T) ⊙ (B^T d B)] A` of its 4x4 input tile `d` (the
//! points 0, 1, -1 and infinity; Lavin and Gray, "Fast Algorithms for Convolutional Neural
//! Networks", 2016). Summed over channels, the 16 element-wise products become 16 matrix products
//! `M_xi = V_xi x U_xi` over every tile of a group of images. The backward uses the transforms'
//! adjoints with the same products: `dU_xi = V_xi^T x dM_xi` with `dM = A dY A^T`, and
//! `dV_xi = dM_xi x U_xi^T`, whose `B dV B^T` tiles add back into the input's gradient.
//!
//! Channels-last, every value of a transform is a whole vector of a pixel's channels, so the
//! transforms are contiguous vector arithmetic (channels-first they were scalar code over short
//! rows of tiles) and the products read their operands as stored. The transforms read each
//! image from a zero-padded copy per thread, where a polyphase pixel's two column phases are one
//! contiguous run, so no value tests the image's border.

use candle_core::WithDType;
use rayon::prelude::*;

use super::conv::{ChannelOrder, ConvGeometry, Dims, Gradients, masked_gradient, parallel_backward, per_thread};
use super::cpu_buffers::{CpuFloat, matrix, matrix_mut, parallel_zeros, product};

/// Values per transformed tile (4 x 4).
const XI: usize = 16;
/// Outputs per tile side.
const TILE: usize = 3;
/// Tiles per matrix product: enough rows for the products to run near their best speed; 64, 128
/// and 512 measured no faster (64 and 128 again with faer's products, session 30).
const TILES_PER_GROUP: usize = 256;

/// Fewest input channels: with fewer (the RGB images' 3, 12 polyphase channels) the products are
/// too thin to run fast and the transforms of the many tiles cost more than the products save
/// (measured 1.2-2x slower than im2col on the trunk's first layer).
const MIN_CHANNELS: usize = 16;
/// Fewest images per call: the weights' transform (1 ms for 64 -> 64 channels) is paid per call,
/// so a rollout's single image is faster through im2col.
const MIN_IMAGES: usize = 8;

/// The order the light trunk's activations take for a batch of `images` images: channels-last
/// where its 4x4 kernels take this form, channels-first otherwise.
pub(crate) fn light_trunk_order(images: usize) -> ChannelOrder {
    if images >= MIN_IMAGES { ChannelOrder::Last } else { ChannelOrder::First }
}

/// Whether this form computes a convolution of `images` images: a 4x4 stride-2 kernel between
/// channels-last activations, and enough channels and images for it to be faster than im2col.
pub(crate) fn applies(g: &ConvGeometry, d: &Dims, images: usize) -> bool {
    g.kernel == (4, 4)
        && g.stride == (2, 2)
        && d.input_order == ChannelOrder::Last
        && d.output_order == ChannelOrder::Last
        && d.channels >= MIN_CHANNELS
        && images >= MIN_IMAGES
}

// Layouts, all row-major with a tile's channels innermost: V and dV `[16][tiles][4c]`, M and dM
// `[16][tiles][o]` (one matrix per `xi`, a row per tile), U and dU `[16][4c][o]` (the weights).
// The polyphase channel `(p, q, c)` is `(2p + q) * c_in + c`, so that each phase of a tile is one
// contiguous vector of the input's channels, and the two phases of a row parity one run of 2c.
// Tile `(ty, tx)` of the group's `i`-th image is row `(i * tiles.0 + ty) * tiles.1 + tx`. A tile's
// transformed values are indexed `xi = 4 * row + column`.

/// The sizes of one call, in tiles.
#[derive(Clone, Copy, Debug)]
struct Tiling {
    /// Tiles per image along (rows, columns).
    tiles: (usize, usize),
    /// Polyphase channels, 4C.
    phases: usize,
    /// Images per group (one set of matrix products).
    group: usize,
}

impl Tiling {
    fn new(d: &Dims, images: usize) -> Self {
        let tiles = (d.output.0.div_ceil(TILE), d.output.1.div_ceil(TILE));
        let per_image = tiles.0 * tiles.1;
        // As many groups as the tiles ask for, a multiple of the threads so that each gets as many.
        let threads = rayon::current_num_threads();
        let groups = (images * per_image).div_ceil(TILES_PER_GROUP).div_ceil(threads) * threads;
        let group = images.div_ceil(groups.clamp(1, images.max(1))).max(1);
        Self { tiles, phases: 4 * d.channels, group }
    }

    fn per_image(&self) -> usize {
        self.tiles.0 * self.tiles.1
    }

    /// The tiles of the group's `image`-th image: each one's row in the products and its
    /// `(ty, tx)`.
    fn tiles_of(&self, image: usize) -> impl Iterator<Item = (usize, (usize, usize))> {
        let (th, tw) = self.tiles;
        (0..th * tw).map(move |k| (image * th * tw + k, (k / tw, k % tw)))
    }

    /// Tiles of a group: the rows of its products.
    fn rows(&self) -> usize {
        self.group * self.per_image()
    }

    /// Values of one group's transformed inputs V, `[16][tiles][4c]`.
    fn transformed_len(&self) -> usize {
        XI * self.rows() * self.phases
    }

    /// Values of every group's transformed inputs, as the forward keeps them.
    fn kept_len(&self, images: usize) -> usize {
        images.div_ceil(self.group) * self.transformed_len()
    }
}

/// `out = f(a, b)` element-wise over a vector of channels.
fn lanes<T: Copy>(out: &mut [T], a: &[T], b: &[T], f: impl Fn(T, T) -> T) {
    for ((o, &a), &b) in out.iter_mut().zip(a).zip(b) {
        *o = f(a, b);
    }
}

/// `out = f(a, b, c)` element-wise.
fn lanes3<T: Copy>(out: &mut [T], a: &[T], b: &[T], c: &[T], f: impl Fn(T, T, T) -> T) {
    for (((o, &a), &b), &c) in out.iter_mut().zip(a).zip(b).zip(c) {
        *o = f(a, b, c);
    }
}

/// `out += a` element-wise.
fn add_lanes<T: WithDType>(out: &mut [T], a: &[T]) {
    out.iter_mut().zip(a).for_each(|(o, &a)| *o += a);
}

/// `out += f(a, b, c)` element-wise.
fn add_lanes3<T: WithDType>(out: &mut [T], a: &[T], b: &[T], c: &[T], f: impl Fn(T, T, T) -> T) {
    for (((o, &a), &b), &c) in out.iter_mut().zip(a).zip(b).zip(c) {
        *o += f(a, b, c);
    }
}

/// The weights `[o, c*16]` (PyTorch's `[o, c, 4, 4]`) → U `[16][4c][o]`: `G g G^T` of each 2x2
/// polyphase weight, `G = [1 0; 1/2 1/2; 1/2 -1/2; 0 1]`.
fn transformed_weights<T: WithDType>(weight: &[T], d: &Dims) -> Vec<T> {
    let (o, c_in, cp) = (d.out_channels, d.channels, 4 * d.channels);
    let half = T::from_f64(0.5);
    let spread = |v: [T; 2]| [v[0], (v[0] + v[1]) * half, (v[0] - v[1]) * half, v[1]];
    let mut u = vec![T::zero(); XI * o * cp];
    // Output channels innermost, so that each of the 16 rows written is written in order (with
    // the channels outermost, every value was a store to another cache line: 5% of layer 3).
    for c in 0..c_in {
        for phase in 0..4 {
            let (p, q) = (phase / 2, phase % 2);
            let channel = phase * c_in + c;
            for (oc, k) in weight.chunks_exact(16).skip(c).step_by(c_in).enumerate() {
                let rows = [[k[p * 4 + q], k[p * 4 + 2 + q]], [k[(2 + p) * 4 + q], k[(2 + p) * 4 + 2 + q]]].map(spread);
                for (j, (&top, &bottom)) in rows[0].iter().zip(&rows[1]).enumerate() {
                    for (i, value) in spread([top, bottom]).into_iter().enumerate() {
                        let xi = 4 * i + j;
                        u[(xi * cp + channel) * o + oc] = value;
                    }
                }
            }
        }
    }
    u
}

/// dU `[16][4c][o]` → dW `[o, c*16]`: `G^T u G` of each transformed weight, back to its places in
/// the 4x4 kernel.
fn weight_gradient<T: WithDType>(du: &[T], d: &Dims) -> Vec<T> {
    let (o, c_in, cp) = (d.out_channels, d.channels, 4 * d.channels);
    let half = T::from_f64(0.5);
    let gather = |v: [T; 4]| [v[0] + (v[1] + v[2]) * half, (v[1] - v[2]) * half + v[3]];
    let mut dw = vec![T::zero(); o * c_in * 16];
    // Output channels innermost, as in `transformed_weights`: dU's rows read in order, and an
    // input channel's kernels (one cache line each) stay in cache across the four phases.
    for c in 0..c_in {
        for phase in 0..4 {
            let (p, q) = (phase / 2, phase % 2);
            for (oc, k) in dw.chunks_exact_mut(16).skip(c).step_by(c_in).enumerate() {
                let at = |xi: usize| du[(xi * cp + phase * c_in + c) * o + oc];
                let rows: [[T; 2]; 4] = std::array::from_fn(|i| gather(std::array::from_fn(|j| at(4 * i + j))));
                for b in 0..2 {
                    let column = gather([rows[0][b], rows[1][b], rows[2][b], rows[3][b]]);
                    for (a, &value) in column.iter().enumerate() {
                        k[(2 * a + p) * 4 + 2 * b + q] = value;
                    }
                }
            }
        }
    }
    dw
}

/// The zero-padded image the tiles read, `[rows][columns][c]`: `2 (3 tiles + 1)` pixels per axis
/// from the padding's first one, so that every value a tile reads is an offset, with no test for
/// the border. Its polyphase pixel `(Y, X)` is the two runs `[2Y + p][2X..2X + 2]` of `2c` values,
/// `p = 0, 1`: the phases `(p, 0)` and `(p, 1)` as the polyphase channels order them.
fn padded_size(t: &Tiling) -> (usize, usize) {
    (2 * (TILE * t.tiles.0 + 1), 2 * (TILE * t.tiles.1 + 1))
}

/// Values of one padded image.
fn padded_len(t: &Tiling, d: &Dims) -> usize {
    let (rows, columns) = padded_size(t);
    rows * columns * d.channels
}

/// The image's pixels that lie in the padded image: rows and columns from the first.
fn inside(t: &Tiling, g: &ConvGeometry, d: &Dims) -> (usize, usize) {
    let (rows, columns) = padded_size(t);
    (d.input.0.min(rows.saturating_sub(g.padding.0)), d.input.1.min(columns.saturating_sub(g.padding.1)))
}

/// Copies a channels-last image into the padded one's interior (its border stays as it is: zero).
fn pad<T: Copy>(image: &[T], padded: &mut [T], t: &Tiling, g: &ConvGeometry, d: &Dims) {
    let (c, w, columns) = (d.channels, d.input.1, padded_size(t).1);
    let (rows, run) = inside(t, g, d);
    for y in 0..rows {
        let to = ((y + g.padding.0) * columns + g.padding.1) * c;
        padded[to..to + run * c].copy_from_slice(&image[y * w * c..(y * w + run) * c]);
    }
}

/// The adjoint of [`pad`]: the padded image's interior into an image's gradient.
fn unpad<T: Copy>(padded: &[T], image: &mut [T], t: &Tiling, g: &ConvGeometry, d: &Dims) {
    let (c, w, columns) = (d.channels, d.input.1, padded_size(t).1);
    let (rows, run) = inside(t, g, d);
    for y in 0..rows {
        let from = ((y + g.padding.0) * columns + g.padding.1) * c;
        image[y * w * c..(y * w + run) * c].copy_from_slice(&padded[from..from + run * c]);
    }
}

/// Where the run of tile `(ty, tx)`'s value `(u, v)` for the rows of parity `p` starts in the
/// padded image.
fn run_start(t: &Tiling, d: &Dims, (ty, tx): (usize, usize), p: usize, (u, v): (usize, usize)) -> usize {
    ((2 * (TILE * ty + u) + p) * padded_size(t).1 + 2 * (TILE * tx + v)) * d.channels
}

/// V `[16][tiles][4c]` of a group of channels-last images (missing images' rows zero):
/// `B^T d B` of every 4x4 polyphase tile `d`, with `B^T = [1 0 -1 0; 0 1 1 0; 0 -1 1 0; 0 -1 0 1]`,
/// along y, then along x, two phases (a run of `2c` values) at a time. `scratch`: 32 vectors of
/// channels; `padded`: [`padded_len`] values, zero.
fn transformed_inputs<T: WithDType>(
    images: &[T],
    v: &mut [T],
    scratch: &mut [T],
    padded: &mut [T],
    t: &Tiling,
    g: &ConvGeometry,
    d: &Dims,
) {
    let (run, cp, rows) = (2 * d.channels, t.phases, t.rows());
    let rt = &mut scratch[..XI * run];
    for (i, image) in images.chunks_exact(d.image()).enumerate() {
        pad(image, padded, t, g, d);
        for (row, tile) in t.tiles_of(i) {
            for p in 0..2 {
                // Along y: rt[4 r + v] = (B^T d)[r][v].
                for vv in 0..4 {
                    let value = |u: usize| &padded[run_start(t, d, tile, p, (u, vv))..][..run];
                    let (d0, d1, d2, d3) = (value(0), value(1), value(2), value(3));
                    let mut out = rt.chunks_exact_mut(run).skip(vv).step_by(4);
                    let mut next = || out.next().expect("four rows");
                    lanes(next(), d0, d2, |a, b| a - b);
                    lanes(next(), d1, d2, |a, b| a + b);
                    lanes(next(), d2, d1, |a, b| a - b);
                    lanes(next(), d3, d1, |a, b| a - b);
                }
                // Along x, into V.
                for r in 0..4 {
                    let at = |j: usize| &rt[(4 * r + j) * run..(4 * r + j + 1) * run];
                    let (e0, e1, e2, e3) = (at(0), at(1), at(2), at(3));
                    let slot = |xi: usize| (xi * rows + row) * cp + p * run;
                    lanes(&mut v[slot(4 * r)..][..run], e0, e2, |a, b| a - b);
                    lanes(&mut v[slot(4 * r + 1)..][..run], e1, e2, |a, b| a + b);
                    lanes(&mut v[slot(4 * r + 2)..][..run], e2, e1, |a, b| a - b);
                    lanes(&mut v[slot(4 * r + 3)..][..run], e3, e1, |a, b| a - b);
                }
            }
        }
    }
    let present = images.len() / d.image() * t.per_image();
    for xi in 0..XI {
        v[(xi * rows + present) * cp..(xi + 1) * rows * cp].fill(T::zero());
    }
}

/// The outputs of a group's images from M `[16][tiles][o]`: `A^T m A` of every tile with
/// `A^T = [1 1 1 0; 0 1 -1 0; 0 1 1 1]` (along y, then along x), the bias added and the ReLU if
/// asked for. `scratch`: 4 vectors of output channels.
#[allow(clippy::too_many_arguments)] // one group's buffers and the call's sizes
fn outputs<T: WithDType>(m: &[T], out: &mut [T], bias: &[T], relu: bool, scratch: &mut [T], t: &Tiling, d: &Dims) {
    let (o, rows, (oh, ow)) = (d.out_channels, t.rows(), d.output);
    let s = &mut scratch[..4 * o];
    for (i, out) in out.chunks_exact_mut(o * oh * ow).enumerate() {
        for (row, (ty, tx)) in t.tiles_of(i) {
            let m = |xi: usize| &m[(xi * rows + row) * o..][..o];
            for r in 0..TILE.min(oh - TILE * ty) {
                for j in 0..4 {
                    let (m0, m1, m2, m3) = (m(j), m(4 + j), m(8 + j), m(12 + j));
                    let s = &mut s[j * o..(j + 1) * o];
                    match r {
                        0 => lanes3(s, m0, m1, m2, |a, b, c| a + b + c),
                        1 => lanes(s, m1, m2, |b, c| b - c),
                        _ => lanes3(s, m1, m2, m3, |b, c, d| b + c + d),
                    }
                }
                let (s0, s1, s2, s3) = (&s[..o], &s[o..2 * o], &s[2 * o..3 * o], &s[3 * o..]);
                let y = TILE * ty + r;
                for c in 0..TILE.min(ow - TILE * tx) {
                    let pixel = &mut out[(y * ow + TILE * tx + c) * o..][..o];
                    let finish = |v: T, b: T| {
                        let v = v + b;
                        if relu && v < T::zero() { T::zero() } else { v }
                    };
                    let values = pixel.iter_mut().zip(bias).zip(s0.iter().zip(s1)).zip(s2.iter().zip(s3));
                    for (((out, &b), (&z0, &z1)), (&z2, &z3)) in values {
                        *out = finish(
                            match c {
                                0 => z0 + z1 + z2,
                                1 => z1 - z2,
                                _ => z1 + z2 + z3,
                            },
                            b,
                        );
                    }
                }
            }
        }
    }
}

/// `out[i] = conv(x[i]) + bias`, then the ReLU if asked for, for every channels-last image; with
/// `keep`, also the transformed inputs V of every group, `[group][16][tiles][4c]`, for
/// [`backward`] (which would otherwise transform the same inputs again).
pub(crate) fn forward<T: CpuFloat>(
    x: &[T],
    weight: &[T],
    bias: &[T],
    relu: bool,
    keep: bool,
    g: &ConvGeometry,
    d: &Dims,
) -> (Vec<T>, Option<Vec<T>>) {
    let images = x.len() / d.image();
    let t = Tiling::new(d, images);
    let (o, cp, rows) = (d.out_channels, t.phases, t.rows());
    let u = transformed_weights(weight, d);
    let out_len = o * d.output.0 * d.output.1;
    let mut out = parallel_zeros(images * out_len);
    let one_group = |v: &mut [T], s: &mut ForwardScratch<T>, out: &mut [T], inputs: &[T]| {
        transformed_inputs(inputs, v, &mut s.vectors, &mut s.padded, &t, g, d);
        for xi in 0..XI {
            let m = matrix_mut(&mut s.m[xi * rows * o..(xi + 1) * rows * o], rows, o);
            let v = matrix(&v[xi * rows * cp..(xi + 1) * rows * cp], rows, cp);
            product(m, false, v, matrix(&u[xi * cp * o..(xi + 1) * cp * o], cp, o));
        }
        outputs(&s.m, out, bias, relu, &mut s.vectors, &t, d);
    };
    let groups = out.par_chunks_mut(t.group * out_len).zip(x.par_chunks(t.group * d.image()));
    let min_len = per_thread(images.div_ceil(t.group));
    let zeros = |n| vec![T::zero(); n];
    let scratch =
        || ForwardScratch { m: zeros(XI * rows * o), vectors: zeros(vectors_len(d)), padded: zeros(padded_len(&t, d)) };
    if keep {
        let mut kept = T::pool().take(t.kept_len(images));
        groups
            .zip(kept.par_chunks_mut(t.transformed_len()))
            .with_min_len(min_len)
            .for_each_init(scratch, |s, ((out, inputs), v)| one_group(v, s, out, inputs));
        (out, Some(kept))
    } else {
        groups.with_min_len(min_len).for_each_init(
            || (zeros(t.transformed_len()), scratch()),
            |(v, s), (out, inputs)| one_group(v, s, out, inputs),
        );
        (out, None)
    }
}

/// Values of the transforms' vectors: 32 of input channels (16 runs of two phases) or 13 of
/// output channels.
fn vectors_len(d: &Dims) -> usize {
    (2 * XI * d.channels).max(13 * d.out_channels)
}

/// Per-thread scratch buffers of [`forward`].
struct ForwardScratch<T> {
    /// One group's products M.
    m: Vec<T>,
    /// Vectors of channels for the transforms.
    vectors: Vec<T>,
    /// One image, zero-padded ([`padded_size`]).
    padded: Vec<T>,
}

/// Per-thread sums and scratch buffers of [`backward`].
struct BackwardScratch<T> {
    du: Vec<T>,
    db: Vec<T>,
    v: Vec<T>,
    dm: Vec<T>,
    dv: Vec<T>,
    /// One image's output gradient with the ReLU's mask.
    masked: Vec<T>,
    /// Vectors of channels for the transforms.
    vectors: Vec<T>,
    /// One image, zero-padded ([`padded_size`]), when the forward kept no V.
    padded: Vec<T>,
    /// One image's gradient, padded as the image.
    padded_dx: Vec<T>,
}

/// dM `[16][tiles][o]` of a group's masked output gradients (the bias sums added into `db`):
/// `A dY A^T` with `A = [1 0 0; 1 1 1; 1 -1 1; 0 0 1]`, along y, then along x. Missing images' rows
/// are zero.
fn transformed_output_gradients<T: WithDType>(
    grad: &[T],
    relu_out: Option<&[T]>,
    s: &mut BackwardScratch<T>,
    t: &Tiling,
    d: &Dims,
) {
    let (o, rows, (oh, ow)) = (d.out_channels, t.rows(), d.output);
    let out_len = o * oh * ow;
    let images = grad.len() / out_len;
    let BackwardScratch { db, dm, masked, vectors, .. } = s;
    let (zero, rest) = vectors.split_at_mut(o);
    zero.fill(T::zero());
    // e[4 * column + r] = (A dY)[r][column] for the tile's three columns.
    let e = &mut rest[..12 * o];
    for (i, dy) in grad.chunks_exact(out_len).enumerate() {
        let relu_out = relu_out.map(|y| &y[i * out_len..(i + 1) * out_len]);
        masked_gradient(dy, relu_out, masked, db, ChannelOrder::Last);
        for (row, (ty, tx)) in t.tiles_of(i) {
            let at = |r: usize, c: usize| {
                let (y, x) = (TILE * ty + r, TILE * tx + c);
                if y < oh && x < ow { &masked[(y * ow + x) * o..][..o] } else { &*zero }
            };
            for c in 0..TILE {
                let (g0, g1, g2) = (at(0, c), at(1, c), at(2, c));
                let mut out = e[4 * c * o..(4 * c + 4) * o].chunks_exact_mut(o);
                let mut next = || out.next().expect("four rows");
                next().copy_from_slice(g0);
                lanes3(next(), g0, g1, g2, |a, b, c| a + b + c);
                lanes3(next(), g0, g1, g2, |a, b, c| a - b + c);
                next().copy_from_slice(g2);
            }
            for r in 0..4 {
                let at = |c: usize| &e[(4 * c + r) * o..(4 * c + r + 1) * o];
                let (e0, e1, e2) = (at(0), at(1), at(2));
                let slot = |xi: usize| (xi * rows + row) * o;
                dm[slot(4 * r)..][..o].copy_from_slice(e0);
                lanes3(&mut dm[slot(4 * r + 1)..][..o], e0, e1, e2, |a, b, c| a + b + c);
                lanes3(&mut dm[slot(4 * r + 2)..][..o], e0, e1, e2, |a, b, c| a - b + c);
                dm[slot(4 * r + 3)..][..o].copy_from_slice(e2);
            }
        }
    }
    for xi in 0..XI {
        dm[(xi * rows + images * t.per_image()) * o..(xi + 1) * rows * o].fill(T::zero());
    }
}

/// dx of a group's channels-last images from dV `[16][tiles][4c]`: `B e B^T` of every tile
/// (along x, then along y) added into the padded image's values it read, then its interior into
/// dx. `scratch`: 32 vectors of channels; `padded`: [`padded_len`] values.
#[allow(clippy::too_many_arguments)] // the transform's buffers and the call's sizes
fn input_gradients<T: WithDType>(
    dv: &[T],
    dx: &mut [T],
    scratch: &mut [T],
    padded: &mut [T],
    t: &Tiling,
    g: &ConvGeometry,
    d: &Dims,
) {
    let (run, cp, rows) = (2 * d.channels, t.phases, t.rows());
    let f = &mut scratch[..XI * run];
    for (i, image) in dx.chunks_exact_mut(d.image()).enumerate() {
        padded.fill(T::zero());
        for (row, tile) in t.tiles_of(i) {
            for p in 0..2 {
                // Along x: f[4 r + v] = (e B^T)[r][v].
                for r in 0..4 {
                    let e = |j: usize| &dv[((4 * r + j) * rows + row) * cp + p * run..][..run];
                    let (e0, e1, e2, e3) = (e(0), e(1), e(2), e(3));
                    let mut out = f[4 * r * run..(4 * r + 4) * run].chunks_exact_mut(run);
                    let mut next = || out.next().expect("four columns");
                    next().copy_from_slice(e0);
                    lanes3(next(), e1, e2, e3, |b, c, d| b - c - d);
                    lanes3(next(), e0, e1, e2, |a, b, c| b + c - a);
                    next().copy_from_slice(e3);
                }
                // Along y, each added into the run it read.
                for vv in 0..4 {
                    let at = |r: usize| &f[(4 * r + vv) * run..(4 * r + vv + 1) * run];
                    let (f0, f1, f2, f3) = (at(0), at(1), at(2), at(3));
                    let start = |u: usize| run_start(t, d, tile, p, (u, vv));
                    add_lanes(&mut padded[start(0)..][..run], f0);
                    add_lanes3(&mut padded[start(1)..][..run], f1, f2, f3, |b, c, d| b - c - d);
                    add_lanes3(&mut padded[start(2)..][..run], f0, f1, f2, |a, b, c| b + c - a);
                    add_lanes(&mut padded[start(3)..][..run], f3);
                }
            }
        }
        unpad(padded, image, t, g, d);
    }
}

/// The gradients given the output's, `grad` (and the output `relu_out` when a ReLU followed),
/// with the transformed inputs the forward `kept`, or transforming them again.
#[allow(clippy::too_many_arguments)] // the im2col backward's, and what the forward kept
pub(crate) fn backward<T: CpuFloat>(
    x: &[T],
    weight: &[T],
    grad: &[T],
    relu_out: Option<&[T]>,
    kept: Option<&[T]>,
    need_dx: bool,
    g: &ConvGeometry,
    d: &Dims,
) -> Gradients<T> {
    let images = x.len() / d.image();
    let t = Tiling::new(d, images);
    let (o, cp, rows) = (d.out_channels, t.phases, t.rows());
    let u = transformed_weights(weight, d);
    // Kept by a forward that grouped the images the same way (the same number of threads).
    let kept = kept.filter(|kept| kept.len() == t.kept_len(images));
    let out_len = o * d.output.0 * d.output.1;
    let zeros = |n| vec![T::zero(); n];
    let scratch = || BackwardScratch {
        du: zeros(XI * cp * o),
        db: zeros(o),
        v: if kept.is_some() { Vec::new() } else { zeros(t.transformed_len()) },
        dm: zeros(XI * rows * o),
        dv: if need_dx { zeros(XI * rows * cp) } else { Vec::new() },
        masked: zeros(out_len),
        vectors: zeros(vectors_len(d)),
        padded: if kept.is_some() { Vec::new() } else { zeros(padded_len(&t, d)) },
        padded_dx: if need_dx { zeros(padded_len(&t, d)) } else { Vec::new() },
    };
    let step = |mut s: BackwardScratch<T>, (k, dx): (usize, Option<&mut [T]>)| {
        let group = k * t.group..(k * t.group + t.group).min(images);
        let outputs = group.start * out_len..group.end * out_len;
        let relu_out = relu_out.map(|y| &y[outputs.clone()]);
        transformed_output_gradients(&grad[outputs], relu_out, &mut s, &t, d);
        let v = match kept {
            Some(kept) => &kept[k * t.transformed_len()..][..t.transformed_len()],
            None => {
                let inputs = &x[group.start * d.image()..group.end * d.image()];
                transformed_inputs(inputs, &mut s.v, &mut s.vectors, &mut s.padded, &t, g, d);
                &s.v
            }
        };
        for xi in 0..XI {
            // dU_xi += V_xi^T dM_xi, dV_xi = dM_xi U_xi^T.
            let dm = matrix(&s.dm[xi * rows * o..(xi + 1) * rows * o], rows, o);
            let v = matrix(&v[xi * rows * cp..(xi + 1) * rows * cp], rows, cp);
            product(matrix_mut(&mut s.du[xi * cp * o..(xi + 1) * cp * o], cp, o), true, v.transpose(), dm);
            if need_dx {
                let dv = matrix_mut(&mut s.dv[xi * rows * cp..(xi + 1) * rows * cp], rows, cp);
                product(dv, false, dm, matrix(&u[xi * cp * o..(xi + 1) * cp * o], cp, o).transpose());
            }
        }
        if let Some(dx) = dx {
            input_gradients(&s.dv, dx, &mut s.vectors, &mut s.padded_dx, &t, g, d);
        }
        s
    };
    let dx_len = need_dx.then_some((x.len(), t.group * d.image()));
    let (dx, (du, db)) = parallel_backward(images.div_ceil(t.group), dx_len, scratch, step, |s| (s.du, s.db));
    Gradients { x: dx, weight: weight_gradient(&du, d), bias: db }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::conv::tests::{assert_close, reordered, values};
    use crate::model::conv::{self, ChannelOrder::First, ChannelOrder::Last};
    use crate::model::cpu_buffers::Pooled as _;

    #[test]
    fn the_winograd_form_matches_im2col_in_values_and_gradients() {
        // Sizes whose outputs fill the last tile, leave it partial, or are smaller than one tile;
        // padding 0, 1 and 2; odd and even inputs; several groups per call, the last one short.
        let cases = [
            (1, 2, 3, (10, 12), 1),
            (5, 3, 4, (9, 11), 1),
            (3, 2, 2, (7, 8), 0),
            (2, 1, 3, (4, 5), 2),
            (41, 3, 2, (6, 6), 1),
            (9, 16, 7, (13, 17), 1),
        ];
        for (n, c, o, (h, w), pad) in cases {
            let g = ConvGeometry::square(4, 2, pad);
            let output = g.output((h, w)).expect("fits");
            let ours =
                Dims { channels: c, input: (h, w), output, out_channels: o, input_order: Last, output_order: Last };
            let reference = Dims { input_order: First, output_order: First, ..ours };
            let x = values(n * c * h * w, 1);
            let x_last = reordered(&x, n, c, (h, w), Last);
            let weight = values(o * c * 16, 2);
            let bias = values(o, 3);
            let first =
                |values: &[f64], channels: usize, size: (usize, usize)| reordered(values, n, channels, size, First);
            for relu in [false, true] {
                // The kept transforms come from the pool: one left holding NaNs must not show.
                f64::pool().give(vec![f64::NAN; Tiling::new(&ours, n).kept_len(n)]);
                let (y, kept) = forward(&x_last, &weight, &bias, relu, true, &g, &ours);
                let theirs = conv::forward_im2col(&x, &weight, &bias, relu, &g, &reference);
                assert_close(&first(&y, o, output), &theirs, "forward");
                assert_eq!(forward(&x_last, &weight, &bias, relu, false, &g, &ours), (y.clone(), None), "kept or not");
                let grad = values(y.len(), 4);
                let relu_out = relu.then_some(y.as_slice());
                let reference_out = relu.then(|| first(&y, o, output));
                let theirs = conv::backward_im2col(
                    &x,
                    &weight,
                    &first(&grad, o, output),
                    reference_out.as_deref(),
                    true,
                    &g,
                    &reference,
                );
                // With the forward's transformed inputs, with them transformed again, and with
                // a kept buffer of another grouping (ignored).
                let other_grouping = kept.as_ref().map(|kept| kept[..kept.len() / 2].to_vec());
                for kept in [kept.as_deref(), None, other_grouping.as_deref()] {
                    let grads = backward(&x_last, &weight, &grad, relu_out, kept, true, &g, &ours);
                    let dx = first(grads.x.as_ref().expect("dx"), c, (h, w));
                    assert_close(&dx, theirs.x.as_ref().expect("dx"), "dx");
                    assert_close(&grads.weight, &theirs.weight, "dW");
                    assert_close(&grads.bias, &theirs.bias, "db");
                    let without_dx = backward(&x_last, &weight, &grad, relu_out, kept, false, &g, &ours);
                    assert!(without_dx.x.is_none());
                    assert_close(&without_dx.weight, &theirs.weight, "dW without dx");
                }
            }
        }
    }

    #[test]
    fn the_f32_form_stays_within_1e_5_of_the_exact_convolution() {
        // The second layer's shape at a quarter of its channels, inputs non-negative as after a
        // ReLU: the transforms' roundings in f32 against im2col in f64.
        let (n, c, o, (h, w)) = (8, 16, 16, (42, 56));
        let g = ConvGeometry::square(4, 2, 1);
        let output = g.output((h, w)).expect("fits");
        let ours = Dims { channels: c, input: (h, w), output, out_channels: o, input_order: Last, output_order: Last };
        let reference = Dims { input_order: First, output_order: First, ..ours };
        let x: Vec<f64> = values(n * c * h * w, 1).iter().map(|v| v.abs()).collect();
        let weight: Vec<f64> = values(o * c * 16, 2).iter().map(|v| 0.1 * v).collect();
        let bias = values(o, 3);
        let grad = values(n * o * output.0 * output.1, 4);
        let to_f32 = |v: &[f64]| v.iter().map(|&v| v as f32).collect::<Vec<_>>();
        let x_last = to_f32(&reordered(&x, n, c, (h, w), Last));
        let (y, _) = forward(&x_last, &to_f32(&weight), &to_f32(&bias), false, false, &g, &ours);
        let grads = backward(&x_last, &to_f32(&weight), &to_f32(&grad), None, None, true, &g, &ours);
        let exact_y = conv::forward_im2col(&x, &weight, &bias, false, &g, &reference);
        let exact =
            conv::backward_im2col(&x, &weight, &reordered(&grad, n, o, output, First), None, true, &g, &reference);
        let first = |v: &[f32], channels, size| {
            let v: Vec<f64> = v.iter().map(|&v| f64::from(v)).collect();
            reordered(&v, n, channels, size, First)
        };
        let relative = |ours: &[f64], exact: &[f64], what: &str| {
            let scale = exact.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let error = ours.iter().zip(exact).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            assert!(error < 1e-5 * scale, "{what}: error {error:e} of {scale:e}");
        };
        relative(&first(&y, o, output), &exact_y, "forward");
        relative(&first(grads.x.as_ref().expect("dx"), c, (h, w)), exact.x.as_ref().expect("dx"), "dx");
        let dw: Vec<f64> = grads.weight.iter().map(|&v| f64::from(v)).collect();
        relative(&dw, &exact.weight, "dW");
    }
}
