//! The operator's console for a person teleoperating the phantom: what the
//! paper's operators watched (the Camera-1 picture and the five force
//! monitors of the prosthesis), drawn in a terminal, and the
//! [`HumanOperator`] that turns a person's teleoperation device into the
//! phantom's increments in real time.
//!
//! The picture is drawn with Unicode upper-half blocks (`▀`): each character
//! cell shows two image pixels, the upper one as the foreground colour and
//! the lower one as the background, in 24-bit colour. The force monitors are
//! bars over 0–[`ConsoleConfig::full_scale_n`] with a mark at the paper's
//! filter level (70 % of the 5 N safety threshold): green below it, yellow up
//! to the threshold, red above it, with the channel's peak so far.
//!
//! Everything is written to any [`std::io::Write`], so the console is tested
//! by capturing its output.
//!
//! ```
//! use nti::console::{ConsoleConfig, ConsoleView, OperatorConsole};
//! use nti::core::ProsthesisSample;
//!
//! let mut console = OperatorConsole::new(ConsoleConfig { columns: 16, ..ConsoleConfig::default() });
//! let frame = image::RgbImage::from_pixel(64, 48, image::Rgb([200, 30, 30]));
//! let view = ConsoleView {
//!     time_s: 1.5,
//!     frame: &frame,
//!     forces: ProsthesisSample { forces_n: [2.0, 0.1, 0.4, 0.0, 4.2] },
//!     ee_force_n: 1.2,
//!     status: "moving",
//!     message: "",
//! };
//! let mut out = Vec::new();
//! console.draw(&view, &mut out)?;
//! let text = String::from_utf8(out).unwrap();
//! assert!(text.contains("F2"));
//! assert!(text.contains("4.20 N"));
//! # Ok::<(), std::io::Error>(())
//! ```

use crossterm::style::{Color, Print, ResetColor, SetBackgroundColor, SetForegroundColor};
use crossterm::{cursor, queue, terminal};
use image::RgbImage;
use nti_core::{Channel, PoseIncrement, ProsthesisSample};
use nti_sim::{Camera, CameraConfig, Controller, Phantom};
use nti_teleop::{IncrementMapper, MapStatus, MapperConfig, TeleopDevice, TeleopError};
use std::io::Write;
use std::time::{Duration, Instant};

/// How the console draws.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConsoleConfig {
    /// Width of the camera picture in character cells (its height follows
    /// the frame's aspect ratio, two pixel rows per text row).
    pub columns: u32,
    /// Force at the right end of each monitor bar, newtons.
    pub full_scale_n: f64,
    /// Force of the filter mark (the paper's 70 % of 5 N), newtons.
    pub filter_level_n: f64,
    /// Force of the safety threshold (the paper's 5 N), newtons.
    pub safety_level_n: f64,
    /// Width of each monitor bar in character cells.
    pub bar_cells: usize,
}

impl Default for ConsoleConfig {
    /// 64-column picture; bars of 40 cells over 0–6 N with marks at 3.5 N
    /// and 5 N.
    fn default() -> Self {
        Self {
            columns: 64,
            full_scale_n: 6.0,
            filter_level_n: 3.5,
            safety_level_n: 5.0,
            bar_cells: 40,
        }
    }
}

/// One screenful: what the operator sees at a control step.
#[derive(Debug, Clone, Copy)]
pub struct ConsoleView<'a> {
    /// Episode time, seconds.
    pub time_s: f64,
    /// The Camera-1 frame.
    pub frame: &'a RgbImage,
    /// The five prosthesis channels, newtons.
    pub forces: ProsthesisSample,
    /// Magnitude of the end-effector force, newtons.
    pub ee_force_n: f64,
    /// The teleoperation status (moving, dead-man released, fault...).
    pub status: &'a str,
    /// A line of instructions or the last event.
    pub message: &'a str,
}

/// The terminal console: draws [`ConsoleView`]s and keeps each channel's
/// peak since [`OperatorConsole::reset_peaks`].
#[derive(Debug, Clone)]
pub struct OperatorConsole {
    config: ConsoleConfig,
    peaks_n: [f64; 5],
}

/// How many of `cells` a bar for `force_n` over `0..full_scale_n` fills
/// (rounded to the nearest cell; negative, NaN and over-range values are
/// clamped to the ends).
pub fn bar_fill(force_n: f64, full_scale_n: f64, cells: usize) -> usize {
    if !(force_n > 0.0 && full_scale_n > 0.0) {
        return 0;
    }
    ((force_n / full_scale_n).min(1.0) * cells as f64).round() as usize
}

/// Resize `frame` to `columns` cells wide, keeping its aspect ratio, with an
/// even number of pixel rows (two per text row).
pub fn console_picture(frame: &RgbImage, columns: u32) -> RgbImage {
    let columns = columns.max(1);
    let (w, h) = frame.dimensions();
    if w == 0 || h == 0 {
        return RgbImage::new(columns, 2);
    }
    let rows = ((f64::from(h) * f64::from(columns) / f64::from(w)).round() as u32).max(2);
    let rows = rows + rows % 2;
    image::imageops::resize(frame, columns, rows, image::imageops::FilterType::Triangle)
}

impl OperatorConsole {
    /// A console with no peaks yet.
    pub fn new(config: ConsoleConfig) -> Self {
        Self {
            config,
            peaks_n: [0.0; 5],
        }
    }

    /// Forget the peaks (a new episode).
    pub fn reset_peaks(&mut self) {
        self.peaks_n = [0.0; 5];
    }

    /// The largest absolute force of each channel since the last reset
    /// (non-finite readings are not counted).
    pub fn peaks_n(&self) -> [f64; 5] {
        self.peaks_n
    }

    fn colour_of(&self, force_n: f64) -> Color {
        if !force_n.is_finite() || force_n >= self.config.safety_level_n {
            Color::Red
        } else if force_n >= self.config.filter_level_n {
            Color::Yellow
        } else {
            Color::Green
        }
    }

    /// Draw `view` from the top-left corner of the terminal.
    pub fn draw<W: Write>(&mut self, view: &ConsoleView<'_>, out: &mut W) -> std::io::Result<()> {
        for (peak, f) in self.peaks_n.iter_mut().zip(view.forces.forces_n) {
            if f.is_finite() {
                *peak = peak.max(f.abs());
            }
        }
        queue!(out, cursor::MoveTo(0, 0))?;
        let picture = console_picture(view.frame, self.config.columns);
        let rgb = |p: [u8; 3]| Color::Rgb {
            r: p[0],
            g: p[1],
            b: p[2],
        };
        for y in (0..picture.height()).step_by(2) {
            // Colours are sent only when they change (flat regions cost one
            // byte per cell), so a 10 Hz console stays light on a slow link.
            let (mut fg, mut bg) = (None, None);
            for x in 0..picture.width() {
                let top = picture.get_pixel(x, y).0;
                let bottom = picture.get_pixel(x, y + 1).0;
                if fg != Some(top) {
                    queue!(out, SetForegroundColor(rgb(top)))?;
                    fg = Some(top);
                }
                if bg != Some(bottom) {
                    queue!(out, SetBackgroundColor(rgb(bottom)))?;
                    bg = Some(bottom);
                }
                queue!(out, Print('▀'))?;
            }
            queue!(
                out,
                ResetColor,
                terminal::Clear(terminal::ClearType::UntilNewLine),
                Print("\r\n")
            )?;
        }
        let c = self.config;
        let mark = |level: f64| bar_fill(level, c.full_scale_n, c.bar_cells);
        let (filter_mark, safety_mark) = (mark(c.filter_level_n), mark(c.safety_level_n));
        for ch in Channel::ALL {
            let f = view.forces.forces_n[ch.index()];
            let fill = bar_fill(f.abs(), c.full_scale_n, c.bar_cells);
            let mut bar = String::with_capacity(c.bar_cells * 3);
            for i in 0..c.bar_cells {
                bar.push(if i < fill {
                    '█'
                } else if i == filter_mark || i == safety_mark {
                    '│'
                } else {
                    '·'
                });
            }
            queue!(
                out,
                Print(format!("{:<3}", ch.name())),
                SetForegroundColor(self.colour_of(f.abs())),
                Print(bar),
                ResetColor,
                Print(format!(
                    " {f:5.2} N  peak {:4.2} N",
                    self.peaks_n[ch.index()]
                )),
                terminal::Clear(terminal::ClearType::UntilNewLine),
                Print("\r\n")
            )?;
        }
        queue!(
            out,
            Print(format!(
                "t {:5.1} s   end-effector force {:4.2} N   {}",
                view.time_s, view.ee_force_n, view.status
            )),
            terminal::Clear(terminal::ClearType::UntilNewLine),
            Print("\r\n"),
            Print(view.message),
            terminal::Clear(terminal::ClearType::UntilNewLine),
            Print("\r\n"),
            terminal::Clear(terminal::ClearType::FromCursorDown),
        )?;
        out.flush()
    }
}

/// A person on a teleoperation device, as a [`Controller`] of the phantom:
/// at every control step it shows the console (camera frame and force
/// monitors), waits for the step's wall-clock tick (real time, 10 Hz by
/// default), polls the device through an [`IncrementMapper`] (dead-man,
/// dead-zone, clamp) and returns the increment.
///
/// When the device disconnects or the person quits, [`HumanOperator::quit`]
/// becomes true and every further step returns zero at once (no waiting),
/// so the episode runs out quickly and can be discarded.
pub struct HumanOperator<D: TeleopDevice> {
    device: D,
    mapper: IncrementMapper,
    console: OperatorConsole,
    camera: Option<Camera>,
    out: Box<dyn Write>,
    epoch: Instant,
    period: Option<Duration>,
    next_tick: Option<Instant>,
    message: String,
    quit: Option<String>,
}

impl<D: TeleopDevice> HumanOperator<D> {
    /// A person on `device`, whose readings are stamped in seconds since
    /// `epoch`. `real_time` paces every step to the mapper's control period;
    /// tests turn it off. The console is drawn on `out` (standard output for
    /// a person).
    pub fn new(
        device: D,
        mapper: MapperConfig,
        console: ConsoleConfig,
        epoch: Instant,
        real_time: bool,
        out: Box<dyn Write>,
    ) -> Result<Self, TeleopError> {
        let period = real_time.then(|| Duration::from_secs_f64(mapper.step_s));
        Ok(Self {
            device,
            mapper: IncrementMapper::new(mapper)?,
            console: OperatorConsole::new(console),
            camera: None,
            out,
            epoch,
            period,
            next_tick: None,
            message: String::new(),
            quit: None,
        })
    }

    /// Prepare for a new episode: its camera (the same as the recording's,
    /// so the person sees the frames that are stored) and fresh peaks.
    pub fn begin_episode(&mut self, camera: CameraConfig, seed: u64, message: &str) {
        self.camera = Some(Camera::new(camera, seed));
        self.console.reset_peaks();
        self.mapper.reset();
        self.next_tick = None;
        self.message = message.to_string();
    }

    /// Why the person stopped (device disconnected, Esc), if they did.
    pub fn quit(&self) -> Option<&str> {
        self.quit.as_deref()
    }

    /// Ask the operator to stop (for example from a Ctrl-C handler).
    pub fn request_quit(&mut self, why: &str) {
        if self.quit.is_none() {
            self.quit = Some(why.to_string());
        }
    }

    /// Draw a final screen with `message` (the episode's result).
    pub fn show(&mut self, phantom: &Phantom, message: &str) -> std::io::Result<()> {
        self.message = message.to_string();
        self.draw(phantom, "")
    }

    fn draw(&mut self, phantom: &Phantom, status: &str) -> std::io::Result<()> {
        let frame = match &self.camera {
            Some(c) => c.render(phantom).0,
            None => RgbImage::new(4, 3),
        };
        let view = ConsoleView {
            time_s: phantom.time_s(),
            frame: &frame,
            forces: phantom.last_prosthesis().value,
            ee_force_n: {
                let g = phantom.true_forces().gripper_n;
                g[0].hypot(g[1])
            },
            status,
            message: &self.message,
        };
        self.console.draw(&view, &mut self.out)
    }

    fn wait_for_tick(&mut self) {
        let Some(period) = self.period else { return };
        let now = Instant::now();
        let due = *self.next_tick.get_or_insert(now);
        if let Some(wait) = due.checked_duration_since(now) {
            std::thread::sleep(wait);
        }
        // A late step does not make the next ones hurry.
        self.next_tick = Some(due.max(now) + period);
    }
}

impl<D: TeleopDevice> Controller for HumanOperator<D> {
    fn act(&mut self, phantom: &Phantom) -> PoseIncrement {
        if self.quit.is_some() {
            return PoseIncrement::ZERO;
        }
        self.wait_for_tick();
        let now_s = self.epoch.elapsed().as_secs_f64();
        let mapped = self.mapper.poll(&mut self.device, now_s);
        let status = match &mapped.status {
            MapStatus::Moving => "moving".to_string(),
            MapStatus::Idle => "dead-man held".to_string(),
            MapStatus::DeadManReleased => "dead-man released (no motion)".to_string(),
            MapStatus::Fault(TeleopError::Disconnected(why)) => {
                self.quit = Some(why.clone());
                format!("stopped: {why}")
            }
            MapStatus::Fault(e) => format!("input fault: {e}"),
        };
        // A terminal that cannot be drawn on must not stop the robot's loop:
        // the step still goes out, the picture is simply missing.
        let _ = self.draw(phantom, &status);
        if self.quit.is_some() {
            return PoseIncrement::ZERO;
        }
        mapped.increment.clamped(&phantom.config().control.limits)
    }
}
