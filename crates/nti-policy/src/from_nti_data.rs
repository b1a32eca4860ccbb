//! Adapter from nti-data's [`TrainingSet`] to [`TrainingEpisode`]s, and the one-call
//! training entry point the nti toolkit uses.

use std::path::Path;

use nti_data::TrainingSet;

use crate::config::{PolicyConfig, TrainConfig, Variant};
use crate::data::TrainingEpisode;
use crate::train::{train_policy, TrainReport};
use crate::PolicyError;

/// Converts every episode of an nti-data training set: per step the Camera-1 image
/// (3 channels, or their mean as one channel with `grayscale` — a mask stored as RGB),
/// the state `[x, z, θ, Fx, Fy, Fz]` (pose then end-effector force) and the action of
/// that step (row 0 of nti-data's chunk).
///
/// The set must be built with `normalize = false`: nti-policy computes and stores its
/// own statistics, and a policy trained on pre-normalised actions would act in the
/// wrong units.
pub fn episodes_from_training_set(
    set: &TrainingSet,
    grayscale: bool,
) -> Result<Vec<TrainingEpisode>, PolicyError> {
    if set.config().normalize {
        return Err(PolicyError::Data(
            "build the nti-data TrainingSet with `normalize = false`; nti-policy normalises itself"
                .into(),
        ));
    }
    let [c, h, w] = set.image_shape();
    let plane = h * w;
    let out_c = if grayscale { 1 } else { c };
    let mut episodes = Vec::new();
    for range in set.episode_ranges() {
        let (mut images, mut states, mut actions) = (Vec::new(), Vec::new(), Vec::new());
        for i in range {
            let s = set
                .sample(i)
                .map_err(|e| PolicyError::Data(format!("nti-data sample {i}: {e}")))?;
            if grayscale {
                images.extend(
                    (0..plane)
                        .map(|p| (0..c).map(|ch| s.image[ch * plane + p]).sum::<f32>() / c as f32),
                );
            } else {
                images.extend_from_slice(&s.image);
            }
            states.extend_from_slice(&s.state);
            states.extend_from_slice(&s.ee_force);
            let a = s.actions.get(0..3).ok_or_else(|| {
                PolicyError::Data(format!("nti-data sample {i} has no action row"))
            })?;
            actions.extend_from_slice(a);
        }
        episodes.push(TrainingEpisode::new(
            [out_c, h, w],
            images,
            6,
            states,
            3,
            actions,
        )?);
    }
    Ok(episodes)
}

/// Builds and trains a `small` RACCT on an nti-data training set (images averaged to
/// one channel, the set's resolution) for `steps` steps and writes the checkpoint to
/// `out_dir` (load it with [`crate::load_policy`]). The last episode is held out for
/// validation when there are at least two.
pub fn train_small_racct(
    set: &TrainingSet,
    steps: usize,
    out_dir: &Path,
) -> Result<TrainReport, PolicyError> {
    let episodes = episodes_from_training_set(set, true)?;
    let [_, h, w] = set.image_shape();
    let cfg = PolicyConfig {
        image_height: h,
        image_width: w,
        ..PolicyConfig::small(Variant::Racct)
    };
    let train = TrainConfig {
        steps,
        validation_episodes: usize::from(episodes.len() >= 2),
        ..TrainConfig::small()
    };
    train_policy(&cfg, &train, episodes, out_dir)
}
