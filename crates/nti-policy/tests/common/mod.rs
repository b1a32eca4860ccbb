//! Synthetic trajectories shared by the integration tests.
#![allow(dead_code)]

use nti_policy::{BackboneConfig, PolicyConfig, TrainConfig, TrainingEpisode, Variant};

/// A tiny configuration that runs in milliseconds: 1x16x16 mask, 3-layer small CNN
/// (2x2 tokens), d_model 32, chunk 4.
pub fn tiny(variant: Variant) -> PolicyConfig {
    PolicyConfig {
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
    }
}

/// A quick schedule without validation or progress bar.
pub fn quick(steps: usize) -> TrainConfig {
    TrainConfig {
        steps,
        batch_size: 4,
        validation_episodes: 0,
        validate_every: 0,
        checkpoint_every: 0,
        progress: false,
        ..TrainConfig::small()
    }
}

/// One demonstration: a square blob moving along x in the mask, a state that follows
/// it, and smooth actions; `phase` shifts everything.
pub fn episode(cfg: &PolicyConfig, len: usize, phase: f32) -> TrainingEpisode {
    let (c, h, w) = (cfg.image_channels, cfg.image_height, cfg.image_width);
    let mut images = vec![0.0f32; len * c * h * w];
    let mut states = Vec::new();
    let mut actions = Vec::new();
    for t in 0..len {
        let s = t as f32 / len as f32 + phase;
        let cx = ((s.fract()) * (w as f32 - 4.0)) as usize;
        let cy = h / 2 - 2;
        for ch in 0..c {
            for y in cy..cy + 4 {
                for x in cx..cx + 4 {
                    images[((t * c + ch) * h + y) * w + x] = 1.0;
                }
            }
        }
        for j in 0..cfg.state_dim {
            states.push((s * 3.0 + j as f32).sin());
        }
        for j in 0..cfg.action_dim {
            actions.push(0.002 * (s * 6.0 + 2.0 * j as f32).cos());
        }
    }
    TrainingEpisode::new(
        [c, h, w],
        images,
        cfg.state_dim,
        states,
        cfg.action_dim,
        actions,
    )
    .expect("valid synthetic episode")
}
