//! Reports timings (a reporting benchmark, not a test): inference per control step at
//! batch 1 and one training step, for the `paper` preset (one 480x640 RGB camera) and
//! the `small` preset. Run beside `scripts/policy_bench.py` (same models in PyTorch):
//!
//! ```text
//! cargo run --release --example policy_bench -- [--paper-batch 2] [--steps 3] [--no-train]
//! ```

use std::time::Instant;

use candle_core::Device;
use candle_nn::VarMap;
use nti_policy::{
    parameter_count, ChunkingModel, ChunkingPolicy, NormStats, Observation, Policy, PolicyConfig,
    TrainConfig, Trainer, TrainingEpisode, Variant,
};

fn episode(cfg: &PolicyConfig, len: usize) -> TrainingEpisode {
    let n = cfg.image_channels * cfg.image_height * cfg.image_width;
    TrainingEpisode::new(
        [cfg.image_channels, cfg.image_height, cfg.image_width],
        (0..len * n)
            .map(|i| ((i * 2_654_435_761) % 1000) as f32 / 1000.0)
            .collect(),
        cfg.state_dim,
        (0..len * cfg.state_dim)
            .map(|i| (i as f32 * 0.1).sin())
            .collect(),
        cfg.action_dim,
        (0..len * cfg.action_dim)
            .map(|i| (i as f32 * 0.2).cos())
            .collect(),
    )
    .expect("synthetic episode")
}

fn bench(
    name: &str,
    cfg: &PolicyConfig,
    batch: usize,
    steps: usize,
    train_too: bool,
) -> Result<(), nti_policy::PolicyError> {
    let varmap = VarMap::new();
    let t0 = Instant::now();
    let model = ChunkingModel::new(cfg, &varmap, 0, &Device::Cpu)?;
    println!(
        "{name}: {:?}, {} parameters, {} image tokens, built in {:.2} s",
        cfg.variant(),
        parameter_count(&varmap),
        cfg.n_image_tokens(),
        t0.elapsed().as_secs_f64()
    );
    let stats = NormStats::identity(cfg.image_channels, cfg.state_dim, cfg.action_dim);
    let mut policy = ChunkingPolicy::new(model, varmap, stats)?;
    let ep = episode(cfg, 1);
    let obs = Observation {
        image_shape: [cfg.image_channels, cfg.image_height, cfg.image_width],
        image: ep.image(0).to_vec(),
        state: ep.state(0).to_vec(),
    };
    policy.act(&obs)?; // warm-up
    let n = steps.max(1) * 2;
    let t = Instant::now();
    for _ in 0..n {
        policy.act(&obs)?;
    }
    println!(
        "{name}: inference per control step (batch 1, act + ensemble): {:.1} ms",
        t.elapsed().as_secs_f64() * 1e3 / n as f64
    );

    if !train_too {
        return Ok(());
    }
    let mut tcfg = cfg.clone();
    tcfg.recurrent_window = 1;
    let train = TrainConfig {
        steps: steps + 1,
        batch_size: batch,
        validation_episodes: 0,
        progress: false,
        ..TrainConfig::small()
    };
    let mut trainer = Trainer::new(&tcfg, &train, vec![episode(&tcfg, batch + 2)])?;
    trainer.step()?; // warm-up
    let t = Instant::now();
    for _ in 0..steps {
        trainer.step()?;
    }
    println!(
        "{name}: training step (batch {batch}, one unrolled step): {:.1} ms",
        t.elapsed().as_secs_f64() * 1e3 / steps as f64
    );
    Ok(())
}

fn main() -> Result<(), nti_policy::PolicyError> {
    let mut paper_batch = 2;
    let mut steps = 3;
    let mut train_too = true;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        if a == "--no-train" {
            train_too = false;
            continue;
        }
        let v = args.next().and_then(|v| v.parse().ok());
        match (a.as_str(), v) {
            ("--paper-batch", Some(v)) => paper_batch = v,
            ("--steps", Some(v)) => steps = v,
            _ => {
                eprintln!("usage: policy_bench [--paper-batch N] [--steps N] [--no-train]");
                std::process::exit(2);
            }
        }
    }
    bench(
        "small",
        &PolicyConfig::small(Variant::Racct),
        8,
        steps * 4,
        train_too,
    )?;
    bench(
        "paper",
        &PolicyConfig::paper(Variant::Racct),
        paper_batch,
        steps,
        train_too,
    )?;
    Ok(())
}
