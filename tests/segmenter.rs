//! Perception with the segmenter chosen at run time (`--segmenter`): RepViT-SAM in
//! the closed loop on the phantom with the small golden checkpoint of
//! `testdata/repvit_sam` (seeded random weights, so the point is the wiring of the
//! tracking prompt and the errors, not success), a checkpoint that does not load, and
//! the perception check of `collect_demos --segmenter`.

use nti::demos::{check_perception, collect_scripted, CollectConfig};
use nti::perception::{Perceived, Perception, PerceptionConfig};
use nti::seg::{PixelBox, Segmenter, SegmenterSpec};
use nti::system::{
    record_episode, run_phantom_trial, shipped_checkpoint, StepDetail, StepLog, TrialConfig,
};
use nti_policy::load_policy;
use nti_sim::{CameraConfig, OperatorKind, PhantomConfig, ScriptedOperator};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

fn goldens() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/repvit_sam")
}

/// The goldens' directory with its weights cut to two thirds.
fn truncated_checkpoint(dir: &Path) -> PathBuf {
    let bytes = std::fs::read(goldens().join("weights.safetensors")).unwrap();
    std::fs::write(
        dir.join("weights.safetensors"),
        &bytes[..bytes.len() * 2 / 3],
    )
    .unwrap();
    std::fs::copy(goldens().join("model.json"), dir.join("model.json")).unwrap();
    dir.to_path_buf()
}

/// `b` grown by RepViT-SAM's default 24-px margin inside a `w × h` frame.
fn grown(b: PixelBox, w: u32, h: u32) -> PixelBox {
    PixelBox {
        x_min: b.x_min.saturating_sub(24),
        y_min: b.y_min.saturating_sub(24),
        x_max: (b.x_max + 24).min(w - 1),
        y_max: (b.y_max + 24).min(h - 1),
    }
}

/// One control step as the test sees it: the tracked tube's box, the prompt left for
/// the next frame, the frame's size.
type Seen = (Option<PixelBox>, Option<PixelBox>, (u32, u32));

#[test]
fn closed_loop_steps_with_repvit_sam_prompt_each_frame_with_the_tracked_box() {
    const STEPS: usize = 4;
    let mut policy = load_policy(shipped_checkpoint()).unwrap();
    let config = PerceptionConfig::for_model(policy.config());
    let perception = Perception::open(config, &SegmenterSpec::RepVitSam(goldens())).unwrap();
    let Segmenter::RepVitSam(sam) = perception.segmenter() else {
        panic!("repvit-sam:DIR must build RepViT-SAM");
    };
    let trial = TrialConfig {
        max_steps: STEPS,
        ..TrialConfig::default()
    };
    // Per control step: the tube found (its box), the prompt for the next frame.
    let mut seen: Vec<Seen> = Vec::new();
    let mut on_step = |_: &StepLog, frame: &image::RgbImage, d: &StepDetail<'_>| {
        let p: &Perceived = d.perceived;
        assert_eq!(
            p.image.len(),
            perception.image_shape().iter().product::<usize>()
        );
        assert!(p.image.iter().all(|v| (0.0..=1.0).contains(v)));
        seen.push((
            p.tube.as_ref().map(|t| t.bbox),
            sam.next_box(),
            frame.dimensions(),
        ));
    };
    let log = run_phantom_trial(
        &mut policy,
        &perception,
        &PhantomConfig::default(),
        &CameraConfig::default(),
        1000,
        &trial,
        &mut on_step,
    )
    .unwrap();
    assert!(
        !seen.is_empty() && seen.len() <= STEPS,
        "{} steps",
        seen.len()
    );
    assert_eq!(seen.len(), log.steps.len());
    for (k, (tube, next, (w, h))) in seen.iter().enumerate() {
        // The first frame is prompted with the HSV mask's box (the phantom's tube is
        // in view), so every frame leaves a prompt for the next one ...
        let next = next.unwrap_or_else(|| panic!("step {k}: no prompt for the next frame"));
        assert!(next.x_max < *w && next.y_max < *h, "step {k}: {next:?}");
        // ... and a tracked tube's box, grown by the margin, is that prompt.
        if let Some(b) = tube {
            assert_eq!(next, grown(*b, *w, *h), "step {k}");
        }
    }
    // A new trial starts from the first-frame box again.
    perception.reset();
    assert_eq!(sam.next_box(), None);
}

#[test]
fn a_truncated_checkpoint_is_an_error_naming_the_tensor_before_anything_runs() {
    let dir = tempfile::tempdir().unwrap();
    let spec = SegmenterSpec::RepVitSam(truncated_checkpoint(dir.path()));
    let err = Perception::open(PerceptionConfig::default(), &spec)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("tensor ") && err.contains("truncated") && err.contains("weights.safetensors"),
        "{err}"
    );
    // collect_demos --segmenter: refused before the dataset is created.
    let out = dir.path().join("dataset");
    let config = CollectConfig {
        out: out.clone(),
        operator: OperatorKind::Experienced,
        episodes: 1,
        seed: 1,
        dart: 0.0,
        segmenter: Some(spec),
    };
    let err = collect_scripted(&config, &AtomicBool::new(false), &mut Vec::new())
        .unwrap_err()
        .to_string();
    assert!(err.contains("tensor "), "{err}");
    assert!(!out.exists());
    // The released shape does not take the small weights: the tensor is named.
    let spec = SegmenterSpec::RepVitSam(goldens().join("weights.safetensors"));
    let err = Perception::open(PerceptionConfig::default(), &spec)
        .unwrap_err()
        .to_string();
    assert!(err.contains("tensor image_encoder."), "{err}");
}

#[test]
fn the_perception_check_of_a_demonstration_counts_tracked_frames_and_the_iou() {
    let mut phantom = PhantomConfig::default();
    phantom.control.timeout_s = 6.0 / phantom.control.control_rate_hz;
    let camera = CameraConfig::default();
    let mut operator = ScriptedOperator::new(OperatorKind::Experienced, 3);
    let record = record_episode(&phantom, &camera, &mut operator, 3).unwrap();
    let perception = Perception::new(PerceptionConfig::default());
    let check = check_perception(&perception, &record).unwrap();
    assert_eq!(check.frames, record.steps.len());
    eprintln!("hsv on the phantom: {check}");
    // The HSV segmenter finds the tube in every frame, and its mask (the
    // selected tube) overlaps the renderer's truth as the phantom's design asks
    // (IoU >= 0.8, design/PHANTOM.md; 0.874 on these frames).
    assert_eq!(check.tracked, check.frames, "{check}");
    assert!((0.8..=1.0).contains(&check.mean_iou), "{check}");
}
