//! Runs the coarse segmenter and the post-processing on the synthetic
//! 640×480 phantom frame many times, for a profiler (`perf record`/`perf
//! stat`): `cargo run --release -p nti-seg --example perception_profile --
//! [coarse|post|all|reference|compare] [iterations]`. Prints the mean wall
//! time per call; `reference` runs the reference segmenter and the
//! post-processing; `compare` interleaves the reference implementation of
//! `tests/support` with the fast one and prints both medians.

use nti_seg::{CoarseSegmenter, TrackerConfig, TubeTracker};
use std::time::Instant;

#[path = "../tests/support/mod.rs"]
mod support;

#[derive(clap::Parser)]
#[command(
    name = "perception_profile",
    about = "Time the coarse segmenter and the post-processing"
)]
struct Args {
    /// What to run: coarse, post, all, reference or compare.
    #[arg(default_value = "all", value_parser = ["coarse", "post", "all", "reference", "compare"])]
    what: String,
    /// Calls timed.
    #[arg(default_value_t = 1000)]
    iterations: usize,
}

fn main() {
    let Args { what, iterations } = <Args as clap::Parser>::parse();
    let (frame, _) = support::phantom_frame(5);
    let tracker = TubeTracker::new(TrackerConfig::default());
    let Ok(mask) = tracker.segmenter().segment(&frame) else {
        eprintln!("the phantom frame cannot be segmented");
        return;
    };
    if what == "compare" {
        // Interleaved, so that both see the same machine load.
        let cfg = tracker.segmenter().config().clone();
        let (mut before, mut after) = (Vec::new(), Vec::new());
        for _ in 0..iterations {
            let t = Instant::now();
            let m = support::reference_segment(&cfg, &frame);
            std::hint::black_box(tracker.track_mask_staged(&m).1.is_ok());
            before.push(t.elapsed().as_secs_f64());
            let t = Instant::now();
            std::hint::black_box(tracker.track_frame_with(&frame, |_, r| r.is_ok()));
            after.push(t.elapsed().as_secs_f64());
        }
        let median = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2] * 1e3
        };
        println!(
            "median ms per frame: reference {:.3}, fast {:.3}",
            median(&mut before),
            median(&mut after)
        );
        return;
    }
    let t0 = Instant::now();
    let mut found = 0usize;
    for _ in 0..iterations {
        match what.as_str() {
            "coarse" => found += usize::from(tracker.segmenter().segment(&frame).is_ok()),
            "post" => found += usize::from(tracker.track_mask_staged(&mask).1.is_ok()),
            "reference" => {
                let m = support::reference_segment(tracker.segmenter().config(), &frame);
                found += usize::from(tracker.track_mask_staged(&m).1.is_ok());
            }
            _ => found += tracker.track_frame_with(&frame, |_, result| usize::from(result.is_ok())),
        }
    }
    let per_call = t0.elapsed().as_secs_f64() / iterations as f64;
    println!(
        "{what}: {:.3} ms per call (wall), {found} of {iterations} ok",
        per_call * 1e3
    );
}
