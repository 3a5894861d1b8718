//! The convolution, the parameter store, the TieredRNN's schedule and whole policies: values
//! against candle's own convolution, gradients against finite differences, seeds and files
//! against themselves.

mod common;

use candle_core::{DType, Device, Tensor, Var};
use common::{check_gradients, max_abs_diff, values};
use momart_learning::model::{
    ActionDistribution, BinaryActions, Conv, ConvGeometry, CoreConfig, Crop, GmmConfig, ImageTrunk, InputKind,
    ObservationEncoderConfig, ObservationInput, Parameters, Policy, PolicyConfig, ResNet18, TierConfig, TieredRnn,
    TieredRnnConfig,
};

#[test]
fn the_convolution_matches_candles_where_candle_works_and_its_gradients_match_finite_differences() {
    let params = Parameters::seeded(3, DType::F64, &Device::Cpu);
    for (i, (geometry, size)) in
        [(ConvGeometry::square(4, 2, 1), (10, 12)), (ConvGeometry::square(3, 1, 1), (7, 9))].into_iter().enumerate()
    {
        let relu = i == 1;
        let conv = Conv::new(3, 5, geometry, true, relu, params.var_builder().pp(i.to_string())).expect("conv");
        let x = Tensor::randn(0f64, 1.0, (2, 3, size.0, size.1), &Device::Cpu).expect("x");
        let ours = conv.forward(&x).expect("forward");
        let vars = params.vars();
        let weight = vars.iter().find(|(n, _)| *n == format!("{i}.weight")).expect("weight").1.as_tensor().clone();
        let bias = vars.iter().find(|(n, _)| *n == format!("{i}.bias")).expect("bias").1.as_tensor().clone();
        let theirs = x
            .conv2d(&weight, geometry.padding.0, geometry.stride.0, 1, 1)
            .expect("candle conv")
            .broadcast_add(&bias.reshape((1, 5, 1, 1)).expect("bias"))
            .expect("add");
        let theirs = if relu { theirs.relu().expect("relu") } else { theirs };
        assert_eq!(ours.dims(), theirs.dims());
        assert!(max_abs_diff(&ours, &theirs) < 1e-12);
    }
    // 9x11 through a 3x3 stride-2 convolution and a ReLU: the case candle's own backward fails on
    // (#1212).
    let conv =
        Conv::new(2, 3, ConvGeometry::square(3, 2, 1), true, true, params.var_builder().pp("odd")).expect("conv");
    let x = Var::from_tensor(&Tensor::randn(0f64, 1.0, (2, 2, 9, 11), &Device::Cpu).expect("x")).expect("var");
    let mut vars: Vec<(String, Var)> = params.vars().into_iter().filter(|(n, _)| n.starts_with("odd")).collect();
    vars.push(("input".into(), x.clone()));
    check_gradients(&vars, 12, || {
        conv.forward(x.as_tensor()).expect("forward").sqr().expect("sqr").sum_all().expect("sum")
    });
    // An input that needs no gradient (the images) gets none, and the weights' are the same.
    let plain = x.as_tensor().detach();
    let loss = |input: &Tensor| conv.forward(input).expect("forward").sqr().expect("sqr").sum_all().expect("sum");
    let (with_input, without_input) =
        (loss(x.as_tensor()).backward().expect("bwd"), loss(&plain).backward().expect("bwd"));
    assert!(without_input.get(&plain).is_none());
    assert!(with_input.get(x.as_tensor()).is_some());
    for (name, var) in vars.iter().filter(|(n, _)| n.starts_with("odd")) {
        let (a, b) = (with_input.get(var.as_tensor()).expect(name), without_input.get(var.as_tensor()).expect(name));
        assert_eq!(values(a), values(b), "{name}");
    }
    // A 1-D convolution (the scan encoder's) as a 1 x k kernel.
    let g = ConvGeometry { kernel: (1, 8), stride: (1, 4), padding: (0, 0) };
    let conv1d = Conv::new(1, 4, g, true, false, params.var_builder().pp("scan")).expect("conv");
    let scan = Var::from_tensor(&Tensor::randn(0f64, 1.0, (2, 1, 1, 40), &Device::Cpu).expect("x")).expect("var");
    assert_eq!(conv1d.forward(scan.as_tensor()).expect("forward").dims(), &[2, 4, 1, 9]);
    let vars = vec![("scan".to_owned(), scan.clone())];
    check_gradients(&vars, 10, || {
        conv1d.forward(scan.as_tensor()).expect("f").sqr().expect("s").sum_all().expect("sum")
    });
}

#[test]
fn the_same_seed_gives_the_same_weights_and_a_saved_file_loads_back_exactly() {
    let build = |seed| {
        let params = Parameters::seeded(seed, DType::F32, &Device::Cpu);
        Conv::new(3, 8, ConvGeometry::square(4, 2, 1), true, false, params.var_builder()).expect("conv");
        params
    };
    let (a, b, c) = (build(7), build(7), build(8));
    let weights = |p: &Parameters| p.vars().iter().flat_map(|(_, v)| values(v.as_tensor())).collect::<Vec<_>>();
    assert_eq!(weights(&a), weights(&b));
    assert_ne!(weights(&a), weights(&c));
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("w.safetensors");
    a.save(&path).expect("save");
    c.load(&path).expect("load");
    assert_eq!(weights(&a), weights(&c));
    // A file of another model is refused with the reason.
    let other = Parameters::seeded(1, DType::F32, &Device::Cpu);
    Conv::new(3, 4, ConvGeometry::square(4, 2, 1), true, false, other.var_builder()).expect("conv");
    let err = other.load(&path).expect_err("shape mismatch").to_string();
    assert!(err.contains("the model needs"), "{err}");
}

#[test]
fn the_resnet18_trunk_reduces_by_32_with_512_channels_in_both_modes() {
    let params = Parameters::seeded(1, DType::F32, &Device::Cpu);
    let resnet = ResNet18::new(1, params.var_builder()).expect("resnet");
    let x = Tensor::rand(0f32, 1f32, (2, 1, 84, 112), &Device::Cpu).expect("x");
    assert_eq!(resnet.forward(&x, true).expect("train").dims(), &[2, 512, 3, 4]);
    assert_eq!(resnet.forward(&x, false).expect("eval").dims(), &[2, 512, 3, 4]);
    // It trains: every weight gets a gradient (candle's own 3x3 stride-2 max pool has no backward).
    let loss = resnet.forward(&x, true).expect("train").sqr().expect("sqr").mean_all().expect("mean");
    let grads = loss.backward().expect("backward");
    for (name, var) in params.vars().into_iter().filter(|(n, _)| !n.contains("running")) {
        assert!(grads.get(&var).is_some(), "{name} has a gradient");
    }
    // torchvision's names, so that its weights could be loaded.
    let names: Vec<String> = params.vars().into_iter().map(|(n, _)| n).collect();
    for name in ["conv1.weight", "bn1.running_mean", "layer2.0.downsample.0.weight", "layer4.1.bn2.bias"] {
        assert!(names.iter().any(|n| n == name), "{name} in {names:?}");
    }
}

#[test]
fn a_slow_tier_updates_only_on_its_period_and_feeds_the_fast_tier() {
    let params = Parameters::seeded(2, DType::F64, &Device::Cpu);
    let config = TieredRnnConfig {
        tiers: vec![
            TierConfig { hidden: 4, layers: 1, period: 1, horizon: 50 },
            TierConfig { hidden: 3, layers: 1, period: 3, horizon: 5 },
        ],
        z_dim: 2,
    };
    let tiered = TieredRnn::new(5, &config, params.var_builder()).expect("tiered");
    let xs = Tensor::randn(0f64, 1.0, (1, 7, 5), &Device::Cpu).expect("xs");
    let window = tiered.forward_seq(&xs).expect("window");
    // Step by step from the zero state gives the window's outputs (the window is one node per
    // tier on the CPU).
    let steps_agree = |tiered: &TieredRnn, window: &Tensor| {
        let mut state = tiered.zero_state(1).expect("zero");
        for t in 0..7 {
            let out =
                tiered.step(&xs.narrow(1, t, 1).expect("t").squeeze(1).expect("sq"), &mut state, false).expect("step");
            assert!(max_abs_diff(&out, &window.narrow(1, t, 1).expect("t").squeeze(1).expect("sq")) < 1e-12);
        }
        assert!(max_abs_diff(window, &tiered.step_window(&xs).expect("stepped")) < 1e-12);
    };
    steps_agree(&tiered, &window);
    // So do tiers of two layers, with a fastest tier that updates every other step, its output
    // held between.
    let slower = TieredRnnConfig {
        tiers: vec![
            TierConfig { hidden: 4, layers: 2, period: 2, horizon: 50 },
            TierConfig { hidden: 3, layers: 2, period: 3, horizon: 5 },
        ],
        z_dim: 2,
    };
    let slower_params = Parameters::seeded(3, DType::F64, &Device::Cpu);
    let slower = TieredRnn::new(5, &slower, slower_params.var_builder()).expect("tiered");
    let held = slower.forward_seq(&xs).expect("window");
    steps_agree(&slower, &held);
    assert!(max_abs_diff(&held.narrow(1, 0, 1).expect("0"), &held.narrow(1, 1, 1).expect("1")) < 1e-12);
    // Changing the input at steps 1 and 2 changes nothing the slow tier sees until step 3, which
    // reads step 3 only: outputs at 0 are equal, and the slow tier's influence shows through z.
    let mut other = values(&xs);
    for v in &mut other[5..15] {
        *v += 1.0;
    }
    let ys = Tensor::from_vec(other, (1, 7, 5), &Device::Cpu).expect("ys");
    let changed = tiered.forward_seq(&ys).expect("window");
    let at = |w: &Tensor, t| w.narrow(1, t, 1).expect("t");
    assert!(max_abs_diff(&at(&window, 0), &at(&changed, 0)) < 1e-12);
    assert!(max_abs_diff(&at(&window, 1), &at(&changed, 1)) > 1e-6);
    let vars = params.vars();
    let x = Var::from_tensor(&xs).expect("var");
    check_gradients(&vars, 4, || {
        tiered.forward_seq(x.as_tensor()).expect("f").sqr().expect("s").sum_all().expect("sum")
    });
}

/// A tiny policy over a small RGB image, a scan and proprioception.
fn tiny_policy(core: CoreConfig, binary_actions: BinaryActions) -> PolicyConfig {
    let inputs = vec![
        ObservationInput { name: "rgb".into(), kind: InputKind::Image { height: 8, width: 10, channels: 3 } },
        ObservationInput {
            name: "scan".into(),
            kind: InputKind::Scan { rays: 32, mean: vec![2.0; 32], std: vec![1.0; 32] },
        },
        ObservationInput { name: "proprio".into(), kind: InputKind::LowDim { mean: vec![0.0; 3], std: vec![2.0; 3] } },
    ];
    PolicyConfig {
        observations: ObservationEncoderConfig {
            inputs,
            trunk: ImageTrunk::Light,
            keypoints: 2,
            image_features: 4,
            scan_features: 3,
            crop: None,
        },
        core,
        actor: vec![6],
        gmm: GmmConfig { modes: 2, action_dim: 3, min_std: 0.01, low_noise_std: 1e-4 },
        binary_actions,
    }
}

#[test]
fn gradients_of_bc_bc_rnn_and_bc_tiered_rnn_match_finite_differences() {
    let cores = [
        CoreConfig::Mlp,
        CoreConfig::Rnn { hidden: 4, layers: 2, horizon: 50 },
        CoreConfig::TieredRnn(TieredRnnConfig {
            tiers: vec![
                TierConfig { hidden: 4, layers: 2, period: 1, horizon: 50 },
                TierConfig { hidden: 3, layers: 1, period: 2, horizon: 5 },
            ],
            z_dim: 2,
        }),
    ];
    let heads = cores.iter().map(|c| (c.clone(), BinaryActions::InMixture));
    for (core, binary) in
        heads.chain([(CoreConfig::Rnn { hidden: 4, layers: 1, horizon: 50 }, BinaryActions::Bernoulli)])
    {
        let params = Parameters::seeded(5, DType::F64, &Device::Cpu);
        let policy = Policy::new(&tiny_policy(core.clone(), binary), params.var_builder()).expect("policy");
        let (batch, steps) = (2, 3);
        let n = batch * steps;
        let inputs = vec![
            Tensor::rand(0f64, 1.0, (n, 3, 8, 10), &Device::Cpu).expect("rgb"),
            Tensor::randn(0f64, 1.0, (n, 32), &Device::Cpu).expect("scan"),
            Tensor::randn(0f64, 1.0, (n, 3), &Device::Cpu).expect("proprio"),
        ];
        // The binary entries are read by their sign: ±1 as the recorded ones, away from 0.
        let actions = Tensor::new(
            &[
                [[0.3f64, 1.0, -1.0], [-0.5, 1.0, 1.0], [0.8, -1.0, -1.0]],
                [[0.1, -1.0, 1.0], [-0.9, 1.0, -1.0], [0.4, 1.0, 1.0]],
            ],
            &Device::Cpu,
        )
        .expect("actions");
        let vars = params.vars();
        assert!(vars.len() > 10, "{core:?}: {} variables", vars.len());
        check_gradients(&vars, 3, || policy.loss(&inputs, &actions, None, true).expect("loss"));
    }
}

#[test]
fn low_noise_actions_come_from_a_sampled_component_or_the_heaviest() {
    use momart_learning::model::Gmm;
    use rand::SeedableRng as _;
    // Two components that disagree on the sign of the second entry, weighted 0.7 / 0.3.
    let means = Tensor::new(&[[[0.1f32, 0.6], [0.1, -0.6]]], &Device::Cpu).expect("means");
    let scales = Tensor::new(&[[[0.5f32, 0.5], [0.5, 0.5]]], &Device::Cpu).expect("scales");
    let logits = Tensor::new(&[[0.7f32.ln(), 0.3f32.ln()]], &Device::Cpu).expect("logits");
    let distribution = ActionDistribution { gmm: Gmm { means, scales, logits }, binary_logits: None };
    assert_eq!(distribution.most_likely().expect("mode"), vec![0.1, 0.6]);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let draws: Vec<Vec<f32>> =
        (0..2000).map(|_| distribution.sample_low_noise(1e-4, 0.0, &mut rng).expect("draw")).collect();
    let negative = draws.iter().filter(|a| a[1] < 0.0).count() as f64 / draws.len() as f64;
    assert!((negative - 0.3).abs() < 0.04, "the lighter component is drawn {negative:.3} of the time");
    assert!(draws.iter().all(|a| (a[0] - 0.1).abs() < 1e-3 && (a[1].abs() - 0.6).abs() < 1e-3), "low noise");
}

#[test]
fn bernoulli_binary_entries_add_their_log_likelihood_and_are_drawn_from_their_probabilities() {
    use momart_learning::model::Gmm;
    use rand::SeedableRng as _;
    // One continuous entry from a two-component mixture; grasp at logit 1.5 (p = 0.82), reset at
    // -0.2 (p = 0.45): the most likely action closes the gripper and does not reset.
    let means = Tensor::new(&[[[0.2f64], [-0.4]]], &Device::Cpu).expect("means");
    let scales = Tensor::new(&[[[0.3f64], [0.1]]], &Device::Cpu).expect("scales");
    let logits = Tensor::new(&[[0.25f64.ln(), 0.75f64.ln()]], &Device::Cpu).expect("logits");
    let gmm = Gmm { means, scales, logits };
    let binary = Tensor::new(&[[1.5f64, -0.2]], &Device::Cpu).expect("binary");
    let distribution = ActionDistribution { gmm: gmm.clone(), binary_logits: Some(binary) };
    let normal =
        |x: f64, m: f64, s: f64| (-0.5 * ((x - m) / s).powi(2)).exp() / (s * (2.0 * std::f64::consts::PI).sqrt());
    let sigmoid = |l: f64| 1.0 / (1.0 + (-l).exp());
    for (action, grasp_p, reset_p) in
        [([0.1, 1.0, -1.0], sigmoid(1.5), 1.0 - sigmoid(-0.2)), ([-0.3, -1.0, 1.0], 1.0 - sigmoid(1.5), sigmoid(-0.2))]
    {
        let expected = (0.25 * normal(action[0], 0.2, 0.3) + 0.75 * normal(action[0], -0.4, 0.1)).ln()
            + grasp_p.ln()
            + reset_p.ln();
        let taken = Tensor::new(&[action], &Device::Cpu).expect("action");
        let got = distribution.log_prob(&taken).expect("log prob").to_vec1::<f64>().expect("values")[0];
        assert!((got - expected).abs() < 1e-9, "{action:?}: {got} against {expected}");
    }
    assert_eq!(distribution.most_likely().expect("mode"), vec![-0.4, 1.0, -1.0]);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    let draws: Vec<Vec<f32>> =
        (0..4000).map(|_| distribution.sample_low_noise(1e-4, 0.0, &mut rng).expect("draw")).collect();
    assert!(draws.iter().all(|a| a.len() == 3 && a[1].abs() == 1.0 && a[2].abs() == 1.0), "±1 binary entries");
    for (entry, p) in [(1, sigmoid(1.5)), (2, sigmoid(-0.2))] {
        let positive = draws.iter().filter(|a| a[entry] > 0.0).count() as f64 / draws.len() as f64;
        assert!((positive - p).abs() < 0.03, "entry {entry} drawn positive {positive:.3} of the time, p = {p:.3}");
    }
    let p = distribution.binary_probabilities().expect("p").expect("some");
    assert!((f64::from(p[0]) - sigmoid(1.5)).abs() < 1e-6 && (f64::from(p[1]) - sigmoid(-0.2)).abs() < 1e-6);
}

#[test]
fn a_binary_cutoff_never_draws_a_sign_less_likely_than_it() {
    use momart_learning::eval::check_binary_cutoff;
    use momart_learning::model::Gmm;
    use rand::SeedableRng as _;
    let gmm = Gmm {
        means: Tensor::new(&[[[0.2f32]]], &Device::Cpu).expect("means"),
        scales: Tensor::new(&[[[0.3f32]]], &Device::Cpu).expect("scales"),
        logits: Tensor::new(&[[0f32]], &Device::Cpu).expect("logits"),
    };
    let positive_share = |grasp_logit: f32, cutoff: f32| -> (f64, f64) {
        // reset at p = 0.45, far from any cutoff here.
        let binary = Tensor::new(&[[grasp_logit, -0.2]], &Device::Cpu).expect("binary");
        let distribution = ActionDistribution { gmm: gmm.clone(), binary_logits: Some(binary) };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let draws: Vec<Vec<f32>> =
            (0..4000).map(|_| distribution.sample_low_noise(1e-4, cutoff, &mut rng).expect("draw")).collect();
        let share = |entry: usize| draws.iter().filter(|a| a[entry] > 0.0).count() as f64 / draws.len() as f64;
        (share(1), share(2))
    };
    // Holding at p = 0.995: without a cutoff about 20 of 4000 draws open the gripper, with a
    // cutoff of 0.01 none; at p = 0.0067 none closes it. The reset is drawn as before.
    let (held, reset) = positive_share(5.3, 0.0);
    assert!(held < 1.0 && held > 0.99, "grasp drawn positive {held} of the time without a cutoff");
    assert!((reset - 0.45).abs() < 0.03, "reset {reset}");
    let (held, reset) = positive_share(5.3, 0.01);
    assert_eq!(held, 1.0, "a 0.5% opening is cut off");
    assert!((reset - 0.45).abs() < 0.03, "reset {reset} with the cutoff");
    assert_eq!(positive_share(-5.0, 0.01).0, 0.0, "a 0.67% closing is cut off");
    for bad in [0.5, -0.01, f32::NAN] {
        let message = check_binary_cutoff(bad).expect_err("refused").to_string();
        assert!(message.contains("[0, 0.5)"), "{message}");
    }
}

#[test]
fn steps_not_taught_add_nothing_to_the_loss_and_the_taught_weigh_alike() {
    use momart_learning::data::Batch;
    use momart_learning::train::batch_tensors;
    use momart_sim::dataset::KeyValues;

    let config = tiny_policy(CoreConfig::Rnn { hidden: 4, layers: 1, horizon: 50 }, BinaryActions::Bernoulli);
    let params = Parameters::seeded(6, DType::F32, &Device::Cpu);
    let policy = Policy::new(&config, params.var_builder()).expect("policy");
    let (batch, steps) = (2, 3);
    let n = batch * steps;
    let wave = |width: usize, scale: f32| (0..n * width).map(|i| ((i * 37 % 11) as f32 - 5.0) * scale).collect();
    let windows = |actions: &[f32], taught: &[f32]| Batch {
        batch,
        seq_len: steps,
        keys: vec![
            ("rgb".into(), vec![8, 10, 3], KeyValues::U8((0..n * 240).map(|i| (i * 13 % 256) as u8).collect())),
            ("scan".into(), vec![32], KeyValues::F32(wave(32, 0.3))),
            ("proprio".into(), vec![3], KeyValues::F32(wave(3, 0.2))),
            ("actions".into(), vec![3], KeyValues::F32(actions.to_vec())),
            ("taught".into(), vec![1], KeyValues::F32(taught.to_vec())),
        ],
    };
    let loss = |actions: &[f32], taught: &[f32]| {
        let t = batch_tensors(&config, &windows(actions, taught), Crop::Centre, &Device::Cpu).expect("tensors");
        let value = policy.loss(&t.inputs, &t.actions, t.weights.as_ref(), false).expect("loss");
        (t.weights.is_some(), f64::from(value.to_scalar::<f32>().expect("scalar")))
    };
    let actions = [0.3, 1.0, -1.0, -0.5, 1.0, 1.0, 0.8, -1.0, -1.0, 0.1, -1.0, 1.0, -0.9, 1.0, -1.0, 0.4, 1.0, 1.0];
    let (weighted, all) = loss(&actions, &[1.0; 6]);
    assert!(!weighted, "every step taught: the plain mean");

    // One step left out at a time: the loss is the mean over the other five, so these add up to
    // six times the mean over all.
    let mut sum = 0.0;
    for k in 0..n {
        let mut taught = [1.0; 6];
        taught[k] = 0.0;
        let (weighted, without_k) = loss(&actions, &taught);
        assert!(weighted);
        sum += without_k;
        // Whatever the left-out step's label, the loss is the same.
        let mut other = actions;
        other[3 * k..3 * k + 3].copy_from_slice(&[-0.7, -1.0, 1.0]);
        assert_eq!(loss(&other, &taught).1, without_k, "step {k}");
    }
    assert!((sum - 6.0 * all).abs() < 1e-4 * all.abs().max(1.0), "{sum} against 6 x {all}");
    // A batch with nothing taught teaches nothing, without dividing by zero.
    assert_eq!(loss(&actions, &[0.0; 6]), (true, 0.0));
}
