//! How closely a policy reproduces recorded episodes when fed their own observations (open loop,
//! or teacher forcing). It tells a policy that has not fit its data from one that fits it but
//! drifts once its own actions choose what it sees next. The policy steps exactly as in a
//! rollout (its recurrent state carried and reset on its horizon, the centre crop).

use candle_core::{Device, IndexOp as _, Tensor};
use momart_sim::ACTION_DIM;
use momart_sim::dataset::KeyValues;

use crate::data::{Batch, DatasetCache, key_values};
use crate::model::{Crop, Policy, observation_tensors};

/// One episode's open-loop fit.
#[derive(Clone, Debug, PartialEq)]
pub struct OpenLoopScore {
    /// The episode file.
    pub file: String,
    /// Steps scored: every step whose label was taught (a shown mistake, `taught` = 0, is stepped
    /// through but not scored, as training leaves it out of the loss).
    pub steps: usize,
    /// Mean negative log-likelihood of the steps' labels (the intended action where recorded,
    /// else the applied one) under the policy's mixture.
    pub nll: f64,
    /// Mean absolute difference, per action entry, between the label and the mean of
    /// the policy's most likely mode.
    pub action_error: [f64; ACTION_DIM],
    /// Mean weight of that mode (1: the policy is sure which mode acts).
    pub mode_weight: f64,
    /// The steps whose label is least likely, with their NLL, worst first (at most
    /// [`WORST_STEPS`]): a mean NLL can be one step's.
    pub worst_steps: Vec<(u64, f64)>,
}

/// How many of an episode's least likely steps an [`OpenLoopScore`] keeps.
pub const WORST_STEPS: usize = 3;

/// Scores `policy` on each of `episodes` of `cache` (which must hold the policy's keys).
pub fn score_open_loop(
    policy: &Policy,
    cache: &DatasetCache,
    episodes: &[usize],
) -> anyhow::Result<Vec<OpenLoopScore>> {
    let config = &policy.config().observations;
    let mut names: Vec<&str> = config.inputs.iter().map(|i| i.name.as_str()).collect();
    names.extend(["actions", "taught"]);
    let keys = names.iter().map(|n| cache.key(n).cloned()).collect::<Result<Vec<_>, _>>()?;
    let mut scores = Vec::new();
    for &e in episodes {
        let Some(episode) = cache.header().episodes.get(e) else { anyhow::bail!("no episode {e} in the cache") };
        let mut state = policy.start()?;
        let (mut nll, mut weight, mut error) = (0.0, 0.0, [0.0; ACTION_DIM]);
        let mut per_step = Vec::with_capacity(episode.steps as usize);
        for t in 0..episode.steps {
            let mut values = Vec::with_capacity(keys.len());
            for key in &keys {
                let mut bytes = Vec::new();
                cache.read_window(key, e, t, 1, &mut bytes)?;
                values.push((key.name.clone(), key.shape.clone(), key_values(key.dtype, &bytes)));
            }
            let step = Batch { batch: 1, seq_len: 1, keys: values };
            let inputs = observation_tensors(config, 1, |k| step.get(k), Crop::Centre, &Device::Cpu)?;
            let Some(KeyValues::F32(recorded)) = step.get("actions") else { anyhow::bail!("the cache has no actions") };
            let Some(KeyValues::F32(taught)) = step.get("taught") else {
                anyhow::bail!("the cache has no taught mask")
            };
            let distribution = policy.step_distribution(&inputs, &mut state)?;
            if taught[0] == 0.0 {
                continue;
            }
            let taken = Tensor::from_slice(recorded, (1, recorded.len()), &Device::Cpu)?;
            let step_nll = -f64::from(distribution.log_prob(&taken)?.to_vec1::<f32>()?[0]);
            nll += step_nll;
            per_step.push((t, step_nll));
            let weights: Vec<f32> = candle_nn::ops::softmax(&distribution.gmm.logits.i(0)?, 0)?.to_vec1()?;
            weight += f64::from(weights[distribution.most_likely_component()?]);
            let mean = distribution.most_likely()?;
            for (err, (m, r)) in error.iter_mut().zip(mean.iter().zip(recorded)) {
                *err += f64::from((m - r).abs());
            }
        }
        let scored = per_step.len();
        let n = scored.max(1) as f64;
        per_step.sort_by(|a, b| b.1.total_cmp(&a.1));
        per_step.truncate(WORST_STEPS);
        scores.push(OpenLoopScore {
            file: episode.file.clone(),
            steps: scored,
            nll: nll / n,
            action_error: error.map(|e| e / n),
            mode_weight: weight / n,
            worst_steps: per_step,
        });
    }
    Ok(scores)
}
