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
//!
//! `--device keyboard|gamepad|spacemouse` puts a person on the handle instead, in real
//! time (10 Hz): the terminal shows what the paper's operators watched — the Camera-1
//! frame and the five force monitors of the prosthesis, with the 70 % filter level and
//! the 5 N safety threshold marked — and the dead-man button must be held for any motion
//! (space toggles it on the keyboard). Esc or Ctrl-C stops; the unfinished episode is not
//! written. The gamepad and SpaceMouse need `--features gamepad` / `--features spacemouse`.

use clap::{CommandFactory, Parser};
use nti::console::{ConsoleConfig, HumanOperator};
use nti::experiment::{demonstration, demonstrator_name};
use nti::system::{record_episode, write_episode};
use nti::teleop::{DeviceInput, KeyboardConfig, MapperConfig, TeleopDevice, TeleopError};
use nti_data::{DatasetInfo, DatasetWriter, WriterConfig};
use nti_sim::{CameraConfig, OperatorKind, PhantomConfig};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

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
}

fn run(args: Args) -> Result<(), String> {
    if let Some(d) = &args.device {
        return run_human(&args, d);
    }
    let operator = args.operator;
    let phantom = PhantomConfig::default();
    let camera = CameraConfig::default();
    let mut writer = open_writer(&args, &phantom, &camera)?;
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
        let (meta, record) = demonstration(&phantom, &camera, operator, seed, args.dart)
            .and_then(|record| {
                let name = demonstrator_name(operator, args.dart);
                Ok((write_episode(&mut writer, &record, &name, seed)?, record))
            })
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

/// The dataset at `--out`: appended to when it exists, created otherwise.
fn open_writer(
    args: &Args,
    phantom: &PhantomConfig,
    camera: &CameraConfig,
) -> Result<DatasetWriter, String> {
    if args.out.join("info.json").exists() {
        DatasetWriter::open(&args.out, WriterConfig::default()).map_err(|e| e.to_string())
    } else {
        let info = DatasetInfo::new(
            phantom.control.control_rate_hz,
            camera.width,
            camera.height,
            "nti phantom demonstrations",
        );
        DatasetWriter::create(&args.out, info).map_err(|e| e.to_string())
    }
}

/// The person's handle, opened on this terminal or device.
fn open_device(name: &str, epoch: Instant) -> Result<Box<dyn TeleopDevice>, String> {
    match name {
        "keyboard" => Ok(Box::new(
            nti::teleop::keyboard::TerminalKeyboard::open(epoch, KeyboardConfig::default())
                .map_err(|e| e.to_string())?,
        )),
        #[cfg(feature = "gamepad")]
        "gamepad" => Ok(Box::new(
            nti::teleop::gamepad::Gamepad::open_first(epoch).map_err(|e| e.to_string())?,
        )),
        #[cfg(not(feature = "gamepad"))]
        "gamepad" => {
            Err("--device gamepad needs a build with `--features gamepad` (libudev)".into())
        }
        #[cfg(all(feature = "spacemouse", target_os = "linux"))]
        "spacemouse" => {
            let path = nti::teleop::spacemouse::SpaceMouse::find().map_err(|e| e.to_string())?;
            Ok(Box::new(
                nti::teleop::spacemouse::SpaceMouse::open(&path, epoch)
                    .map_err(|e| e.to_string())?,
            ))
        }
        #[cfg(not(all(feature = "spacemouse", target_os = "linux")))]
        "spacemouse" => {
            Err("--device spacemouse needs Linux and a build with `--features spacemouse`".into())
        }
        other => Err(format!(
            "--device {other}: expected keyboard, gamepad or spacemouse"
        )),
    }
}

/// A person drives the phantom in real time, watching the console (the
/// camera frame and the five force monitors); every finished episode is
/// written, the one interrupted by Esc/Ctrl-C is not.
fn run_human(args: &Args, device: &str) -> Result<(), String> {
    let phantom = PhantomConfig::default();
    let camera = CameraConfig::default();
    let epoch = Instant::now();
    let handle = open_device(device, epoch)?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        // The keyboard reads Ctrl-C itself (raw mode); other devices need this.
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .map_err(|e| e.to_string())?;
    }
    let mut person = HumanOperator::new(
        StopOnFlag {
            inner: handle,
            stop,
        },
        MapperConfig::default(),
        ConsoleConfig::default(),
        epoch,
        true,
        Box::new(std::io::stdout()),
    )
    .map_err(|e| e.to_string())?;
    let mut writer = open_writer(args, &phantom, &camera)?;
    let help = match device {
        "keyboard" => "space: dead-man on/off   Up/Down: x   W/S: z   A/D: tip flexion   Esc: quit",
        _ => "hold button 0 (dead-man) to move; axis 0: x, axis 1: z, axis 2: tip flexion; Ctrl-C: quit",
    };
    let mut results = Vec::new();
    for i in 0..args.episodes {
        let seed = args.seed + i as u64;
        person.begin_episode(
            camera,
            seed,
            &format!("episode {}/{} (seed {seed})   {help}", i + 1, args.episodes),
        );
        let record = record_episode(&phantom, &camera, &mut person, seed)
            .map_err(|e| format!("episode seed {seed}: {e}"))?;
        if let Some(why) = person.quit() {
            results.push(format!("seed {seed}: interrupted ({why}), not written"));
            break;
        }
        let meta = write_episode(&mut writer, &record, &format!("person-{device}"), seed)
            .map_err(|e| format!("episode seed {seed}: {e}"))?;
        let outcome = if record.outcome.success {
            "success".to_string()
        } else {
            format!("{:?}", record.outcome.failure)
        };
        results.push(format!(
            "episode {} seed {seed}: {outcome} in {:.1} s, passes the 70 % filter: {}",
            meta.episode_index, record.outcome.duration_s, record.outcome.assessment.passes_filter
        ));
        std::thread::sleep(std::time::Duration::from_secs(2));
    }
    drop(person);
    print!("\r\n");
    for r in &results {
        print!("{r}\r\n");
    }
    println!("dataset: {}", args.out.display());
    Ok(())
}

/// A device that reports a disconnect once the Ctrl-C flag is set.
struct StopOnFlag {
    inner: Box<dyn TeleopDevice>,
    stop: Arc<AtomicBool>,
}

impl TeleopDevice for StopOnFlag {
    fn poll(&mut self) -> Result<DeviceInput, TeleopError> {
        if self.stop.load(Ordering::SeqCst) {
            return Err(TeleopError::Disconnected("Ctrl-C".into()));
        }
        self.inner.poll()
    }
}

fn main() -> ExitCode {
    let args = Args::parse();
    if args.seed.checked_add(args.episodes as u64).is_none() {
        Args::command()
            .error(
                clap::error::ErrorKind::ValueValidation,
                format!(
                    "--seed {} with --episodes {}: the episode seeds pass u64::MAX",
                    args.seed, args.episodes
                ),
            )
            .exit();
    }
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("collect_demos: {e}");
            ExitCode::FAILURE
        }
    }
}
