//! [`Committee`]: several trained policies run side by side on the same observations,
//! their actions averaged (a model ensemble, on top of each member's own temporal
//! ensemble).

use std::path::PathBuf;

use crate::ensemble::EnsembleConfig;
use crate::policy::{ChunkingPolicy, Observation, Policy, PolicyAction};
use crate::PolicyError;

/// Several [`ChunkingPolicy`] members that see every observation: each keeps its own
/// recurrent state and temporal ensemble, and the committee sends the mean of their
/// ensembled actions with the mean of their confidences. The members must agree on the
/// image shape and the state and action dimensions (they are checked when the committee
/// is built); they may differ in variant, weights and ensemble.
///
/// ```
/// use candle_core::Device;
/// use candle_nn::VarMap;
/// use nti_policy::{ChunkingModel, ChunkingPolicy, Committee, NormStats, Observation, Policy,
///     PolicyConfig, Variant};
/// let cfg = PolicyConfig::small(Variant::Racct);
/// let untrained = |seed| {
///     let varmap = VarMap::new();
///     let model = ChunkingModel::new(&cfg, &varmap, seed, &Device::Cpu).unwrap();
///     let stats = NormStats::identity(cfg.image_channels, cfg.state_dim, cfg.action_dim);
///     ChunkingPolicy::new(model, varmap, stats).unwrap()
/// };
/// let mut committee = Committee::new(vec![untrained(1), untrained(2)]).unwrap();
/// let obs = Observation {
///     image_shape: [cfg.image_channels, cfg.image_height, cfg.image_width],
///     image: vec![0.0; cfg.image_channels * cfg.image_height * cfg.image_width],
///     state: vec![0.0; cfg.state_dim],
/// };
/// let act = committee.act(&obs).unwrap();
/// assert_eq!(act.action.len(), cfg.action_dim);
/// assert!(Committee::new(Vec::new()).is_err());
/// ```
pub struct Committee {
    members: Vec<ChunkingPolicy>,
}

impl Committee {
    /// A committee of `members` (at least one, all of one input and output shape).
    pub fn new(members: Vec<ChunkingPolicy>) -> Result<Self, PolicyError> {
        let Some(first) = members.first() else {
            return Err(PolicyError::Config(
                "a committee needs at least one member".into(),
            ));
        };
        let shape = |p: &ChunkingPolicy| {
            let c = p.config();
            (
                c.image_channels,
                c.image_height,
                c.image_width,
                c.state_dim,
                c.action_dim,
            )
        };
        let want = shape(first);
        if let Some((i, _)) = members.iter().enumerate().find(|(_, m)| shape(m) != want) {
            return Err(PolicyError::Config(format!(
                "committee member {i} has inputs/outputs (C, H, W, state, action) {:?}, member 0 {want:?}",
                shape(&members[i])
            )));
        }
        Ok(Committee { members })
    }

    /// Loads every checkpoint directory of `dirs` as a member.
    pub fn load(dirs: &[PathBuf]) -> Result<Self, PolicyError> {
        Self::new(
            dirs.iter()
                .map(|d| ChunkingPolicy::load(d))
                .collect::<Result<_, _>>()?,
        )
    }

    /// The members, in the order given.
    pub fn members(&self) -> &[ChunkingPolicy] {
        &self.members
    }

    /// Gives every member the run-time ensemble `ensemble` (see
    /// [`ChunkingPolicy::set_ensemble`]).
    pub fn set_ensemble(&mut self, ensemble: EnsembleConfig) -> Result<(), PolicyError> {
        self.members
            .iter_mut()
            .try_for_each(|m| m.set_ensemble(ensemble))
    }
}

impl Policy for Committee {
    fn reset(&mut self) {
        self.members.iter_mut().for_each(Policy::reset);
    }

    fn act(&mut self, observation: &Observation) -> Result<PolicyAction, PolicyError> {
        let n = self.members.len() as f32;
        let mut action: Vec<f32> = Vec::new();
        let mut confidence = 0.0;
        for m in &mut self.members {
            let a = m.act(observation)?;
            if action.is_empty() {
                action = vec![0.0; a.action.len()];
            }
            action
                .iter_mut()
                .zip(&a.action)
                .for_each(|(s, v)| *s += v / n);
            confidence += a.confidence / n;
        }
        Ok(PolicyAction { action, confidence })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ChunkingModel, NormStats, PolicyConfig, Variant};
    use candle_core::Device;
    use candle_nn::VarMap;

    fn untrained(cfg: &PolicyConfig, seed: u64) -> ChunkingPolicy {
        let varmap = VarMap::new();
        let model = ChunkingModel::new(cfg, &varmap, seed, &Device::Cpu).unwrap();
        let stats = NormStats::identity(cfg.image_channels, cfg.state_dim, cfg.action_dim);
        ChunkingPolicy::new(model, varmap, stats).unwrap()
    }

    fn observation(cfg: &PolicyConfig, level: f32) -> Observation {
        let pixels = cfg.image_channels * cfg.image_height * cfg.image_width;
        Observation {
            image_shape: [cfg.image_channels, cfg.image_height, cfg.image_width],
            image: (0..pixels).map(|i| (i % 7) as f32 / 7.0 * level).collect(),
            state: (0..cfg.state_dim).map(|i| i as f32 * 0.1 * level).collect(),
        }
    }

    #[test]
    fn the_committee_sends_the_mean_of_its_members_actions_step_by_step() {
        let cfg = PolicyConfig::small(Variant::Racct);
        let mut solo: Vec<ChunkingPolicy> = (1..=3).map(|s| untrained(&cfg, s)).collect();
        let mut committee = Committee::new((1..=3).map(|s| untrained(&cfg, s)).collect()).unwrap();
        for step in 0..4 {
            let obs = observation(&cfg, 1.0 + step as f32);
            let got = committee.act(&obs).unwrap();
            let each: Vec<PolicyAction> = solo.iter_mut().map(|p| p.act(&obs).unwrap()).collect();
            for (j, g) in got.action.iter().enumerate() {
                let mean = each.iter().map(|a| a.action[j]).sum::<f32>() / 3.0;
                assert!(
                    (g - mean).abs() <= 1e-6 * mean.abs().max(1.0),
                    "step {step}"
                );
            }
            let mean_c = each.iter().map(|a| a.confidence).sum::<f32>() / 3.0;
            assert!((got.confidence - mean_c).abs() < 1e-6);
        }
        // Members differ, so the mean is not any one of them.
        let obs = observation(&cfg, 2.0);
        committee.reset();
        solo.iter_mut().for_each(Policy::reset);
        let got = committee.act(&obs).unwrap();
        let first = solo[0].act(&obs).unwrap();
        assert_ne!(got.action, first.action);
    }

    #[test]
    fn members_of_other_shapes_are_refused() {
        let cfg = PolicyConfig::small(Variant::Racct);
        let other = PolicyConfig {
            state_dim: cfg.state_dim + 1,
            ..cfg.clone()
        };
        let e = Committee::new(vec![untrained(&cfg, 1), untrained(&other, 1)])
            .err()
            .unwrap();
        assert!(e.to_string().contains("member 1"), "{e}");
    }
}
