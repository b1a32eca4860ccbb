//! Properties of the online temporal ensemble (proptest), for every decay, index
//! order and weighting, chunk length and confidence in the sigmoid's range (0, 1]:
//! the weights of the predictions behind an action are non-negative and sum to one,
//! which is stated here through what it implies:
//!
//! - predictions that all agree give exactly that action (the weights sum to one);
//! - the action lies within the range of the predictions for that time step
//!   (a convex combination: non-negative weights summing to one);
//! - the ensemble commutes with affine maps of the actions (`α·A + β`);
//! - the reported confidence lies within the range of the contributing ones.

use nti_policy::{EnsembleConfig, IndexOrder, OnlineEnsemble, Weighting};
use proptest::prelude::*;

fn config() -> impl Strategy<Value = EnsembleConfig> {
    (
        0.0f64..5.0,
        prop_oneof![Just(IndexOrder::OldestFirst), Just(IndexOrder::NewestFirst)],
        prop_oneof![Just(Weighting::Exponential), Just(Weighting::Confidence)],
    )
        .prop_map(|(decay, order, weighting)| EnsembleConfig {
            decay,
            order,
            weighting,
        })
}

/// An ensemble setting, chunk size k, action size a, and `steps` chunks of k·a
/// actions with k confidences each.
#[allow(clippy::type_complexity)]
fn scenario() -> impl Strategy<Value = (EnsembleConfig, usize, usize, Vec<(Vec<f32>, Vec<f32>)>)> {
    (config(), 1usize..8, 1usize..4, 1usize..16).prop_flat_map(|(cfg, k, a, steps)| {
        let chunk = (
            prop::collection::vec(-10.0f32..10.0, k * a),
            prop::collection::vec(1e-4f32..=1.0, k),
        );
        (
            Just(cfg),
            Just(k),
            Just(a),
            prop::collection::vec(chunk, steps),
        )
    })
}

/// Runs the ensemble over `chunks`; per step the ensembled action and confidence.
fn run(
    cfg: EnsembleConfig,
    k: usize,
    a: usize,
    chunks: &[(Vec<f32>, Vec<f32>)],
) -> Vec<(Vec<f32>, f32)> {
    let mut e = OnlineEnsemble::new(cfg, k, a);
    chunks
        .iter()
        .map(|(actions, conf)| {
            let out = e.push(actions, Some(conf)).unwrap();
            (out.action, out.confidence)
        })
        .collect()
}

/// The predictions (action row, confidence) made for time step `t`: offset t − s of
/// each chunk s ≤ t with t − s < k.
fn predictions_for(
    t: usize,
    k: usize,
    a: usize,
    chunks: &[(Vec<f32>, Vec<f32>)],
) -> Vec<(&[f32], f32)> {
    (t.saturating_sub(k - 1)..=t)
        .map(|s| {
            let j = t - s;
            (&chunks[s].0[j * a..(j + 1) * a], chunks[s].1[j])
        })
        .collect()
}

fn close(x: f32, y: f32) -> bool {
    (x - y).abs() <= 1e-4 * (1.0 + x.abs().max(y.abs()))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn agreeing_predictions_give_exactly_that_action(
        (cfg, k, a, mut chunks) in scenario(),
        value in prop::collection::vec(-10.0f32..10.0, 3),
    ) {
        for (actions, _) in &mut chunks {
            for (i, v) in actions.iter_mut().enumerate() {
                *v = value[i % a];
            }
        }
        for (action, _) in run(cfg, k, a, &chunks) {
            for (i, v) in action.iter().enumerate() {
                prop_assert!(close(*v, value[i]), "{v} vs {}", value[i]);
            }
        }
    }

    #[test]
    fn the_action_lies_within_the_predictions_for_its_time(
        (cfg, k, a, chunks) in scenario(),
    ) {
        for (t, (action, confidence)) in run(cfg, k, a, &chunks).into_iter().enumerate() {
            let preds = predictions_for(t, k, a, &chunks);
            for (i, v) in action.iter().enumerate() {
                let lo = preds.iter().map(|p| p.0[i]).fold(f32::INFINITY, f32::min);
                let hi = preds.iter().map(|p| p.0[i]).fold(f32::NEG_INFINITY, f32::max);
                prop_assert!(*v >= lo - 1e-4 && *v <= hi + 1e-4, "{v} outside [{lo}, {hi}]");
            }
            let clo = preds.iter().map(|p| p.1).fold(f32::INFINITY, f32::min);
            let chi = preds.iter().map(|p| p.1).fold(f32::NEG_INFINITY, f32::max);
            prop_assert!(
                confidence >= clo - 1e-5 && confidence <= chi + 1e-5,
                "confidence {confidence} outside [{clo}, {chi}]"
            );
        }
    }

    #[test]
    fn the_ensemble_commutes_with_affine_maps_of_the_actions(
        (cfg, k, a, chunks) in scenario(),
        scale in 0.1f32..4.0,
        shift in -5.0f32..5.0,
    ) {
        let mapped: Vec<(Vec<f32>, Vec<f32>)> = chunks
            .iter()
            .map(|(acts, c)| (acts.iter().map(|v| scale * v + shift).collect(), c.clone()))
            .collect();
        for ((x, _), (y, _)) in run(cfg, k, a, &chunks).into_iter().zip(run(cfg, k, a, &mapped)) {
            for (u, v) in x.iter().zip(&y) {
                prop_assert!(close(scale * u + shift, *v), "{} vs {v}", scale * u + shift);
            }
        }
    }
}
