//! Online temporal ensembles over overlapping action chunks.
//!
//! At time t every chunk predicted at t − j (j < k) holds an action for t. ACT averages
//! them with weights `e^(−m i)` (m 0.01); the paper (Eq. 1) also weighs by the predicted
//! confidence: `p_t = Σ_i e^(−m i) C_t[i] A_t[i] / Σ_i e^(−m i) C_t[i]` (m 0.95).
//! Here i counts the predictions for t either from the oldest (ACT's order, ACT's
//! default) or from the newest (the confidence variants' default, chosen on the
//! validation seeds: at m = 0.95 oldest first executes what was predicted ~2 s before). The buffer keeps one running sum per future time slot,
//! so each step costs O(k · action_dim) work and memory.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::PolicyError;

/// Which prediction gets index i = 0 in `e^(−m i)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum IndexOrder {
    /// i = 0 is the oldest prediction (ACT's code).
    OldestFirst,
    /// i = 0 is the newest prediction (the default of the confidence variants, chosen on
    /// the validation seeds).
    NewestFirst,
}

/// How each prediction is weighted beside `e^(−m i)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Weighting {
    /// ACT's temporal ensemble: `e^(−m i)` only.
    Exponential,
    /// The paper's: `e^(−m i) C_t[i]`.
    Confidence,
}

/// Ensemble parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EnsembleConfig {
    /// Decay m of `e^(−m i)`.
    pub decay: f64,
    /// Which prediction is i = 0.
    pub order: IndexOrder,
    /// Exponential only (ACT) or confidence-weighted (paper).
    pub weighting: Weighting,
}

impl EnsembleConfig {
    /// ACT's temporal ensemble: m = 0.01, oldest first.
    pub fn act() -> Self {
        EnsembleConfig {
            decay: 0.01,
            order: IndexOrder::OldestFirst,
            weighting: Weighting::Exponential,
        }
    }

    /// The paper's confidence-weighted ensemble (Eq. 1) with the index order and decay
    /// chosen on the validation seeds (**ours**): newest first, m = 0.3. On the shipped
    /// RACCT's weights, 20 validation trials: oldest first m 0.95 0/20, newest first
    /// m 0.95 9/20, m 0.3 15/20, m 0.1 9/20 (docs/policy.md).
    pub fn confidence_weighted() -> Self {
        EnsembleConfig {
            decay: 0.3,
            order: IndexOrder::NewestFirst,
            weighting: Weighting::Confidence,
        }
    }

    /// Eq. 1 at the paper's m = 0.95 in ACT's index order (i = 0 the oldest): the oldest
    /// of 20 predictions gets 61 % of the weight. Kept to reproduce the paper's
    /// formulation as first read; [`EnsembleConfig::confidence_weighted`] is the default.
    pub fn paper_oldest_first() -> Self {
        EnsembleConfig {
            decay: 0.95,
            order: IndexOrder::OldestFirst,
            weighting: Weighting::Confidence,
        }
    }

    /// Checks that the decay is finite and non-negative.
    pub fn validate(&self) -> Result<(), PolicyError> {
        if !(self.decay.is_finite() && self.decay >= 0.0) {
            return Err(PolicyError::Config(format!(
                "ensemble `decay` {} must be finite and non-negative",
                self.decay
            )));
        }
        Ok(())
    }
}

impl Default for EnsembleConfig {
    fn default() -> Self {
        EnsembleConfig::confidence_weighted()
    }
}

/// Running sums of one future time slot.
#[derive(Debug, Clone)]
struct Slot {
    /// Σ w_i C_i A_i.
    weighted_actions: Vec<f64>,
    /// Σ w_i C_i.
    weighted_confidence: f64,
    /// Σ w_i (for the reported mean confidence).
    weights: f64,
    /// Predictions received so far.
    count: usize,
}

/// The ensembled action of one step and its confidence: the `e^(−m i)`-weighted mean of
/// the contributing confidences (1 for variants without a confidence head).
#[derive(Debug, Clone, PartialEq)]
pub struct EnsembledAction {
    /// The action to execute.
    pub action: Vec<f32>,
    /// Mean confidence of the predictions behind it.
    pub confidence: f32,
}

/// The online ensemble buffer.
#[derive(Debug, Clone)]
pub struct OnlineEnsemble {
    cfg: EnsembleConfig,
    chunk_size: usize,
    action_dim: usize,
    slots: VecDeque<Slot>,
}

impl OnlineEnsemble {
    /// An empty buffer for chunks of `chunk_size` actions of `action_dim` values.
    pub fn new(cfg: EnsembleConfig, chunk_size: usize, action_dim: usize) -> Self {
        OnlineEnsemble {
            cfg,
            chunk_size,
            action_dim,
            slots: VecDeque::with_capacity(chunk_size),
        }
    }

    /// Forgets every prediction (start of an episode).
    pub fn reset(&mut self) {
        self.slots.clear();
    }

    /// Adds the chunk predicted now (`actions` k·A row-major, `confidence` k values or
    /// `None` for all ones) and returns the ensembled action for now.
    pub fn push(
        &mut self,
        actions: &[f32],
        confidence: Option<&[f32]>,
    ) -> Result<EnsembledAction, PolicyError> {
        let (k, a) = (self.chunk_size, self.action_dim);
        if actions.len() != k * a {
            return Err(PolicyError::Ensemble(format!(
                "chunk has {} values, expected {k} x {a}",
                actions.len()
            )));
        }
        if let Some(c) = confidence {
            if c.len() != k {
                return Err(PolicyError::Ensemble(format!(
                    "{} confidences for a chunk of {k}",
                    c.len()
                )));
            }
            // A weight outside (0, 1] could move the action outside the predictions.
            if let Some((i, v)) = c
                .iter()
                .enumerate()
                .find(|(_, v)| !(v.is_finite() && **v > 0.0 && **v <= 1.0))
            {
                return Err(PolicyError::Ensemble(format!(
                    "confidence {i} is {v}: confidences must be positive and at most 1"
                )));
            }
        }
        if let Some(i) = actions.iter().position(|v| !v.is_finite()) {
            return Err(PolicyError::Ensemble(format!(
                "action value {i} of the chunk is not finite"
            )));
        }
        while self.slots.len() < k {
            self.slots.push_back(Slot {
                weighted_actions: vec![0.0; a],
                weighted_confidence: 0.0,
                weights: 0.0,
                count: 0,
            });
        }
        let decay = (-self.cfg.decay).exp();
        for (j, slot) in self.slots.iter_mut().enumerate() {
            let c = match (self.cfg.weighting, confidence) {
                (Weighting::Confidence, Some(c)) => f64::from(c[j]),
                _ => 1.0,
            };
            let reported_c = confidence.map_or(1.0, |c| f64::from(c[j]));
            // Weight of the new prediction; for newest-first every older one moves
            // one index further (×e^(−m)).
            let w = match self.cfg.order {
                IndexOrder::OldestFirst => (-self.cfg.decay * slot.count as f64).exp(),
                IndexOrder::NewestFirst => {
                    slot.weighted_actions.iter_mut().for_each(|v| *v *= decay);
                    slot.weighted_confidence *= decay;
                    slot.weights *= decay;
                    1.0
                }
            };
            for (acc, &v) in slot
                .weighted_actions
                .iter_mut()
                .zip(&actions[j * a..(j + 1) * a])
            {
                *acc += w * c * f64::from(v);
            }
            slot.weighted_confidence += w * c;
            slot.weights += w * reported_c;
            slot.count += 1;
        }
        let now = self
            .slots
            .pop_front()
            .ok_or_else(|| PolicyError::Ensemble("empty ensemble buffer".into()))?;
        let norm = now.weighted_confidence;
        if !(norm.is_finite() && norm > 0.0) {
            return Err(PolicyError::Ensemble(format!(
                "ensemble weights sum to {norm}; confidences must be positive"
            )));
        }
        // The weights e^(−m i), i < count, are the same set in either order.
        let total_w: f64 = (0..now.count)
            .map(|i| (-self.cfg.decay * i as f64).exp())
            .sum();
        Ok(EnsembledAction {
            action: now
                .weighted_actions
                .iter()
                .map(|v| (v / norm) as f32)
                .collect(),
            confidence: (now.weights / total_w) as f32,
        })
    }
}
