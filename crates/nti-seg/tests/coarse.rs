//! The HSV segmenter on synthetic phantom-like frames (and pixel for pixel
//! against the straightforward reference implementation in `support`), and
//! the image-sequence frame source.

use image::{Rgb, RgbImage};
use nti_seg::coarse::rgb_to_hsv;
use nti_seg::{
    BinaryMask, CoarseSegmenter, FrameSource, HsvRange, HsvSegmenter, HsvSegmenterConfig,
    ImageSequence, SegError, TrackerConfig, TubeTracker,
};

mod support;
use nti_seg::reference::rgb_to_hsv as reference_rgb_to_hsv;
use support::{centre_y, phantom_frame, random_frame, reference_segment, Rng};

#[test]
fn hsv_segmenter_covers_the_coloured_line_through_highlights() {
    let (frame, truth) = phantom_frame(3);
    let mask = HsvSegmenter::default().segment(&frame).expect("mask");
    let hit = truth
        .iter()
        .filter(|&&(x, y)| mask.get(i64::from(x), i64::from(y)))
        .count();
    assert!(
        hit as f64 / truth.len() as f64 > 0.97,
        "{hit} of {}",
        truth.len()
    );
}

#[test]
fn hsv_segmenter_leaves_the_white_box_and_clutter_out() {
    let (frame, _) = phantom_frame(4);
    let mask = HsvSegmenter::default().segment(&frame).expect("mask");
    let far_from_tube = (0..480u32)
        .flat_map(|y| (0..640u32).map(move |x| (x, y)))
        .filter(|&(x, y)| {
            !(150..600).contains(&x) || (f64::from(y) - centre_y(f64::from(x))).abs() > 14.0
        })
        .filter(|&(x, y)| mask.get(i64::from(x), i64::from(y)))
        .count();
    assert!(far_from_tube < 200, "{far_from_tube} false pixels");
}

#[test]
fn tracker_follows_the_synthetic_tube_from_the_frame() {
    let (frame, _) = phantom_frame(5);
    let tube = TubeTracker::new(TrackerConfig::default())
        .track_frame(&frame)
        .expect("tube");
    // The fitted curve matches the drawn centre line.
    assert!((tube.fit.a - 0.0015).abs() < 1e-4, "{:?}", tube.fit);
    for x in [200.0, 320.0, 550.0] {
        assert!((tube.fit.evaluate(x) - centre_y(x)).abs() < 2.0, "x {x}");
    }
    assert!(tube.length_px > 450.0, "{}", tube.length_px);
}

#[test]
fn segmenter_without_highlight_acceptance_loses_the_gaps() {
    let (frame, truth) = phantom_frame(6);
    let config = HsvSegmenterConfig {
        highlight: None,
        close_radius_px: 0,
        ..HsvSegmenterConfig::default()
    };
    let mask = HsvSegmenter::new(config).segment(&frame).expect("mask");
    let hit = truth
        .iter()
        .filter(|&&(x, y)| mask.get(i64::from(x), i64::from(y)))
        .count();
    assert!((hit as f64 / truth.len() as f64) < 0.97);
}

#[test]
fn image_sequence_plays_files_in_name_order_with_time_stamps() {
    let dir = tempfile::tempdir().expect("tempdir");
    for (name, v) in [("b.png", 20u8), ("a.png", 10), ("c.jpg", 200)] {
        RgbImage::from_pixel(4, 3, Rgb([v, v, v]))
            .save(dir.path().join(name))
            .expect("save");
    }
    std::fs::write(dir.path().join("notes.txt"), "not an image").expect("write");
    let mut seq = ImageSequence::from_dir(dir.path(), 10.0).expect("sequence");
    assert_eq!(seq.len(), 3);
    let f0 = seq.next_frame().expect("ok").expect("frame");
    let f1 = seq.next_frame().expect("ok").expect("frame");
    let f2 = seq.next_frame().expect("ok").expect("frame");
    assert_eq!(
        (f0.value.get_pixel(0, 0).0[0], f1.value.get_pixel(0, 0).0[0]),
        (10, 20)
    );
    assert!((f2.time_s - 0.2).abs() < 1e-12);
    assert!(seq.next_frame().expect("ok").is_none());
}

#[test]
fn corrupt_image_in_a_sequence_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::write(
        dir.path().join("broken.png"),
        b"\x89PNG\r\n\x1a\nnot really",
    )
    .expect("write");
    let mut seq = ImageSequence::from_dir(dir.path(), 30.0).expect("sequence");
    let err = seq.next_frame().unwrap_err();
    assert!(
        matches!(err, SegError::Image { .. }) && err.to_string().contains("broken.png"),
        "{err}"
    );
}

#[test]
fn empty_folder_is_an_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    assert!(matches!(
        ImageSequence::from_dir(dir.path(), 30.0),
        Err(SegError::Source(_))
    ));
}

#[test]
fn zero_size_frame_is_an_error() {
    let frame = RgbImage::new(0, 0);
    assert!(matches!(
        HsvSegmenter::default().segment(&frame),
        Err(SegError::EmptyImage { .. })
    ));
}

#[test]
fn overlay_rejects_a_mask_of_another_size() {
    let frame = RgbImage::new(10, 10);
    let mask = nti_seg::BinaryMask::new(10, 9).expect("mask");
    let err =
        nti_seg::render_overlay(&frame, Some(&mask), None, None, &Default::default()).unwrap_err();
    assert!(matches!(err, SegError::SizeMismatch { .. }));
}

/// A config that isolates the colour decision: no morphology, and a
/// highlight reach at imageproc's distance cap (255), which makes "near the
/// line" every pixel, so the mask is `line(p) || highlight(p)`.
fn decision_only(line: HsvRange, highlight: Option<HsvRange>) -> HsvSegmenterConfig {
    HsvSegmenterConfig {
        line,
        highlight,
        highlight_reach_px: 255,
        open_radius_px: 0,
        close_radius_px: 0,
        grow_px: 0,
    }
}

fn decided_like_rgb_to_hsv(cfg: &HsvSegmenterConfig, frame: &RgbImage) -> Option<(u32, u32)> {
    let mask = HsvSegmenter::new(cfg.clone()).segment(frame).expect("mask");
    frame.enumerate_pixels().find_map(|(x, y, p)| {
        let (h, s, v) = reference_rgb_to_hsv(p.0);
        let expected =
            cfg.line.contains(h, s, v) || cfg.highlight.is_some_and(|r| r.contains(h, s, v));
        (mask.get(i64::from(x), i64::from(y)) != expected).then_some((x, y))
    })
}

#[test]
fn rgb_to_hsv_gives_the_bits_of_the_original_conversion_for_every_colour() {
    let bits = |(h, s, v): (f32, f32, f32)| (h.to_bits(), s.to_bits(), v.to_bits());
    for r in 0..=255u8 {
        for g in 0..=255u8 {
            for b in 0..=255u8 {
                let rgb = [r, g, b];
                assert_eq!(
                    bits(rgb_to_hsv(rgb)),
                    bits(reference_rgb_to_hsv(rgb)),
                    "{rgb:?}"
                );
            }
        }
    }
}

#[test]
fn every_one_of_the_2_pow_24_colours_is_decided_as_rgb_to_hsv_decides_it() {
    let defaults = HsvSegmenterConfig::default();
    let cfg = decision_only(defaults.line, defaults.highlight);
    // One 256x256 frame per red value: (x, y) = (green, blue).
    for r in 0..=255u8 {
        let frame = RgbImage::from_fn(256, 256, |g, b| Rgb([r, g as u8, b as u8]));
        assert_eq!(decided_like_rgb_to_hsv(&cfg, &frame), None, "red {r}");
    }
}

/// The first pixel where two masks of one size differ.
fn first_difference(a: &BinaryMask, b: &BinaryMask) -> Option<(u32, u32)> {
    let w = a.width();
    a.as_raw()
        .iter()
        .zip(b.as_raw())
        .position(|(x, y)| x != y)
        .map(|i| (i as u32 % w, i as u32 / w))
}

fn random_range(rng: &mut Rng) -> HsvRange {
    fn unit(rng: &mut Rng, scale: u32) -> f32 {
        rng.below(scale * 100 + 1) as f32 / 100.0
    }
    let (mut s0, mut s1) = (unit(rng, 1), unit(rng, 1));
    let (mut v0, mut v1) = (unit(rng, 1), unit(rng, 1));
    if s0 > s1 {
        std::mem::swap(&mut s0, &mut s1);
    }
    if v0 > v1 {
        std::mem::swap(&mut v0, &mut v1);
    }
    // Hue bounds at round and odd values, at the ends of the sextants the
    // segmenter decides whole, wrapping or not, sometimes all hues.
    let (h0, h1) = match rng.below(5) {
        0 => (0.0, 360.0),
        1 => (rng.below(361) as f32, rng.below(361) as f32),
        2 => ((60 * rng.below(7)) as f32, (60 * rng.below(7)) as f32),
        _ => (unit(rng, 360), unit(rng, 360)),
    };
    HsvRange {
        hue_min_deg: h0,
        hue_max_deg: h1,
        sat_min: s0,
        sat_max: s1,
        val_min: v0,
        val_max: v1,
    }
}

#[test]
fn random_ranges_are_decided_as_rgb_to_hsv_decides_them() {
    let mut rng = Rng(0xc0_10_55);
    for case in 0..40 {
        let line = random_range(&mut rng);
        let highlight = (case % 3 != 0).then(|| random_range(&mut rng));
        let cfg = decision_only(line, highlight);
        let frame = random_frame(256, 256, rng.next());
        assert_eq!(decided_like_rgb_to_hsv(&cfg, &frame), None, "{cfg:?}");
    }
}

/// Configurations that exercise each stage alone and together.
fn variant_configs() -> Vec<HsvSegmenterConfig> {
    let d = HsvSegmenterConfig::default();
    vec![
        d.clone(),
        HsvSegmenterConfig {
            highlight: None,
            ..d.clone()
        },
        HsvSegmenterConfig {
            open_radius_px: 0,
            close_radius_px: 0,
            grow_px: 0,
            ..d.clone()
        },
        HsvSegmenterConfig {
            open_radius_px: 2,
            close_radius_px: 7,
            grow_px: 1,
            highlight_reach_px: 1,
            ..d.clone()
        },
        HsvSegmenterConfig {
            open_radius_px: 3,
            close_radius_px: 0,
            highlight_reach_px: 0,
            ..d
        },
    ]
}

#[test]
fn segmenter_equals_the_reference_on_phantom_frames() {
    for seed in 1..=4 {
        let (frame, _) = phantom_frame(seed);
        for cfg in variant_configs() {
            let fast = HsvSegmenter::new(cfg.clone())
                .segment(&frame)
                .expect("mask");
            let reference = reference_segment(&cfg, &frame);
            let at = first_difference(&fast, &reference);
            assert_eq!(at, None, "seed {seed}, {cfg:?}");
        }
    }
}

#[test]
fn segmenter_equals_the_reference_on_random_frames_of_every_shape() {
    let mut rng = Rng(0xf4a3e);
    // Tiny frames hit imageproc's distance cap (a radius >= width + height).
    let sizes = [
        (1, 1),
        (2, 3),
        (5, 1),
        (7, 9),
        (63, 40),
        (64, 64),
        (65, 30),
        (200, 150),
    ];
    for (i, &(w, h)) in sizes.iter().enumerate() {
        for cfg in variant_configs() {
            let frame = random_frame(w, h, rng.next());
            let fast = HsvSegmenter::new(cfg.clone())
                .segment(&frame)
                .expect("mask");
            let reference = reference_segment(&cfg, &frame);
            let at = first_difference(&fast, &reference);
            assert_eq!(at, None, "size {i} {w}x{h}, {cfg:?}");
        }
    }
}

#[test]
fn segment_into_a_reused_buffer_equals_segment() {
    let segmenter = HsvSegmenter::default();
    let mut out = BinaryMask::new(3, 3).expect("mask");
    let mut rng = Rng(77);
    let frames = [
        phantom_frame(1).0,
        random_frame(65, 30, rng.next()),
        phantom_frame(2).0,
        random_frame(1, 1, rng.next()),
        phantom_frame(3).0,
    ];
    for (i, frame) in frames.iter().enumerate() {
        segmenter.segment_into(frame, &mut out).expect("mask");
        assert_eq!(
            first_difference(&out, &segmenter.segment(frame).expect("mask")),
            None,
            "frame {i}"
        );
        assert_eq!((out.width(), out.height()), frame.dimensions());
    }
    let empty = RgbImage::new(0, 4);
    assert!(matches!(
        segmenter.segment_into(&empty, &mut out),
        Err(SegError::EmptyImage { .. })
    ));
}

#[test]
fn track_frame_with_equals_segment_then_track_mask_staged_frame_after_frame() {
    let reused = TubeTracker::new(TrackerConfig::default());
    let mut rng = Rng(78);
    let frames = [
        phantom_frame(5).0,
        phantom_frame(6).0,
        random_frame(200, 150, rng.next()),
        RgbImage::from_pixel(640, 480, Rgb([20, 20, 20])),
        phantom_frame(7).0,
        RgbImage::new(0, 0),
        phantom_frame(5).0,
    ];
    for (i, frame) in frames.iter().enumerate() {
        let fresh = TubeTracker::new(TrackerConfig::default());
        let (stages, expected) = match fresh.segmenter().segment(frame) {
            Ok(mask) => {
                let (stages, result) = fresh.track_mask_staged(&mask);
                (Some(stages), result)
            }
            Err(e) => (None, Err(e)),
        };
        reused.track_frame_with(frame, |got_stages, got| {
            assert_eq!(format!("{got:?}"), format!("{expected:?}"), "frame {i}");
            match &stages {
                Some(s) => {
                    assert_eq!(first_difference(&got_stages.cleaned, &s.cleaned), None);
                    assert_eq!(first_difference(&got_stages.skeleton, &s.skeleton), None);
                    assert_eq!(got_stages.selected, s.selected, "frame {i}");
                }
                None => assert_eq!(got_stages.cleaned.count(), 0, "frame {i}"),
            }
        });
        let plain = reused.track_frame(frame);
        assert_eq!(format!("{plain:?}"), format!("{expected:?}"), "frame {i}");
    }
}

#[test]
fn a_reused_segmenter_equals_the_reference_frame_after_frame() {
    // The segmenter keeps its bit images between frames and overwrites
    // them without clearing: frames of one size in a row (content changing
    // from dense to empty and back), then other sizes, widths around the
    // 64-bit words and tiny frames, under every configuration.
    let mut rng = Rng(79);
    let mut frames = vec![
        phantom_frame(8).0,
        RgbImage::from_pixel(640, 480, Rgb([30, 60, 220])),
        RgbImage::from_pixel(640, 480, Rgb([20, 20, 20])),
        phantom_frame(9).0,
    ];
    for &(w, h) in &[
        (1, 1),
        (1, 7),
        (7, 1),
        (63, 5),
        (63, 5),
        (64, 9),
        (65, 9),
        (127, 3),
        (129, 40),
        (129, 40),
        (300, 2),
        (2, 300),
    ] {
        frames.push(random_frame(w, h, rng.next()));
    }
    frames.push(phantom_frame(8).0);
    for cfg in variant_configs() {
        let segmenter = HsvSegmenter::new(cfg.clone());
        let mut out = BinaryMask::new(1, 1).expect("mask");
        for (i, frame) in frames.iter().enumerate() {
            let reference = reference_segment(&cfg, frame);
            segmenter.segment_into(frame, &mut out).expect("mask");
            assert_eq!(
                first_difference(&out, &reference),
                None,
                "frame {i}, {cfg:?}"
            );
            let fresh = segmenter.segment(frame).expect("mask");
            assert_eq!(
                first_difference(&fresh, &reference),
                None,
                "frame {i}, {cfg:?}"
            );
        }
    }
}
