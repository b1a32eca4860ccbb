//! The loss terms and both ensembles against values computed by hand.

use candle_core::{Device, Tensor};
use nti_policy::loss::{act_l1, confidence_loss, confidence_variant_loss, kl_divergence};
use nti_policy::{EnsembleConfig, IndexOrder, LossConfig, LossForm, OnlineEnsemble, Weighting};

fn t3(v: &[f32], shape: (usize, usize, usize)) -> Tensor {
    Tensor::from_vec(v.to_vec(), shape, &Device::Cpu).unwrap()
}

fn t2(v: &[f32], shape: (usize, usize)) -> Tensor {
    Tensor::from_vec(v.to_vec(), shape, &Device::Cpu).unwrap()
}

fn scalar(t: Tensor) -> f64 {
    f64::from(t.to_scalar::<f32>().unwrap())
}

// pred − target per step: step 0 (1, 2) → |·|₁ = 3, step 1 (0, −1) → 1.
fn example() -> (Tensor, Tensor, Tensor) {
    let pred = t3(&[1.0, 2.0, 0.0, 0.0], (1, 2, 2));
    let target = t3(&[0.0, 0.0, 0.0, 1.0], (1, 2, 2));
    let conf = t2(&[0.5, 0.8], (1, 2));
    (pred, target, conf)
}

#[test]
fn confidence_loss_equals_hand_computed_value() {
    let (pred, target, conf) = example();
    let pad = t2(&[0.0, 0.0], (1, 2));
    let got = scalar(confidence_loss(&pred, &conf, &target, &pad, &LossConfig::default()).unwrap());
    // 0.5·3/(2·0.7) + 0.8·1/(2·0.4) − 0.1·ln((0.5 + 0.8)/2)
    let want = 1.5 / 1.4 + 0.8 / 0.8 - 0.1 * (0.65f64).ln();
    assert!((got - want).abs() < 1e-6, "{got} vs {want}");
}

#[test]
fn confidence_loss_ignores_padded_steps_and_shrinks_k() {
    let (pred, target, conf) = example();
    let pad = t2(&[0.0, 1.0], (1, 2));
    let got = scalar(confidence_loss(&pred, &conf, &target, &pad, &LossConfig::default()).unwrap());
    let want = 0.5 * 3.0 / 0.7 - 0.1 * (0.5f64).ln();
    assert!((got - want).abs() < 1e-6, "{got} vs {want}");
}

/// The detached form: its value is ACT's L1 plus Eq. 2, but the actions' gradient is
/// ACT's L1 gradient alone (sign(pred − target) / (k · A)) while the confidences get
/// Eq. 2's gradient: ∂/∂c_i = e_i (1 + ε) / (k (1 + ε − c_i)²) − λ / (k c̄).
#[test]
fn detached_confidence_loss_trains_actions_by_l1_and_confidence_by_eq2() {
    let (pred, target, conf) = example();
    let pad = t2(&[0.0, 0.0], (1, 2));
    let detached = LossConfig {
        form: LossForm::DetachedConfidence,
        ..LossConfig::default()
    };
    let p = candle_core::Var::from_tensor(&pred).unwrap();
    let c = candle_core::Var::from_tensor(&conf).unwrap();
    let loss =
        confidence_variant_loss(p.as_tensor(), c.as_tensor(), &target, &pad, &detached).unwrap();
    let want = 1.0 + 1.5 / 1.4 + 0.8 / 0.8 - 0.1 * (0.65f64).ln();
    assert!((scalar(loss.clone()) - want).abs() < 1e-6);
    let grads = loss.backward().unwrap();
    let gp = grads
        .get(p.as_tensor())
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    // pred − target = (1, 2, 0, −1): sign / 4 (the zero difference's subgradient is
    // Candle's choice and not checked).
    for (i, w) in [(0, 0.25f32), (1, 0.25), (3, -0.25)] {
        assert!((gp[i] - w).abs() < 1e-6, "action gradient {gp:?}");
    }
    let gc = grads
        .get(c.as_tensor())
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let dc = |e: f64, ci: f64| e * 1.2 / (2.0 * (1.2 - ci) * (1.2 - ci)) - 0.1 / (2.0 * 0.65);
    for (g, w) in gc.iter().zip([dc(3.0, 0.5), dc(1.0, 0.8)]) {
        assert!(
            (f64::from(*g) - w).abs() < 1e-5,
            "confidence gradient {gc:?}"
        );
    }
    // The paper's form gives the actions a confidence-weighted gradient instead.
    let paper = confidence_variant_loss(
        p.as_tensor(),
        c.as_tensor(),
        &target,
        &pad,
        &LossConfig::default(),
    )
    .unwrap();
    let gp = paper
        .backward()
        .unwrap()
        .get(p.as_tensor())
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    assert!(
        (f64::from(gp[0]) - 0.5 / (2.0 * 0.7)).abs() < 1e-6,
        "paper action gradient {gp:?}"
    );
}

#[test]
fn act_l1_is_the_mean_over_elements_with_padding_zeroed() {
    let (pred, target, _) = example();
    let none = t2(&[0.0, 0.0], (1, 2));
    let last = t2(&[0.0, 1.0], (1, 2));
    assert!((scalar(act_l1(&pred, &target, &none).unwrap()) - 1.0).abs() < 1e-7);
    assert!((scalar(act_l1(&pred, &target, &last).unwrap()) - 0.75).abs() < 1e-7);
}

#[test]
fn kl_of_a_gaussian_posterior_equals_the_closed_form() {
    let mu = t2(&[1.0, 0.0], (1, 2));
    let log_var = t2(&[0.0, std::f32::consts::LN_2], (1, 2));
    let got = scalar(kl_divergence(&mu, &log_var).unwrap());
    let want = 1.0 - std::f64::consts::LN_2 / 2.0;
    assert!((got - want).abs() < 1e-6, "{got} vs {want}");
}

fn half_decay(order: IndexOrder, weighting: Weighting) -> EnsembleConfig {
    EnsembleConfig {
        decay: std::f64::consts::LN_2, // e^(−m) = 1/2
        order,
        weighting,
    }
}

#[test]
fn act_ensemble_oldest_first_weights_one_half_quarter() {
    let mut e = OnlineEnsemble::new(
        half_decay(IndexOrder::OldestFirst, Weighting::Exponential),
        3,
        1,
    );
    let a0 = e.push(&[1.0, 2.0, 3.0], None).unwrap();
    let a1 = e.push(&[10.0, 20.0, 30.0], None).unwrap();
    let a2 = e.push(&[100.0, 200.0, 300.0], None).unwrap();
    assert!((a0.action[0] - 1.0).abs() < 1e-6);
    assert!((a1.action[0] - (2.0 + 0.5 * 10.0) / 1.5).abs() < 1e-5);
    assert!((a2.action[0] - (3.0 + 0.5 * 20.0 + 0.25 * 100.0) / 1.75).abs() < 1e-5);
    assert_eq!(a2.confidence, 1.0);
}

#[test]
fn newest_first_order_gives_the_newest_prediction_weight_one() {
    let mut e = OnlineEnsemble::new(
        half_decay(IndexOrder::NewestFirst, Weighting::Exponential),
        3,
        1,
    );
    e.push(&[1.0, 2.0, 3.0], None).unwrap();
    e.push(&[10.0, 20.0, 30.0], None).unwrap();
    let a2 = e.push(&[100.0, 200.0, 300.0], None).unwrap();
    assert!((a2.action[0] - (100.0 + 0.5 * 20.0 + 0.25 * 3.0) / 1.75).abs() < 1e-4);
}

#[test]
fn confidence_weighted_ensemble_follows_equation_one() {
    let mut e = OnlineEnsemble::new(
        half_decay(IndexOrder::OldestFirst, Weighting::Confidence),
        2,
        1,
    );
    e.push(&[1.0, 2.0], Some(&[0.9, 0.5])).unwrap();
    let a1 = e.push(&[10.0, 20.0], Some(&[1.0, 1.0])).unwrap();
    // p = (1·0.5·2 + 0.5·1·10) / (1·0.5 + 0.5·1); confidence = (1·0.5 + 0.5·1) / 1.5
    assert!((a1.action[0] - 6.0).abs() < 1e-5);
    assert!((a1.confidence - 1.0 / 1.5).abs() < 1e-6);
}

/// Direct evaluation of Eq. 1 from every stored chunk (O(k²) per step).
fn brute_force(
    chunks: &[(Vec<f32>, Vec<f32>)],
    t: usize,
    cfg: &EnsembleConfig,
    a: usize,
) -> Vec<f64> {
    let k = chunks[0].1.len();
    let mut preds = Vec::new(); // oldest first
    let first = t.saturating_sub(k - 1);
    for (s, (acts, conf)) in chunks.iter().enumerate().take(t + 1).skip(first) {
        let j = t - s;
        preds.push((acts[j * a..(j + 1) * a].to_vec(), conf[j]));
    }
    if cfg.order == IndexOrder::NewestFirst {
        preds.reverse();
    }
    let mut num = vec![0.0; a];
    let mut den = 0.0;
    for (i, (v, c)) in preds.iter().enumerate() {
        let c = if cfg.weighting == Weighting::Confidence {
            f64::from(*c)
        } else {
            1.0
        };
        let w = (-cfg.decay * i as f64).exp() * c;
        for d in 0..a {
            num[d] += w * f64::from(v[d]);
        }
        den += w;
    }
    num.iter().map(|n| n / den).collect()
}

#[test]
fn online_ensemble_equals_direct_evaluation_in_every_mode() {
    let (k, a) = (5, 2);
    let chunks: Vec<(Vec<f32>, Vec<f32>)> = (0..12)
        .map(|s| {
            let acts = (0..k * a)
                .map(|i| ((s * 7 + i * 3) % 11) as f32 - 5.0)
                .collect();
            let conf = (0..k)
                .map(|i| 0.1 + ((s + 2 * i) % 9) as f32 / 10.0)
                .collect();
            (acts, conf)
        })
        .collect();
    for order in [IndexOrder::OldestFirst, IndexOrder::NewestFirst] {
        for weighting in [Weighting::Exponential, Weighting::Confidence] {
            let cfg = EnsembleConfig {
                decay: 0.95,
                order,
                weighting,
            };
            let mut e = OnlineEnsemble::new(cfg, k, a);
            for (t, (acts, conf)) in chunks.iter().enumerate() {
                let got = e.push(acts, Some(conf)).unwrap();
                let want = brute_force(&chunks, t, &cfg, a);
                for (g, w) in got.action.iter().zip(&want) {
                    assert!(
                        (f64::from(*g) - w).abs() < 1e-4,
                        "{order:?} {weighting:?} t {t}: {g} vs {w}"
                    );
                }
            }
        }
    }
}

#[test]
fn reset_forgets_earlier_chunks() {
    let mut e = OnlineEnsemble::new(EnsembleConfig::act(), 2, 1);
    e.push(&[5.0, 5.0], None).unwrap();
    e.reset();
    let a = e.push(&[1.0, 2.0], None).unwrap();
    assert_eq!(a.action, vec![1.0]);
}

#[test]
fn malformed_chunks_are_rejected_with_what_is_wrong() {
    let mut e = OnlineEnsemble::new(EnsembleConfig::confidence_weighted(), 2, 1);
    let err = e.push(&[1.0], None).unwrap_err().to_string();
    assert!(err.contains("expected 2 x 1"), "{err}");
    let err = e.push(&[1.0, f32::NAN], None).unwrap_err().to_string();
    assert!(err.contains("not finite"), "{err}");
    let err = e
        .push(&[1.0, 2.0], Some(&[0.0, 0.0]))
        .unwrap_err()
        .to_string();
    assert!(err.contains("confidences must be positive"), "{err}");
    // A negative, NaN or above-one weight would let the action leave the predictions.
    for bad in [-0.5f32, f32::NAN, 1.5] {
        let err = e
            .push(&[1.0, 2.0], Some(&[0.5, bad]))
            .unwrap_err()
            .to_string();
        assert!(err.contains("confidence 1 is"), "{err}");
    }
}
