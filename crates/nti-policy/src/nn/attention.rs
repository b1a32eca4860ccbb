//! Multi-head attention, PyTorch's layout.

use candle_core::{Module, Tensor};
use candle_nn::{Init, VarBuilder};

use super::context::Ctx;
use super::fast;
use super::linear::{affine, Linear};

/// PyTorch's `nn.MultiheadAttention` (packed `in_proj_weight`, `out_proj`), batch first.
pub(crate) struct MultiheadAttention {
    in_proj_weight: Tensor,
    in_proj_bias: Tensor,
    out_proj: Linear,
    n_heads: usize,
    dim: usize,
    dropout: f32,
}

impl MultiheadAttention {
    pub(crate) fn new(
        dim: usize,
        n_heads: usize,
        dropout: f32,
        vb: VarBuilder,
    ) -> candle_core::Result<Self> {
        // Xavier-uniform over the packed (3d, d) matrix, zero biases (PyTorch).
        let bound = (6.0 / (4 * dim) as f64).sqrt();
        let in_proj_weight = vb.get_with_hints(
            (3 * dim, dim),
            "in_proj_weight",
            Init::Uniform {
                lo: -bound,
                up: bound,
            },
        )?;
        let in_proj_bias = vb.get_with_hints(3 * dim, "in_proj_bias", Init::Const(0.0))?;
        let out_proj = Linear::new(dim, dim, vb.pp("out_proj"))?;
        Ok(MultiheadAttention {
            in_proj_weight,
            in_proj_bias,
            out_proj,
            n_heads,
            dim,
            dropout,
        })
    }

    /// `softmax(q k^T / sqrt(d_h) + key_bias) v` per head; inputs (B, L, d), `key_bias`
    /// (B, 1, 1, L_k) additive (−1e9 at padded keys).
    pub(crate) fn forward(
        &self,
        query: &Tensor,
        key: &Tensor,
        value: &Tensor,
        key_bias: Option<&Tensor>,
        ctx: &mut Ctx,
    ) -> candle_core::Result<Tensor> {
        let d = self.dim;
        let h = self.n_heads;
        let dh = d / h;
        let project = |x: &Tensor, i: usize| -> candle_core::Result<Tensor> {
            let w = self.in_proj_weight.narrow(0, i * d, d)?;
            let b = self.in_proj_bias.narrow(0, i * d, d)?;
            let (bsz, len, _) = x.dims3()?;
            affine(x, &w, Some(&b))?
                .reshape((bsz, len, h, dh))?
                .transpose(1, 2)?
                .contiguous()
        };
        if fast::applies(query) {
            // One fused op: the heads read in place, no (B, H, L, d_h) copies.
            let w = |i: usize| self.in_proj_weight.narrow(0, i * d, d);
            let b = |i: usize| self.in_proj_bias.narrow(0, i * d, d);
            let q = affine(query, &w(0)?, Some(&b(0)?))?;
            let k = affine(key, &w(1)?, Some(&b(1)?))?;
            let v = affine(value, &w(2)?, Some(&b(2)?))?;
            let (bsz, lq, _) = q.dims3()?;
            let lk = k.dim(1)?;
            let key_bias = match key_bias {
                Some(bias) => Some(bias.flatten_all()?.to_vec1::<f32>()?),
                None => None,
            };
            if key_bias.as_ref().is_some_and(|kb| kb.len() != bsz * lk) {
                candle_core::bail!("attention: the key bias is not (B, 1, 1, L_k)");
            }
            let mask = ctx.dropout_mask(bsz * h * lq * lk, self.dropout);
            let out = fast::multihead_attention(&q, &k, &v, h, key_bias, mask)?;
            return self.out_proj.forward(&out);
        }
        let q = project(query, 0)?;
        let k = project(key, 1)?;
        let v = project(value, 2)?;
        let scores = (q.matmul(&k.t()?)? * (1.0 / (dh as f64).sqrt()))?;
        let scores = match key_bias {
            Some(bias) => scores.broadcast_add(bias)?,
            None => scores,
        };
        let attn = fast::softmax_last_dim(&scores)?;
        let attn = ctx.dropout(&attn, self.dropout)?;
        let (bsz, _, lq, _) = attn.dims4()?;
        let out = attn.matmul(&v)?.transpose(1, 2)?.reshape((bsz, lq, d))?;
        self.out_proj.forward(&out)
    }
}
