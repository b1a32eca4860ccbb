//! The [`Policy`] trait and [`ChunkingPolicy`], the model with its normalisation, its
//! recurrent state and its temporal ensemble, run one control step at a time.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarMap;

use crate::checkpoint;
use crate::config::PolicyConfig;
use crate::ensemble::{EnsembleConfig, OnlineEnsemble};
use crate::model::{ChunkingModel, StepInput};
use crate::normalise::NormStats;
use crate::PolicyError;

/// What the policy sees at one control step (raw, unnormalised values).
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// [C, H, W] of `image`.
    pub image_shape: [usize; 3],
    /// The segmented Camera-1 image, (C, H, W) row-major, values in [0, 1].
    pub image: Vec<f32>,
    /// End-effector pose then end-effector 3-D force (the training data's order).
    pub state: Vec<f32>,
}

/// The action to execute now and the confidence behind it.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyAction {
    /// The ensembled action (unnormalised).
    pub action: Vec<f32>,
    /// Ensembled confidence in (0, 1]; 1 for variants without a confidence head.
    pub confidence: f32,
}

/// A closed-loop policy: observations in, one action per control step out.
pub trait Policy {
    /// Forgets all history (recurrent state, ensemble buffer): call at episode start.
    fn reset(&mut self);
    /// The action for this step.
    fn act(&mut self, observation: &Observation) -> Result<PolicyAction, PolicyError>;
    /// The chunk predicted at the last [`Policy::act`] (batch 1, unnormalised, before
    /// the ensemble), for logging and inspection; `None` before the first step, after
    /// [`Policy::reset`], and for policies that predict no chunks (the default).
    fn last_chunk(&self) -> Option<&ChunkPrediction> {
        None
    }
}

/// Predicted chunks of a batch (unnormalised).
#[derive(Debug, Clone, PartialEq)]
pub struct ChunkPrediction {
    /// Batch size B.
    pub batch: usize,
    /// Actions (B, k, action_dim) row-major.
    pub actions: Vec<f32>,
    /// Confidences (B, k) for the confidence variants.
    pub confidence: Option<Vec<f32>>,
}

/// An action-chunking transformer policy (ACT, ACCT, RACT or RACCT).
pub struct ChunkingPolicy {
    model: ChunkingModel,
    varmap: VarMap,
    stats: NormStats,
    ensemble: OnlineEnsemble,
    previous: Option<Tensor>,
    last_chunk: Option<ChunkPrediction>,
}

impl ChunkingPolicy {
    /// Wraps a built model and its statistics.
    pub fn new(
        model: ChunkingModel,
        varmap: VarMap,
        stats: NormStats,
    ) -> Result<Self, PolicyError> {
        let cfg = model.config();
        stats.check(cfg.image_channels, cfg.state_dim, cfg.action_dim)?;
        let ensemble = OnlineEnsemble::new(cfg.ensemble, cfg.chunk_size, cfg.action_dim);
        Ok(ChunkingPolicy {
            model,
            varmap,
            stats,
            ensemble,
            previous: None,
            last_chunk: None,
        })
    }

    /// Loads a checkpoint directory written by [`ChunkingPolicy::save`] or the trainer.
    pub fn load(dir: &Path) -> Result<Self, PolicyError> {
        Self::load_on(dir, &Device::Cpu)
    }

    /// [`ChunkingPolicy::load`] onto a given device.
    pub fn load_on(dir: &Path, device: &Device) -> Result<Self, PolicyError> {
        let cfg = checkpoint::load_config(dir)?;
        let stats = checkpoint::load_stats(dir)?;
        stats.check(cfg.image_channels, cfg.state_dim, cfg.action_dim)?;
        let path = checkpoint::weights_path(dir);
        let tensors = checkpoint::load_tensors(&path, device)?;
        crate::validate::weights_cover(&cfg, tensors.values().map(|t| t.elem_count()).sum())?;
        let varmap = VarMap::new();
        let model = ChunkingModel::new(&cfg, &varmap, 0, device)?;
        checkpoint::assign(&varmap, tensors, &path, &|_| false)?;
        Self::new(model, varmap, stats)
    }

    /// Writes the checkpoint directory (config, statistics, weights).
    pub fn save(&self, dir: &Path) -> Result<(), PolicyError> {
        checkpoint::save(dir, self.model.config(), &self.stats, &self.varmap)
    }

    /// The model configuration.
    pub fn config(&self) -> &PolicyConfig {
        self.model.config()
    }

    /// Replaces the run-time temporal ensemble (the weights stay); the new setting is
    /// also what [`ChunkingPolicy::save`] writes. Starts a fresh episode.
    ///
    /// ```
    /// # use nti_policy::{ChunkingPolicy, EnsembleConfig, IndexOrder};
    /// # fn f(policy: &mut ChunkingPolicy) -> Result<(), nti_policy::PolicyError> {
    /// let mut ensemble = EnsembleConfig::confidence_weighted();
    /// ensemble.order = IndexOrder::NewestFirst;
    /// ensemble.decay = 0.3;
    /// policy.set_ensemble(ensemble)?;
    /// # Ok(()) }
    /// ```
    pub fn set_ensemble(&mut self, ensemble: EnsembleConfig) -> Result<(), PolicyError> {
        ensemble.validate()?;
        self.model.set_ensemble(ensemble);
        let cfg = self.model.config();
        self.ensemble = OnlineEnsemble::new(ensemble, cfg.chunk_size, cfg.action_dim);
        self.previous = None;
        Ok(())
    }

    /// The normalisation statistics.
    pub fn stats(&self) -> &NormStats {
        &self.stats
    }

    /// The network.
    pub fn model(&self) -> &ChunkingModel {
        &self.model
    }

    /// Checks a batch of raw images and states and builds normalised tensors.
    fn inputs(
        &self,
        images: &[f32],
        image_shape: &[usize],
        states: &[f32],
        batch: usize,
    ) -> Result<(Tensor, Tensor), PolicyError> {
        let cfg = self.model.config();
        let want = [cfg.image_channels, cfg.image_height, cfg.image_width];
        if image_shape != want {
            return Err(PolicyError::Input {
                name: cfg.image_key.clone(),
                reason: format!(
                    "image shape (C, H, W) = {image_shape:?}, the model expects {want:?}"
                ),
            });
        }
        let per: usize = want.iter().product();
        if images.len() != batch * per {
            return Err(PolicyError::Input {
                name: cfg.image_key.clone(),
                reason: format!("{} values for {batch} image(s) of {want:?}", images.len()),
            });
        }
        if let Some(i) = images.iter().position(|v| !v.is_finite()) {
            return Err(PolicyError::Input {
                name: cfg.image_key.clone(),
                reason: format!("pixel value {i} is not finite"),
            });
        }
        if states.len() != batch * cfg.state_dim {
            return Err(PolicyError::Input {
                name: cfg.state_key.clone(),
                reason: format!(
                    "{} values for {batch} state(s) of length {}",
                    states.len(),
                    cfg.state_dim
                ),
            });
        }
        if let Some(i) = states.iter().position(|v| !v.is_finite()) {
            return Err(PolicyError::Input {
                name: cfg.state_key.clone(),
                reason: format!(
                    "entry {} of state {} is not finite ({})",
                    i % cfg.state_dim,
                    i / cfg.state_dim,
                    states[i]
                ),
            });
        }
        let mut img = images.to_vec();
        self.stats
            .image
            .normalise(&mut img, cfg.image_height * cfg.image_width);
        let mut st = states.to_vec();
        self.stats.state.normalise(&mut st, 1);
        crate::validate::normalised_input(&cfg.image_key, &img)?;
        crate::validate::normalised_input(&cfg.state_key, &st)?;
        let dev = self.model.device();
        Ok((
            Tensor::from_vec(img, (batch, want[0], want[1], want[2]), dev)?,
            Tensor::from_vec(st, (batch, cfg.state_dim), dev)?,
        ))
    }

    /// The model's chunk output as raw values: the actions denormalised, the
    /// confidences as they are, both checked finite.
    fn chunk_values(
        &self,
        actions: &Tensor,
        confidence: Option<&Tensor>,
    ) -> Result<(Vec<f32>, Option<Vec<f32>>), PolicyError> {
        let mut actions = actions.flatten_all()?.to_vec1::<f32>()?;
        self.stats.action.denormalise(&mut actions);
        let confidence = match confidence {
            Some(c) => Some(c.flatten_all()?.to_vec1::<f32>()?),
            None => None,
        };
        crate::validate::finite_chunk(self.config(), &actions, confidence.as_deref())?;
        Ok((actions, confidence))
    }

    /// Predicts one chunk per batch element from zero decoder queries (no recurrent
    /// history, no ensemble). `images` (B, C, H, W), `states` (B, state_dim).
    pub fn predict_chunks(
        &self,
        images: &[f32],
        image_shape: &[usize],
        states: &[f32],
        batch: usize,
    ) -> Result<ChunkPrediction, PolicyError> {
        let (img, st) = self.inputs(images, image_shape, states, batch)?;
        let out = self.model.forward_step(
            &StepInput {
                image: &img,
                state: &st,
                target: None,
            },
            None,
        )?;
        let (actions, confidence) = self.chunk_values(&out.actions, out.confidence.as_ref())?;
        Ok(ChunkPrediction {
            batch,
            actions,
            confidence,
        })
    }
}

impl ChunkingPolicy {
    /// Batch inference on named tensors (raw values): `inputs[cfg.image_key]`
    /// (B, C, H, W) and `inputs[cfg.state_key]` (B, state_dim), both F32. Returns
    /// `cfg.action_key` (B, k, action_dim) and, for the confidence variants,
    /// `confidence` (B, k). Errors name the missing or malformed tensor.
    pub fn predict_tensors(
        &self,
        inputs: &HashMap<String, Tensor>,
    ) -> Result<HashMap<String, Tensor>, PolicyError> {
        let cfg = self.model.config();
        let get = |key: &str, rank: usize| -> Result<&Tensor, PolicyError> {
            let t = inputs.get(key).ok_or_else(|| {
                let mut present: Vec<&String> = inputs.keys().collect();
                present.sort();
                PolicyError::Input {
                    name: key.to_string(),
                    reason: format!("tensor is missing (present: {present:?})"),
                }
            })?;
            if t.dtype() != DType::F32 {
                return Err(PolicyError::Input {
                    name: key.to_string(),
                    reason: format!("dtype {:?}, expected F32", t.dtype()),
                });
            }
            if t.rank() != rank {
                return Err(PolicyError::Input {
                    name: key.to_string(),
                    reason: format!(
                        "shape {:?} has rank {}, expected {rank}",
                        t.dims(),
                        t.rank()
                    ),
                });
            }
            Ok(t)
        };
        let image = get(&cfg.image_key, 4)?;
        let state = get(&cfg.state_key, 2)?;
        let batch = image.dim(0)?;
        if state.dims() != [batch, cfg.state_dim] {
            return Err(PolicyError::Input {
                name: cfg.state_key.clone(),
                reason: format!(
                    "shape {:?}, expected [{batch}, {}] (batch of `{}`)",
                    state.dims(),
                    cfg.state_dim,
                    cfg.image_key
                ),
            });
        }
        let pred = self.predict_chunks(
            &image.flatten_all()?.to_vec1::<f32>()?,
            &image.dims()[1..],
            &state.flatten_all()?.to_vec1::<f32>()?,
            batch,
        )?;
        let dev = Device::Cpu;
        let mut out = HashMap::new();
        out.insert(
            cfg.action_key.clone(),
            Tensor::from_vec(pred.actions, (batch, cfg.chunk_size, cfg.action_dim), &dev)?,
        );
        if let Some(c) = pred.confidence {
            out.insert(
                "confidence".to_string(),
                Tensor::from_vec(c, (batch, cfg.chunk_size), &dev)?,
            );
        }
        Ok(out)
    }
}

impl Policy for ChunkingPolicy {
    fn reset(&mut self) {
        self.previous = None;
        self.last_chunk = None;
        self.ensemble.reset();
    }

    fn act(&mut self, observation: &Observation) -> Result<PolicyAction, PolicyError> {
        let (img, st) = self.inputs(
            &observation.image,
            &observation.image_shape,
            &observation.state,
            1,
        )?;
        let out = self.model.forward_step(
            &StepInput {
                image: &img,
                state: &st,
                target: None,
            },
            self.previous.as_ref(),
        )?;
        if self.model.config().recurrent_decoder {
            // Detached: the output of tracked weights holds its whole forward graph
            // (every activation of the step), and the next step's graph would hold this
            // one, so an episode's steps all stayed alive (about 135 MB per paper step).
            self.previous = Some(out.decoder_out.detach());
        }
        let (actions, confidence) = self.chunk_values(&out.actions, out.confidence.as_ref())?;
        let e = self.ensemble.push(&actions, confidence.as_deref())?;
        self.last_chunk = Some(ChunkPrediction {
            batch: 1,
            actions,
            confidence,
        });
        Ok(PolicyAction {
            action: e.action,
            confidence: e.confidence,
        })
    }

    fn last_chunk(&self) -> Option<&ChunkPrediction> {
        self.last_chunk.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::synthetic_episode;
    use crate::Variant;

    #[test]
    fn the_recurrent_state_carried_between_steps_holds_no_graph() {
        let mut cfg = PolicyConfig::small(Variant::Racct);
        cfg.chunk_size = 5;
        let varmap = VarMap::new();
        let model = ChunkingModel::new(&cfg, &varmap, 0, &Device::Cpu).unwrap();
        let stats = NormStats::identity(cfg.image_channels, cfg.state_dim, cfg.action_dim);
        let mut policy = ChunkingPolicy::new(model, varmap, stats).unwrap();
        let ep = synthetic_episode(&cfg, 1).unwrap();
        let obs = Observation {
            image_shape: [cfg.image_channels, cfg.image_height, cfg.image_width],
            image: ep.image(0).to_vec(),
            state: ep.state(0).to_vec(),
        };
        // The model's own output is tracked (its weights are variables): kept as is, it
        // would hold the step's whole graph, and the next step's graph this one.
        let (img, st) = policy
            .inputs(&obs.image, &obs.image_shape, &obs.state, 1)
            .unwrap();
        let input = StepInput {
            image: &img,
            state: &st,
            target: None,
        };
        assert!(policy
            .model
            .forward_step(&input, None)
            .unwrap()
            .decoder_out
            .track_op());
        let first = policy.act(&obs).unwrap();
        let second = policy.act(&obs).unwrap();
        let carried = policy
            .previous
            .as_ref()
            .expect("a recurrent variant carries its state");
        assert!(!carried.track_op());
        assert!(first
            .action
            .iter()
            .chain(&second.action)
            .all(|v| v.is_finite()));
    }
}
