//! A reporting benchmark of this crate: [`run`] writes a dataset of
//! synthetic phantom-like episodes ([`synthetic_frame`]), opens and
//! validates it, loads every frame, force-filters it, builds the
//! decoded-frame cache (decode, downsample, disk cache write, then again
//! from the disk cache) and makes a full pass over the cached frames, timing
//! each stage. The figures come back as a [`BenchReport`], whose `Display`
//! is the report the `data_bench` example prints.
//!
//! ```
//! use nti_data::bench::{run, BenchConfig};
//!
//! let dir = tempfile::tempdir()?;
//! let config = BenchConfig {
//!     episodes: 2,
//!     steps: 3,
//!     width_px: 32,
//!     height_px: 24,
//!     cache_width_px: 8,
//!     cache_height_px: 6,
//!     ..BenchConfig::new(dir.path().join("dataset"))
//! };
//! let mut lines = Vec::new();
//! let report = run(&config, |line| lines.push(line.to_string()))?;
//! assert_eq!(report.episodes_opened, 2);
//! assert_eq!(report.cached_frames, 6);
//! assert_eq!(report.cache_hits, 2);
//! assert_eq!(lines.join("\n") + "\n", report.to_string());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use crate::cache::{FrameCache, FrameCacheConfig};
use crate::episode::{EpisodeSource, Outcome, StepValues};
use crate::filter::{filter_dataset, ForceFilterConfig};
use crate::format::DatasetInfo;
use crate::reader::Dataset;
use crate::writer::{DatasetWriter, Durability, PngCompression, WriterConfig};
use crate::DataError;
use image::{Rgb, RgbImage};
use nti_core::{Force3, PlanarPose, PoseIncrement, ProsthesisSample};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What [`run`] writes and measures.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BenchConfig {
    /// Episodes written.
    pub episodes: usize,
    /// Steps per episode (recorded at 10 Hz).
    pub steps: usize,
    /// Frame width, pixels.
    pub width_px: u32,
    /// Frame height, pixels.
    pub height_px: u32,
    /// PNG compression of the frames.
    pub png: PngCompression,
    /// Durability of finished episodes.
    pub durability: Durability,
    /// Width of the cached frames, pixels.
    pub cache_width_px: u32,
    /// Height of the cached frames, pixels.
    pub cache_height_px: u32,
    /// Amplitude of the deterministic sensor noise, grey levels (0: none).
    pub noise_grey_levels: u32,
    /// Dataset directory; it must not exist or be empty. The disk cache
    /// goes to its `cache` subdirectory.
    pub dir: PathBuf,
}

impl BenchConfig {
    /// The example's defaults (50 episodes of 150 steps, 640x480 frames,
    /// fast PNG, fsync, a 160x120 cache, noise 2) writing into `dir`.
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        BenchConfig {
            episodes: 50,
            steps: 150,
            width_px: 640,
            height_px: 480,
            png: PngCompression::Fast,
            durability: Durability::Fsync,
            cache_width_px: 160,
            cache_height_px: 120,
            noise_grey_levels: 2,
            dir: dir.into(),
        }
    }
}

/// The figures of one [`run`]; `Display` prints them as the `data_bench`
/// example's report, one line per stage.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct BenchReport {
    /// Episodes written.
    pub episodes: usize,
    /// Steps per episode.
    pub steps: usize,
    /// Frame width, pixels.
    pub width_px: u32,
    /// Frame height, pixels.
    pub height_px: u32,
    /// PNG compression used.
    pub png: PngCompression,
    /// Durability used.
    pub durability: Durability,
    /// Threads available to the process.
    pub threads: usize,
    /// Time spent in the writer (frame generation excluded), seconds.
    pub write_s: f64,
    /// Size of the dataset directory after writing, bytes.
    pub disk_bytes: u64,
    /// Time to open and validate the dataset, seconds.
    pub open_s: f64,
    /// Episodes the opened dataset holds.
    pub episodes_opened: usize,
    /// Time to load every episode with its frames on one thread, seconds.
    pub load_s: f64,
    /// Decoded frame data loaded, bytes.
    pub decoded_bytes: u64,
    /// Time of the force filter (default configuration), seconds.
    pub filter_s: f64,
    /// Episodes the force filter kept.
    pub filter_kept: usize,
    /// Episodes the force filter judged.
    pub filter_judged: usize,
    /// Width of the cached frames, pixels.
    pub cache_width_px: u32,
    /// Height of the cached frames, pixels.
    pub cache_height_px: u32,
    /// Time to build the frame cache from the PNG files (decode, resize,
    /// disk cache write), seconds.
    pub cache_build_s: f64,
    /// Frames in the cache.
    pub cached_frames: usize,
    /// Time to build the frame cache again from its disk cache, seconds.
    pub cache_reload_s: f64,
    /// Episodes the second build read from the disk cache.
    pub cache_hits: usize,
    /// Size of the disk cache, bytes.
    pub cache_disk_bytes: u64,
    /// Time of one pass over every cached frame, seconds.
    pub pass_s: f64,
    /// Sum of every cached frame's bytes (a check that the pass happened).
    pub checksum: u64,
}

/// Lines of a [`BenchReport`]'s `Display`.
const LINES: usize = 8;
const MIB: f64 = (1u64 << 20) as f64;

impl BenchReport {
    fn frames_total(&self) -> f64 {
        (self.episodes * self.steps) as f64
    }

    /// Line `i` (0..LINES) of the report, without its newline.
    fn line(&self, i: usize) -> String {
        let n = self.frames_total();
        match i {
            0 => format!(
                "nti-data benchmark: {} episodes x {} steps, {}x{} frames, png {:?}, {:?}, {} threads",
                self.episodes, self.steps, self.width_px, self.height_px, self.png, self.durability, self.threads
            ),
            1 => format!(
                "write:          {:8.2} s  ({:.2} ms/frame, {:.1} MiB on disk, {:.0} KiB/frame)",
                self.write_s,
                1e3 * self.write_s / n,
                self.disk_bytes as f64 / MIB,
                self.disk_bytes as f64 / 1024.0 / n
            ),
            2 => format!(
                "open+validate:  {:8.2} s  ({} episodes)",
                self.open_s, self.episodes_opened
            ),
            3 => format!(
                "load all frames:{:8.2} s  ({:.2} ms/frame, one thread, {:.0} MB decoded)",
                self.load_s,
                1e3 * self.load_s / n,
                self.decoded_bytes as f64 / 1e6
            ),
            4 => format!(
                "force filter:   {:8.3} s  (kept {} of {}; 150 steps at 10 Hz = 15 s > 14 s rejects by time)",
                self.filter_s, self.filter_kept, self.filter_judged
            ),
            5 => format!(
                "frame cache:    {:8.2} s  (decode + resize to {}x{} + cache write, {} frames)",
                self.cache_build_s, self.cache_width_px, self.cache_height_px, self.cached_frames
            ),
            6 => format!(
                "from disk cache:{:8.2} s  ({} of {} episodes from cache, {:.1} MiB)",
                self.cache_reload_s,
                self.cache_hits,
                self.episodes_opened,
                self.cache_disk_bytes as f64 / MIB
            ),
            _ => format!(
                "full pass:      {:8.2} s  ({:.1} us/frame; checksum {})",
                self.pass_s,
                1e6 * self.pass_s / self.cached_frames.max(1) as f64,
                self.checksum
            ),
        }
    }
}

impl fmt::Display for BenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for i in 0..LINES {
            writeln!(f, "{}", self.line(i))?;
        }
        Ok(())
    }
}

/// A phantom-like Camera-1 frame for episode `episode` at step `step`: a
/// lit background gradient, the bright prosthesis box on the right, and a
/// dark curved tube whose tip advances with `step` (from 20 % of the width
/// at step 0 to 80 % at step 150) and whose bend depends on `episode`, plus
/// deterministic sensor noise of amplitude `noise_grey_levels` that depends
/// on the pixel and the step. The same arguments give the same frame.
///
/// ```
/// use nti_data::bench::synthetic_frame;
///
/// let a = synthetic_frame(64, 48, 0, 10, 2);
/// assert_eq!(a, synthetic_frame(64, 48, 0, 10, 2));
/// assert_ne!(a, synthetic_frame(64, 48, 0, 11, 2));
/// // Noise-free, the top-left pixel is the background gradient's origin.
/// assert_eq!(synthetic_frame(64, 48, 0, 0, 0).get_pixel(0, 0).0, [150, 140, 120]);
/// ```
pub fn synthetic_frame(
    width_px: u32,
    height_px: u32,
    episode: usize,
    step: usize,
    noise_grey_levels: u32,
) -> RgbImage {
    let tip = 0.2 + 0.6 * step as f64 / 150.0;
    let bend = 0.1 + 0.02 * (episode % 5) as f64;
    let noise = noise_grey_levels;
    RgbImage::from_fn(width_px, height_px, |x, y| {
        let u = f64::from(x) / f64::from(width_px);
        let v = f64::from(y) / f64::from(height_px);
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
            // Wrapping arithmetic: any amplitude is accepted without panic
            // (amplitudes above 255 saturate every pixel anyway).
            let hsh = (x.wrapping_mul(73_856_093)
                ^ y.wrapping_mul(19_349_663)
                ^ (step as u32).wrapping_mul(83_492_791))
                % noise.wrapping_mul(2).wrapping_add(1);
            let n = (hsh as i32).wrapping_sub(noise as i32);
            for ch in &mut c {
                *ch = ch.wrapping_add(n);
            }
        }
        Rgb(c.map(|ch| ch.clamp(0, 255) as u8))
    })
}

/// Total size of the files under `path`, bytes (0 where it cannot be read).
fn dir_bytes(path: &Path) -> u64 {
    let mut total = 0;
    if let Ok(entries) = std::fs::read_dir(path) {
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                total += dir_bytes(&p);
            } else if let Ok(m) = e.metadata() {
                total += m.len();
            }
        }
    }
    total
}

/// Runs the benchmark described in the module docs and returns its
/// figures. `progress` is called with each line of the report (without
/// its newline) as soon as its stage is done, the header first, so that a
/// caller can print the report as it goes; the lines are those of the
/// returned report's `Display`.
///
/// Frames are generated before each episode's writer is timed, so
/// `write_s` is the writer's time only.
///
/// # Errors
///
/// The first [`DataError`] of the writer, the reader or the frame cache:
/// for instance a non-empty `config.dir`, a zero frame size, or a zero
/// cache size.
pub fn run(config: &BenchConfig, mut progress: impl FnMut(&str)) -> Result<BenchReport, DataError> {
    let c = config;
    let mut r = BenchReport {
        episodes: c.episodes,
        steps: c.steps,
        width_px: c.width_px,
        height_px: c.height_px,
        png: c.png,
        durability: c.durability,
        threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        cache_width_px: c.cache_width_px,
        cache_height_px: c.cache_height_px,
        ..BenchReport::default()
    };
    progress(&r.line(0));

    let root = &c.dir;
    let mut writer = DatasetWriter::create_with(
        root,
        DatasetInfo::new(10.0, c.width_px, c.height_px, "data_bench"),
        WriterConfig {
            png: c.png,
            durability: c.durability,
        },
    )?;
    for e in 0..c.episodes {
        let frames: Vec<RgbImage> = (0..c.steps)
            .map(|k| synthetic_frame(c.width_px, c.height_px, e, k, c.noise_grey_levels))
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
        r.write_s += t0.elapsed().as_secs_f64();
    }
    r.disk_bytes = dir_bytes(root);
    progress(&r.line(1));

    let t0 = Instant::now();
    let dataset = Dataset::open(root)?;
    r.open_s = t0.elapsed().as_secs_f64();
    r.episodes_opened = dataset.len();
    progress(&r.line(2));

    let t0 = Instant::now();
    for i in 0..dataset.len() {
        r.decoded_bytes += dataset
            .load_episode(i)?
            .steps
            .iter()
            .map(|s| s.frame.len() as u64)
            .sum::<u64>();
    }
    r.load_s = t0.elapsed().as_secs_f64();
    progress(&r.line(3));

    let t0 = Instant::now();
    let report = filter_dataset(&dataset, &ForceFilterConfig::default());
    r.filter_s = t0.elapsed().as_secs_f64();
    r.filter_kept = report.kept_count();
    r.filter_judged = report.verdicts.len();
    progress(&r.line(4));

    let positions: Vec<usize> = (0..dataset.len()).collect();
    let cache = root.join("cache");
    let cache_config = FrameCacheConfig {
        size_px: Some((c.cache_width_px, c.cache_height_px)),
        cache_dir: Some(cache.clone()),
        threads: 0,
    };
    let t0 = Instant::now();
    let frames = FrameCache::build(&dataset, &positions, &cache_config)?;
    r.cache_build_s = t0.elapsed().as_secs_f64();
    r.cached_frames = frames.frame_count();
    progress(&r.line(5));

    let t0 = Instant::now();
    let frames = FrameCache::build(&dataset, &positions, &cache_config)?;
    r.cache_reload_s = t0.elapsed().as_secs_f64();
    r.cache_hits = frames.cache_hits();
    r.cache_disk_bytes = dir_bytes(&cache);
    progress(&r.line(6));

    let t0 = Instant::now();
    for &p in &positions {
        for k in 0..dataset.episode(p)?.values.len() {
            r.checksum += frames
                .frame(p, k)?
                .iter()
                .map(|&v| u64::from(v))
                .sum::<u64>();
        }
    }
    r.pass_s = t0.elapsed().as_secs_f64();
    progress(&r.line(7));
    Ok(r)
}
