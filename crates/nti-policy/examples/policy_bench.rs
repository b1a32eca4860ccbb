//! Reports timings (a reporting benchmark, not a test): inference per control step at
//! batch 1 and one training step, for the `paper` preset (one 480x640 RGB camera) and
//! the `small` preset. Run beside `scripts/policy_bench.py` (same models in PyTorch):
//!
//! ```text
//! cargo run --release --example policy_bench -- [--paper-batch 2] [--steps 3] [--no-train]
//!     [--only small|paper] [--json]
//! ```
//!
//! `--json` prints one object instead of text: `small_infer_ms`, `small_train_ms`,
//! `paper_infer_ms`, `paper_train_ms` (null where not run), the same with `_cpu_ms`
//! (CPU time of the process per step, both cores together), `threads`, `loadavg`.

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

/// Milliseconds per inference step and per training step (None when not run), wall
/// clock and CPU time of the process (both cores together).
#[derive(Clone, Copy)]
struct Timings {
    infer_ms: f64,
    infer_cpu_ms: f64,
    train_ms: Option<f64>,
    train_cpu_ms: Option<f64>,
}

/// CPU time of this process so far (user + system, all threads), in ms; 0 where
/// /proc is absent.
fn cpu_ms() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    // Fields after the command name (which may hold spaces): utime is the 12th.
    let rest = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<f64> = rest
        .split_whitespace()
        .skip(11)
        .take(2)
        .filter_map(|v| v.parse().ok())
        .collect();
    // Clock ticks of 10 ms (USER_HZ is 100 on Linux).
    f.iter().sum::<f64>() * 10.0
}

fn bench(
    name: &str,
    cfg: &PolicyConfig,
    batch: usize,
    steps: usize,
    train_too: bool,
    quiet: bool,
) -> Result<Timings, nti_policy::PolicyError> {
    let say = |s: String| {
        if !quiet {
            println!("{s}");
        }
    };
    let varmap = VarMap::new();
    let t0 = Instant::now();
    let model = ChunkingModel::new(cfg, &varmap, 0, &Device::Cpu)?;
    say(format!(
        "{name}: {:?}, {} parameters, {} image tokens, built in {:.2} s",
        cfg.variant(),
        parameter_count(&varmap),
        cfg.n_image_tokens(),
        t0.elapsed().as_secs_f64()
    ));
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
    let c = cpu_ms();
    let t = Instant::now();
    for _ in 0..n {
        policy.act(&obs)?;
    }
    let infer_ms = t.elapsed().as_secs_f64() * 1e3 / n as f64;
    let infer_cpu_ms = (cpu_ms() - c) / n as f64;
    say(format!(
        "{name}: inference per control step (batch 1, act + ensemble): {infer_ms:.1} ms"
    ));

    if !train_too {
        return Ok(Timings {
            infer_ms,
            infer_cpu_ms,
            train_ms: None,
            train_cpu_ms: None,
        });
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
    let c = cpu_ms();
    let t = Instant::now();
    for _ in 0..steps {
        trainer.step()?;
    }
    let train_ms = t.elapsed().as_secs_f64() * 1e3 / steps as f64;
    let train_cpu_ms = (cpu_ms() - c) / steps as f64;
    say(format!(
        "{name}: training step (batch {batch}, one unrolled step): {train_ms:.1} ms"
    ));
    Ok(Timings {
        infer_ms,
        infer_cpu_ms,
        train_ms: Some(train_ms),
        train_cpu_ms: Some(train_cpu_ms),
    })
}

fn json_number(v: Option<f64>) -> String {
    v.map_or_else(|| "null".to_string(), |v| format!("{v:.3}"))
}

#[derive(clap::Parser)]
#[command(
    name = "policy_bench",
    about = "Inference and training step timings of the small and paper presets"
)]
struct Args {
    /// Batch of the paper preset's training step.
    #[arg(long, default_value_t = 2)]
    paper_batch: usize,
    /// Timed steps (the small preset runs four times as many).
    #[arg(long, default_value_t = 3)]
    steps: usize,
    /// Time inference only.
    #[arg(long)]
    no_train: bool,
    /// Run one preset only.
    #[arg(long, value_parser = ["small", "paper"])]
    only: Option<String>,
    /// One JSON object instead of text.
    #[arg(long)]
    json: bool,
}

fn main() -> Result<(), nti_policy::PolicyError> {
    let args = <Args as clap::Parser>::parse();
    let (paper_batch, steps, json, only) = (args.paper_batch, args.steps, args.json, args.only);
    let train_too = !args.no_train;
    let run = |name: &str| only.as_deref().is_none_or(|o| o == name);
    let small = if run("small") {
        Some(bench(
            "small",
            &PolicyConfig::small(Variant::Racct),
            8,
            steps * 4,
            train_too,
            json,
        )?)
    } else {
        None
    };
    let paper = if run("paper") {
        Some(bench(
            "paper",
            &PolicyConfig::paper(Variant::Racct),
            paper_batch,
            steps,
            train_too,
            json,
        )?)
    } else {
        None
    };
    if json {
        let loadavg = std::fs::read_to_string("/proc/loadavg").ok().and_then(|s| {
            s.split_whitespace()
                .next()
                .and_then(|v| v.parse::<f64>().ok())
        });
        let mut fields = Vec::new();
        for (name, t) in [("small", small), ("paper", paper)] {
            fields.push(format!(
                "\"{name}_infer_ms\": {}, \"{name}_train_ms\": {}, \"{name}_infer_cpu_ms\": {}, \"{name}_train_cpu_ms\": {}",
                json_number(t.map(|t| t.infer_ms)),
                json_number(t.and_then(|t| t.train_ms)),
                json_number(t.map(|t| t.infer_cpu_ms)),
                json_number(t.and_then(|t| t.train_cpu_ms)),
            ));
        }
        println!(
            "{{{}, \"paper_batch\": {paper_batch}, \"threads\": {}, \"loadavg\": {}}}",
            fields.join(", "),
            candle_core::utils::get_num_threads(),
            json_number(loadavg),
        );
    }
    Ok(())
}
