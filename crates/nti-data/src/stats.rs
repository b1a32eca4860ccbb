//! Per-feature statistics of a dataset (mean, standard deviation, minimum,
//! maximum, count): a description of the data, not a normaliser (a policy
//! keeps its own).

use crate::format::features;
use crate::reader::Dataset;
use crate::DataError;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Statistics of one feature, per component.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureSummary {
    /// Mean of each component.
    pub mean: Vec<f64>,
    /// Population standard deviation of each component.
    pub std: Vec<f64>,
    /// Smallest value of each component.
    pub min: Vec<f64>,
    /// Largest value of each component.
    pub max: Vec<f64>,
    /// Number of rows the statistics are over.
    pub count: usize,
}

impl FeatureSummary {
    /// Statistics of `rows` (each of the same width). Two passes, so the
    /// variance has no cancellation error.
    pub fn of_rows<const N: usize>(rows: &[[f64; N]]) -> Self {
        let n = rows.len();
        let mut mean = vec![0.0; N];
        let mut min = vec![f64::INFINITY; N];
        let mut max = vec![f64::NEG_INFINITY; N];
        for r in rows {
            for j in 0..N {
                mean[j] += r[j];
                min[j] = min[j].min(r[j]);
                max[j] = max[j].max(r[j]);
            }
        }
        let nf = n.max(1) as f64;
        for m in &mut mean {
            *m /= nf;
        }
        let mut var = vec![0.0; N];
        for r in rows {
            for j in 0..N {
                var[j] += (r[j] - mean[j]).powi(2);
            }
        }
        Self {
            std: var.iter().map(|v| (v / nf).sqrt()).collect(),
            mean,
            min,
            max,
            count: n,
        }
    }
}

/// Statistics of the numeric features of a set of episodes, by feature
/// name (`observation.state`, `observation.ee_force`, `action`,
/// `prosthesis.forces`, and `observation.pose6d` where every episode has it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetStats {
    /// Per feature.
    pub features: BTreeMap<String, FeatureSummary>,
}

impl DatasetStats {
    /// The statistics over the episodes of `dataset` at `positions`.
    pub fn compute(dataset: &Dataset, positions: &[usize]) -> Result<Self, DataError> {
        let mut state = Vec::new();
        let mut force = Vec::new();
        let mut action = Vec::new();
        let mut prosthesis = Vec::new();
        let mut pose6 = Vec::new();
        let mut all_pose6 = !positions.is_empty();
        for &p in positions {
            let e = dataset.episode(p)?;
            all_pose6 &= e.meta.has_pose6d;
            for v in &e.values {
                state.push(v.pose.to_array());
                force.push(v.ee_force.to_array());
                action.push(v.action.to_array());
                prosthesis.push(v.prosthesis.forces_n);
                if let Some(p6) = v.pose6 {
                    pose6.push(p6.to_array());
                }
            }
        }
        let mut features = BTreeMap::from([
            (features::STATE.to_string(), FeatureSummary::of_rows(&state)),
            (
                features::EE_FORCE.to_string(),
                FeatureSummary::of_rows(&force),
            ),
            (
                features::ACTION.to_string(),
                FeatureSummary::of_rows(&action),
            ),
            (
                features::PROSTHESIS.to_string(),
                FeatureSummary::of_rows(&prosthesis),
            ),
        ]);
        if all_pose6 {
            features.insert(
                features::POSE6D.to_string(),
                FeatureSummary::of_rows(&pose6),
            );
        }
        Ok(Self { features })
    }

    /// The statistics of `feature`.
    pub fn get(&self, feature: &str) -> Result<&FeatureSummary, DataError> {
        self.features
            .get(feature)
            .ok_or_else(|| DataError::Config(format!("no statistics for feature '{feature}'")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_of_known_rows() {
        let s = FeatureSummary::of_rows(&[[1.0, 10.0], [3.0, 10.0]]);
        assert_eq!(s.mean, vec![2.0, 10.0]);
        assert_eq!(s.std, vec![1.0, 0.0]);
        assert_eq!(s.min, vec![1.0, 10.0]);
        assert_eq!(s.max, vec![3.0, 10.0]);
        assert_eq!(s.count, 2);
    }
}
