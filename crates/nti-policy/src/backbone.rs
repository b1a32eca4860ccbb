//! Image feature extractors: ResNet-18 with frozen batch norm (torchvision's names,
//! `conv1`, `bn1`, `layer1.0.conv1`, …, `layer2.0.downsample.0`) and a small CNN.

use std::sync::Arc;

use candle_core::Tensor;
use candle_nn::{Init, VarBuilder};

use crate::config::BackboneConfig;
use crate::nn::fast;

/// Convolution weight (out, in, k, k) with He-normal (fan-out) init as torchvision.
fn conv_weight(
    out_c: usize,
    in_c: usize,
    k: usize,
    vb: &VarBuilder,
) -> candle_core::Result<Tensor> {
    let stdev = (2.0 / (out_c * k * k) as f64).sqrt();
    vb.get_with_hints(
        (out_c, in_c, k, k),
        "weight",
        Init::Randn { mean: 0.0, stdev },
    )
}

/// Batch norm with fixed statistics and affine terms (torchvision's
/// `FrozenBatchNorm2d`, eps 1e-5): `y = (x − mean) / sqrt(var + eps) · w + b`.
/// Its four tensors are buffers: stored in checkpoints, never trained.
pub(crate) struct FrozenBatchNorm {
    weight: Tensor,
    bias: Tensor,
    running_mean: Tensor,
    running_var: Tensor,
}

impl FrozenBatchNorm {
    fn new(c: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        Ok(FrozenBatchNorm {
            weight: vb.get_with_hints(c, "weight", Init::Const(1.0))?,
            bias: vb.get_with_hints(c, "bias", Init::Const(0.0))?,
            running_mean: vb.get_with_hints(c, "running_mean", Init::Const(0.0))?,
            running_var: vb.get_with_hints(c, "running_var", Init::Const(1.0))?,
        })
    }
}

impl FrozenBatchNorm {
    /// The per-channel `(scale, shift)` of `y = x · scale + shift`, detached.
    fn scale_shift(&self) -> candle_core::Result<(Tensor, Tensor)> {
        let scale = (self.weight.detach() / (self.running_var.detach() + 1e-5)?.sqrt()?)?;
        let shift = (self.bias.detach() - (self.running_mean.detach() * &scale)?)?;
        Ok((scale, shift))
    }

    /// `bn(conv2d(x, w))`, then a ReLU when `relu`: the batch norm folded into the
    /// convolution (`w · scale` per output channel, `shift` as its bias), so that one
    /// fused kernel does convolution, bias and ReLU. The kernel's gradient flows
    /// through the fold; the batch norm's buffers get none. `filters` keeps the
    /// kernel's Winograd transform between calls (3x3 stride-1 convolutions).
    fn conv(
        &self,
        x: &Tensor,
        w: &Tensor,
        stride: usize,
        pad: usize,
        relu: bool,
        filters: Option<&Arc<fast::WinogradFilters>>,
    ) -> candle_core::Result<Tensor> {
        let (scale, shift) = self.scale_shift()?;
        let c = scale.dim(0)?;
        if !fast::applies(x) {
            // Candle's stock ops, unfused: convolution, then batch norm.
            let y = x
                .conv2d(w, pad, stride, 1, 1)?
                .broadcast_mul(&scale.reshape((1, c, 1, 1))?)?
                .broadcast_add(&shift.reshape((1, c, 1, 1))?)?;
            return if relu { y.relu() } else { Ok(y) };
        }
        fast::conv2d_bn_act(x, w, &scale, &shift, stride, pad, relu, filters)
    }
}

/// 3x3, stride-2, padding-1 max-pool. Its input follows a ReLU (≥ 0), so zero padding
/// is exact. On the CPU a fused kernel ([`fast::max_pool_3x3_s2`]); elsewhere the
/// maximum of nine strided views, so that it has a backward pass (Candle's max-pool
/// backward needs kernel == stride).
fn max_pool_3x3_s2(x: &Tensor) -> candle_core::Result<Tensor> {
    if fast::applies(x) {
        return fast::max_pool_3x3_s2(x);
    }
    let (_, _, h, w) = x.dims4()?;
    let (ho, wo) = ((h - 1) / 2 + 1, (w - 1) / 2 + 1);
    // Pad so that every view of length 2·n starting at offset ≤ 2 fits.
    let x = x
        .pad_with_zeros(2, 1, 2 * ho + 1 - h)?
        .pad_with_zeros(3, 1, 2 * wo + 1 - w)?;
    let mut out: Option<Tensor> = None;
    for dy in 0..3 {
        let rows = x.narrow(2, dy, 2 * ho)?;
        let (b, c, _, wp) = rows.dims4()?;
        let rows = rows
            .reshape((b, c, ho, 2, wp))?
            .narrow(3, 0, 1)?
            .squeeze(3)?;
        for dx in 0..3 {
            let v = rows.narrow(3, dx, 2 * wo)?;
            let v = v.reshape((b, c, ho, wo, 2))?.narrow(4, 0, 1)?.squeeze(4)?;
            out = Some(match out {
                Some(m) => m.maximum(&v)?,
                None => v,
            });
        }
    }
    out.ok_or_else(|| candle_core::Error::Msg("empty max-pool window".into()))
}

/// torchvision's `BasicBlock`: two 3x3 convs with frozen BN and an identity or 1x1
/// `downsample` shortcut.
pub(crate) struct BasicBlock {
    conv1: Tensor,
    bn1: FrozenBatchNorm,
    conv2: Tensor,
    bn2: FrozenBatchNorm,
    downsample: Option<(Tensor, FrozenBatchNorm)>,
    stride: usize,
    /// The Winograd transforms of `conv1` (used when `stride` is 1) and `conv2`.
    filters: [Arc<fast::WinogradFilters>; 2],
}

impl BasicBlock {
    fn new(in_c: usize, out_c: usize, stride: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        let downsample = if stride != 1 || in_c != out_c {
            Some((
                conv_weight(out_c, in_c, 1, &vb.pp("downsample.0"))?,
                FrozenBatchNorm::new(out_c, vb.pp("downsample.1"))?,
            ))
        } else {
            None
        };
        Ok(BasicBlock {
            conv1: conv_weight(out_c, in_c, 3, &vb.pp("conv1"))?,
            bn1: FrozenBatchNorm::new(out_c, vb.pp("bn1"))?,
            conv2: conv_weight(out_c, out_c, 3, &vb.pp("conv2"))?,
            bn2: FrozenBatchNorm::new(out_c, vb.pp("bn2"))?,
            downsample,
            stride,
            filters: [
                Arc::new(fast::WinogradFilters::new()),
                Arc::new(fast::WinogradFilters::new()),
            ],
        })
    }

    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let [f1, f2] = &self.filters;
        let y = self
            .bn1
            .conv(x, &self.conv1, self.stride, 1, true, Some(f1))?;
        let y = self.bn2.conv(&y, &self.conv2, 1, 1, false, Some(f2))?;
        let shortcut = match &self.downsample {
            Some((w, bn)) => bn.conv(x, w, self.stride, 0, false, None)?,
            None => x.clone(),
        };
        fast::add_relu(&y, &shortcut)
    }
}

/// The feature extractor chosen by [`BackboneConfig`].
pub(crate) enum Backbone {
    ResNet18 {
        conv1: Tensor,
        bn1: FrozenBatchNorm,
        layers: Vec<BasicBlock>,
    },
    SmallCnn {
        convs: Vec<(Tensor, Tensor)>,
    },
}

impl Backbone {
    pub(crate) fn new(
        cfg: &BackboneConfig,
        in_channels: usize,
        vb: VarBuilder,
    ) -> candle_core::Result<Self> {
        match cfg {
            BackboneConfig::ResNet18 { base_width } => {
                let w = *base_width;
                let mut layers = Vec::new();
                let mut in_c = w;
                for (li, (out_c, stride)) in [(w, 1), (2 * w, 2), (4 * w, 2), (8 * w, 2)]
                    .into_iter()
                    .enumerate()
                {
                    let lvb = vb.pp(format!("layer{}", li + 1));
                    layers.push(BasicBlock::new(in_c, out_c, stride, lvb.pp("0"))?);
                    layers.push(BasicBlock::new(out_c, out_c, 1, lvb.pp("1"))?);
                    in_c = out_c;
                }
                Ok(Backbone::ResNet18 {
                    conv1: conv_weight(w, in_channels, 7, &vb.pp("conv1"))?,
                    bn1: FrozenBatchNorm::new(w, vb.pp("bn1"))?,
                    layers,
                })
            }
            BackboneConfig::SmallCnn { channels } => {
                let mut convs = Vec::new();
                let mut in_c = in_channels;
                for (i, &out_c) in channels.iter().enumerate() {
                    let cvb = vb.pp(format!("conv{i}"));
                    let w = conv_weight(out_c, in_c, 3, &cvb)?;
                    let b = cvb.get_with_hints(out_c, "bias", Init::Const(0.0))?;
                    convs.push((w, b));
                    in_c = out_c;
                }
                Ok(Backbone::SmallCnn { convs })
            }
        }
    }

    /// (B, C, H, W) image to its last feature map (B, C', H', W').
    pub(crate) fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        match self {
            Backbone::ResNet18 { conv1, bn1, layers } => {
                let y = bn1.conv(x, conv1, 2, 3, true, None)?;
                let mut y = max_pool_3x3_s2(&y)?;
                for block in layers {
                    y = block.forward(&y)?;
                }
                Ok(y)
            }
            Backbone::SmallCnn { convs } => {
                let mut y = x.clone();
                for (w, b) in convs {
                    y = fast::conv2d_bias_act(&y, w, b, 2, 1, true)?;
                }
                Ok(y)
            }
        }
    }
}

/// Whether a checkpoint tensor name is a frozen batch-norm buffer of the backbone.
pub(crate) fn is_frozen_batch_norm(name: &str) -> bool {
    name.contains(".backbone.") && (name.contains(".bn") || name.contains(".downsample.1."))
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device, Tensor};
    use candle_nn::{VarBuilder, VarMap};

    use super::*;
    use crate::nn::fast::{with_winograd_mode, WinogradMode};

    /// The full-width ResNet-18 (the paper's, 64 to 512 channels) with every 3x3
    /// stride-1 convolution as an F(4x4) Winograd one gives the im2col backbone's
    /// features within 1e-5 of their largest magnitude, with non-trivial frozen
    /// batch-norm statistics (13 Winograd convolutions in a row, 512-channel sums).
    #[test]
    fn full_width_resnet_features_agree_with_and_without_winograd() {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let net = Backbone::new(&BackboneConfig::ResNet18 { base_width: 64 }, 3, vb).unwrap();
        for (name, var) in varmap.data().lock().unwrap().iter() {
            if name.ends_with("running_var") || name.ends_with("running_mean") {
                let n = var.elem_count();
                let v: Vec<f32> = (0..n)
                    .map(|i| {
                        let s = ((i * 7 + name.len()) % 13) as f32 / 13.0;
                        if name.ends_with("running_var") {
                            0.5 + s
                        } else {
                            0.2 * (s - 0.5)
                        }
                    })
                    .collect();
                var.set(&Tensor::from_vec(v, n, &Device::Cpu).unwrap())
                    .unwrap();
            }
        }
        let n = 3 * 64 * 96;
        let image: Vec<f32> = (0..n)
            .map(|i| ((i as f32) * 0.37).sin() * 0.5 + 0.5)
            .collect();
        let image = Tensor::from_vec(image, (1, 3, 64, 96), &Device::Cpu).unwrap();
        let run = |mode| with_winograd_mode(mode, || net.forward(&image).unwrap());
        let (off, on) = (run(WinogradMode::Off), run(WinogradMode::Always(4)));
        use crate::nn::fast::testing::{max_diff, max_value};
        let scale = max_value(&off.abs().unwrap());
        let diff = max_diff(&on, &off);
        println!("largest feature {scale}, largest difference {diff:.2e}");
        assert!(scale > 0.0 && diff <= 1e-5 * scale, "{diff} of {scale}");
    }
}
