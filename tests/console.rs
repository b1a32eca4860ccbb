//! The operator's console and the person-on-a-handle controller: the bars
//! and colours a person reads, and the increments a device produces on the
//! phantom (dead-man, speed scaling, quitting).

use image::{Rgb, RgbImage};
use nti::console::{
    bar_fill, console_picture, ConsoleConfig, ConsoleView, HumanOperator, OperatorConsole,
};
use nti_core::ProsthesisSample;
use nti_sim::{CameraConfig, Controller, Phantom, PhantomConfig};
use nti_teleop::{DeviceInput, MapperConfig, TeleopDevice, TeleopError};
use std::cell::RefCell;
use std::io::Write;
use std::rc::Rc;
use std::time::Instant;

#[test]
fn bar_fill_is_proportional_and_clamped() {
    assert_eq!(bar_fill(3.0, 6.0, 40), 20);
    assert_eq!(bar_fill(1.5, 6.0, 40), 10);
    assert_eq!(bar_fill(0.0, 6.0, 40), 0);
    assert_eq!(bar_fill(-2.0, 6.0, 40), 0);
    assert_eq!(bar_fill(f64::NAN, 6.0, 40), 0);
    assert_eq!(bar_fill(9.0, 6.0, 40), 40);
    assert_eq!(bar_fill(f64::INFINITY, 6.0, 40), 40);
}

#[test]
fn console_picture_keeps_the_aspect_with_two_rows_per_cell() {
    let frame = RgbImage::new(640, 480);
    let p = console_picture(&frame, 64);
    assert_eq!(p.dimensions(), (64, 48));
    let p = console_picture(&RgbImage::new(100, 33), 10);
    assert_eq!(p.width(), 10);
    assert_eq!(p.height() % 2, 0);
    // A zero-size frame draws a blank strip instead of failing.
    assert_eq!(
        console_picture(&RgbImage::new(0, 0), 8).dimensions(),
        (8, 2)
    );
}

fn draw(console: &mut OperatorConsole, forces: [f64; 5], frame: &RgbImage) -> String {
    let view = ConsoleView {
        time_s: 2.0,
        frame,
        forces: ProsthesisSample { forces_n: forces },
        ee_force_n: 0.8,
        status: "moving",
        message: "hello",
    };
    let mut out = Vec::new();
    console.draw(&view, &mut out).unwrap();
    String::from_utf8(out).unwrap()
}

#[test]
fn console_shows_the_frame_colours_and_every_channel_with_its_peak() {
    let frame = RgbImage::from_pixel(32, 24, Rgb([10, 200, 30]));
    let mut console = OperatorConsole::new(ConsoleConfig {
        columns: 16,
        ..ConsoleConfig::default()
    });
    let text = draw(&mut console, [2.0, 0.5, 1.0, 0.25, 4.2], &frame);
    // The uniform frame is drawn in its own colour, foreground and background.
    assert!(text.contains("38;2;10;200;30"), "{text}");
    assert!(text.contains("48;2;10;200;30"));
    // 16 x 12 pixels = 6 rows of 16 half blocks.
    assert_eq!(text.matches('▀').count(), 16 * 6);
    for name in ["Fx", "Fy", "Fz", "F1", "F2"] {
        assert!(text.contains(name), "{name} missing");
    }
    assert!(text.contains(" 4.20 N"));
    assert!(text.contains("hello"));
    // 2 N of 6 N over 40 cells: 13 full cells on the Fx line.
    let fx_line = text.lines().find(|l| l.contains("Fx")).unwrap();
    assert_eq!(fx_line.matches('█').count(), 13);
    // Peaks are kept after the force falls.
    let text = draw(&mut console, [0.1, 0.0, 0.0, 0.0, 1.0], &frame);
    let f2_line = text.lines().find(|l| l.contains("F2")).unwrap();
    assert!(f2_line.contains("peak 4.20 N"), "{f2_line}");
    console.reset_peaks();
    assert_eq!(console.peaks_n(), [0.0; 5]);
}

#[test]
fn console_colours_follow_the_filter_and_safety_levels() {
    let frame = RgbImage::new(4, 2);
    let mut console = OperatorConsole::new(ConsoleConfig {
        columns: 4,
        ..ConsoleConfig::default()
    });
    let text = draw(&mut console, [1.0, 3.6, 5.5, f64::NAN, 0.0], &frame);
    let line = |name: &str| text.lines().find(|l| l.contains(name)).unwrap().to_string();
    // crossterm writes the named colours as SGR 38;5;N: green 10, yellow 11, red 9.
    assert!(line("Fx").contains("38;5;10m"), "{}", line("Fx"));
    assert!(line("Fy").contains("38;5;11m"));
    assert!(line("Fz").contains("38;5;9m"));
    // A NaN reading is shown red, never counted as a peak.
    assert!(line("F1").contains("38;5;9m"));
    assert_eq!(console.peaks_n()[3], 0.0);
}

/// A device held in one position, stamped at poll time, that disconnects
/// after `polls` readings.
struct Held {
    epoch: Instant,
    axes: [f64; 6],
    buttons: u32,
    polls: usize,
}

impl TeleopDevice for Held {
    fn poll(&mut self) -> Result<DeviceInput, TeleopError> {
        if self.polls == 0 {
            return Err(TeleopError::Disconnected("unplugged".into()));
        }
        self.polls -= 1;
        Ok(DeviceInput {
            time_s: self.epoch.elapsed().as_secs_f64(),
            axes: self.axes,
            buttons: self.buttons,
        })
    }
}

#[derive(Clone, Default)]
struct Screen(Rc<RefCell<Vec<u8>>>);

impl Write for Screen {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.borrow_mut().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

fn person(buttons: u32, polls: usize, screen: &Screen) -> HumanOperator<Held> {
    let epoch = Instant::now();
    let device = Held {
        epoch,
        axes: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        buttons,
        polls,
    };
    let console = ConsoleConfig {
        columns: 16,
        ..ConsoleConfig::default()
    };
    let mut p = HumanOperator::new(
        device,
        MapperConfig::default(),
        console,
        epoch,
        false,
        Box::new(screen.clone()),
    )
    .unwrap();
    p.begin_episode(CameraConfig::default(), 3, "test");
    p
}

#[test]
fn a_held_handle_moves_the_phantom_at_the_mapped_speed() {
    let screen = Screen::default();
    let mut person = person(1, 3, &screen);
    let mut phantom = Phantom::new(PhantomConfig::default(), 3).unwrap();
    for _ in 0..3 {
        let inc = person.act(&phantom);
        // Full deflection: 20 mm/s over a 0.1 s step.
        assert!((inc.dx_m - 0.002).abs() < 1e-12, "{inc:?}");
        assert_eq!(inc.dz_m, 0.0);
        assert_eq!(inc.dtheta_rad, 0.0);
        phantom.step(inc).unwrap();
    }
    assert!(person.quit().is_none());
    // The console was drawn at every step, with the five monitors.
    let text = String::from_utf8(screen.0.borrow().clone()).unwrap();
    assert_eq!(text.matches("F2").count(), 3);
    assert!(text.contains("moving"));
    // The device is unplugged: no motion, and the person has quit.
    let inc = person.act(&phantom);
    assert_eq!(inc, nti_core::PoseIncrement::ZERO);
    assert_eq!(person.quit(), Some("unplugged"));
    assert_eq!(person.act(&phantom), nti_core::PoseIncrement::ZERO);
}

#[test]
fn no_motion_without_the_dead_man_button() {
    let screen = Screen::default();
    let mut person = person(0, 5, &screen);
    let phantom = Phantom::new(PhantomConfig::default(), 3).unwrap();
    assert_eq!(person.act(&phantom), nti_core::PoseIncrement::ZERO);
    let text = String::from_utf8(screen.0.borrow().clone()).unwrap();
    assert!(text.contains("dead-man released"));
    person.request_quit("operator asked");
    assert_eq!(person.quit(), Some("operator asked"));
}
