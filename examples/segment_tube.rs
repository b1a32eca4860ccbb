//! Segment the tube in one frame with RepViT-SAM and a box prompt.
//!
//! ```text
//! cargo run --release --example segment_tube -- --checkpoint W.safetensors --image FRAME.png \
//!     --box X0,Y0,X1,Y1 --out MASK.png [--logits-out F.safetensors] [--config MODEL.json] [--time N]
//! ```
//!
//! W.safetensors is the released RepViT-SAM converted with
//! `scripts/convert_repvit_sam.py` (docs/segmentation-repvit-sam.md). The box is in frame
//! pixels. MASK.png is the multimask output with the highest predicted IoU (0/255);
//! the logits file holds `low_res_logits` (3×256×256 f32), `iou_predictions` (3 f32)
//! and `masks` (3×H×W u8 0/1). `--config` reads a model shape other than the released
//! one (the `model.json` of `scripts/make_repvit_sam_goldens.py`). `--time N` prints the
//! median of N runs of the image encoder and of the prompt encoder + mask decoder.
//! Errors (a missing, mis-shaped or truncated tensor is named) are one line on stderr
//! with a non-zero exit.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use nti_seg::repvit_sam::{Prompt, RepVitSam, RepVitSamConfig};
use nti_seg::source::{read_rgb_limited, FrameLimits};

const USAGE: &str = "usage: segment_tube --checkpoint W.safetensors --image FRAME.png \
    --box X0,Y0,X1,Y1 --out MASK.png [--logits-out F.safetensors] [--config MODEL.json] [--time N]";

struct Args {
    checkpoint: PathBuf,
    image: PathBuf,
    box_xyxy: [f32; 4],
    out: PathBuf,
    logits_out: Option<PathBuf>,
    config: Option<PathBuf>,
    time_runs: usize,
}

fn parse_box(s: &str) -> Result<[f32; 4], String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|p| p.trim().parse::<f32>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("--box: not four numbers X0,Y0,X1,Y1: {s}"))?;
    match v.as_slice() {
        &[x0, y0, x1, y1] if v.iter().all(|x| x.is_finite()) && x0 <= x1 && y0 <= y1 => {
            Ok([x0, y0, x1, y1])
        }
        _ => Err(format!(
            "--box: want four finite numbers X0,Y0,X1,Y1 with X0<=X1, Y0<=Y1: {s}"
        )),
    }
}

fn parse_args() -> Result<Args, String> {
    let (mut checkpoint, mut image, mut box_xyxy, mut out) = (None, None, None, None);
    let (mut logits_out, mut config, mut time_runs) = (None, None, 0);
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut value = || it.next().ok_or(format!("{arg} needs a value; {USAGE}"));
        match arg.as_str() {
            "--checkpoint" => checkpoint = Some(PathBuf::from(value()?)),
            "--image" => image = Some(PathBuf::from(value()?)),
            "--box" => box_xyxy = Some(parse_box(&value()?)?),
            "--out" => out = Some(PathBuf::from(value()?)),
            "--logits-out" => logits_out = Some(PathBuf::from(value()?)),
            "--config" => config = Some(PathBuf::from(value()?)),
            "--time" => {
                let v = value()?;
                time_runs = v.parse().map_err(|_| format!("--time: not a count: {v}"))?;
            }
            "-h" | "--help" => return Err(USAGE.to_owned()),
            s => return Err(format!("unknown argument {s}; {USAGE}")),
        }
    }
    fn need<T>(v: Option<T>, name: &str) -> Result<T, String> {
        v.ok_or(format!("{name} is required; {USAGE}"))
    }
    Ok(Args {
        checkpoint: need(checkpoint, "--checkpoint")?,
        image: need(image, "--image")?,
        box_xyxy: need(box_xyxy, "--box")?,
        out: need(out, "--out")?,
        logits_out,
        config,
        time_runs,
    })
}

fn median_ms(runs: usize, mut f: impl FnMut() -> Result<(), String>) -> Result<f64, String> {
    let mut t = Vec::with_capacity(runs);
    for _ in 0..runs {
        let start = Instant::now();
        f()?;
        t.push(start.elapsed().as_secs_f64() * 1e3);
    }
    t.sort_by(f64::total_cmp);
    Ok(t[t.len() / 2])
}

fn run() -> Result<(), String> {
    let args = parse_args()?;
    let config = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
            serde_json::from_str::<RepVitSamConfig>(&text)
                .map_err(|e| format!("{}: not a model config: {e}", path.display()))?
        }
        None => RepVitSamConfig::default(),
    };
    let model = RepVitSam::load_with_config(&args.checkpoint, config).map_err(|e| e.to_string())?;
    let frame = read_rgb_limited(&args.image, &FrameLimits::DEFAULT).map_err(|e| e.to_string())?;
    let embedding = model.embed_image(&frame).map_err(|e| e.to_string())?;
    let prompt = Prompt::from_box(args.box_xyxy);
    let prediction = model
        .predict(&embedding, &prompt, true)
        .map_err(|e| e.to_string())?;
    let best = prediction.best();
    let mask = &prediction.masks[best];
    mask.to_gray()
        .save(&args.out)
        .map_err(|e| format!("cannot write {}: {e}", args.out.display()))?;
    println!(
        "{}: mask {} of {} (IoU predictions {:?}), {} of {} pixels",
        args.out.display(),
        best,
        prediction.masks.len(),
        prediction.iou_predictions,
        mask.count(),
        mask.width() as usize * mask.height() as usize
    );
    if let Some(path) = &args.logits_out {
        let dev = candle_core::Device::Cpu;
        let (side, n) = (prediction.low_res_side, prediction.masks.len());
        let (w, h) = (frame.width() as usize, frame.height() as usize);
        let masks: Vec<u8> = prediction
            .masks
            .iter()
            .flat_map(|m| m.as_raw().iter().copied())
            .collect();
        let tensors = [
            (
                "low_res_logits",
                candle_core::Tensor::from_vec(
                    prediction.low_res_logits.clone(),
                    (n, side, side),
                    &dev,
                ),
            ),
            (
                "iou_predictions",
                candle_core::Tensor::from_vec(prediction.iou_predictions.clone(), n, &dev),
            ),
            (
                "masks",
                candle_core::Tensor::from_vec(masks, (n, h, w), &dev),
            ),
        ];
        let mut map = std::collections::HashMap::new();
        for (name, t) in tensors {
            map.insert(name.to_owned(), t.map_err(|e| e.to_string())?);
        }
        candle_core::safetensors::save(&map, path)
            .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        println!("{}: low_res_logits, iou_predictions, masks", path.display());
    }
    if args.time_runs > 0 {
        let side = model.config().image_size;
        let enc = median_ms(args.time_runs, || {
            model
                .embed_image(&frame)
                .map(|_| ())
                .map_err(|e| e.to_string())
        })?;
        let dec = median_ms(args.time_runs, || {
            model
                .predict(&embedding, &prompt, true)
                .map(|_| ())
                .map_err(|e| e.to_string())
        })?;
        let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
        println!(
            "nti (Candle) threads {}: image encoder {enc:.1} ms (resize + normalise + encode), \
             prompt + mask decoder + post-processing {dec:.1} ms at {side}x{side} (median of {}); \
             loadavg {}",
            rayon_threads(),
            args.time_runs,
            load.trim()
        );
    }
    Ok(())
}

fn rayon_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("segment_tube: {}", e.replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}
