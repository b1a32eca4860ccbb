//! The HSV segmenter on synthetic phantom-like frames, and the image-sequence
//! frame source.

use image::{Rgb, RgbImage};
use nti_seg::{
    CoarseSegmenter, FrameSource, HsvSegmenter, HsvSegmenterConfig, ImageSequence, SegError,
    TrackerConfig, TubeTracker,
};

/// Tiny deterministic generator (xorshift) for clutter and noise.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: u32) -> u32 {
        (self.next() % u64::from(n)) as u32
    }
}

/// Centre line of the synthetic tube: y = 0.0015 (x - 320)^2 + 120 for x in [150, 600].
fn centre_y(x: f64) -> f64 {
    0.0015 * (x - 320.0).powi(2) + 120.0
}

/// A 640x480 frame: cluttered background (random rectangles, some white,
/// some reddish, some cyan-green), a white occluding box, and a transparent
/// tube (a faint blend with the background) carrying a blue line 4 px wide,
/// broken by specular highlights, plus noise. Returns the frame and the
/// ground-truth line pixels.
fn phantom_frame(seed: u64) -> (RgbImage, Vec<(u32, u32)>) {
    let (w, h) = (640u32, 480u32);
    let mut rng = Rng(seed);
    let mut img = RgbImage::from_pixel(w, h, Rgb([90, 80, 70]));
    for _ in 0..40 {
        let (x0, y0) = (rng.below(w), rng.below(h));
        let (bw, bh) = (10 + rng.below(80), 10 + rng.below(80));
        let colour = match rng.below(4) {
            0 => [235, 235, 235],
            1 => [170, 60, 50],
            2 => [60, 160, 120],
            _ => [120, 110, 40],
        };
        for y in y0..(y0 + bh).min(h) {
            for x in x0..(x0 + bw).min(w) {
                img.put_pixel(x, y, Rgb(colour));
            }
        }
    }
    // The white occluding box, bottom left.
    for y in 300..470 {
        for x in 20..260 {
            img.put_pixel(x, y, Rgb([245, 245, 245]));
        }
    }
    let mut truth = Vec::new();
    for y in 0..h {
        for x in 150..600 {
            let d = (f64::from(y) - centre_y(f64::from(x))).abs();
            let p = img.get_pixel_mut(x, y);
            if d <= 8.0 {
                // Transparent PVC: 85 % background shows through.
                for (c, t) in p.0.iter_mut().zip([200u8, 220, 210]) {
                    *c = (f64::from(*c) * 0.85 + f64::from(t) * 0.15) as u8;
                }
            }
            if d <= 2.0 {
                truth.push((x, y));
                // Highlights every 60 px break the line for 6 px.
                if x % 60 < 6 {
                    p.0 = [250, 252, 255];
                } else {
                    p.0 = [30, 70, 200];
                }
            }
        }
    }
    for p in img.pixels_mut() {
        for c in p.0.iter_mut() {
            let n = rng.below(13) as i32 - 6;
            *c = (i32::from(*c) + n).clamp(0, 255) as u8;
        }
    }
    (img, truth)
}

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
