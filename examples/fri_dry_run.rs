//! A dry run of the whole FRI path on loopback: the robot emulator, the
//! client's real-time thread, the command guard, and a caller that drives a
//! planar circle, then a JSON report.
//!
//! With `--client-only` there is no emulator: nti's client listens on
//! `--bind`, answers whatever robot-side peer sends FRI monitoring messages
//! there (a controller, or someone else's emulator), commands nothing but
//! holding still, and prints what it received, decoded, rejected and sent.
//!
//! ```text
//! cargo run --release --example fri_dry_run -- [--period-ms 1] [--seconds 10] [--json]
//!     [--fri-version 1.15|2.5|2.7] [--rt-priority 1..99]
//! cargo run --release --example fri_dry_run -- --client-only --bind 0.0.0.0:30200
//!     [--fri-version auto|1.15|2.5|2.7] [--period-ms 5] [--seconds 10] [--json]
//! ```

use nti_core::PlanarPose;
use nti_iiwa::fri::{
    loopback_pair, run_holding, EmulatorConfig, FriConfig, FriVersion, SessionState,
};
use nti_iiwa::{Arm, IiwaError};
use std::net::SocketAddr;
use std::time::{Duration, Instant};

struct Args {
    period_ms: u32,
    seconds: f64,
    json: bool,
    version: Option<FriVersion>,
    rt_priority: Option<i32>,
    client_only: bool,
    bind: Option<SocketAddr>,
}

fn parse() -> Result<Args, String> {
    let mut a = Args {
        period_ms: 1,
        seconds: 10.0,
        json: false,
        version: None,
        rt_priority: None,
        client_only: false,
        bind: None,
    };
    let mut period_given = false;
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = |name: &str| it.next().ok_or(format!("{name} needs a value"));
        match flag.as_str() {
            "--period-ms" => {
                let v = value("--period-ms")?;
                a.period_ms = v
                    .parse()
                    .map_err(|_| format!("--period-ms: '{v}' is not a number"))?;
                if !(1..=10).contains(&a.period_ms) {
                    return Err(format!("--period-ms must be 1..=10, got {}", a.period_ms));
                }
                period_given = true;
            }
            "--seconds" => {
                let v = value("--seconds")?;
                a.seconds = v
                    .parse()
                    .map_err(|_| format!("--seconds: '{v}' is not a number"))?;
                if !(a.seconds.is_finite() && a.seconds > 0.0) {
                    return Err("--seconds must be positive".into());
                }
            }
            "--fri-version" => {
                let v = value("--fri-version")?;
                a.version = if v == "auto" {
                    None
                } else {
                    Some(FriVersion::parse(&v).map_err(|e| format!("--fri-version: {e}"))?)
                };
            }
            "--client-only" => a.client_only = true,
            "--bind" => {
                let v = value("--bind")?;
                a.bind = Some(v.parse().map_err(|_| {
                    format!("--bind: '{v}' is not an address like 127.0.0.1:30200")
                })?);
            }
            "--rt-priority" => {
                let v = value("--rt-priority")?;
                let p: i32 = v
                    .parse()
                    .map_err(|_| format!("--rt-priority: '{v}' is not a number"))?;
                a.rt_priority = Some(p);
            }
            "--json" => a.json = true,
            "--help" | "-h" => {
                return Err(
                    "usage: fri_dry_run [--period-ms 1] [--seconds 10] [--json] \
                 [--fri-version 1.15|2.5|2.7] [--rt-priority N]\n       \
                 fri_dry_run --client-only --bind ADDR:PORT [--fri-version auto|1.15|2.5|2.7] \
                 [--period-ms 5] [--seconds 10] [--json]"
                        .into(),
                )
            }
            other => return Err(format!("unknown argument '{other}' (try --help)")),
        }
    }
    if a.client_only {
        if a.bind.is_none() {
            return Err("--client-only needs --bind ADDR:PORT".into());
        }
        if !period_given {
            a.period_ms = 5;
        }
    } else if a.bind.is_some() {
        return Err("--bind is only for --client-only".into());
    }
    Ok(a)
}

fn dist_mm(a: &PlanarPose, b: &PlanarPose) -> f64 {
    ((a.x_m - b.x_m).powi(2) + (a.z_m - b.z_m).powi(2)).sqrt() * 1e3
}

fn run(a: &Args) -> Result<serde_json::Value, IiwaError> {
    let emu = EmulatorConfig {
        period_s: a.period_ms as f64 * 1e-3,
        version: a.version.unwrap_or(FriVersion::V2_5),
        realtime_priority: a.rt_priority,
        ..EmulatorConfig::default()
    };
    let rt = a.rt_priority;
    let (emulator, mut arm) = loopback_pair(emu, |mut c| {
        c.realtime_priority = rt;
        c
    })?;
    arm.wait_for_state(SessionState::CommandingActive, Duration::from_secs(5))?;
    let start = arm.state()?.pose;
    // A 1 cm radius circle in the x-z plane every 4 s, commanded at 20 Hz.
    let (radius_m, lap_s, caller_s) = (0.01, 4.0, 0.05);
    let t0 = Instant::now();
    let mut next = t0;
    let mut aborted = None;
    let (mut track_sq, mut track_max, mut target_max, mut n) = (0.0f64, 0.0f64, 0.0f64, 0u64);
    while t0.elapsed().as_secs_f64() < a.seconds {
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
        let e = dist_mm(&s.pose, &s.commanded_pose);
        track_sq += e * e;
        track_max = track_max.max(e);
        target_max = target_max.max(dist_mm(&s.pose, &target));
        n += 1;
        next += Duration::from_secs_f64(caller_s);
        if let Some(d) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
    }
    let t = arm.telemetry();
    let e = emulator.stats();
    Ok(serde_json::json!({
        "period_ms": a.period_ms,
        "seconds": a.seconds,
        "fri_version": e_version(&t),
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

fn e_version(t: &nti_iiwa::fri::Telemetry) -> Option<&'static str> {
    t.fri_version.map(|v| v.as_str())
}

/// `--client-only`: the client alone, holding still, against any peer.
fn run_client_only(a: &Args) -> Result<serde_json::Value, IiwaError> {
    let bind = a
        .bind
        .ok_or_else(|| IiwaError::Config("--bind missing".into()))?;
    let mut cfg = FriConfig::new(bind);
    cfg.bind_addr = bind;
    cfg.learn_robot_addr = true;
    cfg.version = a.version;
    cfg.guard.cycle_s = a.period_ms as f64 * 1e-3;
    cfg.realtime_priority = a.rt_priority;
    let r = run_holding(cfg, Duration::from_secs_f64(a.seconds))?;
    serde_json::to_value(&r).map_err(|e| IiwaError::Arm(e.to_string()))
}

fn main() {
    let args = match parse() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(2);
        }
    };
    let result = if args.client_only {
        run_client_only(&args)
    } else {
        run(&args)
    };
    match result {
        Ok(report) => {
            if args.json {
                println!("{report}");
            } else {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&report).unwrap_or_else(|e| e.to_string())
                );
            }
        }
        Err(e) => {
            eprintln!("fri_dry_run failed: {e}");
            std::process::exit(1);
        }
    }
}
