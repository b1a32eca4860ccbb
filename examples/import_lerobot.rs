//! A LeRobotDataset v3.0 (image features) as an nti dataset, to train here.
//!
//! `cargo run --release --example import_lerobot -- --dataset DIR --out OUT [--image-key KEY]`
//!
//! Reads `DIR/meta/info.json`, the episodes table and the data files, and writes an nti
//! dataset at OUT (`Dataset::open`, `filter_demos` and `train_racct` read it). The
//! mapping is `nti_data::lerobot`'s: `observation.state` is the pose and end-effector
//! force, `action` the increment, `prosthesis.forces` the five channels. A dataset whose
//! cameras are stored as video is refused (record or convert it with LeRobot's
//! `use_videos=False`). Atomic: a failed import leaves nothing at OUT.

use clap::Parser;
use nti_data::{import_lerobot, LeRobotImportConfig};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(about = "Import a LeRobotDataset v3.0 as an nti dataset")]
struct Args {
    /// The LeRobot dataset directory (the one holding meta/ and data/).
    #[arg(long)]
    dataset: PathBuf,
    /// The nti dataset to create (a new path or an empty directory).
    #[arg(long)]
    out: PathBuf,
    /// The image feature to use as Camera 1 (default: observation.images.cam1, or the
    /// only image feature).
    #[arg(long)]
    image_key: Option<String>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let config = LeRobotImportConfig {
        image_key: args.image_key,
        ..Default::default()
    };
    match import_lerobot(&args.dataset, &args.out, &config) {
        Ok(i) => {
            println!(
                "imported {} episodes, {} frames ({} as Camera 1) into {}",
                i.episodes,
                i.frames,
                i.image_key,
                i.root.display()
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("import_lerobot: {e}");
            ExitCode::FAILURE
        }
    }
}
