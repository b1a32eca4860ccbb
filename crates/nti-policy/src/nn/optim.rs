//! The optimiser: AdamW (decoupled weight decay, PyTorch's update) over the trained
//! tensors, each with its own learning rate and moments; the update itself is the fused
//! CPU kernel of [`super::fast`].

use candle_core::{Tensor, Var};

/// Adam's β1.
const BETA1: f64 = 0.9;
/// Adam's β2.
const BETA2: f64 = 0.999;
/// Adam's ε.
const ADAM_EPS: f64 = 1e-8;

/// One trained tensor with its AdamW moments.
pub(crate) struct Param {
    /// The tensor's checkpoint name.
    pub(crate) name: String,
    /// The tensor.
    pub(crate) var: Var,
    /// Its learning rate before the schedule.
    pub(crate) lr: f64,
    /// First moment.
    pub(crate) m: Tensor,
    /// Second moment.
    pub(crate) v: Tensor,
}

/// Decoupled-weight-decay Adam (Loshchilov & Hutter), PyTorch's update:
/// `p ← p (1 − lr·wd) − lr · m̂ / (sqrt(v̂) + 1e-8)`.
pub(crate) struct AdamW {
    /// The trained tensors with their moments.
    pub(crate) params: Vec<Param>,
    /// Decoupled weight decay.
    pub(crate) weight_decay: f64,
    /// Updates made so far.
    pub(crate) step: usize,
}

impl AdamW {
    /// One update with every learning rate scaled by `lr_factor` (the schedule) and
    /// every gradient by `grad_scale` (clipping; `None` for 1).
    pub(crate) fn update(
        &mut self,
        grads: &[Tensor],
        lr_factor: f64,
        grad_scale: Option<f64>,
    ) -> candle_core::Result<()> {
        self.step += 1;
        let t = self.step as i32;
        let bc1 = 1.0 - BETA1.powi(t);
        let bc2 = 1.0 - BETA2.powi(t);
        for (p, g) in self.params.iter_mut().zip(grads) {
            // Fused on the CPU (three in-place passes), the same bits as the composed ops.
            let opt = super::fast::AdamW {
                beta1: BETA1,
                beta2: BETA2,
                bias_correction: (bc1, bc2),
                eps: ADAM_EPS,
                lr: p.lr * lr_factor,
                weight_decay: self.weight_decay,
                grad_scale,
            };
            super::fast::adamw_update(&p.var, &mut p.m, &mut p.v, g, &opt)?;
        }
        Ok(())
    }
}
