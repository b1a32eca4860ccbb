//! Collect demonstrations on the phantom into a dataset.
//!
//! `cargo run --release --example collect_demos -- --out DIR [--operator experienced]
//! [--episodes 20] [--seed 1]`
//!
//! Scripted operators (`experienced`, `doctor`, `novice`) drive the phantom through the
//! same increment interface as a person on the handle; every control step is recorded
//! (Camera-1 frame, end-effector pose and force, action, the five prosthesis channels).
//! Each episode reaches the dataset only when complete, so Ctrl-C keeps every finished
//! episode. An existing dataset is appended to.

use clap::Parser;
use nti::system::collect_episode;
use nti_data::{DatasetInfo, DatasetWriter, WriterConfig};
use nti_sim::{CameraConfig, OperatorKind, PhantomConfig};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

#[derive(Parser)]
#[command(about = "Collect scripted demonstrations on the phantom into an nti dataset")]
struct Args {
    /// Dataset directory (created, or appended to).
    #[arg(long)]
    out: std::path::PathBuf,
    /// Scripted operator: experienced, doctor or novice.
    #[arg(long, default_value = "experienced")]
    operator: String,
    /// Number of episodes.
    #[arg(long, default_value_t = 20)]
    episodes: usize,
    /// Seed of the first episode (episode i uses seed + i).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Teleoperation device for a person (keyboard, gamepad, spacemouse); the
    /// default is the scripted operator.
    #[arg(long)]
    device: Option<String>,
}

fn run(args: Args) -> Result<(), String> {
    if let Some(d) = &args.device {
        return Err(format!(
            "--device {d}: live human teleoperation on the phantom needs a viewer for the camera and force monitors, \
             which this build does not have yet; use the scripted operators (see crates/nti-teleop for the devices)"
        ));
    }
    let operator: OperatorKind = args
        .operator
        .parse()
        .map_err(|e| format!("--operator: {e}"))?;
    let phantom = PhantomConfig::default();
    let camera = CameraConfig::default();
    let fps = phantom.control.control_rate_hz;
    let mut writer = if args.out.join("info.json").exists() {
        DatasetWriter::open(&args.out, WriterConfig::default()).map_err(|e| e.to_string())?
    } else {
        let info = DatasetInfo::new(
            fps,
            camera.width,
            camera.height,
            "nti phantom demonstrations (scripted operators)",
        );
        DatasetWriter::create(&args.out, info).map_err(|e| e.to_string())?
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .map_err(|e| e.to_string())?;
    }
    let bar = indicatif::ProgressBar::new(args.episodes as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} episodes {msg} ETA {eta}")
            .map_err(|e| e.to_string())?,
    );
    let (mut ok, mut n) = (0, 0);
    for i in 0..args.episodes {
        if stop.load(Ordering::SeqCst) {
            bar.println("interrupted: every finished episode is kept");
            break;
        }
        let seed = args.seed + i as u64;
        let (meta, record) = collect_episode(&mut writer, &phantom, &camera, operator, seed)
            .map_err(|e| format!("episode seed {seed}: {e}"))?;
        n += 1;
        ok += usize::from(record.outcome.success);
        bar.set_message(format!("{ok}/{n} succeeded"));
        bar.println(format!(
            "episode {:>3} seed {seed}: {} in {:.1} s, {} steps, peak {:.2} N",
            meta.episode_index,
            if record.outcome.success {
                "success".to_string()
            } else {
                format!("{:?}", record.outcome.failure)
            },
            record.outcome.duration_s,
            meta.length,
            record
                .outcome
                .metrics
                .channels
                .iter()
                .take(5)
                .map(|c| c.metrics.peak_n)
                .fold(0.0, f64::max),
        ));
        bar.inc(1);
    }
    bar.finish_and_clear();
    println!(
        "{n} episodes written to {} ({ok} successful)",
        args.out.display()
    );
    Ok(())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("collect_demos: {e}");
            ExitCode::FAILURE
        }
    }
}
