//! The networks against values computed independently (numpy, to PyTorch's and robomimic's
//! conventions: tests/fixtures/make_fixtures.py), and their gradients against finite differences.

use std::collections::HashMap;

mod common;

use candle_core::{DType, Device, Tensor, Var};
use common::{check_gradients, fixture, max_abs_diff, tensor};
use momart_learning::model::{Gmm, ImageEncoder, ImageEncoderConfig, ImageTrunk, Parameters, StackedLstm};
use serde_json::Value;

#[test]
fn the_gmm_log_likelihood_matches_an_independent_computation() {
    let f = fixture("gmm_nll.json");
    for dtype in [DType::F32, DType::F64] {
        let gmm = Gmm::from_raw(
            &tensor(&f["raw_means"], dtype),
            &tensor(&f["raw_scales"], dtype),
            &tensor(&f["logits"], dtype),
            f["min_std"].as_f64().expect("min_std"),
        )
        .expect("gmm");
        let log_prob = gmm.log_prob(&tensor(&f["actions"], dtype)).expect("log_prob");
        let expected = tensor(&f["log_prob"], dtype);
        let tolerance = if dtype == DType::F32 { 1e-3 } else { 1e-9 };
        assert!(max_abs_diff(&log_prob, &expected) < tolerance, "{dtype:?}: {log_prob} vs {expected}");
    }
}

fn lstm_from_fixture(f: &Value, dtype: DType) -> StackedLstm {
    let mut weights = HashMap::new();
    for (k, layer) in f["layers"].as_array().expect("layers").iter().enumerate() {
        for name in ["weight_ih", "weight_hh", "bias_ih", "bias_hh"] {
            weights.insert(format!("{name}_l{k}"), tensor(&layer[name], dtype));
        }
    }
    let vb = candle_nn::VarBuilder::from_tensors(weights, dtype, &Device::Cpu);
    let (inputs, hidden) =
        (f["inputs"].as_u64().expect("inputs") as usize, f["hidden"].as_u64().expect("hidden") as usize);
    StackedLstm::new(inputs, hidden, f["layers"].as_array().expect("layers").len(), vb).expect("lstm")
}

#[test]
fn the_lstm_forward_pass_matches_an_independent_computation() {
    let f = fixture("lstm.json");
    let lstm = lstm_from_fixture(&f, DType::F64);
    let xs = tensor(&f["xs"], DType::F64);
    // The whole window as one node (training on the CPU) and stepped layer by layer (other
    // devices) both match.
    for outputs in [lstm.forward_window(&xs).expect("window"), lstm.step_window(&xs).expect("stepped")] {
        assert!(max_abs_diff(&outputs, &tensor(&f["outputs"], DType::F64)) < 1e-9);
    }
    // Step by step with the state carried (rollouts) reaches the final states.
    let mut state = lstm.zero_state(3).expect("zero");
    for t in 0..xs.dim(1).expect("steps") {
        let (_, next) = lstm.step(&xs.narrow(1, t, 1).expect("t").squeeze(1).expect("squeeze"), &state).expect("step");
        state = next;
    }
    for (k, s) in state.iter().enumerate() {
        assert!(max_abs_diff(&s.h, &tensor(&f["final_h"][k], DType::F64)) < 1e-9, "layer {k} h");
        assert!(max_abs_diff(&s.c, &tensor(&f["final_c"][k], DType::F64)) < 1e-9, "layer {k} c");
    }
}

/// Compares `d loss / d var` from backprop with central differences, for every element of `var`.
fn check_gradient(var: &Var, loss: impl Fn() -> Tensor) {
    check_gradients(&[("var".to_owned(), var.clone())], usize::MAX, loss);
}

#[test]
fn the_gmm_loss_gradients_match_finite_differences() {
    let f = fixture("gmm_nll.json");
    let small = |v: &Value| tensor(v, DType::F64).narrow(0, 0, 2).expect("two");
    let raw_means = Var::from_tensor(&small(&f["raw_means"])).expect("var");
    let raw_scales = Var::from_tensor(&small(&f["raw_scales"])).expect("var");
    let logits = Var::from_tensor(&small(&f["logits"])).expect("var");
    let actions = small(&f["actions"]);
    let loss = || {
        Gmm::from_raw(raw_means.as_tensor(), raw_scales.as_tensor(), logits.as_tensor(), 0.01)
            .expect("gmm")
            .nll(&actions)
            .expect("nll")
    };
    for var in [&raw_means, &raw_scales, &logits] {
        check_gradient(var, loss);
    }
}

#[test]
fn the_lstm_gradients_match_finite_differences() {
    let f = fixture("lstm.json");
    let xs =
        Var::from_tensor(&tensor(&f["xs"], DType::F64).narrow(0, 0, 1).expect("one").narrow(1, 0, 3).expect("three"))
            .expect("var");
    let lstm = lstm_from_fixture(&f, DType::F64);
    let loss = || lstm.forward_window(xs.as_tensor()).expect("forward").sqr().expect("sqr").sum_all().expect("sum");
    check_gradient(&xs, loss);
    // Every weight's gradient through the whole-window node equals candle's through the stepped
    // layers, element for element.
    let params = Parameters::seeded(4, DType::F64, &Device::Cpu);
    let lstm = StackedLstm::new(3, 5, 2, params.var_builder()).expect("lstm");
    let xs = Tensor::randn(0f64, 1.0, (2, 4, 3), &Device::Cpu).expect("xs");
    let mix = Tensor::randn(0f64, 1.0, (2, 4, 5), &Device::Cpu).expect("mix");
    let grads = |out: Tensor| (out * &mix).expect("mul").sum_all().expect("sum").backward().expect("backward");
    let (fused, stepped) = (grads(lstm.forward_window(&xs).expect("w")), grads(lstm.step_window(&xs).expect("s")));
    let vars = params.vars();
    assert_eq!(vars.len(), 8);
    for (name, var) in vars {
        let (a, b) = (fused.get(&var).expect(&name), stepped.get(&var).expect(&name));
        assert!(max_abs_diff(a, b) < 1e-12, "{name}");
    }
}

#[test]
fn spatial_softmax_finds_a_bright_spot_where_it_is() {
    // One keypoint map, sharply peaked at column 3 of 5 and row 0 of 3.
    let mut values = vec![-50.0f32; 15];
    values[3] = 50.0;
    let maps = Tensor::from_vec(values, (1, 1, 3, 5), &Device::Cpu).expect("maps");
    let points: Vec<f32> = momart_learning::model::spatial_softmax(&maps)
        .expect("softmax")
        .flatten_all()
        .expect("flat")
        .to_vec1()
        .expect("vec");
    assert!((points[0] - 0.5).abs() < 1e-4 && (points[1] + 1.0).abs() < 1e-4, "{points:?}");
}

#[test]
fn the_image_encoder_trains_on_120x90_images_where_candles_conv_backward_would_fail() {
    use momart_learning::model::{ImageEncoder, ImageEncoderConfig, ImageTrunk, Parameters};
    let params = Parameters::seeded(1, DType::F32, &Device::Cpu);
    let config = ImageEncoderConfig { channels: 3, trunk: ImageTrunk::Light, keypoints: 8, features: 16 };
    let encoder = ImageEncoder::new(config, params.var_builder()).expect("encoder");
    let images = Tensor::rand(0f32, 1f32, (2, 3, 90, 120), &Device::Cpu).expect("images");
    let features = encoder.forward(&images, true).expect("forward");
    assert_eq!(features.dims(), &[2, 16]);
    let loss = features.sqr().expect("sqr").mean_all().expect("mean");
    let grads = loss.backward().expect("backward through 45x60 and 22x30 maps");
    for (name, var) in params.vars() {
        let g = grads.get(&var).unwrap_or_else(|| panic!("{name} has a gradient"));
        let norm = g.sqr().expect("sqr").sum_all().expect("sum").to_scalar::<f32>().expect("scalar");
        assert!(norm.is_finite() && norm > 0.0, "{name}: gradient norm {norm}");
    }
}

#[test]
fn the_light_encoder_gives_a_training_batch_the_features_each_image_gets_alone() {
    // Ten images run channels-last, the trunk's second and third layers in the Winograd form
    // (partial tiles at these sizes); one image alone runs channels-first through im2col.
    let params = Parameters::seeded(3, DType::F64, &Device::Cpu);
    let config = ImageEncoderConfig { channels: 3, trunk: ImageTrunk::Light, keypoints: 4, features: 5 };
    let encoder = ImageEncoder::new(config, params.var_builder()).expect("encoder");
    let images = Tensor::rand(0f64, 1.0, (10, 3, 20, 26), &Device::Cpu).expect("images");
    let batch = encoder.forward(&images, true).expect("batch");
    for i in 0..10 {
        let alone = encoder.forward(&images.narrow(0, i, 1).expect("image"), true).expect("alone");
        let diff = max_abs_diff(&batch.narrow(0, i, 1).expect("row"), &alone);
        assert!(diff < 1e-10, "image {i}: {diff}");
    }
    check_gradients(&params.vars(), 3, || {
        encoder.forward(&images, true).expect("forward").sqr().expect("sqr").sum_all().expect("sum")
    });
}
