//! The RepViT image encoder of RepViT-SAM (`sam/repvit_sam/modeling/repvit.py`): a
//! stride-4 convolutional stem, RepViT blocks (RepVGG-style depthwise token mixer,
//! optional squeeze-excite, a 1×1 GELU channel mixer), and SAM's neck (1×1 conv,
//! LayerNorm2d, 3×3 conv, LayerNorm2d) to 256 channels at 1/16 of the input.
//!
//! Loading folds every batch norm into its convolution and the RepVGG branches (3×3
//! depthwise, 1×1 depthwise, identity) into one 3×3 depthwise convolution, as the
//! reference's `fuse()` methods do; the forward pass then runs one convolution per
//! `Conv2d_BN`.

use super::kernels::{
    add_in_place, gelu_in_place, layer_norm_2d, BatchNorm, Conv, FeatureMap, SqueezeExcite,
};
use super::weights::Weights;
use super::{RepVitBlockConfig, RepVitSamConfig};
use crate::SegError;

/// Batch-norm epsilon (PyTorch's default).
const BN_EPS: f32 = 1e-5;
/// LayerNorm2d epsilon of the neck.
const LN2D_EPS: f32 = 1e-6;

/// RepViT's `_make_divisible(v, 8)`: the nearest multiple of 8, at least 8, and not
/// more than 10 % below `v`.
pub(crate) fn make_divisible(v: f64, divisor: usize) -> usize {
    let d = divisor as f64;
    let mut new_v = divisor.max(((v + d / 2.0) as usize / divisor) * divisor);
    if (new_v as f64) < 0.9 * v {
        new_v += divisor;
    }
    new_v
}

/// The squeeze-excite width timm gives `SqueezeExcite(channels, 0.25)`
/// (`make_divisible(channels / 4, 8, round_limit=0)`).
fn se_reduced(channels: usize) -> usize {
    let v = channels as f64 * 0.25;
    8usize.max(((v + 4.0) as usize / 8) * 8)
}

fn batch_norm(w: &Weights, channels: usize) -> Result<BatchNorm, SegError> {
    Ok(BatchNorm {
        weight: w.vec("weight", &[channels])?,
        bias: w.vec("bias", &[channels])?,
        running_mean: w.vec("running_mean", &[channels])?,
        running_var: w.vec("running_var", &[channels])?,
        eps: BN_EPS,
    })
}

/// RepViT's `Conv2d_BN` (`c`: a bias-free convolution, `bn`), folded.
fn conv_bn(
    w: &Weights,
    in_channels: usize,
    out_channels: usize,
    kernel: usize,
    stride: usize,
    depthwise: bool,
) -> Result<Conv, SegError> {
    let per = if depthwise { 1 } else { in_channels };
    let mut conv = Conv {
        weight: w
            .pp("c")
            .vec("weight", &[out_channels, per, kernel, kernel])?,
        bias: vec![0.0; out_channels],
        out_channels,
        in_channels,
        kernel,
        stride,
        pad: (kernel - 1) / 2,
        depthwise,
    };
    conv.fold_batch_norm(&batch_norm(&w.pp("bn"), out_channels)?);
    Ok(conv)
}

/// `RepVGGDW(ed)`: `bn(conv(x) + conv1(x) + x)` as one 3×3 depthwise convolution.
fn repvgg_dw(w: &Weights, channels: usize) -> Result<Conv, SegError> {
    let mut conv = conv_bn(&w.pp("conv"), channels, channels, 3, 1, true)?;
    let w1 = w.pp("conv1").vec("weight", &[channels, 1, 1, 1])?;
    let b1 = w.pp("conv1").vec("bias", &[channels])?;
    for c in 0..channels {
        // The 1×1 branch and the identity sit at the 3×3 kernel's centre.
        conv.weight[c * 9 + 4] += w1[c] + 1.0;
        conv.bias[c] += b1[c];
    }
    conv.fold_batch_norm(&batch_norm(&w.pp("bn"), channels)?);
    Ok(conv)
}

fn squeeze_excite(w: &Weights, channels: usize) -> Result<SqueezeExcite, SegError> {
    let reduced = se_reduced(channels);
    Ok(SqueezeExcite {
        fc1_weight: w.pp("fc1").vec("weight", &[reduced, channels, 1, 1])?,
        fc1_bias: w.pp("fc1").vec("bias", &[reduced])?,
        fc2_weight: w.pp("fc2").vec("weight", &[channels, reduced, 1, 1])?,
        fc2_bias: w.pp("fc2").vec("bias", &[channels])?,
        reduced,
    })
}

/// The 1×1 → GELU → 1×1 channel mixer, with or without the residual.
#[derive(Debug, Clone)]
struct ChannelMixer {
    expand: Conv,
    project: Conv,
    residual: bool,
}

impl ChannelMixer {
    fn load(
        w: &Weights,
        inp: usize,
        hidden: usize,
        oup: usize,
        residual: bool,
    ) -> Result<Self, SegError> {
        // `Residual(Sequential(..))` puts the layers under `m`.
        let seq = if residual { w.pp("m") } else { w.clone() };
        Ok(Self {
            expand: conv_bn(&seq.pp(0), inp, hidden, 1, 1, false)?,
            project: conv_bn(&seq.pp(2), hidden, oup, 1, 1, false)?,
            residual,
        })
    }

    fn forward(&self, x: FeatureMap) -> FeatureMap {
        let mut h = self.expand.forward(&x);
        gelu_in_place(&mut h.data);
        let mut y = self.project.forward(&h);
        if self.residual {
            add_in_place(&mut y.data, &x.data);
        }
        y
    }
}

/// `RepViTBlock`: token mixer (depthwise conv, optional squeeze-excite, and at a
/// downsampling block a 1×1 conv to the new width), then the channel mixer.
#[derive(Debug, Clone)]
struct RepVitBlock {
    depthwise: Conv,
    squeeze_excite: Option<SqueezeExcite>,
    /// The downsampling block's `token_mixer.2`.
    widen: Option<Conv>,
    channel_mixer: ChannelMixer,
}

impl RepVitBlock {
    fn load(w: &Weights, inp: usize, cfg: &RepVitBlockConfig) -> Result<(Self, usize), SegError> {
        let oup = make_divisible(cfg.channels as f64, 8);
        let hidden = make_divisible((inp * cfg.expand) as f64, 8);
        if hidden != 2 * inp {
            return Err(SegError::Config(format!(
                "RepViT block {inp} -> {oup}: hidden width {hidden} must be twice the input \
                 width (expand ratio 2)"
            )));
        }
        let tm = w.pp("token_mixer");
        let se = |i| {
            cfg.squeeze_excite
                .then(|| squeeze_excite(&tm.pp(i), inp))
                .transpose()
        };
        let block = if cfg.stride == 2 {
            // The reference keeps stride 1 where the input width is 320 (RepViT-SAM's
            // last stage), so that the embedding stays at 1/16.
            let stride = if inp != 320 { 2 } else { 1 };
            Self {
                depthwise: conv_bn(&tm.pp(0), inp, inp, cfg.kernel, stride, true)?,
                squeeze_excite: se(1)?,
                widen: Some(conv_bn(&tm.pp(2), inp, oup, 1, 1, false)?),
                channel_mixer: ChannelMixer::load(&w.pp("channel_mixer"), oup, 2 * oup, oup, true)?,
            }
        } else if cfg.stride == 1 {
            Self {
                depthwise: repvgg_dw(&tm.pp(0), inp)?,
                squeeze_excite: se(1)?,
                widen: None,
                channel_mixer: ChannelMixer::load(
                    &w.pp("channel_mixer"),
                    inp,
                    hidden,
                    oup,
                    inp == oup,
                )?,
            }
        } else {
            return Err(SegError::Config(format!(
                "RepViT block stride {} (1 or 2 expected)",
                cfg.stride
            )));
        };
        Ok((block, oup))
    }

    fn forward(&self, x: FeatureMap) -> FeatureMap {
        let mut t = self.depthwise.forward(&x);
        drop(x);
        if let Some(se) = &self.squeeze_excite {
            se.forward_in_place(&mut t);
        }
        if let Some(widen) = &self.widen {
            t = widen.forward(&t);
        }
        self.channel_mixer.forward(t)
    }
}

/// The RepViT image encoder with SAM's neck.
#[derive(Debug, Clone)]
pub(crate) struct ImageEncoder {
    stem: [Conv; 2],
    blocks: Vec<RepVitBlock>,
    neck_project: Conv,
    neck_norm1: (Vec<f32>, Vec<f32>),
    neck_conv: Conv,
    neck_norm2: (Vec<f32>, Vec<f32>),
}

impl ImageEncoder {
    /// Reads `image_encoder.*` for `config`.
    pub(crate) fn load(w: &Weights, config: &RepVitSamConfig) -> Result<Self, SegError> {
        let first = config
            .encoder_cfgs
            .first()
            .ok_or_else(|| SegError::Config("the encoder needs at least one block".into()))?;
        let stem_out = first.channels;
        let features = w.pp("features");
        let stem = [
            conv_bn(&features.pp(0).pp(0), 3, stem_out / 2, 3, 2, false)?,
            conv_bn(&features.pp(0).pp(2), stem_out / 2, stem_out, 3, 2, false)?,
        ];
        let mut blocks = Vec::with_capacity(config.encoder_cfgs.len());
        let mut width = stem_out;
        for (i, cfg) in config.encoder_cfgs.iter().enumerate() {
            let (block, out) = RepVitBlock::load(&features.pp(i + 1), width, cfg)?;
            blocks.push(block);
            width = out;
        }
        let dim = config.embed_dim;
        let neck = w.pp("neck");
        let plain = |name: usize, cin: usize, k: usize| -> Result<Conv, SegError> {
            Ok(Conv {
                weight: neck.pp(name).vec("weight", &[dim, cin, k, k])?,
                bias: vec![0.0; dim],
                out_channels: dim,
                in_channels: cin,
                kernel: k,
                stride: 1,
                pad: (k - 1) / 2,
                depthwise: false,
            })
        };
        let norm = |name: usize| -> Result<(Vec<f32>, Vec<f32>), SegError> {
            Ok((
                neck.pp(name).vec("weight", &[dim])?,
                neck.pp(name).vec("bias", &[dim])?,
            ))
        };
        Ok(Self {
            stem,
            blocks,
            neck_project: plain(0, width, 1)?,
            neck_norm1: norm(1)?,
            neck_conv: plain(2, dim, 3)?,
            neck_norm2: norm(3)?,
        })
    }

    /// The embedding (`embed_dim × S/16 × S/16`) of a normalised, padded `3 × S × S`
    /// image.
    pub(crate) fn forward(&self, image: &FeatureMap) -> FeatureMap {
        let mut x = self.stem[0].forward(image);
        gelu_in_place(&mut x.data);
        let mut x = self.stem[1].forward(&x);
        for block in &self.blocks {
            x = block.forward(x);
        }
        let mut x = self.neck_project.forward(&x);
        layer_norm_2d(&mut x, &self.neck_norm1.0, &self.neck_norm1.1, LN2D_EPS);
        let mut x = self.neck_conv.forward(&x);
        layer_norm_2d(&mut x, &self.neck_norm2.0, &self.neck_norm2.1, LN2D_EPS);
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn widths_follow_the_reference_rounding() {
        // RepViT's _make_divisible and timm's SE width for the official widths.
        assert_eq!(make_divisible(80.0, 8), 80);
        assert_eq!(make_divisible(160.0, 8), 160);
        assert_eq!(make_divisible(12.0, 8), 16);
        assert_eq!(make_divisible(3.0, 8), 8);
        assert_eq!(se_reduced(80), 24);
        assert_eq!(se_reduced(160), 40);
        assert_eq!(se_reduced(320), 80);
        assert_eq!(se_reduced(16), 8);
        assert_eq!(se_reduced(48), 16);
    }
}
