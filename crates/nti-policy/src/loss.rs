//! Training losses: ACT's L1 + KL, and the paper's confidence loss (Eq. 2) + KL.

use candle_core::{Tensor, D};
use serde::{Deserialize, Serialize};

use crate::PolicyError;

/// How the confidence variants (ACCT, RACCT) train their actions and confidences.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum LossForm {
    /// The paper's Eq. 2 as written: the confidence weighs each step's L1 error, so the
    /// action head and the confidence head train together. At its optimum
    /// `c_i = max(0, 1.2 − sqrt(1.2 e_i c̄ / λ))`: steps with a large error get c ≈ 0
    /// and almost no L1 weight.
    #[default]
    Paper,
    /// **ours**: ACT's plain L1 trains the actions (every step weighted alike), and
    /// Eq. 2 with the error detached trains only the confidence head, which so learns
    /// to predict where the action head is accurate.
    DetachedConfidence,
}

/// Loss weights (paper: ε 0.2, λ 0.1; ACT: KL weight 10).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LossConfig {
    /// ε of the confidence loss: bounds the weight 1/(ε + 1 − c) of a confident error.
    pub epsilon: f64,
    /// λ of the confidence loss: weight of the −log(mean confidence) term.
    pub lambda: f64,
    /// Weight of the CVAE KL term (ACT: 10).
    pub kl_weight: f64,
    /// How actions and confidences are trained (checkpoints without the field read as
    /// the paper's form).
    #[serde(default)]
    pub form: LossForm,
}

impl Default for LossConfig {
    fn default() -> Self {
        LossConfig {
            epsilon: 0.2,
            lambda: 0.1,
            kl_weight: 10.0,
            form: LossForm::Paper,
        }
    }
}

impl LossConfig {
    /// Checks that the weights are finite and in range.
    pub fn validate(&self) -> Result<(), PolicyError> {
        if !(self.epsilon.is_finite() && self.epsilon > 0.0) {
            return Err(PolicyError::Config(format!(
                "loss `epsilon` {} must be positive",
                self.epsilon
            )));
        }
        if !(self.lambda.is_finite() && self.lambda >= 0.0) {
            return Err(PolicyError::Config(format!(
                "loss `lambda` {} must be non-negative",
                self.lambda
            )));
        }
        if !(self.kl_weight.is_finite() && self.kl_weight >= 0.0) {
            return Err(PolicyError::Config(format!(
                "loss `kl_weight` {} must be non-negative",
                self.kl_weight
            )));
        }
        Ok(())
    }
}

/// ACT's reconstruction term: the mean absolute error over every element of the chunk,
/// padded steps counted as zero (LeRobot's `(l1 * ~is_pad).mean()`).
///
/// `pred`, `target` (B, k, A); `is_pad` (B, k) 0/1.
pub fn act_l1(pred: &Tensor, target: &Tensor, is_pad: &Tensor) -> candle_core::Result<Tensor> {
    let valid = (1.0 - is_pad)?.unsqueeze(D::Minus1)?;
    (pred - target)?.abs()?.broadcast_mul(&valid)?.mean_all()
}

/// The paper's confidence loss (Eq. 2), averaged over the batch:
///
/// `L = Σ_i c_i |â_i − a_i| / (k (ε + 1 − c_i)) − λ log(Σ_i c_i / k)`,
///
/// with |·| the L1 norm over action dimensions (**ours**) and the sums and `k` over the
/// non-padded steps of each chunk.
///
/// `pred`, `target` (B, k, A); `confidence`, `is_pad` (B, k).
pub fn confidence_loss(
    pred: &Tensor,
    confidence: &Tensor,
    target: &Tensor,
    is_pad: &Tensor,
    cfg: &LossConfig,
) -> candle_core::Result<Tensor> {
    let valid = (1.0 - is_pad)?;
    let k = valid.sum_keepdim(1)?.clamp(1.0, f64::INFINITY)?; // (B, 1)
    let err = (pred - target)?.abs()?.sum(D::Minus1)?; // (B, k)
    let weight = confidence.broadcast_div(&((1.0 + cfg.epsilon) - confidence)?)?;
    let first = (weight * err)?
        .mul(&valid)?
        .sum_keepdim(1)?
        .broadcast_div(&k)?;
    let mean_c = confidence.mul(&valid)?.sum_keepdim(1)?.broadcast_div(&k)?;
    let second = (mean_c.log()? * cfg.lambda)?;
    (first - second)?.mean_all()
}

/// The reconstruction term of a confidence variant in the configured [`LossForm`]:
/// [`confidence_loss`] as written, or [`act_l1`] on the actions plus
/// [`confidence_loss`] on the detached actions (its gradient reaches only the
/// confidences).
pub fn confidence_variant_loss(
    pred: &Tensor,
    confidence: &Tensor,
    target: &Tensor,
    is_pad: &Tensor,
    cfg: &LossConfig,
) -> candle_core::Result<Tensor> {
    match cfg.form {
        LossForm::Paper => confidence_loss(pred, confidence, target, is_pad, cfg),
        LossForm::DetachedConfidence => {
            let actions = act_l1(pred, target, is_pad)?;
            let conf = confidence_loss(&pred.detach(), confidence, target, is_pad, cfg)?;
            actions + conf
        }
    }
}

/// KL divergence of the CVAE posterior N(μ, σ²) from N(0, I), summed over the latent
/// dimensions and averaged over the batch (ACT): `−½ Σ (1 + log σ² − μ² − σ²)`.
pub fn kl_divergence(mu: &Tensor, log_var: &Tensor) -> candle_core::Result<Tensor> {
    let inner = ((1.0 + log_var)? - mu.sqr()?)?.sub(&log_var.exp()?)?;
    (inner.sum(D::Minus1)? * -0.5)?.mean_all()
}
