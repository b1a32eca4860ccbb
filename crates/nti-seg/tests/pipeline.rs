//! Behaviour of the analysis, the tracker and bad inputs.

use nti_seg::{
    analyze_skeleton, curvature_at, fit_quadratic, label_components, remove_small_components,
    skeletonize, AnalysisConfig, BinaryMask, Connectivity, FitAxis, QuadraticFit, Rejection,
    SegError, TrackerConfig, TubeTracker,
};

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../testdata/seg");

fn golden_mask(name: &str) -> BinaryMask {
    let img = image::open(format!("{ROOT}/masks/{name}.png"))
        .expect("png")
        .to_luma8();
    BinaryMask::from_gray(&img).expect("mask")
}

/// Analyses the largest component of `mask`.
fn analyse_largest(mask: &BinaryMask) -> nti_seg::SkeletonAnalysis {
    let labels = label_components(mask, Connectivity::Four);
    let skeleton = skeletonize(mask);
    let largest = labels
        .components()
        .iter()
        .max_by_key(|c| c.area_px)
        .expect("a component");
    analyze_skeleton(
        &labels,
        &skeleton,
        largest.label,
        &AnalysisConfig::default(),
    )
    .expect("ok")
}

/// A band of half-width `r` around `y = a (x - x0)^2 + y0` for x in [x_lo, x_hi].
fn parabola_band(
    (w, h): (u32, u32),
    (a, x0, y0, r): (f64, f64, f64, f64),
    xs: std::ops::RangeInclusive<u32>,
) -> BinaryMask {
    BinaryMask::from_fn(w, h, |x, y| {
        let yc = a * (x as f64 - x0).powi(2) + y0;
        xs.contains(&x) && (y as f64 - yc).abs() <= r
    })
    .expect("mask")
}

#[test]
fn t_junction_has_three_ends_one_junction_three_branches() {
    let a = analyse_largest(&golden_mask("t_junction"));
    assert_eq!((a.ends.len(), a.junctions, a.branches), (3, 1, 3), "{a:?}");
}

#[test]
fn x_junction_has_four_ends_and_one_junction() {
    let a = analyse_largest(&golden_mask("x_junction"));
    assert_eq!(a.ends.len(), 4, "{:?}", a.ends);
    assert_eq!(a.junctions, 1);
}

#[test]
fn ring_has_no_end_and_no_junction() {
    let a = analyse_largest(&golden_mask("ring"));
    assert_eq!((a.ends.len(), a.junctions, a.branches), (0, 0, 1));
}

#[test]
fn straight_diagonal_length_counts_root_two_per_step() {
    // A 1-px diagonal from (2, 2) to (21, 21): 19 diagonal steps.
    let mask = BinaryMask::from_fn(24, 24, |x, y| x == y && (2..22).contains(&x)).expect("mask");
    let labels = label_components(&mask, Connectivity::Eight);
    let a =
        analyze_skeleton(&labels, &skeletonize(&mask), 1, &AnalysisConfig::default()).expect("ok");
    assert_eq!(a.ends.len(), 2);
    assert!(
        (a.length_px - 19.0 * std::f64::consts::SQRT_2).abs() < 1e-12,
        "{}",
        a.length_px
    );
}

#[test]
fn width_of_an_odd_band_is_its_thickness() {
    // Rows 10..=18 (9 px) by columns 5..=94.
    let mask = BinaryMask::from_fn(100, 30, |x, y| {
        (5..95).contains(&x) && (10..19).contains(&y)
    })
    .expect("mask");
    let a = analyse_largest(&mask);
    // End forks of the thinning lower the mean distance slightly.
    assert!((a.width_px - 9.0).abs() < 0.5, "{}", a.width_px);
}

#[test]
fn spurs_shorter_than_the_width_are_pruned_from_the_curved_tube() {
    let a = analyse_largest(&golden_mask("curved_tube_spurs"));
    assert!(a.pruned_spurs >= 1, "{a:?}");
    assert_eq!(a.junctions, 0, "{:?}", a.ends);
    assert_eq!(a.ends.len(), 2);
}

#[test]
fn tracker_picks_the_tube_over_a_distractor_blob_with_larger_mean_x() {
    // Tube on the left, a big round blob further right.
    let tube = parabola_band((300, 200), (0.004, 100.0, 60.0, 4.0), 20..=180);
    let mask = BinaryMask::from_fn(300, 200, |x, y| {
        tube.get(x as i64, y as i64)
            || (x as f64 - 250.0).powi(2) + (y as f64 - 120.0).powi(2) < 900.0
    })
    .expect("mask");
    let tracker = TubeTracker::new(TrackerConfig::default());
    let obs = tracker.track_mask(&mask).expect("tube found");
    assert!(obs.bbox.x_max <= 180, "{:?}", obs.bbox);
    let blob = obs
        .candidates
        .iter()
        .find(|c| c.mean_x_px > 200.0)
        .expect("blob reported");
    assert!(!blob.rejections.is_empty());
}

#[test]
fn tracker_prefers_the_tube_with_the_larger_mean_x_when_two_pass() {
    let mask = BinaryMask::from_fn(400, 120, |x, y| {
        let band = |x0: u32| (x0..x0 + 150).contains(&x) && (50..57).contains(&y);
        band(10) || band(220)
    })
    .expect("mask");
    let obs = TubeTracker::new(TrackerConfig::default())
        .track_mask(&mask)
        .expect("tube");
    assert!(obs.bbox.x_min >= 220);
}

#[test]
fn fit_of_a_parabolic_tube_recovers_its_coefficients() {
    let mask = parabola_band((200, 120), (0.005, 100.0, 20.0, 3.0), 10..=190);
    let obs = TubeTracker::new(TrackerConfig::default())
        .track_mask(&mask)
        .expect("tube");
    assert_eq!(obs.fit.axis, FitAxis::YOfX);
    assert!((obs.fit.a - 0.005).abs() < 2e-4, "{:?}", obs.fit);
    // Vertex at x = 100: b = -2 a x0.
    assert!((obs.fit.b + 1.0).abs() < 0.05, "{:?}", obs.fit);
}

#[test]
fn taller_than_wide_tube_is_fitted_as_x_of_y() {
    let mask = BinaryMask::from_fn(120, 200, |x, y| {
        let xc = 0.004 * (y as f64 - 100.0).powi(2) + 30.0;
        (10..190).contains(&y) && (x as f64 - xc).abs() <= 3.0
    })
    .expect("mask");
    let obs = TubeTracker::new(TrackerConfig::default())
        .track_mask(&mask)
        .expect("tube");
    assert_eq!(obs.fit.axis, FitAxis::XOfY);
    assert!((obs.fit.a - 0.004).abs() < 2e-4, "{:?}", obs.fit);
}

#[test]
fn curvature_of_an_exact_parabola_equals_the_analytic_value() {
    // y = a x^2 + b x + c sampled exactly; the vertex curvature is 2|a| and
    // at x the closed form is 2|a| / (1 + (2ax + b)^2)^(3/2).
    let (a, b, c) = (0.02, -0.8, 3.0);
    let t: Vec<f64> = (0..50).map(f64::from).collect();
    let v: Vec<f64> = t.iter().map(|x| a * x * x + b * x + c).collect();
    let [fa, fb, _] = fit_quadratic(&t, &v).expect("fit");
    let vertex = -b / (2.0 * a);
    assert!((curvature_at(fa, fb, vertex) - 2.0 * a).abs() < 1e-12);
    for x in [0.0, 7.5, 33.0] {
        let slope: f64 = 2.0 * a * x + b;
        let expected = 2.0 * a / (1.0 + slope * slope).powf(1.5);
        assert!((curvature_at(fa, fb, x) - expected).abs() < 1e-12);
    }
}

#[test]
fn curvature_score_of_a_straight_tube_is_one_and_drops_when_it_bends() {
    let tracker = TubeTracker::new(TrackerConfig::default());
    let straight = BinaryMask::from_fn(200, 60, |x, y| {
        (10..190).contains(&x) && (27..34).contains(&y)
    })
    .expect("mask");
    let bent = parabola_band((200, 140), (0.01, 100.0, 20.0, 3.0), 20..=180);
    let s0 = tracker.track_mask(&straight).expect("tube").curvature_score;
    let obs = tracker.track_mask(&bent).expect("tube");
    let s1 = obs.curvature_score;
    assert!(s0 > 0.9999, "{s0}");
    // The analytic curvature of y = 0.01 (x - 100)^2 at the same path points.
    let mean_kappa: f64 = obs
        .path
        .iter()
        .map(|&(x, _)| 0.02 / (1.0 + (0.02 * (x as f64 - 100.0)).powi(2)).powf(1.5))
        .sum::<f64>()
        / obs.path.len() as f64;
    let expected = 1.0 / (1.0 + mean_kappa);
    assert!((s1 - expected).abs() < 1e-3, "{s1} vs analytic {expected}");
    assert!(s1 < s0);
}

#[test]
fn scale_converts_lengths_to_mm_and_curvature_to_per_mm() {
    let mask = parabola_band((200, 120), (0.005, 100.0, 20.0, 3.0), 10..=190);
    let px = TubeTracker::new(TrackerConfig::default())
        .track_mask(&mask)
        .expect("tube");
    let cfg = TrackerConfig {
        mm_per_px: Some(0.5),
        ..TrackerConfig::default()
    };
    let mm = TubeTracker::new(cfg).track_mask(&mask).expect("tube");
    assert_eq!(mm.length_mm, Some(px.length_px * 0.5));
    assert!((mm.mean_curvature - px.mean_curvature * 2.0).abs() < 1e-12);
}

#[test]
fn no_tube_error_lists_every_candidate_and_its_reasons() {
    // A square blob and a short bar: both rejected.
    let mask = BinaryMask::from_fn(200, 100, |x, y| {
        ((10..50).contains(&x) && (10..50).contains(&y))
            || ((100..120).contains(&x) && (70..75).contains(&y))
    })
    .expect("mask");
    let err = TubeTracker::new(TrackerConfig::default())
        .track_mask(&mask)
        .unwrap_err();
    let SegError::NoTube { candidates } = &err else {
        panic!("expected NoTube, got {err}");
    };
    assert_eq!(candidates.len(), 2);
    assert!(candidates.iter().all(|c| !c.rejections.is_empty()));
    assert!(candidates[1]
        .rejections
        .iter()
        .any(|r| matches!(r, Rejection::TooShort { .. })));
    let text = err.to_string();
    assert!(
        text.contains("component 1") && text.contains("component 2"),
        "{text}"
    );
}

#[test]
fn all_zero_mask_is_an_empty_mask_error() {
    let mask = BinaryMask::new(30, 20).expect("mask");
    let err = TubeTracker::new(TrackerConfig::default())
        .track_mask(&mask)
        .unwrap_err();
    assert!(
        matches!(
            err,
            SegError::EmptyMask {
                width: 30,
                height: 20
            }
        ),
        "{err}"
    );
}

#[test]
fn all_one_mask_is_rejected_as_unbounded_not_a_panic() {
    let mask = BinaryMask::from_fn(64, 48, |_, _| true).expect("mask");
    let err = TubeTracker::new(TrackerConfig::default())
        .track_mask(&mask)
        .unwrap_err();
    let SegError::NoTube { candidates } = err else {
        panic!("expected NoTube");
    };
    assert!(candidates[0]
        .rejections
        .iter()
        .any(|r| matches!(r, Rejection::TooWide { .. })));
}

#[test]
fn one_by_one_image_and_one_pixel_mask_are_errors() {
    let tracker = TubeTracker::new(TrackerConfig {
        max_small_area_px: 0,
        ..TrackerConfig::default()
    });
    let single = BinaryMask::from_fn(1, 1, |_, _| true).expect("mask");
    assert!(matches!(
        tracker.track_mask(&single),
        Err(SegError::NoTube { .. })
    ));
    let dot = BinaryMask::from_fn(9, 9, |x, y| x == 4 && y == 4).expect("mask");
    assert!(matches!(
        tracker.track_mask(&dot),
        Err(SegError::NoTube { .. })
    ));
    // With removal on, the lone pixel is removed and the error says so.
    let err = TubeTracker::new(TrackerConfig::default())
        .track_mask(&dot)
        .unwrap_err();
    assert!(err.to_string().contains("removed as too small"), "{err}");
}

#[test]
fn zero_size_and_mismatched_buffers_are_errors() {
    assert!(matches!(
        BinaryMask::new(0, 5),
        Err(SegError::EmptyImage { .. })
    ));
    assert!(matches!(
        BinaryMask::from_raw(4, 4, vec![0; 15]),
        Err(SegError::BufferSize {
            expected: 16,
            actual: 15
        })
    ));
}

#[test]
fn skeleton_of_another_size_is_a_size_mismatch() {
    let mask = BinaryMask::from_fn(10, 10, |x, _| x > 2).expect("mask");
    let labels = label_components(&mask, Connectivity::Four);
    let other = BinaryMask::new(10, 11).expect("mask");
    let err = analyze_skeleton(&labels, &other, 1, &AnalysisConfig::default()).unwrap_err();
    assert!(matches!(err, SegError::SizeMismatch { .. }), "{err}");
}

#[test]
fn fit_rejects_too_few_distinct_points_and_nan() {
    assert!(matches!(
        fit_quadratic(&[1.0, 1.0, 2.0], &[0.0, 1.0, 2.0]),
        Err(SegError::TooFewPoints {
            points: 3,
            distinct: 2
        })
    ));
    assert!(matches!(
        fit_quadratic(&[1.0, f64::NAN, 2.0], &[0.0, 1.0, 2.0]),
        Err(SegError::NonFinite { .. })
    ));
    assert!(QuadraticFit::from_path(&[(1, 1), (2, 2)]).is_err());
}

/// Golden masks of several sizes, with frames of one size whose content
/// changes (so that buffers kept from a frame must not leak into the next).
fn frame_sequence() -> Vec<BinaryMask> {
    let bench = golden_mask("bench_tube_640x480");
    let band = parabola_band((640, 480), (0.002, 320.0, 200.0, 6.0), 40..=600);
    let mut names: Vec<String> = std::fs::read_dir(format!("{ROOT}/masks"))
        .expect("masks")
        .map(|e| {
            let path = e.expect("entry").path();
            path.file_stem()
                .expect("stem")
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    names.sort();
    let mut frames = vec![
        bench.clone(),
        band.clone(),
        BinaryMask::new(640, 480).expect("mask"),
        bench.clone(),
    ];
    frames.extend(names.iter().map(|n| golden_mask(n)));
    frames.extend([band, bench]);
    frames
}

#[test]
fn tracker_reusing_its_buffers_matches_a_fresh_tracker_frame_after_frame() {
    let config = TrackerConfig {
        max_small_area_px: 20,
        ..TrackerConfig::default()
    };
    let reused = TubeTracker::new(config.clone());
    for (i, frame) in frame_sequence().iter().enumerate() {
        let fresh = TubeTracker::new(config.clone());
        let (stages_a, a) = reused.track_mask_staged(frame);
        let (stages_b, b) = fresh.track_mask_staged(frame);
        assert_eq!(format!("{a:?}"), format!("{b:?}"), "frame {i}");
        assert_eq!(stages_a.cleaned, stages_b.cleaned, "frame {i}");
        assert_eq!(stages_a.skeleton, stages_b.skeleton, "frame {i}");
        assert_eq!(stages_a.selected, stages_b.selected, "frame {i}");
        let plain = reused.track_mask(frame);
        assert_eq!(format!("{plain:?}"), format!("{a:?}"), "frame {i}");
    }
}

#[test]
fn tracker_stages_equal_the_one_shot_functions() {
    let tracker = TubeTracker::new(TrackerConfig::default());
    let max_area = tracker.config().max_small_area_px;
    for (i, frame) in frame_sequence().iter().enumerate() {
        let (stages, result) = tracker.track_mask_staged(frame);
        let cleaned = remove_small_components(frame, max_area, Connectivity::Four);
        let skeleton = skeletonize(&cleaned);
        assert_eq!(stages.cleaned, cleaned, "frame {i}");
        assert_eq!(stages.skeleton, skeleton, "frame {i}");
        let Ok(tube) = result else {
            continue;
        };
        let labels = label_components(frame, Connectivity::Four);
        let analysis = analyze_skeleton(&labels, &skeleton, tube.label, &AnalysisConfig::default())
            .expect("analysis");
        assert_eq!(analysis.path, tube.path, "frame {i}");
        assert_eq!(analysis.length_px, tube.length_px, "frame {i}");
        assert_eq!(analysis.width_px, tube.width_px, "frame {i}");
        assert_eq!(
            stages.selected,
            Some(labels.component_mask(tube.label)),
            "frame {i}"
        );
    }
}
