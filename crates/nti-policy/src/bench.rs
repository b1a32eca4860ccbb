//! Timing of a preset's control step and training step (what `policy_bench` reports,
//! and what `scripts/bench_side_by_side.py` compares with the same models in PyTorch).
//! A reporting benchmark, not a test: the figures depend on the machine and its load.
//!
//! ```
//! use nti_policy::bench::{time_preset, BenchReport};
//! use nti_policy::{PolicyConfig, Variant};
//! let mut cfg = PolicyConfig::small(Variant::Racct);
//! cfg.chunk_size = 5;
//! let mut lines = Vec::new();
//! let cpu = candle_core::Device::Cpu;
//! let small = time_preset("small", &cfg, 2, 1, true, &cpu, &mut |line| lines.push(line))?;
//! assert!(small.infer_ms > 0.0 && small.train_ms.is_some());
//! assert_eq!(lines.len(), 3); // built, inference, training
//! let report = BenchReport {
//!     small: Some(small),
//!     paper: None,
//!     paper_batch: 2,
//!     threads: 2,
//!     loadavg: None,
//!     device: "cpu".into(),
//!     kernels: "fast",
//!     allocator: "system",
//!     candle_threads: Some(1),
//! };
//! assert!(report.to_json().contains("\"paper_infer_ms\": null"));
//! assert!(report.to_json().contains("\"device\": \"cpu\""));
//! # Ok::<(), nti_policy::PolicyError>(())
//! ```

use crate::device::device_name;
use crate::{
    parameter_count, ChunkingModel, ChunkingPolicy, NormStats, Observation, Policy, PolicyConfig,
    PolicyError, TrainConfig, Trainer, TrainingEpisode,
};
use candle_core::Device;
use candle_nn::VarMap;
use std::time::Instant;

/// A deterministic synthetic episode of `len` steps shaped for `cfg` (pixels in [0, 1),
/// smooth states and actions): the input of the timings, never of a training that
/// matters.
pub fn synthetic_episode(cfg: &PolicyConfig, len: usize) -> Result<TrainingEpisode, PolicyError> {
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
}

/// CPU time of this process so far (user + system, all threads), milliseconds; 0 where
/// `/proc` is absent.
pub fn process_cpu_ms() -> f64 {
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

/// Minor page faults of this process so far (all threads): each is a page the kernel
/// zeroed and mapped on first touch, typically a fresh allocation's; 0 where `/proc` is
/// absent.
pub fn process_minor_faults() -> u64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0;
    };
    // Fields after the command name: minflt is the 10th field of the line.
    let rest = stat.rsplit(')').next().unwrap_or("");
    rest.split_whitespace()
        .nth(7)
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

/// Milliseconds per control step (batch 1, `act` with its ensemble) and per training
/// step (`None` when not run), wall clock and CPU time of the process (all cores), and
/// the minor page faults per step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PresetTimings {
    /// Wall time per control step, ms.
    pub infer_ms: f64,
    /// CPU time per control step, ms.
    pub infer_cpu_ms: f64,
    /// Minor page faults per control step ([`process_minor_faults`]).
    pub infer_faults: f64,
    /// Wall time per training step, ms.
    pub train_ms: Option<f64>,
    /// CPU time per training step, ms.
    pub train_cpu_ms: Option<f64>,
    /// Minor page faults per training step.
    pub train_faults: Option<f64>,
}

/// Times preset `cfg` (named `name` in the progress lines) on `device`: builds the
/// model, one warm-up control step, then `2 × max(steps, 1)` timed ones; with
/// `train_too` a trainer on a synthetic episode (recurrent window 1, batch `batch`),
/// one warm-up step and `steps` timed ones. Each stage's line goes to `say` as it
/// finishes. A control step ends with its action on the host; each timed stage ends
/// with [`Device::synchronize`], so a GPU's queued work is inside the time.
pub fn time_preset(
    name: &str,
    cfg: &PolicyConfig,
    batch: usize,
    steps: usize,
    train_too: bool,
    device: &Device,
    say: &mut dyn FnMut(String),
) -> Result<PresetTimings, PolicyError> {
    let varmap = VarMap::new();
    let t0 = Instant::now();
    let model = ChunkingModel::new(cfg, &varmap, 0, device)?;
    device.synchronize()?;
    say(format!(
        "{name}: {:?}, {} parameters, {} image tokens, on {}, built in {:.2} s",
        cfg.variant(),
        parameter_count(&varmap),
        cfg.n_image_tokens(),
        device_name(device),
        t0.elapsed().as_secs_f64()
    ));
    let stats = NormStats::identity(cfg.image_channels, cfg.state_dim, cfg.action_dim);
    let mut policy = ChunkingPolicy::new(model, varmap, stats)?;
    let ep = synthetic_episode(cfg, 1)?;
    let obs = Observation {
        image_shape: [cfg.image_channels, cfg.image_height, cfg.image_width],
        image: ep.image(0).to_vec(),
        state: ep.state(0).to_vec(),
    };
    policy.act(&obs)?; // warm-up
    let n = steps.max(1) * 2;
    let (f, c, t) = (process_minor_faults(), process_cpu_ms(), Instant::now());
    for _ in 0..n {
        policy.act(&obs)?;
    }
    device.synchronize()?;
    let infer_ms = t.elapsed().as_secs_f64() * 1e3 / n as f64;
    let infer_cpu_ms = (process_cpu_ms() - c) / n as f64;
    let infer_faults = process_minor_faults().saturating_sub(f) as f64 / n as f64;
    say(format!(
        "{name}: inference per control step (batch 1, act + ensemble): {infer_ms:.1} ms"
    ));
    let mut timings = PresetTimings {
        infer_ms,
        infer_cpu_ms,
        infer_faults,
        train_ms: None,
        train_cpu_ms: None,
        train_faults: None,
    };
    if !train_too {
        return Ok(timings);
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
    let episodes = vec![synthetic_episode(&tcfg, batch + 2)?];
    let mut trainer = Trainer::new_on(&tcfg, &train, episodes, device)?;
    trainer.step()?; // warm-up
    device.synchronize()?;
    let (f, c, t) = (process_minor_faults(), process_cpu_ms(), Instant::now());
    for _ in 0..steps {
        trainer.step()?;
    }
    device.synchronize()?;
    let train_ms = t.elapsed().as_secs_f64() * 1e3 / steps as f64;
    timings.train_ms = Some(train_ms);
    timings.train_cpu_ms = Some((process_cpu_ms() - c) / steps as f64);
    timings.train_faults = Some(process_minor_faults().saturating_sub(f) as f64 / steps as f64);
    say(format!(
        "{name}: training step (batch {batch}, one unrolled step): {train_ms:.1} ms"
    ));
    Ok(timings)
}

/// The figures of one `policy_bench` run, as its `--json` prints them.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchReport {
    /// The small preset's timings, if it ran.
    pub small: Option<PresetTimings>,
    /// The paper preset's timings, if it ran.
    pub paper: Option<PresetTimings>,
    /// Batch of the paper preset's training step.
    pub paper_batch: usize,
    /// Threads of Candle's CPU backend.
    pub threads: usize,
    /// The 1-minute load average when the run ended, where known.
    pub loadavg: Option<f64>,
    /// The device the models ran on (`cpu`, `cuda:0`; [`device_name`]).
    pub device: String,
    /// `fast` (the crate's CPU kernels where they apply) or `stock` (Candle's ops
    /// throughout, [`crate::device::with_stock_kernels`]).
    pub kernels: &'static str,
    /// The binary's global allocator (`mimalloc`, `system`).
    pub allocator: &'static str,
    /// The size of Candle's element-wise pool (`CANDLE_NUM_THREADS`), `None` for
    /// Candle's default ([`crate::threads`]).
    pub candle_threads: Option<usize>,
}

impl BenchReport {
    /// One JSON object: `small_infer_ms`, `small_train_ms`, `small_infer_cpu_ms`,
    /// `small_train_cpu_ms`, `small_infer_faults`, `small_train_faults`, the same for
    /// `paper` (null where not run), `paper_batch`, `threads`, `loadavg`, `device`,
    /// `kernels`, `allocator` and `candle_threads` (null for Candle's default).
    pub fn to_json(&self) -> String {
        let number = |v: Option<f64>| v.map_or_else(|| "null".to_string(), |v| format!("{v:.3}"));
        let fields: Vec<String> = [("small", self.small), ("paper", self.paper)]
            .iter()
            .map(|(name, t)| {
                format!(
                    "\"{name}_infer_ms\": {}, \"{name}_train_ms\": {}, \"{name}_infer_cpu_ms\": {}, \"{name}_train_cpu_ms\": {}, \"{name}_infer_faults\": {}, \"{name}_train_faults\": {}",
                    number(t.map(|t| t.infer_ms)),
                    number(t.and_then(|t| t.train_ms)),
                    number(t.map(|t| t.infer_cpu_ms)),
                    number(t.and_then(|t| t.train_cpu_ms)),
                    number(t.map(|t| t.infer_faults)),
                    number(t.and_then(|t| t.train_faults)),
                )
            })
            .collect();
        format!(
            "{{{}, \"paper_batch\": {}, \"threads\": {}, \"loadavg\": {}, \"device\": {}, \"kernels\": {}, \"allocator\": {}, \"candle_threads\": {}}}",
            fields.join(", "),
            self.paper_batch,
            self.threads,
            number(self.loadavg),
            serde_json::Value::from(self.device.as_str()),
            serde_json::Value::from(self.kernels),
            serde_json::Value::from(self.allocator),
            serde_json::Value::from(self.candle_threads),
        )
    }
}

/// The 1-minute load average from `/proc/loadavg`, where there is one.
pub fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg").ok().and_then(|s| {
        s.split_whitespace()
            .next()
            .and_then(|v| v.parse::<f64>().ok())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_json_is_one_object_with_every_field() {
        let t = PresetTimings {
            infer_ms: 1.25,
            infer_cpu_ms: 2.5,
            infer_faults: 12.0,
            train_ms: Some(30.0),
            train_cpu_ms: None,
            train_faults: Some(700.5),
        };
        let report = BenchReport {
            small: Some(t),
            paper: None,
            paper_batch: 2,
            threads: 4,
            loadavg: Some(0.5),
            device: "cuda:1".into(),
            kernels: "stock",
            allocator: "mimalloc",
            candle_threads: None,
        };
        let v: serde_json::Value = serde_json::from_str(&report.to_json()).unwrap();
        assert_eq!(v["small_infer_ms"], 1.25);
        assert_eq!(v["small_train_ms"], 30.0);
        assert!(v["small_train_cpu_ms"].is_null() && v["paper_infer_ms"].is_null());
        assert_eq!(
            (v["paper_batch"].as_u64(), v["threads"].as_u64()),
            (Some(2), Some(4))
        );
        assert_eq!(v["loadavg"], 0.5);
        assert_eq!(
            (v["device"].as_str(), v["kernels"].as_str()),
            (Some("cuda:1"), Some("stock"))
        );
        assert_eq!(v["allocator"].as_str(), Some("mimalloc"));
        assert_eq!(
            (
                v["small_infer_faults"].as_f64(),
                v["small_train_faults"].as_f64()
            ),
            (Some(12.0), Some(700.5))
        );
        assert!(v["paper_train_faults"].is_null());
        assert!(v["candle_threads"].is_null());
        let pooled = BenchReport {
            candle_threads: Some(1),
            ..report
        };
        let v: serde_json::Value = serde_json::from_str(&pooled.to_json()).unwrap();
        assert_eq!(v["candle_threads"].as_u64(), Some(1));
    }

    #[test]
    fn this_process_counts_the_pages_it_touches_first() {
        // 64 MiB of fresh pages, each written once: at least one fault per 2 MiB (the
        // largest page a fault maps) wherever /proc is there.
        if !std::path::Path::new("/proc/self/stat").exists() {
            return;
        }
        let before = process_minor_faults();
        let mut block = vec![0u8; 64 << 20];
        for i in (0..block.len()).step_by(4096) {
            block[i] = 1;
        }
        std::hint::black_box(&block);
        assert!(process_minor_faults() >= before + 32);
    }

    #[test]
    fn the_synthetic_episode_has_the_preset_shapes_and_is_deterministic() {
        let cfg = PolicyConfig::small(crate::Variant::Act);
        let a = synthetic_episode(&cfg, 3).unwrap();
        let b = synthetic_episode(&cfg, 3).unwrap();
        assert_eq!(a.len(), 3);
        assert_eq!(a.image(2), b.image(2));
        assert_eq!(a.state(1).len(), cfg.state_dim);
        assert!(a.image(0).iter().all(|p| (0.0..1.0).contains(p)));
    }
}
