//! Demonstrations on the phantom: scripted operators (`experienced`,
//! `doctor`, `novice`, optionally with DART noise) or a person on a
//! teleoperation device recorded into a dataset (`collect_demos`), and
//! scripted episodes shown as lines, JSON and pictures (`sim_demo`).
//!
//! Every episode reaches the dataset only when complete (the writer's
//! temp-and-rename), so an interruption keeps every finished episode; an
//! existing dataset is appended to.

use crate::console::{ConsoleConfig, HumanOperator};
use crate::experiment::{demonstration, Demonstrator};
use crate::hardware::open_teleop;
use crate::observe::{NoObserver, RunObserver};
use crate::perception::{Perception, PerceptionConfig};
use crate::system::{record_episode, write_episode};
use crate::Error;
use nti_core::Channel;
use nti_data::{DatasetInfo, DatasetWriter, WriterConfig};
use nti_forces::{plot_force_trace, ForceTrace, MetricsConfig, SafetyThresholds};
use nti_seg::{BinaryMask, SegmenterSpec};
use nti_sim::render::schematic;
use nti_sim::{
    run_episode, CameraConfig, EpisodeOptions, OperatorKind, Phantom, PhantomConfig,
    ScriptedOperator,
};
use nti_teleop::{DeviceInput, MapperConfig, TeleopDevice, TeleopError};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// What `collect_demos` records.
#[derive(Debug, Clone, PartialEq)]
pub struct CollectConfig {
    /// The dataset directory (created, or appended to).
    pub out: PathBuf,
    /// The scripted operator (unused with a person on the handle).
    pub operator: OperatorKind,
    /// Number of episodes.
    pub episodes: usize,
    /// Seed of the first episode (episode i uses seed + i).
    pub seed: u64,
    /// DART noise of the scripted operator as a fraction of the increment
    /// limits (0: none).
    pub dart: f64,
    /// With a segmenter (`hsv` or `repvit-sam:PATH`), every recorded frame
    /// also goes through [`Perception`] with it, and each episode's line
    /// says how it saw the episode ([`check_perception`]); nothing recorded
    /// changes.
    pub segmenter: Option<SegmenterSpec>,
}

impl CollectConfig {
    /// The episode seeds `seed .. seed + episodes` stay within `u64`
    /// ([`crate::main_job::check_seed_range`]); the error is the message for
    /// the command line.
    pub fn check_seeds(&self) -> Result<(), String> {
        crate::main_job::check_seed_range(self.seed, self.episodes, "episodes", "episode")
    }
}

/// How perception saw a recorded episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PerceptionCheck {
    /// Frames perceived.
    pub frames: usize,
    /// Frames in which a tube was tracked.
    pub tracked: usize,
    /// Mean intersection over union of the mask the model image is made
    /// from (the selected tube, or the cleaned coarse mask) with the
    /// renderer's truth mask, over the frames that have one (NaN if none).
    pub mean_iou: f64,
}

impl std::fmt::Display for PerceptionCheck {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "tube tracked in {}/{} frames, mean IoU with the truth mask {:.3}",
            self.tracked, self.frames, self.mean_iou
        )
    }
}

/// Every rendered frame of `record` through `perception`, from a fresh
/// tracking prompt as a trial starts: in how many a tube was tracked, and
/// the mean IoU of the perceived mask with the renderer's truth mask.
pub fn check_perception(
    perception: &Perception,
    record: &nti_sim::EpisodeRecord,
) -> Result<PerceptionCheck, Error> {
    perception.reset();
    let (mut frames, mut tracked, mut iou_sum, mut with_truth) = (0, 0, 0.0, 0usize);
    for step in &record.steps {
        let Some(frame) = &step.frame else {
            continue;
        };
        let iou =
            perception.perceive_with(frame, |mask, perceived| -> Result<_, nti_seg::SegError> {
                frames += 1;
                tracked += usize::from(perceived.tube_found());
                let Some(truth) = &step.mask else {
                    return Ok(None);
                };
                let truth = BinaryMask::from_gray(truth)?;
                if (mask.width(), mask.height()) == (truth.width(), truth.height()) {
                    mask.iou(&truth).map(Some)
                } else {
                    // The segmenter rejected the frame: nothing was perceived.
                    BinaryMask::new(truth.width(), truth.height())?
                        .iou(&truth)
                        .map(Some)
                }
            })?;
        if let Some(iou) = iou {
            iou_sum += iou;
            with_truth += 1;
        }
    }
    Ok(PerceptionCheck {
        frames,
        tracked,
        mean_iou: if with_truth == 0 {
            f64::NAN
        } else {
            iou_sum / with_truth as f64
        },
    })
}

/// Perception with `spec`'s segmenter, if one is given, at the default
/// model resolution (only the frame-sized mask is checked).
fn checking_perception(spec: Option<&SegmenterSpec>) -> Result<Option<Perception>, Error> {
    spec.map(|spec| Perception::open(PerceptionConfig::default(), spec))
        .transpose()
}

/// `, <the check>` with a perception, nothing without.
fn check_words(
    perception: Option<&Perception>,
    record: &nti_sim::EpisodeRecord,
) -> Result<String, Error> {
    Ok(match perception {
        Some(p) => format!(", {}", check_perception(p, record)?),
        None => String::new(),
    })
}

/// The dataset at `out`: appended to when it exists, created otherwise
/// (at the phantom's control rate and the camera's resolution).
pub fn open_dataset(
    out: &Path,
    phantom: &PhantomConfig,
    camera: &CameraConfig,
) -> Result<DatasetWriter, Error> {
    if out.join("info.json").exists() {
        Ok(DatasetWriter::open(out, WriterConfig::default())?)
    } else {
        let info = DatasetInfo::new(
            phantom.control.control_rate_hz,
            camera.width,
            camera.height,
            "nti phantom demonstrations",
        );
        Ok(DatasetWriter::create(out, info)?)
    }
}

/// Record the scripted operator's episodes into the dataset, with a progress
/// bar and a line per episode; stops before the next episode once `stop` is
/// set. Ends with the count written to `out`.
pub fn collect_scripted(
    config: &CollectConfig,
    stop: &AtomicBool,
    out: &mut dyn Write,
) -> Result<(), Error> {
    collect_scripted_observed(config, stop, out, &mut NoObserver)
}

/// [`collect_scripted`] with an observer told of every episode once it is
/// recorded (the Rerun recorder of `collect_demos --rerun`), finished at the
/// end.
pub fn collect_scripted_observed(
    config: &CollectConfig,
    stop: &AtomicBool,
    out: &mut dyn Write,
    observer: &mut dyn RunObserver,
) -> Result<(), Error> {
    let demonstrator = Demonstrator {
        dart_sigma_fraction: config.dart,
        ..Demonstrator::new(config.operator)
    };
    let phantom = PhantomConfig::default();
    let camera = CameraConfig::default();
    let perception = checking_perception(config.segmenter.as_ref())?;
    let mut writer = open_dataset(&config.out, &phantom, &camera)?;
    let bar = indicatif::ProgressBar::new(config.episodes as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} episodes {msg} ETA {eta}")
            .map_err(|e| Error::Config(e.to_string()))?,
    );
    let (mut ok, mut n) = (0, 0);
    for i in 0..config.episodes {
        if stop.load(Ordering::SeqCst) {
            bar.println("interrupted: every finished episode is kept");
            break;
        }
        let seed = config.seed + i as u64;
        let (meta, record) = demonstration(&phantom, &camera, &demonstrator, seed)
            .and_then(|record| {
                let name = demonstrator.name();
                Ok((write_episode(&mut writer, &record, &name, seed)?, record))
            })
            .map_err(|e| Error::Config(format!("episode seed {seed}: {e}")))?;
        observer.begin(i, seed, &demonstrator.name());
        observer.episode(&record);
        observer.end(&outcome_words(&record.outcome));
        n += 1;
        ok += usize::from(record.outcome.success);
        let check = check_words(perception.as_ref(), &record)?;
        bar.set_message(format!("{ok}/{n} succeeded"));
        bar.println(format!(
            "episode {:>3} seed {seed}: {} in {:.1} s, {} steps, peak {:.2} N{check}",
            meta.episode_index,
            outcome_words(&record.outcome),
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
    observer.finish()?;
    writeln!(
        out,
        "{n} episodes written to {} ({ok} successful)",
        config.out.display()
    )
    .map_err(stdout_error)
}

/// A person drives the phantom in real time on `device` (`keyboard`,
/// `gamepad`, `spacemouse`), watching the console (the camera frame and the
/// five force monitors) drawn on standard output; every finished episode is
/// written, the one interrupted by Esc or `stop` (Ctrl-C) is not. Ends with
/// a line per episode written to `out`.
pub fn collect_with_person(
    config: &CollectConfig,
    device: &str,
    stop: Arc<AtomicBool>,
    out: &mut dyn Write,
) -> Result<(), Error> {
    let phantom = PhantomConfig::default();
    let camera = CameraConfig::default();
    let epoch = Instant::now();
    let handle = open_teleop(device, epoch)?;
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
    .map_err(|e| Error::Config(e.to_string()))?;
    let perception = checking_perception(config.segmenter.as_ref())?;
    let mut writer = open_dataset(&config.out, &phantom, &camera)?;
    let help = match device {
        "keyboard" => "space: dead-man on/off   Up/Down: x   W/S: z   A/D: tip flexion   Esc: quit",
        _ => "hold button 0 (dead-man) to move; axis 0: x, axis 1: z, axis 2: tip flexion; Ctrl-C: quit",
    };
    let mut results = Vec::new();
    for i in 0..config.episodes {
        let seed = config.seed + i as u64;
        person.begin_episode(
            camera,
            seed,
            &format!(
                "episode {}/{} (seed {seed})   {help}",
                i + 1,
                config.episodes
            ),
        );
        let record = record_episode(&phantom, &camera, &mut person, seed)
            .map_err(|e| Error::Config(format!("episode seed {seed}: {e}")))?;
        if let Some(why) = person.quit() {
            results.push(format!("seed {seed}: interrupted ({why}), not written"));
            break;
        }
        let meta = write_episode(&mut writer, &record, &format!("person-{device}"), seed)
            .map_err(|e| Error::Config(format!("episode seed {seed}: {e}")))?;
        results.push(format!(
            "episode {} seed {seed}: {} in {:.1} s, passes the 70 % filter: {}{}",
            meta.episode_index,
            outcome_words(&record.outcome),
            record.outcome.duration_s,
            record.outcome.assessment.passes_filter,
            check_words(perception.as_ref(), &record)?
        ));
        std::thread::sleep(std::time::Duration::from_secs(2));
    }
    drop(person);
    // The console left the terminal in raw mode until now: end lines by hand.
    write!(out, "\r\n").map_err(stdout_error)?;
    for r in &results {
        write!(out, "{r}\r\n").map_err(stdout_error)?;
    }
    writeln!(out, "dataset: {}", config.out.display()).map_err(stdout_error)
}

/// `success`, or the failure mode in words.
fn outcome_words(outcome: &nti_sim::EpisodeOutcome) -> String {
    if outcome.success {
        "success".to_string()
    } else {
        format!("{:?}", outcome.failure)
    }
}

/// A teleoperation device that reports a disconnect once `stop` is set (the
/// keyboard reads Ctrl-C itself in raw mode; the other devices need this).
pub struct StopOnFlag {
    /// The device.
    pub inner: Box<dyn TeleopDevice>,
    /// Set by the Ctrl-C handler.
    pub stop: Arc<AtomicBool>,
}

impl TeleopDevice for StopOnFlag {
    fn poll(&mut self) -> Result<DeviceInput, TeleopError> {
        if self.stop.load(Ordering::SeqCst) {
            return Err(TeleopError::Disconnected("Ctrl-C".into()));
        }
        self.inner.poll()
    }
}

/// What `sim_demo` shows.
#[derive(Debug, Clone, PartialEq)]
pub struct ShowConfig {
    /// The scripted operator.
    pub operator: OperatorKind,
    /// Number of episodes.
    pub episodes: u64,
    /// Seed of the first episode (episode k uses seed + k).
    pub seed: u64,
    /// Where to write each episode's pictures, if anywhere.
    pub out: Option<PathBuf>,
    /// One JSON object per episode instead of a line.
    pub json: bool,
}

/// Run the scripted operator's episodes on the phantom: a line (or a JSON
/// object) per episode and a JSON summary to `out`; with `config.out`, per
/// episode the Camera-1 frames and truth masks of every 10th control step
/// (JPEG, PNG), the force-trace plot and a schematic of the airway with the
/// tube at six instants.
pub fn show_scripted_episodes(config: &ShowConfig, out: &mut dyn Write) -> Result<(), Error> {
    show_scripted_episodes_observed(config, out, &mut NoObserver)
}

/// [`show_scripted_episodes`] with an observer told of every episode (the
/// Rerun recorder of `sim_demo --rerun`), finished at the end.
pub fn show_scripted_episodes_observed(
    config: &ShowConfig,
    out: &mut dyn Write,
    observer: &mut dyn RunObserver,
) -> Result<(), Error> {
    let phantom_config = PhantomConfig::default();
    let options = EpisodeOptions {
        render: true,
        keep_shapes: config.out.is_some(),
        ..EpisodeOptions::default()
    };
    let name = config.operator.name();
    let (mut successes, mut sim_s, mut times, mut peaks) =
        (0usize, 0.0, Vec::new(), vec![Vec::new(); 5]);
    let wall = Instant::now();
    for k in 0..config.episodes {
        let seed = config.seed + k;
        let mut op = ScriptedOperator::new(config.operator, seed);
        let rec = run_episode(&phantom_config, seed, &mut op, &options)?;
        observer.begin(k as usize, seed, name);
        observer.episode(&rec);
        observer.end(&outcome_words(&rec.outcome));
        let o = &rec.outcome;
        sim_s += o.duration_s;
        if o.success {
            successes += 1;
            times.push(o.duration_s);
            for c in Channel::ALL {
                peaks[c.index()].push(o.metrics.channel(c).peak_n);
            }
        }
        let line = if config.json {
            let channels: serde_json::Map<String, serde_json::Value> = Channel::ALL
                .iter()
                .map(|c| {
                    let m = o.metrics.channel(*c);
                    let v = serde_json::json!({"peak_n": m.peak_n, "log_impulse": m.log_impulse});
                    (c.name().to_string(), v)
                })
                .collect();
            serde_json::json!({
                "seed": seed, "operator": name, "success": o.success,
                "failure_mode": o.failure, "duration_s": o.duration_s,
                "passes_safety": o.assessment.passes_safety, "passes_filter": o.assessment.passes_filter,
                "channels": channels,
            })
            .to_string()
        } else {
            let p: Vec<String> = Channel::ALL
                .iter()
                .map(|c| format!("{c} {:.2}", o.metrics.channel(*c).peak_n))
                .collect();
            let outcome = match o.failure {
                None => "success".to_string(),
                Some(f) => format!("{f:?}"),
            };
            format!(
                "seed {seed}: {outcome} in {:.1} s, peaks [{}]",
                o.duration_s,
                p.join(", ")
            )
        };
        writeln!(out, "{line}").map_err(stdout_error)?;
        if let Some(dir) = &config.out {
            let dir = dir.join(format!("{name}-{seed}"));
            save_episode_pictures(&dir, &rec, &phantom_config, name)?;
        }
    }
    observer.finish()?;
    let wall_s = wall.elapsed().as_secs_f64();
    let mean = |v: &[f64]| {
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let n = config.episodes.max(1) as f64;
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
        "summary": true, "operator": name, "episodes": config.episodes,
        "success_rate": successes as f64 / n, "mean_time_s": mean(&times),
        "mean_peak_n": mean_peaks, "sim_seconds_per_wall_second": sim_s / wall_s.max(1e-9),
    });
    writeln!(out, "{summary}").map_err(stdout_error)
}

/// Frames and truth masks of every 10th step, the force-trace plot and the
/// schematic of one episode, into `dir`.
fn save_episode_pictures(
    dir: &Path,
    rec: &nti_sim::EpisodeRecord,
    phantom: &PhantomConfig,
    operator: &str,
) -> Result<(), Error> {
    let seed = rec.seed;
    std::fs::create_dir_all(dir).map_err(|source| Error::Io {
        path: dir.display().to_string(),
        source,
    })?;
    let save = |img: Result<(), image::ImageError>, path: &Path| {
        img.map_err(|e| Error::Config(format!("{}: {e}", path.display())))
    };
    for (i, s) in rec.steps.iter().enumerate().step_by(10) {
        if let (Some(f), Some(m)) = (&s.frame, &s.mask) {
            let (frame, mask) = (
                dir.join(format!("frame_{i:04}.jpg")),
                dir.join(format!("mask_{i:04}.png")),
            );
            save(f.save(&frame), &frame)?;
            save(m.save(&mask), &mask)?;
        }
    }
    let trace = ForceTrace::from_samples(&rec.samples)?;
    plot_force_trace(
        &trace,
        MetricsConfig::default().impulse_threshold_n,
        &SafetyThresholds::default(),
        &format!("{operator} seed {seed}"),
        dir.join("forces.png"),
    )?;
    if rec.shapes.is_empty() {
        return Ok(());
    }
    let airway = Phantom::new(*phantom, seed)?;
    let n = rec.shapes.len();
    let picks: Vec<Vec<[f64; 2]>> = (0..6)
        .map(|j| rec.shapes[(j * (n - 1)) / 5].clone())
        .collect();
    let path = dir.join("schematic.png");
    save(schematic(airway.airway(), &picks, 700).save(&path), &path)
}

fn stdout_error(source: std::io::Error) -> Error {
    Error::Io {
        path: "stdout".into(),
        source,
    }
}

/// A copy of `dataset` at `out` whose frames are what nti's policy sees:
/// every Camera-1 frame through `perception` (the same path as the control
/// loop and [`crate::system::training_episode`]), its one-channel model image
/// written as a grey `W × H` RGB frame (coverage 0..1 as 0..255). Values,
/// operators, seeds and outcomes are kept. Exported with
/// [`nti_data::export_lerobot`], a LeRobot policy trained on it takes the
/// images `autonomous_nti --lerobot` gives it (`export_lerobot --perceived`).
pub fn perceived_dataset<S: nti_seg::CoarseSegmenter>(
    dataset: &nti_data::Dataset,
    out: &Path,
    perception: &crate::perception::Perception<S>,
) -> Result<nti_data::Dataset, Error> {
    let [_, h, w] = perception.image_shape();
    let info = DatasetInfo::new(
        dataset.info().fps,
        w as u32,
        h as u32,
        &format!(
            "{} (frames as nti's perception sees them)",
            dataset.info().description
        ),
    );
    let mut writer = DatasetWriter::create(out, info)?;
    for (i, entry) in dataset.episodes().iter().enumerate() {
        let mut episode = writer.begin_episode(entry.meta.source.clone())?;
        for (k, values) in entry.values.iter().enumerate() {
            let frame = dataset.read_frame(i, k)?;
            let perceived = perception.perceive(&frame);
            let image = image::RgbImage::from_fn(w as u32, h as u32, |x, y| {
                let v = perceived.image[y as usize * w + x as usize];
                let g = (v.clamp(0.0, 1.0) * 255.0).round() as u8;
                image::Rgb([g, g, g])
            });
            episode.push(*values, &image)?;
        }
        episode.finish(entry.meta.outcome)?;
    }
    Ok(nti_data::Dataset::open(out)?)
}
