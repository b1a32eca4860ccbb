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

//!
//! The benchmark itself is [`nti_data::bench::run`].

use nti_data::bench::{run, BenchConfig};
use nti_data::{Durability, PngCompression};
use std::path::PathBuf;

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

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a = <Args as clap::Parser>::parse();
    let tmp;
    let dir = match a.dir {
        Some(d) => d,
        None => {
            tmp = tempfile::tempdir()?;
            tmp.path().join("dataset")
        }
    };
    let config = BenchConfig {
        episodes: a.episodes,
        steps: a.steps,
        width_px: a.width,
        height_px: a.height,
        png: a.png,
        durability: a.durability,
        cache_width_px: a.cache_width,
        cache_height_px: a.cache_height,
        noise_grey_levels: a.noise,
        dir,
    };
    run(&config, |line| println!("{line}"))?;
    Ok(())
}
