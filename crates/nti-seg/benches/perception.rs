//! The coarse segmenter and the whole perception step (coarse mask, then the
//! five post-processing steps with their stage images, as
//! `nti::perception::Perception::perceive` runs them) on the synthetic
//! 640×480 phantom frame of `tests/support` (clutter, a white box, a
//! transparent tube with a blue line cut by highlights, noise).
//!
//! `taskset -c 1 cargo bench -p nti-seg --bench perception`
//!
//! The `reference_*` rows time the straightforward implementation,
//! `nti_seg::reference` (floating-point HSV per pixel, imageproc's
//! distance-transform morphology), stage by stage, beside the fast
//! [`HsvSegmenter`], so that one run gives before and after.

use criterion::{criterion_group, criterion_main, Criterion};
use image::GrayImage;
use imageproc::distance_transform::Norm;
use imageproc::morphology::{close_mut, dilate, open_mut};
use nti_seg::reference::rgb_to_hsv;
use nti_seg::{CoarseSegmenter, HsvSegmenter, HsvSegmenterConfig, TrackerConfig, TubeTracker};
use std::hint::black_box;
use std::time::Duration;

#[path = "../tests/support/mod.rs"]
mod support;

fn perception(c: &mut Criterion) {
    let (frame, _) = support::phantom_frame(5);
    let cfg = HsvSegmenterConfig::default();
    let segmenter = HsvSegmenter::new(cfg.clone());
    let tracker = TubeTracker::new(TrackerConfig::default());
    let Ok(coarse) = segmenter.segment(&frame) else {
        eprintln!("the phantom frame cannot be segmented");
        return;
    };
    let (w, h) = frame.dimensions();

    // The reference's intermediate images, to time each of its stages alone.
    let mut line = GrayImage::new(w, h);
    let mut bright = GrayImage::new(w, h);
    for ((p, l), b) in frame.pixels().zip(line.iter_mut()).zip(bright.iter_mut()) {
        let (hue, s, v) = rgb_to_hsv(p.0);
        if cfg.line.contains(hue, s, v) {
            *l = 255;
        } else if cfg.highlight.is_some_and(|r| r.contains(hue, s, v)) {
            *b = 255;
        }
    }
    let raw_line = line.clone();
    open_mut(&mut line, Norm::LInf, cfg.open_radius_px);
    let opened = line.clone();
    let mut joined = line.clone();
    let near = dilate(&line, Norm::LInf, cfg.highlight_reach_px);
    for ((m, n), b) in joined.iter_mut().zip(near.iter()).zip(bright.iter()) {
        if *n != 0 && *b != 0 {
            *m = 255;
        }
    }
    let mut closed = joined.clone();
    close_mut(&mut closed, Norm::LInf, cfg.close_radius_px);

    let mut g = c.benchmark_group("perception_640x480");
    g.bench_function("reference_1_hsv_threshold", |b| {
        b.iter(|| {
            let mut line = GrayImage::new(w, h);
            let mut bright = GrayImage::new(w, h);
            for ((p, l), b) in black_box(&frame)
                .pixels()
                .zip(line.iter_mut())
                .zip(bright.iter_mut())
            {
                let (hue, s, v) = rgb_to_hsv(p.0);
                if cfg.line.contains(hue, s, v) {
                    *l = 255;
                } else if cfg.highlight.is_some_and(|r| r.contains(hue, s, v)) {
                    *b = 255;
                }
            }
            (line, bright)
        })
    });
    g.bench_function("reference_2_open_r1", |b| {
        b.iter(|| {
            let mut img = raw_line.clone();
            open_mut(&mut img, Norm::LInf, cfg.open_radius_px);
            img
        })
    });
    g.bench_function("reference_3_highlights_near_line_r6", |b| {
        b.iter(|| {
            let mut mask = opened.clone();
            let near = dilate(&opened, Norm::LInf, cfg.highlight_reach_px);
            for ((m, n), b) in mask.iter_mut().zip(near.iter()).zip(bright.iter()) {
                if *n != 0 && *b != 0 {
                    *m = 255;
                }
            }
            mask
        })
    });
    g.bench_function("reference_4_close_r4", |b| {
        b.iter(|| {
            let mut img = joined.clone();
            close_mut(&mut img, Norm::LInf, cfg.close_radius_px);
            img
        })
    });
    g.bench_function("reference_5_grow_r2", |b| {
        b.iter(|| dilate(black_box(&closed), Norm::LInf, cfg.grow_px))
    });
    g.bench_function("reference_coarse_total", |b| {
        b.iter(|| support::reference_segment(&cfg, black_box(&frame)))
    });
    g.bench_function("coarse", |b| {
        b.iter(|| segmenter.segment(black_box(&frame)))
    });
    g.bench_function("postprocess_staged", |b| {
        b.iter(|| tracker.track_mask_staged(black_box(&coarse)).1.is_ok())
    });
    g.bench_function("postprocess", |b| {
        b.iter(|| tracker.track_mask(black_box(&coarse)).is_ok())
    });
    g.bench_function("reference_perception_total", |b| {
        b.iter(|| {
            let mask = support::reference_segment(&cfg, black_box(&frame));
            tracker.track_mask_staged(&mask).1.is_ok()
        })
    });
    // What `nti::perception::Perception::perceive` runs (buffers kept).
    g.bench_function("perception_total", |b| {
        b.iter(|| {
            tracker.track_frame_with(black_box(&frame), |stages, result| {
                (stages.cleaned.width(), result.is_ok())
            })
        })
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .sample_size(30)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(2));
    targets = perception
}
criterion_main!(benches);
