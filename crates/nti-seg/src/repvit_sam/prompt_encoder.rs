//! SAM's prompt encoder (`modeling/prompt_encoder.py`): points and box corners as
//! random-Fourier positional encodings plus learned embeddings (sparse), an optional
//! low-resolution mask through a small convolutional net or a learned "no mask"
//! embedding (dense), and the dense positional encoding of the embedding grid.

use candle_core::{Device, Tensor};

use super::kernels::{gelu_in_place, layer_norm_2d, Conv, FeatureMap};
use super::weights::Weights;
use super::{candle_err, Prompt, RepVitSamConfig};
use crate::SegError;

/// A point's label (the reference's -1, 0 and 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PointLabel {
    /// A point on the object (label 1).
    Foreground,
    /// A point off the object (label 0).
    Background,
    /// Padding (label -1): "not a point".
    Padding,
}

/// The prompt encoder's weights.
#[derive(Debug, Clone)]
pub(crate) struct PromptEncoder {
    embed_dim: usize,
    /// Side of the model's square input, pixels.
    input_size: usize,
    /// Side of the square embedding grid.
    grid: usize,
    /// `pe_layer.positional_encoding_gaussian_matrix`, 2 × embed_dim/2, row-major.
    gaussian: Vec<f32>,
    /// `point_embeddings.{0..3}.weight`: negative, positive, box corner 1, corner 2.
    point_embeddings: [Vec<f32>; 4],
    not_a_point: Vec<f32>,
    no_mask: Tensor,
    /// `mask_downscaling` 0, 3, 6 and the LayerNorm2d gains/shifts 1 and 4.
    mask_convs: [Conv; 3],
    mask_norms: [(Vec<f32>, Vec<f32>); 2],
    dense_pe: Tensor,
}

impl PromptEncoder {
    /// Reads `prompt_encoder.*`.
    pub(crate) fn load(
        w: &Weights,
        config: &RepVitSamConfig,
        device: &Device,
    ) -> Result<Self, SegError> {
        let d = config.embed_dim;
        let emb = |name: &str| -> Result<Vec<f32>, SegError> { w.pp(name).vec("weight", &[1, d]) };
        let pts = w.pp("point_embeddings");
        let point_embeddings = [
            pts.pp(0).vec("weight", &[1, d])?,
            pts.pp(1).vec("weight", &[1, d])?,
            pts.pp(2).vec("weight", &[1, d])?,
            pts.pp(3).vec("weight", &[1, d])?,
        ];
        let gaussian = w
            .pp("pe_layer")
            .vec("positional_encoding_gaussian_matrix", &[2, d / 2])?;
        let md = w.pp("mask_downscaling");
        let c = config.mask_in_chans;
        let conv = |name: usize, cin: usize, cout: usize, k: usize| -> Result<Conv, SegError> {
            Ok(Conv {
                weight: md.pp(name).vec("weight", &[cout, cin, k, k])?,
                bias: md.pp(name).vec("bias", &[cout])?,
                out_channels: cout,
                in_channels: cin,
                kernel: k,
                stride: k,
                pad: 0,
                depthwise: false,
            })
        };
        let norm = |name: usize, ch: usize| -> Result<(Vec<f32>, Vec<f32>), SegError> {
            Ok((
                md.pp(name).vec("weight", &[ch])?,
                md.pp(name).vec("bias", &[ch])?,
            ))
        };
        let grid = config.image_size / 16;
        let mut this = Self {
            embed_dim: d,
            input_size: config.image_size,
            grid,
            gaussian,
            point_embeddings,
            not_a_point: emb("not_a_point_embed")?,
            no_mask: w.pp("no_mask_embed").tensor("weight", &[1, d], device)?,
            mask_convs: [
                conv(0, 1, c / 4, 2)?,
                conv(3, c / 4, c, 2)?,
                conv(6, c, d, 1)?,
            ],
            mask_norms: [norm(1, c / 4)?, norm(4, c)?],
            dense_pe: Tensor::zeros((1, 1), candle_core::DType::F32, device).map_err(candle_err)?,
        };
        // `get_dense_pe()`: the encoding of every grid cell's centre.
        let mut pe = vec![0f32; d * grid * grid];
        for y in 0..grid {
            for x in 0..grid {
                let v = this.encode([
                    (x as f32 + 0.5) / grid as f32,
                    (y as f32 + 0.5) / grid as f32,
                ]);
                for (ch, value) in v.into_iter().enumerate() {
                    pe[(ch * grid + y) * grid + x] = value;
                }
            }
        }
        this.dense_pe = Tensor::from_vec(pe, (1, d, grid, grid), device).map_err(candle_err)?;
        Ok(this)
    }

    /// `_pe_encoding` of a point normalised to `[0, 1]²`: `[sin 2π c·G, cos 2π c·G]`
    /// with `c = 2p − 1`.
    fn encode(&self, p: [f32; 2]) -> Vec<f32> {
        let half = self.embed_dim / 2;
        let (cx, cy) = (2.0 * p[0] - 1.0, 2.0 * p[1] - 1.0);
        let two_pi = (2.0 * std::f64::consts::PI) as f32;
        let mut out = vec![0f32; self.embed_dim];
        for j in 0..half {
            let v = two_pi * (cx * self.gaussian[j] + cy * self.gaussian[half + j]);
            out[j] = v.sin();
            out[half + j] = v.cos();
        }
        out
    }

    /// The dense positional encoding, `1 × embed_dim × grid × grid`.
    pub(crate) fn dense_pe(&self) -> &Tensor {
        &self.dense_pe
    }

    /// The sparse (`1 × N × embed_dim`) and dense (`1 × embed_dim × grid × grid`)
    /// embeddings of `prompt`, whose coordinates are in the model's input frame.
    pub(crate) fn forward(
        &self,
        prompt: &Prompt,
        device: &Device,
    ) -> Result<(Tensor, Tensor), SegError> {
        let d = self.embed_dim;
        let size = self.input_size as f32;
        let mut rows: Vec<f32> = Vec::new();
        let norm = |x: f32, y: f32| [(x + 0.5) / size, (y + 0.5) / size];
        let mut points: Vec<([f32; 2], PointLabel)> = prompt
            .points
            .iter()
            .map(|&(p, label)| (norm(p[0], p[1]), label))
            .collect();
        if !points.is_empty() && prompt.box_xyxy.is_none() {
            // The padding point sits at (0, 0), after the half-pixel shift.
            points.push(([0.0, 0.0], PointLabel::Padding));
        }
        for (p, label) in points {
            let mut e = self.encode(p);
            let add = match label {
                PointLabel::Padding => {
                    e.fill(0.0);
                    &self.not_a_point
                }
                PointLabel::Background => &self.point_embeddings[0],
                PointLabel::Foreground => &self.point_embeddings[1],
            };
            e.iter_mut().zip(add).for_each(|(a, b)| *a += b);
            rows.extend(e);
        }
        if let Some(b) = prompt.box_xyxy {
            for (corner, extra) in [(norm(b[0], b[1]), 2), (norm(b[2], b[3]), 3)] {
                let mut e = self.encode(corner);
                e.iter_mut()
                    .zip(&self.point_embeddings[extra])
                    .for_each(|(a, b)| *a += b);
                rows.extend(e);
            }
        }
        let n = rows.len() / d;
        let sparse = Tensor::from_vec(rows, (1, n, d), device).map_err(candle_err)?;
        let g = self.grid;
        let dense = match &prompt.mask_logits {
            Some(mask) => {
                let side = 4 * g;
                if mask.len() != side * side {
                    return Err(SegError::BufferSize {
                        expected: side * side,
                        actual: mask.len(),
                    });
                }
                let x = FeatureMap {
                    channels: 1,
                    height: side,
                    width: side,
                    data: mask.clone(),
                };
                let mut x = self.mask_convs[0].forward(&x);
                layer_norm_2d(&mut x, &self.mask_norms[0].0, &self.mask_norms[0].1, 1e-6);
                gelu_in_place(&mut x.data);
                let mut x = self.mask_convs[1].forward(&x);
                layer_norm_2d(&mut x, &self.mask_norms[1].0, &self.mask_norms[1].1, 1e-6);
                gelu_in_place(&mut x.data);
                let x = self.mask_convs[2].forward(&x);
                Tensor::from_vec(x.data, (1, d, g, g), device).map_err(candle_err)?
            }
            None => self
                .no_mask
                .reshape((1, d, 1, 1))
                .and_then(|t| t.broadcast_as((1, d, g, g)))
                .and_then(|t| t.contiguous())
                .map_err(candle_err)?,
        };
        Ok((sparse, dense))
    }
}
