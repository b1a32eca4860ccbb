//! Segment the tube in one frame with RepViT-SAM and a box prompt.
//!
//! ```text
//! cargo run --release --example segment_tube -- --checkpoint W.safetensors --image FRAME.png \
//!     --box X0,Y0,X1,Y1 --out MASK.png [--logits-out F.safetensors] [--config MODEL.json] [--time N]
//! ```
//!
//! W.safetensors is the released RepViT-SAM converted with
//! `scripts/convert_repvit_sam.py` (docs/seg.md). The box is in frame pixels. MASK.png is
//! the multimask output with the highest predicted IoU (0/255); the logits file holds
//! `low_res_logits` (3×256×256 f32), `iou_predictions` (3 f32) and `masks` (3×H×W u8
//! 0/1). `--config` reads a model shape other than the released one (the `model.json` of
//! `scripts/make_repvit_sam_goldens.py`). `--time N` prints the median of N runs of the
//! image encoder and of the prompt encoder + mask decoder. A bad flag exits with status 2;
//! other errors (a missing, mis-shaped or truncated tensor is named) are one line on
//! stderr with status 1.
//!
//! The work is [`nti_seg::files::segment_file`].

use clap::Parser;
use nti_seg::files::{parse_box_xyxy, segment_file, SegmentFile};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "segment_tube",
    about = "Segment the tube in one frame with RepViT-SAM and a box prompt"
)]
struct Args {
    /// The converted RepViT-SAM checkpoint (safetensors).
    #[arg(long, value_name = "W.safetensors")]
    checkpoint: PathBuf,
    /// The frame (PNG or JPEG).
    #[arg(long, value_name = "FRAME.png")]
    image: PathBuf,
    /// The box prompt, frame pixels.
    #[arg(long = "box", value_name = "X0,Y0,X1,Y1", value_parser = |s: &str| parse_box_xyxy(s))]
    box_xyxy: [f32; 4],
    /// The best mask (PNG, 0/255).
    #[arg(long, value_name = "MASK.png")]
    out: PathBuf,
    /// low_res_logits, iou_predictions and masks (safetensors).
    #[arg(long, value_name = "F.safetensors")]
    logits_out: Option<PathBuf>,
    /// The model's shape (model.json); default: the released model.
    #[arg(long, value_name = "MODEL.json")]
    config: Option<PathBuf>,
    /// Time N runs of the encoder and of the decoder (medians).
    #[arg(long = "time", value_name = "N", default_value_t = 0)]
    time_runs: usize,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let job = SegmentFile {
        checkpoint: args.checkpoint,
        config: args.config,
        image: args.image,
        box_xyxy: args.box_xyxy,
        out: args.out,
        logits_out: args.logits_out,
        time_runs: args.time_runs,
    };
    match segment_file(&job, &mut std::io::stdout()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("segment_tube: {}", e.to_string().replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}
