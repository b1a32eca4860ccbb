//! Seeded initialisation: fresh variables drawn in construction order from one
//! generator, so that a model built twice with one seed is identical.

use std::sync::Mutex;

use candle_core::{DType, Device, Shape, Tensor, Var};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// A [`VarMap`]-backed builder whose fresh variables are drawn from a seeded generator,
/// in construction order, so that a model built twice with one seed is identical.
pub(crate) struct SeededInit {
    map: VarMap,
    rng: Mutex<ChaCha8Rng>,
}

impl SeededInit {
    pub(crate) fn builder(map: &VarMap, seed: u64, dev: &Device) -> VarBuilder<'static> {
        let backend = SeededInit {
            map: map.clone(),
            rng: Mutex::new(ChaCha8Rng::seed_from_u64(seed)),
        };
        VarBuilder::from_backend(Box::new(backend), DType::F32, dev.clone())
    }
}

impl SimpleBackend for SeededInit {
    fn get(
        &self,
        s: Shape,
        name: &str,
        h: Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        let mut data = self
            .map
            .data()
            .lock()
            .map_err(|_| candle_core::Error::Msg("variable map lock poisoned".into()))?;
        if let Some(v) = data.get(name) {
            if v.shape() != &s {
                candle_core::bail!(
                    "variable {name} exists with shape {:?}, wanted {s:?}",
                    v.shape()
                );
            }
            return Ok(v.as_tensor().clone());
        }
        let n = s.elem_count();
        let mut rng = self
            .rng
            .lock()
            .map_err(|_| candle_core::Error::Msg("init generator lock poisoned".into()))?;
        let values: Vec<f32> = match h {
            Init::Const(c) => vec![c as f32; n],
            Init::Randn { mean, stdev } => {
                let normal =
                    Normal::new(mean as f32, stdev as f32).map_err(candle_core::Error::wrap)?;
                (0..n).map(|_| normal.sample(&mut *rng)).collect()
            }
            Init::Uniform { lo, up } => (0..n)
                .map(|_| rng.random_range(lo as f32..up as f32))
                .collect(),
            Init::Kaiming { .. } => {
                let fan_in: usize = s.dims().iter().skip(1).product::<usize>().max(1);
                let bound = (6.0 / fan_in as f32).sqrt();
                (0..n).map(|_| rng.random_range(-bound..bound)).collect()
            }
        };
        let t = Tensor::from_vec(values, s, dev)?.to_dtype(dtype)?;
        let var = Var::from_tensor(&t)?;
        data.insert(name.to_string(), var.clone());
        Ok(var.as_tensor().clone())
    }

    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        candle_core::bail!("variable {name} must be created with a shape")
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.map
            .data()
            .lock()
            .map(|d| d.contains_key(name))
            .unwrap_or(false)
    }
}
