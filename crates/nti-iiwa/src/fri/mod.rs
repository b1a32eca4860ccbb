//! The Fast Robot Interface (FRI): messages, framing, the client and a
//! robot emulator.
//!
//! ```no_run
//! use nti_iiwa::fri::{loopback_pair, EmulatorConfig, SessionState};
//! use nti_iiwa::Arm;
//! use std::time::Duration;
//!
//! let (emulator, mut arm) = loopback_pair(EmulatorConfig::default(), |c| c)?;
//! arm.wait_for_state(SessionState::CommandingActive, Duration::from_secs(2))?;
//! let mut target = arm.state()?.pose;
//! target.x_m += 0.002;
//! arm.command(target)?;
//! println!("{:?} {:?}", arm.telemetry(), emulator.stats());
//! # Ok::<(), nti_iiwa::IiwaError>(())
//! ```

pub mod client;
pub mod emulator;
pub mod framing;
pub mod fuzz;
pub mod messages;
pub mod standalone;
pub mod version;

pub use client::{FriArm, FriConfig, Handled, PacketHandler, Telemetry};
pub use emulator::{Emulator, EmulatorConfig, EmulatorStats, Faults};
pub use framing::Framing;
pub use messages::{ConnectionQuality, SafetyState, SessionState};
pub use standalone::{run_holding, HoldingReport};
pub use version::FriVersion;

use crate::IiwaError;
use std::net::{SocketAddr, UdpSocket};

/// An emulator and a client talking over 127.0.0.1 on ephemeral ports.
/// `adjust` may change the client configuration (the robot address, bind
/// address, FRI version, kinematics and the command period — the guard's
/// [`crate::GuardConfig::cycle_s`] — are set from the emulator's first).
pub fn loopback_pair(
    emu: EmulatorConfig,
    adjust: impl FnOnce(FriConfig) -> FriConfig,
) -> Result<(Emulator, FriArm), IiwaError> {
    let socket = UdpSocket::bind(SocketAddr::from(([127, 0, 0, 1], 0)))?;
    let robot_addr = socket.local_addr()?;
    let mut cfg = FriConfig::new(robot_addr);
    cfg.bind_addr = SocketAddr::from(([127, 0, 0, 1], 0));
    cfg.version = Some(emu.version);
    cfg.lbr = emu.lbr;
    cfg.guard.cycle_s = emu.period_s * emu.receive_multiplier as f64;
    let cfg = adjust(cfg);
    let arm = FriArm::start(cfg)?;
    let emulator = Emulator::start(socket, arm.local_addr(), emu)?;
    Ok((emulator, arm))
}

/// Runs the calling thread under `SCHED_FIFO` with `priority` (1..=99).
/// Linux only; needs `CAP_SYS_NICE` (or root). Returns why it could not.
pub fn set_realtime_priority(priority: i32) -> Result<(), String> {
    #[cfg(target_os = "linux")]
    {
        if !(1..=99).contains(&priority) {
            return Err(format!("real-time priority must be 1..=99, got {priority}"));
        }
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: pthread_self() is the calling thread; `param` outlives the call.
        let rc =
            unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
        if rc == 0 {
            Ok(())
        } else {
            Err(format!(
                "pthread_setschedparam(SCHED_FIFO, {priority}) failed: {}",
                std::io::Error::from_raw_os_error(rc)
            ))
        }
    }
    #[cfg(not(target_os = "linux"))]
    {
        Err(format!(
            "real-time priority {priority} is only supported on Linux"
        ))
    }
}
