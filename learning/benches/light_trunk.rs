//! The light image trunk's three convolutions over one camera's training batch (8 x 10 = 80
//! images, 84x112 crops): each layer's forward, and its forward and backward as a training step
//! runs them (the first layer's input, the images, needs no gradient; the others' do); and each
//! layer's forward of one image, as a rollout's step runs it.
//!
//! `cargo bench -p momart-learning --bench light_trunk`

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use criterion::{Criterion, criterion_group, criterion_main};
use momart_learning::model::{ChannelOrder, Conv, ConvGeometry};

/// momart-learn's allocator and settings (`.cargo/config.toml`): with glibc's, every large
/// activation is unmapped when freed and faulted in again, which would be most of what is timed.
#[global_allocator]
static ALLOCATOR: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;

const IMAGES: usize = 80;

fn light_trunk(c: &mut Criterion) {
    let device = Device::Cpu;
    let map = VarMap::new();
    let vb = VarBuilder::from_varmap(&map, DType::F32, &device);
    let mut group = c.benchmark_group("light trunk, 80 images");
    group.sample_size(10);
    for (layer, (input, output, (h, w))) in
        [(3, 32, (84, 112)), (32, 64, (42, 56)), (64, 64, (21, 28))].into_iter().enumerate()
    {
        // As the image encoder orders them: channels-last from the first layer's output on.
        let conv = Conv::new(input, output, ConvGeometry::square(4, 2, 1), true, true, vb.pp(format!("trunk{layer}")))
            .expect("a layer");
        let (orders, shape) = if layer == 0 {
            ((ChannelOrder::First, ChannelOrder::Last), (IMAGES, input, h, w))
        } else {
            ((ChannelOrder::Last, ChannelOrder::Last), (IMAGES, h, w, input))
        };
        let x = Tensor::rand(0f32, 1., shape, &device).expect("images");
        let x = if layer == 0 { x } else { Var::from_tensor(&x).expect("a variable").as_tensor().clone() };
        let name = format!("layer {} ({input} -> {output} channels, {h}x{w})", layer + 1);
        let forward = |x: &Tensor| conv.forward_ordered(x, orders).expect("forward");
        group.bench_function(format!("{name}, forward"), |b| b.iter(|| forward(&x)));
        // A rollout's step: one image, channels-first, no gradient.
        let one = Tensor::rand(0f32, 1., (1, input, h, w), &device).expect("an image");
        group
            .bench_function(format!("{name}, one image, forward"), |b| b.iter(|| conv.forward(&one).expect("forward")));
        group.bench_function(format!("{name}, forward + backward"), |b| {
            // The backward from the output itself starts from a dense gradient of ones, as a
            // training step's is dense (a loss's own backward would add strided candle ops).
            b.iter(|| forward(&x).backward().expect("backward"))
        });
    }
    group.finish();
}

criterion_group!(benches, light_trunk);
criterion_main!(benches);
