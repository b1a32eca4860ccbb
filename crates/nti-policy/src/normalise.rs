//! Dataset statistics and the normalisation `x̃ = (x − mean) / (std + 1e-8)` (LeRobot's
//! MEAN_STD), applied to images (per channel), states and actions.

use serde::{Deserialize, Serialize};

use crate::data::TrainingEpisode;
use crate::PolicyError;

/// Smallest standard deviation computed from data (**ours**): keeps constant features
/// (a state entry that never moves) from being blown up by `1/std`.
pub const MIN_STD: f32 = 1e-3;

const STD_EPS: f32 = 1e-8;

/// Mean and standard deviation of one feature vector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureStats {
    /// Per-entry mean.
    pub mean: Vec<f32>,
    /// Per-entry standard deviation.
    pub std: Vec<f32>,
}

impl FeatureStats {
    /// Zero mean, unit deviation: the identity normalisation.
    pub fn identity(n: usize) -> Self {
        FeatureStats {
            mean: vec![0.0; n],
            std: vec![1.0; n],
        }
    }

    /// Normalises in place a buffer of rows of `mean.len()` values, or of channel planes
    /// when `plane` > 1 (images: `plane` = H·W).
    pub fn normalise(&self, values: &mut [f32], plane: usize) {
        let n = self.mean.len();
        for (i, v) in values.iter_mut().enumerate() {
            let j = (i / plane) % n;
            *v = (*v - self.mean[j]) / (self.std[j] + STD_EPS);
        }
    }

    /// Inverse of [`FeatureStats::normalise`] for rows.
    pub fn denormalise(&self, values: &mut [f32]) {
        let n = self.mean.len();
        for (i, v) in values.iter_mut().enumerate() {
            let j = i % n;
            *v = *v * (self.std[j] + STD_EPS) + self.mean[j];
        }
    }

    fn check(&self, what: &str, n: usize) -> Result<(), PolicyError> {
        if self.mean.len() != n || self.std.len() != n {
            return Err(PolicyError::Config(format!(
                "{what} statistics have {} means and {} deviations, expected {n}",
                self.mean.len(),
                self.std.len()
            )));
        }
        if let Some(i) = self
            .mean
            .iter()
            .chain(&self.std)
            .position(|v| !v.is_finite())
        {
            return Err(PolicyError::Config(format!(
                "{what} statistics entry {i} is not finite"
            )));
        }
        crate::validate::feature_stats(what, &self.mean, &self.std)
    }
}

/// Statistics of the three inputs/outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NormStats {
    /// Per image channel.
    pub image: FeatureStats,
    /// Per state entry.
    pub state: FeatureStats,
    /// Per action entry.
    pub action: FeatureStats,
}

impl NormStats {
    /// Identity statistics for the given sizes.
    pub fn identity(channels: usize, state_dim: usize, action_dim: usize) -> Self {
        NormStats {
            image: FeatureStats::identity(channels),
            state: FeatureStats::identity(state_dim),
            action: FeatureStats::identity(action_dim),
        }
    }

    /// Checks that the sizes match a model and every entry is finite.
    pub fn check(
        &self,
        channels: usize,
        state_dim: usize,
        action_dim: usize,
    ) -> Result<(), PolicyError> {
        self.image.check("image", channels)?;
        self.state.check("state", state_dim)?;
        self.action.check("action", action_dim)
    }

    /// Mean and deviation (floored at [`MIN_STD`]) over every step of `episodes`.
    pub fn from_episodes(episodes: &[TrainingEpisode]) -> Result<Self, PolicyError> {
        let first = episodes
            .first()
            .ok_or_else(|| PolicyError::Data("no episodes to compute statistics from".into()))?;
        let [c, h, w] = first.image_shape();
        let plane = h * w;
        let mut image = Moments::new(c);
        let mut state = Moments::new(first.state_dim());
        let mut action = Moments::new(first.action_dim());
        for ep in episodes {
            for (i, v) in ep.images().iter().enumerate() {
                image.add((i / plane) % c, *v);
            }
            for (i, v) in ep.states().iter().enumerate() {
                state.add(i % first.state_dim(), *v);
            }
            for (i, v) in ep.actions().iter().enumerate() {
                action.add(i % first.action_dim(), *v);
            }
        }
        Ok(NormStats {
            image: image.stats(),
            state: state.stats(),
            action: action.stats(),
        })
    }
}

struct Moments {
    n: Vec<f64>,
    sum: Vec<f64>,
    sum_sq: Vec<f64>,
}

impl Moments {
    fn new(d: usize) -> Self {
        Moments {
            n: vec![0.0; d],
            sum: vec![0.0; d],
            sum_sq: vec![0.0; d],
        }
    }

    fn add(&mut self, j: usize, v: f32) {
        let v = f64::from(v);
        self.n[j] += 1.0;
        self.sum[j] += v;
        self.sum_sq[j] += v * v;
    }

    fn stats(&self) -> FeatureStats {
        let mut mean = Vec::new();
        let mut std = Vec::new();
        for j in 0..self.n.len() {
            let n = self.n[j].max(1.0);
            let m = self.sum[j] / n;
            let var = (self.sum_sq[j] / n - m * m).max(0.0);
            mean.push(m as f32);
            std.push((var.sqrt() as f32).max(MIN_STD));
        }
        FeatureStats { mean, std }
    }
}
