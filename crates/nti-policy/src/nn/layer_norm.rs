//! Layer normalisation over the last dimension.

use candle_core::{Module, Tensor};
use candle_nn::{Init, VarBuilder};

use super::fast;

/// Layer norm over the last dimension written from differentiable primitives:
/// `y = (x − mean) / sqrt(var + eps) · weight + bias`.
pub(crate) struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

impl LayerNorm {
    pub(crate) fn new(d: usize, eps: f64, vb: VarBuilder) -> candle_core::Result<Self> {
        Ok(LayerNorm {
            weight: vb.get_with_hints(d, "weight", Init::Const(1.0))?,
            bias: vb.get_with_hints(d, "bias", Init::Const(0.0))?,
            eps,
        })
    }
}

impl Module for LayerNorm {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        fast::layer_norm(x, &self.weight, &self.bias, self.eps)
    }
}
