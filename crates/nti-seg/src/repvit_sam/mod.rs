//! RepViT-SAM, the RACCT paper's coarse tube segmenter (Sec. III-A), in Rust: SAM with
//! its ViT image encoder replaced by RepViT (THU-MIG/RepViT, `sam/repvit_sam/`).
//!
//! - [`RepVitSam`]: the model, read from a safetensors file with the official state
//!   dict's tensor names (convert the released `repvit_sam.pt` with
//!   `scripts/convert_repvit_sam.py`; see `docs/seg.md`). Any
//!   missing, mis-shaped or unexpected tensor is an error that names it
//!   ([`SegError::CheckpointTensor`]).
//! - [`RepVitSam::embed_image`]: SAM's pre-processing (longest side to the input side
//!   with Pillow's bilinear filter, pixel mean/std, zero padding) and the RepViT encoder:
//!   a `256 × 64 × 64` embedding for the 1024-pixel official model.
//! - [`RepVitSam::predict`]: the prompt encoder (box, points, optional low-resolution
//!   mask) and the two-way-transformer mask decoder, with three multimask outputs or
//!   one mask and their IoU predictions, and the post-processing (upsampling, crop,
//!   resize to the frame, threshold at 0).
//! - [`RepVitSamSegmenter`]: a [`CoarseSegmenter`](crate::CoarseSegmenter) that prompts
//!   the model with a box that follows the tube from frame to frame ([`TrackingPrompt`]).
//!
//! The encoder runs on the CPU with Candle's gemm and its own depthwise kernels (batch
//! norms folded in at load time); the prompt encoder and decoder are Candle modules.
//! `tests/repvit_sam.rs` checks all of it against the published PyTorch code
//! (`scripts/make_repvit_sam_goldens.py`).

mod image_encoder;
mod kernels;
mod mask_decoder;
mod prompt_encoder;
mod segmenter;
mod transformer;
pub mod transforms;
mod weights;

use candle_core::{Device, Tensor};
use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::{BinaryMask, SegError};
use image_encoder::ImageEncoder;
use mask_decoder::MaskDecoder;
pub use prompt_encoder::PointLabel;
use prompt_encoder::PromptEncoder;
pub use segmenter::{InitialBox, RepVitSamSegmenter, TrackingPrompt};
pub use weights::Checkpoint;
use weights::Weights;

pub(crate) fn candle_err(e: candle_core::Error) -> SegError {
    SegError::Model(e.to_string())
}

/// One row of RepViT's block table (`[k, t, c, SE, HS, s]` in `repvit.py`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(from = "[usize; 6]", into = "[usize; 6]")]
pub struct RepVitBlockConfig {
    /// Depthwise kernel side of a downsampling block (3).
    pub kernel: usize,
    /// Expansion ratio of the channel mixer (2; the reference requires 2).
    pub expand: usize,
    /// Output channels (rounded to a multiple of 8).
    pub channels: usize,
    /// Whether the block has a squeeze-excite.
    pub squeeze_excite: bool,
    /// The reference's "hard swish" flag; RepViT-SAM uses GELU either way.
    pub hard_swish: bool,
    /// 1, or 2 for a downsampling block (which keeps stride 1 at 320 input channels).
    pub stride: usize,
}

impl From<[usize; 6]> for RepVitBlockConfig {
    fn from(r: [usize; 6]) -> Self {
        Self {
            kernel: r[0],
            expand: r[1],
            channels: r[2],
            squeeze_excite: r[3] != 0,
            hard_swish: r[4] != 0,
            stride: r[5],
        }
    }
}

impl From<RepVitBlockConfig> for [usize; 6] {
    fn from(c: RepVitBlockConfig) -> Self {
        [
            c.kernel,
            c.expand,
            c.channels,
            usize::from(c.squeeze_excite),
            usize::from(c.hard_swish),
            c.stride,
        ]
    }
}

/// The shape of a RepViT-SAM model. [`RepVitSamConfig::default`] is the released
/// model (`build_sam_repvit`); the field names match `model.json` of the goldens.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RepVitSamConfig {
    /// Side of the square model input, pixels (1024).
    pub image_size: usize,
    /// RepViT's block table (the `repvit` model's 54 rows).
    pub encoder_cfgs: Vec<RepVitBlockConfig>,
    /// Width of the embedding, the prompts and the decoder (256).
    pub embed_dim: usize,
    /// Hidden channels of the mask-input encoder (16).
    pub mask_in_chans: usize,
    /// Two-way transformer blocks (2).
    pub decoder_depth: usize,
    /// Attention heads (8).
    pub decoder_heads: usize,
    /// Hidden width of the transformer's MLP (2048).
    pub decoder_mlp_dim: usize,
    /// Width reduction of the cross-attentions (2).
    pub attention_downsample_rate: usize,
    /// Masks of the multimask output (3).
    pub num_multimask_outputs: usize,
    /// Hidden width of the IoU head (256).
    pub iou_head_hidden_dim: usize,
}

impl Default for RepVitSamConfig {
    fn default() -> Self {
        let row = |c: usize, se: bool, hs: bool, s: usize| {
            RepVitBlockConfig::from([3, 2, c, usize::from(se), usize::from(hs), s])
        };
        let mut cfgs = Vec::new();
        // 80 channels: SE on every other block of the first six, then one without.
        for i in 0..7 {
            cfgs.push(row(80, i % 2 == 0 && i < 6, false, 1));
        }
        cfgs.push(row(160, false, false, 2));
        for i in 0..7 {
            cfgs.push(row(160, i % 2 == 0 && i < 6, false, 1));
        }
        cfgs.push(row(320, false, true, 2));
        for i in 0..34 {
            cfgs.push(row(320, i % 2 == 0 && i < 34, true, 1));
        }
        cfgs.push(row(320, false, true, 1));
        cfgs.push(row(640, false, true, 2));
        cfgs.push(row(640, true, true, 1));
        cfgs.push(row(640, false, true, 1));
        Self {
            image_size: 1024,
            encoder_cfgs: cfgs,
            embed_dim: 256,
            mask_in_chans: 16,
            decoder_depth: 2,
            decoder_heads: 8,
            decoder_mlp_dim: 2048,
            attention_downsample_rate: 2,
            num_multimask_outputs: 3,
            iou_head_hidden_dim: 256,
        }
    }
}

impl RepVitSamConfig {
    /// Reads a model shape from a JSON file (the `model.json` of
    /// `scripts/make_repvit_sam_goldens.py`; fields it lacks keep the released
    /// model's values, fields the config does not know are ignored).
    pub fn from_json_file(path: impl AsRef<std::path::Path>) -> Result<Self, SegError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| SegError::Checkpoint {
            path: path.display().to_string(),
            reason: format!("cannot read the model config: {e}"),
        })?;
        serde_json::from_str(&text).map_err(|e| SegError::Checkpoint {
            path: path.display().to_string(),
            reason: format!("not a model config: {e}"),
        })
    }

    /// Side of the square image embedding (`image_size / 16`).
    pub fn embedding_side(&self) -> usize {
        self.image_size / 16
    }

    /// Side of the low-resolution mask logits (`4 × embedding_side`).
    pub fn low_res_side(&self) -> usize {
        4 * self.embedding_side()
    }

    fn validate(&self) -> Result<(), SegError> {
        let bad = |m: String| Err(SegError::Config(m));
        if self.image_size == 0 || !self.image_size.is_multiple_of(16) {
            return bad(format!(
                "image_size {} must be a positive multiple of 16",
                self.image_size
            ));
        }
        if self.embed_dim == 0 || !self.embed_dim.is_multiple_of(8) {
            return bad(format!(
                "embed_dim {} must be a multiple of 8",
                self.embed_dim
            ));
        }
        if self.mask_in_chans < 4 || !self.mask_in_chans.is_multiple_of(4) {
            return bad(format!(
                "mask_in_chans {} must be a multiple of 4",
                self.mask_in_chans
            ));
        }
        if self.num_multimask_outputs == 0 {
            return bad("num_multimask_outputs must be at least 1".into());
        }
        if self.attention_downsample_rate == 0 {
            return bad("attention_downsample_rate must be at least 1".into());
        }
        // Stem /4, then each downsampling block /2 (none where the input width is 320).
        let mut stride = 4;
        let mut width = self.encoder_cfgs.first().map_or(0, |c| c.channels);
        for c in &self.encoder_cfgs {
            if c.stride == 2 && width != 320 {
                stride *= 2;
            }
            width = image_encoder::make_divisible(c.channels as f64, 8);
        }
        if stride != 16 {
            return bad(format!(
                "the encoder table downsamples by {stride}, SAM's decoder needs 16"
            ));
        }
        Ok(())
    }
}

/// The RepViT-SAM model.
#[derive(Debug, Clone)]
pub struct RepVitSam {
    config: RepVitSamConfig,
    encoder: ImageEncoder,
    prompt_encoder: PromptEncoder,
    mask_decoder: MaskDecoder,
    device: Device,
}

/// The image embedding of one frame, with the sizes post-processing needs.
#[derive(Debug, Clone)]
pub struct ImageEmbedding {
    embedding: Tensor,
    frame_size: (u32, u32),
    resized_size: (u32, u32),
}

impl ImageEmbedding {
    /// The embedding, `1 × embed_dim × side × side`.
    pub fn tensor(&self) -> &Tensor {
        &self.embedding
    }

    /// The frame's `(width, height)`.
    pub fn frame_size(&self) -> (u32, u32) {
        self.frame_size
    }

    /// The `(width, height)` the frame was resized to before padding.
    pub fn resized_size(&self) -> (u32, u32) {
        self.resized_size
    }
}

/// A prompt in frame pixel coordinates (`x` right, `y` down), as `SamPredictor.predict`
/// takes it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Prompt {
    /// Points and their labels.
    pub points: Vec<([f32; 2], PointLabel)>,
    /// A box `[x0, y0, x1, y1]`.
    pub box_xyxy: Option<[f32; 4]>,
    /// Low-resolution mask logits from an earlier prediction (`low_res_side²` values),
    /// row-major.
    pub mask_logits: Option<Vec<f32>>,
}

impl Prompt {
    /// A box prompt.
    pub fn from_box(box_xyxy: [f32; 4]) -> Self {
        Self {
            box_xyxy: Some(box_xyxy),
            ..Self::default()
        }
    }
}

/// The decoder's output for one prompt.
#[derive(Debug, Clone)]
pub struct Prediction {
    /// Low-resolution logits, `count × low_res_side × low_res_side`, row-major.
    pub low_res_logits: Vec<f32>,
    /// Side of the low-resolution logits (256 for the official model).
    pub low_res_side: usize,
    /// Predicted IoU of each mask.
    pub iou_predictions: Vec<f32>,
    /// The masks at the frame's size (logits > 0).
    pub masks: Vec<BinaryMask>,
}

impl Prediction {
    /// Index of the mask with the highest predicted IoU (the first on ties).
    pub fn best(&self) -> usize {
        let mut best = 0;
        for (i, &v) in self.iou_predictions.iter().enumerate() {
            if v > self.iou_predictions[best] {
                best = i;
            }
        }
        best
    }

    /// Low-resolution logits of mask `i`.
    pub fn low_res(&self, i: usize) -> &[f32] {
        let n = self.low_res_side * self.low_res_side;
        &self.low_res_logits[i * n..(i + 1) * n]
    }
}

impl RepVitSam {
    /// Loads the released model ([`RepVitSamConfig::default`]) from a converted
    /// safetensors file.
    pub fn load(path: impl AsRef<std::path::Path>) -> Result<Self, SegError> {
        Self::load_with_config(path, RepVitSamConfig::default())
    }

    /// Loads a model from `path`: a converted checkpoint of the released shape, or a
    /// directory holding `weights.safetensors` and the `model.json` of its shape (the
    /// layout `scripts/make_repvit_sam_goldens.py` writes, e.g. `testdata/repvit_sam`).
    pub fn open(path: impl AsRef<std::path::Path>) -> Result<Self, SegError> {
        let path = path.as_ref();
        if path.is_dir() {
            let config = RepVitSamConfig::from_json_file(path.join("model.json"))?;
            Self::load_with_config(path.join("weights.safetensors"), config)
        } else {
            Self::load(path)
        }
    }

    /// Loads a model of shape `config` from a safetensors file.
    pub fn load_with_config(
        path: impl AsRef<std::path::Path>,
        config: RepVitSamConfig,
    ) -> Result<Self, SegError> {
        Self::from_checkpoint(&Checkpoint::open(path)?, config)
    }

    /// Builds the model from a checkpoint: every tensor the model reads must be there
    /// with its shape, and every tensor under `image_encoder.`, `prompt_encoder.` and
    /// `mask_decoder.` must be one the model reads.
    pub fn from_checkpoint(ckpt: &Checkpoint, config: RepVitSamConfig) -> Result<Self, SegError> {
        config.validate()?;
        let device = Device::Cpu;
        let root = Weights::root(ckpt);
        let encoder = ImageEncoder::load(&root.pp("image_encoder"), &config)?;
        let prompt_encoder = PromptEncoder::load(&root.pp("prompt_encoder"), &config, &device)?;
        let mask_decoder = MaskDecoder::load(&root.pp("mask_decoder"), &config, &device)?;
        ckpt.check_all_used(&["image_encoder.", "prompt_encoder.", "mask_decoder."])?;
        Ok(Self {
            config,
            encoder,
            prompt_encoder,
            mask_decoder,
            device,
        })
    }

    /// The model's shape.
    pub fn config(&self) -> &RepVitSamConfig {
        &self.config
    }

    /// `frame` resized so that its longest side is the model's input side (Pillow's
    /// bilinear filter, as `ResizeLongestSide.apply_image`).
    pub fn resize_frame(&self, frame: &RgbImage) -> Result<RgbImage, SegError> {
        let (w, h) = frame.dimensions();
        if w == 0 || h == 0 {
            return Err(SegError::EmptyImage {
                width: w,
                height: h,
            });
        }
        let side = self.config.image_size as u32;
        let (nh, nw) = transforms::preprocess_shape(h, w, side);
        if nh == 0 || nw == 0 {
            return Err(SegError::EmptyImage {
                width: nw,
                height: nh,
            });
        }
        Ok(transforms::resize_bilinear_pillow(frame, nw, nh))
    }

    /// The image embedding of `frame` (any size): resize, normalise, pad, encode.
    pub fn embed_image(&self, frame: &RgbImage) -> Result<ImageEmbedding, SegError> {
        let resized = self.resize_frame(frame)?;
        let side = self.config.image_size;
        let input = transforms::normalise_and_pad(&resized, side);
        let out = self.encoder.forward(&input);
        let g = self.config.embedding_side();
        let embedding = Tensor::from_vec(out.data, (1, out.channels, g, g), &self.device)
            .map_err(candle_err)?;
        Ok(ImageEmbedding {
            embedding,
            frame_size: frame.dimensions(),
            resized_size: resized.dimensions(),
        })
    }

    /// Masks for `prompt` on an embedded frame: three (multimask) or one, with their
    /// predicted IoUs and low-resolution logits.
    pub fn predict(
        &self,
        embedding: &ImageEmbedding,
        prompt: &Prompt,
        multimask: bool,
    ) -> Result<Prediction, SegError> {
        let (fw, fh) = embedding.frame_size;
        let (rw, rh) = embedding.resized_size;
        // `ResizeLongestSide.apply_coords`, in f64 as NumPy does.
        let (sx, sy) = (f64::from(rw) / f64::from(fw), f64::from(rh) / f64::from(fh));
        let finite = |v: f32, what: &'static str| {
            if v.is_finite() {
                Ok(v)
            } else {
                Err(SegError::NonFinite { what })
            }
        };
        let mut model_prompt = Prompt {
            points: Vec::with_capacity(prompt.points.len()),
            box_xyxy: None,
            mask_logits: prompt.mask_logits.clone(),
        };
        for &(p, label) in &prompt.points {
            let x = finite(p[0], "prompt point")?;
            let y = finite(p[1], "prompt point")?;
            model_prompt.points.push((
                [(f64::from(x) * sx) as f32, (f64::from(y) * sy) as f32],
                label,
            ));
        }
        if let Some(b) = prompt.box_xyxy {
            for v in b {
                finite(v, "prompt box")?;
            }
            model_prompt.box_xyxy = Some([
                (f64::from(b[0]) * sx) as f32,
                (f64::from(b[1]) * sy) as f32,
                (f64::from(b[2]) * sx) as f32,
                (f64::from(b[3]) * sy) as f32,
            ]);
        }
        if let Some(m) = &prompt.mask_logits {
            if m.iter().any(|v| !v.is_finite()) {
                return Err(SegError::NonFinite {
                    what: "mask logits",
                });
            }
        }
        let (sparse, dense) = self.prompt_encoder.forward(&model_prompt, &self.device)?;
        let (low, iou) = self.mask_decoder.forward(
            &embedding.embedding,
            self.prompt_encoder.dense_pe(),
            &sparse,
            &dense,
            multimask,
        )?;
        let low_res_logits: Vec<f32> = low
            .flatten_all()
            .and_then(|t| t.to_vec1())
            .map_err(candle_err)?;
        let iou_predictions: Vec<f32> = iou
            .flatten_all()
            .and_then(|t| t.to_vec1())
            .map_err(candle_err)?;
        let side = self.config.low_res_side();
        let masks = low_res_logits
            .chunks_exact(side * side)
            .map(|plane| {
                let logits = transforms::postprocess_logits(
                    plane,
                    side,
                    self.config.image_size,
                    (rh as usize, rw as usize),
                    (fh as usize, fw as usize),
                );
                BinaryMask::from_raw(fw, fh, logits.iter().map(|&v| u8::from(v > 0.0)).collect())
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Prediction {
            low_res_logits,
            low_res_side: side,
            iou_predictions,
            masks,
        })
    }
}
