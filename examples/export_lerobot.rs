//! An nti dataset as a LeRobotDataset v3.0 (videos off), for training in LeRobot.
//!
//! `cargo run --release --example export_lerobot -- --dataset DIR --out OUT [--repo-id NAME]`
//!
//! Writes `OUT/meta/{info.json, stats.json, tasks.parquet, episodes/…}` and
//! `OUT/data/chunk-000/file-000.parquet` with the Camera-1 frames as PNG bytes, the
//! pose and end-effector force as `observation.state`, the increments as `action` and
//! the prosthesis channels as `prosthesis.forces`; load it in Python with
//! `LeRobotDataset(NAME, root=OUT)`. Atomic: a failed or killed export leaves nothing
//! at OUT. `--float64` keeps every number exactly (LeRobot's policies expect the default
//! float32). `--reference-json FILE` also writes what nti's reader reads (every value,
//! and pixel checksums of every frame; `nti_data::lerobot::reference_reading`) for
//! `scripts/check_lerobot_export.py`. `--perceived` exports the frames as nti's
//! perception sees them (docs/data-format.md, the cross-stack loop).

use clap::Parser;
use nti::demos::perceived_dataset;
use nti::perception::{Perception, PerceptionConfig};
use nti_data::lerobot::reference_reading;
use nti_data::{export_lerobot, Dataset, LeRobotExportConfig, LeRobotFloat};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(about = "Export an nti dataset as a LeRobotDataset v3.0")]
struct Args {
    /// The nti dataset directory.
    #[arg(long)]
    dataset: PathBuf,
    /// The LeRobot dataset to create (a new path or an empty directory).
    #[arg(long)]
    out: PathBuf,
    /// The repo id to load it by in LeRobot (only printed: LeRobot keeps it outside
    /// the files).
    #[arg(long, default_value = "nti/phantom-demos")]
    repo_id: String,
    /// The task string of every frame.
    #[arg(long, default_value = nti_data::lerobot::DEFAULT_TASK)]
    task: String,
    /// Store numbers as float64 (lossless) instead of LeRobot's float32.
    #[arg(long)]
    float64: bool,
    /// Also write nti's reading of the dataset as JSON, for
    /// scripts/check_lerobot_export.py.
    #[arg(long)]
    reference_json: Option<PathBuf>,
    /// Export each frame as nti's perception sees it (the policy's 64 × 48 mask image,
    /// grey) instead of the camera frame: the image a LeRobot policy is given by
    /// `autonomous_nti --lerobot` (nti::demos::perceived_dataset).
    #[arg(long)]
    perceived: bool,
}

fn run(args: Args) -> Result<(), String> {
    let mut dataset = Dataset::open(&args.dataset).map_err(|e| e.to_string())?;
    let scratch = tempfile::tempdir().map_err(|e| e.to_string())?;
    if args.perceived {
        let perception = Perception::new(PerceptionConfig::default());
        let out = scratch.path().join("perceived");
        dataset = perceived_dataset(&dataset, &out, &perception).map_err(|e| e.to_string())?;
    }
    let config = LeRobotExportConfig {
        task: args.task,
        float: if args.float64 {
            LeRobotFloat::Float64
        } else {
            LeRobotFloat::Float32
        },
        ..Default::default()
    };
    let started = std::time::Instant::now();
    let export = export_lerobot(&dataset, &args.out, &config).map_err(|e| e.to_string())?;
    println!(
        "exported {} episodes, {} frames to {} in {:.1} s ({})",
        export.episodes,
        export.frames,
        export.root.display(),
        started.elapsed().as_secs_f64(),
        export.data_files.join(", ")
    );
    println!(
        "load it: LeRobotDataset({:?}, root={:?})",
        args.repo_id,
        export.root.display().to_string()
    );
    if let Some(path) = args.reference_json {
        let value = reference_reading(&dataset, config.float).map_err(|e| e.to_string())?;
        let text = serde_json::to_string(&value).map_err(|e| e.to_string())?;
        std::fs::write(&path, text).map_err(|e| format!("{}: {e}", path.display()))?;
        println!("nti's reading written to {}", path.display());
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("export_lerobot: {e}");
            ExitCode::FAILURE
        }
    }
}
