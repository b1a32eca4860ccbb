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
        // `rng.random::<f32>()` is the next u32's top 24 bits times 2⁻²⁴, and filling a
        // block of u32 reads the same words in the same order as one `next_u32` each:
        // the same mask as drawing value by value, in vectorisable blocks.
        const BLOCK: usize = 1024;
        let mut words = [0u32; BLOCK];
        let mut mask = Vec::with_capacity(n);
        while mask.len() < n {
            let words = &mut words[..BLOCK.min(n - mask.len())];
            rng.fill(words);
            mask.extend(words.iter().map(|&w| {
                if (w >> 8) as f32 * (1.0 / (1u32 << 24) as f32) >= p {
                    keep
                } else {
                    0.0
                }
            }));
        }
        Some(mask)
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The blocked mask is the mask drawn value by value (`rng.random::<f32>() ≥ p`),
    /// for lengths around the block size, and leaves the generator where the value by
    /// value draw does (the next draws agree).
    #[test]
    fn the_blocked_mask_is_the_value_by_value_mask() {
        for (i, &n) in [0usize, 1, 7, 1023, 1024, 1025, 5000].iter().enumerate() {
            for p in [0.1f32, 0.5] {
                let seed = 40 + i as u64;
                let mut ctx = Ctx::train(seed);
                let got = ctx.dropout_mask(n, p).unwrap();
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let keep = 1.0 / (1.0 - p);
                let want: Vec<f32> = (0..n)
                    .map(|_| if rng.random::<f32>() >= p { keep } else { 0.0 })
                    .collect();
                assert_eq!(got, want, "n {n}, p {p}");
                let next = ctx.rng.as_mut().unwrap().random::<u64>();
                assert_eq!(
                    next,
                    rng.random::<u64>(),
                    "n {n}: the generator moved apart"
                );
            }
        }
        assert!(Ctx::eval().dropout_mask(10, 0.1).is_none());
        assert!(Ctx::train(1).dropout_mask(10, 0.0).is_none());
    }
}
