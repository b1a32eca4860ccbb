//! Post-processing stages on the 640×480 tube mask of
//! `testdata/seg/masks/bench_tube_640x480.png` (the mask
//! `scripts/seg_bench.py` times with scikit-image/SciPy/NumPy).
//! Run on one core: `taskset -c 1 cargo bench -p nti-seg --bench postprocess`,
//! then `taskset -c 1 /work/venvs/seg/bin/python scripts/seg_bench.py
//! --criterion $CARGO_TARGET_DIR/criterion` prints both side by side
//! (criterion medians).
//!
//! Stages 1–4 time the one-shot functions (each allocates its image-sized
//! outputs); `3b` and `whole_postprocessing` reuse buffers across frames, as
//! a [`TubeTracker`] does.

use criterion::{criterion_group, criterion_main, Criterion};
use nti_seg::{
    analyze_skeleton, label_components, skeletonize, AnalysisConfig, BinaryMask, Connectivity,
    QuadraticFit, Skeletonizer, TrackerConfig, TubeTracker,
};
use std::hint::black_box;
use std::time::Duration;

const MASK: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../testdata/seg/masks/bench_tube_640x480.png"
);

fn stages(c: &mut Criterion) {
    let gray = match image::open(MASK) {
        Ok(img) => img.to_luma8(),
        Err(e) => {
            eprintln!("cannot read {MASK}: {e}");
            return;
        }
    };
    let Ok(mask) = BinaryMask::from_gray(&gray) else {
        eprintln!("{MASK} is empty");
        return;
    };
    let config = TrackerConfig::default();
    let tracker = TubeTracker::new(config.clone());
    let labels = label_components(&mask, Connectivity::Four);
    let cleaned = labels.mask_without_small(config.max_small_area_px);
    let skeleton = skeletonize(&cleaned);
    let Ok(tube) = tracker.track_mask(&mask) else {
        eprintln!("no tube in {MASK}");
        return;
    };

    let mut g = c.benchmark_group("postprocess_640x480");
    g.bench_function("1_label_4conn", |b| {
        b.iter(|| label_components(black_box(&mask), Connectivity::Four))
    });
    g.bench_function("2_remove_small", |b| {
        b.iter(|| black_box(&labels).mask_without_small(config.max_small_area_px))
    });
    g.bench_function("3_skeletonize", |b| {
        b.iter(|| skeletonize(black_box(&cleaned)))
    });
    let mut thinning = Skeletonizer::new();
    let Ok(mut out) = BinaryMask::new(1, 1) else {
        return;
    };
    g.bench_function("3b_skeletonize_reusing_buffers", |b| {
        b.iter(|| thinning.skeletonize_into(black_box(&cleaned), &mut out))
    });
    g.bench_function("4_analyze_all_components", |b| {
        b.iter(|| {
            labels
                .components()
                .iter()
                .filter(|c| c.area_px > config.max_small_area_px)
                .filter_map(|c| {
                    analyze_skeleton(&labels, &skeleton, c.label, &AnalysisConfig::default()).ok()
                })
                .count()
        })
    });
    g.bench_function("5_fit_and_curvature", |b| {
        b.iter(|| {
            let fit = QuadraticFit::from_path(black_box(&tube.path)).ok()?;
            Some(
                tube.path
                    .iter()
                    .map(|&p| fit.curvature_at(fit.parameter_of(p)))
                    .sum::<f64>(),
            )
        })
    });
    g.bench_function("whole_postprocessing", |b| {
        b.iter(|| tracker.track_mask(black_box(&mask)).is_ok())
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .sample_size(40)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    targets = stages
}
criterion_main!(benches);
