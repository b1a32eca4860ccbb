//! Gradients reach every trained tensor, the small preset overfits, checkpoints
//! round-trip exactly and resume continues the same loss curve.

mod common;

use common::{episode, quick, tiny};
use nti_policy::{
    load_policy, BackboneConfig, ChunkingPolicy, Observation, Policy, PolicyConfig, Trainer,
    Variant,
};

#[test]
fn every_trainable_parameter_receives_a_nonzero_gradient_in_all_four_variants() {
    for variant in Variant::ALL {
        let cfg = tiny(variant);
        let eps = vec![episode(&cfg, 12, 0.0)];
        let mut trainer = Trainer::new(&cfg, &quick(2), eps).unwrap();
        // One update first: zero-initialised attention biases would otherwise hide
        // the output projections behind them.
        trainer.step().unwrap();
        let norms = trainer.gradient_norms().unwrap();
        assert_eq!(norms.len(), trainer.trainable_names().len());
        for (name, n) in &norms {
            assert!(
                n.is_finite() && *n > 0.0,
                "{variant:?}: `{name}` gradient norm {n}"
            );
        }
        let has = |s: &str| norms.iter().any(|(n, _)| n.contains(s));
        assert_eq!(has("confidence_head"), variant.has_confidence_head());
        assert_eq!(has("decoder_cls_embed"), variant.is_recurrent());
    }
}

/// With ACT's zero decoder queries the first decoder layer's self-attention sees equal
/// (zero) values, so its output is the value bias whatever the attention weights: its
/// packed projection gets a gradient only through attention dropout (in PyTorch's ACT
/// as here). The recurrent decoder feeds real queries from the second step on.
#[test]
fn zero_queries_leave_the_first_self_attention_projection_untrained_without_dropout() {
    const NAME: &str = "model.decoder.layers.0.self_attn.in_proj_weight";
    for variant in [Variant::Act, Variant::Ract] {
        let mut cfg = tiny(variant);
        cfg.dropout = 0.0;
        let mut trainer = Trainer::new(&cfg, &quick(2), vec![episode(&cfg, 12, 0.0)]).unwrap();
        trainer.step().unwrap();
        let norms = trainer.gradient_norms().unwrap();
        let n = norms.iter().find(|(k, _)| k == NAME).unwrap().1;
        if variant.is_recurrent() {
            assert!(n > 1e-4, "{variant:?}: {n}");
        } else {
            assert!(n < 1e-6, "{variant:?}: {n}");
        }
    }
}

#[test]
fn resnet_backbone_trains_convolutions_but_not_frozen_batch_norm_or_unused_decoder_layers() {
    let cfg = PolicyConfig {
        image_channels: 3,
        image_height: 32,
        image_width: 32,
        backbone: BackboneConfig::ResNet18 { base_width: 4 },
        n_decoder_layers: 3,
        n_decoder_layers_used: 1,
        ..tiny(Variant::Racct)
    };
    let eps = vec![episode(&cfg, 10, 0.0)];
    let mut trainer = Trainer::new(&cfg, &quick(1), eps).unwrap();
    let norms = trainer.gradient_norms().unwrap();
    for (name, n) in &norms {
        assert!(*n > 0.0, "`{name}` gradient norm {n}");
        assert!(
            !name.contains(".bn") && !name.contains("downsample.1"),
            "{name}"
        );
        assert!(
            !name.contains("decoder.layers.1.") && !name.contains("decoder.layers.2."),
            "{name}"
        );
    }
    assert!(norms
        .iter()
        .any(|(n, _)| n == "model.backbone.layer4.1.conv2.weight"));
    assert!(norms
        .iter()
        .any(|(n, _)| n == "model.backbone.layer2.0.downsample.0.weight"));
}

#[test]
fn small_preset_overfits_a_synthetic_trajectory() {
    let mut cfg = PolicyConfig::small(Variant::Act);
    cfg.dropout = 0.0;
    let eps = vec![episode(&cfg, 24, 0.0)];
    let train = nti_policy::TrainConfig {
        lr: 2e-3,
        lr_backbone: 2e-3,
        batch_size: 8,
        ..quick(150)
    };
    let mut trainer = Trainer::new(&cfg, &train, eps).unwrap();
    let report = trainer.run(None).unwrap();
    let first = report.history[0].loss;
    let last: f32 = report.history[140..].iter().map(|r| r.loss).sum::<f32>() / 10.0;
    // L1 (normalised units) + 10 KL starts near 45 and must fall by ~three orders.
    assert!(first > 10.0, "initial loss {first}");
    assert!(last < 0.1, "loss went from {first} to {last}");
}

#[test]
fn saved_and_loaded_checkpoint_gives_bit_identical_outputs() {
    let cfg = tiny(Variant::Racct);
    let eps = vec![episode(&cfg, 12, 0.0)];
    let mut trainer = Trainer::new(&cfg, &quick(2), eps.clone()).unwrap();
    trainer.run(None).unwrap();
    let mut policy = trainer.into_policy().unwrap();
    let dir = tempfile::tempdir().unwrap();
    policy.save(dir.path()).unwrap();
    let mut loaded = load_policy(dir.path()).unwrap();
    let image: Vec<f32> = eps[0].image(3).to_vec();
    let state: Vec<f32> = eps[0].state(3).to_vec();
    let a = policy
        .predict_chunks(&image, &[1, 16, 16], &state, 1)
        .unwrap();
    let b = loaded
        .predict_chunks(&image, &[1, 16, 16], &state, 1)
        .unwrap();
    assert_eq!(a, b);
    // The recurrent, ensembled closed loop too.
    let obs = Observation {
        image_shape: [1, 16, 16],
        image,
        state,
    };
    for _ in 0..3 {
        assert_eq!(policy.act(&obs).unwrap(), loaded.act(&obs).unwrap());
    }
}

#[test]
fn resume_continues_the_same_loss_curve() {
    let cfg = tiny(Variant::Racct);
    let eps = vec![episode(&cfg, 14, 0.0), episode(&cfg, 10, 0.3)];
    let mut straight = Trainer::new(&cfg, &quick(6), eps.clone()).unwrap();
    let full = straight.run(None).unwrap();

    let dir = tempfile::tempdir().unwrap();
    let mut first = Trainer::new(&cfg, &quick(3), eps.clone()).unwrap();
    first.run(Some(dir.path())).unwrap();
    let mut resumed = Trainer::resume(dir.path(), eps).unwrap();
    assert_eq!(resumed.step_count(), 3);
    for _ in 0..3 {
        resumed.step().unwrap();
    }
    let a: Vec<f32> = full.history.iter().map(|r| r.loss).collect();
    let b: Vec<f32> = resumed.history().iter().map(|r| r.loss).collect();
    assert_eq!(a, b);
}

#[test]
fn held_out_validation_episodes_give_a_validation_loss() {
    let cfg = tiny(Variant::Acct);
    let eps = vec![episode(&cfg, 12, 0.0), episode(&cfg, 12, 0.5)];
    let train = nti_policy::TrainConfig {
        validation_episodes: 1,
        validate_every: 2,
        ..quick(4)
    };
    let mut trainer = Trainer::new(&cfg, &train, eps).unwrap();
    let report = trainer.run(None).unwrap();
    assert_eq!(report.validation.len(), 2);
    assert!(report.validation.iter().all(|(_, v)| v.is_finite()));
}

#[test]
fn trained_policy_acts_in_closed_loop_with_recurrent_state() {
    let cfg = tiny(Variant::Racct);
    let eps = vec![episode(&cfg, 12, 0.0)];
    let mut trainer = Trainer::new(&cfg, &quick(1), eps.clone()).unwrap();
    trainer.run(None).unwrap();
    let mut policy: ChunkingPolicy = trainer.into_policy().unwrap();
    let mut outputs = Vec::new();
    for t in 0..3 {
        let obs = Observation {
            image_shape: [1, 16, 16],
            image: eps[0].image(t).to_vec(),
            state: eps[0].state(t).to_vec(),
        };
        let a = policy.act(&obs).unwrap();
        assert_eq!(a.action.len(), cfg.action_dim);
        assert!(a.confidence > 0.0 && a.confidence < 1.0);
        outputs.push(a);
    }
    // After reset the first step is reproduced exactly (history forgotten).
    policy.reset();
    let obs = Observation {
        image_shape: [1, 16, 16],
        image: eps[0].image(0).to_vec(),
        state: eps[0].state(0).to_vec(),
    };
    assert_eq!(policy.act(&obs).unwrap(), outputs[0]);
}
