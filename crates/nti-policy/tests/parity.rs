//! PyTorch parity: `scripts/policy_parity.py` wrote a reduced RACCT (ResNet-18 structure
//! at width 8, d_model 32) and a LeRobot-format ACT checkpoint with their outputs.

use std::collections::HashMap;
use std::path::PathBuf;

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use nti_policy::{checkpoint, load_lerobot, ChunkingModel, PolicyConfig, StepInput};

fn testdata(name: &str) -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../testdata/policy"
    ))
    .join(name)
}

fn io(name: &str) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(testdata(name), &Device::Cpu).expect("golden file")
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

fn parity_model() -> ChunkingModel {
    let text = std::fs::read_to_string(testdata("parity_config.json")).unwrap();
    let value: serde_json::Value = serde_json::from_str(&text).unwrap();
    let cfg: PolicyConfig = serde_json::from_value(value["policy"].clone()).unwrap();
    let varmap = VarMap::new();
    let model = ChunkingModel::new(&cfg, &varmap, 0, &Device::Cpu).unwrap();
    checkpoint::load_weights(
        &varmap,
        &testdata("parity_weights.safetensors"),
        &Device::Cpu,
    )
    .unwrap();
    model
}

#[test]
fn first_step_matches_pytorch_actions_confidences_and_decoder_output() {
    let model = parity_model();
    let t = io("parity_io.safetensors");
    let out = model
        .forward_step(
            &StepInput {
                image: &t["image"],
                state: &t["state"],
                target: None,
            },
            None,
        )
        .unwrap();
    assert!(max_abs_diff(&out.actions, &t["step1.actions"]) < 1e-4);
    assert!(max_abs_diff(out.confidence.as_ref().unwrap(), &t["step1.confidence"]) < 1e-4);
    assert!(max_abs_diff(&out.decoder_out, &t["step1.decoder_out"]) < 1e-4);
}

#[test]
fn recurrent_step_matches_pytorch() {
    let model = parity_model();
    let t = io("parity_io.safetensors");
    let first = model
        .forward_step(
            &StepInput {
                image: &t["image"],
                state: &t["state"],
                target: None,
            },
            None,
        )
        .unwrap();
    let second = model
        .forward_step(
            &StepInput {
                image: &t["image2"],
                state: &t["state2"],
                target: None,
            },
            Some(&first.decoder_out),
        )
        .unwrap();
    assert!(max_abs_diff(&second.actions, &t["step2.actions"]) < 1e-4);
    assert!(max_abs_diff(second.confidence.as_ref().unwrap(), &t["step2.confidence"]) < 1e-4);
}

#[test]
fn cvae_posterior_with_padded_target_matches_pytorch() {
    let model = parity_model();
    let t = io("parity_io.safetensors");
    let out = model
        .forward_step(
            &StepInput {
                image: &t["image"],
                state: &t["state"],
                target: Some((&t["target"], &t["is_pad"])),
            },
            None,
        )
        .unwrap();
    let (mu, log_var) = out.latent.unwrap();
    assert!(max_abs_diff(&mu, &t["vae.mu"]) < 1e-4);
    assert!(max_abs_diff(&log_var, &t["vae.log_var"]) < 1e-4);
    // Evaluation uses z = μ; the chunk follows from it.
    assert!(max_abs_diff(&out.actions, &t["vae.actions"]) < 1e-4);
}

#[test]
fn lerobot_checkpoint_loads_into_act_and_matches_pytorch_unnormalised_actions() {
    let policy = load_lerobot(&testdata("lerobot_act")).unwrap();
    assert_eq!(policy.config().variant(), nti_policy::Variant::Act);
    let t = io("lerobot_io.safetensors");
    let images = &t["observation.images.cam1"];
    let states = &t["observation.state"];
    let batch = images.dim(0).unwrap();
    let pred = policy
        .predict_chunks(
            &images.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            &images.dims()[1..],
            &states.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            batch,
        )
        .unwrap();
    let got = Tensor::from_vec(pred.actions, t["action"].shape(), &Device::Cpu).unwrap();
    assert!(max_abs_diff(&got, &t["action"]) < 1e-4);
    assert!(pred.confidence.is_none());
}

#[test]
fn named_tensor_inference_returns_the_action_and_names_missing_or_malformed_tensors() {
    let policy = load_lerobot(&testdata("lerobot_act")).unwrap();
    let mut t = io("lerobot_io.safetensors");
    let want = t.remove("action").unwrap();
    let out = policy.predict_tensors(&t).unwrap();
    assert!(max_abs_diff(&out["action"], &want) < 1e-4);
    assert!(!out.contains_key("confidence"));

    let mut missing = t.clone();
    missing.remove("observation.state");
    let err = policy.predict_tensors(&missing).unwrap_err().to_string();
    assert!(
        err.contains("observation.state") && err.contains("missing"),
        "{err}"
    );

    let mut wrong_dtype = t.clone();
    let state = wrong_dtype["observation.state"]
        .to_dtype(candle_core::DType::F64)
        .unwrap();
    wrong_dtype.insert("observation.state".into(), state);
    let err = policy
        .predict_tensors(&wrong_dtype)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("observation.state") && err.contains("F32"),
        "{err}"
    );

    let mut wrong_shape = t;
    let img = wrong_shape["observation.images.cam1"]
        .narrow(2, 0, 32)
        .unwrap();
    wrong_shape.insert("observation.images.cam1".into(), img);
    let err = policy
        .predict_tensors(&wrong_shape)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("observation.images.cam1") && err.contains("[3, 32, 96]"),
        "{err}"
    );
}
