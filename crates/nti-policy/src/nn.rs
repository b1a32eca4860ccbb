//! Layers of the network, one module per layer family, each layer a plain struct
//! built from a [`VarBuilder`](candle_nn::VarBuilder) whose `vb.pp(..)` paths are the
//! checkpoint's tensor names (LeRobot's ACT names).
//!
//! Everything here is written with ops that Candle can differentiate. On the CPU in f32
//! the layers call [`fast`], Candle custom ops with their backward (fused convolution,
//! max-pool, linear, layer norm, softmax, multi-head attention, add, AdamW); elsewhere
//! Candle's stock ops: a layer norm from primitives, [`candle_nn::ops::softmax`] in
//! attention, a max-pool from strided views (Candle's max-pool backward needs kernel ==
//! stride).
//!
//! - [`context`], the forward pass's mode and seeded generator ([`Ctx`]);
//! - [`init`], seeded initialisation ([`SeededInit`]);
//! - [`linear`], fully connected layers ([`Linear`], [`linear::affine`]);
//! - [`embedding`], learned tables and sinusoidal position encodings;
//! - [`layer_norm`], [`LayerNorm`];
//! - [`attention`], [`attention::MultiheadAttention`];
//! - [`transformer`], ACT's [`EncoderLayer`] and [`DecoderLayer`];
//! - [`optim`], the optimiser, AdamW ([`optim::AdamW`]), as `candle_nn::optim`.

pub(crate) mod attention;
pub(crate) mod context;
pub(crate) mod embedding;
pub(crate) mod fast;
pub(crate) mod init;
pub(crate) mod layer_norm;
pub(crate) mod linear;
pub(crate) mod optim;
pub(crate) mod transformer;

pub(crate) use context::Ctx;
pub(crate) use embedding::{embedding, sinusoidal_1d, sinusoidal_2d};
pub(crate) use init::SeededInit;
pub(crate) use layer_norm::LayerNorm;
pub(crate) use linear::Linear;
pub(crate) use transformer::{DecoderLayer, EncoderLayer};
