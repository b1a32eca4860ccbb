//! Training: AdamW with a separate backbone learning rate, global gradient clipping,
//! seeded shuffling of (episode, start) windows, held-out validation episodes, a
//! progress bar, periodic checkpoints and exact resume.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::checkpoint;
use crate::config::{PolicyConfig, TrainConfig};
use crate::data::TrainingEpisode;
use crate::loss::{act_l1, confidence_variant_loss, kl_divergence};
use crate::model::{is_trainable, ChunkingModel, StepInput};
use crate::nn::optim::{AdamW, Param};
use crate::nn::Ctx;
use crate::normalise::NormStats;
use crate::policy::ChunkingPolicy;
use crate::PolicyError;

/// Optimiser moments file of a training checkpoint. The code spells "optimiser"; the
/// file keeps the name every existing checkpoint was written with.
pub const OPTIMISER_FILE: &str = "optimizer.safetensors";
/// Step counter and loss history file of a training checkpoint.
pub const TRAIN_STATE_FILE: &str = "train_state.json";

/// Loss of one optimiser step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// Step number (1-based: the count of updates made).
    pub step: usize,
    /// Training loss of the step's batch (before the update).
    pub loss: f32,
    /// Global gradient norm before clipping.
    pub grad_norm: f32,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct TrainState {
    step: usize,
    train: TrainConfig,
    history: Vec<StepRecord>,
    validation: Vec<(usize, f32)>,
}

/// Outcome of [`Trainer::run`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    /// Steps done in total (including before a resume).
    pub steps: usize,
    /// Every step's loss, from step 1.
    pub history: Vec<StepRecord>,
    /// (step, validation loss) pairs.
    pub validation: Vec<(usize, f32)>,
    /// Wall time of this run in seconds.
    pub elapsed_s: f64,
}

/// Per-chunk-position errors and confidences of [`Trainer::chunk_diagnostics`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChunkDiagnostics {
    /// Mean L1 error per chunk position (0 = the action for now), normalised units.
    pub l1_per_position: Vec<f64>,
    /// Mean predicted confidence per chunk position (confidence variants).
    pub confidence_per_position: Option<Vec<f64>>,
}

/// A training run in memory.
pub struct Trainer {
    cfg: PolicyConfig,
    train: TrainConfig,
    varmap: VarMap,
    model: ChunkingModel,
    stats: NormStats,
    optimiser: AdamW,
    train_episodes: Vec<TrainingEpisode>,
    val_episodes: Vec<TrainingEpisode>,
    windows: Vec<(usize, usize)>,
    history: Vec<StepRecord>,
    validation: Vec<(usize, f32)>,
    order_epoch: Option<(usize, Vec<usize>)>,
}

fn check_episodes(cfg: &PolicyConfig, episodes: &[TrainingEpisode]) -> Result<(), PolicyError> {
    let want = [cfg.image_channels, cfg.image_height, cfg.image_width];
    for (i, ep) in episodes.iter().enumerate() {
        if ep.image_shape() != want {
            return Err(PolicyError::Data(format!(
                "episode {i}: image shape {:?}, the model expects {want:?}",
                ep.image_shape()
            )));
        }
        if ep.state_dim() != cfg.state_dim || ep.action_dim() != cfg.action_dim {
            return Err(PolicyError::Data(format!(
                "episode {i}: state/action sizes {}/{}, the model expects {}/{}",
                ep.state_dim(),
                ep.action_dim(),
                cfg.state_dim,
                cfg.action_dim
            )));
        }
    }
    Ok(())
}

impl Trainer {
    /// Starts a run on the CPU: holds out the last `train.validation_episodes`
    /// episodes, computes the statistics on the rest and initialises the model from
    /// `train.seed`.
    pub fn new(
        cfg: &PolicyConfig,
        train: &TrainConfig,
        episodes: Vec<TrainingEpisode>,
    ) -> Result<Self, PolicyError> {
        Self::new_on(cfg, train, episodes, &Device::Cpu)
    }

    /// [`Trainer::new`] with the model, its optimiser and every batch on `device`
    /// (e.g. a GPU from [`crate::DeviceChoice::open`]). The initial weights are the
    /// same on every device (drawn on the CPU from `train.seed`).
    pub fn new_on(
        cfg: &PolicyConfig,
        train: &TrainConfig,
        episodes: Vec<TrainingEpisode>,
        device: &Device,
    ) -> Result<Self, PolicyError> {
        let (train_eps, val_eps) = split(train, episodes)?;
        check_episodes(cfg, &train_eps)?;
        check_episodes(cfg, &val_eps)?;
        let stats = NormStats::from_episodes(&train_eps)?;
        let varmap = VarMap::new();
        let model = ChunkingModel::new(cfg, &varmap, train.seed, device)?;
        Self::assemble(cfg, train, varmap, model, stats, train_eps, val_eps, None)
    }

    #[allow(clippy::too_many_arguments)]
    fn assemble(
        cfg: &PolicyConfig,
        train: &TrainConfig,
        varmap: VarMap,
        model: ChunkingModel,
        stats: NormStats,
        train_episodes: Vec<TrainingEpisode>,
        val_episodes: Vec<TrainingEpisode>,
        moments: Option<(&HashMap<String, Tensor>, &Path)>,
    ) -> Result<Self, PolicyError> {
        if train.batch_size == 0 {
            return Err(PolicyError::Config("`batch_size` must be positive".into()));
        }
        let window = if cfg.recurrent_decoder {
            cfg.recurrent_window
        } else {
            1
        };
        let mut windows = Vec::new();
        for (e, ep) in train_episodes.iter().enumerate() {
            for t in 0..(ep.len() + 1).saturating_sub(window) {
                windows.push((e, t));
            }
        }
        if windows.is_empty() {
            return Err(PolicyError::Data(format!(
                "no training episode is as long as the recurrent window ({window} steps)"
            )));
        }
        let data = varmap
            .data()
            .lock()
            .map_err(|_| PolicyError::Config("variable map lock poisoned".into()))?;
        let mut names: Vec<&String> = data.keys().filter(|n| is_trainable(n, cfg)).collect();
        names.sort();
        let mut params = Vec::new();
        for name in names {
            let var = data[name].clone();
            let lr = if name.starts_with("model.backbone.") {
                train.lr_backbone
            } else {
                train.lr
            };
            let (m, v) = match moments {
                Some((map, path)) => {
                    let get = |key: String| {
                        map.get(&key)
                            .cloned()
                            .ok_or_else(|| PolicyError::Checkpoint {
                                path: path.to_path_buf(),
                                reason: format!("optimiser moment `{key}` is missing"),
                            })
                    };
                    let m = get(format!("m.{name}"))?;
                    let v = get(format!("v.{name}"))?;
                    if m.dims() != var.dims() || v.dims() != var.dims() {
                        return Err(PolicyError::Checkpoint {
                            path: path.to_path_buf(),
                            reason: format!("optimiser moments of `{name}` have the wrong shape"),
                        });
                    }
                    (m, v)
                }
                None => (var.zeros_like()?, var.zeros_like()?),
            };
            params.push(Param {
                name: name.clone(),
                var,
                lr,
                m,
                v,
            });
        }
        drop(data);
        Ok(Trainer {
            cfg: cfg.clone(),
            train: train.clone(),
            varmap,
            model,
            stats,
            optimiser: AdamW {
                params,
                weight_decay: train.weight_decay,
                step: 0,
            },
            train_episodes,
            val_episodes,
            windows,
            history: Vec::new(),
            validation: Vec::new(),
            order_epoch: None,
        })
    }

    /// Continues a run from a checkpoint directory written by [`Trainer::save`],
    /// with the same episodes: weights, optimiser moments, step counter and history
    /// are restored, so the loss curve goes on as if never interrupted.
    pub fn resume(dir: &Path, episodes: Vec<TrainingEpisode>) -> Result<Self, PolicyError> {
        Self::resume_on(dir, episodes, &Device::Cpu)
    }

    /// [`Trainer::resume`] onto `device`.
    pub fn resume_on(
        dir: &Path,
        episodes: Vec<TrainingEpisode>,
        device: &Device,
    ) -> Result<Self, PolicyError> {
        let cfg = checkpoint::load_config(dir)?;
        let stats = checkpoint::load_stats(dir)?;
        let state: TrainState = checkpoint::read_json(&dir.join(TRAIN_STATE_FILE))?;
        let (train_eps, val_eps) = split(&state.train, episodes)?;
        check_episodes(&cfg, &train_eps)?;
        check_episodes(&cfg, &val_eps)?;
        let varmap = VarMap::new();
        let model = ChunkingModel::new(&cfg, &varmap, state.train.seed, device)?;
        let wpath = checkpoint::weights_path(dir);
        checkpoint::assign(
            &varmap,
            checkpoint::load_tensors(&wpath, device)?,
            &wpath,
            &|_| false,
        )?;
        let opath = dir.join(OPTIMISER_FILE);
        let moments = checkpoint::load_tensors(&opath, device)?;
        let mut trainer = Self::assemble(
            &cfg,
            &state.train,
            varmap,
            model,
            stats,
            train_eps,
            val_eps,
            Some((&moments, &opath)),
        )?;
        trainer.optimiser.step = state.step;
        trainer.history = state.history;
        trainer.validation = state.validation;
        Ok(trainer)
    }

    /// Steps done so far.
    pub fn step_count(&self) -> usize {
        self.optimiser.step
    }

    /// Loss history so far.
    pub fn history(&self) -> &[StepRecord] {
        &self.history
    }

    /// The model being trained.
    pub fn model(&self) -> &ChunkingModel {
        &self.model
    }

    /// The statistics computed from the training episodes.
    pub fn stats(&self) -> &NormStats {
        &self.stats
    }

    /// Names of the trained tensors (frozen batch norm and unused decoder layers
    /// excluded), sorted.
    pub fn trainable_names(&self) -> Vec<String> {
        self.optimiser
            .params
            .iter()
            .map(|p| p.name.clone())
            .collect()
    }

    /// The window starts of global sample index `g` (seeded shuffle per epoch).
    fn sample(&mut self, g: usize) -> (usize, usize) {
        let n = self.windows.len();
        let epoch = g / n;
        let fresh = !matches!(&self.order_epoch, Some((e, _)) if *e == epoch);
        if fresh {
            let mut order: Vec<usize> = (0..n).collect();
            let mut rng = ChaCha8Rng::seed_from_u64(self.train.seed);
            rng.set_stream(epoch as u64 + 1);
            order.shuffle(&mut rng);
            self.order_epoch = Some((epoch, order));
        }
        let idx = match &self.order_epoch {
            Some((_, order)) => order[g % n],
            None => g % n,
        };
        self.windows[idx]
    }

    /// The normalised inputs of step `offset` of each window of `batch`: images
    /// (B, C, H, W), states (B, state_dim), target chunks (B, k, action_dim) and their
    /// padding flags (B, k).
    fn batch_tensors(
        &self,
        episodes: &[TrainingEpisode],
        batch: &[(usize, usize)],
        offset: usize,
    ) -> Result<(Tensor, Tensor, Tensor, Tensor), PolicyError> {
        let cfg = &self.cfg;
        let (b, k) = (batch.len(), cfg.chunk_size);
        let dev = self.model.device();
        let mut img = Vec::new();
        let mut st = Vec::new();
        let mut act = Vec::new();
        let mut pad = Vec::new();
        for &(e, t) in batch {
            let ep = &episodes[e];
            img.extend_from_slice(ep.image(t + offset));
            st.extend_from_slice(ep.state(t + offset));
            let (a, p) = ep.action_chunk(t + offset, k);
            act.extend(a);
            pad.extend(p);
        }
        self.stats
            .image
            .normalise(&mut img, cfg.image_height * cfg.image_width);
        self.stats.state.normalise(&mut st, 1);
        self.stats.action.normalise(&mut act, 1);
        Ok((
            Tensor::from_vec(
                img,
                (b, cfg.image_channels, cfg.image_height, cfg.image_width),
                dev,
            )?,
            Tensor::from_vec(st, (b, cfg.state_dim), dev)?,
            Tensor::from_vec(act, (b, k, cfg.action_dim), dev)?,
            Tensor::from_vec(pad, (b, k), dev)?,
        ))
    }

    /// Loss of a batch of windows, unrolled over the recurrent window.
    fn batch_loss(
        &self,
        episodes: &[TrainingEpisode],
        batch: &[(usize, usize)],
        ctx: &mut Ctx,
    ) -> Result<Tensor, PolicyError> {
        let cfg = &self.cfg;
        let window = if cfg.recurrent_decoder {
            cfg.recurrent_window
        } else {
            1
        };
        let mut previous: Option<Tensor> = None;
        let mut total: Option<Tensor> = None;
        for j in 0..window {
            let (img, st, act, pad) = self.batch_tensors(episodes, batch, j)?;
            let out = self.model.forward_impl(
                &StepInput {
                    image: &img,
                    state: &st,
                    target: Some((&act, &pad)),
                },
                previous.as_ref(),
                ctx,
            )?;
            let recon = match &out.confidence {
                Some(c) => confidence_variant_loss(&out.actions, c, &act, &pad, &cfg.loss)?,
                None => act_l1(&out.actions, &act, &pad)?,
            };
            let loss = match &out.latent {
                Some((mu, log_var)) => {
                    (recon + (kl_divergence(mu, log_var)? * cfg.loss.kl_weight)?)?
                }
                None => recon,
            };
            total = Some(match total {
                Some(t) => (t + loss)?,
                None => loss,
            });
            previous = Some(out.decoder_out);
        }
        let total = total.ok_or_else(|| PolicyError::Config("empty recurrent window".into()))?;
        Ok((total / window as f64)?)
    }

    fn next_batch(&mut self) -> Vec<(usize, usize)> {
        let b = self.train.batch_size;
        let start = self.optimiser.step * b;
        (start..start + b).map(|g| self.sample(g)).collect()
    }

    fn gradients(&mut self) -> Result<(f32, Vec<Tensor>), PolicyError> {
        let batch = self.next_batch();
        let seed = self
            .train
            .seed
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(self.optimiser.step as u64 + 1);
        let mut ctx = Ctx::train(seed);
        let loss = self.batch_loss(&self.train_episodes, &batch, &mut ctx)?;
        let value = loss.to_scalar::<f32>()?;
        if !value.is_finite() {
            return Err(PolicyError::Data(format!(
                "training loss became {value} at step {}",
                self.optimiser.step + 1
            )));
        }
        let store = loss.backward()?;
        let mut grads = Vec::new();
        for p in &self.optimiser.params {
            grads.push(match store.get(p.var.as_tensor()) {
                // Candle's gradients of variables still record how they were
                // computed (they reference this step's forward graph); the
                // optimiser's moments are built from them, so without the
                // detach every step's graph would stay alive through the
                // moments (about 10 MB per step of the small preset).
                Some(g) => g.detach(),
                None => p.var.zeros_like()?,
            });
        }
        Ok((value, grads))
    }

    /// Per trained tensor, the L2 norm of its gradient on the next batch (no update):
    /// a diagnostic for parameters cut off from the loss.
    pub fn gradient_norms(&mut self) -> Result<Vec<(String, f64)>, PolicyError> {
        let (_, grads) = self.gradients()?;
        let mut out = Vec::new();
        for (p, g) in self.optimiser.params.iter().zip(&grads) {
            let n = g.sqr()?.sum_all()?.to_scalar::<f32>()?;
            out.push((p.name.clone(), f64::from(n).sqrt()));
        }
        Ok(out)
    }

    /// One optimiser step; returns its record.
    pub fn step(&mut self) -> Result<StepRecord, PolicyError> {
        // On a rayon worker: the kernels' parallel loops then split without a hand-off.
        let warm = self.model.keeps_pool_warm();
        crate::nn::fast::in_pool(warm, || self.step_in_pool())
    }

    fn step_in_pool(&mut self) -> Result<StepRecord, PolicyError> {
        let (loss, grads) = self.gradients()?;
        let mut sq = 0f64;
        for g in &grads {
            sq += crate::nn::fast::sum_of_squares(g)?;
        }
        let norm = sq.sqrt();
        let clip = self.train.grad_clip_norm;
        // The clipping factor is applied inside the update (no scaled copies).
        let scale = (clip > 0.0 && norm > clip).then(|| clip / (norm + 1e-6));
        let factor = self.train.lr_factor(self.optimiser.step + 1);
        self.optimiser.update(&grads, factor, scale)?;
        let record = StepRecord {
            step: self.optimiser.step,
            loss,
            grad_norm: norm as f32,
        };
        self.history.push(record);
        Ok(record)
    }

    /// Mean loss over every window of the validation episodes (no dropout, z = μ);
    /// `None` without validation episodes.
    pub fn validation_loss(&self) -> Result<Option<f32>, PolicyError> {
        if self.val_episodes.is_empty() {
            return Ok(None);
        }
        let window = if self.cfg.recurrent_decoder {
            self.cfg.recurrent_window
        } else {
            1
        };
        let mut all = Vec::new();
        for (e, ep) in self.val_episodes.iter().enumerate() {
            for t in (0..(ep.len() + 1).saturating_sub(window)).step_by(window) {
                all.push((e, t));
            }
        }
        if all.is_empty() {
            return Ok(None);
        }
        let mut sum = 0f64;
        let mut n = 0usize;
        for chunk in all.chunks(self.train.batch_size.max(1)) {
            let loss = self.batch_loss(&self.val_episodes, chunk, &mut Ctx::eval())?;
            sum += f64::from(loss.to_scalar::<f32>()?) * chunk.len() as f64;
            n += chunk.len();
        }
        Ok(Some((sum / n as f64) as f32))
    }

    /// Per chunk position, the mean L1 error (normalised action units, averaged over the
    /// action dimensions) and the mean predicted confidence on the validation episodes,
    /// run as at run time: z = 0, no dropout, and for the recurrent variants the decoder
    /// state carried from the episode's first step. `None` without validation episodes.
    pub fn chunk_diagnostics(&self) -> Result<Option<ChunkDiagnostics>, PolicyError> {
        if self.val_episodes.is_empty() {
            return Ok(None);
        }
        let cfg = &self.cfg;
        let (k, a) = (cfg.chunk_size, cfg.action_dim);
        let mut l1 = vec![0f64; k];
        let mut conf = vec![0f64; k];
        let mut count = vec![0usize; k];
        for (e, ep) in self.val_episodes.iter().enumerate() {
            let mut previous: Option<Tensor> = None;
            for t in 0..ep.len() {
                let (img, st, act, pad) = self.batch_tensors(&self.val_episodes, &[(e, t)], 0)?;
                let act = act.flatten_all()?.to_vec1::<f32>()?;
                let pad = pad.flatten_all()?.to_vec1::<f32>()?;
                let out = self.model.forward_step(
                    &StepInput {
                        image: &img,
                        state: &st,
                        target: None,
                    },
                    previous.as_ref(),
                )?;
                let pred = out.actions.flatten_all()?.to_vec1::<f32>()?;
                let c = match &out.confidence {
                    Some(c) => Some(c.flatten_all()?.to_vec1::<f32>()?),
                    None => None,
                };
                for j in (0..k).filter(|&j| pad[j] == 0.0) {
                    let err: f32 = (0..a)
                        .map(|d| (pred[j * a + d] - act[j * a + d]).abs())
                        .sum();
                    l1[j] += f64::from(err) / a as f64;
                    conf[j] += c.as_ref().map_or(1.0, |c| f64::from(c[j]));
                    count[j] += 1;
                }
                if cfg.recurrent_decoder {
                    // Detached, as at run time: no graph kept across the episode.
                    previous = Some(out.decoder_out.detach());
                }
            }
        }
        let mean = |v: Vec<f64>| -> Vec<f64> {
            v.iter()
                .zip(&count)
                .map(|(s, &n)| if n > 0 { s / n as f64 } else { f64::NAN })
                .collect()
        };
        Ok(Some(ChunkDiagnostics {
            l1_per_position: mean(l1),
            confidence_per_position: cfg.confidence_head.then(|| mean(conf.clone())),
        }))
    }

    /// Trains until `train.steps` steps are done, validating, drawing progress and
    /// writing periodic checkpoints to `out_dir/checkpoints/step-NNNNNN` and the final
    /// one to `out_dir` (when given).
    pub fn run(&mut self, out_dir: Option<&Path>) -> Result<TrainReport, PolicyError> {
        let start = Instant::now();
        let total = self.train.steps as u64;
        let bar = if self.train.progress {
            let bar = indicatif::ProgressBar::new(total);
            if let Ok(style) = indicatif::ProgressStyle::with_template(
                "{bar:30} {pos}/{len} {msg} {per_sec} ETA {eta}",
            ) {
                bar.set_style(style);
            }
            bar
        } else {
            indicatif::ProgressBar::hidden()
        };
        bar.set_position(self.optimiser.step as u64);
        while self.optimiser.step < self.train.steps {
            let rec = self.step()?;
            bar.set_message(format!("loss {:.4}", rec.loss));
            bar.inc(1);
            let s = rec.step;
            if self.train.validate_every > 0 && s % self.train.validate_every == 0 {
                if let Some(v) = self.validation_loss()? {
                    self.validation.push((s, v));
                    bar.println(format!(
                        "step {s}: train {:.4}, validation {v:.4}",
                        rec.loss
                    ));
                }
            }
            if let Some(dir) = out_dir {
                if self.train.checkpoint_every > 0
                    && s % self.train.checkpoint_every == 0
                    && s < self.train.steps
                {
                    self.save(&dir.join("checkpoints").join(format!("step-{s:06}")))?;
                }
            }
        }
        bar.finish_and_clear();
        if let Some(dir) = out_dir {
            self.save(dir)?;
        }
        Ok(TrainReport {
            steps: self.optimiser.step,
            history: self.history.clone(),
            validation: self.validation.clone(),
            elapsed_s: start.elapsed().as_secs_f64(),
        })
    }

    /// Writes a resumable checkpoint: the policy files plus optimiser moments and the
    /// training state.
    pub fn save(&self, dir: &Path) -> Result<(), PolicyError> {
        checkpoint::save(dir, &self.cfg, &self.stats, &self.varmap)?;
        let mut moments = HashMap::new();
        for p in &self.optimiser.params {
            moments.insert(format!("m.{}", p.name), p.m.clone());
            moments.insert(format!("v.{}", p.name), p.v.clone());
        }
        checkpoint::save_tensors(&dir.join(OPTIMISER_FILE), &moments)?;
        checkpoint::write_json(
            &dir.join(TRAIN_STATE_FILE),
            &TrainState {
                step: self.optimiser.step,
                train: self.train.clone(),
                history: self.history.clone(),
                validation: self.validation.clone(),
            },
        )
    }

    /// The trained policy (weights shared, not copied).
    pub fn into_policy(self) -> Result<ChunkingPolicy, PolicyError> {
        ChunkingPolicy::new(self.model, self.varmap, self.stats)
    }
}

fn split(
    train: &TrainConfig,
    mut episodes: Vec<TrainingEpisode>,
) -> Result<(Vec<TrainingEpisode>, Vec<TrainingEpisode>), PolicyError> {
    if episodes.is_empty() {
        return Err(PolicyError::Data("no training episodes".into()));
    }
    if train.validation_episodes >= episodes.len() {
        return Err(PolicyError::Data(format!(
            "{} validation episode(s) requested from only {} episode(s); at least one must remain for training",
            train.validation_episodes,
            episodes.len()
        )));
    }
    let val = episodes.split_off(episodes.len() - train.validation_episodes);
    Ok((episodes, val))
}

/// Builds, trains and saves a policy in one call: the entry point for applications.
///
/// Trains `cfg` on `episodes` with `train` and writes the final checkpoint (loadable
/// with [`load_policy`], resumable with [`Trainer::resume`]) to `out_dir`.
pub fn train_policy(
    cfg: &PolicyConfig,
    train: &TrainConfig,
    episodes: Vec<TrainingEpisode>,
    out_dir: &Path,
) -> Result<TrainReport, PolicyError> {
    let mut trainer = Trainer::new(cfg, train, episodes)?;
    trainer.run(Some(out_dir))
}

/// Loads a checkpoint directory as a ready [`crate::Policy`].
pub fn load_policy(dir: impl Into<PathBuf>) -> Result<ChunkingPolicy, PolicyError> {
    ChunkingPolicy::load(&dir.into())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{BackboneConfig, Variant};

    /// Two training steps of batch 2 without validation, checkpoints or progress bar,
    /// and one synthetic episode of `len` steps for `cfg` (pixels cycling with `period`).
    fn two_steps_on_one_episode(
        cfg: &PolicyConfig,
        len: usize,
        period: usize,
    ) -> (TrainConfig, TrainingEpisode) {
        let train = TrainConfig {
            steps: 2,
            batch_size: 2,
            validation_episodes: 0,
            validate_every: 0,
            checkpoint_every: 0,
            progress: false,
            ..TrainConfig::small()
        };
        let pixels = cfg.image_channels * cfg.image_height * cfg.image_width;
        let episode = TrainingEpisode::new(
            [cfg.image_channels, cfg.image_height, cfg.image_width],
            (0..len * pixels)
                .map(|i| (i % period) as f32 / period as f32)
                .collect(),
            cfg.state_dim,
            (0..len * cfg.state_dim).map(|i| (i as f32).sin()).collect(),
            cfg.action_dim,
            (0..len * cfg.action_dim)
                .map(|i| 0.001 * (i as f32).cos())
                .collect(),
        )
        .unwrap();
        (train, episode)
    }

    /// The optimiser's moments and the parameters must hold values only:
    /// a moment that still references its step's forward graph keeps every
    /// earlier step's graph alive (memory grows with every step).
    #[test]
    fn optimiser_state_keeps_no_computation_graph_between_steps() {
        for variant in [Variant::Act, Variant::Racct] {
            let cfg = PolicyConfig {
                image_height: 16,
                image_width: 16,
                chunk_size: 4,
                backbone: BackboneConfig::SmallCnn {
                    channels: vec![8, 8, 16],
                },
                dim_model: 32,
                dim_feedforward: 64,
                latent_dim: 4,
                recurrent_window: 2,
                ..PolicyConfig::small(variant)
            };
            let (train, episode) = two_steps_on_one_episode(&cfg, 10, 7);
            let mut trainer = Trainer::new(&cfg, &train, vec![episode]).unwrap();
            trainer.step().unwrap();
            trainer.step().unwrap();
            for p in &trainer.optimiser.params {
                assert!(
                    !p.m.track_op(),
                    "{variant:?} {}: first moment tracks a graph",
                    p.name
                );
                assert!(
                    !p.v.track_op(),
                    "{variant:?} {}: second moment tracks a graph",
                    p.name
                );
                assert!(p.var.as_tensor().is_variable());
            }
        }
    }

    /// With every 3x3 stride-1 convolution a Winograd one (forward and input gradient;
    /// by default tests/determinism.rs's models are too small for them), two trainings
    /// with one seed end with the same weight bits, and a different one from the
    /// im2col training (the path was taken).
    #[test]
    fn training_with_winograd_convolutions_is_bit_identical_run_to_run() {
        use crate::nn::fast::{with_winograd_mode, WinogradMode};
        let cfg = PolicyConfig {
            image_height: 32,
            image_width: 48,
            chunk_size: 4,
            backbone: BackboneConfig::ResNet18 { base_width: 4 },
            dim_model: 32,
            dim_feedforward: 64,
            latent_dim: 4,
            recurrent_window: 2,
            ..PolicyConfig::small(Variant::Racct)
        };
        let (train, episode) = two_steps_on_one_episode(&cfg, 6, 11);
        let weights = |mode| {
            with_winograd_mode(mode, || {
                let mut trainer = Trainer::new(&cfg, &train, vec![episode.clone()]).unwrap();
                trainer.step().unwrap();
                trainer.step().unwrap();
                let mut bits = Vec::new();
                for p in &trainer.optimiser.params {
                    let v = p.var.as_tensor().flatten_all().unwrap();
                    bits.extend(v.to_vec1::<f32>().unwrap().iter().map(|x| x.to_bits()));
                }
                bits
            })
        };
        let a = weights(WinogradMode::Always(4));
        assert!(
            a == weights(WinogradMode::Always(4)),
            "two trainings differ"
        );
        assert!(
            a != weights(WinogradMode::Off),
            "the Winograd path was not taken"
        );
    }
}
