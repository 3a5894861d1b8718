//! 4x4 stride-2 convolutions (the light image trunk's second and third) in Winograd's
//! minimal-filtering form F(3x3, 2x2): 16 products for every 9 outputs where im2col + gemm needs
//! 36, on the CPU.
//!
//! Why: the products of im2col + gemm were half of a training step, at the machine's best gemm
//! speed, so the goal (1.5x robomimic) needs fewer multiplications, not faster ones.
//!
//! A 4x4 stride-2 convolution over C channels is a 2x2 stride-1 convolution over 4C polyphase
//! channels ("space to depth"): the weight `w[2a+p][2b+q]` meets the input `x[2(y+a)+p][2(x+b)+q]`,
//! channel `(c, p, q)` holding the rows of parity `p` and the columns of parity `q`. Each 3x3
//! tile of that output is `Y = A^T [(G g G^T) ⊙ (B^T d B)] A` of its 4x4 input tile `d` (the
//! points 0, 1, -1 and infinity; Lavin and Gray, "Fast Algorithms for Convolutional Neural
//! Networks", 2016). Summed over channels, the 16 element-wise products become 16 matrix products
//! `M_xi = U_xi x V_xi` over every tile of a group of images. The backward uses the transforms'
//! adjoints with the same products: `dU_xi = dM_xi x V_xi^T` with `dM = A dY A^T`, and
//! `dV_xi = U_xi^T x dM_xi`, whose `B dV B^T` tiles add back into the input's gradient.

use candle_core::WithDType;
use rayon::prelude::*;

use super::conv::{ConvGeometry, Dims, Gradients, parallel_backward, per_thread};
use super::cpu_buffers::{lane_sum, transpose, view, view_mut};

/// Values per transformed tile (4 x 4).
const XI: usize = 16;
/// Outputs per tile side.
const TILE: usize = 3;
/// Tiles per matrix product: enough columns for the products to run near their best speed (79
/// GFLOP/s a core here); 64, 128 and 512 measured no faster.
const TILES_PER_GROUP: usize = 256;

/// Fewest input channels: with fewer (the RGB images' 3, 12 polyphase channels) the products are
/// too thin to run fast and the transforms of the many tiles cost more than the products save
/// (measured 1.2-2x slower than im2col on the trunk's first layer).
const MIN_CHANNELS: usize = 16;
/// Fewest images per call: the weights' transform (1 ms for 64 -> 64 channels) is paid per call,
/// so a rollout's single image is faster through im2col.
const MIN_IMAGES: usize = 8;

/// Whether this form computes a convolution of `images` images: a 4x4 stride-2 kernel, and enough
/// channels and images for it to be faster than im2col.
pub(crate) fn applies(g: &ConvGeometry, d: &Dims, images: usize) -> bool {
    g.kernel == (4, 4) && g.stride == (2, 2) && d.channels >= MIN_CHANNELS && images >= MIN_IMAGES
}

// Layouts, all row-major with the tiles of a group (`columns`) innermost, so that every transform
// works on whole rows of tiles (vectorised) and every product reads its operands as stored:
// U `[16][o][4c]` and U^T `[16][4c][o]` (the weights), V and dV `[16][4c][columns]`, M and dM
// `[16][o][columns]`, dU `[16][4c][o]`. Tile `(ty, tx)` of the group's `i`-th image is column
// `(ty * group + i) * tiles.1 + tx`: a row of tiles of every image of the group is one contiguous
// run, so that the transforms' loops are long. A tile's transformed values are indexed
// `xi = 4 * row + column`.

/// The sizes of one call, in tiles.
#[derive(Clone, Copy, Debug)]
struct Tiling {
    /// Tiles per image along (rows, columns).
    tiles: (usize, usize),
    /// Polyphase channels, 4C.
    phases: usize,
    /// Images per group (one set of matrix products).
    group: usize,
    padding: (usize, usize),
}

impl Tiling {
    fn new(g: &ConvGeometry, d: &Dims, images: usize) -> Self {
        let tiles = (d.output.0.div_ceil(TILE), d.output.1.div_ceil(TILE));
        let per_image = tiles.0 * tiles.1;
        // As many groups as the tiles ask for, a multiple of the threads so that each gets as many.
        let threads = rayon::current_num_threads();
        let groups = (images * per_image).div_ceil(TILES_PER_GROUP).div_ceil(threads) * threads;
        let group = images.div_ceil(groups.clamp(1, images.max(1))).max(1);
        Self { tiles, phases: 4 * d.channels, group, padding: g.padding }
    }

    fn per_image(&self) -> usize {
        self.tiles.0 * self.tiles.1
    }

    fn columns(&self) -> usize {
        self.group * self.per_image()
    }

    /// Values of one group's transformed inputs V, `[16][4c][columns]`.
    fn transformed_len(&self) -> usize {
        XI * self.phases * self.columns()
    }

    /// Values of every group's transformed inputs, as the forward keeps them.
    fn kept_len(&self, images: usize) -> usize {
        images.div_ceil(self.group) * self.transformed_len()
    }

    /// Columns of one row of tiles over the group's images.
    fn run(&self) -> usize {
        self.group * self.tiles.1
    }

    /// The padded input the tiles read, (rows, columns): 6 per tile and 2 more.
    fn patch(&self) -> (usize, usize) {
        (2 * TILE * self.tiles.0 + 2, 2 * TILE * self.tiles.1 + 2)
    }
}

/// `out[t] = f(a[t], b[t])` over a row of tiles (a loop the compiler vectorises).
fn rowwise<T: Copy>(out: &mut [T], a: &[T], b: &[T], f: impl Fn(T, T) -> T) {
    for ((o, &a), &b) in out.iter_mut().zip(a).zip(b) {
        *o = f(a, b);
    }
}

/// `out[t] = f(a[t], b[t], c[t])`.
fn rowwise3<T: Copy>(out: &mut [T], a: &[T], b: &[T], c: &[T], f: impl Fn(T, T, T) -> T) {
    for (((o, &a), &b), &c) in out.iter_mut().zip(a).zip(b).zip(c) {
        *o = f(a, b, c);
    }
}

/// The weights `[o, c*16]` (PyTorch's `[o, c, 4, 4]`) → U `[16][o][4c]`, or U^T `[16][4c][o]`
/// when `transposed`: `G g G^T` of each 2x2 polyphase weight, `G = [1 0; 1/2 1/2; 1/2 -1/2; 0 1]`.
fn transformed_weights<T: WithDType>(weight: &[T], d: &Dims, transposed: bool) -> Vec<T> {
    let (o, cp) = (d.out_channels, 4 * d.channels);
    let half = T::from_f64(0.5);
    let spread = |v: [T; 2]| [v[0], (v[0] + v[1]) * half, (v[0] - v[1]) * half, v[1]];
    let mut u = vec![T::zero(); XI * o * cp];
    for (oc, w) in weight.chunks_exact(d.channels * 16).enumerate() {
        for (c, k) in w.chunks_exact(16).enumerate() {
            for phase in 0..4 {
                let (p, q) = (phase / 2, phase % 2);
                let rows = [[k[p * 4 + q], k[p * 4 + 2 + q]], [k[(2 + p) * 4 + q], k[(2 + p) * 4 + 2 + q]]].map(spread);
                for (j, (&top, &bottom)) in rows[0].iter().zip(&rows[1]).enumerate() {
                    for (i, value) in spread([top, bottom]).into_iter().enumerate() {
                        let xi = 4 * i + j;
                        let at = if transposed {
                            (xi * cp + 4 * c + phase) * o + oc
                        } else {
                            (xi * o + oc) * cp + 4 * c + phase
                        };
                        u[at] = value;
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
    let (o, cp) = (d.out_channels, 4 * d.channels);
    let half = T::from_f64(0.5);
    let gather = |v: [T; 4]| [v[0] + (v[1] + v[2]) * half, (v[1] - v[2]) * half + v[3]];
    let mut dw = vec![T::zero(); o * d.channels * 16];
    for (oc, k) in dw.chunks_exact_mut(d.channels * 16).enumerate() {
        for (c, k) in k.chunks_exact_mut(16).enumerate() {
            for phase in 0..4 {
                let (p, q) = (phase / 2, phase % 2);
                let at = |xi: usize| du[(xi * cp + 4 * c + phase) * o + oc];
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

/// Per-thread buffers of the transforms.
struct TransformScratch<T> {
    /// One padded input row.
    padded: Vec<T>,
    /// Every padded row of a channel of the group's images transformed along x,
    /// `[row][q][4][run]`; in the backward, the padded planes of a channel's gradient,
    /// `[image][row][column]`.
    rows: Vec<T>,
    /// A row of tiles' partial transforms, `[4][4][run]`.
    partial: Vec<T>,
}

impl<T: WithDType> TransformScratch<T> {
    fn new(t: &Tiling) -> Self {
        let (ph, pw) = t.patch();
        Self {
            padded: vec![T::zero(); pw],
            rows: vec![T::zero(); ph * (8 * t.run()).max(t.group * pw)],
            partial: vec![T::zero(); XI * t.run()],
        }
    }
}

/// V `[16][4c][columns]` of a group of images `[n, c, h, w]` (missing images' columns are left
/// as they were: their gradients are zero). `B^T d B` of every 4x4 polyphase tile `d`, with
/// `B^T = [1 0 -1 0; 0 1 1 0; 0 -1 1 0; 0 -1 0 1]`: along x for every padded row, then along y
/// for every row of tiles.
fn transformed_inputs<T: WithDType>(images: &[T], v: &mut [T], s: &mut TransformScratch<T>, t: &Tiling, d: &Dims) {
    let (columns, cp, (th, tw), run) = (t.columns(), t.phases, t.tiles, t.run());
    let ((h, w), (ph, pw), (pad_y, pad_x)) = (d.input, t.patch(), t.padding);
    let row_len = 8 * run;
    for c in 0..d.channels {
        for r in 0..ph {
            let out = &mut s.rows[r * row_len..(r + 1) * row_len];
            let Some(y) = r.checked_sub(pad_y).filter(|&y| y < h) else {
                out.fill(T::zero());
                continue;
            };
            for (i, image) in images.chunks_exact(d.image()).enumerate() {
                let plane = &image[c * h * w..(c + 1) * h * w];
                s.padded.fill(T::zero());
                let n = w.min(pw.saturating_sub(pad_x));
                s.padded[pad_x..pad_x + n].copy_from_slice(&plane[y * w..y * w + n]);
                for q in 0..2 {
                    let segment = |k: usize| (4 * q + k) * run + i * tw;
                    let (r0, rest) = out[segment(0)..].split_at_mut(run);
                    let (r1, rest) = rest.split_at_mut(run);
                    let (r2, r3) = rest.split_at_mut(run);
                    // A tile's polyphase columns 0..4 are d[0], d[2], d[4] and the next tile's d[0].
                    let d = &s.padded[q..];
                    let tiles = d.chunks_exact(2 * TILE).zip(d[2 * TILE..].iter().step_by(2 * TILE));
                    let outs = r0[..tw].iter_mut().zip(&mut r1[..tw]).zip(r2[..tw].iter_mut().zip(&mut r3[..tw]));
                    for ((d, &next), ((r0, r1), (r2, r3))) in tiles.zip(outs) {
                        *r0 = d[0] - d[4];
                        *r1 = d[2] + d[4];
                        *r2 = d[4] - d[2];
                        *r3 = next - d[2];
                    }
                }
            }
        }
        for ty in 0..th {
            for phase in 0..4 {
                let (p, q) = (phase / 2, phase % 2);
                for j in 0..4 {
                    let at = |u: usize| &s.rows[(2 * TILE * ty + 2 * u + p) * row_len + (4 * q + j) * run..][..run];
                    let (a, b, c2, c3) = (at(0), at(1), at(2), at(3));
                    let slot = |xi: usize| (xi * cp + 4 * c + phase) * columns + ty * run;
                    rowwise(&mut v[slot(j)..][..run], a, c2, |a, c| a - c);
                    rowwise(&mut v[slot(4 + j)..][..run], b, c2, |b, c| b + c);
                    rowwise(&mut v[slot(8 + j)..][..run], c2, b, |c, b| c - b);
                    rowwise(&mut v[slot(12 + j)..][..run], c3, b, |d, b| d - b);
                }
            }
        }
    }
}

/// `out[i] = conv(x[i]) + bias`, then the ReLU if asked for, for every image; with `keep`, also
/// the transformed inputs V of every group, `[group][16][4c][columns]`, for [`backward`] (which
/// would otherwise transform the same inputs again).
pub(crate) fn forward<T: WithDType + nalgebra::RealField>(
    x: &[T],
    weight: &[T],
    bias: &[T],
    relu: bool,
    keep: bool,
    g: &ConvGeometry,
    d: &Dims,
) -> (Vec<T>, Option<Vec<T>>) {
    let images = x.len() / d.image();
    let t = Tiling::new(g, d, images);
    let (o, cp, columns, (th, tw)) = (d.out_channels, t.phases, t.columns(), t.tiles);
    let u = transformed_weights(weight, d, false);
    let (oh, ow) = d.output;
    let plane = oh * ow;
    let mut out = vec![T::zero(); images * o * plane];
    let one_group = |v: &mut [T], m: &mut [T], s: &mut TransformScratch<T>, out: &mut [T], inputs: &[T]| {
        transformed_inputs(inputs, v, s, &t, d);
        for xi in 0..XI {
            view_mut(&mut m[xi * o * columns..(xi + 1) * o * columns], columns, o).gemm(
                T::one(),
                &view(&v[xi * cp * columns..(xi + 1) * cp * columns], columns, cp),
                &view(&u[xi * o * cp..(xi + 1) * o * cp], cp, o),
                T::zero(),
            );
        }
        // A^T m A with A^T = [1 1 1 0; 0 1 -1 0; 0 1 1 1]: along y for a row of tiles,
        // then along x tile by tile, with the bias and the ReLU.
        let run = t.run();
        for (oc, &b) in bias.iter().enumerate() {
            for ty in 0..th {
                let at = |xi: usize| &m[(xi * o + oc) * columns + ty * run..][..run];
                for j in 0..4 {
                    let (m0, m1, m2, m3) = (at(j), at(4 + j), at(8 + j), at(12 + j));
                    let slot = |r: usize| (4 * r + j) * run;
                    rowwise3(&mut s.partial[slot(0)..][..run], m0, m1, m2, |a, b, c| a + b + c);
                    rowwise(&mut s.partial[slot(1)..][..run], m1, m2, |b, c| b - c);
                    rowwise3(&mut s.partial[slot(2)..][..run], m1, m2, m3, |b, c, d| b + c + d);
                }
                for (i, out) in out.chunks_exact_mut(o * plane).enumerate() {
                    let out = &mut out[oc * plane..(oc + 1) * plane];
                    for r in 0..TILE.min(oh - TILE * ty) {
                        let z = |j: usize| &s.partial[(4 * r + j) * run + i * tw..][..tw];
                        let (z0, z1, z2, z3) = (z(0), z(1), z(2), z(3));
                        let y = TILE * ty + r;
                        for (tx, outputs) in out[y * ow..(y + 1) * ow].chunks_mut(TILE).enumerate() {
                            let values = [z0[tx] + z1[tx] + z2[tx], z1[tx] - z2[tx], z1[tx] + z2[tx] + z3[tx]];
                            for (out, value) in outputs.iter_mut().zip(values) {
                                let value = value + b;
                                *out = if relu && value < T::zero() { T::zero() } else { value };
                            }
                        }
                    }
                }
            }
        }
    };
    let outputs = out.par_chunks_mut(t.group * o * plane).zip(x.par_chunks(t.group * d.image()));
    let min_len = per_thread(images.div_ceil(t.group));
    let scratch = || (vec![T::zero(); XI * o * columns], TransformScratch::new(&t));
    if keep {
        let mut kept = vec![T::zero(); t.kept_len(images)];
        outputs
            .zip(kept.par_chunks_mut(t.transformed_len()))
            .with_min_len(min_len)
            .for_each_init(scratch, |(m, s), ((out, inputs), v)| one_group(v, m, s, out, inputs));
        (out, Some(kept))
    } else {
        outputs.with_min_len(min_len).for_each_init(
            || (vec![T::zero(); t.transformed_len()], scratch()),
            |(v, (m, s)), (out, inputs)| one_group(v, m, s, out, inputs),
        );
        (out, None)
    }
}

/// Per-thread sums and scratch buffers of [`backward`].
struct BackwardScratch<T> {
    du: Vec<T>,
    db: Vec<T>,
    v: Vec<T>,
    dm: Vec<T>,
    /// One `xi`'s dM transposed, `[columns][o]`, as the product of dU reads it.
    dm_t: Vec<T>,
    dv: Vec<T>,
    /// A row of tiles' output gradients, `[3][3][run]`.
    tile_rows: Vec<T>,
    transforms: TransformScratch<T>,
}

/// dM `[16][o][columns]` of the output gradients of a group's images (with the ReLU's mask, the
/// bias sums added into `db`): `A dY A^T` with `A = [1 0 0; 1 1 1; 1 -1 1; 0 0 1]`, along x for a
/// row of tiles, then along y. Missing images' columns are zero.
fn transformed_output_gradients<T: WithDType>(
    grad: &[T],
    relu_out: Option<&[T]>,
    s: &mut BackwardScratch<T>,
    t: &Tiling,
    d: &Dims,
) {
    let (o, columns, (th, tw), (oh, ow), run) = (d.out_channels, t.columns(), t.tiles, d.output, t.run());
    let plane = oh * ow;
    for oc in 0..o {
        for ty in 0..th {
            s.tile_rows.fill(T::zero());
            for (i, dy) in grad.chunks_exact(o * plane).enumerate() {
                let at = (i * o + oc) * plane;
                let dy = &dy[oc * plane..(oc + 1) * plane];
                let y_out = relu_out.map(|out| &out[at..at + plane]);
                for r in 0..TILE.min(oh - TILE * ty) {
                    let y = TILE * ty + r;
                    let dy = &dy[y * ow..(y + 1) * ow];
                    let y_out = y_out.map(|out| &out[y * ow..(y + 1) * ow]);
                    // Column 3 tx + c of the row is entry c of tile tx.
                    for c in 0..TILE {
                        let tiles = &mut s.tile_rows[(TILE * r + c) * run + i * tw..][..tw];
                        let values = dy.iter().skip(c).step_by(TILE);
                        match y_out {
                            Some(out) => {
                                for ((tile, &g), &y) in
                                    tiles.iter_mut().zip(values).zip(out.iter().skip(c).step_by(TILE))
                                {
                                    *tile = if y > T::zero() { g } else { T::zero() };
                                }
                            }
                            None => {
                                for (tile, &g) in tiles.iter_mut().zip(values) {
                                    *tile = g;
                                }
                            }
                        }
                    }
                }
            }
            // The row of tiles holds every output gradient of the row once (the rest is zero).
            s.db[oc] += lane_sum(&s.tile_rows);
            let partial = &mut s.transforms.partial;
            for r in 0..TILE {
                let at = |c: usize| &s.tile_rows[(TILE * r + c) * run..][..run];
                let (y0, y1, y2) = (at(0), at(1), at(2));
                let slot = |j: usize| (4 * r + j) * run;
                partial[slot(0)..][..run].copy_from_slice(y0);
                rowwise3(&mut partial[slot(1)..][..run], y0, y1, y2, |a, b, c| a + b + c);
                rowwise3(&mut partial[slot(2)..][..run], y0, y1, y2, |a, b, c| a - b + c);
                partial[slot(3)..][..run].copy_from_slice(y2);
            }
            let row = |xi: usize| (xi * o + oc) * columns + ty * run;
            for j in 0..4 {
                let at = |r: usize| &partial[(4 * r + j) * run..][..run];
                let (e0, e1, e2) = (at(0), at(1), at(2));
                s.dm[row(j)..][..run].copy_from_slice(e0);
                rowwise3(&mut s.dm[row(4 + j)..][..run], e0, e1, e2, |a, b, c| a + b + c);
                rowwise3(&mut s.dm[row(8 + j)..][..run], e0, e1, e2, |a, b, c| a - b + c);
                s.dm[row(12 + j)..][..run].copy_from_slice(e2);
            }
        }
    }
}

/// dx of a group's images from dV `[16][4c][columns]`: `B e B^T` of every tile (along y for a
/// row of tiles, then along x tile by tile) added into the padded planes of the channel's
/// gradients, whose insides are the images'.
fn input_gradients<T: WithDType>(dv: &[T], dx: &mut [T], s: &mut TransformScratch<T>, t: &Tiling, d: &Dims) {
    let (cp, columns, (th, tw), run) = (t.phases, t.columns(), t.tiles, t.run());
    let ((h, w), (ph, pw), (pad_y, pad_x)) = (d.input, t.patch(), t.padding);
    let count = dx.len() / d.image();
    let TransformScratch { rows, partial, .. } = s;
    let planes = &mut rows[..count * ph * pw];
    for c in 0..d.channels {
        planes.fill(T::zero());
        for ty in 0..th {
            for phase in 0..4 {
                let (p, q) = (phase / 2, phase % 2);
                let at = |xi: usize| &dv[(xi * cp + 4 * c + phase) * columns + ty * run..][..run];
                for j in 0..4 {
                    let (e0, e1, e2, e3) = (at(j), at(4 + j), at(8 + j), at(12 + j));
                    let slot = |u: usize| (4 * u + j) * run;
                    partial[slot(0)..][..run].copy_from_slice(e0);
                    rowwise3(&mut partial[slot(1)..][..run], e1, e2, e3, |b, c, d| b - c - d);
                    rowwise3(&mut partial[slot(2)..][..run], e0, e1, e2, |a, b, c| b + c - a);
                    partial[slot(3)..][..run].copy_from_slice(e3);
                }
                for (i, gp) in planes.chunks_exact_mut(ph * pw).enumerate() {
                    for u in 0..4 {
                        let f = |j: usize| &partial[(4 * u + j) * run + i * tw..][..tw];
                        let (f0, f1, f2, f3) = (f(0), f(1), f(2), f(3));
                        let row = &mut gp[(2 * TILE * ty + 2 * u + p) * pw..][..pw];
                        for tx in 0..tw {
                            let at = 2 * TILE * tx + q;
                            row[at] += f0[tx];
                            row[at + 2] += f1[tx] - f2[tx] - f3[tx];
                            row[at + 4] += f1[tx] + f2[tx] - f0[tx];
                            row[at + 6] += f3[tx];
                        }
                    }
                }
            }
        }
        for (image, gp) in dx.chunks_exact_mut(d.image()).zip(planes.chunks_exact(ph * pw)) {
            let plane = &mut image[c * h * w..(c + 1) * h * w];
            for (y, row) in plane.chunks_exact_mut(w).enumerate().take(ph.saturating_sub(pad_y)) {
                let padded = &gp[(y + pad_y) * pw..(y + pad_y + 1) * pw];
                row.iter_mut().zip(padded.iter().skip(pad_x)).for_each(|(x, &g)| *x += g);
            }
        }
    }
}

/// The gradients given the output's, `grad` (and the output `relu_out` when a ReLU followed),
/// with the transformed inputs the forward `kept`, or transforming them again.
#[allow(clippy::too_many_arguments)] // the im2col backward's, and what the forward kept
pub(crate) fn backward<T: WithDType + nalgebra::RealField>(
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
    let t = Tiling::new(g, d, images);
    let (o, cp, columns) = (d.out_channels, t.phases, t.columns());
    let u_t = transformed_weights(weight, d, true);
    // Kept by a forward that grouped the images the same way (the same number of threads).
    let kept = kept.filter(|kept| kept.len() == t.kept_len(images));
    let out_len = o * d.output.0 * d.output.1;
    let zeros = |n| vec![T::zero(); n];
    let scratch = || BackwardScratch {
        du: zeros(XI * cp * o),
        db: zeros(o),
        v: if kept.is_some() { Vec::new() } else { zeros(t.transformed_len()) },
        dm: zeros(XI * o * columns),
        dm_t: zeros(o * columns),
        dv: if need_dx { zeros(XI * cp * columns) } else { Vec::new() },
        tile_rows: zeros(TILE * TILE * t.run()),
        transforms: TransformScratch::new(&t),
    };
    let step = |mut s: BackwardScratch<T>, (k, dx): (usize, Option<&mut [T]>)| {
        let group = k * t.group..(k * t.group + t.group).min(images);
        let outputs = group.start * out_len..group.end * out_len;
        transformed_output_gradients(&grad[outputs.clone()], relu_out.map(|y| &y[outputs]), &mut s, &t, d);
        let v = match kept {
            Some(kept) => &kept[k * t.transformed_len()..][..t.transformed_len()],
            None => {
                transformed_inputs(
                    &x[group.start * d.image()..group.end * d.image()],
                    &mut s.v,
                    &mut s.transforms,
                    &t,
                    d,
                );
                &s.v
            }
        };
        for xi in 0..XI {
            let dm = &s.dm[xi * o * columns..(xi + 1) * o * columns];
            transpose(dm, o, columns, &mut s.dm_t);
            view_mut(&mut s.du[xi * cp * o..(xi + 1) * cp * o], o, cp).gemm(
                T::one(),
                &view(&s.dm_t, o, columns),
                &view(&v[xi * cp * columns..(xi + 1) * cp * columns], columns, cp),
                T::one(),
            );
            if need_dx {
                view_mut(&mut s.dv[xi * cp * columns..(xi + 1) * cp * columns], columns, cp).gemm(
                    T::one(),
                    &view(dm, columns, o),
                    &view(&u_t[xi * cp * o..(xi + 1) * cp * o], o, cp),
                    T::zero(),
                );
            }
        }
        if let Some(dx) = dx {
            input_gradients(&s.dv, dx, &mut s.transforms, &t, d);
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
    use crate::model::conv;

    /// A deterministic pseudo-random sequence in [-1, 1].
    fn values(n: usize, seed: u64) -> Vec<f64> {
        let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (state >> 11) as f64 / (1u64 << 52) as f64 * 2.0 - 1.0
            })
            .collect()
    }

    fn assert_close(a: &[f64], b: &[f64], what: &str) {
        assert_eq!(a.len(), b.len(), "{what}: lengths");
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!((x - y).abs() <= 1e-10 * (1.0 + y.abs()), "{what}[{i}]: {x} against im2col's {y}");
        }
    }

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
            let d = Dims { channels: c, input: (h, w), output, out_channels: o };
            let x = values(n * c * h * w, 1);
            let weight = values(o * c * 16, 2);
            let bias = values(o, 3);
            for relu in [false, true] {
                let (ours, kept) = forward(&x, &weight, &bias, relu, true, &g, &d);
                let theirs = conv::forward_im2col(&x, &weight, &bias, relu, &g, &d);
                assert_close(&ours, &theirs, "forward");
                assert_eq!(forward(&x, &weight, &bias, relu, false, &g, &d), (ours.clone(), None), "kept or not");
                let grad = values(ours.len(), 4);
                let relu_out = relu.then_some(ours.as_slice());
                let theirs = conv::backward_im2col(&x, &weight, &grad, relu_out, true, &g, &d);
                // With the forward's transformed inputs, with them transformed again, and with
                // a kept buffer of another grouping (ignored).
                let other_grouping = kept.as_ref().map(|kept| kept[..kept.len() / 2].to_vec());
                for kept in [kept.as_deref(), None, other_grouping.as_deref()] {
                    let ours = backward(&x, &weight, &grad, relu_out, kept, true, &g, &d);
                    assert_close(ours.x.as_ref().expect("dx"), theirs.x.as_ref().expect("dx"), "dx");
                    assert_close(&ours.weight, &theirs.weight, "dW");
                    assert_close(&ours.bias, &theirs.bias, "db");
                    let without_dx = backward(&x, &weight, &grad, relu_out, kept, false, &g, &d);
                    assert!(without_dx.x.is_none());
                    assert_close(&without_dx.weight, &theirs.weight, "dW without dx");
                }
            }
        }
    }
}
