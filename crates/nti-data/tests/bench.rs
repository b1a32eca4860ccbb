//! The benchmark module: what it reports is what it wrote, and its
//! synthetic frames are deterministic and follow their description.

use nti_data::bench::{run, synthetic_frame, BenchConfig};
use nti_data::{DataError, Dataset, FrameCache, FrameCacheConfig};

fn tiny(dir: &std::path::Path) -> BenchConfig {
    BenchConfig {
        episodes: 3,
        steps: 4,
        width_px: 40,
        height_px: 30,
        cache_width_px: 10,
        cache_height_px: 6,
        ..BenchConfig::new(dir.join("dataset"))
    }
}

#[test]
fn report_matches_the_dataset_it_wrote() {
    let dir = tempfile::tempdir().unwrap();
    let config = tiny(dir.path());
    let mut lines = Vec::new();
    let report = run(&config, |l| lines.push(l.to_string())).unwrap();

    // The written dataset reads back with the counts the report gives.
    let dataset = Dataset::open(&config.dir).unwrap();
    assert_eq!(dataset.len(), 3);
    assert_eq!(report.episodes_opened, dataset.len());
    let steps: usize = (0..dataset.len())
        .map(|p| dataset.episode(p).unwrap().values.len())
        .sum();
    assert_eq!(steps, 3 * 4);
    assert_eq!(report.cached_frames, steps);
    assert_eq!(report.decoded_bytes, (steps * 40 * 30 * 3) as u64);
    // Each stored frame is the synthetic frame of its episode and step
    // (PNG is lossless).
    for p in 0..dataset.len() {
        for k in 0..4 {
            assert_eq!(
                dataset.read_frame(p, k).unwrap(),
                synthetic_frame(40, 30, p, k, config.noise_grey_levels)
            );
        }
    }
    // Short episodes pass the force filter; the second build is all hits.
    assert_eq!((report.filter_kept, report.filter_judged), (3, 3));
    assert_eq!(report.cache_hits, 3);
    assert!(report.disk_bytes > report.cache_disk_bytes && report.cache_disk_bytes > 0);
    // The checksum is the byte sum of the downsampled frames, rebuilt here.
    let cache = FrameCache::build(
        &dataset,
        &[0, 1, 2],
        &FrameCacheConfig {
            size_px: Some((10, 6)),
            ..FrameCacheConfig::default()
        },
    )
    .unwrap();
    let sum: u64 = (0..3)
        .flat_map(|p| (0..4).map(move |k| (p, k)))
        .map(|(p, k)| {
            cache
                .frame(p, k)
                .unwrap()
                .iter()
                .map(|&v| u64::from(v))
                .sum::<u64>()
        })
        .sum();
    assert_eq!(report.checksum, sum);
    // The progress lines are the report's Display, header first.
    assert_eq!(lines.len(), 8);
    assert!(lines[0].starts_with("nti-data benchmark: 3 episodes x 4 steps, 40x30 frames"));
    assert_eq!(lines.join("\n") + "\n", report.to_string());
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let zero = BenchConfig {
        width_px: 0,
        ..tiny(dir.path())
    };
    assert!(matches!(run(&zero, |_| {}), Err(DataError::Schema(_))));
    // A directory that already holds a dataset is refused.
    let config = tiny(dir.path());
    run(&config, |_| {}).unwrap();
    let mut lines = 0;
    assert!(run(&config, |_| lines += 1).is_err());
    assert_eq!(lines, 1, "only the header precedes the error");
}

#[test]
fn synthetic_frame_is_deterministic_and_varies() {
    let f = synthetic_frame(160, 120, 1, 100, 2);
    assert_eq!(f, synthetic_frame(160, 120, 1, 100, 2));
    // Another step moves the tube tip and the noise; another episode bends
    // the tube.
    assert_ne!(f, synthetic_frame(160, 120, 1, 101, 2));
    assert_ne!(f, synthetic_frame(160, 120, 2, 100, 2));
    // Noise-free: the background gradient, the prosthesis box and the tube.
    let clean = synthetic_frame(160, 120, 0, 150, 0);
    assert_eq!(clean.get_pixel(0, 0).0, [150, 140, 120]);
    assert_eq!(clean.get_pixel(140, 60).0, [235, 235, 230]);
    assert_eq!(clean.get_pixel(32, 60).0, [40, 90, 160]);
    // Noise stays within its amplitude of the clean image.
    let noisy = synthetic_frame(160, 120, 0, 150, 2);
    let max_dev = clean
        .as_raw()
        .iter()
        .zip(noisy.as_raw())
        .map(|(&a, &b)| (i32::from(a) - i32::from(b)).abs())
        .max()
        .unwrap();
    assert_eq!(max_dev, 2);
    // An absurd amplitude is no panic.
    let _ = synthetic_frame(8, 6, 0, 0, u32::MAX);
}
