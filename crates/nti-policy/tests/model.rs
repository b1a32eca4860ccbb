//! Shapes of every variant and preset, the paper preset's parameter count, and the
//! errors for bad inputs and bad checkpoints.

mod common;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarMap;
use common::{episode, quick, tiny};
use nti_policy::{
    checkpoint, load_policy, parameter_count, ChunkingModel, Observation, Policy, PolicyConfig,
    PolicyError, StepInput, Trainer, Variant,
};

fn check_shapes(cfg: &PolicyConfig) {
    let varmap = VarMap::new();
    let model = ChunkingModel::new(cfg, &varmap, 1, &Device::Cpu).unwrap();
    let b = 2;
    let image = Tensor::zeros(
        (b, cfg.image_channels, cfg.image_height, cfg.image_width),
        DType::F32,
        &Device::Cpu,
    )
    .unwrap();
    let state = Tensor::ones((b, cfg.state_dim), DType::F32, &Device::Cpu).unwrap();
    let target = Tensor::ones(
        (b, cfg.chunk_size, cfg.action_dim),
        DType::F32,
        &Device::Cpu,
    )
    .unwrap();
    let pad = Tensor::zeros((b, cfg.chunk_size), DType::F32, &Device::Cpu).unwrap();
    let first = model
        .forward_step(
            &StepInput {
                image: &image,
                state: &state,
                target: Some((&target, &pad)),
            },
            None,
        )
        .unwrap();
    let k = cfg.chunk_size;
    assert_eq!(first.actions.dims(), &[b, k, cfg.action_dim]);
    assert_eq!(first.decoder_out.dims(), &[b, k, cfg.dim_model]);
    let (mu, log_var) = first.latent.as_ref().unwrap();
    assert_eq!(mu.dims(), &[b, cfg.latent_dim]);
    assert_eq!(log_var.dims(), &[b, cfg.latent_dim]);
    match &first.confidence {
        Some(c) => {
            assert!(cfg.confidence_head);
            assert_eq!(c.dims(), &[b, k]);
        }
        None => assert!(!cfg.confidence_head),
    }
    let second = model
        .forward_step(
            &StepInput {
                image: &image,
                state: &state,
                target: None,
            },
            Some(&first.decoder_out),
        )
        .unwrap();
    assert_eq!(second.actions.dims(), &[b, k, cfg.action_dim]);
    assert!(second.latent.is_none());
}

#[test]
fn small_preset_shapes_for_every_variant() {
    for v in Variant::ALL {
        check_shapes(&PolicyConfig::small(v));
    }
}

#[test]
fn paper_preset_shapes_for_every_variant_at_reduced_image_size() {
    for v in Variant::ALL {
        let cfg = PolicyConfig {
            image_height: 64,
            image_width: 64,
            ..PolicyConfig::paper(v)
        };
        check_shapes(&cfg);
    }
}

/// Parameters of one post-norm encoder layer (attention, feed-forward, two norms).
fn encoder_layer(d: usize, ff: usize) -> usize {
    (4 * d * d + 4 * d) + (2 * d * ff + ff + d) + 4 * d
}

#[test]
fn paper_preset_has_the_parameter_count_of_act_with_its_seven_decoder_layers() {
    let cfg = PolicyConfig::paper(Variant::Racct);
    let varmap = VarMap::new();
    ChunkingModel::new(&cfg, &varmap, 0, &Device::Cpu).unwrap();
    let (d, ff, k, s, a, z) = (512, 3200, 80, 6, 3, 32);
    // torchvision ResNet-18 without fc (11 176 512) + frozen BN running stats
    // (2 x 4800 channels).
    let resnet = 11_176_512 + 2 * 4800;
    let decoder_layer = encoder_layer(d, ff) + (4 * d * d + 4 * d) + 2 * d;
    let want = resnet
        + (512 * d + d) // 1x1 projection
        + (d + (s * d + d) + (a * d + d) + 4 * encoder_layer(d, ff) + (d * 2 * z + 2 * z)) // CVAE
        + 4 * encoder_layer(d, ff)
        + 7 * decoder_layer
        + 2 * d // decoder norm
        + (s * d + d) + (z * d + d) + 2 * d + k * d // state, latent, 1-D pos, queries' pos
        + (d * a + a) // action head
        + (d + 1) // confidence head
        + d; // recurrent CLS
    let got = parameter_count(&varmap);
    println!("paper RACCT parameters: {got}");
    assert_eq!(got, want);
    assert!((80_000_000..90_000_000).contains(&got));
}

fn trained_policy_dir(variant: Variant) -> (tempfile::TempDir, PolicyConfig) {
    let cfg = tiny(variant);
    let mut trainer = Trainer::new(&cfg, &quick(1), vec![episode(&cfg, 8, 0.0)]).unwrap();
    let dir = tempfile::tempdir().unwrap();
    trainer.run(Some(dir.path())).unwrap();
    (dir, cfg)
}

fn obs(cfg: &PolicyConfig) -> Observation {
    Observation {
        image_shape: [cfg.image_channels, cfg.image_height, cfg.image_width],
        image: vec![0.0; cfg.image_channels * cfg.image_height * cfg.image_width],
        state: vec![0.0; cfg.state_dim],
    }
}

#[test]
fn wrong_image_size_or_channels_and_nan_state_are_rejected_by_name() {
    let (dir, cfg) = trained_policy_dir(Variant::Racct);
    let mut policy = load_policy(dir.path()).unwrap();
    let mut bad = obs(&cfg);
    bad.image_shape = [3, 16, 16];
    bad.image = vec![0.0; 3 * 16 * 16];
    let err = policy.act(&bad).unwrap_err().to_string();
    assert!(
        err.contains("observation.images.cam1") && err.contains("[3, 16, 16]"),
        "{err}"
    );
    let mut bad = obs(&cfg);
    bad.image_shape = [1, 12, 16];
    bad.image = vec![0.0; 12 * 16];
    let err = policy.act(&bad).unwrap_err().to_string();
    assert!(err.contains("expects [1, 16, 16]"), "{err}");
    let mut bad = obs(&cfg);
    bad.state[2] = f32::NAN;
    let err = policy.act(&bad).unwrap_err().to_string();
    assert!(
        err.contains("observation.state") && err.contains("entry 2"),
        "{err}"
    );
    let mut bad = obs(&cfg);
    bad.image.pop();
    assert!(matches!(policy.act(&bad), Err(PolicyError::Input { .. })));
}

#[test]
fn truncated_checkpoint_is_reported_as_such() {
    let (dir, _) = trained_policy_dir(Variant::Act);
    let path = checkpoint::weights_path(dir.path());
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let err = load_policy(dir.path()).err().unwrap().to_string();
    assert!(
        err.contains("model.safetensors") && err.contains("truncated"),
        "{err}"
    );
}

#[test]
fn checkpoint_of_another_configuration_names_the_mismatched_tensor() {
    let (dir, cfg) = trained_policy_dir(Variant::Act);
    // Same files, but a config with a longer chunk: the query embedding differs.
    let other = PolicyConfig {
        chunk_size: cfg.chunk_size + 1,
        ..cfg.clone()
    };
    let text = serde_json::json!({"format": checkpoint::FORMAT, "policy": other});
    std::fs::write(dir.path().join(checkpoint::CONFIG_FILE), text.to_string()).unwrap();
    let err = load_policy(dir.path()).err().unwrap().to_string();
    assert!(
        err.contains("model.decoder_pos_embed.weight") && err.contains("shape"),
        "{err}"
    );
    // And a confidence variant asks for a head the ACT checkpoint lacks.
    let other = PolicyConfig {
        confidence_head: true,
        ..cfg
    };
    let text = serde_json::json!({"format": checkpoint::FORMAT, "policy": other});
    std::fs::write(dir.path().join(checkpoint::CONFIG_FILE), text.to_string()).unwrap();
    let err = load_policy(dir.path()).err().unwrap().to_string();
    assert!(
        err.contains("model.confidence_head") && err.contains("missing"),
        "{err}"
    );
}

#[test]
fn invalid_configurations_say_which_field_is_wrong() {
    let cfg = PolicyConfig {
        n_heads: 5,
        ..PolicyConfig::small(Variant::Racct)
    };
    let err = cfg.validate().unwrap_err().to_string();
    assert!(err.contains("n_heads"), "{err}");
    let cfg = PolicyConfig {
        n_decoder_layers_used: 2,
        ..PolicyConfig::small(Variant::Act)
    };
    assert!(cfg
        .validate()
        .unwrap_err()
        .to_string()
        .contains("n_decoder_layers_used"));
}

#[test]
fn malformed_training_data_is_rejected_with_the_step() {
    let mut states = vec![0.0f32; 5 * 6];
    states[13] = f32::INFINITY;
    let err =
        nti_policy::TrainingEpisode::new([1, 2, 2], vec![0.0; 20], 6, states, 3, vec![0.0; 15])
            .unwrap_err()
            .to_string();
    assert!(err.contains("states") && err.contains("step 2"), "{err}");
    let err = nti_policy::TrainingEpisode::new(
        [1, 2, 2],
        vec![0.0; 19],
        6,
        vec![0.0; 30],
        3,
        vec![0.0; 15],
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("images") && err.contains("expected 20"),
        "{err}"
    );
}

/// The chunk behind an action: after a reset the ensemble holds one chunk, so
/// the first action is that chunk's first row, and the confidence the chunk's
/// first (RACCT); a reset forgets the chunk.
#[test]
fn last_chunk_is_the_prediction_behind_the_first_action() {
    let (dir, cfg) = trained_policy_dir(Variant::Racct);
    let mut policy = load_policy(dir.path()).unwrap();
    assert!(policy.last_chunk().is_none());
    let act = policy.act(&obs(&cfg)).unwrap();
    let chunk = policy.last_chunk().unwrap();
    assert_eq!(chunk.batch, 1);
    assert_eq!(chunk.actions.len(), cfg.chunk_size * cfg.action_dim);
    for (c, a) in chunk.actions[..cfg.action_dim].iter().zip(&act.action) {
        assert!((c - a).abs() <= 1e-6 * c.abs().max(1.0), "{c} vs {a}");
    }
    let confidence = chunk.confidence.as_ref().unwrap();
    assert_eq!(confidence.len(), cfg.chunk_size);
    assert!((confidence[0] - act.confidence).abs() < 1e-6);
    policy.reset();
    assert!(policy.last_chunk().is_none());
}
