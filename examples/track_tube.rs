//! Track a tube in one image.
//!
//! ```text
//! cargo run --release --example track_tube -- INPUT.png [--mask] [--min-area N] [--max-side-px N] [--dump DIR] [--json]
//!     [--segmenter hsv|repvit-sam:PATH] [--box X0,Y0,X1,Y1]
//! ```
//!
//! `--segmenter` picks the coarse segmenter: `hsv` (the default) or RepViT-SAM with the
//! converted checkpoint PATH (or a directory with weights.safetensors and model.json;
//! docs/seg.md), prompted with `--box` or, without one, the box of the HSV mask grown by
//! 24 px.
//!
//! INPUT is an RGB frame, or with `--mask` a binary mask (non-zero = tube)
//! that skips coarse segmentation. `--min-area N` removes components of
//! area <= N (0 disables removal). `--max-side-px N` refuses an image whose
//! header declares a side over N pixels (default 4096) before decoding it. `--json` prints the `TubeObservation`;
//! `--dump DIR` writes coarse.png, cleaned.png, skeleton.png, selected.png
//! and overlay.png. A bad flag exits with status 2; other errors are one line on stderr
//! with status 1.
//!
//! The work is [`nti_seg::files::track_file`].

use clap::Parser;
use nti_seg::files::{track_file, TrackFile};
use nti_seg::source::FrameLimits;
use nti_seg::{PixelBox, SegmenterSpec};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "track_tube", about = "Track a tube in one image")]
struct Args {
    /// An RGB frame (PNG or JPEG), or with --mask a binary mask.
    input: PathBuf,
    /// INPUT is a mask (non-zero = tube): skip coarse segmentation.
    #[arg(long)]
    mask: bool,
    /// Remove components of area <= N pixels (0: none).
    #[arg(long, value_name = "N")]
    min_area: Option<usize>,
    /// Refuse an image whose header declares a side over N pixels.
    #[arg(long, value_name = "N", default_value_t = FrameLimits::DEFAULT.max_width_px,
          value_parser = clap::value_parser!(u32).range(1..))]
    max_side_px: u32,
    /// Write coarse.png, cleaned.png, skeleton.png, selected.png and overlay.png here.
    #[arg(long, value_name = "DIR")]
    dump: Option<PathBuf>,
    /// Print the tube as JSON.
    #[arg(long)]
    json: bool,
    /// Coarse segmenter: hsv, or repvit-sam:PATH.
    #[arg(long, default_value = "hsv", value_parser = |s: &str| s.parse::<SegmenterSpec>())]
    segmenter: SegmenterSpec,
    /// RepViT-SAM's first box, X0,Y0,X1,Y1 (frame pixels, inclusive).
    #[arg(long = "box", value_name = "X0,Y0,X1,Y1", value_parser = |s: &str| s.parse::<PixelBox>())]
    prompt_box: Option<PixelBox>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let job = TrackFile {
        input: args.input,
        is_mask: args.mask,
        min_area_px: args.min_area,
        limits: FrameLimits {
            max_width_px: args.max_side_px,
            max_height_px: args.max_side_px,
            ..FrameLimits::DEFAULT
        },
        dump: args.dump,
        segmenter: args.segmenter,
        prompt_box: args.prompt_box,
        json: args.json,
    };
    match track_file(&job, &mut std::io::stdout()) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("track_tube: {}", e.to_string().replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}
