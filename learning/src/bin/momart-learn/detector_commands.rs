//! The subcommands of the error detector: training it, and the counterfactual evaluation of a
//! policy with it (the paper's Table 2 row and the appendix's comparison of signals).

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context as _;
use momart_learning::data::{CacheSelection, DatasetCache, build_cache};
use momart_learning::eval::{
    DetectionEvaluation, EpisodeScore, ErrorSignal, InterventionConfig, RolloutSettings, default_jobs,
    detection_counts, evaluate_detection, failure_auroc, score_episodes,
};
use momart_learning::train::{
    DetectorCheckpointInfo, DetectorEpochMetrics, DetectorTrainConfig, TrainProgress, collapse_warning,
    open_checkpoint, open_detector, train_detector, write_signal_plot,
};

fn print_epoch(m: &DetectorEpochMetrics) {
    let mut line = format!(
        "epoch {:>4}: train loss {:.5} (reconstruction {:.5}, kl {:.2})",
        m.epoch, m.train_loss, m.train_reconstruction, m.train_kl
    );
    if let (Some(v), Some(p50), Some(p99)) = (m.valid_reconstruction, m.valid_error_p50, m.valid_error_p99) {
        line += &format!(", valid reconstruction {v:.5} (median {p50:.5}, 99th percentile {p99:.5})");
    }
    if let Some(other) = m.valid_error_other_latent {
        line += &format!(", with another pair's latent {other:.5}");
    }
    line += &format!(", {:.0} pairs/s", m.pairs_per_s);
    println!("{line}");
}

/// The training's collapse check, again where a stored detector is used.
fn warn_if_collapsed(info: &DetectorCheckpointInfo) {
    if let Some(warning) = collapse_warning(info.epoch, info.valid_reconstruction, info.valid_error_other_latent) {
        eprintln!("{warning}");
    }
}

pub fn train(config: &DetectorTrainConfig, resume: bool) -> anyhow::Result<()> {
    let bar = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let start = Instant::now();
    let summary = train_detector(
        config,
        resume,
        TrainProgress { bar, on_epoch: &mut print_epoch, on_note: &mut |note| eprintln!("{note}") },
    )?;
    println!(
        "{} epochs, {} weights, {:.1} min; metrics in {}, plot loss.png",
        summary.metrics.len(),
        summary.parameters,
        start.elapsed().as_secs_f64() / 60.0,
        config.out.join("metrics.jsonl").display(),
    );
    if let Some(best) = &summary.best {
        println!("best checkpoint: {}", best.display());
    }
    Ok(())
}

/// What `eval --detector` is asked.
pub struct DetectionRequest {
    pub detector: PathBuf,
    pub intervention: InterventionConfig,
    /// The appendix's comparison: each signal at its threshold.
    pub compare: Vec<InterventionConfig>,
    /// Where the report, every rollout's signals and their plots go.
    pub report: Option<PathBuf>,
}

/// Parses `signal=threshold` pairs; signals not named keep the paper's thresholds.
pub fn comparison(pairs: &[String], base: InterventionConfig) -> anyhow::Result<Vec<InterventionConfig>> {
    let mut settings: Vec<InterventionConfig> = ErrorSignal::ALL
        .iter()
        .map(|&signal| InterventionConfig {
            signal,
            threshold: if signal == base.signal { base.threshold } else { signal.paper_threshold() },
            ..base
        })
        .collect();
    for pair in pairs {
        let (name, value) =
            pair.split_once('=').ok_or_else(|| anyhow::anyhow!("--compare takes SIGNAL=THRESHOLD, not `{pair}`"))?;
        let signal = <ErrorSignal as clap::ValueEnum>::from_str(name, false)
            .map_err(|_| anyhow::anyhow!("unknown signal `{name}` in --compare"))?;
        let threshold: f64 =
            value.parse().map_err(|_| anyhow::anyhow!("--compare {name}: `{value}` is not a number"))?;
        if let Some(s) = settings.iter_mut().find(|s| s.signal == signal) {
            s.threshold = threshold;
        }
    }
    Ok(settings)
}

fn percent(x: Option<f64>) -> String {
    x.map_or_else(|| "-".to_owned(), |x| format!("{:.1}%", 100.0 * x))
}

#[allow(clippy::too_many_arguments)]
pub fn eval(
    checkpoint: &Path,
    request: &DetectionRequest,
    settings: &RolloutSettings,
    episodes: usize,
    seed: u64,
    sample_seed: u64,
    jobs: Option<usize>,
) -> anyhow::Result<()> {
    let (policy, info) = open_checkpoint(checkpoint)?;
    let (detector, detector_info) = open_detector(&request.detector)?;
    warn_if_collapsed(&detector_info);
    let mut settings = settings.clone();
    if settings.task.is_empty() {
        settings.task.clone_from(&info.task);
    }
    if detector_info.task != settings.task {
        eprintln!("note: the detector was trained on {}, the rollouts are of {}", detector_info.task, settings.task);
    }
    let settings = &settings;
    let jobs = jobs.unwrap_or_else(default_jobs);
    let start = Instant::now();
    let evaluation = evaluate_detection(
        &policy,
        &detector,
        settings,
        request.intervention,
        &request.compare,
        seed,
        episodes,
        sample_seed,
        jobs,
        &|o| {
            println!(
                "  seed {}: without the detector {}; {}",
                o.seed,
                if o.success_without { "success" } else { "failure" },
                match o.first_detection {
                    Some(step) => format!(
                        "it fires at step {step}, with it {}",
                        if o.success_with { "success" } else { "failure" }
                    ),
                    None => "it never fires".to_owned(),
                }
            );
        },
    )?;
    let r = &evaluation.report;
    let steps: u32 = evaluation.rollouts.iter().map(|(w, _)| w.steps).sum();
    let detector_ms = evaluation.rollouts.iter().map(|(w, _)| w.detector_ms * f64::from(w.steps)).sum::<f64>()
        / f64::from(steps.max(1));
    println!(
        "{} {} (policy epoch {}, detector epoch {}), {} at {} (K = {}), {} seeds, {:.1} min on {jobs} threads:",
        settings.task,
        settings.layout,
        info.epoch,
        detector_info.epoch,
        r.intervention.signal.name(),
        r.intervention.threshold,
        r.intervention.max_errors,
        r.seeds,
        start.elapsed().as_secs_f64() / 60.0
    );
    println!("| task | SR (no ED) | SR (ED) | ED precision | ED recall |");
    println!("|---|---|---|---|---|");
    println!(
        "| {} | {} | {} | {} | {} |",
        settings.task,
        percent(Some(r.success_without)),
        percent(Some(r.success_with)),
        percent(r.counts.precision()),
        percent(r.counts.recall())
    );
    println!(
        "counts: {} true positives, {} false positives, {} true negatives, {} false negatives; detector {detector_ms:.2} ms/step",
        r.counts.true_positives, r.counts.false_positives, r.counts.true_negatives, r.counts.false_negatives
    );
    println!("signals compared (from the rollouts without the detector):");
    println!("| signal | threshold | precision | recall |");
    println!("|---|---|---|---|");
    for (c, counts) in &evaluation.comparison {
        println!(
            "| {} | {} | {} | {} |",
            c.signal.name(),
            c.threshold,
            percent(counts.precision()),
            percent(counts.recall())
        );
    }
    if let Some(dir) = &request.report {
        write_report(dir, &evaluation)?;
        println!("report, signals and plots in {}", dir.display());
    }
    Ok(())
}

/// `report.json`, and per seed `signals/seed-NNNNNN.jsonl` and `plots/seed-NNNNNN.png` (the
/// intervening signal over the rollout without the detector, with the threshold).
fn write_report(dir: &Path, evaluation: &DetectionEvaluation) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir.join("signals"))?;
    std::fs::create_dir_all(dir.join("plots"))?;
    let report = serde_json::json!({
        "report": evaluation.report,
        "seeds": evaluation.seeds,
        "comparison": evaluation.comparison.iter().map(|(c, n)| serde_json::json!({"setting": c, "counts": n})).collect::<Vec<_>>(),
        "rollouts": evaluation.rollouts,
    });
    std::fs::write(dir.join("report.json"), serde_json::to_vec_pretty(&report)?)?;
    let signal = evaluation.report.intervention.signal;
    for (without, _) in &evaluation.rollouts {
        let name = format!("seed-{:06}", without.seed);
        let mut file =
            std::io::BufWriter::new(std::fs::File::create(dir.join("signals").join(format!("{name}.jsonl")))?);
        for s in &without.signals {
            writeln!(file, "{}", serde_json::to_string(s)?)?;
        }
        file.flush()?;
        let values: Vec<(u32, f64)> = without.signals.iter().filter_map(|s| Some((s.step, s.value(signal)?))).collect();
        let title = format!(
            "seed {}: {} without the detector",
            without.seed,
            if without.success { "success" } else { "failure" }
        );
        let path = dir.join("plots").join(format!("{name}.png"));
        write_signal_plot(&path, &title, signal.name(), &values, evaluation.report.intervention.threshold)?;
    }
    Ok(())
}

/// Scores every episode of `dataset` and prints, per episode, its mean and largest error and the
/// first step above `threshold`; with `plots`, each episode's curve; with `signals`, each episode's
/// signals at every step.
pub fn score(
    detector: &Path,
    dataset: &Path,
    threshold: f64,
    plots: Option<&Path>,
    signals: Option<&Path>,
) -> anyhow::Result<()> {
    let (detector, info) = open_detector(detector)?;
    warn_if_collapsed(&info);
    let keys = detector.config().state.images.iter().map(|i| i.name.clone()).collect();
    let path = dataset.join("score.cache");
    let current = DatasetCache::open(&path)
        .is_ok_and(|c| c.is_current() && detector.config().state.images.iter().all(|i| c.key(&i.name).is_ok()));
    if !current {
        build_cache(dataset, &path, &CacheSelection { all: true, keys: Some(keys) }, |_| {})?;
    }
    let cache = DatasetCache::open(&path)?;
    let start = Instant::now();
    let scores = score_episodes(&detector, &cache, 256)?;
    let pairs: usize = scores.iter().map(|s| s.signals.len()).sum();
    let r = ErrorSignal::Reconstruction;
    println!("| episode | outcome | mean error | largest | first step above {threshold} |");
    println!("|---|---|---|---|---|");
    for s in &scores {
        println!(
            "| {} | {} | {:.4} | {:.4} | {} |",
            s.file,
            if s.success { "success" } else { "failure" },
            s.mean(r),
            s.max(r),
            s.first_above(r, threshold).map_or_else(|| "-".to_owned(), |t| t.to_string())
        );
        if let Some(dir) = plots {
            std::fs::create_dir_all(dir)?;
            let name = s.file.trim_end_matches(".mcap");
            write_signal_plot(&dir.join(format!("{name}.png")), name, r.name(), &s.values(r), threshold)?;
        }
        if let Some(dir) = signals {
            std::fs::create_dir_all(dir)?;
            let path = dir.join(format!("{}.jsonl", s.file.trim_end_matches(".mcap")));
            let mut file = std::io::BufWriter::new(std::fs::File::create(&path)?);
            for step in &s.signals {
                writeln!(file, "{}", serde_json::to_string(step)?)?;
            }
            file.flush().with_context(|| format!("cannot write {}", path.display()))?;
        }
    }
    let fired = scores.iter().filter(|s| s.first_above(r, threshold).is_some()).count();
    println!(
        "{} episodes (detector of {}, epoch {}): {fired} go above {threshold}; {pairs} steps scored in {:.1} s ({:.2} ms/step)",
        scores.len(),
        info.task,
        info.epoch,
        start.elapsed().as_secs_f64(),
        1e3 * start.elapsed().as_secs_f64() / pairs.max(1) as f64
    );
    // Where each signal's threshold would start to fire on these episodes (for --compare).
    let largest: Vec<String> = ErrorSignal::ALL
        .iter()
        .filter(|&&signal| signal != ErrorSignal::PolicyNll)
        .map(|&signal| {
            let max = scores.iter().map(|s| s.max(signal)).fold(f64::NEG_INFINITY, f64::max);
            format!("{}={max:.6}", signal.name())
        })
        .collect();
    println!("largest over these episodes: {}", largest.join(","));
    print_threshold_sweep(&scores, threshold);
    Ok(())
}

/// Precision and recall around `threshold` if the episodes are a policy's rollouts recorded
/// without the detector (`eval --record`): the counts `eval --detector` would report at each psi,
/// so that one set of rollouts chooses the threshold.
fn print_threshold_sweep(scores: &[EpisodeScore], threshold: f64) {
    let failed = scores.iter().filter(|s| !s.success).count();
    if failed == 0 || failed == scores.len() {
        return println!(
            "(all {} episodes {}: no precision and recall to sweep)",
            scores.len(),
            if failed == 0 { "succeeded" } else { "failed" }
        );
    }
    println!("as rollouts without the detector ({failed} of {} failed): precision and recall at psi", scores.len());
    println!("| psi | fired | precision | recall |");
    println!("|---|---|---|---|");
    let percent = |v: Option<f64>| v.map_or_else(|| "-".to_owned(), |v| format!("{:.1}%", 100.0 * v));
    for factor in [0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0] {
        let psi = threshold * factor;
        let c = detection_counts(scores, ErrorSignal::Reconstruction, psi);
        let fired = c.true_positives + c.false_positives;
        println!("| {psi:.4} | {fired} | {} | {} |", percent(c.precision()), percent(c.recall()));
    }
    let auroc: Vec<String> = ErrorSignal::ALL
        .iter()
        .filter_map(|&signal| Some(format!("{} {:.3}", signal.name(), failure_auroc(scores, signal)?)))
        .collect();
    println!(
        "area under the ROC curve of a rollout's largest signal as a predictor of its failure (0.5 is chance): {}",
        auroc.join(", ")
    );
}
