//! [`Recorder`]: poll the rig's sources at a fixed rate into an episode.
//!
//! nti-data sits below nti-iiwa, nti-seg and nti-teleop in the crate graph
//! (it is nti-policy's data layer), so the recorder does not name their
//! traits: it takes three small traits of its own, each also implemented
//! for closures, and nti_forces' [`ForceSource`] directly. Adapting an
//! `nti_iiwa::Arm` is a few lines in the application:
//!
//! ```
//! struct ArmLink<A: nti_iiwa::Arm>(A);
//! impl<A: nti_iiwa::Arm> nti_data::RobotLink for ArmLink<A> {
//!     fn read(&mut self) -> nti_data::SourceResult<nti_data::RobotReading> {
//!         let s = self.0.state()?;
//!         Ok(nti_data::RobotReading { pose: s.pose, pose6: None, ee_force: s.ee_force })
//!     }
//!     fn send(&mut self, a: nti_core::PoseIncrement) -> nti_data::SourceResult<()> {
//!         let target = self.0.state()?.commanded_pose.compose(&a);
//!         Ok(self.0.command(target)?)
//!     }
//! }
//! ```
//!
//! and a camera (an `nti_seg::FrameSource`) is a closure:
//! `|| Ok(frame_source.next_frame()?.map(|f| f.value))`.
//!
//! Each tick reads, in order: the robot, the camera, the force source;
//! asks the command source for the action given that observation; sends the
//! action to the robot; and records the step (observation at t, action at
//! t). The force source is read once per tick, so a live monitor should
//! hand out its latest sample (the phantom's sensors do). A source error stops the robot (a zero increment is sent, best
//! effort), deletes the unfinished episode and is returned.

use crate::episode::{Outcome, Pose6, StepValues};
use crate::format::EpisodeMeta;
use crate::writer::EpisodeWriter;
use crate::DataError;
use image::RgbImage;
use nti_core::{Force3, PlanarPose, PoseIncrement, ProsthesisSample};
use nti_forces::ForceSource;
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant};

/// What a source returns: its value, or any error (boxed, so `?` works on
/// the errors of nti-iiwa, nti-seg or a driver).
pub type SourceResult<T> = Result<T, Box<dyn std::error::Error + Send + Sync>>;

/// What the recorder reads from the arm each tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RobotReading {
    /// Measured planar end-effector pose.
    pub pose: PlanarPose,
    /// Full 6-D pose where the arm reports it.
    pub pose6: Option<Pose6>,
    /// Measured end-effector force, newtons.
    pub ee_force: Force3,
}

/// The arm as the recorder sees it: read its state, send it an increment.
pub trait RobotLink {
    /// The arm's current reading.
    fn read(&mut self) -> SourceResult<RobotReading>;
    /// Command one increment of the planar pose.
    fn send(&mut self, action: PoseIncrement) -> SourceResult<()>;
}

/// A camera: the next Camera-1 frame, `None` when a replay is exhausted.
pub trait CameraSource {
    /// Grab a frame.
    fn grab(&mut self) -> SourceResult<Option<RgbImage>>;
}

impl<F: FnMut() -> SourceResult<Option<RgbImage>>> CameraSource for F {
    fn grab(&mut self) -> SourceResult<Option<RgbImage>> {
        self()
    }
}

/// Everything observed at one tick, handed to the command source.
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    /// The step being recorded.
    pub step: usize,
    /// Time since the episode's start, seconds.
    pub time_s: f64,
    /// The arm's reading.
    pub robot: RobotReading,
    /// The Camera-1 frame.
    pub frame: &'a RgbImage,
    /// The prosthesis channels (the operator watches them on the monitors).
    pub prosthesis: ProsthesisSample,
}

/// What the operator (or policy) wants at a tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// Send this increment and record the step.
    Move(PoseIncrement),
    /// End the episode with this outcome (this tick is not recorded).
    Finish(Outcome),
}

/// Where the commanded action comes from: a teleoperation mapper, a
/// scripted operator, a policy.
pub trait CommandSource {
    /// The command for this observation.
    fn command(&mut self, observation: &Observation<'_>) -> SourceResult<Command>;
}

impl<F: FnMut(&Observation<'_>) -> SourceResult<Command>> CommandSource for F {
    fn command(&mut self, observation: &Observation<'_>) -> SourceResult<Command> {
        self(observation)
    }
}

/// How ticks are timed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Pacing {
    /// Sleep to the next tick of the wall clock; step times are measured.
    #[default]
    RealTime,
    /// No sleeping (a simulator that advances per command); step times are
    /// the nominal `k / fps`.
    Free,
}

/// Options of a [`Recorder`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RecorderConfig {
    /// Most steps to record before the episode is ended as
    /// [`Outcome::Failure`] (default 300: 30 s at 10 Hz, beyond the paper's
    /// 20 s safety limit).
    pub max_steps: usize,
    /// Timing.
    pub pacing: Pacing,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            max_steps: 300,
            pacing: Pacing::RealTime,
        }
    }
}

/// Polls the sources at the dataset's rate into an episode; see the module
/// docs.
#[derive(Debug, Clone, Copy, Default)]
pub struct Recorder {
    /// Options.
    pub config: RecorderConfig,
}

impl Recorder {
    /// A recorder with `config`.
    pub fn new(config: RecorderConfig) -> Self {
        Self { config }
    }

    /// Record one episode into `episode` (fresh from
    /// [`crate::DatasetWriter::begin_episode`]) and finish it. The episode
    /// ends when the command source says [`Command::Finish`], when the
    /// camera or force source is exhausted ([`Outcome::Aborted`]), or after
    /// `max_steps` ([`Outcome::Failure`]).
    pub fn record(
        &self,
        mut episode: EpisodeWriter<'_>,
        robot: &mut dyn RobotLink,
        camera: &mut dyn CameraSource,
        forces: &mut dyn ForceSource,
        commands: &mut dyn CommandSource,
    ) -> Result<EpisodeMeta, DataError> {
        let fps = episode.fps();
        if !(fps.is_finite() && fps > 0.0) {
            return Err(DataError::Config(format!(
                "dataset fps {fps} must be positive"
            )));
        }
        let period = Duration::from_secs_f64(1.0 / fps);
        let start = Instant::now();
        let mut step = 0;
        let outcome = loop {
            if step >= self.config.max_steps {
                break Outcome::Failure;
            }
            let time_s = match self.config.pacing {
                Pacing::Free => step as f64 / fps,
                Pacing::RealTime => {
                    let due = start + period * step as u32;
                    let now = Instant::now();
                    if due > now {
                        std::thread::sleep(due - now);
                    }
                    start.elapsed().as_secs_f64()
                }
            };
            let fail = |source_name: &'static str, e: &dyn std::fmt::Display| DataError::Source {
                source_name,
                step,
                message: e.to_string(),
            };
            let robot_reading = match robot.read() {
                Ok(r) => r,
                Err(e) => return Err(stop(robot, episode, fail("robot", &e))),
            };
            let frame = match camera.grab() {
                Ok(Some(f)) => f,
                Ok(None) => break Outcome::Aborted,
                Err(e) => return Err(stop(robot, episode, fail("camera", &e))),
            };
            let prosthesis = match forces.read_sample() {
                Ok(Some(s)) => s.value,
                Ok(None) => break Outcome::Aborted,
                Err(e) => return Err(stop(robot, episode, fail("forces", &e))),
            };
            let observation = Observation {
                step,
                time_s,
                robot: robot_reading,
                frame: &frame,
                prosthesis,
            };
            let action = match commands.command(&observation) {
                Ok(Command::Move(a)) => a,
                Ok(Command::Finish(outcome)) => break outcome,
                Err(e) => return Err(stop(robot, episode, fail("command", &e))),
            };
            if let Err(e) = robot.send(action) {
                return Err(stop(robot, episode, fail("robot", &e)));
            }
            let values = StepValues {
                time_s,
                pose: robot_reading.pose,
                pose6: robot_reading.pose6,
                ee_force: robot_reading.ee_force,
                action,
                prosthesis,
            };
            if let Err(e) = episode.push(values, &frame) {
                return Err(stop(robot, episode, e));
            }
            step += 1;
        };
        if episode.is_empty() {
            let _ = episode.abandon();
            return Err(DataError::Source {
                source_name: "recorder",
                step: 0,
                message: format!("the episode ended ({outcome:?}) before its first step"),
            });
        }
        episode.finish(outcome)
    }
}

/// Stop the robot (best effort), keep the steps recorded so far as an
/// [`Outcome::Aborted`] episode that names the error (or delete it when it has
/// none), and pass the error on.
fn stop(robot: &mut dyn RobotLink, episode: EpisodeWriter<'_>, error: DataError) -> DataError {
    let _ = robot.send(PoseIncrement::ZERO);
    if episode.is_empty() {
        let _ = episode.abandon();
    } else {
        // The error that ended the recording is what the caller must see; a
        // failure to keep the partial episode leaves it in `.tmp/` for
        // `DatasetWriter::open` to recover.
        let _ = episode.finish_aborted(&error.to_string());
    }
    error
}
