//! A dry run of the whole FRI path (`fri_dry_run`): the robot emulator on
//! loopback, the client's real-time thread, the command guard, and a caller
//! that drives a planar circle, reported as JSON; or the client alone
//! against any robot-side peer, holding still.

use crate::Error;
use nti_core::PlanarPose;
use nti_iiwa::fri::{
    loopback_pair, run_holding, EmulatorConfig, FriConfig, FriVersion, SessionState,
};
use nti_iiwa::Arm;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

/// What the dry run does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DryRunConfig {
    /// The FRI send period, milliseconds, in 1..=10.
    pub period_ms: u32,
    /// How long to run, seconds (positive).
    pub seconds: f64,
    /// The FRI version: the emulator's (default 2.5), or the client's
    /// (`None`: detected from the robot's first message).
    pub version: Option<FriVersion>,
    /// Real-time priority of the client's (and the emulator's) thread.
    pub rt_priority: Option<i32>,
}

/// Against the emulator on loopback: a 1 cm radius circle in the x-z plane
/// every 4 s, commanded at 20 Hz, then the report: messages sent, received,
/// missed and rejected on both sides, latency and jitter, the tracking error,
/// and how the session ended.
pub fn emulator_dry_run(config: &DryRunConfig) -> Result<serde_json::Value, Error> {
    let emu = EmulatorConfig {
        period_s: f64::from(config.period_ms) * 1e-3,
        version: config.version.unwrap_or(FriVersion::V2_5),
        realtime_priority: config.rt_priority,
        ..EmulatorConfig::default()
    };
    let rt = config.rt_priority;
    let (emulator, mut arm) = loopback_pair(emu, |mut c| {
        c.realtime_priority = rt;
        c
    })?;
    arm.wait_for_state(SessionState::CommandingActive, Duration::from_secs(5))?;
    let start = arm.state()?.pose;
    let (radius_m, lap_s, caller_s) = (0.01, 4.0, 0.05);
    let t0 = Instant::now();
    let mut next = t0;
    let mut aborted = None;
    let (mut track_sq, mut track_max, mut target_max, mut n) = (0.0f64, 0.0f64, 0.0f64, 0u64);
    while t0.elapsed().as_secs_f64() < config.seconds {
        let t = t0.elapsed().as_secs_f64();
        let w = std::f64::consts::TAU * t / lap_s;
        let target = PlanarPose::new(
            start.x_m + radius_m * w.sin(),
            start.z_m + radius_m * (1.0 - w.cos()),
            start.theta_rad,
        );
        if let Err(e) = arm.command(target) {
            // The robot dropped commanding (poor connection): report it.
            aborted = Some(e.to_string());
            break;
        }
        let s = arm.state()?;
        let e = planar_distance_mm(&s.pose, &s.commanded_pose);
        track_sq += e * e;
        track_max = track_max.max(e);
        target_max = target_max.max(planar_distance_mm(&s.pose, &target));
        n += 1;
        next += Duration::from_secs_f64(caller_s);
        if let Some(d) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
    }
    let t = arm.telemetry();
    let e = emulator.stats();
    Ok(serde_json::json!({
        "period_ms": config.period_ms,
        "seconds": config.seconds,
        "fri_version": t.fri_version.map(|v| v.as_str()),
        "monitoring_sent": e.monitoring_sent,
        "replies_sent": t.replies_sent,
        "replies_accepted_by_robot": e.replies_received,
        "missed": {
            "replies_robot_side": e.replies_missed,
            "monitoring_client_side": t.missed,
            "late_replies": e.replies_late,
        },
        "malformed": t.malformed,
        "wrong_id": t.wrong_id,
        "foreign": t.foreign,
        "latency_us": {"p50": t.latency_p50_us, "p99": t.latency_p99_us, "max": t.latency_max_us},
        "jitter_us": {"mean": t.jitter_mean_us, "max": t.jitter_max_us},
        "tracking_error_mm": {
            "rms_vs_guard_setpoint": (track_sq / n.max(1) as f64).sqrt(),
            "max_vs_guard_setpoint": track_max,
            "max_vs_caller_target": target_max,
        },
        "client_realtime_thread": t.realtime,
        "commanding_aborted": aborted,
        "final_session_state": format!("{:?}", e.session_state),
        "final_quality": format!("{:?}", e.quality),
    }))
}

/// The client alone on `bind`, holding still against whatever robot-side
/// peer sends FRI monitoring messages there (a controller, or someone else's
/// emulator); the report says what it received, decoded, rejected and sent.
pub fn client_only_dry_run(
    config: &DryRunConfig,
    bind: SocketAddr,
) -> Result<serde_json::Value, Error> {
    let mut cfg = FriConfig::new(bind);
    cfg.bind_addr = bind;
    cfg.learn_robot_addr = true;
    cfg.version = config.version;
    cfg.guard.cycle_s = f64::from(config.period_ms) * 1e-3;
    cfg.realtime_priority = config.rt_priority;
    let report = run_holding(cfg, Duration::from_secs_f64(config.seconds))?;
    serde_json::to_value(&report).map_err(|e| Error::Config(e.to_string()))
}

/// Distance of two poses in the x-z plane, millimetres.
fn planar_distance_mm(a: &PlanarPose, b: &PlanarPose) -> f64 {
    ((a.x_m - b.x_m).powi(2) + (a.z_m - b.z_m).powi(2)).sqrt() * 1e3
}
