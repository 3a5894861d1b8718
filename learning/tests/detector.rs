//! The error detector: its latent densities against an independent computation
//! (tests/fixtures/make_fixtures.py), its gradients against finite differences, what a state is,
//! Algorithm 1's control flow, the counterfactual bookkeeping, and a small trained detector that
//! tells perturbed states from held-out expert ones.

mod common;

use candle_core::{DType, Device, Tensor};
use common::{check_gradients, fixture, max_abs_diff, tensor, values};
use momart_learning::model::{
    Cvae, DetectorConfig, DetectorNetworkConfig, DetectorStateConfig, DiagonalGaussian, GaussianMixture, Parameters,
    StateImage, detector_states, kl_estimate,
};
use momart_sim::dataset::KeyValues;

#[test]
fn the_latent_densities_and_the_kl_estimate_match_an_independent_computation() {
    let f = fixture("latent_mixture.json");
    let posterior = DiagonalGaussian { mean: tensor(&f["mean"], DType::F64), logvar: tensor(&f["logvar"], DType::F64) };
    let prior = GaussianMixture {
        means: tensor(&f["prior_means"], DType::F64),
        logvars: tensor(&f["prior_logvars"], DType::F64),
        logits: tensor(&f["logits"], DType::F64),
    };
    let z = tensor(&f["z"], DType::F64);
    let log_q = posterior.log_density(&z).expect("log q");
    let log_p = prior.log_density(&z).expect("log p");
    let kl = kl_estimate(&posterior, &prior, &z).expect("kl");
    assert!(max_abs_diff(&log_q, &tensor(&f["log_q"], DType::F64)) < 1e-9, "{log_q}");
    assert!(max_abs_diff(&log_p, &tensor(&f["log_p"], DType::F64)) < 1e-9, "{log_p}");
    assert!(max_abs_diff(&kl, &tensor(&f["kl"], DType::F64)) < 1e-9, "{kl}");
}

fn tiny_detector() -> DetectorConfig {
    DetectorConfig {
        state: DetectorStateConfig {
            images: vec![StateImage { name: "rgb".into(), height: 4, width: 6, channels: 3 }],
            downsample: 2,
        },
        horizon: 3,
        network: DetectorNetworkConfig {
            latent_dim: 2,
            prior_modes: 3,
            encoder: vec![5],
            decoder: vec![4],
            prior: vec![4],
            kl_weight: 0.1,
        },
    }
}

/// Seeded values in [0, 1).
fn uniform(seed: u64, n: usize) -> Vec<f64> {
    use rand::{Rng as _, SeedableRng as _};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| rng.random::<f64>()).collect()
}

#[test]
fn the_detector_loss_gradients_match_finite_differences() {
    let config = tiny_detector();
    let params = Parameters::seeded(3, DType::F64, &Device::Cpu);
    let cvae = Cvae::new(&config, params.var_builder()).expect("cvae");
    let dim = config.state.dim();
    assert_eq!(dim, 2 * 3 * 3);
    let state = Tensor::from_vec(uniform(1, 2 * dim), (2, dim), &Device::Cpu).expect("state");
    let goal = Tensor::from_vec(uniform(2, 2 * dim), (2, dim), &Device::Cpu).expect("goal");
    let noise = (Tensor::from_vec(uniform(3, 4), (2, 2), &Device::Cpu).expect("noise") - 0.5).expect("centred");
    let vars = params.vars();
    assert_eq!(vars.len(), 2 * 6, "encoder, its head, decoder, its head, prior, its head: weights and biases");
    check_gradients(&vars, 4, || cvae.loss(&state, &goal, &noise).expect("loss").total);
}

#[test]
fn a_state_is_each_image_averaged_over_blocks_in_0_to_1() {
    let config = DetectorStateConfig {
        images: vec![
            StateImage { name: "rgb".into(), height: 2, width: 4, channels: 3 },
            StateImage { name: "depth".into(), height: 2, width: 2, channels: 1 },
        ],
        downsample: 2,
    };
    assert_eq!(config.dim(), 2 * 3 + 1);
    // Two steps; the first image's left block is 0 and 255 (mean 127.5), its right block 255.
    let mut rgb = Vec::new();
    for _ in 0..2 {
        for y in 0..2 {
            for x in 0..4 {
                let v = if x >= 2 || y == 1 { 255u8 } else { 0 };
                rgb.extend([v, v, 0]);
            }
        }
    }
    let depth = KeyValues::F32(vec![0.1, 0.2, 0.3, 0.4, 1.0, 1.0, 1.0, 1.0]);
    let rgb = KeyValues::U8(rgb);
    let states = detector_states(
        &config,
        2,
        |k| match k {
            "rgb" => Some(&rgb),
            "depth" => Some(&depth),
            _ => None,
        },
        &Device::Cpu,
    )
    .expect("states");
    assert_eq!(states.dims(), &[2, 7]);
    let v = values(&states);
    let expected = [0.5, 0.5, 0.0, 1.0, 1.0, 0.0, 0.25, 0.5, 0.5, 0.0, 1.0, 1.0, 0.0, 1.0];
    for (got, want) in v.iter().zip(expected) {
        assert!((got - want).abs() < 1e-6, "{v:?}");
    }
    let odd = DetectorStateConfig { downsample: 3, ..config.clone() };
    assert!(odd.check().unwrap_err().contains("does not divide rgb"));
    let short = KeyValues::F32(vec![0.0; 3]);
    let err = detector_states(&config, 2, |k| if k == "rgb" { Some(&rgb) } else { Some(&short) }, &Device::Cpu)
        .expect_err("short depth");
    assert!(err.to_string().contains("3 values for 2 images"), "{err}");
}

#[test]
fn algorithm_1_recovers_at_the_first_error_and_terminates_at_the_kth_or_after_a_failed_recover() {
    use momart_learning::eval::{ErrorSignal, InterventionConfig, Supervisor, Verdict};
    let config =
        InterventionConfig { signal: ErrorSignal::Reconstruction, threshold: 0.05, max_errors: 3, recover_steps: 100 };
    // Below the threshold nothing happens; the first error recovers, a good re-check continues.
    let mut s = Supervisor::new(config);
    assert_eq!(s.check(0.01), Verdict::Continue);
    assert_eq!(s.check(0.05), Verdict::Continue, "at the threshold is not above it");
    assert_eq!(s.check(0.2), Verdict::Recover);
    assert_eq!(s.after_recover(true, 0.01), Verdict::Continue);
    assert_eq!(s.check(0.01), Verdict::Continue);
    // The second error recovers again; the third (K = 3) terminates.
    assert_eq!(s.check(0.3), Verdict::Recover);
    assert_eq!(s.after_recover(true, 0.0), Verdict::Continue);
    assert_eq!(s.check(0.3), Verdict::Terminate);
    assert_eq!(s.errors(), 3);
    // A recover that leaves the error high, or never reaches the default pose, terminates.
    let mut s = Supervisor::new(config);
    assert_eq!(s.check(0.9), Verdict::Recover);
    assert_eq!(s.after_recover(true, 0.9), Verdict::Terminate);
    assert_eq!(s.after_recover(false, 0.0), Verdict::Terminate);
    // K = 1: the first error terminates; a value that is not a number is an error.
    let mut s = Supervisor::new(InterventionConfig { max_errors: 1, ..config });
    assert_eq!(s.check(f64::NAN), Verdict::Terminate);
}

#[test]
fn the_counterfactual_counts_and_rates_follow_the_papers_definitions() {
    use momart_learning::eval::{
        DetectionCounts, DetectionReport, ErrorSignal, InterventionConfig, SeedOutcome, StepSignals, compare_signals,
        first_firing,
    };
    let seed = |seed, success_without, first_detection: Option<u32>, success_with| SeedOutcome {
        seed,
        success_without,
        first_detection,
        success_with,
    };
    // Fired and failed without: TP (x2). Fired and succeeded without: FP. Silent and succeeded:
    // TN. Silent and failed: FN.
    let outcomes = [
        seed(0, false, Some(40), false),
        seed(1, false, Some(12), true),
        seed(2, true, Some(90), false),
        seed(3, true, None, true),
        seed(4, false, None, false),
    ];
    let config = InterventionConfig::paper(ErrorSignal::Reconstruction);
    let report = DetectionReport::new(config, &outcomes);
    assert_eq!(
        report.counts,
        DetectionCounts { true_positives: 2, false_positives: 1, true_negatives: 1, false_negatives: 1 }
    );
    assert_eq!(report.counts.precision(), Some(2.0 / 3.0));
    assert_eq!(report.counts.recall(), Some(2.0 / 3.0));
    assert!((report.success_without - 0.4).abs() < 1e-12);
    assert!((report.success_with - 0.4).abs() < 1e-12);
    assert_eq!(DetectionCounts::tally([(false, true)]).precision(), None, "never fired: no precision");
    assert_eq!(DetectionCounts::tally([(true, true)]).recall(), None, "nothing failed: no recall");

    // From recorded signals: each signal fires at its own threshold; a step without a policy
    // value (a recover) does not fire the policy's signal.
    let step = |step, reconstruction, policy_nll| StepSignals {
        step,
        reconstruction,
        kl: 1.0,
        variance_mean: 0.001,
        variance_max: 0.002,
        policy_nll,
    };
    let failed = [step(11, 0.01, Some(3.0)), step(12, 0.08, None), step(13, 0.02, Some(30.0))];
    let succeeded = [step(11, 0.01, Some(3.0)), step(12, 0.04, Some(4.0))];
    assert_eq!(first_firing(&failed, ErrorSignal::Reconstruction, &config), Some(12));
    let nll = InterventionConfig::paper(ErrorSignal::PolicyNll);
    assert_eq!(first_firing(&failed, ErrorSignal::PolicyNll, &nll), Some(13));
    assert_eq!(first_firing(&succeeded, ErrorSignal::Reconstruction, &config), None);
    let compared = compare_signals(&[(&failed, false), (&succeeded, true)], &[config, nll]);
    assert_eq!(
        compared[0].1,
        DetectionCounts { true_positives: 1, false_positives: 0, true_negatives: 1, false_negatives: 0 }
    );
    assert_eq!(
        compared[1].1,
        DetectionCounts { true_positives: 1, false_positives: 0, true_negatives: 1, false_negatives: 0 }
    );

    // Recorded rollouts scored afterwards (`score-detector`) count as the run without the
    // detector: a threshold between the two episodes' largest errors catches only the failure,
    // one below both fires on the success too.
    use momart_learning::eval::{EpisodeScore, detection_counts};
    let scored = |file: &str, success, signals: &[StepSignals]| EpisodeScore {
        file: file.to_owned(),
        success,
        signals: signals.iter().map(|s| StepSignals { policy_nll: None, ..*s }).collect(),
    };
    let scores = [scored("a.mcap", false, &failed), scored("b.mcap", true, &succeeded)];
    let r = ErrorSignal::Reconstruction;
    assert_eq!(
        detection_counts(&scores, r, 0.05),
        DetectionCounts { true_positives: 1, false_positives: 0, true_negatives: 1, false_negatives: 0 }
    );
    assert_eq!(
        detection_counts(&scores, r, 0.03),
        DetectionCounts { true_positives: 1, false_positives: 1, true_negatives: 0, false_negatives: 0 }
    );
    assert_eq!(detection_counts(&scores, r, 0.1).recall(), Some(0.0));
}

/// Records an episode of `steps` actions `action(step)` from `seed`, cameras on, marked
/// successful so that training takes it.
fn record(path: &std::path::Path, seed: u64, steps: u32, action: impl Fn(u32) -> momart_sim::Action) {
    use momart_sim::episode::{EpisodeWriter, Source};
    let mut config = momart_sim::EnvConfig::new("lift-bowl");
    config.observe = momart_sim::ObservationSpec { cameras: true, laser: false };
    let mut env = momart_sim::Env::new(config, seed).expect("env");
    let first = env.observe();
    let mut writer = EpisodeWriter::create(path, &env, Source::Expert, &first).expect("writer");
    for s in 0..steps {
        let a = action(s);
        let outcome = env.step(&a).expect("step");
        writer.record(&env, &a, None, &outcome).expect("record");
    }
    writer.finish(&env, true).expect("finish");
}

/// Spinning on the spot with the arm pushed up and out: nothing like the exercise.
fn perturbed(_: u32) -> momart_sim::Action {
    momart_sim::Action::new([0.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]).expect("action")
}

fn detector_config(
    dataset: &std::path::Path,
    out: &std::path::Path,
    epochs: usize,
) -> momart_learning::train::DetectorTrainConfig {
    momart_learning::train::DetectorTrainConfig::parse(&format!(
        r#"
dataset = "{}"
out = "{}"
seed = 2

[data]
images = ["rgb"]
downsample = 6
horizon = 5
batch = 16
valid_every = 0

[model]
latent_dim = 4
prior_modes = 3
encoder = [64]
decoder = [64]
prior = [16]

[optim]
lr = 1e-3
epochs = {epochs}
steps_per_epoch = 300

[checkpoints]
every = 1
"#,
        dataset.display(),
        out.display()
    ))
    .expect("config")
}

fn train_quietly(
    config: &momart_learning::train::DetectorTrainConfig,
    resume: bool,
) -> momart_learning::train::DetectorSummary {
    use momart_learning::train::{TrainProgress, train_detector};
    train_detector(config, resume, TrainProgress { bar: false, on_epoch: &mut |_| {}, on_note: &mut |_| {} })
        .expect("train")
}

#[test]
fn a_trained_detector_scores_perturbed_states_above_held_out_expert_ones_and_catches_a_failing_policy() {
    use momart_learning::data::{CacheSelection, DatasetCache, GoalPairSampler, build_cache};
    use momart_learning::eval::{
        ErrorSignal, InterventionConfig, ModeChoice, RolloutSettings, Verdict, evaluate_detection, score_episodes,
    };
    use momart_learning::model::{
        BinaryActions, CoreConfig, GmmConfig, ImageTrunk, InputKind, ObservationEncoderConfig, ObservationInput,
        Policy, PolicyConfig,
    };
    use momart_learning::train::{epoch_dir, open_detector, pair_tensors};
    let tmp = tempfile::tempdir().expect("tmp");
    let (train_dir, probe_dir) = (tmp.path().join("train"), tmp.path().join("probe"));
    std::fs::create_dir_all(&train_dir).expect("dir");
    std::fs::create_dir_all(&probe_dir).expect("dir");
    for i in 0..4u32 {
        record(&train_dir.join(format!("exercise-{i}.mcap")), u64::from(i), 80, |s| {
            momart_sim::exercise_action(s + 5 * i)
        });
    }
    record(&probe_dir.join("a-held-out.mcap"), 4, 80, |s| momart_sim::exercise_action(s + 12));
    record(&probe_dir.join("b-perturbed.mcap"), 4, 80, perturbed);

    // Trained in one go, and in two with a resume between: the same weights.
    let config = detector_config(&train_dir, &tmp.path().join("run"), 3);
    let summary = train_quietly(&config, false);
    assert_eq!(summary.metrics.len(), 3);
    assert!(summary.metrics[2].train_reconstruction < summary.metrics[0].train_reconstruction, "{:?}", summary.metrics);
    let split = detector_config(&train_dir, &tmp.path().join("split"), 2);
    train_quietly(&split, false);
    train_quietly(&momart_learning::train::DetectorTrainConfig { optim: config.optim.clone(), ..split.clone() }, true);
    let weights = |dir: &std::path::Path| std::fs::read(dir.join("model.safetensors")).expect("weights");
    assert_eq!(weights(&epoch_dir(&config.out, 3)), weights(&epoch_dir(&split.out, 3)), "resume is exact");

    // Fine-tuning starts from the trained weights: its first epoch fits better than a fresh
    // run's first; a checkpoint of another shape is refused.
    let tuned = momart_learning::train::DetectorTrainConfig {
        init: Some(config.out.clone()),
        out: tmp.path().join("tuned"),
        optim: momart_learning::train::DetectorOptimConfig { epochs: 1, ..config.optim.clone() },
        ..config.clone()
    };
    let first = train_quietly(&tuned, false).metrics[0].train_reconstruction;
    assert!(first < summary.metrics[0].train_reconstruction, "{first} vs {:?}", summary.metrics[0]);
    // With a validation split, every epoch also decodes each pair from another pair's latent,
    // logs it and keeps it in the checkpoint (the collapse check).
    let mut validated = detector_config(&train_dir, &tmp.path().join("validated"), 1);
    validated.data.valid_every = 2;
    validated.optim.steps_per_epoch = 50;
    let m = train_quietly(&validated, false).metrics.remove(0);
    let other = m.valid_error_other_latent.expect("measured with a validation split");
    assert!(other.is_finite() && other > 0.0 && m.valid_reconstruction.is_some(), "{m:?}");
    let stored = momart_learning::train::read_detector_info(&epoch_dir(&validated.out, 1)).expect("info");
    assert_eq!(stored.valid_error_other_latent, Some(other));
    assert_eq!(summary.metrics[0].valid_error_other_latent, None, "no validation, no measure");
    // It resumes from its own checkpoints without reading its init again (moved away here).
    let moved = momart_learning::train::DetectorTrainConfig {
        init: Some(tmp.path().join("moved-away")),
        optim: momart_learning::train::DetectorOptimConfig { epochs: 2, ..config.optim.clone() },
        ..tuned.clone()
    };
    assert_eq!(train_quietly(&moved, true).metrics.len(), 2);
    let mut other = tuned.clone();
    other.model.latent_dim = 3;
    other.out = tmp.path().join("other");
    let err = momart_learning::train::train_detector(
        &other,
        false,
        momart_learning::train::TrainProgress { bar: false, on_epoch: &mut |_| {}, on_note: &mut |_| {} },
    )
    .expect_err("another shape");
    assert!(err.to_string().contains("is another detector"), "{err}");

    let (detector, info) = open_detector(&config.out).expect("detector");
    assert_eq!(info.task, "lift-bowl");
    let probe = probe_dir.join("train.cache");
    build_cache(&probe_dir, &probe, &CacheSelection { all: true, keys: Some(vec!["rgb".into()]) }, |_| {})
        .expect("cache");
    // Scored as rollouts are: every t > H against t - H.
    let scores = score_episodes(&detector, &DatasetCache::open(&probe).expect("open"), 32).expect("score");
    assert_eq!(scores[0].file, "a-held-out.mcap");
    let r = ErrorSignal::Reconstruction;
    assert_eq!(scores[0].values(r).iter().map(|e| e.0).collect::<Vec<_>>(), (6..80).collect::<Vec<_>>());
    let (held_out, perturbed) = (scores[0].mean(r), scores[1].mean(r));
    // Measured: 0.014 and 0.044 (0.023 and 0.047 when the posterior started wide and collapsed).
    assert!(perturbed > 1.5 * held_out, "held-out expert {held_out}, perturbed {perturbed}");

    // The latent carries the goal, as a posterior collapsed onto the prior would not: held-out
    // goals decoded from their own posterior's mean are closer than decoded from another pair's
    // (measured 0.0156 against 0.0211; collapsed, both were 0.0231).
    let cache = DatasetCache::open(&probe).expect("open");
    let pairs =
        GoalPairSampler::new(&cache, &[0], &["rgb"], 5, 0).expect("pairs").next_batch(&cache, 32).expect("pairs");
    let (states, goals) = pair_tensors(detector.config(), &pairs, &Device::Cpu).expect("tensors");
    let others = Tensor::cat(&[goals.narrow(0, 1, 31).expect("rest"), goals.narrow(0, 0, 1).expect("first")], 0)
        .expect("rolled");
    let error = |shown: &Tensor| {
        let errors = detector.reconstruction_given(&states, &goals, shown).expect("reconstruction");
        errors.mean_all().and_then(|e| e.to_scalar::<f32>()).expect("error")
    };
    let (own, other) = (error(&goals), error(&others));
    assert!(own < 0.9 * other, "its own goal's latent {own}, another's {other}");

    // A policy that has learnt nothing, watched over 40 steps: with psi = 0 the detector fires at
    // the first scored step (t = H + 1 = 6), recovers the arm, fails the re-check and terminates.
    let mut env = momart_sim::Env::new(momart_sim::EnvConfig::new("lift-bowl"), 0).expect("env");
    let observation = env.observe();
    let proprio = momart_sim::dataset::live_observation_arrays(&env, &observation)
        .into_iter()
        .find(|a| a.name == "proprio")
        .expect("proprio")
        .shape[0];
    let policy_config = PolicyConfig {
        observations: ObservationEncoderConfig {
            inputs: vec![ObservationInput {
                name: "proprio".into(),
                kind: InputKind::LowDim { mean: vec![0.0; proprio], std: vec![1.0; proprio] },
            }],
            trunk: ImageTrunk::Light,
            keypoints: 2,
            image_features: 4,
            scan_features: 4,
            crop: None,
        },
        core: CoreConfig::Mlp,
        actor: vec![8],
        gmm: GmmConfig { modes: 2, ..GmmConfig::default() },
        binary_actions: BinaryActions::Bernoulli,
    };
    let params = Parameters::seeded(7, DType::F32, &Device::Cpu);
    let policy = Policy::new(&policy_config, params.var_builder()).expect("policy");
    let settings = RolloutSettings {
        task: "lift-bowl".into(),
        layout: momart_sim::Layout::Standard,
        horizon: 40,
        record: Some(tmp.path().join("rollouts")),
        policy_name: "untrained".into(),
        mode: ModeChoice::Sampled,
        grasp_confirm: 1,
        binary_cutoff: 0.0,
    };
    let always = InterventionConfig {
        threshold: 0.0,
        recover_steps: 10,
        ..InterventionConfig::paper(ErrorSignal::Reconstruction)
    };
    let never = InterventionConfig { threshold: f64::INFINITY, ..always };
    let evaluation = evaluate_detection(&policy, &detector, &settings, always, &[always, never], 0, 2, 9, 2, &|_| {})
        .expect("evaluate");
    for (without, with) in &evaluation.rollouts {
        assert!(!without.success && without.steps == 40 && without.interventions.is_empty());
        assert_eq!(without.signals.first().map(|s| s.step), Some(6), "scored from t = H + 1");
        assert_eq!(without.signals.len(), 40 - 6);
        let with = with.as_ref().expect("it fired");
        let verdicts: Vec<_> = with.interventions.iter().map(|i| (i.step, i.verdict)).collect();
        assert_eq!(verdicts[0], (6, Verdict::Recover), "{verdicts:?}");
        assert_eq!(verdicts[1].1, Verdict::Terminate, "{verdicts:?}");
        assert!(with.terminated && with.steps < 40 && with.steps > 6, "{} steps", with.steps);
        // Until the detection the two rollouts are the same, step for step.
        let actions = |p: &Option<std::path::PathBuf>| {
            momart_sim::episode::read_episode(p.as_ref().expect("recorded")).expect("read").actions
        };
        let (a, b) = (actions(&without.episode), actions(&with.episode));
        assert_eq!(a[..6], b[..6]);
        assert_ne!(a[6], b[6], "the recover resets the arm instead");
    }
    let report = &evaluation.report;
    assert_eq!(
        (report.counts.true_positives, report.counts.precision(), report.counts.recall()),
        (2, Some(1.0), Some(1.0))
    );
    assert_eq!(evaluation.comparison[1].1.false_negatives, 2, "an infinite threshold never fires");
}
