//! Reporting benchmark of nti-data: write and load a dataset of synthetic
//! phantom-like episodes, build the decoded-frame cache (decode, downsample,
//! disk cache write, then from the disk cache), and make a full pass over
//! the cached frames.
//!
//! ```text
//! cargo run --release --example data_bench -- [--episodes 50] [--steps 150]
//!     [--width 640] [--height 480] [--png fast|balanced|none]
//!     [--durability fsync|rename] [--cache-width 160] [--cache-height 120]
//!     [--noise 2] [--dir PATH]
//! ```

use image::{Rgb, RgbImage};
use nti_core::{Force3, PlanarPose, PoseIncrement, ProsthesisSample};
use nti_data::{
    filter_dataset, Dataset, DatasetInfo, DatasetWriter, Durability, EpisodeSource,
    ForceFilterConfig, FrameCache, FrameCacheConfig, Outcome, PngCompression, StepValues,
    WriterConfig,
};
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Parser)]
#[command(
    name = "data_bench",
    about = "Write, load, filter and cache a synthetic dataset, timed"
)]
struct Args {
    /// Episodes written.
    #[arg(long, default_value_t = 50)]
    episodes: usize,
    /// Steps per episode.
    #[arg(long, default_value_t = 150)]
    steps: usize,
    /// Frame width, pixels.
    #[arg(long, default_value_t = 640)]
    width: u32,
    /// Frame height, pixels.
    #[arg(long, default_value_t = 480)]
    height: u32,
    /// PNG compression: fast, balanced or none.
    #[arg(long, default_value = "fast", value_parser = png)]
    png: PngCompression,
    /// Durability of finished episodes: fsync or rename.
    #[arg(long, default_value = "fsync", value_parser = durability)]
    durability: Durability,
    /// Width of the cached frames, pixels.
    #[arg(long, default_value_t = 160)]
    cache_width: u32,
    /// Height of the cached frames, pixels.
    #[arg(long, default_value_t = 120)]
    cache_height: u32,
    /// Amplitude of the deterministic sensor noise, grey levels.
    #[arg(long, default_value_t = 2)]
    noise: u32,
    /// Dataset directory (default: a temporary one).
    #[arg(long)]
    dir: Option<PathBuf>,
}

fn png(v: &str) -> Result<PngCompression, String> {
    match v {
        "fast" => Ok(PngCompression::Fast),
        "balanced" => Ok(PngCompression::Balanced),
        "none" => Ok(PngCompression::Uncompressed),
        other => Err(format!("{other}: expected fast, balanced or none")),
    }
}

fn durability(v: &str) -> Result<Durability, String> {
    match v {
        "fsync" => Ok(Durability::Fsync),
        "rename" => Ok(Durability::RenameOnly),
        other => Err(format!("{other}: expected fsync or rename")),
    }
}

/// A phantom-like Camera-1 frame: a lit background gradient, the bright
/// prosthesis box, and a dark curved tube whose tip advances with `step`,
/// plus a little deterministic sensor noise.
fn frame(w: u32, h: u32, episode: usize, step: usize, noise: u32) -> RgbImage {
    let tip = 0.2 + 0.6 * step as f64 / 150.0;
    let bend = 0.1 + 0.02 * (episode % 5) as f64;
    RgbImage::from_fn(w, h, |x, y| {
        let u = x as f64 / w as f64;
        let v = y as f64 / h as f64;
        let mut c = [
            (150.0 + 60.0 * v) as i32,
            (140.0 + 50.0 * u) as i32,
            (120.0 + 30.0 * (u + v)) as i32,
        ];
        if u > 0.75 && v > 0.2 && v < 0.8 {
            c = [235, 235, 230];
        }
        let tube_v = 0.5 + bend * (u - 0.2) * (u - 0.2) * 4.0;
        if u < tip && (v - tube_v).abs() < 0.025 {
            c = [40, 90, 160];
        }
        if noise > 0 {
            let hsh = (x.wrapping_mul(73_856_093)
                ^ y.wrapping_mul(19_349_663)
                ^ (step as u32).wrapping_mul(83_492_791))
                % (2 * noise + 1);
            let n = hsh as i32 - noise as i32;
            for ch in &mut c {
                *ch += n;
            }
        }
        Rgb(c.map(|ch| ch.clamp(0, 255) as u8))
    })
}

fn dir_size(path: &std::path::Path) -> u64 {
    let mut total = 0;
    if let Ok(entries) = std::fs::read_dir(path) {
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                total += dir_size(&p);
            } else if let Ok(m) = e.metadata() {
                total += m.len();
            }
        }
    }
    total
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a = <Args as clap::Parser>::parse();
    let tmp;
    let root = match &a.dir {
        Some(d) => d.clone(),
        None => {
            tmp = tempfile::tempdir()?;
            tmp.path().join("dataset")
        }
    };
    println!(
        "nti-data benchmark: {} episodes x {} steps, {}x{} frames, png {:?}, {:?}, {} threads",
        a.episodes,
        a.steps,
        a.width,
        a.height,
        a.png,
        a.durability,
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );

    // Frames are generated before timing so that only the writer is timed.
    let mut write_s = 0.0;
    let config = WriterConfig {
        png: a.png,
        durability: a.durability,
    };
    let mut writer = DatasetWriter::create_with(
        &root,
        DatasetInfo::new(10.0, a.width, a.height, "data_bench"),
        config,
    )?;
    for e in 0..a.episodes {
        let frames: Vec<RgbImage> = (0..a.steps)
            .map(|k| frame(a.width, a.height, e, k, a.noise))
            .collect();
        let t0 = Instant::now();
        let mut ep = writer.begin_episode(EpisodeSource {
            operator: "bench".into(),
            seed: Some(e as u64),
        })?;
        for (k, f) in frames.iter().enumerate() {
            let kf = k as f64;
            let values = StepValues {
                time_s: 0.1 * kf,
                pose: PlanarPose::new(0.5 + 0.001 * kf, 0.3, 0.001 * kf),
                pose6: None,
                ee_force: Force3::new(0.2, 0.0, -0.1),
                action: PoseIncrement::new(0.001, 0.0, 0.001),
                prosthesis: ProsthesisSample::new([
                    0.3,
                    0.1,
                    0.2,
                    0.5 + 0.01 * (e % 7) as f64,
                    0.4,
                ]),
            };
            ep.push(values, f)?;
        }
        ep.finish(Outcome::Success)?;
        write_s += t0.elapsed().as_secs_f64();
    }
    let frames_total = (a.episodes * a.steps) as f64;
    let size = dir_size(&root);
    println!(
        "write:          {write_s:8.2} s  ({:.2} ms/frame, {:.1} MiB on disk, {:.0} KiB/frame)",
        1e3 * write_s / frames_total,
        size as f64 / (1 << 20) as f64,
        size as f64 / 1024.0 / frames_total
    );

    let t0 = Instant::now();
    let dataset = Dataset::open(&root)?;
    println!(
        "open+validate:  {:8.2} s  ({} episodes)",
        t0.elapsed().as_secs_f64(),
        dataset.len()
    );

    let t0 = Instant::now();
    let mut pixels = 0u64;
    for i in 0..dataset.len() {
        pixels += dataset
            .load_episode(i)?
            .steps
            .iter()
            .map(|s| s.frame.len() as u64)
            .sum::<u64>();
    }
    let load_s = t0.elapsed().as_secs_f64();
    println!(
        "load all frames:{load_s:8.2} s  ({:.2} ms/frame, one thread, {:.0} MB decoded)",
        1e3 * load_s / frames_total,
        pixels as f64 / 1e6
    );

    let t0 = Instant::now();
    let report = filter_dataset(&dataset, &ForceFilterConfig::default());
    println!(
        "force filter:   {:8.3} s  (kept {} of {}; 150 steps at 10 Hz = 15 s > 14 s rejects by time)",
        t0.elapsed().as_secs_f64(),
        report.kept_count(),
        report.verdicts.len()
    );

    let positions: Vec<usize> = (0..dataset.len()).collect();
    let cache = root.join("cache");
    let config = FrameCacheConfig {
        size_px: Some((a.cache_width, a.cache_height)),
        cache_dir: Some(cache.clone()),
        threads: 0,
    };
    let t0 = Instant::now();
    let frames = FrameCache::build(&dataset, &positions, &config)?;
    println!(
        "frame cache:    {:8.2} s  (decode + resize to {}x{} + cache write, {} frames)",
        t0.elapsed().as_secs_f64(),
        a.cache_width,
        a.cache_height,
        frames.frame_count()
    );
    let t0 = Instant::now();
    let frames = FrameCache::build(&dataset, &positions, &config)?;
    println!(
        "from disk cache:{:8.2} s  ({} of {} episodes from cache, {:.1} MiB)",
        t0.elapsed().as_secs_f64(),
        frames.cache_hits(),
        dataset.len(),
        dir_size(&cache) as f64 / (1 << 20) as f64
    );

    let t0 = Instant::now();
    let mut checksum = 0u64;
    for &p in &positions {
        for k in 0..dataset.episode(p)?.values.len() {
            checksum += frames
                .frame(p, k)?
                .iter()
                .map(|&v| u64::from(v))
                .sum::<u64>();
        }
    }
    let pass_s = t0.elapsed().as_secs_f64();
    println!(
        "full pass:      {pass_s:8.2} s  ({:.1} us/frame; checksum {checksum})",
        1e6 * pass_s / frames.frame_count().max(1) as f64
    );
    Ok(())
}
