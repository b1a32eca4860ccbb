//! The main job (`autonomous_nti`): a series of autonomous intubations with
//! RACCT on the phantom, or one on the hardware, with live progress, a line
//! (or a JSON object) per trial, and a report directory — the Table-I-style
//! summary beside the paper's RACCT row, the radar chart, a force trace per
//! trial and overlay frames of the first two trials.
//!
//! On hardware a trial ends at the step limit or when the safety layer
//! halts: the operator judges the outcome, and the loop is paced to the wall
//! clock.

use crate::hardware::{DeviceRole, HardwareDevices};
use crate::observe::{NoObserver, RunObserver};
use crate::perception::{Perception, PerceptionConfig};
use crate::report::{save_overlay, save_trial_trace, table_beside_paper};
use crate::safety_layer::SafetyLayerConfig;
use crate::system::{
    quantile, run_autonomous_trial, run_phantom_trial, shipped_checkpoint, trial_metrics,
    StepDetail, StepHook, StepLog, TrialConfig, TrialLog,
};
use crate::Error;
use nti_core::Channel;
use nti_forces::Trial;
use nti_policy::{load_lerobot, load_policy, Policy};
use nti_seg::SegmenterSpec;
use nti_sim::{CameraConfig, PhantomConfig};
use serde_json::json;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The group name of the main job's trials in its table.
pub const GROUP: &str = "racct (nti phantom)";

/// The paper's rows printed beside the main job's.
pub const PAPER_GROUPS: [&str; 2] = ["racct", "experienced_teleoperation"];

/// The seeds `seed .. seed + count` of a series (`--seed` with `--COUNT_FLAG`)
/// stay within `u64`; the error is the message for the command line, naming
/// both flags and what is seeded (`trial`, `episode`).
pub fn check_seed_range(
    seed: u64,
    count: usize,
    count_flag: &str,
    what: &str,
) -> Result<(), String> {
    match seed.checked_add(count as u64) {
        Some(_) => Ok(()),
        None => Err(format!(
            "--seed {seed} with --{count_flag} {count}: the {what} seeds pass u64::MAX"
        )),
    }
}

/// What the main job runs: the flags of `autonomous_nti` (a clap argument
/// group, flattened into the example's parser; each field's documentation is
/// its `--help` line). The Rerun flags are [`crate::observe::RerunArgs`].
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct MainJobConfig {
    /// Number of autonomous trials (at least 1).
    #[arg(long, default_value_t = 5, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=100_000))]
    pub trials: usize,
    /// Phantom seed of the first trial (trial i uses seed + i).
    #[arg(long, default_value_t = 1000)]
    pub seed: u64,
    /// Policy checkpoint directory (default: the shipped small RACCT).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Report directory.
    #[arg(long, default_value = "target/nti-report")]
    pub report: PathBuf,
    /// One JSON object per trial and a summary object on stdout.
    #[arg(long)]
    pub json: bool,
    /// Safety layer: halt when the policy's confidence stays below this, in [0, 1].
    #[arg(long, value_parser = |s: &str| SafetyLayerConfig::MIN_CONFIDENCE.parse(s))]
    pub min_confidence: Option<f64>,
    /// Safety layer: halt when |end-effector force| reaches this, newtons, in (0, 100].
    #[arg(long, value_parser = |s: &str| SafetyLayerConfig::MAX_EE_FORCE_N.parse(s))]
    pub max_ee_force_n: Option<f64>,
    /// Robot arm: fri:HOST:PORT (default: the phantom; needs --camera).
    #[arg(long, requires = "camera", value_parser = |s: &str| DeviceRole::Arm.check(s))]
    pub arm: Option<String>,
    /// Camera 1: v4l:/dev/videoN (default: the phantom's renderer; needs --arm).
    #[arg(long, requires = "arm", value_parser = |s: &str| DeviceRole::Camera.check(s))]
    pub camera: Option<String>,
    /// Prosthesis force monitor, `serial:/dev/ttyX[:BAUD]` (default: the phantom's
    /// sensors; needs `arm` and `camera`; without it a hardware run expects no prosthesis).
    // The help line is spelled out: the doc comment's brackets need code spans.
    #[arg(
        long,
        requires = "arm",
        help = "Prosthesis force monitor: serial:/dev/ttyX[:BAUD] (default: the phantom's sensors; \
                needs --arm and --camera; without it a hardware run expects no prosthesis)",
        value_parser = |s: &str| DeviceRole::Forces.check(s)
    )]
    pub forces: Option<String>,
    /// Coarse segmenter: hsv, or repvit-sam:PATH (a converted RepViT-SAM checkpoint, or a
    /// directory with weights.safetensors and model.json; docs/seg.md).
    #[arg(long, default_value = "hsv", value_parser = |s: &str| s.parse::<SegmenterSpec>())]
    pub segmenter: SegmenterSpec,
    /// The checkpoint is a LeRobot ACT `pretrained_model/` directory (config.json,
    /// model.safetensors, the normaliser files), not an nti one.
    #[arg(long, requires = "checkpoint")]
    pub lerobot: bool,
}

impl MainJobConfig {
    /// The flags' combination that no single flag's check sees: the trial
    /// seeds `seed .. seed + trials` must stay within `u64`. The error is
    /// the message for the command line.
    pub fn check_seeds(&self) -> Result<(), String> {
        check_seed_range(self.seed, self.trials, "trials", "trial")
    }

    /// Whether any hardware device is named.
    pub fn hardware(&self) -> bool {
        self.arm.is_some() || self.camera.is_some() || self.forces.is_some()
    }

    /// The trial settings: the safety limits given, and on hardware the loop
    /// paced to the wall clock (the phantom is lock-stepped to the
    /// commands), without a prosthesis age check when no monitor is named.
    pub fn trial_config(&self) -> TrialConfig {
        let mut config = TrialConfig::default();
        if let Some(c) = self.min_confidence {
            config.safety.min_confidence = c;
        }
        if let Some(f) = self.max_ee_force_n {
            config.safety.max_ee_force_n = f;
        }
        config.pace_to_wall_clock = self.hardware();
        if self.hardware() && self.forces.is_none() {
            config.safety.max_prosthesis_age_s = None;
        }
        config
    }
}

/// Run the main job, writing the trial lines (or JSON objects) and the
/// summary to `out` and the report directory to `config.report`.
pub fn run_main_job(config: &MainJobConfig, out: &mut dyn Write) -> Result<(), Error> {
    run_main_job_observed(config, out, &mut NoObserver)
}

/// [`run_main_job`] with an observer told of every trial and control step
/// (the Rerun recorder of `autonomous_nti --rerun`), finished at the end.
pub fn run_main_job_observed(
    config: &MainJobConfig,
    out: &mut dyn Write,
    observer: &mut dyn RunObserver,
) -> Result<(), Error> {
    let checkpoint = config.checkpoint.clone().unwrap_or_else(shipped_checkpoint);
    let loaded = if config.lerobot {
        load_lerobot(&checkpoint)
    } else {
        load_policy(&checkpoint)
    };
    let mut policy = loaded.map_err(|e| {
        let hint = if config.lerobot {
            "a LeRobot ACT checkpoint is its pretrained_model/ directory"
        } else {
            "regenerate the shipped model with scripts/make_shipped_model.sh"
        };
        Error::Config(format!("{}: {e} ({hint})", checkpoint.display()))
    })?;
    let perception = Perception::open(
        PerceptionConfig::for_model(policy.config()),
        &config.segmenter,
    )?;
    let report = &config.report;
    let overlays = report.join("overlays");
    let traces = report.join("force_traces");
    for d in [report, &overlays, &traces] {
        std::fs::create_dir_all(d).map_err(|source| io_error(d, source))?;
    }
    let trial_config = config.trial_config();
    let trials = if config.hardware() { 1 } else { config.trials };
    let mut logs: Vec<(u64, TrialLog)> = Vec::new();
    for i in 0..trials {
        let seed = config.seed + i as u64;
        let progress = Progress::new(i, trials, config.json);
        observer.begin(i, seed, &checkpoint.display().to_string());
        let mut on_step = |log: &StepLog, frame: &image::RgbImage, d: &StepDetail<'_>| {
            progress.step(log);
            observer.step(log, frame, d);
            let k = (log.time_s / trial_config.control_period_s).round() as usize;
            if i < 2 && k.is_multiple_of(10) {
                save_overlay(
                    &overlays.join(format!("trial{i:02}_step{k:03}.png")),
                    frame,
                    d.perceived,
                );
            }
        };
        let log = if config.hardware() {
            run_hardware_trial(
                config,
                &mut policy,
                &perception,
                &trial_config,
                &mut on_step,
            )?
        } else {
            run_phantom_trial(
                &mut policy,
                &perception,
                &PhantomConfig::default(),
                &CameraConfig::default(),
                seed,
                &trial_config,
                &mut on_step,
            )
            .map_err(|e| Error::Config(format!("trial {} (seed {seed}): {e}", i + 1)))?
        };
        progress.bar.finish_and_clear();
        observer.end(&log.end.to_string());
        let title = format!("trial {} (seed {seed}): {}", i + 1, log.end);
        save_trial_trace(&log, &title, &traces.join(format!("trial{i:02}.png")))?;
        let line = if config.json {
            trial_json(i, seed, &log).to_string()
        } else {
            trial_line(i, seed, &log)
        };
        writeln!(out, "{line}").map_err(|e| io_error(Path::new("stdout"), e))?;
        logs.push((seed, log));
    }
    observer.finish()?;
    summarise(config, &logs, out)
}

/// The one hardware trial: the devices opened from their specifications, the
/// operator as the judge (the loop runs to the step limit or a halt).
fn run_hardware_trial(
    config: &MainJobConfig,
    policy: &mut dyn Policy,
    perception: &Perception,
    trial_config: &TrialConfig,
    on_step: &mut StepHook<'_>,
) -> Result<TrialLog, Error> {
    let (Some(arm), Some(camera)) = (&config.arm, &config.camera) else {
        return Err(Error::Config(
            "hardware needs both --arm fri:HOST:PORT and --camera v4l:/dev/videoN".into(),
        ));
    };
    let mut hardware = HardwareDevices::open(arm, camera, config.forces.as_deref())?;
    let mut judge = || None;
    run_autonomous_trial(
        hardware.devices(),
        policy,
        perception,
        trial_config,
        &mut judge,
        on_step,
    )
}

/// Control-step latencies of a trial, milliseconds.
fn latencies_ms(log: &TrialLog) -> Vec<f64> {
    log.steps.iter().map(|s| s.decide_s * 1e3).collect()
}

/// The JSON object of trial `i` (0-based): outcome, duration, steps, the
/// retraction after a halt, per-channel peaks and log impulses, latency and
/// confidence.
pub fn trial_json(i: usize, seed: u64, log: &TrialLog) -> serde_json::Value {
    let metrics = trial_metrics(log);
    let lat = latencies_ms(log);
    let confidence: Vec<f64> = log.steps.iter().map(|s| f64::from(s.confidence)).collect();
    let per = |f: fn(&nti_forces::ChannelMetrics) -> f64| {
        metrics
            .as_ref()
            .map(|m| m.per_channel(f))
            .unwrap_or_default()
    };
    json!({
        "trial": i + 1, "seed": seed, "success": log.end.is_success(), "end": log.end.to_string(),
        "duration_s": metrics.as_ref().map_or(0.0, |m| m.duration_s), "steps": log.steps.len(),
        "retract_steps": log.retract_steps,
        "retract_aborted": log.retract_aborted.as_ref().map(|r| r.to_string()),
        "arm_left": log.arm_left.map(|a| format!("{a:?}").to_lowercase()),
        "peak_n": per(|c| c.peak_n), "log_impulse": per(|c| c.log_impulse),
        "latency_p50_ms": quantile(&lat, 0.5), "latency_p99_ms": quantile(&lat, 0.99),
        "confidence_p50": quantile(&confidence, 0.5),
        "confidence_min": confidence.iter().copied().fold(f64::INFINITY, f64::min),
    })
}

/// The text line of trial `i` (0-based): outcome, duration, steps, the
/// largest peak over the channels and the median latency.
pub fn trial_line(i: usize, seed: u64, log: &TrialLog) -> String {
    let metrics = trial_metrics(log);
    let peak = metrics.as_ref().map_or(f64::NAN, |m| {
        Channel::ALL
            .iter()
            .map(|c| m.channel(*c).peak_n)
            .fold(0.0, f64::max)
    });
    format!(
        "trial {:>2} seed {seed}: {:<40} {:5.1} s  {:3} steps  max peak {:4.2} N  decide p50 {:.1} ms",
        i + 1,
        log.end,
        metrics.as_ref().map_or(0.0, |m| m.duration_s),
        log.steps.len(),
        peak,
        quantile(&latencies_ms(log), 0.5)
    )
}

/// The table beside the paper, the radar chart, and the summary (a JSON
/// object or the Markdown table and the latency line).
fn summarise(
    config: &MainJobConfig,
    logs: &[(u64, TrialLog)],
    out: &mut dyn Write,
) -> Result<(), Error> {
    let report = &config.report;
    let trials: Vec<Trial> = logs
        .iter()
        .filter_map(|(_, log)| {
            trial_metrics(log).map(|metrics| Trial {
                group: GROUP.into(),
                success: log.end.is_success(),
                metrics,
            })
        })
        .collect();
    let lat: Vec<f64> = logs.iter().flat_map(|(_, l)| latencies_ms(l)).collect();
    let (table, markdown) = table_beside_paper(
        report,
        &trials,
        &PAPER_GROUPS,
        "RACCT on the phantom beside the paper",
    )?;
    let row = table.row(GROUP);
    let mean = |s: Option<&nti_forces::Stat>| s.and_then(|s| s.mean);
    let text = if config.json {
        let per = |f: &dyn Fn(&nti_forces::GroupSummary, usize) -> Option<f64>| {
            let mut o = serde_json::Map::new();
            for c in Channel::ALL {
                o.insert(c.name().into(), json!(row.and_then(|r| f(r, c.index()))));
            }
            serde_json::Value::Object(o)
        };
        json!({
            "summary": true,
            "trials": logs.len(),
            "success_rate": row.map_or(0.0, |r| r.success_rate),
            "mean_time_s": mean(row.map(|r| &r.time_s)),
            "mean_peak_n": per(&|r, i| r.peak_n[i].mean),
            "mean_log_impulse": per(&|r, i| r.log_impulse[i].mean),
            "latency_p50_ms": quantile(&lat, 0.5),
            "latency_p99_ms": quantile(&lat, 0.99),
            "report": report.display().to_string(),
        })
        .to_string()
    } else {
        format!(
            "\n{markdown}\ncontrol step (frame in hand to command ready): p50 {:.1} ms, p99 {:.1} ms over {} steps\nreport: {}",
            quantile(&lat, 0.5),
            quantile(&lat, 0.99),
            lat.len(),
            report.display()
        )
    };
    writeln!(out, "{text}").map_err(|e| io_error(Path::new("stdout"), e))
}

fn io_error(path: &Path, source: std::io::Error) -> Error {
    Error::Io {
        path: path.display().to_string(),
        source,
    }
}

/// The live progress line of one trial (hidden under `--json`).
struct Progress {
    bar: indicatif::ProgressBar,
}

impl Progress {
    fn new(trial: usize, trials: usize, quiet: bool) -> Self {
        let bar = if quiet {
            indicatif::ProgressBar::hidden()
        } else {
            indicatif::ProgressBar::new_spinner()
        };
        bar.set_prefix(format!("trial {}/{}", trial + 1, trials));
        if let Ok(s) = indicatif::ProgressStyle::with_template("{prefix} {spinner} {msg}") {
            bar.set_style(s);
        }
        Self { bar }
    }

    fn step(&self, log: &StepLog) {
        self.bar.set_message(format!(
            "t {:5.1} s  x {:6.1} mm  z {:6.1} mm  θ {:5.1}°  |F_ee| {:4.2} N  confidence {:.2}{}",
            log.time_s,
            log.pose.x_m * 1e3,
            log.pose.z_m * 1e3,
            log.pose.theta_rad.to_degrees(),
            log.ee_force.norm_n(),
            log.confidence,
            if log.tube_found { "" } else { "  (no tube)" }
        ));
        self.bar.tick();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[test]
    fn seed_ranges_within_u64_pass_and_past_it_name_both_flags() {
        assert!(check_seed_range(u64::MAX - 2, 2, "trials", "trial").is_ok());
        assert!(check_seed_range(0, 100_000, "trials", "trial").is_ok());
        let err = check_seed_range(u64::MAX - 1, 2, "episodes", "episode").unwrap_err();
        assert_eq!(
            err,
            format!(
                "--seed {} with --episodes 2: the episode seeds pass u64::MAX",
                u64::MAX - 1
            )
        );
    }

    #[test]
    fn the_flags_default_to_five_phantom_trials_from_seed_1000() {
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            job: MainJobConfig,
        }
        let job = Cli::try_parse_from(["x"]).unwrap().job;
        assert_eq!((job.trials, job.seed), (5, 1000));
        assert_eq!(job.report, PathBuf::from("target/nti-report"));
        assert!(!job.hardware() && !job.json && !job.lerobot);
        assert!(job.check_seeds().is_ok());
        let past = Cli::try_parse_from(["x", "--seed", &u64::MAX.to_string()]).unwrap();
        assert!(past.job.check_seeds().unwrap_err().contains("--trials 5"));
        assert!(Cli::try_parse_from(["x", "--trials", "0"]).is_err());
        assert!(Cli::try_parse_from(["x", "--lerobot"]).is_err());
    }
}
