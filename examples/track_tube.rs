//! Track a tube in one image.
//!
//! ```text
//! cargo run --release --example track_tube -- INPUT.png [--mask] [--min-area N] [--max-side-px N] [--dump DIR] [--json]
//!     [--segmenter hsv|repvit-sam:W.safetensors] [--box X0,Y0,X1,Y1]
//! ```
//!
//! `--segmenter` picks the coarse segmenter: `hsv` (the default) or RepViT-SAM with the
//! converted checkpoint W (docs/segmentation-repvit-sam.md), prompted with `--box` or,
//! without one, the box of the HSV mask grown by 24 px.
//!
//! INPUT is an RGB frame, or with `--mask` a binary mask (non-zero = tube)
//! that skips coarse segmentation. `--min-area N` removes components of
//! area <= N (0 disables removal). `--max-side-px N` refuses an image whose
//! header declares a side over N pixels (default 4096) before decoding it. `--json` prints the `TubeObservation`;
//! `--dump DIR` writes coarse.png, cleaned.png, skeleton.png, selected.png
//! and overlay.png. Errors are one line on stderr with a non-zero exit.

use nti_seg::repvit_sam::{InitialBox, RepVitSam, RepVitSamSegmenter, TrackingPrompt};
use nti_seg::source::{read_gray_limited, read_rgb_limited, FrameLimits};
use nti_seg::{
    render_overlay, BinaryMask, CoarseSegmenter, HsvSegmenter, OverlayStyle, PixelBox,
    TrackerConfig, TubeTracker,
};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;

struct Args {
    input: PathBuf,
    is_mask: bool,
    min_area: Option<usize>,
    limits: FrameLimits,
    dump: Option<PathBuf>,
    json: bool,
    /// `None`: HSV; `Some(path)`: RepViT-SAM with that checkpoint.
    sam_checkpoint: Option<PathBuf>,
    prompt_box: Option<PixelBox>,
}

fn parse_box(s: &str) -> Result<PixelBox, String> {
    let v: Vec<u32> = s
        .split(',')
        .map(|p| p.trim().parse::<u32>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("--box: not four pixel indices X0,Y0,X1,Y1: {s}"))?;
    match v.as_slice() {
        &[x_min, y_min, x_max, y_max] if x_min <= x_max && y_min <= y_max => Ok(PixelBox {
            x_min,
            y_min,
            x_max,
            y_max,
        }),
        _ => Err(format!(
            "--box: want X0,Y0,X1,Y1 with X0<=X1 and Y0<=Y1: {s}"
        )),
    }
}

const USAGE: &str = "usage: track_tube INPUT.png [--mask] [--min-area N] [--max-side-px N] \
    [--dump DIR] [--json] [--segmenter hsv|repvit-sam:W.safetensors] [--box X0,Y0,X1,Y1]";

fn parse_args() -> Result<Args, String> {
    let mut input = None;
    let mut is_mask = false;
    let mut min_area = None;
    let mut limits = FrameLimits::DEFAULT;
    let mut dump = None;
    let mut json = false;
    let mut sam_checkpoint = None;
    let mut prompt_box = None;
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        match arg.as_str() {
            "--mask" => is_mask = true,
            "--json" => json = true,
            "--min-area" => {
                let v = it.next().ok_or("--min-area needs a value")?;
                min_area = Some(
                    v.parse::<usize>()
                        .map_err(|_| format!("--min-area: not a non-negative integer: {v}"))?,
                );
            }
            "--max-side-px" => {
                let v = it.next().ok_or("--max-side-px needs a value")?;
                let n = v
                    .parse::<u32>()
                    .ok()
                    .filter(|&n| n > 0)
                    .ok_or_else(|| format!("--max-side-px: not a positive integer: {v}"))?;
                limits.max_width_px = n;
                limits.max_height_px = n;
            }
            "--dump" => dump = Some(PathBuf::from(it.next().ok_or("--dump needs a folder")?)),
            "--segmenter" => {
                let v = it
                    .next()
                    .ok_or("--segmenter needs hsv or repvit-sam:PATH")?;
                sam_checkpoint = match v.split_once(':') {
                    _ if v == "hsv" => None,
                    Some(("repvit-sam", path)) if !path.is_empty() => Some(PathBuf::from(path)),
                    _ => return Err(format!("--segmenter: hsv or repvit-sam:PATH, not {v}")),
                };
            }
            "--box" => prompt_box = Some(parse_box(&it.next().ok_or("--box needs X0,Y0,X1,Y1")?)?),
            "-h" | "--help" => return Err(USAGE.to_owned()),
            s if s.starts_with("--") => return Err(format!("unknown option {s}; {USAGE}")),
            s => {
                if input.replace(PathBuf::from(s)).is_some() {
                    return Err(format!("more than one INPUT given; {USAGE}"));
                }
            }
        }
    }
    Ok(Args {
        input: input.ok_or_else(|| format!("no INPUT given; {USAGE}"))?,
        is_mask,
        min_area,
        limits,
        dump,
        json,
        sam_checkpoint,
        prompt_box,
    })
}

fn save(dir: &Path, name: &str, img: &image::GrayImage) -> Result<(), String> {
    let path = dir.join(name);
    img.save(&path)
        .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

fn run() -> Result<(), String> {
    let args = parse_args()?;
    let mut config = TrackerConfig::default();
    if let Some(n) = args.min_area {
        config.max_small_area_px = n;
    }
    let segmenter: Box<dyn CoarseSegmenter> = match &args.sam_checkpoint {
        None => Box::new(HsvSegmenter::new(config.segmenter.clone())),
        Some(path) => {
            let model = RepVitSam::load(path).map_err(|e| e.to_string())?;
            let initial = match args.prompt_box {
                Some(b) => InitialBox::Fixed(b),
                None => InitialBox::Hsv(config.segmenter.clone()),
            };
            let prompt = TrackingPrompt {
                initial,
                ..TrackingPrompt::default()
            };
            Box::new(RepVitSamSegmenter::new(Arc::new(model), prompt))
        }
    };
    let tracker = TubeTracker::new(config);
    let frame = read_rgb_limited(&args.input, &args.limits).map_err(|e| e.to_string())?;
    let coarse = if args.is_mask {
        let gray = read_gray_limited(&args.input, &args.limits).map_err(|e| e.to_string())?;
        BinaryMask::from_gray(&gray).map_err(|e| e.to_string())?
    } else {
        let mask = segmenter.segment(&frame).map_err(|e| e.to_string())?;
        if mask.count() == 0 {
            return Err(format!(
                "coarse segmentation found no tube-coloured pixel in {} (pass --mask for a mask)",
                args.input.display()
            ));
        }
        mask
    };
    let (stages, result) = tracker.track_mask_staged(&coarse);
    if let Some(dir) = &args.dump {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        save(dir, "coarse.png", &coarse.to_gray())?;
        save(dir, "cleaned.png", &stages.cleaned.to_gray())?;
        save(dir, "skeleton.png", &stages.skeleton.to_gray())?;
        let selected = match &stages.selected {
            Some(m) => m.clone(),
            None => BinaryMask::new(coarse.width(), coarse.height()).map_err(|e| e.to_string())?,
        };
        save(dir, "selected.png", &selected.to_gray())?;
        let overlay = render_overlay(
            &frame,
            stages.selected.as_ref().or(Some(&stages.cleaned)),
            Some(&stages.skeleton),
            result.as_ref().ok(),
            &OverlayStyle::default(),
        )
        .map_err(|e| e.to_string())?;
        let path = dir.join("overlay.png");
        overlay
            .save(&path)
            .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    }
    let tube = result.map_err(|e| e.to_string())?;
    if args.json {
        let text = serde_json::to_string_pretty(&tube).map_err(|e| e.to_string())?;
        println!("{text}");
    } else {
        println!(
            "tube: component {} | length {:.1} px | width {:.1} px | fit {:?}: a={:.6e} b={:.6e} c={:.6e} | curvature score {:.4} | ends {:?} -> {:?}",
            tube.label,
            tube.length_px,
            tube.width_px,
            tube.fit.axis,
            tube.fit.a,
            tube.fit.b,
            tube.fit.c,
            tube.curvature_score,
            tube.ends[0],
            tube.ends[1]
        );
    }
    Ok(())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("track_tube: {}", e.replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}
