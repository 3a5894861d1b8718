//! Training end to end on a tiny dataset: configs, the loss going down, checkpoints, an exact
//! resume, and rollouts of a checkpoint in the env, recorded.

use std::path::Path;

use momart_learning::data::DatasetCache;
use momart_learning::eval::{ModeChoice, OpenLoopScore, RolloutSettings, WORST_STEPS, evaluate, score_open_loop};
use momart_learning::train::{
    Algorithm, DetectorTrainConfig, TRAINED_WEIGHTS, TrainConfig, TrainProgress, best_dir, epoch_dir, load_policy,
    prepare_cache, saved_epochs, train,
};
use momart_sim::episode::{EpisodeWriter, Source, read_episode};
use momart_sim::{Action, Env, EnvConfig, Layout, ObservationSpec, exercise_action};

/// `episodes` short episodes of the exercise actions, without cameras, marked successful so that
/// training takes them.
fn dataset(dir: &Path, episodes: u32, steps: u32) {
    for i in 0..episodes {
        exercise_episode(&dir.join(format!("episode-{i}.mcap")), i, 5 * i, steps, |_| None);
    }
}

/// One episode, without cameras, marked successful: `steps` exercise actions from the
/// `first`-th, the env seeded `seed`. Where `mistake(s)` gives a label, step `s` is recorded as a
/// shown mistake with that label (the applied action, so what is observed, stays the exercise's).
fn exercise_episode(path: &Path, seed: u32, first: u32, steps: u32, mistake: impl Fn(u32) -> Option<Action>) {
    let mut config = EnvConfig::new("lift-bowl");
    config.observe = ObservationSpec::PROPRIO_ONLY;
    let mut env = Env::new(config, u64::from(seed)).expect("env");
    let observed = env.observe();
    let mut writer = EpisodeWriter::create(path, &env, Source::Expert, &observed).expect("writer");
    for s in 0..steps {
        let action = exercise_action(first + s);
        let outcome = env.step(&action).expect("step");
        let label = mistake(s);
        writer.record_labelled(&env, &action, label.as_ref(), label.is_some(), None, &outcome).expect("record");
    }
    writer.finish(&env, true).expect("finish");
}

fn tiny_config(dataset: &Path, out: &Path, epochs: usize) -> TrainConfig {
    let text = format!(
        r#"
preset = "cpu"
dataset = "{}"
out = "{}"
algorithm = "bc-rnn"
seed = 3

[data]
observations = ["proprio", "gt_nav"]
seq_len = 4
batch = 2
valid_every = 3
valid_batches = 2

[model]
rnn_hidden = 8
rnn_horizon = 4
actor = [8]
gmm_modes = 2

[optim]
lr = 1e-3
epochs = {epochs}
steps_per_epoch = 3

[checkpoints]
every = 1

[eval]
every = 0
"#,
        dataset.display(),
        out.display()
    );
    TrainConfig::parse(&text).expect("config")
}

fn quiet() -> (impl FnMut(&momart_learning::train::EpochMetrics), impl FnMut(&str)) {
    (|_: &momart_learning::train::EpochMetrics| {}, |_: &str| {})
}

fn run(config: &TrainConfig, resume: bool) -> anyhow::Result<momart_learning::train::TrainSummary> {
    let (mut on_epoch, mut on_note) = quiet();
    train(config, resume, TrainProgress { bar: false, on_epoch: &mut on_epoch, on_note: &mut on_note })
}

fn weights(dir: &Path) -> Vec<(String, Vec<f32>)> {
    weights_in(dir, "model.safetensors")
}

/// The tensors of `dir/file`, sorted by name.
fn weights_in(dir: &Path, file: &str) -> Vec<(String, Vec<f32>)> {
    let tensors = candle_core::safetensors::load(dir.join(file), &candle_core::Device::Cpu).expect("load");
    let mut out: Vec<(String, Vec<f32>)> =
        tensors.into_iter().map(|(k, v)| (k, v.flatten_all().expect("flat").to_vec1().expect("vec"))).collect();
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

#[test]
fn presets_merge_with_the_file_and_bad_settings_are_refused() {
    let paper = TrainConfig::parse("preset = \"paper\"\n[data]\nbatch = 4\n").expect("paper");
    assert_eq!((paper.data.seq_len, paper.data.batch, paper.model.rnn_hidden), (50, 4, 1200));
    assert_eq!(paper.model.tiers.len(), 2);
    let cpu = TrainConfig::parse("").expect("cpu is the default");
    assert_eq!(cpu, TrainConfig::preset(momart_learning::train::Preset::Cpu));
    // Every algorithm of both presets is a config that trains as it stands (the cpu preset's
    // tiers once ran past its 10-step windows and were refused).
    for preset in ["cpu", "paper"] {
        for algorithm in ["bc", "bc-rnn", "bc-tiered-rnn"] {
            let text = format!("preset = \"{preset}\"\nalgorithm = \"{algorithm}\"\n");
            TrainConfig::parse(&text).unwrap_or_else(|e| panic!("{preset} {algorithm}: {e}"));
        }
    }
    let typo = TrainConfig::parse("[optim]\nlearning_rate = 0.1\n").expect_err("unknown field");
    assert!(typo.to_string().contains("learning_rate"), "{typo}");
    let long = TrainConfig::parse("[model]\nrnn_horizon = 50\n").expect_err("horizon past the window");
    assert!(long.to_string().contains("rnn_horizon"), "{long}");
    // A tier written before tiers had layers (a stored run's config) has one; none is refused.
    let tiers = |layers: &str| {
        format!(
            "algorithm = \"bc-tiered-rnn\"\n[model]\ntiers = [{{ hidden = 8, {layers} period = 1, horizon = 10 }}, \
             {{ hidden = 4, period = 5, horizon = 2 }}]\n"
        )
    };
    let old = TrainConfig::parse(&tiers("")).expect("tiers without layers");
    assert_eq!(old.model.tiers.iter().map(|t| t.layers).collect::<Vec<_>>(), [1, 1]);
    assert_eq!(TrainConfig::parse(&tiers("layers = 2,")).expect("two layers").model.tiers[0].layers, 2);
    let none = TrainConfig::parse(&tiers("layers = 0,")).expect_err("a tier without layers");
    assert!(none.to_string().contains("tier 0: layers must be at least 1"), "{none}");
    // The config a checkpoint stores reads back as itself.
    assert_eq!(TrainConfig::parse(&paper.to_toml().expect("toml")).expect("again"), paper);
    // robomimic's step decay: the rate falls after each named epoch, as MultiStepLR stepped once
    // an epoch gives it.
    let decayed =
        TrainConfig::parse("[optim]\nlr = 1e-3\nlr_decay_epochs = [2, 4]\nlr_decay_factor = 0.5\n").expect("decay");
    let rates: Vec<f64> = (1..=5).map(|e| decayed.optim.lr_at(e)).collect();
    assert_eq!(rates, [1e-3, 1e-3, 5e-4, 5e-4, 2.5e-4]);
    assert_eq!(cpu.optim.lr_at(1000), cpu.optim.lr, "no schedule: a constant rate");
    for bad in ["lr_decay_epochs = [4, 2]", "lr_decay_epochs = [0]", "lr_decay_factor = 0.0", "lr_decay_factor = 2.0"] {
        let err = TrainConfig::parse(&format!("[optim]\n{bad}\n")).expect_err(bad);
        assert!(err.to_string().contains("lr_decay"), "{bad}: {err}");
    }
    for bad in ["binary_cutoff = 0.5", "binary_cutoff = -0.1"] {
        let err = TrainConfig::parse(&format!("[eval]\n{bad}\n")).expect_err(bad);
        assert!(err.to_string().contains("eval.binary_cutoff: the binary cutoff must be in [0, 0.5)"), "{bad}: {err}");
    }
    assert_eq!(cpu.eval.binary_cutoff, momart_learning::model::DEFAULT_BINARY_CUTOFF);
}

#[test]
fn training_fits_writes_checkpoints_and_resumes_exactly() {
    let dir = tempfile::tempdir().expect("tmp");
    let data = dir.path().join("data");
    std::fs::create_dir(&data).expect("mkdir");
    dataset(&data, 3, 12);

    let straight = dir.path().join("straight");
    let summary = run(&tiny_config(&data, &straight, 2), false).expect("train");
    assert_eq!(summary.metrics.len(), 2);
    assert!(summary.metrics.iter().all(|m| m.train_loss.is_finite() && m.valid_loss.is_some()));
    assert_eq!(saved_epochs(&straight).expect("epochs"), [1, 2]);
    assert!(straight.join("loss.png").exists() && straight.join("metrics.jsonl").exists());
    assert!(summary.best.as_ref().is_some_and(|b| b.join("model.safetensors").exists()));

    // A second start into the same folder is refused; a resume continues.
    let stopped = dir.path().join("stopped");
    run(&tiny_config(&data, &stopped, 1), false).expect("first epoch");
    let again = run(&tiny_config(&data, &stopped, 2), false).expect_err("out holds a run");
    assert!(again.to_string().contains("--resume"), "{again}");
    let mut other = tiny_config(&data, &stopped, 2);
    other.optim.lr = 0.5;
    let changed = run(&other, true).expect_err("other settings");
    assert!(changed.to_string().contains("other settings"), "{changed}");
    // Settings the algorithm does not read may differ (the preset's tiers changing under a
    // BC-RNN run); ones it reads may not.
    let mut new_preset = tiny_config(&data, &stopped, 2);
    new_preset.model.tiers[0].hidden += 1;
    let mut other_core = new_preset.clone();
    other_core.model.rnn_horizon -= 1;
    let changed = run(&other_core, true).expect_err("another recurrent core");
    assert!(changed.to_string().contains("another network"), "{changed}");
    // Other data (other statistics) is refused too.
    let other_data = dir.path().join("other-data");
    std::fs::create_dir(&other_data).expect("mkdir");
    dataset(&other_data, 3, 20);
    let moved_data = run(&tiny_config(&other_data, &stopped, 2), true).expect_err("other data");
    assert!(moved_data.to_string().contains("other data"), "{moved_data}");
    let resumed = run(&new_preset, true).expect("resume");
    assert_eq!(resumed.metrics.len(), 2);
    for (a, b) in summary.metrics.iter().zip(&resumed.metrics) {
        assert_eq!((a.epoch, a.train_loss, a.valid_loss), (b.epoch, b.train_loss, b.valid_loss));
    }
    assert_eq!(weights(&epoch_dir(&straight, 2)), weights(&epoch_dir(&stopped, 2)), "identical weights after resume");
    let log = std::fs::read_to_string(stopped.join("metrics.jsonl")).expect("log");
    assert_eq!(log.lines().count(), 2, "the log holds each epoch once");

    // With a weight average the model saved is the average, the trained weights are beside it,
    // and a resume continues both exactly.
    let averaged = |out: &Path, epochs| {
        let mut config = tiny_config(&data, out, epochs);
        config.optim.ema_decay = 0.5;
        config
    };
    let (straight_avg, stopped_avg) = (dir.path().join("straight-avg"), dir.path().join("stopped-avg"));
    let uninterrupted = run(&averaged(&straight_avg, 2), false).expect("averaged");
    run(&averaged(&stopped_avg, 1), false).expect("first epoch");
    let continued = run(&averaged(&stopped_avg, 2), true).expect("resume");
    assert_eq!(weights(&epoch_dir(&straight_avg, 2)), weights(&epoch_dir(&stopped_avg, 2)));
    let valid = |s: &momart_learning::train::TrainSummary| s.metrics.iter().map(|m| m.valid_loss).collect::<Vec<_>>();
    assert_eq!(valid(&uninterrupted), valid(&continued));
    let trained = |dir: &Path| weights_in(dir, TRAINED_WEIGHTS);
    let (average, weights_now) = (weights(&epoch_dir(&stopped_avg, 2)), trained(&epoch_dir(&stopped_avg, 2)));
    assert_eq!(weights_now, trained(&epoch_dir(&straight_avg, 2)));
    assert_ne!(average, weights_now, "the average lags the trained weights");
    // The same trained weights as a run without the average: it only watches them.
    assert_eq!(weights_now, weights(&epoch_dir(&straight, 2)));
    assert!(!epoch_dir(&straight, 2).join(TRAINED_WEIGHTS).exists(), "no second copy without an average");
    // A decayed rate trains the first epoch as the constant one and the second otherwise, and a
    // resume continues on the schedule.
    let decayed = |out: &Path, epochs| {
        let mut config = tiny_config(&data, out, epochs);
        config.optim.lr_decay_epochs = vec![1];
        config
    };
    let (straight_decay, stopped_decay) = (dir.path().join("straight-decay"), dir.path().join("stopped-decay"));
    let with_decay = run(&decayed(&straight_decay, 2), false).expect("decayed");
    assert_eq!(with_decay.metrics[0].train_loss, summary.metrics[0].train_loss);
    assert_eq!(weights(&epoch_dir(&straight_decay, 1)), weights(&epoch_dir(&straight, 1)));
    assert_ne!(weights(&epoch_dir(&straight_decay, 2)), weights(&epoch_dir(&straight, 2)));
    run(&decayed(&stopped_decay, 1), false).expect("first epoch");
    run(&decayed(&stopped_decay, 2), true).expect("resume");
    assert_eq!(weights(&epoch_dir(&straight_decay, 2)), weights(&epoch_dir(&stopped_decay, 2)));
    let mut bad = averaged(&dir.path().join("bad-avg"), 1);
    bad.optim.ema_decay = 1.0;
    assert!(run(&bad, false).expect_err("decay 1").to_string().contains("ema_decay"));

    // Fine-tuning from a checkpoint starts from its weights and keeps its normalisation: the
    // first epoch's loss is that of the third epoch of a continued run, not of a fresh first.
    let mut tuned = tiny_config(&data, &dir.path().join("tuned"), 1);
    tuned.init = Some(straight.clone());
    let first = run(&tuned, false).expect("fine-tune").metrics[0].train_loss;
    assert!(first < summary.metrics[0].train_loss, "{first} vs {:?}", summary.metrics[0]);
    let (_, tuned_info) = load_policy(&epoch_dir(&tuned.out, 1)).expect("tuned");
    let (_, init_info) = load_policy(&epoch_dir(&straight, 2)).expect("init");
    assert_eq!(tuned_info.policy, init_info.policy);
    // It resumes from its own checkpoints, without reading its init again (moved away here; an
    // older run's config may spell it relative to another folder), and keeps the init's
    // normalisation.
    let mut moved = tiny_config(&data, &tuned.out, 2);
    moved.init = Some(dir.path().join("moved-away"));
    assert_eq!(run(&moved, true).expect("resume without the init").metrics.len(), 2);
    assert_eq!(load_policy(&epoch_dir(&tuned.out, 2)).expect("resumed").1.policy, init_info.policy);
    let mut other = tiny_config(&data, &dir.path().join("other"), 1);
    other.init = Some(straight.clone());
    other.model.rnn_hidden = 5;
    let err = run(&other, false).expect_err("another network");
    assert!(err.to_string().contains("is another network"), "{err}");

    // A checkpoint's policy rolls out in the env, recorded as an episode of the policy.
    let (policy, info) = load_policy(&epoch_dir(&stopped, 2)).expect("load");
    assert_eq!((info.epoch, info.task.as_str()), (2, "lift-bowl"));
    let settings = RolloutSettings {
        task: info.task.clone(),
        layout: Layout::Standard,
        horizon: 6,
        record: Some(dir.path().join("rollouts")),
        policy_name: "tiny".into(),
        mode: ModeChoice::Sampled,
        grasp_confirm: 1,
        binary_cutoff: 0.0,
    };
    // A step limit past the task's horizon, where the env ends every episode, is refused.
    let too_long = RolloutSettings { horizon: 1_000_000, record: None, ..settings.clone() };
    let refused = evaluate(&policy, &too_long, 40, 1, 9, 1, &|_| {}).expect_err("past the task's horizon");
    assert!(refused.to_string().contains("task's own horizon"), "{refused}");
    let first = evaluate(&policy, &settings, 40, 2, 9, 2, &|_| {}).expect("evaluate");
    // A finished episode is never overwritten: the second evaluation records elsewhere.
    let settings_again = RolloutSettings { record: Some(dir.path().join("rollouts-again")), ..settings.clone() };
    assert!(evaluate(&policy, &settings, 40, 1, 9, 1, &|_| {}).is_err(), "a recorded rollout is not overwritten");
    let second = evaluate(&policy, &settings_again, 40, 2, 9, 1, &|_| {}).expect("evaluate");
    assert_eq!(first.rollouts.iter().map(|r| r.steps).collect::<Vec<_>>(), [6, 6]);
    let episode = read_episode(first.rollouts[0].episode.as_ref().expect("recorded")).expect("read");
    assert_eq!(episode.steps(), 6);
    assert_eq!(episode.metadata.header.source, Source::Policy { name: "tiny".into() });
    // The same seeds give the same actions, whatever the number of threads.
    let again = read_episode(second.rollouts[0].episode.as_ref().expect("recorded")).expect("read");
    let actions = |e: &momart_sim::episode::EpisodeData| e.actions.iter().map(|a| a.action).collect::<Vec<_>>();
    assert_eq!(actions(&episode), actions(&again));
    // Acting with the most likely component draws nothing: another sampling seed, the same actions.
    let most_likely = |name: &str, sample_seed: u64| {
        let settings =
            RolloutSettings { record: Some(dir.path().join(name)), mode: ModeChoice::MostLikely, ..settings.clone() };
        let evaluation = evaluate(&policy, &settings, 40, 1, sample_seed, 1, &|_| {}).expect("evaluate");
        read_episode(evaluation.rollouts[0].episode.as_ref().expect("recorded")).expect("read")
    };
    let (a, b) = (most_likely("most-likely-9", 9), most_likely("most-likely-10", 10));
    assert_eq!(actions(&a), actions(&b));
    assert_ne!(actions(&a), actions(&episode), "the sampled rollout adds the low noise");
}

#[test]
fn a_recurrent_policy_fits_one_episode_almost_deterministically() {
    let dir = tempfile::tempdir().expect("tmp");
    let data = dir.path().join("data");
    std::fs::create_dir(&data).expect("mkdir");
    dataset(&data, 1, 24);
    let mut config = tiny_config(&data, &dir.path().join("run"), 8);
    config.data.valid_every = 0;
    config.data.batch = 8;
    config.optim.steps_per_epoch = 40;
    config.optim.lr = 3e-3;
    config.model.rnn_hidden = 32;
    config.model.actor = vec![32];
    let summary = run(&config, false).expect("train");
    let (first, last) = (summary.metrics[0].train_loss, summary.metrics[summary.metrics.len() - 1].train_loss);
    // 10 action dimensions with scales near the 0.01 floor: -10 is a spread of ~0.1 per dimension.
    assert!(last < first && last < -10.0, "loss {first} -> {last}");
    // Fed the episode's own observations, stepping as a rollout does, the fitted policy
    // reproduces its actions far more closely than after its first epoch.
    let cache = DatasetCache::open(&data.join("train.cache")).expect("cache");
    let open_loop = |epoch: usize| {
        let (policy, _) = load_policy(&epoch_dir(&config.out, epoch)).expect("checkpoint");
        let scores = score_open_loop(&policy, &cache, &[0]).expect("open loop");
        assert_eq!((scores.len(), scores[0].steps), (1, 24));
        scores[0].clone()
    };
    let (early, fitted) = (open_loop(1), open_loop(8));
    let mean_error = |s: &OpenLoopScore| s.action_error.iter().sum::<f64>() / s.action_error.len() as f64;
    assert!(fitted.nll < early.nll - 5.0, "NLL {} -> {}", early.nll, fitted.nll);
    assert!(mean_error(&fitted) < 0.5 * mean_error(&early), "error {} -> {}", mean_error(&early), mean_error(&fitted));
    assert!(fitted.mode_weight > 0.0 && fitted.mode_weight <= 1.0);
    // The least likely steps, worst first, each at least the mean.
    assert_eq!(fitted.worst_steps.len(), WORST_STEPS);
    assert!(fitted.worst_steps.windows(2).all(|w| w[0].1 >= w[1].1) && fitted.worst_steps[0].1 >= fitted.nll);
    assert!(fitted.worst_steps.iter().all(|&(t, _)| t < 24));
    assert!(score_open_loop(&load_policy(&epoch_dir(&config.out, 8)).expect("p").0, &cache, &[5]).is_err());
}

#[test]
fn open_loop_scores_leave_shown_mistakes_out() {
    let dir = tempfile::tempdir().expect("tmp");
    let data = dir.path().join("data");
    std::fs::create_dir(&data).expect("mkdir");
    dataset(&data, 1, 24);
    let mut config = tiny_config(&data, &dir.path().join("run"), 1);
    config.data.valid_every = 0;
    run(&config, false).expect("train");
    let (policy, _) = load_policy(&epoch_dir(&config.out, 1)).expect("checkpoint");
    let keys: Vec<String> = config.data.observations.clone();
    let score = |label: f32| {
        let folder = dir.path().join(format!("mistakes-{label}"));
        std::fs::create_dir(&folder).expect("mkdir");
        let wrong = Action::new([label; momart_sim::ACTION_DIM]).expect("action");
        exercise_episode(&folder.join("episode-0.mcap"), 0, 0, 24, |s| (10..14).contains(&s).then_some(wrong));
        let cache = prepare_cache(&folder, &keys, &mut |_| {}).expect("cache");
        score_open_loop(&policy, &cache, &[0]).expect("open loop").remove(0)
    };
    let (a, b) = (score(-1.0), score(1.0));
    // The mistakes' labels count for nothing: only the 20 taught steps are scored.
    assert_eq!(a.steps, 20);
    assert_eq!(a, OpenLoopScore { file: a.file.clone(), ..b.clone() });
    assert!(a.worst_steps.iter().all(|&(t, _)| !(10..14).contains(&t)), "{:?}", a.worst_steps);
}

#[test]
fn the_recipes_are_configs_and_the_second_stage_starts_from_the_first() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("recipes");
    for (name, algorithm) in [
        ("table-setup-bc-rnn", Algorithm::BcRnn),
        ("table-setup-bc-tiered-rnn", Algorithm::BcTieredRnn),
        ("table-cleanup-to-sink-bc-rnn", Algorithm::BcRnn),
    ] {
        let first = TrainConfig::load(&dir.join(format!("{name}.toml"))).expect("first stage");
        let second = TrainConfig::load(&dir.join(format!("{name}-finetune.toml"))).expect("second stage");
        assert_eq!(first.algorithm, algorithm, "{name}");
        assert_eq!(second.init, Some(epoch_dir(&first.out, first.optim.epochs)), "{name}");
        assert_eq!((&second.dataset, &second.data, &second.model), (&first.dataset, &first.data, &first.model));
        assert_eq!((&second.algorithm, second.seed), (&first.algorithm, first.seed));
        assert!(second.optim.lr < first.optim.lr && second.optim.ema_decay > 0.0, "{name}");
    }
}

#[test]
fn the_few_shot_recipes_start_from_the_standard_kitchens_and_differ_from_scratch_only_in_that() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("recipes");
    let load = |name: &str| TrainConfig::load(&dir.join(format!("{name}.toml"))).expect(name);
    let standard = load("table-setup-bc-rnn-finetune");
    let fine_tuned = load("table-setup-shifted-fewshot-bc-rnn");
    let scratch = load("table-setup-shifted-fewshot-bc-rnn-scratch");
    assert_eq!(fine_tuned.init, Some(best_dir(&standard.out)));
    assert_eq!(
        (&fine_tuned.data, &fine_tuned.model, &fine_tuned.algorithm),
        (&standard.data, &standard.model, &standard.algorithm)
    );
    assert_eq!((fine_tuned.eval.layout, fine_tuned.eval.episodes), (Layout::Shifted, 30));
    assert_ne!(fine_tuned.out, scratch.out);
    assert_eq!(scratch.init, None);
    assert_eq!(TrainConfig { init: None, out: scratch.out.clone(), ..fine_tuned }, scratch);

    let load = |name: &str| DetectorTrainConfig::load(&dir.join(format!("{name}.toml"))).expect(name);
    let standard = load("table-setup-detector");
    let few_shot = load("table-setup-shifted-fewshot-detector");
    assert_eq!(few_shot.init.as_ref(), Some(&standard.out));
    assert_eq!((&few_shot.data, &few_shot.model, &few_shot.optim), (&standard.data, &standard.model, &standard.optim));
    assert_ne!(few_shot.dataset, standard.dataset);
}

#[test]
fn a_configs_relative_paths_are_stored_so_that_the_run_folders_copy_finds_them() {
    // As `train --config learning/recipes/X.toml` from the repository's root: the config's
    // folder is itself relative. The run keeps the config it was started with; read again from
    // the run's own folder (`--resume`, `train --config RUN/config.toml`), its paths must still
    // name the same folders.
    let tmp = tempfile::tempdir().expect("tmp");
    let recipes = tmp.path().join("learning").join("recipes");
    std::fs::create_dir_all(&recipes).expect("dir");
    std::fs::write(recipes.join("run.toml"), "dataset = \"../../data/d\"\nout = \"../../runs/r\"\n").expect("config");
    let relative = relative_to_current_folder(&recipes.join("run.toml"));
    assert!(relative.is_relative());
    let config = TrainConfig::load(&relative).expect("load");
    assert!(config.dataset.is_absolute() && config.out.is_absolute(), "{config:?}");
    assert!(config.out.starts_with(tmp.path()), "{config:?}");
    let stored = tmp.path().join("runs").join("r");
    std::fs::create_dir_all(&stored).expect("dir");
    std::fs::write(stored.join("config.toml"), config.to_toml().expect("toml")).expect("stored");
    let again = TrainConfig::load(&stored.join("config.toml")).expect("the stored config");
    assert_eq!((again.dataset, again.out), (config.dataset, config.out));
}

/// The absolute `path` relative to the current folder, as a command line would give it.
fn relative_to_current_folder(path: &Path) -> std::path::PathBuf {
    let cwd = std::env::current_dir().expect("cwd");
    let ups = cwd.components().count() - 1;
    let mut relative: std::path::PathBuf = std::iter::repeat_n("..", ups).collect();
    relative.push(path.strip_prefix("/").expect("absolute"));
    relative
}
