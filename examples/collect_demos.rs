//! Collect demonstrations on the phantom into a dataset.
//!
//! `cargo run --release --example collect_demos -- --out DIR [--operator experienced]
//! [--episodes 20] [--seed 1] [--segmenter hsv|repvit-sam:PATH]`
//!
//! Scripted operators (`experienced`, `doctor`, `novice`) drive the phantom through the
//! same increment interface as a person on the handle; every control step is recorded
//! (Camera-1 frame, end-effector pose and force, action, the five prosthesis channels).
//! Each episode reaches the dataset only when complete, so Ctrl-C keeps every finished
//! episode. An existing dataset is appended to.
//!
//! `--device keyboard|gamepad|spacemouse` puts a person on the handle instead, in real
//! time (10 Hz): the terminal shows what the paper's operators watched — the Camera-1
//! frame and the five force monitors of the prosthesis, with the 70 % filter level and
//! the 5 N safety threshold marked — and the dead-man button must be held for any motion
//! (space toggles it on the keyboard). Esc or Ctrl-C stops; the unfinished episode is not
//! written. The gamepad and SpaceMouse need `--features gamepad` / `--features spacemouse`.
//!
//! `--segmenter` checks perception on what was recorded: each episode's line adds in how
//! many frames the tube was tracked and the mean IoU with the truth mask (a RepViT-SAM
//! checkpoint that does not load exits with status 1 naming the tensor, before recording).
//! `--rerun FILE.rrd` (or `--rerun-spawn`) records every control step of the scripted
//! episodes for the Rerun viewer (`--features rerun`).
//!
//! The collection is [`nti::demos::collect_scripted`] and [`nti::demos::collect_with_person`].

use clap::{CommandFactory, Parser};
use nti::demos::{collect_scripted_observed, collect_with_person, CollectConfig};
use nti::observe::RerunArgs;
use nti::seg::SegmenterSpec;
use nti_sim::OperatorKind;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

#[derive(Parser)]
#[command(
    name = "collect_demos",
    about = "Collect scripted demonstrations on the phantom into an nti dataset"
)]
struct Args {
    /// Dataset directory (created, or appended to).
    #[arg(long)]
    out: std::path::PathBuf,
    /// Scripted operator: experienced, doctor or novice.
    #[arg(long, default_value = "experienced", value_parser = |s: &str| s.parse::<OperatorKind>())]
    operator: OperatorKind,
    /// Number of episodes (at least 1).
    #[arg(long, default_value_t = 20, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=1_000_000))]
    episodes: usize,
    /// Seed of the first episode (episode i uses seed + i).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Teleoperation device for a person on the phantom (keyboard, gamepad,
    /// spacemouse), who watches the camera frame and the force monitors in this
    /// terminal; the default is the scripted operator.
    #[arg(long, value_parser = ["keyboard", "gamepad", "spacemouse"])]
    device: Option<String>,
    /// DART noise for the scripted operator: the robot executes the operator's increment
    /// plus Gaussian noise of this fraction of the increment limits, the clean increment
    /// is recorded (0: none).
    #[arg(long, default_value_t = 0.0)]
    dart: f64,
    /// Also run every recorded frame through perception with this segmenter (hsv, or
    /// repvit-sam:PATH; docs/seg.md) and report per episode in how many frames the tube
    /// was tracked and the mean IoU with the phantom's truth mask.
    #[arg(long, value_parser = |s: &str| s.parse::<SegmenterSpec>())]
    segmenter: Option<SegmenterSpec>,
    #[command(flatten)]
    rerun: RerunArgs,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let config = CollectConfig {
        out: args.out,
        operator: args.operator,
        episodes: args.episodes,
        seed: args.seed,
        dart: args.dart,
        segmenter: args.segmenter,
    };
    if let Err(message) = config.check_seeds() {
        Args::command()
            .error(clap::error::ErrorKind::ValueValidation, message)
            .exit();
    }
    // Ctrl-C stops before the next episode (a person's: at once, unwritten).
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    if let Err(e) = ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst)) {
        eprintln!("collect_demos: {e}");
        return ExitCode::FAILURE;
    }
    let mut out = std::io::stdout();
    let result = match &args.device {
        Some(_) if args.rerun.requested() => Err(nti::Error::Config(
            "--rerun and --rerun-spawn record scripted operators, not --device".into(),
        )),
        Some(device) => collect_with_person(&config, device, stop, &mut out),
        None => args
            .rerun
            .observer("collect_demos")
            .and_then(|mut observer| {
                collect_scripted_observed(&config, &stop, &mut out, observer.as_mut())
            }),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("collect_demos: {e}");
            ExitCode::FAILURE
        }
    }
}
