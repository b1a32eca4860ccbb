//! SAM's two-way transformer (`modeling/transformer.py`): prompt tokens and image
//! tokens attend to each other in each block (token self-attention, token→image
//! cross-attention, an MLP on the tokens, image→token cross-attention), then a final
//! token→image attention. Candle tensors, batch first (`B × N × C`).

use candle_core::{Device, Module, Tensor};
use candle_nn::{LayerNorm, Linear};

use super::weights::Weights;
use super::{candle_err, RepVitSamConfig};
use crate::SegError;

/// `nn.Linear(input, output)`: `weight` (output × input) and `bias`.
pub(crate) fn linear(
    w: &Weights,
    input: usize,
    output: usize,
    device: &Device,
) -> Result<Linear, SegError> {
    Ok(Linear::new(
        w.tensor("weight", &[output, input], device)?,
        Some(w.tensor("bias", &[output], device)?),
    ))
}

/// `nn.LayerNorm(dim)` (ε = 1e-5).
fn layer_norm(w: &Weights, dim: usize, device: &Device) -> Result<LayerNorm, SegError> {
    Ok(LayerNorm::new(
        w.tensor("weight", &[dim], device)?,
        w.tensor("bias", &[dim], device)?,
        1e-5,
    ))
}

/// Multi-head attention whose projections may shrink the width by a downsample rate.
#[derive(Debug, Clone)]
struct Attention {
    q_proj: Linear,
    k_proj: Linear,
    v_proj: Linear,
    out_proj: Linear,
    heads: usize,
}

impl Attention {
    fn load(
        w: &Weights,
        dim: usize,
        heads: usize,
        downsample: usize,
        device: &Device,
    ) -> Result<Self, SegError> {
        let inner = dim / downsample;
        if heads == 0 || !inner.is_multiple_of(heads) {
            return Err(SegError::Config(format!(
                "{heads} attention heads do not divide the width {inner}"
            )));
        }
        Ok(Self {
            q_proj: linear(&w.pp("q_proj"), dim, inner, device)?,
            k_proj: linear(&w.pp("k_proj"), dim, inner, device)?,
            v_proj: linear(&w.pp("v_proj"), dim, inner, device)?,
            out_proj: linear(&w.pp("out_proj"), inner, dim, device)?,
            heads,
        })
    }

    /// `B × N × C` into `B × heads × N × C/heads`.
    fn separate(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (b, n, c) = x.dims3()?;
        x.reshape((b, n, self.heads, c / self.heads))?
            .transpose(1, 2)?
            .contiguous()
    }

    fn forward(&self, q: &Tensor, k: &Tensor, v: &Tensor) -> candle_core::Result<Tensor> {
        let q = self.separate(&self.q_proj.forward(q)?)?;
        let k = self.separate(&self.k_proj.forward(k)?)?;
        let v = self.separate(&self.v_proj.forward(v)?)?;
        let (b, h, n, c) = q.dims4()?;
        let scale = 1.0 / (c as f64).sqrt();
        let attn = (q.matmul(&k.t()?.contiguous()?)? * scale)?;
        let attn = candle_nn::ops::softmax_last_dim(&attn)?;
        let out = attn.matmul(&v)?;
        let out = out.transpose(1, 2)?.reshape((b, n, h * c))?;
        self.out_proj.forward(&out)
    }
}

/// `TwoWayAttentionBlock`.
#[derive(Debug, Clone)]
struct TwoWayBlock {
    self_attn: Attention,
    norm1: LayerNorm,
    cross_attn_token_to_image: Attention,
    norm2: LayerNorm,
    mlp_lin1: Linear,
    mlp_lin2: Linear,
    norm3: LayerNorm,
    norm4: LayerNorm,
    cross_attn_image_to_token: Attention,
    skip_first_layer_pe: bool,
}

impl TwoWayBlock {
    fn forward(
        &self,
        queries: &Tensor,
        keys: &Tensor,
        query_pe: &Tensor,
        key_pe: &Tensor,
    ) -> candle_core::Result<(Tensor, Tensor)> {
        let queries = if self.skip_first_layer_pe {
            self.self_attn.forward(queries, queries, queries)?
        } else {
            let q = (queries + query_pe)?;
            (queries + self.self_attn.forward(&q, &q, queries)?)?
        };
        let queries = self.norm1.forward(&queries)?;

        let q = (&queries + query_pe)?;
        let k = (keys + key_pe)?;
        let attn = self.cross_attn_token_to_image.forward(&q, &k, keys)?;
        let queries = self.norm2.forward(&(queries + attn)?)?;

        // MLPBlock with the transformer's activation, ReLU.
        let mlp = self
            .mlp_lin2
            .forward(&self.mlp_lin1.forward(&queries)?.relu()?)?;
        let queries = self.norm3.forward(&(queries + mlp)?)?;

        let q = (&queries + query_pe)?;
        let k = (keys + key_pe)?;
        let attn = self.cross_attn_image_to_token.forward(&k, &q, &queries)?;
        let keys = self.norm4.forward(&(keys + attn)?)?;
        Ok((queries, keys))
    }
}

/// `TwoWayTransformer`.
#[derive(Debug, Clone)]
pub(crate) struct TwoWayTransformer {
    layers: Vec<TwoWayBlock>,
    final_attn_token_to_image: Attention,
    norm_final_attn: LayerNorm,
}

impl TwoWayTransformer {
    /// Reads `mask_decoder.transformer.*`.
    pub(crate) fn load(
        w: &Weights,
        config: &RepVitSamConfig,
        device: &Device,
    ) -> Result<Self, SegError> {
        let (d, heads, rate) = (
            config.embed_dim,
            config.decoder_heads,
            config.attention_downsample_rate,
        );
        let layers = (0..config.decoder_depth)
            .map(|i| {
                let l = w.pp("layers").pp(i);
                Ok(TwoWayBlock {
                    self_attn: Attention::load(&l.pp("self_attn"), d, heads, 1, device)?,
                    norm1: layer_norm(&l.pp("norm1"), d, device)?,
                    cross_attn_token_to_image: Attention::load(
                        &l.pp("cross_attn_token_to_image"),
                        d,
                        heads,
                        rate,
                        device,
                    )?,
                    norm2: layer_norm(&l.pp("norm2"), d, device)?,
                    mlp_lin1: linear(&l.pp("mlp").pp("lin1"), d, config.decoder_mlp_dim, device)?,
                    mlp_lin2: linear(&l.pp("mlp").pp("lin2"), config.decoder_mlp_dim, d, device)?,
                    norm3: layer_norm(&l.pp("norm3"), d, device)?,
                    norm4: layer_norm(&l.pp("norm4"), d, device)?,
                    cross_attn_image_to_token: Attention::load(
                        &l.pp("cross_attn_image_to_token"),
                        d,
                        heads,
                        rate,
                        device,
                    )?,
                    skip_first_layer_pe: i == 0,
                })
            })
            .collect::<Result<Vec<_>, SegError>>()?;
        Ok(Self {
            layers,
            final_attn_token_to_image: Attention::load(
                &w.pp("final_attn_token_to_image"),
                d,
                heads,
                rate,
                device,
            )?,
            norm_final_attn: layer_norm(&w.pp("norm_final_attn"), d, device)?,
        })
    }

    /// The processed tokens (`B × T × C`) and image tokens (`B × HW × C`) of an image
    /// embedding (`B × C × H × W`), its positional encoding (same shape) and the
    /// prompt tokens (`B × T × C`).
    pub(crate) fn forward(
        &self,
        image: &Tensor,
        image_pe: &Tensor,
        tokens: &Tensor,
    ) -> Result<(Tensor, Tensor), SegError> {
        let run = || -> candle_core::Result<(Tensor, Tensor)> {
            let flat = |t: &Tensor| t.flatten_from(2)?.transpose(1, 2)?.contiguous();
            let keys = flat(image)?;
            let key_pe = flat(image_pe)?;
            let (mut queries, mut keys) = (tokens.clone(), keys);
            for layer in &self.layers {
                (queries, keys) = layer.forward(&queries, &keys, tokens, &key_pe)?;
            }
            let q = (&queries + tokens)?;
            let k = (&keys + &key_pe)?;
            let attn = self.final_attn_token_to_image.forward(&q, &k, &keys)?;
            let queries = self.norm_final_attn.forward(&(queries + attn)?)?;
            Ok((queries, keys))
        };
        run().map_err(candle_err)
    }
}
