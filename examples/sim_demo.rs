//! Scripted operators on the physics phantom.
//!
//! `cargo run --release --example sim_demo -- [--operator experienced]
//! [--episodes 1] [--seed 1] [--out DIR] [--json]`
//!
//! Prints one line (or, with `--json`, one JSON object) per episode and a
//! summary. `--out DIR` writes, per episode, Camera-1 frames and truth masks
//! (every 10th control step; frames as JPEG, masks as PNG), the force-trace plot, and a schematic picture
//! of the airway with the tube at a few instants.

use nti_core::Channel;
use nti_forces::{plot_force_trace, ForceTrace, MetricsConfig, SafetyThresholds};
use nti_sim::render::schematic;
use nti_sim::{
    run_episode, EpisodeOptions, OperatorKind, Phantom, PhantomConfig, ScriptedOperator,
};
use std::path::PathBuf;
use std::time::Instant;

struct Args {
    operator: OperatorKind,
    episodes: u64,
    seed: u64,
    out: Option<PathBuf>,
    json: bool,
}

fn parse() -> Result<Args, String> {
    let mut a = Args {
        operator: OperatorKind::Experienced,
        episodes: 1,
        seed: 1,
        out: None,
        json: false,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--operator" => a.operator = value()?.parse()?,
            "--episodes" => a.episodes = value()?.parse().map_err(|e| format!("--episodes: {e}"))?,
            "--seed" => a.seed = value()?.parse().map_err(|e| format!("--seed: {e}"))?,
            "--out" => a.out = Some(PathBuf::from(value()?)),
            "--json" => a.json = true,
            "-h" | "--help" => {
                return Err("usage: sim_demo [--operator experienced|doctor|novice] [--episodes N] [--seed S] [--out DIR] [--json]".into())
            }
            other => return Err(format!("unknown argument '{other}' (try --help)")),
        }
    }
    Ok(a)
}

fn main() {
    let args = match parse() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(2);
        }
    };
    if let Err(e) = run(&args) {
        eprintln!("sim_demo: {e}");
        std::process::exit(1);
    }
}

fn run(args: &Args) -> Result<(), Box<dyn std::error::Error>> {
    let config = PhantomConfig::default();
    let options = EpisodeOptions {
        render: true,
        keep_shapes: args.out.is_some(),
        ..EpisodeOptions::default()
    };
    let (mut successes, mut sim_s, mut times, mut peaks) =
        (0usize, 0.0, Vec::new(), vec![Vec::new(); 5]);
    let wall = Instant::now();
    for k in 0..args.episodes {
        let seed = args.seed + k;
        let mut op = ScriptedOperator::new(args.operator, seed);
        let rec = run_episode(&config, seed, &mut op, &options)?;
        let o = &rec.outcome;
        sim_s += o.duration_s;
        if o.success {
            successes += 1;
            times.push(o.duration_s);
            for c in Channel::ALL {
                peaks[c.index()].push(o.metrics.channel(c).peak_n);
            }
        }
        if args.json {
            let channels: serde_json::Map<String, serde_json::Value> = Channel::ALL
                .iter()
                .map(|c| {
                    let m = o.metrics.channel(*c);
                    (
                        c.name().to_string(),
                        serde_json::json!({"peak_n": m.peak_n, "log_impulse": m.log_impulse}),
                    )
                })
                .collect();
            println!(
                "{}",
                serde_json::json!({
                    "seed": seed, "operator": args.operator.name(), "success": o.success,
                    "failure_mode": o.failure, "duration_s": o.duration_s,
                    "passes_safety": o.assessment.passes_safety, "passes_filter": o.assessment.passes_filter,
                    "channels": channels,
                })
            );
        } else {
            let p: Vec<String> = Channel::ALL
                .iter()
                .map(|c| format!("{c} {:.2}", o.metrics.channel(*c).peak_n))
                .collect();
            println!(
                "seed {seed}: {} in {:.1} s, peaks [{}]",
                match o.failure {
                    None => "success".to_string(),
                    Some(f) => format!("{f:?}"),
                },
                o.duration_s,
                p.join(", ")
            );
        }
        if let Some(dir) = &args.out {
            let dir = dir.join(format!("{}-{seed}", args.operator.name()));
            std::fs::create_dir_all(&dir)?;
            for (i, s) in rec.steps.iter().enumerate().step_by(10) {
                if let (Some(f), Some(m)) = (&s.frame, &s.mask) {
                    f.save(dir.join(format!("frame_{i:04}.jpg")))?;
                    m.save(dir.join(format!("mask_{i:04}.png")))?;
                }
            }
            let trace = ForceTrace::from_samples(&rec.samples)?;
            plot_force_trace(
                &trace,
                MetricsConfig::default().impulse_threshold_n,
                &SafetyThresholds::default(),
                &format!("{} seed {seed}", args.operator.name()),
                dir.join("forces.png"),
            )?;
            let phantom = Phantom::new(config, seed)?;
            let n = rec.shapes.len();
            let picks: Vec<Vec<[f64; 2]>> = (0..6)
                .map(|j| rec.shapes[(j * (n - 1)) / 5].clone())
                .collect();
            schematic(phantom.airway(), &picks, 700).save(dir.join("schematic.png"))?;
        }
    }
    let wall_s = wall.elapsed().as_secs_f64();
    let mean = |v: &[f64]| {
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let n = args.episodes.max(1) as f64;
    let mean_peaks: serde_json::Map<String, serde_json::Value> = Channel::ALL
        .iter()
        .map(|c| {
            (
                c.name().to_string(),
                serde_json::json!(mean(&peaks[c.index()])),
            )
        })
        .collect();
    let summary = serde_json::json!({
        "summary": true, "operator": args.operator.name(), "episodes": args.episodes,
        "success_rate": successes as f64 / n, "mean_time_s": mean(&times),
        "mean_peak_n": mean_peaks, "sim_seconds_per_wall_second": sim_s / wall_s.max(1e-9),
    });
    println!("{summary}");
    Ok(())
}
