//! ACT's post-norm transformer layers: the encoder layer and the decoder layer.

use candle_core::{Module, Tensor};
use candle_nn::VarBuilder;

use super::attention::MultiheadAttention;
use super::context::Ctx;
use super::fast;
use super::layer_norm::LayerNorm;
use super::linear::Linear;

/// ACT's post-norm transformer encoder layer (`self_attn`, `linear1`, `linear2`,
/// `norm1`, `norm2`): positions are added to queries and keys, not values.
pub(crate) struct EncoderLayer {
    self_attn: MultiheadAttention,
    linear1: Linear,
    linear2: Linear,
    norm1: LayerNorm,
    norm2: LayerNorm,
    dropout: f32,
}

impl EncoderLayer {
    pub(crate) fn new(
        dim: usize,
        n_heads: usize,
        ff: usize,
        dropout: f32,
        eps: f64,
        vb: VarBuilder,
    ) -> candle_core::Result<Self> {
        Ok(EncoderLayer {
            self_attn: MultiheadAttention::new(dim, n_heads, dropout, vb.pp("self_attn"))?,
            linear1: Linear::new(dim, ff, vb.pp("linear1"))?,
            linear2: Linear::new(ff, dim, vb.pp("linear2"))?,
            norm1: LayerNorm::new(dim, eps, vb.pp("norm1"))?,
            norm2: LayerNorm::new(dim, eps, vb.pp("norm2"))?,
            dropout,
        })
    }

    pub(crate) fn forward(
        &self,
        x: &Tensor,
        pos: &Tensor,
        key_bias: Option<&Tensor>,
        ctx: &mut Ctx,
    ) -> candle_core::Result<Tensor> {
        let qk = fast::add(x, pos)?;
        let attn = self.self_attn.forward(&qk, &qk, x, key_bias, ctx)?;
        let x = self
            .norm1
            .forward(&fast::add(x, &ctx.dropout(&attn, self.dropout)?)?)?;
        let ff = self.linear1.forward_relu(&x)?;
        let ff = self.linear2.forward(&ctx.dropout(&ff, self.dropout)?)?;
        self.norm2
            .forward(&fast::add(&x, &ctx.dropout(&ff, self.dropout)?)?)
    }
}

/// ACT's post-norm decoder layer (`self_attn`, `multihead_attn`, `linear1`, `linear2`,
/// `norm1`-`norm3`).
pub(crate) struct DecoderLayer {
    self_attn: MultiheadAttention,
    multihead_attn: MultiheadAttention,
    linear1: Linear,
    linear2: Linear,
    norm1: LayerNorm,
    norm2: LayerNorm,
    norm3: LayerNorm,
    dropout: f32,
}

impl DecoderLayer {
    pub(crate) fn new(
        dim: usize,
        n_heads: usize,
        ff: usize,
        dropout: f32,
        eps: f64,
        vb: VarBuilder,
    ) -> candle_core::Result<Self> {
        Ok(DecoderLayer {
            self_attn: MultiheadAttention::new(dim, n_heads, dropout, vb.pp("self_attn"))?,
            multihead_attn: MultiheadAttention::new(
                dim,
                n_heads,
                dropout,
                vb.pp("multihead_attn"),
            )?,
            linear1: Linear::new(dim, ff, vb.pp("linear1"))?,
            linear2: Linear::new(ff, dim, vb.pp("linear2"))?,
            norm1: LayerNorm::new(dim, eps, vb.pp("norm1"))?,
            norm2: LayerNorm::new(dim, eps, vb.pp("norm2"))?,
            norm3: LayerNorm::new(dim, eps, vb.pp("norm3"))?,
            dropout,
        })
    }

    /// `x` (B, k, d) queries, `memory` (B, L, d) encoder output, `query_pos` (k, d),
    /// `memory_pos` (L, d).
    pub(crate) fn forward(
        &self,
        x: &Tensor,
        memory: &Tensor,
        query_pos: &Tensor,
        memory_pos: &Tensor,
        ctx: &mut Ctx,
    ) -> candle_core::Result<Tensor> {
        let qk = fast::add(x, query_pos)?;
        let attn = self.self_attn.forward(&qk, &qk, x, None, ctx)?;
        let x = self
            .norm1
            .forward(&fast::add(x, &ctx.dropout(&attn, self.dropout)?)?)?;
        let q = fast::add(&x, query_pos)?;
        let k = fast::add(memory, memory_pos)?;
        let attn = self.multihead_attn.forward(&q, &k, memory, None, ctx)?;
        let x = self
            .norm2
            .forward(&fast::add(&x, &ctx.dropout(&attn, self.dropout)?)?)?;
        let ff = self.linear1.forward_relu(&x)?;
        let ff = self.linear2.forward(&ctx.dropout(&ff, self.dropout)?)?;
        self.norm3
            .forward(&fast::add(&x, &ctx.dropout(&ff, self.dropout)?)?)
    }
}
