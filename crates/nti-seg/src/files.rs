//! One image file in, results and files out: what the `track_tube` and
//! `segment_tube` examples run ([`track_file`], [`segment_file`]).

use std::io::Write;
use std::path::{Path, PathBuf};

use image::GrayImage;

use crate::overlay::{render_overlay, OverlayStyle};
use crate::source::{read_gray_limited, read_rgb_limited, FrameLimits};
use crate::{
    BinaryMask, CoarseSegmenter, PixelBox, SegError, SegmenterSpec, TrackerConfig, TubeObservation,
    TubeTracker,
};

/// What [`track_file`] reads and writes.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackFile {
    /// An RGB frame, or with `is_mask` a binary mask (non-zero = tube).
    pub input: PathBuf,
    /// `input` is a mask: coarse segmentation is skipped.
    pub is_mask: bool,
    /// Components of area ≤ this are removed (0: none); `None`: the tracker's default.
    pub min_area_px: Option<usize>,
    /// Caps checked against the file's header before decoding.
    pub limits: FrameLimits,
    /// Folder for coarse.png, cleaned.png, skeleton.png, selected.png and overlay.png.
    pub dump: Option<PathBuf>,
    /// The coarse segmenter.
    pub segmenter: SegmenterSpec,
    /// RepViT-SAM's box (frame pixels); `None`: the HSV mask's box grown by 24 px.
    pub prompt_box: Option<PixelBox>,
    /// Print the [`TubeObservation`] as pretty JSON instead of one line.
    pub json: bool,
}

/// Tracks the tube in one image file: the coarse mask (or the mask file), the
/// tracker's five steps, the stage images into `job.dump`, and the tube written to
/// `out` (one line, or JSON). A frame in which coarse segmentation finds nothing, and
/// a frame without a tube, are errors (the stage images are written first).
pub fn track_file(job: &TrackFile, out: &mut dyn Write) -> Result<TubeObservation, SegError> {
    let mut config = TrackerConfig::default();
    if let Some(n) = job.min_area_px {
        config.max_small_area_px = n;
    }
    let segmenter = job.segmenter.build(&config.segmenter, job.prompt_box)?;
    let tracker = TubeTracker::new(config);
    let frame = read_rgb_limited(&job.input, &job.limits)?;
    let coarse = if job.is_mask {
        BinaryMask::from_gray(&read_gray_limited(&job.input, &job.limits)?)?
    } else {
        let mask = segmenter.segment(&frame)?;
        if mask.count() == 0 {
            return Err(SegError::NothingSegmented {
                path: job.input.display().to_string(),
            });
        }
        mask
    };
    let (stages, result) = tracker.track_mask_staged(&coarse);
    if let Some(dir) = &job.dump {
        std::fs::create_dir_all(dir).map_err(|e| write_error(dir, e))?;
        save(dir, "coarse.png", &coarse.to_gray())?;
        save(dir, "cleaned.png", &stages.cleaned.to_gray())?;
        save(dir, "skeleton.png", &stages.skeleton.to_gray())?;
        let selected = match &stages.selected {
            Some(m) => m.clone(),
            None => BinaryMask::new(coarse.width(), coarse.height())?,
        };
        save(dir, "selected.png", &selected.to_gray())?;
        let overlay = render_overlay(
            &frame,
            stages.selected.as_ref().or(Some(&stages.cleaned)),
            Some(&stages.skeleton),
            result.as_ref().ok(),
            &OverlayStyle::default(),
        )?;
        let path = dir.join("overlay.png");
        overlay.save(&path).map_err(|e| write_error(&path, e))?;
    }
    let tube = result?;
    let text = if job.json {
        serde_json::to_string_pretty(&tube).map_err(|e| write_error(Path::new("stdout"), e))?
    } else {
        tube_line(&tube)
    };
    writeln!(out, "{text}").map_err(|e| write_error(Path::new("stdout"), e))?;
    Ok(tube)
}

/// The tube in one line: component, length, width, fit, curvature score, ends.
pub fn tube_line(tube: &TubeObservation) -> String {
    format!(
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
    )
}

fn save(dir: &Path, name: &str, img: &GrayImage) -> Result<(), SegError> {
    let path = dir.join(name);
    img.save(&path).map_err(|e| write_error(&path, e))
}

fn write_error(path: &Path, e: impl std::fmt::Display) -> SegError {
    SegError::Write {
        path: path.display().to_string(),
        reason: e.to_string(),
    }
}

#[cfg(feature = "repvit-sam")]
pub use sam::{parse_box_xyxy, segment_file, SegmentFile};

#[cfg(feature = "repvit-sam")]
mod sam {
    use super::*;
    use crate::repvit_sam::{Prediction, Prompt, RepVitSam, RepVitSamConfig};
    use std::time::Instant;

    /// What [`segment_file`] reads and writes.
    #[derive(Debug, Clone, PartialEq)]
    pub struct SegmentFile {
        /// A converted RepViT-SAM checkpoint (safetensors).
        pub checkpoint: PathBuf,
        /// The model's shape as JSON (`model.json` of the goldens); `None`: the
        /// released model.
        pub config: Option<PathBuf>,
        /// The frame.
        pub image: PathBuf,
        /// The box prompt `[x0, y0, x1, y1]`, frame pixels.
        pub box_xyxy: [f32; 4],
        /// Where the mask with the highest predicted IoU goes (PNG, 0/255).
        pub out: PathBuf,
        /// Where `low_res_logits` (n×256×256 f32), `iou_predictions` (n f32) and
        /// `masks` (n×H×W u8 0/1) go (safetensors), if anywhere.
        pub logits_out: Option<PathBuf>,
        /// Runs of the encoder and of the decoder to time (0: none); the medians
        /// are written to `out`.
        pub time_runs: usize,
    }

    /// `X0,Y0,X1,Y1` as four finite numbers with `X0 <= X1` and `Y0 <= Y1`.
    pub fn parse_box_xyxy(s: &str) -> Result<[f32; 4], SegError> {
        let v: Vec<f32> = s
            .split(',')
            .map(|p| p.trim().parse::<f32>())
            .collect::<Result<_, _>>()
            .map_err(|_| SegError::Config(format!("not four numbers X0,Y0,X1,Y1: {s}")))?;
        match v.as_slice() {
            &[x0, y0, x1, y1] if v.iter().all(|x| x.is_finite()) && x0 <= x1 && y0 <= y1 => {
                Ok([x0, y0, x1, y1])
            }
            _ => Err(SegError::Config(format!(
                "want four finite numbers X0,Y0,X1,Y1 with X0<=X1, Y0<=Y1: {s}"
            ))),
        }
    }

    /// Segments one frame with RepViT-SAM and a box prompt (multimask output): the
    /// best mask to `job.out`, the logits file, a line per file written to `out`,
    /// and with `job.time_runs` the medians of the image encoder and of the prompt
    /// encoder + mask decoder. A missing, mis-shaped or truncated tensor is an
    /// error naming it.
    pub fn segment_file(job: &SegmentFile, out: &mut dyn Write) -> Result<(), SegError> {
        let config = match &job.config {
            Some(path) => RepVitSamConfig::from_json_file(path)?,
            None => RepVitSamConfig::default(),
        };
        let model = RepVitSam::load_with_config(&job.checkpoint, config)?;
        let frame = read_rgb_limited(&job.image, &FrameLimits::DEFAULT)?;
        let embedding = model.embed_image(&frame)?;
        let prompt = Prompt::from_box(job.box_xyxy);
        let prediction = model.predict(&embedding, &prompt, true)?;
        let best = prediction.best();
        let mask = &prediction.masks[best];
        mask.to_gray()
            .save(&job.out)
            .map_err(|e| write_error(&job.out, e))?;
        let stdout = |e: std::io::Error| write_error(Path::new("stdout"), e);
        writeln!(
            out,
            "{}: mask {} of {} (IoU predictions {:?}), {} of {} pixels",
            job.out.display(),
            best,
            prediction.masks.len(),
            prediction.iou_predictions,
            mask.count(),
            mask.width() as usize * mask.height() as usize
        )
        .map_err(stdout)?;
        if let Some(path) = &job.logits_out {
            save_logits(&prediction, frame.width(), frame.height(), path)?;
            writeln!(
                out,
                "{}: low_res_logits, iou_predictions, masks",
                path.display()
            )
            .map_err(stdout)?;
        }
        if job.time_runs > 0 {
            let side = model.config().image_size;
            let runs = job.time_runs;
            let enc = median_ms(runs, || model.embed_image(&frame).map(|_| ()))?;
            let dec = median_ms(runs, || {
                model.predict(&embedding, &prompt, true).map(|_| ())
            })?;
            let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
            let threads = rayon::current_num_threads();
            writeln!(
                out,
                "nti (Candle) threads {threads}: image encoder {enc:.1} ms (resize + normalise + encode), \
                 prompt + mask decoder + post-processing {dec:.1} ms at {side}x{side} (median of {runs}); \
                 loadavg {}",
                load.trim()
            )
            .map_err(stdout)?;
        }
        Ok(())
    }

    /// `low_res_logits`, `iou_predictions` and `masks` of a prediction on a
    /// `width × height` frame, as safetensors.
    fn save_logits(
        prediction: &Prediction,
        width: u32,
        height: u32,
        path: &Path,
    ) -> Result<(), SegError> {
        let dev = candle_core::Device::Cpu;
        let (side, n) = (prediction.low_res_side, prediction.masks.len());
        let (w, h) = (width as usize, height as usize);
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
            map.insert(name.to_owned(), t.map_err(crate::repvit_sam::candle_err)?);
        }
        candle_core::safetensors::save(&map, path).map_err(|e| write_error(path, e))
    }

    fn median_ms(
        runs: usize,
        mut f: impl FnMut() -> Result<(), SegError>,
    ) -> Result<f64, SegError> {
        let mut t = Vec::with_capacity(runs);
        for _ in 0..runs {
            let start = Instant::now();
            f()?;
            t.push(start.elapsed().as_secs_f64() * 1e3);
        }
        t.sort_by(f64::total_cmp);
        Ok(t[t.len() / 2])
    }
}
