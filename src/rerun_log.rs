//! A run as a Rerun recording (feature `rerun`): [`RerunLog`], the
//! [`RunObserver`] behind `--rerun FILE.rrd` and `--rerun-spawn` of
//! `autonomous_nti`, `collect_demos` and `sim_demo`, and [`read_rrd`], which
//! reads a recording back with Rerun's own decoder.
//!
//! Everything is logged on one timeline, `step`: the control step, counted
//! through the whole run (trial after trial, episode after episode). The
//! entities, per step:
//!
//! | entity | archetype | what |
//! |---|---|---|
//! | `camera/frame` | EncodedImage (JPEG) | the Camera-1 frame |
//! | `camera/skeleton` | LineStrips2D | the tracked tube's skeleton path, frame pixels |
//! | `camera/fit` | LineStrips2D | its quadratic fit over the path's extent |
//! | `mask` | Image (L8) | the coarse mask at the policy's resolution: the selected tube, or the cleaned mask when none was selected |
//! | `perception/tube_found` | Scalars | 1 when a tube was selected, 0 otherwise |
//! | `forces/prosthesis/{Fx,Fy,Fz,F1,F2}` | Scalars | the newest prosthesis sample, N |
//! | `forces/ee/{x_n,y_n,z_n,norm_n}` | Scalars | the end-effector force, N |
//! | `pose/{x_m,z_m,theta_rad}` | Scalars | the measured end-effector pose |
//! | `command/{dx_m,dz_m,dtheta_rad}` | Scalars | the increment sent (clamped; zero on a halt) |
//! | `policy/confidence` | Scalars | the ensembled confidence |
//! | `policy/chunk/{dx_m,dz_m,dtheta_rad}` | BarChart | the chunk predicted at the step, one bar per future step |
//! | `policy/chunk/confidence` | BarChart | its per-step confidence (confidence variants) |
//! | `safety/verdict` | TextLog | `continue`, or `halt: <reason>` |
//! | `safety/halt` | Scalars | 1 on a halt, 0 otherwise |
//! | `run` | TextLog | a trial's or episode's start and outcome |
//!
//! A demonstration (`collect_demos`, `sim_demo`) has no policy and no safety
//! layer: its steps carry the frame (perceived here, with the default
//! classical segmenter), the pose, the forces and the operator's increment
//! as the command.

use crate::observe::{RerunTarget, RunObserver};
use crate::perception::{Perceived, Perception, PerceptionConfig};
use crate::safety_layer::Decision;
use crate::system::{StepDetail, StepLog};
use crate::Error;
use image::RgbImage;
use nti_core::{Channel, Force3, PlanarPose, PoseIncrement, ProsthesisSample};
use nti_seg::{FitAxis, TubeObservation};
use nti_sim::EpisodeRecord;
use std::collections::BTreeMap;
use std::path::Path;

/// The timeline every entity is logged on: the control step through the
/// whole run.
pub const TIMELINE: &str = "step";

/// Points on the drawn quadratic fit.
const FIT_POINTS: usize = 32;

/// JPEG quality of the logged frames (the raw 640 × 480 frames would make
/// about 0.9 MB a step).
const JPEG_QUALITY: u8 = 85;

/// The Rerun recorder of a run (see the module's table of entities). Logging
/// errors never interrupt the run: the first is kept and returned by
/// [`RunObserver::finish`].
pub struct RerunLog {
    rec: rerun::RecordingStream,
    step: i64,
    /// Perception for recorded demonstrations (the autonomous loop brings
    /// its own result).
    perception: Perception,
    first_error: Option<String>,
}

impl std::fmt::Debug for RerunLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RerunLog")
            .field("step", &self.step)
            .field("first_error", &self.first_error)
            .finish_non_exhaustive()
    }
}

impl RerunLog {
    /// A recorder with application id `app`, writing to `target`: an `.rrd`
    /// file (created or replaced) or a live viewer (the `rerun` executable on
    /// `PATH`, started if none listens).
    pub fn open(app: &str, target: &RerunTarget) -> Result<Self, Error> {
        let builder = rerun::RecordingStreamBuilder::new(app);
        let rec = match target {
            RerunTarget::File(path) => builder
                .save(path)
                .map_err(|e| Error::Config(format!("--rerun {}: {e}", path.display())))?,
            RerunTarget::Spawn => builder.spawn().map_err(|e| {
                Error::Config(format!(
                    "--rerun-spawn: {e} (the viewer is the `rerun` executable on PATH, \
                     e.g. from `pip install rerun-sdk==0.34.1`)"
                ))
            })?,
        };
        Ok(Self {
            rec,
            step: 0,
            perception: Perception::new(PerceptionConfig::default()),
            first_error: None,
        })
    }

    /// Control steps logged so far.
    pub fn steps_logged(&self) -> i64 {
        self.step
    }

    fn keep(&mut self, result: Result<(), rerun::RecordingStreamError>) {
        if let Err(e) = result {
            self.first_error.get_or_insert_with(|| e.to_string());
        }
    }

    fn scalar(&mut self, path: &str, value: f64) {
        let r = self.rec.log(path, &rerun::Scalars::single(value));
        self.keep(r);
    }

    fn text(&mut self, path: &str, text: &str, level: &str) {
        let r = self
            .rec
            .log(path, &rerun::TextLog::new(text).with_level(level));
        self.keep(r);
    }

    /// Start the next step on the timeline.
    fn next_step(&mut self) {
        self.rec.set_time_sequence(TIMELINE, self.step);
        self.step += 1;
    }

    fn frame(&mut self, frame: &RgbImage) {
        let mut jpeg = Vec::new();
        let encoder = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, JPEG_QUALITY);
        match frame.write_with_encoder(encoder) {
            Ok(()) => {
                let image = rerun::EncodedImage::from_file_contents(jpeg)
                    .with_media_type(rerun::MediaType::JPEG);
                let r = self.rec.log("camera/frame", &image);
                self.keep(r);
            }
            Err(e) => {
                self.first_error
                    .get_or_insert_with(|| format!("a frame could not be encoded: {e}"));
            }
        }
    }

    fn perceived(&mut self, perceived: &Perceived, shape: [usize; 3]) {
        let [_, h, w] = shape;
        if perceived.image.len() >= w * h {
            let bytes: Vec<u8> = perceived.image[..w * h]
                .iter()
                .map(|&v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
                .collect();
            let r = self
                .rec
                .log("mask", &rerun::Image::from_l8(bytes, [w as u32, h as u32]));
            self.keep(r);
        }
        self.scalar(
            "perception/tube_found",
            f64::from(u8::from(perceived.tube_found())),
        );
        match &perceived.tube {
            Some(tube) => {
                let skeleton: Vec<[f32; 2]> = tube
                    .path
                    .iter()
                    .map(|&(x, y)| [x as f32, y as f32])
                    .collect();
                let r = self.rec.log(
                    "camera/skeleton",
                    &rerun::LineStrips2D::new([skeleton])
                        .with_colors([rerun::Color::from_rgb(40, 220, 60)]),
                );
                self.keep(r);
                let r = self.rec.log(
                    "camera/fit",
                    &rerun::LineStrips2D::new([fit_polyline(tube)])
                        .with_colors([rerun::Color::from_rgb(230, 40, 40)]),
                );
                self.keep(r);
            }
            None => {
                // Clear last step's drawing, so that the viewer shows no
                // stale skeleton on a frame without a tube.
                for path in ["camera/skeleton", "camera/fit"] {
                    let r = self.rec.log(path, &rerun::Clear::flat());
                    self.keep(r);
                }
            }
        }
    }

    fn arm(&mut self, pose: &PlanarPose, ee_force: &Force3, command: &PoseIncrement) {
        self.scalar("pose/x_m", pose.x_m);
        self.scalar("pose/z_m", pose.z_m);
        self.scalar("pose/theta_rad", pose.theta_rad);
        self.scalar("forces/ee/x_n", ee_force.x_n);
        self.scalar("forces/ee/y_n", ee_force.y_n);
        self.scalar("forces/ee/z_n", ee_force.z_n);
        self.scalar("forces/ee/norm_n", ee_force.norm_n());
        self.scalar("command/dx_m", command.dx_m);
        self.scalar("command/dz_m", command.dz_m);
        self.scalar("command/dtheta_rad", command.dtheta_rad);
    }

    fn prosthesis(&mut self, sample: &ProsthesisSample) {
        for c in Channel::ALL {
            self.scalar(
                &format!("forces/prosthesis/{}", c.name()),
                sample.forces_n[c.index()],
            );
        }
    }

    fn chunk(&mut self, chunk: &nti_policy::ChunkPrediction) {
        let dims = ["dx_m", "dz_m", "dtheta_rad"];
        let k = chunk.confidence.as_ref().map_or(0, Vec::len);
        // (B·k·action_dim) actions over (B·k) confidences; the planar
        // increment's three for a variant without confidence.
        let action_dim = chunk.actions.len().checked_div(k).unwrap_or(dims.len());
        for (d, name) in dims.iter().enumerate().take(action_dim) {
            let values: Vec<f32> = chunk
                .actions
                .iter()
                .skip(d)
                .step_by(action_dim)
                .copied()
                .collect();
            let r = self.rec.log(
                format!("policy/chunk/{name}"),
                &rerun::BarChart::new(values),
            );
            self.keep(r);
        }
        if let Some(c) = &chunk.confidence {
            let r = self
                .rec
                .log("policy/chunk/confidence", &rerun::BarChart::new(c.clone()));
            self.keep(r);
        }
    }
}

/// The quadratic fit of a tube drawn over its skeleton's extent, in frame
/// pixels.
fn fit_polyline(tube: &TubeObservation) -> Vec<[f32; 2]> {
    let fit = &tube.fit;
    let ts: Vec<f64> = tube.path.iter().map(|&p| fit.parameter_of(p)).collect();
    let lo = ts.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = ts.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !(lo.is_finite() && hi.is_finite()) {
        return Vec::new();
    }
    (0..FIT_POINTS)
        .map(|i| {
            let t = lo + (hi - lo) * i as f64 / (FIT_POINTS - 1) as f64;
            let v = fit.evaluate(t);
            match fit.axis {
                FitAxis::YOfX => [t as f32, v as f32],
                FitAxis::XOfY => [v as f32, t as f32],
            }
        })
        .collect()
}

impl RunObserver for RerunLog {
    fn begin(&mut self, index: usize, seed: u64, what: &str) {
        self.rec.set_time_sequence(TIMELINE, self.step);
        let text = format!("run {} (seed {seed}): {what}", index + 1);
        self.text("run", &text, rerun::TextLogLevel::INFO);
    }

    fn step(&mut self, log: &StepLog, frame: &RgbImage, detail: &StepDetail<'_>) {
        self.next_step();
        self.frame(frame);
        self.perceived(detail.perceived, detail.image_shape);
        self.arm(&log.pose, &log.ee_force, &log.action);
        if let Some(s) = detail.prosthesis {
            self.prosthesis(&s.value);
        }
        self.scalar("policy/confidence", f64::from(log.confidence));
        if let Some(chunk) = detail.chunk {
            self.chunk(chunk);
        }
        let (text, level, halt) = match detail.verdict {
            Decision::Continue => ("continue".to_string(), rerun::TextLogLevel::INFO, 0.0),
            Decision::Halt(r) => (format!("halt: {r}"), rerun::TextLogLevel::WARN, 1.0),
        };
        self.text("safety/verdict", &text, level);
        self.scalar("safety/halt", halt);
    }

    fn episode(&mut self, record: &EpisodeRecord) {
        for step in &record.steps {
            self.next_step();
            if let Some(frame) = &step.frame {
                self.frame(frame);
                let perceived = self.perception.perceive(frame);
                let shape = self.perception.image_shape();
                self.perceived(&perceived, shape);
            }
            self.arm(&step.pose, &step.ee_force, &step.action);
            self.prosthesis(&step.prosthesis);
        }
    }

    fn end(&mut self, outcome: &str) {
        self.rec.set_time_sequence(TIMELINE, (self.step - 1).max(0));
        self.text(
            "run",
            &format!("ended: {outcome}"),
            rerun::TextLogLevel::INFO,
        );
    }

    fn finish(&mut self) -> Result<(), Error> {
        let flushed = self.rec.flush_blocking();
        if let Some(e) = self.first_error.take() {
            return Err(Error::Config(format!("rerun: {e}")));
        }
        flushed.map_err(|e| Error::Config(format!("rerun: {e}")))
    }
}

/// What an `.rrd` recording holds, read back with Rerun's decoder: per entity
/// path, the rows logged (one per step it was logged at), over the
/// recording's data (not the viewer's blueprint).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RrdSummary {
    /// Rows per entity path, as in the module's table (`camera/frame`, …).
    pub rows: BTreeMap<String, usize>,
    /// The timelines of the data chunks.
    pub timelines: Vec<String>,
    /// The application id of the recording.
    pub application_id: Option<String>,
}

/// Read an `.rrd` file with Rerun's own decoder and count its rows per
/// entity. A file that is not a Rerun recording, or is cut short, is an
/// error naming the file.
pub fn read_rrd(path: &Path) -> Result<RrdSummary, Error> {
    let bad = |e: String| {
        Error::Config(format!(
            "{}: not a readable Rerun recording: {e}",
            path.display()
        ))
    };
    let file = std::fs::File::open(path).map_err(|source| Error::Io {
        path: path.display().to_string(),
        source,
    })?;
    let decoder = re_log_encoding::DecoderApp::decode_eager(std::io::BufReader::new(file))
        .map_err(|e| bad(e.to_string()))?;
    let mut summary = RrdSummary::default();
    let mut timelines = std::collections::BTreeSet::new();
    for msg in decoder {
        let msg = msg.map_err(|e| bad(e.to_string()))?;
        match msg {
            rerun::log::LogMsg::SetStoreInfo(info) => {
                if info.info.store_id.kind() == rerun::StoreKind::Recording {
                    summary.application_id = Some(info.info.store_id.application_id().to_string());
                }
            }
            rerun::log::LogMsg::ArrowMsg(store, arrow) => {
                if store.kind() != rerun::StoreKind::Recording {
                    continue;
                }
                let chunk =
                    rerun::log::Chunk::from_arrow_msg(&arrow).map_err(|e| bad(e.to_string()))?;
                timelines.extend(chunk.timelines().keys().map(|t| t.to_string()));
                *summary
                    .rows
                    .entry(
                        chunk
                            .entity_path()
                            .to_string()
                            .trim_start_matches('/')
                            .to_string(),
                    )
                    .or_default() += chunk.num_rows();
            }
            rerun::log::LogMsg::BlueprintActivationCommand(_) => {}
        }
    }
    summary.timelines = timelines.into_iter().collect();
    Ok(summary)
}
