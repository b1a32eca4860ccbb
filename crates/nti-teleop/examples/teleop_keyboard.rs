//! Drive a virtual end effector from the terminal keyboard and print the
//! increments the mapper produces at 10 Hz.
//!
//! ```text
//! cargo run --example teleop_keyboard [-- SECONDS]
//! ```
//! Space arms/disarms the dead-man, Up/Down move x, W/S move z, A/D rotate,
//! Esc or Ctrl-C quits.

use nti_core::PlanarPose;
use nti_teleop::keyboard::TerminalKeyboard;
use nti_teleop::{IncrementMapper, KeyboardConfig, MapStatus, MapperConfig};
use std::time::{Duration, Instant};

#[derive(clap::Parser)]
#[command(
    name = "teleop_keyboard",
    about = "Drive a virtual end effector from the keyboard"
)]
struct Args {
    /// How long to run, seconds.
    #[arg(default_value_t = 30.0)]
    seconds: f64,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let seconds = <Args as clap::Parser>::parse().seconds;
    let config = MapperConfig::default();
    let mut mapper = IncrementMapper::new(config)?;
    let epoch = Instant::now();
    let mut keyboard = TerminalKeyboard::open(epoch, KeyboardConfig::default())?;
    print!(
        "space: dead-man, Up/Down: x, W/S: z, A/D: theta, Esc: quit (releases reported: {})\r\n",
        keyboard.reports_releases()
    );
    let mut pose = PlanarPose::new(0.5, 0.3, 0.0);
    let period = Duration::from_secs_f64(config.step_s);
    let mut tick = 0u32;
    loop {
        let due = epoch + period * tick;
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let now_s = epoch.elapsed().as_secs_f64();
        if now_s > seconds {
            break;
        }
        let out = mapper.poll(&mut keyboard, now_s);
        pose = pose.compose(&out.increment);
        let status = match &out.status {
            MapStatus::Fault(e) => format!("fault: {e}"),
            s => format!("{s:?}"),
        };
        print!(
            "t={now_s:6.2} s  dx={:+.4} m dz={:+.4} m dth={:+.3} deg  pose=({:.4}, {:.4}, {:+.2} deg)  {status}\r\n",
            out.increment.dx_m,
            out.increment.dz_m,
            out.increment.dtheta_rad.to_degrees(),
            pose.x_m,
            pose.z_m,
            pose.theta_rad.to_degrees()
        );
        if matches!(out.fault(), Some(nti_teleop::TeleopError::Disconnected(_))) {
            break;
        }
        tick += 1;
    }
    drop(keyboard);
    println!("final pose: {pose:?}");
    Ok(())
}
