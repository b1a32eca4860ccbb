//! The forward pass's mode and its seeded generator: training (dropout, CVAE noise
//! drawn from a seeded ChaCha generator, since Candle's CPU generator cannot be seeded)
//! or inference.

use candle_core::{Device, Shape, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Per-call forward state: training mode and the seeded generator for dropout and z.
pub(crate) struct Ctx {
    rng: Option<ChaCha8Rng>,
}

impl Ctx {
    /// Inference: no dropout, z = 0 (or the posterior mean when a target is given).
    pub(crate) fn eval() -> Self {
        Ctx { rng: None }
    }

    /// Training with a generator seeded from `seed`.
    pub(crate) fn train(seed: u64) -> Self {
        Ctx {
            rng: Some(ChaCha8Rng::seed_from_u64(seed)),
        }
    }

    pub(crate) fn is_train(&self) -> bool {
        self.rng.is_some()
    }

    /// The multipliers of an inverted dropout of `n` values (0, or 1 / (1 − p) for the
    /// kept ones), drawn from the seeded generator; `None` at inference or for `p ≤ 0`.
    pub(crate) fn dropout_mask(&mut self, n: usize, p: f32) -> Option<Vec<f32>> {
        let rng = self.rng.as_mut()?;
        if p <= 0.0 {
            return None;
        }
        let keep = 1.0 / (1.0 - p);
        Some(
            (0..n)
                .map(|_| if rng.random::<f32>() >= p { keep } else { 0.0 })
                .collect(),
        )
    }

    /// Inverted dropout with a seeded mask (Candle's CPU generator cannot be seeded), one
    /// node of the backward graph ([`super::fast::dropout`]).
    pub(crate) fn dropout(&mut self, x: &Tensor, p: f32) -> candle_core::Result<Tensor> {
        let Some(mask) = self.dropout_mask(x.elem_count(), p) else {
            return Ok(x.clone());
        };
        super::fast::dropout(x, mask)
    }

    /// Standard normal noise of the given shape (the CVAE reparameterisation).
    pub(crate) fn randn(&mut self, shape: &Shape, dev: &Device) -> candle_core::Result<Tensor> {
        let n = shape.elem_count();
        let values: Vec<f32> = match self.rng.as_mut() {
            Some(rng) => {
                let normal = Normal::new(0.0f32, 1.0).map_err(candle_core::Error::wrap)?;
                (0..n).map(|_| normal.sample(rng)).collect()
            }
            None => vec![0.0; n],
        };
        Tensor::from_vec(values, shape, dev)
    }
}
