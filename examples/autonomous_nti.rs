//! The main job: autonomous nasotracheal intubation with RACCT.
//!
//! `cargo run --release --example autonomous_nti -- [--trials 5] [--seed 1000]
//! [--checkpoint DIR] [--report DIR] [--json]`
//!
//! By default: the physics phantom and the shipped small RACCT checkpoint
//! (`testdata/models/racct-small`). Each trial runs the control loop — Camera-1 frame,
//! segmentation and tube tracking, the policy with its confidence-weighted ensemble,
//! the always-on safety layer, the arm — until the phantom judges success or failure.
//! Then per-trial metrics, the Table-I-style summary beside the paper's RACCT row, and a
//! report directory (radar chart, force traces, overlay frames, tables).
//!
//! Hardware by flags: `--arm fri:HOST:PORT`, `--camera v4l:/dev/videoN` (feature `v4l`),
//! `--forces serial:/dev/ttyX` (feature `serial`). On hardware a trial ends at the step
//! limit or when the safety layer halts; the operator judges the outcome.
//!
//! `--json` prints one JSON object per trial and a summary object (success_rate, means,
//! control-step latency p50/p99 in ms). After a halt, `arm_left` says whether the arm was
//! retracted and held (`held`) or stopped in place (`stopped`), and `retract_aborted` why a
//! retraction ended early.
//!
//! A bad flag (a NaN or out-of-range `--max-ee-force-n` or `--min-confidence`, zero
//! trials, seeds past `u64::MAX`) exits with status 2 and names the flag.

use clap::{CommandFactory, Parser};
use nti::hardware::DeviceSpec;
use nti::perception::{Perceived, Perception, PerceptionConfig};
use nti::safety_layer::SafetyLayerConfig;
use nti::system::{
    quantile, run_autonomous_trial, run_phantom_trial, trial_metrics, StepLog, TrialConfig,
    TrialLog,
};
use nti_core::Channel;
use nti_forces::{
    plot_force_trace, plot_radar, read_reference_csv, EvaluationTable, ForceTrace, RadarSeries,
    SafetyThresholds, Trial,
};
use nti_policy::{load_policy, Policy};
use nti_seg::{render_overlay, OverlayStyle};
use nti_sim::{CameraConfig, PhantomConfig};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

const PAPER_TABLE: &str = include_str!("../testdata/table1.csv");
const GROUP: &str = "racct (nti phantom)";

#[derive(Parser)]
#[command(
    name = "autonomous_nti",
    about = "Autonomous nasotracheal intubation with RACCT (phantom by default)"
)]
struct Args {
    /// Number of autonomous trials (at least 1).
    #[arg(long, default_value_t = 5, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=100_000))]
    trials: usize,
    /// Phantom seed of the first trial (trial i uses seed + i).
    #[arg(long, default_value_t = 1000)]
    seed: u64,
    /// Policy checkpoint directory (default: the shipped small RACCT).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Report directory.
    #[arg(long, default_value = "target/nti-report")]
    report: PathBuf,
    /// One JSON object per trial and a summary object on stdout.
    #[arg(long)]
    json: bool,
    /// Safety layer: halt when the policy's confidence stays below this, in [0, 1].
    #[arg(long, value_parser = |s: &str| SafetyLayerConfig::MIN_CONFIDENCE.parse(s))]
    min_confidence: Option<f64>,
    /// Safety layer: halt when |end-effector force| reaches this, newtons, in (0, 100].
    #[arg(long, value_parser = |s: &str| SafetyLayerConfig::MAX_EE_FORCE_N.parse(s))]
    max_ee_force_n: Option<f64>,
    /// Robot arm: fri:HOST:PORT (default: the phantom; needs --camera).
    #[arg(long, requires = "camera", value_parser = |s: &str| device(s, "fri:HOST:PORT", |d| matches!(d, DeviceSpec::Fri(_))))]
    arm: Option<String>,
    /// Camera 1: v4l:/dev/videoN (default: the phantom's renderer; needs --arm).
    #[arg(long, requires = "arm", value_parser = |s: &str| device(s, "v4l:/dev/videoN", |d| matches!(d, DeviceSpec::V4l(_))))]
    camera: Option<String>,
    /// Prosthesis force monitor: serial:/dev/ttyX[:BAUD] (default: the phantom's sensors;
    /// needs --arm and --camera; without it a hardware run expects no prosthesis).
    #[arg(long, requires = "arm", value_parser = |s: &str| device(s, "serial:/dev/ttyX[:BAUD]", |d| matches!(d, DeviceSpec::Serial(..))))]
    forces: Option<String>,
}

/// A device flag's value when it parses as the expected kind.
fn device(text: &str, expected: &str, kind: fn(&DeviceSpec) -> bool) -> Result<String, String> {
    match DeviceSpec::parse(text) {
        Ok(d) if kind(&d) => Ok(text.to_string()),
        Ok(_) => Err(format!("expected {expected}")),
        Err(e) => Err(e.to_string()),
    }
}

fn default_checkpoint() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/models/racct-small")
}

fn mkdir(p: &Path) -> Result<(), String> {
    std::fs::create_dir_all(p).map_err(|e| format!("{}: {e}", p.display()))
}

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

fn save_overlay(dir: &Path, trial: usize, step: usize, frame: &image::RgbImage, p: &Perceived) {
    // Overlays are for people; a failure to draw one must not stop a trial.
    if let Ok(img) = render_overlay(frame, None, None, p.tube.as_ref(), &OverlayStyle::default()) {
        let _ = img.save(dir.join(format!("trial{trial:02}_step{step:03}.png")));
    }
}

fn run(args: Args) -> Result<(), String> {
    let checkpoint = args.checkpoint.clone().unwrap_or_else(default_checkpoint);
    let mut policy = load_policy(&checkpoint).map_err(|e| {
        format!(
            "{}: {e} (regenerate the shipped model with scripts/make_shipped_model.sh)",
            checkpoint.display()
        )
    })?;
    let pcfg = policy.config().clone();
    let perception = Perception::new(PerceptionConfig {
        image_width: pcfg.image_width,
        image_height: pcfg.image_height,
        ..Default::default()
    });
    let report = args.report.clone();
    let overlays = report.join("overlays");
    let traces = report.join("force_traces");
    for d in [&report, &overlays, &traces] {
        mkdir(d)?;
    }
    let mut config = TrialConfig::default();
    if let Some(c) = args.min_confidence {
        config.safety.min_confidence = c;
    }
    if let Some(f) = args.max_ee_force_n {
        config.safety.max_ee_force_n = f;
    }
    let hardware = args.arm.is_some() || args.camera.is_some() || args.forces.is_some();
    // Hardware runs in real time; the phantom is lock-stepped to the commands.
    config.pace_to_wall_clock = hardware;
    if hardware && args.forces.is_none() {
        // No prosthesis on this setup: no force source is expected to deliver.
        config.safety.max_prosthesis_age_s = None;
    }
    let trials = if hardware { 1 } else { args.trials };
    let mut logs: Vec<(u64, TrialLog)> = Vec::new();
    for i in 0..trials {
        let seed = args.seed + i as u64;
        let progress = Progress::new(i, trials, args.json);
        let mut on_step = |log: &StepLog, frame: &image::RgbImage, p: &Perceived| {
            progress.step(log);
            let k = (log.time_s / config.control_period_s).round() as usize;
            if i < 2 && k.is_multiple_of(10) {
                save_overlay(&overlays, i, k, frame, p);
            }
        };
        let log = if hardware {
            run_hardware_trial(&args, &mut policy, &perception, &config, &mut on_step)?
        } else {
            run_phantom_trial(
                &mut policy,
                &perception,
                &PhantomConfig::default(),
                &CameraConfig::default(),
                seed,
                &config,
                &mut on_step,
            )
            .map_err(|e| format!("trial {} (seed {seed}): {e}", i + 1))?
        };
        progress.bar.finish_and_clear();
        let metrics = trial_metrics(&log);
        if let Ok(trace) = ForceTrace::from_samples(&log.samples) {
            let title = format!("trial {} (seed {seed}): {}", i + 1, log.end);
            plot_force_trace(
                &trace,
                1.5,
                &SafetyThresholds::default(),
                &title,
                traces.join(format!("trial{i:02}.png")),
            )
            .map_err(|e| e.to_string())?;
        }
        let lat: Vec<f64> = log.steps.iter().map(|s| s.decide_s * 1e3).collect();
        let confidence: Vec<f64> = log.steps.iter().map(|s| f64::from(s.confidence)).collect();
        let duration_s = metrics.as_ref().map_or(0.0, |m| m.duration_s);
        if args.json {
            let per = |f: fn(&nti_forces::ChannelMetrics) -> f64| {
                metrics
                    .as_ref()
                    .map(|m| m.per_channel(f))
                    .unwrap_or_default()
            };
            println!(
                "{}",
                json!({
                    "trial": i + 1, "seed": seed, "success": log.end.is_success(), "end": log.end.to_string(),
                    "duration_s": duration_s, "steps": log.steps.len(), "retract_steps": log.retract_steps,
                    "retract_aborted": log.retract_aborted.as_ref().map(|r| r.to_string()),
                    "arm_left": log.arm_left.map(|a| format!("{a:?}").to_lowercase()),
                    "peak_n": per(|c| c.peak_n), "log_impulse": per(|c| c.log_impulse),
                    "latency_p50_ms": quantile(&lat, 0.5), "latency_p99_ms": quantile(&lat, 0.99),
                    "confidence_p50": quantile(&confidence, 0.5), "confidence_min": confidence.iter().copied().fold(f64::INFINITY, f64::min),
                })
            );
        } else {
            let peak = metrics.as_ref().map_or(f64::NAN, |m| {
                Channel::ALL
                    .iter()
                    .map(|c| m.channel(*c).peak_n)
                    .fold(0.0, f64::max)
            });
            println!(
                "trial {:>2} seed {seed}: {:<40} {:5.1} s  {:3} steps  max peak {:4.2} N  decide p50 {:.1} ms",
                i + 1,
                log.end,
                duration_s,
                log.steps.len(),
                peak,
                quantile(&lat, 0.5)
            );
        }
        logs.push((seed, log));
    }
    summarise(&args, &report, &logs)
}

fn run_hardware_trial(
    args: &Args,
    policy: &mut dyn Policy,
    perception: &Perception,
    config: &TrialConfig,
    on_step: &mut dyn FnMut(&StepLog, &image::RgbImage, &Perceived),
) -> Result<TrialLog, String> {
    let (Some(arm), Some(camera)) = (&args.arm, &args.camera) else {
        return Err("hardware needs both --arm fri:HOST:PORT and --camera v4l:/dev/videoN".into());
    };
    let mut arm = nti::hardware::open_arm(arm).map_err(|e| e.to_string())?;
    let mut camera = nti::hardware::open_camera(camera).map_err(|e| e.to_string())?;
    let mut forces: Box<dyn nti_forces::ForceSource> = match &args.forces {
        Some(f) => nti::hardware::open_forces(f).map_err(|e| e.to_string())?,
        None => Box::new(nti::hardware::NoProsthesis),
    };
    // On hardware the operator judges; the loop runs to the step limit or a halt.
    let mut judge = || None;
    run_autonomous_trial(
        arm.as_mut(),
        camera.as_mut(),
        forces.as_mut(),
        policy,
        perception,
        config,
        &mut judge,
        on_step,
    )
    .map_err(|e| e.to_string())
}

fn summarise(args: &Args, report: &Path, logs: &[(u64, TrialLog)]) -> Result<(), String> {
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
    let lat: Vec<f64> = logs
        .iter()
        .flat_map(|(_, l)| l.steps.iter().map(|s| s.decide_s * 1e3))
        .collect();
    let table = EvaluationTable::from_trials(&trials);
    let paper = read_reference_csv(PAPER_TABLE.as_bytes()).map_err(|e| e.to_string())?;
    let paper_rows: Vec<_> = paper
        .iter()
        .filter(|r| r.group == "racct" || r.group == "experienced_teleoperation")
        .cloned()
        .collect();
    let markdown = table.to_markdown(&paper_rows);
    let write = |name: &str, text: &str| {
        std::fs::write(report.join(name), text)
            .map_err(|e| format!("{}: {e}", report.join(name).display()))
    };
    write("summary.md", &markdown)?;
    write("table.csv", &table.to_csv())?;
    let mut series: Vec<RadarSeries> = table.rows.iter().map(RadarSeries::from_summary).collect();
    series.extend(paper_rows.iter().map(|r| {
        let mut s = RadarSeries::from_reference(r);
        s.name = format!("{} (paper)", r.group);
        s
    }));
    if !series.is_empty() {
        plot_radar(
            &series,
            &SafetyThresholds::default(),
            "RACCT on the phantom beside the paper",
            report.join("radar.png"),
        )
        .map_err(|e| e.to_string())?;
    }
    let row = table.row(GROUP);
    let mean = |s: Option<&nti_forces::Stat>| s.and_then(|s| s.mean);
    if args.json {
        let per = |f: &dyn Fn(&nti_forces::GroupSummary, usize) -> Option<f64>| {
            let mut o = serde_json::Map::new();
            for c in Channel::ALL {
                o.insert(c.name().into(), json!(row.and_then(|r| f(r, c.index()))));
            }
            serde_json::Value::Object(o)
        };
        println!(
            "{}",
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
        );
    } else {
        println!("\n{markdown}");
        println!(
            "control step (frame in hand to command ready): p50 {:.1} ms, p99 {:.1} ms over {} steps",
            quantile(&lat, 0.5),
            quantile(&lat, 0.99),
            lat.len()
        );
        println!("report: {}", report.display());
    }
    Ok(())
}

fn main() -> ExitCode {
    let args = Args::parse();
    if args.seed.checked_add(args.trials as u64).is_none() {
        Args::command()
            .error(
                clap::error::ErrorKind::ValueValidation,
                format!(
                    "--seed {} with --trials {}: the trial seeds pass u64::MAX",
                    args.seed, args.trials
                ),
            )
            .exit();
    }
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("autonomous_nti: {e}");
            ExitCode::FAILURE
        }
    }
}
