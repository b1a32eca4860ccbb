//! Fail-closed checkpoints: absurd sizes are refused by name before anything is
//! allocated, bad statistics are refused, and non-finite outputs are errors.

mod common;

use candle_core::Device;
use candle_nn::VarMap;
use nti_policy::{
    checkpoint, load_policy, ChunkingModel, ChunkingPolicy, NormStats, Observation, Policy,
    PolicyConfig, PolicyError, Variant,
};

fn untrained(cfg: &PolicyConfig) -> (ChunkingModel, VarMap) {
    let varmap = VarMap::new();
    let model = ChunkingModel::new(cfg, &varmap, 7, &Device::Cpu).unwrap();
    (model, varmap)
}

fn identity_stats(cfg: &PolicyConfig) -> NormStats {
    NormStats::identity(cfg.image_channels, cfg.state_dim, cfg.action_dim)
}

/// A checkpoint directory of an untrained tiny RACCT.
fn checkpoint_dir() -> (tempfile::TempDir, PolicyConfig) {
    let cfg = common::tiny(Variant::Racct);
    let (model, varmap) = untrained(&cfg);
    let policy = ChunkingPolicy::new(model, varmap, identity_stats(&cfg)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    policy.save(dir.path()).unwrap();
    (dir, cfg)
}

/// Rewrites one field of the `policy` object of `config.json`.
fn set_config_field(dir: &std::path::Path, field: &str, value: serde_json::Value) {
    let path = dir.join(checkpoint::CONFIG_FILE);
    let mut json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    json["policy"][field] = value;
    std::fs::write(&path, serde_json::to_vec(&json).unwrap()).unwrap();
}

fn config_error(dir: &std::path::Path) -> String {
    match load_policy(dir) {
        Err(e @ PolicyError::Config(_)) => e.to_string(),
        Err(e) => panic!("expected a configuration error, got {e}"),
        Ok(_) => panic!("an absurd configuration was accepted"),
    }
}

fn obs(cfg: &PolicyConfig) -> Observation {
    Observation {
        image_shape: [cfg.image_channels, cfg.image_height, cfg.image_width],
        image: vec![0.0; cfg.image_channels * cfg.image_height * cfg.image_width],
        state: vec![0.0; cfg.state_dim],
    }
}

#[test]
fn absurd_sizes_in_config_json_are_refused_naming_the_field() {
    let (dir, _) = checkpoint_dir();
    for (field, value) in [
        ("chunk_size", serde_json::json!(1_000_000_000u64)),
        (
            "chunk_size",
            serde_json::json!(10_000_000_000_000_000_000u64),
        ),
        ("dim_model", serde_json::json!(1u64 << 40)),
        ("n_heads", serde_json::json!(1u64 << 20)),
        ("dim_feedforward", serde_json::json!(usize::MAX)),
        ("n_encoder_layers", serde_json::json!(1_000_000)),
        ("n_vae_encoder_layers", serde_json::json!(1_000_000)),
        ("n_decoder_layers", serde_json::json!(1_000_000)),
        ("image_height", serde_json::json!(usize::MAX)),
        ("image_width", serde_json::json!(1_000_000)),
        ("image_channels", serde_json::json!(100_000)),
        ("state_dim", serde_json::json!(1u64 << 33)),
        ("action_dim", serde_json::json!(1u64 << 33)),
        ("latent_dim", serde_json::json!(1u64 << 33)),
        ("recurrent_window", serde_json::json!(1u64 << 33)),
    ] {
        let (dir2, _) = checkpoint_dir();
        set_config_field(dir2.path(), field, value.clone());
        let err = config_error(dir2.path());
        assert!(
            err.contains(&format!("`{field}`")) && err.contains("limit"),
            "{field} = {value}: {err}"
        );
    }
    // The untouched checkpoint still loads.
    load_policy(dir.path()).unwrap();
}

#[test]
fn backbone_sizes_are_bounded() {
    let (dir, _) = checkpoint_dir();
    set_config_field(
        dir.path(),
        "backbone",
        serde_json::json!({"SmallCnn": {"channels": [8, 1_000_000_000u64]}}),
    );
    assert!(config_error(dir.path()).contains("`channels`"));
    set_config_field(
        dir.path(),
        "backbone",
        serde_json::json!({"SmallCnn": {"channels": vec![8; 100]}}),
    );
    assert!(config_error(dir.path()).contains("stages"));
    set_config_field(
        dir.path(),
        "backbone",
        serde_json::json!({"ResNet18": {"base_width": 1u64 << 40}}),
    );
    assert!(config_error(dir.path()).contains("`base_width`"));
}

#[test]
fn sizes_each_in_range_but_too_big_together_are_refused() {
    let mut cfg = common::tiny(Variant::Act);
    cfg.dim_model = 16_384;
    cfg.dim_feedforward = 16_384;
    cfg.n_heads = 8;
    cfg.n_encoder_layers = 64;
    let err = cfg.validate().unwrap_err().to_string();
    assert!(err.contains("parameters"), "{err}");
    let mut cfg = common::tiny(Variant::Act);
    cfg.image_height = 4096;
    cfg.image_width = 4096;
    let err = cfg.validate().unwrap_err().to_string();
    assert!(err.contains("image tokens"), "{err}");
    // The paper's preset is well inside every bound.
    PolicyConfig::paper(Variant::Racct).validate().unwrap();
}

#[test]
fn layer_norm_eps_must_be_positive_and_finite() {
    for eps in [-1e-5, 0.0, f64::NAN, f64::INFINITY, 10.0] {
        let cfg = PolicyConfig {
            layer_norm_eps: eps,
            ..common::tiny(Variant::Racct)
        };
        let err = cfg.validate().unwrap_err().to_string();
        assert!(err.contains("`layer_norm_eps`"), "{eps}: {err}");
        let varmap = VarMap::new();
        assert!(ChunkingModel::new(&cfg, &varmap, 0, &Device::Cpu).is_err());
        assert!(varmap.all_vars().is_empty(), "nothing built for eps {eps}");
    }
    let (dir, _) = checkpoint_dir();
    set_config_field(dir.path(), "layer_norm_eps", serde_json::json!(-1e-5));
    assert!(config_error(dir.path()).contains("`layer_norm_eps`"));
}

#[test]
fn statistics_must_be_finite_with_positive_bounded_std() {
    let cfg = common::tiny(Variant::Racct);
    for (std, mean) in [
        (0.0f32, 0.0f32),
        (-1.0, 0.0),
        (3e38, 0.0),
        (f32::NAN, 0.0),
        (1.0, f32::INFINITY),
        (1.0, 1e30),
    ] {
        let mut stats = identity_stats(&cfg);
        stats.state.std[1] = std;
        stats.state.mean[1] = mean;
        let (model, varmap) = untrained(&cfg);
        let err = ChunkingPolicy::new(model, varmap, stats)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("state statistics"), "{std} {mean}: {err}");
    }
    // The same through a checkpoint's stats.json.
    let (dir, _) = checkpoint_dir();
    let path = dir.path().join(checkpoint::STATS_FILE);
    let mut json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    json["action"]["std"][0] = serde_json::json!(0.0);
    std::fs::write(&path, serde_json::to_vec(&json).unwrap()).unwrap();
    let err = load_policy(dir.path()).err().unwrap().to_string();
    assert!(err.contains("action statistics: std 0"), "{err}");
}

#[test]
fn a_state_far_outside_the_training_data_is_refused_not_acted_on() {
    let (dir, cfg) = checkpoint_dir();
    let mut policy = load_policy(dir.path()).unwrap();
    for v in [1e20f32, -1e15, 3e38] {
        let mut o = obs(&cfg);
        o.state[0] = v;
        let err = policy.act(&o).unwrap_err();
        assert!(
            matches!(&err, PolicyError::Input { name, .. } if name == &cfg.state_key),
            "{v}: {err}"
        );
        let err = policy
            .predict_chunks(&o.image, &o.image_shape, &o.state, 1)
            .unwrap_err();
        assert!(matches!(err, PolicyError::Input { .. }), "{err}");
    }
    // An ordinary observation still gives a finite action.
    let a = policy.act(&obs(&cfg)).unwrap();
    assert!(a.action.iter().all(|v| v.is_finite()));
}

#[test]
fn non_finite_network_outputs_are_errors_never_actions() {
    for variant in [Variant::Act, Variant::Racct] {
        let cfg = common::tiny(variant);
        let (model, varmap) = untrained(&cfg);
        {
            let data = varmap.data().lock().unwrap();
            let bias = &data["model.action_head.bias"];
            let nan = candle_core::Tensor::full(f32::NAN, bias.dims(), &Device::Cpu).unwrap();
            bias.set(&nan).unwrap();
        }
        let mut policy = ChunkingPolicy::new(model, varmap, identity_stats(&cfg)).unwrap();
        let o = obs(&cfg);
        let err = policy.act(&o).unwrap_err();
        assert!(
            matches!(&err, PolicyError::Output { name, .. } if name == &cfg.action_key),
            "{variant:?}: {err}"
        );
        let err = policy
            .predict_chunks(&o.image, &o.image_shape, &o.state, 1)
            .unwrap_err();
        assert!(matches!(err, PolicyError::Output { .. }), "{err}");
    }
    // A NaN confidence head is refused as well.
    let cfg = common::tiny(Variant::Acct);
    let (model, varmap) = untrained(&cfg);
    {
        let data = varmap.data().lock().unwrap();
        let bias = &data["model.confidence_head.bias"];
        let inf = candle_core::Tensor::full(f32::NAN, bias.dims(), &Device::Cpu).unwrap();
        bias.set(&inf).unwrap();
    }
    let mut policy = ChunkingPolicy::new(model, varmap, identity_stats(&cfg)).unwrap();
    let err = policy.act(&obs(&cfg)).unwrap_err();
    assert!(
        matches!(&err, PolicyError::Output { name, .. } if name == "confidence"),
        "{err}"
    );
}

#[test]
fn a_config_far_bigger_than_its_weights_is_refused_before_the_model_is_built() {
    let (dir, _) = checkpoint_dir();
    // Within every per-field bound, but ~50 M parameters against the tiny file's few
    // thousand: refused from the sizes alone, nothing allocated for the network.
    set_config_field(dir.path(), "dim_model", serde_json::json!(2048));
    set_config_field(dir.path(), "dim_feedforward", serde_json::json!(8192));
    let err = config_error(dir.path());
    assert!(
        err.contains("the weights hold") && err.contains("another configuration"),
        "{err}"
    );
}
