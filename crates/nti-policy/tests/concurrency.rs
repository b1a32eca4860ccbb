//! Two or more models in one process: forward passes and training steps run at once
//! from several threads give, bit for bit, what each gives alone.
//!
//! The fast kernels run every step on rayon's pool, and a rayon worker that waits for a
//! stolen half of a parallel loop runs other pending work meanwhile, another model's
//! whole step included. Per-thread scratch held across such a wait is reused by the
//! nested step (issue 15: the im2col buffer, "RefCell already borrowed"); these tests
//! keep the pool's queue full so that such nesting happens many times per run.

mod common;

use std::sync::Barrier;

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use common::{episode, quick, tiny};
use nti_policy::{BackboneConfig, ChunkingModel, PolicyConfig, StepInput, Trainer, Variant};

/// Forward passes per thread in the concurrent phase.
const REPEATS: usize = 16;

/// A ResNet-18 at width 4 on 48x64 images (3x3 and 7x7 convolutions: im2col on every
/// layer but the 1x1 shortcuts).
fn resnet() -> PolicyConfig {
    PolicyConfig {
        image_channels: 3,
        image_height: 48,
        image_width: 64,
        backbone: BackboneConfig::ResNet18 { base_width: 4 },
        ..tiny(Variant::Racct)
    }
}

/// A deterministic pattern of the given shape (`seed` shifts it).
fn pattern(shape: &[usize], seed: f32) -> Tensor {
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n)
        .map(|i| ((i as f32 * 0.37 + seed).sin() * 0.8).max(0.0))
        .collect();
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

/// The bit patterns of every output of two recurrent steps.
fn step_bits(model: &ChunkingModel, image: &Tensor, state: &Tensor) -> Vec<u32> {
    let bits = |t: &Tensor| -> Vec<u32> {
        t.flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
            .into_iter()
            .map(f32::to_bits)
            .collect()
    };
    let input = StepInput {
        image,
        state,
        target: None,
    };
    let first = model.forward_step(&input, None).unwrap();
    let second = model
        .forward_step(&input, Some(&first.decoder_out))
        .unwrap();
    let mut out = bits(&first.actions);
    out.extend(bits(&second.actions));
    out.extend(bits(second.confidence.as_ref().unwrap()));
    out.extend(bits(&second.decoder_out));
    out
}

/// One model with its inputs, and what two steps of it give when nothing else runs.
struct Case {
    model: ChunkingModel,
    image: Tensor,
    state: Tensor,
    alone: Vec<u32>,
}

fn case(cfg: &PolicyConfig, seed: u64) -> Case {
    let varmap = VarMap::new();
    let model = ChunkingModel::new(cfg, &varmap, seed, &Device::Cpu).unwrap();
    let image = pattern(
        &[2, cfg.image_channels, cfg.image_height, cfg.image_width],
        seed as f32,
    );
    let state = pattern(&[2, cfg.state_dim], seed as f32 + 0.5);
    let alone = step_bits(&model, &image, &state);
    Case {
        model,
        image,
        state,
        alone,
    }
}

#[test]
fn concurrent_forward_passes_of_several_models_match_each_run_alone() {
    let cfg = resnet();
    let cases: Vec<Case> = (0..4).map(|seed| case(&cfg, seed)).collect();
    // Two threads per model, all released at once.
    let start = Barrier::new(2 * cases.len());
    std::thread::scope(|s| {
        let handles: Vec<_> = cases
            .iter()
            .chain(&cases)
            .map(|c| {
                let start = &start;
                s.spawn(move || {
                    start.wait();
                    (0..REPEATS)
                        .map(|_| step_bits(&c.model, &c.image, &c.state) == c.alone)
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for (i, h) in handles.into_iter().enumerate() {
            let same = h.join().expect("a concurrent forward pass panicked");
            assert!(
                same.iter().all(|&s| s),
                "thread {i}: outputs differ from the model run alone: {same:?}"
            );
        }
    });
}

/// Models with 256x256 inputs (64 k pixels, from which steps run with warm helpers
/// that keep rayon's other workers taking the step's work instead of sleeping): two
/// models' steps at once, each helper possibly landing on a thread that runs the other
/// model's step, give what each gives alone.
#[test]
fn concurrent_forward_passes_with_warm_helpers_match_each_run_alone() {
    let cfg = PolicyConfig {
        image_height: 256,
        image_width: 256,
        ..resnet()
    };
    let cases: Vec<Case> = (0..2).map(|seed| case(&cfg, seed)).collect();
    let start = Barrier::new(2 * cases.len());
    std::thread::scope(|s| {
        let handles: Vec<_> = cases
            .iter()
            .chain(&cases)
            .map(|c| {
                let start = &start;
                s.spawn(move || {
                    start.wait();
                    (0..4)
                        .map(|_| step_bits(&c.model, &c.image, &c.state) == c.alone)
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for (i, h) in handles.into_iter().enumerate() {
            let same = h.join().expect("a concurrent forward pass panicked");
            assert!(
                same.iter().all(|&s| s),
                "thread {i}: outputs differ from the model run alone: {same:?}"
            );
        }
    });
}

/// Losses, gradient norms and the final outputs of `steps` training steps.
fn training_bits(trainer: &mut Trainer, steps: usize, image: &Tensor, state: &Tensor) -> Vec<u32> {
    let mut out = Vec::new();
    for _ in 0..steps {
        let r = trainer.step().unwrap();
        out.push(r.loss.to_bits());
        out.push(r.grad_norm.to_bits());
    }
    out.extend(step_bits(trainer.model(), image, state));
    out
}

#[test]
fn concurrent_training_and_inference_match_each_run_alone() {
    let cfg = resnet();
    let steps = 2;
    let trainer = || {
        let eps = vec![episode(&cfg, 10, 0.0), episode(&cfg, 8, 0.3)];
        Trainer::new(&cfg, &quick(steps), eps).unwrap()
    };
    let image = pattern(&[2, 3, cfg.image_height, cfg.image_width], 0.25);
    let state = pattern(&[2, cfg.state_dim], 0.75);
    let alone = training_bits(&mut trainer(), steps, &image, &state);
    let infer = case(&cfg, 7);

    let mut trainers: Vec<Trainer> = (0..3).map(|_| trainer()).collect();
    let start = Barrier::new(trainers.len() + 2);
    std::thread::scope(|s| {
        let train: Vec<_> = trainers
            .iter_mut()
            .map(|t| {
                let (start, image, state) = (&start, &image, &state);
                s.spawn(move || {
                    start.wait();
                    training_bits(t, steps, image, state)
                })
            })
            .collect();
        let infer: Vec<_> = (0..2)
            .map(|_| {
                let (start, c) = (&start, &infer);
                s.spawn(move || {
                    start.wait();
                    (0..REPEATS)
                        .map(|_| step_bits(&c.model, &c.image, &c.state) == c.alone)
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for (i, h) in train.into_iter().enumerate() {
            let got = h.join().expect("a concurrent training step panicked");
            assert!(
                got == alone,
                "trainer {i}: the training differs from one run alone"
            );
        }
        for h in infer {
            let same = h.join().expect("a concurrent forward pass panicked");
            assert!(
                same.iter().all(|&s| s),
                "inference beside training: {same:?}"
            );
        }
    });
}
