//! SAM's mask decoder (`modeling/mask_decoder.py`): an IoU token and four mask tokens
//! join the prompt tokens in the two-way transformer; the image tokens are upscaled ×4
//! by two transposed convolutions, each mask token's hypernetwork MLP turns it into
//! per-pixel weights, and an MLP on the IoU token predicts each mask's quality.

use candle_core::{Device, Module, Tensor};
use candle_nn::Linear;

use super::transformer::{linear, TwoWayTransformer};
use super::weights::Weights;
use super::{candle_err, RepVitSamConfig};
use crate::SegError;

/// SAM's `MLP`: linear layers with ReLU between them.
#[derive(Debug, Clone)]
struct Mlp {
    layers: Vec<Linear>,
}

impl Mlp {
    fn load(
        w: &Weights,
        input: usize,
        hidden: usize,
        output: usize,
        depth: usize,
        device: &Device,
    ) -> Result<Self, SegError> {
        let mut dims = vec![input];
        dims.extend(std::iter::repeat_n(hidden, depth.saturating_sub(1)));
        dims.push(output);
        let layers = dims
            .windows(2)
            .enumerate()
            .map(|(i, io)| linear(&w.pp("layers").pp(i), io[0], io[1], device))
            .collect::<Result<_, _>>()?;
        Ok(Self { layers })
    }

    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let mut x = x.clone();
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(&x)?;
            if i + 1 < self.layers.len() {
                x = x.relu()?;
            }
        }
        Ok(x)
    }
}

/// `ConvTranspose2d(kernel 2, stride 2)`: `weight` (in × out × 2 × 2) and `bias`.
#[derive(Debug, Clone)]
struct UpConv {
    /// `(out·4) × in`: row `(o, ky, kx)` holds the weights onto that output pixel.
    weight: Tensor,
    bias: Tensor,
    out: usize,
}

impl UpConv {
    fn load(w: &Weights, cin: usize, cout: usize, device: &Device) -> Result<Self, SegError> {
        let weight = w.tensor("weight", &[cin, cout, 2, 2], device)?;
        let weight = weight
            .reshape((cin, cout * 4))
            .and_then(|t| t.t())
            .and_then(|t| t.contiguous())
            .map_err(candle_err)?;
        let bias = w
            .tensor("bias", &[cout], device)?
            .reshape((1, cout, 1, 1))
            .map_err(candle_err)?;
        Ok(Self {
            weight,
            bias,
            out: cout,
        })
    }

    /// `1 × in × H × W` to `1 × out × 2H × 2W`: the kernel's four taps never overlap,
    /// so the convolution is one matrix product and a pixel shuffle.
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (b, c, h, w) = x.dims4()?;
        if b != 1 {
            candle_core::bail!("the upscaling takes one image at a time, got {b}");
        }
        let y = self.weight.matmul(&x.reshape((c, h * w))?)?;
        let y = y
            .reshape((self.out, 2, 2, h, w))?
            .permute((0, 3, 1, 4, 2))?
            .reshape((1, self.out, 2 * h, 2 * w))?;
        y.broadcast_add(&self.bias)
    }
}

/// SAM's `LayerNorm2d` on a Candle tensor (`B × C × H × W`, over C, ε = 1e-6).
fn layer_norm_2d(x: &Tensor, weight: &Tensor, bias: &Tensor) -> candle_core::Result<Tensor> {
    let u = x.mean_keepdim(1)?;
    let xc = x.broadcast_sub(&u)?;
    let s = xc.sqr()?.mean_keepdim(1)?;
    let xn = xc.broadcast_div(&(s + 1e-6)?.sqrt()?)?;
    xn.broadcast_mul(weight)?.broadcast_add(bias)
}

/// The mask decoder's weights.
#[derive(Debug, Clone)]
pub(crate) struct MaskDecoder {
    /// `iou_token.weight` and `mask_tokens.weight`, stacked: `(1 + masks) × C`.
    output_tokens: Tensor,
    transformer: TwoWayTransformer,
    upscale1: UpConv,
    upscale_norm: (Tensor, Tensor),
    upscale2: UpConv,
    hypernetworks: Vec<Mlp>,
    iou_head: Mlp,
}

impl MaskDecoder {
    /// Reads `mask_decoder.*`.
    pub(crate) fn load(
        w: &Weights,
        config: &RepVitSamConfig,
        device: &Device,
    ) -> Result<Self, SegError> {
        let d = config.embed_dim;
        let masks = config.num_multimask_outputs + 1;
        let iou = w.pp("iou_token").tensor("weight", &[1, d], device)?;
        let tokens = w.pp("mask_tokens").tensor("weight", &[masks, d], device)?;
        let output_tokens = Tensor::cat(&[&iou, &tokens], 0).map_err(candle_err)?;
        let up = w.pp("output_upscaling");
        let norm_w = up
            .pp(1)
            .tensor("weight", &[d / 4], device)?
            .reshape((1, d / 4, 1, 1))
            .map_err(candle_err)?;
        let norm_b = up
            .pp(1)
            .tensor("bias", &[d / 4], device)?
            .reshape((1, d / 4, 1, 1))
            .map_err(candle_err)?;
        let hypernetworks = (0..masks)
            .map(|i| {
                Mlp::load(
                    &w.pp("output_hypernetworks_mlps").pp(i),
                    d,
                    d,
                    d / 8,
                    3,
                    device,
                )
            })
            .collect::<Result<_, _>>()?;
        Ok(Self {
            output_tokens,
            transformer: TwoWayTransformer::load(&w.pp("transformer"), config, device)?,
            upscale1: UpConv::load(&up.pp(0), d, d / 4, device)?,
            upscale_norm: (norm_w, norm_b),
            upscale2: UpConv::load(&up.pp(3), d / 4, d / 8, device)?,
            hypernetworks,
            iou_head: Mlp::load(
                &w.pp("iou_prediction_head"),
                d,
                config.iou_head_hidden_dim,
                masks,
                3,
                device,
            )?,
        })
    }

    /// Low-resolution mask logits (`1 × M × 4H × 4W`) and IoU predictions (`1 × M`):
    /// the three multimask outputs when `multimask`, else the single mask.
    pub(crate) fn forward(
        &self,
        image_embedding: &Tensor,
        image_pe: &Tensor,
        sparse: &Tensor,
        dense: &Tensor,
        multimask: bool,
    ) -> Result<(Tensor, Tensor), SegError> {
        let run = || -> candle_core::Result<(Tensor, Tensor)> {
            let n_masks = self.hypernetworks.len();
            let tokens = Tensor::cat(&[&self.output_tokens.unsqueeze(0)?, sparse], 1)?;
            let src = (image_embedding + dense)?;
            let (_, c, h, w) = src.dims4()?;
            let (hs, src) = self
                .transformer
                .forward(&src, image_pe, &tokens)
                .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
            let iou_token = hs.narrow(1, 0, 1)?.squeeze(1)?;
            let src = src.transpose(1, 2)?.reshape((1, c, h, w))?;
            let up = self.upscale1.forward(&src)?;
            let up = layer_norm_2d(&up, &self.upscale_norm.0, &self.upscale_norm.1)?.gelu_erf()?;
            let up = self.upscale2.forward(&up)?.gelu_erf()?;
            let hyper = (0..n_masks)
                .map(|i| {
                    let token = hs.narrow(1, 1 + i, 1)?.squeeze(1)?;
                    self.hypernetworks[i].forward(&token)
                })
                .collect::<candle_core::Result<Vec<_>>>()?;
            let hyper = Tensor::stack(&hyper, 1)?;
            let (_, uc, uh, uw) = up.dims4()?;
            let masks = hyper
                .matmul(&up.reshape((1, uc, uh * uw))?)?
                .reshape((1, n_masks, uh, uw))?;
            let iou = self.iou_head.forward(&iou_token)?;
            let (first, count) = if multimask { (1, n_masks - 1) } else { (0, 1) };
            Ok((
                masks.narrow(1, first, count)?.contiguous()?,
                iou.narrow(1, first, count)?.contiguous()?,
            ))
        };
        run().map_err(candle_err)
    }
}
