//! RepViT-SAM against the published PyTorch code (THU-MIG/RepViT `sam/repvit_sam/`):
//! goldens of `scripts/make_repvit_sam_goldens.py` in `testdata/repvit_sam/` (a small
//! config of the same classes with seeded random weights, stored as float16 values
//! that the f32 model holds exactly), and the loader's errors.
//!
//! `NTI_REPVIT_SAM_FULL=DIR` also checks the official 1024-pixel shape against goldens
//! the script writes with `--full --out DIR` (not committed: 110 MB of weights).
#![cfg(feature = "repvit-sam")]

use std::path::{Path, PathBuf};

use candle_core::Tensor;
use nti_seg::repvit_sam::{Checkpoint, PointLabel, Prompt, RepVitSam, RepVitSamConfig};
use nti_seg::SegError;

fn testdata() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../testdata/repvit_sam")
}

struct Golden {
    config: RepVitSamConfig,
    json: serde_json::Value,
    tensors: std::collections::HashMap<String, Tensor>,
    frame: image::RgbImage,
}

fn golden(dir: &Path) -> Golden {
    let text = std::fs::read_to_string(dir.join("model.json")).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    let config: RepVitSamConfig = serde_json::from_value(json.clone()).unwrap();
    let tensors =
        candle_core::safetensors::load(dir.join("goldens.safetensors"), &candle_core::Device::Cpu)
            .unwrap();
    let frame = image::open(dir.join("frame.png")).unwrap().to_rgb8();
    Golden {
        config,
        json,
        tensors,
        frame,
    }
}

fn f32s(t: &Tensor) -> Vec<f32> {
    t.to_dtype(candle_core::DType::F32)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap()
}

fn u8s(t: &Tensor) -> Vec<u8> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn max_abs(a: &[f32]) -> f32 {
    a.iter().map(|x| x.abs()).fold(0.0, f32::max)
}

fn json_f32s(v: &serde_json::Value) -> Vec<f32> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect()
}

/// The whole predictor on one golden directory: resize, embedding, both prompt cases.
fn check_parity(dir: &Path) {
    let g = golden(dir);
    let model = RepVitSam::load_with_config(dir.join("weights.safetensors"), g.config.clone())
        .expect("load the converted checkpoint");

    // ResizeLongestSide.apply_image (Pillow's bilinear filter): byte for byte.
    let resized = model.resize_frame(&g.frame).unwrap();
    let want = u8s(&g.tensors["resized_image"]);
    let differing = resized
        .as_raw()
        .iter()
        .zip(&want)
        .filter(|(a, b)| a != b)
        .count();
    assert_eq!(resized.as_raw().len(), want.len());
    assert_eq!(
        differing, 0,
        "resized image differs from Pillow's in {differing} bytes"
    );

    // The image embedding within 1e-4 of its largest magnitude.
    let emb = model.embed_image(&g.frame).unwrap();
    let want = f32s(&g.tensors["image_embedding"]);
    let got = f32s(emb.tensor());
    let rel = max_abs_diff(&got, &want) / max_abs(&want);
    eprintln!("{}: embedding max rel diff {rel:.2e}", dir.display());
    assert!(rel <= 1e-4, "embedding relative difference {rel:e}");

    let box_xyxy = json_f32s(&g.json["box"]);
    let points: Vec<Vec<f32>> = g.json["points"]
        .as_array()
        .unwrap()
        .iter()
        .map(json_f32s)
        .collect();
    let labels: Vec<i64> = g.json["point_labels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_i64().unwrap())
        .collect();
    let cases = [
        (
            "box",
            Prompt::from_box([box_xyxy[0], box_xyxy[1], box_xyxy[2], box_xyxy[3]]),
            true,
        ),
        (
            "points",
            Prompt {
                points: points
                    .iter()
                    .zip(&labels)
                    .map(|(p, &l)| {
                        let label = if l == 1 {
                            PointLabel::Foreground
                        } else {
                            PointLabel::Background
                        };
                        ([p[0], p[1]], label)
                    })
                    .collect(),
                box_xyxy: None,
                mask_logits: Some(f32s(&g.tensors["points.mask_input"])),
            },
            false,
        ),
    ];
    for (name, prompt, multimask) in cases {
        let p = model.predict(&emb, &prompt, multimask).unwrap();
        let want_low = f32s(&g.tensors[&format!("{name}.low_res_logits")]);
        let d = max_abs_diff(&p.low_res_logits, &want_low);
        let want_iou = f32s(&g.tensors[&format!("{name}.iou_predictions")]);
        let di = max_abs_diff(&p.iou_predictions, &want_iou);
        let want_masks = u8s(&g.tensors[&format!("{name}.masks")]);
        let got_masks: Vec<u8> = p.masks.iter().flat_map(|m| m.as_raw().to_vec()).collect();
        assert_eq!(got_masks.len(), want_masks.len(), "{name}: mask sizes");
        let wrong = got_masks
            .iter()
            .zip(&want_masks)
            .filter(|(a, b)| a != b)
            .count();
        let frac = wrong as f64 / want_masks.len() as f64;
        eprintln!(
            "{}: {name}: low-res logits max diff {d:.2e} (max |logit| {:.2}), IoU max diff \
             {di:.2e}, mask pixels differing {wrong} ({:.4} %)",
            dir.display(),
            max_abs(&want_low),
            100.0 * frac
        );
        assert!(d <= 1e-3, "{name}: low-res logits differ by {d}");
        assert!(di <= 1e-3, "{name}: IoU predictions differ by {di}");
        assert!(frac <= 1e-3, "{name}: {wrong} mask pixels differ ({frac})");
        let expected_count = if multimask { 3 } else { 1 };
        assert_eq!(p.iou_predictions.len(), expected_count);
    }
}

#[test]
fn small_config_matches_the_pytorch_reference() {
    check_parity(&testdata());
}

#[test]
fn official_size_matches_the_pytorch_reference_when_its_goldens_exist() {
    let Some(dir) = std::env::var_os("NTI_REPVIT_SAM_FULL") else {
        eprintln!(
            "skipped: set NTI_REPVIT_SAM_FULL to the --out directory of \
             `scripts/make_repvit_sam_goldens.py --full`"
        );
        return;
    };
    let dir = PathBuf::from(dir);
    let g = golden(&dir);
    assert_eq!(
        g.config,
        RepVitSamConfig::default(),
        "the full goldens are the released shape"
    );
    check_parity(&dir);
}

/// The converted weights' safetensors header and data, to edit.
fn weights_parts() -> (serde_json::Map<String, serde_json::Value>, Vec<u8>) {
    let bytes = std::fs::read(testdata().join("weights.safetensors")).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    (header.as_object().unwrap().clone(), bytes[8 + n..].to_vec())
}

fn assemble(header: &serde_json::Map<String, serde_json::Value>, data: &[u8]) -> Vec<u8> {
    let h = serde_json::to_vec(header).unwrap();
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend(h);
    out.extend(data);
    out
}

fn small_config() -> RepVitSamConfig {
    golden(&testdata()).config
}

fn load_bytes(bytes: Vec<u8>) -> Result<RepVitSam, SegError> {
    let ckpt = Checkpoint::from_bytes(bytes, "edited.safetensors")?;
    RepVitSam::from_checkpoint(&ckpt, small_config())
}

fn tensor_named(err: SegError) -> (String, String) {
    match err {
        SegError::CheckpointTensor { tensor, reason, .. } => (tensor, reason),
        other => panic!("expected a tensor error, got {other}"),
    }
}

#[test]
fn a_missing_tensor_is_named() {
    let (mut header, data) = weights_parts();
    let name = "mask_decoder.transformer.layers.1.norm3.bias";
    header.remove(name).unwrap();
    let (tensor, reason) = tensor_named(load_bytes(assemble(&header, &data)).unwrap_err());
    assert_eq!(tensor, name);
    assert!(reason.contains("missing"), "{reason}");
}

#[test]
fn a_mis_shaped_tensor_is_named_with_both_shapes() {
    let (mut header, data) = weights_parts();
    let name = "image_encoder.neck.2.weight";
    // [256, 256, 3, 3] relabelled as [256, 2304, 1, 1]: same byte count, wrong shape.
    header[name]["shape"] = serde_json::json!([256, 2304, 1, 1]);
    let err = load_bytes(assemble(&header, &data)).unwrap_err();
    let message = err.to_string();
    let (tensor, reason) = tensor_named(err);
    assert_eq!(tensor, name);
    assert!(reason.contains("[256, 2304, 1, 1]") && reason.contains("[256, 256, 3, 3]"));
    assert!(message.contains(name));
}

#[test]
fn an_unexpected_tensor_is_named() {
    let (mut header, data) = weights_parts();
    let mut extra = header["mask_decoder.iou_token.weight"].clone();
    extra["shape"] = serde_json::json!([1, 256]);
    header.insert("image_encoder.features.99.extra".into(), extra);
    let (tensor, reason) = tensor_named(load_bytes(assemble(&header, &data)).unwrap_err());
    assert_eq!(tensor, "image_encoder.features.99.extra");
    assert!(reason.contains("not part of the model"), "{reason}");
}

#[test]
fn a_truncated_file_names_the_first_tensor_cut_short() {
    let (header, data) = weights_parts();
    let mut bytes = assemble(&header, &data);
    bytes.truncate(bytes.len() / 2);
    let (tensor, reason) = tensor_named(load_bytes(bytes).unwrap_err());
    assert!(reason.contains("truncated"), "{tensor}: {reason}");
    // Truncated in the header itself: a file-level error, not a panic.
    let bytes = assemble(&header, &data);
    let err = load_bytes(bytes[..100].to_vec()).unwrap_err();
    assert!(matches!(err, SegError::Checkpoint { .. }), "{err}");
    let err = load_bytes(vec![1, 2, 3]).unwrap_err();
    assert!(matches!(err, SegError::Checkpoint { .. }), "{err}");
}

#[test]
fn the_released_shape_rejects_the_small_weights_naming_a_tensor() {
    let err = RepVitSam::load(testdata().join("weights.safetensors")).unwrap_err();
    let (tensor, _) = tensor_named(err);
    assert!(tensor.starts_with("image_encoder."), "{tensor}");
}

#[test]
fn non_finite_prompts_and_empty_frames_are_errors() {
    let model = RepVitSam::load_with_config(testdata().join("weights.safetensors"), small_config())
        .unwrap();
    assert!(matches!(
        model.embed_image(&image::RgbImage::new(0, 5)),
        Err(SegError::EmptyImage { .. })
    ));
    let emb = model
        .embed_image(&image::RgbImage::from_pixel(
            40,
            30,
            image::Rgb([9, 90, 200]),
        ))
        .unwrap();
    let err = model
        .predict(&emb, &Prompt::from_box([0.0, f32::NAN, 3.0, 4.0]), true)
        .unwrap_err();
    assert!(matches!(err, SegError::NonFinite { .. }), "{err}");
    let wrong_mask = Prompt {
        mask_logits: Some(vec![0.0; 7]),
        ..Prompt::from_box([1.0, 1.0, 20.0, 20.0])
    };
    assert!(matches!(
        model.predict(&emb, &wrong_mask, true),
        Err(SegError::BufferSize { .. })
    ));
}

#[test]
fn the_segmenter_prompts_the_first_frame_with_its_box_then_follows_the_mask() {
    use nti_seg::repvit_sam::{InitialBox, RepVitSamSegmenter, TrackingPrompt};
    use nti_seg::{CoarseSegmenter, PixelBox};
    let g = golden(&testdata());
    let model = std::sync::Arc::new(
        RepVitSam::load_with_config(testdata().join("weights.safetensors"), g.config.clone())
            .unwrap(),
    );
    let first = PixelBox {
        x_min: 12,
        y_min: 30,
        x_max: 145,
        y_max: 90,
    };
    let segmenter = RepVitSamSegmenter::new(
        model.clone(),
        TrackingPrompt {
            initial: InitialBox::Fixed(first),
            margin_px: 5,
        },
    );
    assert_eq!(segmenter.next_box(), None);
    let mask = segmenter.segment(&g.frame).unwrap();
    // The first frame: the configured box, the mask of highest predicted IoU.
    let emb = model.embed_image(&g.frame).unwrap();
    let p = model
        .predict(&emb, &Prompt::from_box([12.0, 30.0, 145.0, 90.0]), true)
        .unwrap();
    assert_eq!(mask, p.masks[p.best()]);
    assert_eq!(
        u8s(&g.tensors["box.masks"]).len(),
        3 * mask.as_raw().len(),
        "the golden box case is this prompt"
    );
    // The next box: the mask's extent grown by 5 px, clamped to the frame.
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    let on: Vec<(usize, usize)> = (0..w * h)
        .filter(|&i| mask.as_raw()[i] != 0)
        .map(|i| (i % w, i / w))
        .collect();
    let x0 = on.iter().map(|p| p.0).min().unwrap() as u32;
    let x1 = on.iter().map(|p| p.0).max().unwrap() as u32;
    let y0 = on.iter().map(|p| p.1).min().unwrap() as u32;
    let y1 = on.iter().map(|p| p.1).max().unwrap() as u32;
    let want = PixelBox {
        x_min: x0.saturating_sub(5),
        y_min: y0.saturating_sub(5),
        x_max: (x1 + 5).min(w as u32 - 1),
        y_max: (y1 + 5).min(h as u32 - 1),
    };
    assert_eq!(segmenter.next_box(), Some(want));
    // The second frame is prompted with that box.
    let second = segmenter.segment(&g.frame).unwrap();
    let p2 = model
        .predict(
            &emb,
            &Prompt::from_box([
                want.x_min as f32,
                want.y_min as f32,
                want.x_max as f32,
                want.y_max as f32,
            ]),
            true,
        )
        .unwrap();
    assert_eq!(second, p2.masks[p2.best()]);
    segmenter.reset();
    assert_eq!(segmenter.next_box(), None);
}

#[test]
fn the_tracker_hands_each_found_tube_back_as_the_next_prompt() {
    use nti_seg::repvit_sam::{InitialBox, RepVitSamSegmenter, TrackingPrompt};
    use nti_seg::{CoarseSegmenter, PixelBox, TrackerConfig, TubeTracker};
    let g = golden(&testdata());
    let model = std::sync::Arc::new(RepVitSam::open(testdata()).unwrap());
    assert_eq!(model.config(), &g.config);
    let segmenter = RepVitSamSegmenter::new(
        model,
        TrackingPrompt {
            initial: InitialBox::Fixed(PixelBox {
                x_min: 12,
                y_min: 30,
                x_max: 145,
                y_max: 90,
            }),
            margin_px: 3,
        },
    );
    let tracker = TubeTracker::with_segmenter(TrackerConfig::default(), segmenter);
    let (w, h) = g.frame.dimensions();
    let grown = |b: PixelBox| PixelBox {
        x_min: b.x_min.saturating_sub(3),
        y_min: b.y_min.saturating_sub(3),
        x_max: (b.x_max + 3).min(w - 1),
        y_max: (b.y_max + 3).min(h - 1),
    };
    // Random weights: whatever the mask, the next prompt is the tracked tube's box
    // when one was found, else the box of the mask (or the old box when it is empty).
    for _ in 0..2 {
        let mask = tracker.segmenter().segment(&g.frame).unwrap();
        let after_segment = tracker.segmenter().next_box();
        tracker.segmenter().reset();
        let result = tracker.track_frame(&g.frame);
        match result {
            Ok(tube) => assert_eq!(tracker.segmenter().next_box(), Some(grown(tube.bbox))),
            Err(_) => assert_eq!(tracker.segmenter().next_box(), after_segment),
        }
        assert!(mask.width() == w && mask.height() == h);
    }
    // A tube the tracker reports through the trait moves the prompt.
    let b = PixelBox {
        x_min: 50,
        y_min: 40,
        x_max: 60,
        y_max: 70,
    };
    tracker.segmenter().observe_tube(b, w, h);
    assert_eq!(tracker.segmenter().next_box(), Some(grown(b)));
    CoarseSegmenter::reset(tracker.segmenter());
    assert_eq!(tracker.segmenter().next_box(), None);
}

#[test]
fn a_directory_checkpoint_reads_its_model_json_and_a_wrong_one_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        testdata().join("weights.safetensors"),
        dir.path().join("weights.safetensors"),
    )
    .unwrap();
    // No model.json: the file that is missing is named.
    let err = RepVitSam::open(dir.path()).unwrap_err().to_string();
    assert!(err.contains("model.json"), "{err}");
    std::fs::write(dir.path().join("model.json"), "{\"image_size\": \"big\"}").unwrap();
    let err = RepVitSam::open(dir.path()).unwrap_err().to_string();
    assert!(err.contains("not a model config"), "{err}");
}

#[test]
fn segment_file_writes_the_best_mask_and_the_logits_of_the_goldens() {
    use nti_seg::files::{segment_file, SegmentFile};
    let g = golden(&testdata());
    let dir = tempfile::tempdir().unwrap();
    let job = SegmentFile {
        checkpoint: testdata().join("weights.safetensors"),
        config: Some(testdata().join("model.json")),
        image: testdata().join("frame.png"),
        box_xyxy: [12.0, 30.0, 145.0, 90.0],
        out: dir.path().join("mask.png"),
        logits_out: Some(dir.path().join("logits.safetensors")),
        time_runs: 0,
    };
    let mut out = Vec::new();
    segment_file(&job, &mut out).unwrap();
    let text = String::from_utf8(out).unwrap();
    assert!(text.contains("mask.png: mask "), "{text}");
    let logits = candle_core::safetensors::load(
        dir.path().join("logits.safetensors"),
        &candle_core::Device::Cpu,
    )
    .unwrap();
    let want_masks = u8s(&g.tensors["box.masks"]);
    assert_eq!(u8s(&logits["masks"]), want_masks);
    let iou = f32s(&logits["iou_predictions"]);
    assert!(max_abs_diff(&iou, &f32s(&g.tensors["box.iou_predictions"])) < 1e-3);
    let best = (0..iou.len()).fold(0, |b, i| if iou[i] > iou[b] { i } else { b });
    let png = image::open(dir.path().join("mask.png")).unwrap().to_luma8();
    let n = png.as_raw().len();
    let want: Vec<u8> = want_masks[best * n..(best + 1) * n]
        .iter()
        .map(|&v| v * 255)
        .collect();
    assert_eq!(png.as_raw(), &want);
    // A truncated checkpoint: the error names the tensor cut short.
    let (header, data) = weights_parts();
    let mut bytes = assemble(&header, &data);
    bytes.truncate(bytes.len() * 2 / 3);
    let cut = dir.path().join("cut.safetensors");
    std::fs::write(&cut, bytes).unwrap();
    let err = segment_file(
        &SegmentFile {
            checkpoint: cut,
            ..job
        },
        &mut Vec::new(),
    )
    .unwrap_err();
    let (tensor, reason) = tensor_named(err);
    assert!(
        reason.contains("truncated") && !tensor.is_empty(),
        "{tensor}: {reason}"
    );
}
