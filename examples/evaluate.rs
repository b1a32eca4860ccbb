//! The paper's experiment on the phantom: operator groups and the four policy variants.
//!
//! `cargo run --release --example evaluate -- [--quick] [--out DIR] [--trials 20]`
//!
//! 1. Scripted operator groups (doctor, experienced, novice) intubate the phantom.
//! 2. `experienced` demonstrations are collected, force-filtered (70 % rule), and the four
//!    variants (ACT, ACCT, RACT, RACCT, small preset) are trained on the same episodes.
//! 3. Each variant intubates autonomously, with the same seeds as every other group.
//! 4. The table (Markdown and CSV, means with n and std) beside the paper's Table I, and
//!    the radar chart, are written to the output directory, with `trials.jsonl`: one
//!    JSON object per trial (group, seed, success, how it ended, duration, per-channel
//!    peak and ln(1 + I), and for the policies the median and least confidence), so a
//!    failure can be traced without rerunning it.
//!
//! Seeds are fixed, so a run is reproducible. `--quick` uses fewer demonstrations,
//! training steps and trials, for minutes instead of the better part of an hour.

use clap::Parser;
use nti::perception::{Perception, PerceptionConfig};
use nti::system::{
    collect_episode, quantile, run_phantom_trial, training_episodes, trial_metrics, TrialConfig,
    TrialEnd,
};
use nti_data::{filter_dataset, Dataset, DatasetInfo, DatasetWriter, FilterConfig};
use nti_forces::{
    plot_radar, read_reference_csv, ChannelMetrics, EvaluationTable, RadarSeries, SafetyThresholds,
    TraceMetrics, Trial,
};
use nti_policy::{PolicyConfig, TrainConfig, Trainer, Variant};
use nti_sim::{
    run_episode, CameraConfig, EpisodeOptions, OperatorKind, PhantomConfig, ScriptedOperator,
};
use serde_json::json;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

const PAPER_TABLE: &str = include_str!("../testdata/table1.csv");

#[derive(Parser)]
#[command(about = "The paper's evaluation on the phantom: operators and ACT/ACCT/RACT/RACCT")]
struct Args {
    /// Output directory (dataset, checkpoints, table, radar chart).
    #[arg(long, default_value = "target/nti-evaluate")]
    out: PathBuf,
    /// Trials per group (the paper's 20).
    #[arg(long)]
    trials: Option<usize>,
    /// Demonstrations to collect before filtering.
    #[arg(long)]
    demos: Option<usize>,
    /// Training steps per variant.
    #[arg(long)]
    steps: Option<usize>,
    /// Fraction of the safety thresholds the demonstrations must stay under
    /// (the paper's 0.7; 1.0 keeps every demonstration that passes safety).
    #[arg(long, default_value_t = 0.7)]
    filter_fraction: f64,
    /// Minutes instead of an hour: 12 demonstrations, 400 steps, 5 trials.
    #[arg(long)]
    quick: bool,
}

const TRIAL_SEED: u64 = 10_000;
const DEMO_SEED: u64 = 1;

fn name(v: Variant) -> &'static str {
    match v {
        Variant::Act => "act",
        Variant::Acct => "acct",
        Variant::Ract => "ract",
        Variant::Racct => "racct",
    }
}

/// One line of `trials.jsonl`.
fn trial_line(
    group: &str,
    seed: u64,
    end: &TrialEnd,
    metrics: Option<&TraceMetrics>,
    confidence: &[f64],
) -> serde_json::Value {
    let per = |f: fn(&ChannelMetrics) -> f64| metrics.map(|m| m.per_channel(f)).unwrap_or_default();
    let mut line = json!({
        "group": group, "seed": seed, "success": end.is_success(), "end": end.to_string(),
        "duration_s": metrics.map(|m| m.duration_s),
        "peak_n": per(|c| c.peak_n), "log_impulse": per(|c| c.log_impulse),
    });
    if !confidence.is_empty() {
        line["confidence_p50"] = json!(quantile(confidence, 0.5));
        line["confidence_min"] = json!(confidence.iter().copied().fold(f64::INFINITY, f64::min));
    }
    line
}

fn run(args: Args) -> Result<(), String> {
    let started = Instant::now();
    let trials = args.trials.unwrap_or(if args.quick { 5 } else { 20 });
    let demos = args.demos.unwrap_or(if args.quick { 12 } else { 40 });
    let steps = args.steps.unwrap_or(if args.quick {
        400
    } else {
        TrainConfig::small().steps
    });
    let phantom = PhantomConfig::default();
    let camera = CameraConfig::default();
    std::fs::create_dir_all(&args.out).map_err(|e| format!("{}: {e}", args.out.display()))?;
    let mut all: Vec<Trial> = Vec::new();
    let lines_path = args.out.join("trials.jsonl");
    let mut lines = std::io::BufWriter::new(
        std::fs::File::create(&lines_path).map_err(|e| format!("{}: {e}", lines_path.display()))?,
    );
    let mut write_line = |line: serde_json::Value| -> Result<(), String> {
        writeln!(lines, "{line}")
            .and_then(|()| lines.flush())
            .map_err(|e| format!("{}: {e}", lines_path.display()))
    };

    // 1. Operator groups, on the same seeds as the policies.
    for kind in [
        OperatorKind::Doctor,
        OperatorKind::Experienced,
        OperatorKind::Novice,
    ] {
        for i in 0..trials {
            let seed = TRIAL_SEED + i as u64;
            let mut op = ScriptedOperator::new(kind, seed);
            let options = EpisodeOptions {
                render: false,
                ..Default::default()
            };
            let rec = run_episode(&phantom, seed, &mut op, &options).map_err(|e| e.to_string())?;
            // Worded as the policies' trials, whose judge reports the same failure modes.
            let end = match rec.outcome.failure {
                None => TrialEnd::Success,
                Some(f) => TrialEnd::Failure(format!("{f:?}")),
            };
            write_line(trial_line(
                kind.name(),
                seed,
                &end,
                Some(&rec.outcome.metrics),
                &[],
            ))?;
            all.push(Trial {
                group: kind.name().into(),
                success: rec.outcome.success,
                metrics: rec.outcome.metrics,
            });
        }
        eprintln!(
            "[{:5.0} s] operators: {} done",
            started.elapsed().as_secs_f64(),
            kind.name()
        );
    }

    // 2. Demonstrations, filtered.
    let data_dir = args.out.join("demos");
    if data_dir.exists() {
        std::fs::remove_dir_all(&data_dir).map_err(|e| format!("{}: {e}", data_dir.display()))?;
    }
    let info = DatasetInfo::new(
        phantom.control.control_rate_hz,
        camera.width,
        camera.height,
        "evaluate: experienced",
    );
    let mut writer = DatasetWriter::create(&data_dir, info).map_err(|e| e.to_string())?;
    for i in 0..demos {
        collect_episode(
            &mut writer,
            &phantom,
            &camera,
            OperatorKind::Experienced,
            DEMO_SEED + i as u64,
        )
        .map_err(|e| e.to_string())?;
    }
    let dataset = Dataset::open(&data_dir).map_err(|e| e.to_string())?;
    let mut filter = FilterConfig::default();
    filter.thresholds.filter_fraction = args.filter_fraction;
    let report = filter_dataset(&dataset, &filter);
    let kept = report.kept_positions();
    eprintln!(
        "[{:5.0} s] demonstrations: kept {} of {} after the force filter",
        started.elapsed().as_secs_f64(),
        kept.len(),
        demos
    );
    if kept.len() < 2 {
        return Err(format!(
            "only {} demonstration(s) passed the filter at {} of the thresholds: collect more (--demos) or loosen it (--filter-fraction 1.0)",
            kept.len(),
            args.filter_fraction
        ));
    }

    // 3. The four variants on the same filtered demonstrations.
    // Every variant of the small preset sees the same input size: perceive once.
    let base = PolicyConfig::small(Variant::Racct);
    let perception = Perception::new(PerceptionConfig {
        image_width: base.image_width,
        image_height: base.image_height,
        ..Default::default()
    });
    let perceived = training_episodes(&dataset, &kept, &perception).map_err(|e| e.to_string())?;
    for variant in Variant::ALL {
        let cfg = PolicyConfig::small(variant);
        let episodes = perceived.clone();
        let train = TrainConfig {
            steps,
            progress: false,
            seed: 0,
            ..TrainConfig::small()
        };
        let mut trainer = Trainer::new(&cfg, &train, episodes).map_err(|e| e.to_string())?;
        let ckpt = args.out.join("models").join(name(variant));
        trainer.run(Some(&ckpt)).map_err(|e| e.to_string())?;
        let mut policy = trainer.into_policy().map_err(|e| e.to_string())?;
        let mut ok = 0;
        for i in 0..trials {
            let seed = TRIAL_SEED + i as u64;
            let log = run_phantom_trial(
                &mut policy,
                &perception,
                &phantom,
                &camera,
                seed,
                &TrialConfig::default(),
                &mut |_, _, _| {},
            )
            .map_err(|e| e.to_string())?;
            ok += usize::from(log.end.is_success());
            let confidence: Vec<f64> = log.steps.iter().map(|s| f64::from(s.confidence)).collect();
            let metrics = trial_metrics(&log);
            write_line(trial_line(
                name(variant),
                seed,
                &log.end,
                metrics.as_ref(),
                &confidence,
            ))?;
            if let Some(metrics) = metrics {
                all.push(Trial {
                    group: name(variant).into(),
                    success: log.end.is_success(),
                    metrics,
                });
            }
        }
        eprintln!(
            "[{:5.0} s] {}: trained {steps} steps, {ok}/{trials} successful",
            started.elapsed().as_secs_f64(),
            name(variant)
        );
    }

    // 4. The table beside the paper's, and the radar chart.
    let table = EvaluationTable::from_trials(&all);
    let paper = read_reference_csv(PAPER_TABLE.as_bytes()).map_err(|e| e.to_string())?;
    let md = format!(
        "# Evaluation on the nti phantom\n\n{} trials per group, seeds {TRIAL_SEED}..; {} demonstrations collected, {} kept (filter at {} of the safety thresholds); {steps} training steps per variant.\n\n{}",
        trials,
        demos,
        kept.len(),
        args.filter_fraction,
        table.to_markdown(&paper)
    );
    std::fs::write(args.out.join("table.md"), &md).map_err(|e| e.to_string())?;
    std::fs::write(args.out.join("table.csv"), table.to_csv()).map_err(|e| e.to_string())?;
    let series: Vec<RadarSeries> = table.rows.iter().map(RadarSeries::from_summary).collect();
    plot_radar(
        &series,
        &SafetyThresholds::default(),
        "nti phantom: operators and policies",
        args.out.join("radar.png"),
    )
    .map_err(|e| e.to_string())?;
    println!("{md}");
    println!(
        "written to {} in {:.0} s",
        args.out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("evaluate: {e}");
            ExitCode::FAILURE
        }
    }
}
