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

/// [`tiny`] RACCT on a 3x32x48 image through a ResNet-18 of width 4: the smallest
/// model whose training runs the convolution kernels (Winograd, im2col, gemm).
pub fn tiny_resnet() -> PolicyConfig {
    PolicyConfig {
        image_channels: 3,
        image_height: 32,
        image_width: 48,
        backbone: BackboneConfig::ResNet18 { base_width: 4 },
        ..tiny(Variant::Racct)
    }
}

/// The paper preset's structure (RGB, ResNet-18 with frozen batch norm, 4 + 4 + 1
/// transformer layers, CVAE, RACCT) at a size that runs in a second: a 3x64x96 image,
/// ResNet width 8, d_model 64, chunk 8. Its 3x3 stride-1 convolutions are large enough
/// for the Winograd kernels of the fast CPU path.
pub fn paper_structure(variant: Variant) -> PolicyConfig {
    PolicyConfig {
        image_height: 64,
        image_width: 96,
        chunk_size: 8,
        backbone: BackboneConfig::ResNet18 { base_width: 8 },
        dim_model: 64,
        dim_feedforward: 128,
        latent_dim: 8,
        recurrent_window: 2,
        ..PolicyConfig::paper(variant)
    }
}

/// What one device (and kernel path) computes for `cfg`: the losses of `steps`
/// training steps from seed 0 on two synthetic episodes, then the trained policy's
/// actions and confidences over four closed-loop control steps.
pub struct DeviceRun {
    /// Training loss of each step.
    pub losses: Vec<f32>,
    /// Each control step's ensembled action and confidence.
    pub actions: Vec<(Vec<f32>, f32)>,
}

/// Trains and runs `cfg` on `device` (see [`DeviceRun`]).
pub fn device_run(cfg: &PolicyConfig, steps: usize, device: &candle_core::Device) -> DeviceRun {
    use nti_policy::{Observation, Policy, Trainer};
    let eps = vec![episode(cfg, 12, 0.0), episode(cfg, 10, 0.4)];
    let mut trainer = Trainer::new_on(cfg, &quick(steps), eps, device).unwrap();
    let losses = (0..steps).map(|_| trainer.step().unwrap().loss).collect();
    let mut policy = trainer.into_policy().unwrap();
    policy.reset();
    let ep = episode(cfg, 4, 0.2);
    let actions = (0..4)
        .map(|t| {
            let step = policy
                .act(&Observation {
                    image_shape: ep.image_shape(),
                    image: ep.image(t).to_vec(),
                    state: ep.state(t).to_vec(),
                })
                .unwrap();
            (step.action, step.confidence)
        })
        .collect();
    DeviceRun { losses, actions }
}

/// Largest difference between two runs relative to `scale` (losses relative to the
/// loss, actions relative to the largest action magnitude of `a`, floored at `floor`).
pub fn run_difference(a: &DeviceRun, b: &DeviceRun, floor: f32) -> (f32, f32) {
    assert_eq!(a.losses.len(), b.losses.len());
    let loss = a
        .losses
        .iter()
        .zip(&b.losses)
        .map(|(x, y)| (x - y).abs() / x.abs().max(floor))
        .fold(0.0f32, f32::max);
    let scale = a
        .actions
        .iter()
        .flat_map(|(v, _)| v.iter().map(|x| x.abs()))
        .fold(floor, f32::max);
    let action = a
        .actions
        .iter()
        .zip(&b.actions)
        .map(|((va, ca), (vb, cb))| {
            let d = va
                .iter()
                .zip(vb)
                .map(|(x, y)| (x - y).abs() / scale)
                .fold(0.0f32, f32::max);
            d.max((ca - cb).abs())
        })
        .fold(0.0f32, f32::max);
    (loss, action)
}
