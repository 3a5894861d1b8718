//! Per-key sums that a dataset merges into normalisation statistics without re-reading episodes.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// Count, sums, sums of squares and extremes of a vector-valued key.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RunningStats {
    /// Samples seen.
    pub count: u64,
    /// Per-dimension sum.
    pub sum: Vec<f64>,
    /// Per-dimension sum of squares.
    pub sum_sq: Vec<f64>,
    /// Per-dimension minimum.
    pub min: Vec<f64>,
    /// Per-dimension maximum.
    pub max: Vec<f64>,
}

/// Mean, standard deviation and range of a key, per dimension.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KeyStats {
    /// Samples.
    pub count: u64,
    /// Mean.
    pub mean: Vec<f64>,
    /// Population standard deviation.
    pub std: Vec<f64>,
    /// Minimum.
    pub min: Vec<f64>,
    /// Maximum.
    pub max: Vec<f64>,
}

impl RunningStats {
    /// Adds one sample. A sample of another length than the first is a caller's bug and ignored.
    pub fn push(&mut self, sample: &[f32]) {
        if self.count == 0 {
            let n = sample.len();
            *self = Self {
                count: 0,
                sum: vec![0.0; n],
                sum_sq: vec![0.0; n],
                min: vec![f64::INFINITY; n],
                max: vec![f64::NEG_INFINITY; n],
            };
        }
        if sample.len() != self.sum.len() {
            return;
        }
        self.count += 1;
        for (i, v) in sample.iter().map(|v| f64::from(*v)).enumerate() {
            self.sum[i] += v;
            self.sum_sq[i] += v * v;
            self.min[i] = self.min[i].min(v);
            self.max[i] = self.max[i].max(v);
        }
    }

    /// Adds another's samples.
    pub fn merge(&mut self, other: &Self) {
        if other.count == 0 {
            return;
        }
        if self.count == 0 {
            *self = other.clone();
            return;
        }
        if other.sum.len() != self.sum.len() {
            return;
        }
        self.count += other.count;
        for i in 0..self.sum.len() {
            self.sum[i] += other.sum[i];
            self.sum_sq[i] += other.sum_sq[i];
            self.min[i] = self.min[i].min(other.min[i]);
            self.max[i] = self.max[i].max(other.max[i]);
        }
    }

    /// Mean, std and range.
    pub fn finish(&self) -> KeyStats {
        let n = self.count.max(1) as f64;
        let mean: Vec<f64> = self.sum.iter().map(|s| s / n).collect();
        let std = self.sum_sq.iter().zip(&mean).map(|(sq, m)| (sq / n - m * m).max(0.0).sqrt()).collect();
        KeyStats { count: self.count, mean, std, min: self.min.clone(), max: self.max.clone() }
    }
}

/// Running statistics by key (`actions`, `proprio`, `proprio_nav`, `gt_nav`, `object`, `scan`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct StatsSet(pub BTreeMap<String, RunningStats>);

impl StatsSet {
    /// Adds a sample of `key`.
    pub fn push(&mut self, key: &str, sample: &[f32]) {
        if !sample.is_empty() {
            self.0.entry(key.to_owned()).or_default().push(sample);
        }
    }

    /// Adds another set's samples.
    pub fn merge(&mut self, other: &Self) {
        for (key, stats) in &other.0 {
            self.0.entry(key.clone()).or_default().merge(stats);
        }
    }

    /// Mean, std and range per key.
    pub fn finish(&self) -> BTreeMap<String, KeyStats> {
        self.0.iter().map(|(k, s)| (k.clone(), s.finish())).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merged_halves_give_the_statistics_of_the_whole() {
        let samples: Vec<[f32; 2]> = (0..10).map(|i| [i as f32, (i * i) as f32]).collect();
        let mut whole = RunningStats::default();
        let (mut a, mut b) = (RunningStats::default(), RunningStats::default());
        for (i, s) in samples.iter().enumerate() {
            whole.push(s);
            if i < 4 { a.push(s) } else { b.push(s) }
        }
        a.merge(&b);
        assert_eq!(a, whole);
        let k = whole.finish();
        assert_eq!(k.mean[0], 4.5);
        assert!((k.std[0] - 8.25f64.sqrt()).abs() < 1e-12);
        assert_eq!((k.min[1], k.max[1]), (0.0, 81.0));
    }
}
