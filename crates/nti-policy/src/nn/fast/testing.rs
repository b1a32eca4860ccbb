//! Helpers shared by the fast kernels' tests (this module and [`super::attention`]).

use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor};

/// A (shape) tensor of values in [−1, 1] from a hash of each index and `seed`.
pub(crate) fn seeded(shape: &[usize], seed: u64) -> Tensor {
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n)
        .map(|i| {
            let h = (i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ seed;
            ((h >> 40) % 2001) as f32 / 1000.0 - 1.0
        })
        .collect();
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

/// The largest element of a tensor.
pub(crate) fn max_value(t: &Tensor) -> f32 {
    t.flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

/// The largest absolute difference of two same-shape tensors.
pub(crate) fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    max_value(&(a - b).unwrap().abs().unwrap())
}

/// The gradients of `Σ y ⊙ up` (every element of `y` weighted by `up`): how the tests
/// push an arbitrary upstream gradient through an op.
pub(crate) fn weighted_sum_grads(y: &Tensor, up: &Tensor) -> GradStore {
    (y * up).unwrap().sum_all().unwrap().backward().unwrap()
}
