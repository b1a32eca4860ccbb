//! The client alone against any robot-side peer, holding still.

use super::client::{FriArm, FriConfig};
use super::messages::SessionState;
use crate::IiwaError;
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant};

/// What [`run_holding`] saw.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HoldingReport {
    /// Seconds the client ran.
    pub seconds: f64,
    /// The address the client listened on.
    pub bind: String,
    /// The robot-side peer (the first valid sender), if any came.
    pub robot: Option<String>,
    /// The FRI version spoken (configured or detected).
    pub fri_version: Option<String>,
    /// Datagrams received from any address.
    pub received: u64,
    /// Valid monitoring messages decoded.
    pub decoded: u64,
    /// Datagrams rejected: malformed, wrong message id, or from another
    /// address than the robot's.
    pub rejected: u64,
    /// Rejected as undecodable (framing or protobuf).
    pub malformed: u64,
    /// Rejected for a message identifier other than monitoring.
    pub wrong_id: u64,
    /// Rejected for coming from another address.
    pub foreign: u64,
    /// Command messages sent.
    pub sent: u64,
    /// Gaps in the robot's sequence counter.
    pub missed: u64,
    /// Monitoring messages per session state.
    pub per_state: std::collections::BTreeMap<String, u64>,
    /// Messages that raised a fault.
    pub faults: u64,
    /// The first fault, if any.
    pub fault: Option<String>,
    /// Receipt-to-reply time, microseconds: median, 99th percentile, largest.
    pub latency_us: [f64; 3],
    /// Largest distance between the robot's Cartesian pose and nti's
    /// kinematics, millimetres.
    pub pose_disagreement_max_mm: f64,
}

/// Runs an [`FriArm`] with `cfg` for `duration` without ever offering a
/// target: in monitoring states it replies with no command data (as KUKA's
/// SDK client does), in COMMANDING_WAIT it echoes the interpolator's joints,
/// and in COMMANDING_ACTIVE the guard holds the pose it synchronised to (or,
/// when the robot is out of the guard's plane, the interpolator's joints are
/// echoed): the robot is never moved. Set [`FriConfig::learn_robot_addr`]
/// to answer whoever sends first.
pub fn run_holding(cfg: FriConfig, duration: Duration) -> Result<HoldingReport, IiwaError> {
    let mut arm = FriArm::start(cfg)?;
    let bind = arm.local_addr();
    let t0 = Instant::now();
    while t0.elapsed() < duration {
        std::thread::sleep(Duration::from_millis(5).min(duration.saturating_sub(t0.elapsed())));
    }
    let seconds = t0.elapsed().as_secs_f64();
    let t = arm.telemetry();
    let fault = arm.fault();
    let robot = arm.robot_addr().filter(|_| t.monitoring_received > 0);
    arm.shutdown();
    let names = [
        SessionState::Idle,
        SessionState::MonitoringWait,
        SessionState::MonitoringReady,
        SessionState::CommandingWait,
        SessionState::CommandingActive,
    ];
    Ok(HoldingReport {
        seconds,
        bind: bind.to_string(),
        robot: robot.map(|r| r.to_string()),
        fri_version: t.fri_version.map(|v| v.to_string()),
        received: t.datagrams_received,
        decoded: t.monitoring_received,
        rejected: t.malformed + t.wrong_id + t.foreign,
        malformed: t.malformed,
        wrong_id: t.wrong_id,
        foreign: t.foreign,
        sent: t.replies_sent,
        missed: t.missed,
        per_state: names
            .iter()
            .map(|s| (format!("{s:?}"), t.messages_per_state[*s as usize]))
            .collect(),
        faults: t.faults,
        fault,
        latency_us: [t.latency_p50_us, t.latency_p99_us, t.latency_max_us],
        pose_disagreement_max_mm: t.pose_disagreement_max_mm,
    })
}
