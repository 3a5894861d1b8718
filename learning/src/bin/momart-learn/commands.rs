//! The subcommands that train and evaluate.

use std::path::Path;
use std::time::Instant;

use candle_core::{DType, Device};
use momart_learning::data::{SequenceSampler, split_by_episode};
use momart_learning::eval::{RolloutSettings, default_jobs, evaluate, score_open_loop};
use momart_learning::model::{Crop, Parameters, Policy};
use momart_learning::train::{
    EpochMetrics, TrainConfig, TrainProgress, batch_tensors, on_rayon_worker, open_checkpoint, policy_config, prefetch,
    prepare_cache, sampled_keys, take_batch, train as run_training,
};
use rand::SeedableRng as _;

fn print_epoch(m: &EpochMetrics) {
    let mut line = format!("epoch {:>4}: train loss {:>8.4}", m.epoch, m.train_loss);
    if let Some(v) = m.valid_loss {
        line += &format!(", valid loss {v:>8.4}");
    }
    line += &format!(", {:.0} samples/s (load {:.1} s, step {:.1} s)", m.samples_per_s, m.load_s, m.step_s);
    if let (Some(s), Some(len), Some(ms)) = (m.success_rate, m.mean_steps, m.policy_ms) {
        line += &format!(", success {:.0}% in {len:.0} steps, policy {ms:.2} ms/step", 100.0 * s);
    }
    println!("{line}");
}

pub fn train(config: &TrainConfig, resume: bool) -> anyhow::Result<()> {
    let bar = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let start = Instant::now();
    let summary = run_training(
        config,
        resume,
        TrainProgress { bar, on_epoch: &mut print_epoch, on_note: &mut |note| eprintln!("{note}") },
    )?;
    println!(
        "{} epochs, {} weights, {:.1} min; metrics in {}, plots loss.png{}",
        summary.metrics.len(),
        summary.parameters,
        start.elapsed().as_secs_f64() / 60.0,
        config.out.join("metrics.jsonl").display(),
        if summary.best_three_success().is_some() { " and success.png" } else { "" }
    );
    if let Some(best) = summary.best_three_success() {
        println!("mean success of the three best evaluations: {:.1}%", 100.0 * best);
    }
    if let Some(best) = &summary.best {
        println!("best checkpoint: {}", best.display());
    }
    Ok(())
}

/// Rolls the checkpoint out from `episodes` consecutive seeds and prints each rollout and the
/// success rate; an empty `settings.task` is the policy's own.
pub fn eval(
    checkpoint: &Path,
    mut settings: RolloutSettings,
    episodes: usize,
    seed: u64,
    sample_seed: u64,
    jobs: Option<usize>,
) -> anyhow::Result<()> {
    let (policy, info) = open_checkpoint(checkpoint)?;
    if settings.task.is_empty() {
        settings.task.clone_from(&info.task);
    }
    let jobs = jobs.unwrap_or_else(default_jobs);
    let start = Instant::now();
    let evaluation = evaluate(&policy, &settings, seed, episodes, sample_seed, jobs, &|r| {
        println!(
            "  seed {}: {} in {} steps, stages {:?}{}",
            r.seed,
            if r.success { "success" } else { "failure" },
            r.steps,
            r.stages,
            r.episode.as_ref().map(|p| format!(", recorded {}", p.display())).unwrap_or_default()
        );
    })?;
    println!(
        "{} {} (epoch {}, {:?} mode, gripper changes after {} draws, binary cutoff {}): success {:.1}% of {} rollouts, mean length {:.0} steps, policy {:.2} ms/step, {:.1} min on {jobs} threads",
        settings.task,
        settings.layout,
        info.epoch,
        settings.mode,
        settings.grasp_confirm,
        settings.binary_cutoff,
        100.0 * evaluation.success_rate(),
        evaluation.rollouts.len(),
        evaluation.mean_steps(),
        evaluation.policy_ms(),
        start.elapsed().as_secs_f64() / 60.0
    );
    Ok(())
}

/// Times the loader alone, then whole training steps, then both as `train` runs them, for a
/// config's model and data.
pub fn bench_train(config: &TrainConfig, steps: usize) -> anyhow::Result<()> {
    let cache = prepare_cache(&config.dataset, &config.data.observations, &mut |note| eprintln!("{note}"))?;
    let policy_config = policy_config(config, &cache)?;
    let params = Parameters::seeded(config.seed, DType::F32, &Device::Cpu);
    let policy = Policy::new(&policy_config, params.var_builder())?;
    let mut adam = momart_learning::train::Adam::new(params.vars(), config.optim.lr)?;
    let (train_episodes, _) = split_by_episode(&cache, config.data.valid_every, config.seed);
    let keys = sampled_keys(config);
    let mut sampler = SequenceSampler::new(&cache, &train_episodes, &keys, config.data.seq_len, config.seed)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(config.seed);
    let samples = config.data.batch * config.data.seq_len;
    let (mut load, mut forward, mut backward, mut update) = (0.0, 0.0, 0.0, 0.0);
    // The fastest step too: on a shared machine the mean carries the neighbours' load.
    let mut fastest = f64::INFINITY;
    // On a worker of rayon's pool, as `train` runs its steps (`on_rayon_worker`'s why).
    on_rayon_worker(|| -> anyhow::Result<()> {
        for i in 0..steps + 2 {
            let t0 = Instant::now();
            let batch = sampler.next_batch(&cache, config.data.batch)?;
            let b = batch_tensors(&policy_config, &batch, Crop::Random(&mut rng), &Device::Cpu)?;
            let t1 = Instant::now();
            let loss = policy.loss(&b.inputs, &b.actions, b.weights.as_ref(), true)?;
            let t2 = Instant::now();
            let grads = loss.backward()?;
            let t3 = Instant::now();
            adam.step(&grads)?;
            let t4 = Instant::now();
            if i >= 2 {
                load += (t1 - t0).as_secs_f64();
                forward += (t2 - t1).as_secs_f64();
                backward += (t3 - t2).as_secs_f64();
                update += (t4 - t3).as_secs_f64();
                fastest = fastest.min((t4 - t1).as_secs_f64());
            }
        }
        Ok(())
    })?;
    let n = steps as f64;
    let step = forward + backward + update;
    println!(
        "{:?}, {} weights, batch {} x {} steps, {steps} steps:",
        config.algorithm,
        params.count(),
        config.data.batch,
        config.data.seq_len
    );
    println!("  loader alone: {:.1} ms/batch, {:.0} samples/s", 1e3 * load / n, n * samples as f64 / load);
    println!(
        "  training step: {:.1} ms (forward {:.1}, backward {:.1}, update {:.1}), {:.0} samples/s",
        1e3 * step / n,
        1e3 * forward / n,
        1e3 * backward / n,
        1e3 * update / n,
        n * samples as f64 / step
    );
    println!("  fastest step: {:.1} ms, {:.0} samples/s", 1e3 * fastest, samples as f64 / fastest);
    println!("  both, one after the other: {:.0} samples/s", n * samples as f64 / (load + step));
    // As `train` runs: each batch prepared on a thread of its own while the step before trains.
    let t = Instant::now();
    on_rayon_worker(|| {
        std::thread::scope(|scope| -> anyhow::Result<()> {
            let batches = prefetch(scope, steps, || {
                let batch = sampler.next_batch(&cache, config.data.batch)?;
                batch_tensors(&policy_config, &batch, Crop::Random(&mut rng), &Device::Cpu)
            });
            for _ in 0..steps {
                let b = take_batch(&batches)?;
                let loss = policy.loss(&b.inputs, &b.actions, b.weights.as_ref(), true)?;
                adam.step(&loss.backward()?)?;
            }
            Ok(())
        })
    })?;
    println!(
        "  training as `train` runs it (batches prepared a step ahead): {:.0} samples/s",
        n * samples as f64 / t.elapsed().as_secs_f64()
    );
    // Inference: one step of a rollout (batch 1), recurrent state carried.
    let batch = sampler.next_batch(&cache, 1)?;
    let inputs = batch_tensors(&policy_config, &batch, Crop::Centre, &Device::Cpu)?.inputs;
    let one: Vec<_> = inputs.iter().map(|t| t.narrow(0, 0, 1)).collect::<Result<_, _>>()?;
    let mut state = policy.start()?;
    let runs = 200;
    let t = Instant::now();
    for _ in 0..runs {
        std::hint::black_box(policy.act(&one, &mut state, momart_learning::model::DEFAULT_BINARY_CUTOFF, &mut rng)?);
    }
    println!("  inference: {:.2} ms per 20 Hz step (network only)", 1e3 * t.elapsed().as_secs_f64() / runs as f64);
    Ok(())
}

pub fn open_loop(checkpoint: &Path, dataset: Option<&Path>, episodes: usize) -> anyhow::Result<()> {
    let (policy, info) = open_checkpoint(checkpoint)?;
    let config = TrainConfig::parse(&info.train_config)?;
    let dataset = dataset.unwrap_or(&config.dataset);
    let keys: Vec<String> = policy.config().observations.inputs.iter().map(|i| i.name.clone()).collect();
    let cache = prepare_cache(dataset, &keys, &mut |note| eprintln!("{note}"))?;
    // The training run's split, where this is its dataset; otherwise every episode is "other".
    let same = std::fs::canonicalize(dataset).ok() == std::fs::canonicalize(&config.dataset).ok();
    let splits: Vec<(&str, Vec<usize>)> = if same {
        let (train, valid) = split_by_episode(&cache, config.data.valid_every, config.seed);
        vec![("train", train), ("valid", valid)]
    } else {
        vec![("other", (0..cache.header().episodes.len()).collect())]
    };
    let names = momart_sim::ACTION_NAMES;
    println!("| split | episode | steps | NLL | least likely steps (NLL) | mode weight | {} |", names.join(" | "));
    println!("|---|---|---|---|---|---|{}", "---|".repeat(names.len()));
    let start = Instant::now();
    let mut steps = 0;
    for (split, chosen) in &splits {
        let chosen: Vec<usize> = chosen.iter().copied().take(episodes).collect();
        let scores = score_open_loop(&policy, &cache, &chosen)?;
        for s in &scores {
            let errors: Vec<String> = s.action_error.iter().map(|e| format!("{e:.3}")).collect();
            let worst: Vec<String> = s.worst_steps.iter().map(|(t, nll)| format!("{t} ({nll:.0})")).collect();
            println!(
                "| {split} | {} | {} | {:.2} | {} | {:.2} | {} |",
                s.file,
                s.steps,
                s.nll,
                worst.join(", "),
                s.mode_weight,
                errors.join(" | ")
            );
            steps += s.steps;
        }
        if !scores.is_empty() {
            let n = scores.len() as f64;
            let mean = |f: &dyn Fn(&momart_learning::eval::OpenLoopScore) -> f64| scores.iter().map(f).sum::<f64>() / n;
            let errors: Vec<String> =
                (0..names.len()).map(|i| format!("{:.3}", mean(&|s| s.action_error[i]))).collect();
            println!(
                "| {split} | mean of {} | | {:.2} | | {:.2} | {} |",
                scores.len(),
                mean(&|s| s.nll),
                mean(&|s| s.mode_weight),
                errors.join(" | ")
            );
        }
    }
    println!(
        "policy of {} (epoch {}): {steps} steps in {:.1} s; the errors are of the most likely mode's mean against the recorded action",
        info.task,
        info.epoch,
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
