//! Fully connected layers: `x W^T + b` over the last dimension.

use candle_core::{Module, Tensor};
use candle_nn::{Init, VarBuilder};

use super::fast;

/// `x W^T + b` over the last dimension of an input of any rank.
pub(crate) fn affine(x: &Tensor, w: &Tensor, b: Option<&Tensor>) -> candle_core::Result<Tensor> {
    match b {
        Some(b) => fast::linear(x, w, b, false),
        None => {
            let dims = x.dims().to_vec();
            let last = dims[dims.len() - 1];
            let rows = x.elem_count() / last.max(1);
            let y = x.reshape((rows, last))?.matmul(&w.t()?)?;
            let mut out = dims;
            let n = out.len();
            out[n - 1] = w.dim(0)?;
            y.reshape(out)
        }
    }
}

/// A fully connected layer (`weight` (out, in), `bias` (out)), PyTorch's default init.
pub(crate) struct Linear {
    weight: Tensor,
    bias: Tensor,
}

impl Linear {
    pub(crate) fn new(input: usize, output: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        let bound = 1.0 / (input as f64).sqrt();
        let init = Init::Uniform {
            lo: -bound,
            up: bound,
        };
        Ok(Linear {
            weight: vb.get_with_hints((output, input), "weight", init)?,
            bias: vb.get_with_hints(output, "bias", init)?,
        })
    }
}

impl Module for Linear {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        affine(x, &self.weight, Some(&self.bias))
    }
}

impl Linear {
    /// `relu(x W^T + b)` in one fused op.
    pub(crate) fn forward_relu(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        fast::linear(x, &self.weight, &self.bias, true)
    }
}
