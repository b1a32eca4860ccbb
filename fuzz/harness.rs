//! The fuzzed entry points, shared by the cargo-fuzz targets (`fuzz_targets/`) and by
//! the corpus replay test of `cargo test` (`tests/fuzz_corpora.rs`): each function
//! takes arbitrary bytes and must return without panicking, hanging or allocating
//! without bound, whatever they hold.

use std::fs;
use std::path::Path;

/// Splits `data` into at most `n` parts at the separator `0xFF 0x00`.
fn split(data: &[u8], n: usize) -> Vec<&[u8]> {
    let mut parts = Vec::with_capacity(n);
    let mut rest = data;
    while parts.len() + 1 < n {
        match rest.windows(2).position(|w| w == [0xFF, 0x00]) {
            Some(i) => {
                parts.push(&rest[..i]);
                rest = &rest[i + 2..];
            }
            None => break,
        }
    }
    parts.push(rest);
    parts.resize(n, &[]);
    parts
}

/// A scratch directory, in memory where the system has one.
fn scratch() -> tempfile::TempDir {
    let shm = Path::new("/dev/shm");
    if shm.is_dir() {
        if let Ok(d) = tempfile::tempdir_in(shm) {
            return d;
        }
    }
    tempfile::tempdir().expect("a temporary directory")
}

/// A force trace CSV (`t,Fx,Fy,Fz,F1,F2`): parse, then metrics, the safety
/// assessment and the table statistics of whatever parses.
pub fn force_csv(data: &[u8]) {
    let Ok(trace) = nti_forces::ForceTrace::from_csv_reader(data) else {
        return;
    };
    let config = nti_forces::MetricsConfig::default();
    let metrics = trace.metrics(&config);
    let _ = nti_forces::assess(&metrics, &nti_forces::SafetyThresholds::default());
    if let Ok(m) = trace.try_metrics(&config) {
        let trial = nti_forces::Trial {
            group: "fuzz".into(),
            success: true,
            metrics: m,
        };
        let _ = nti_forces::EvaluationTable::try_from_trials(&[trial.clone(), trial]);
    }
    let mut out = Vec::new();
    let _ = trace.write_csv(&mut out);
}

/// One episode of a dataset of 4x3 frames: `meta.json`, `data.safetensors` and a
/// frame PNG (written for each of the first 16 steps), separated by `0xFF 0x00`.
/// The dataset is opened, every frame read and the force filter run.
pub fn episode_load(data: &[u8]) {
    let parts = split(data, 3);
    let dir = scratch();
    let root = dir.path();
    let ep = root.join("episodes").join("episode_000000");
    let cam = ep.join("cam1");
    fs::create_dir_all(&cam).expect("scratch directories");
    let info = nti_data::DatasetInfo::new(10.0, 4, 3, "fuzz");
    fs::write(
        root.join("info.json"),
        serde_json::to_vec(&info).expect("info.json"),
    )
    .expect("info.json");
    fs::write(ep.join("meta.json"), parts[0]).expect("meta.json");
    fs::write(ep.join("data.safetensors"), parts[1]).expect("data.safetensors");
    for k in 0..16 {
        fs::write(cam.join(format!("frame_{k:06}.png")), parts[2]).expect("frame");
    }
    let Ok(dataset) = nti_data::Dataset::open(root) else {
        return;
    };
    for i in 0..dataset.len() {
        let _ = dataset.load_episode(i);
    }
    let _ = nti_data::filter_dataset(&dataset, &nti_data::ForceFilterConfig::default());
}

/// A checkpoint directory: `config.json`, `stats.json` and `model.safetensors`,
/// separated by `0xFF 0x00`. Loaded; a policy that loads is run on one zero
/// observation when its image is small.
pub fn checkpoint_load(data: &[u8]) {
    use nti_policy::Policy;
    let parts = split(data, 3);
    let dir = scratch();
    let root = dir.path();
    fs::write(root.join("config.json"), parts[0]).expect("config.json");
    fs::write(root.join("stats.json"), parts[1]).expect("stats.json");
    fs::write(root.join("model.safetensors"), parts[2]).expect("model.safetensors");
    let Ok(mut policy) = nti_policy::ChunkingPolicy::load(root) else {
        return;
    };
    let cfg = policy.config().clone();
    let pixels = cfg.image_channels * cfg.image_height * cfg.image_width;
    if pixels <= 1 << 16 {
        let observation = nti_policy::Observation {
            image_shape: [cfg.image_channels, cfg.image_height, cfg.image_width],
            image: vec![0.5; pixels],
            state: vec![0.0; cfg.state_dim],
        };
        if let Ok(step) = policy.act(&observation) {
            assert!(
                step.action.iter().all(|v| v.is_finite()) && step.confidence.is_finite(),
                "a non-finite action was returned"
            );
        }
    }
}

/// A Camera-1 frame or mask file (PNG or JPEG), decoded within 512x512 pixels and
/// 1 MiB, converted to RGB and grey, and the grey image made a mask.
pub fn frame_decode(data: &[u8]) {
    let limits = nti_seg::source::FrameLimits {
        max_width_px: 512,
        max_height_px: 512,
        max_file_bytes: 1 << 20,
    };
    let Ok(img) = nti_seg::source::decode_image(data, "fuzz", &limits) else {
        return;
    };
    assert!(img.width() <= 512 && img.height() <= 512);
    let _ = img.to_rgb8();
    let _ = nti_seg::BinaryMask::from_gray(&img.to_luma8());
}
