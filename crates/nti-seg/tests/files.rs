//! `track_file` (the `track_tube` example): the same tube and stage images as the
//! tracker gives directly, and its errors.

use nti_seg::files::{track_file, tube_line, TrackFile};
use nti_seg::source::FrameLimits;
use nti_seg::{BinaryMask, SegError, SegmenterSpec, TrackerConfig, TubeTracker};

/// A 7-px-thick parabola y = 0.004 (x - 80)^2 + 20 and a speck on a 160x100 mask.
fn tube_mask() -> BinaryMask {
    BinaryMask::from_fn(160, 100, |x, y| {
        let yc = 0.004 * (x as f64 - 80.0).powi(2) + 20.0;
        ((10..150).contains(&x) && (y as f64 - yc).abs() <= 3.0) || (x == 5 && y == 90)
    })
    .unwrap()
}

fn job(input: std::path::PathBuf) -> TrackFile {
    TrackFile {
        input,
        is_mask: true,
        min_area_px: None,
        limits: FrameLimits::DEFAULT,
        dump: None,
        segmenter: SegmenterSpec::Hsv,
        prompt_box: None,
        json: false,
    }
}

#[test]
fn a_mask_file_gives_the_trackers_tube_line_and_stage_images() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("mask.png");
    let mask = tube_mask();
    mask.to_gray().save(&input).unwrap();
    let dump = dir.path().join("dump");
    let mut out = Vec::new();
    let tube = track_file(
        &TrackFile {
            dump: Some(dump.clone()),
            ..job(input.clone())
        },
        &mut out,
    )
    .unwrap();
    let (stages, direct) = TubeTracker::new(TrackerConfig::default()).track_mask_staged(&mask);
    let direct = direct.unwrap();
    assert_eq!(tube, direct);
    assert_eq!(String::from_utf8(out).unwrap(), tube_line(&direct) + "\n");
    let read = |name: &str| image::open(dump.join(name)).unwrap().to_luma8();
    assert_eq!(read("coarse.png"), mask.to_gray());
    assert_eq!(read("cleaned.png"), stages.cleaned.to_gray());
    assert_eq!(read("skeleton.png"), stages.skeleton.to_gray());
    assert_eq!(read("selected.png"), stages.selected.unwrap().to_gray());
    assert!(dump.join("overlay.png").exists());
    // --json prints the observation itself.
    let mut out = Vec::new();
    track_file(
        &TrackFile {
            json: true,
            ..job(input)
        },
        &mut out,
    )
    .unwrap();
    let want = serde_json::to_string_pretty(&direct).unwrap() + "\n";
    assert_eq!(String::from_utf8(out).unwrap(), want);
}

#[test]
fn a_frame_without_tube_colour_and_an_oversized_file_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("grey.png");
    image::RgbImage::from_pixel(64, 48, image::Rgb([90, 90, 90]))
        .save(&input)
        .unwrap();
    let err = track_file(
        &TrackFile {
            is_mask: false,
            ..job(input.clone())
        },
        &mut Vec::new(),
    )
    .unwrap_err();
    assert!(matches!(err, SegError::NothingSegmented { .. }), "{err}");
    let err = track_file(
        &TrackFile {
            limits: FrameLimits {
                max_width_px: 32,
                max_height_px: 32,
                ..FrameLimits::DEFAULT
            },
            ..job(input)
        },
        &mut Vec::new(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("64"), "{err}");
}
