//! Faults at the FRI client: the guard's time step, the robot's safety
//! state, the command mode, duplicates and reordering, any packet sequence
//! (property test), the client alone against a robot-side peer, and a long
//! soak against the emulator with every injected fault (`#[ignore]`d; run
//! by hand: `NTI_SOAK_SECONDS=600 cargo test --release -p nti-iiwa --test
//! fri_faults -- --ignored --nocapture`).

use nti_core::PlanarPose;
use nti_iiwa::fri::messages::*;
use nti_iiwa::fri::{
    loopback_pair, run_holding, Emulator, EmulatorConfig, Faults, FriConfig, FriVersion, Handled,
    PacketHandler, SafetyState, SessionState,
};
use nti_iiwa::{Arm, GuardConfig, JointLimits, Lbr};
use proptest::prelude::*;
use prost::Message;
use std::net::{SocketAddr, UdpSocket};
use std::thread::sleep;
use std::time::{Duration, Instant};

const Q: [f64; 7] = [0.0, 0.3257, 0.0, -1.9827, 0.0, -0.7375, 0.0];

struct Packet {
    seq: u32,
    state: SessionState,
    send_period_ms: Option<u32>,
    multiplier: u32,
    joints: [f64; 7],
    safety: SafetyState,
    mode: ClientCommandMode,
}

impl Packet {
    fn new(seq: u32, state: SessionState) -> Self {
        Self {
            seq,
            state,
            send_period_ms: Some(1),
            multiplier: 1,
            joints: Q,
            safety: SafetyState::NormalOperation,
            mode: ClientCommandMode::JointPosition,
        }
    }

    fn bytes(&self) -> Vec<u8> {
        FriMonitoringMessage {
            header: MessageHeader {
                message_identifier: MONITOR_MESSAGE_ID,
                sequence_counter: self.seq,
                reflected_sequence_counter: 0,
            },
            robot_info: Some(RobotInfo {
                number_of_joints: Some(7),
                safety_state: Some(self.safety as i32),
                ..Default::default()
            }),
            monitor_data: Some(MessageMonitorData {
                measured_joint_position: Some(joint_values(&self.joints)),
                ..Default::default()
            }),
            connection_info: Some(ConnectionInfo {
                session_state: self.state as i32,
                quality: 3,
                send_period: self.send_period_ms,
                receive_multiplier: Some(self.multiplier),
            }),
            ipo_data: Some(MessageIpoData {
                joint_position: Some(joint_values(&self.joints)),
                client_command_mode: Some(self.mode as i32),
                ..Default::default()
            }),
            end_of_message_data: None,
        }
        .encode_to_vec()
    }
}

fn handler() -> PacketHandler {
    let mut cfg = FriConfig::new(SocketAddr::from(([127, 0, 0, 1], 30200)));
    cfg.version = Some(FriVersion::V2_5);
    cfg.guard.cycle_s = 0.001;
    PacketHandler::new(cfg)
}

fn reply_joints(h: &PacketHandler) -> Option<[f64; 7]> {
    let r = FriCommandMessage::decode(h.reply()).ok()?;
    joints7(&r.command_data?.joint_position)
}

fn max_step(a: &[f64; 7], b: &[f64; 7]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// The largest joint change per reply the guard may allow at 1 ms.
fn step_bound(cycle_s: f64) -> f64 {
    let v = JointLimits::for_model(nti_iiwa::LbrModel::Iiwa7R800).velocity_rad_s;
    let vmax = v.iter().fold(0.0f64, |m, x| m.max(*x));
    GuardConfig::default().velocity_scale * vmax * cycle_s
}

/// Drives a commanding session towards a far target with packets that
/// announce `send_period_ms`; returns the largest joint step per reply.
fn drive(send_period_ms: u32) -> (f64, Option<String>) {
    let mut h = handler();
    let mut p = Packet::new(1, SessionState::CommandingActive);
    p.send_period_ms = Some(send_period_ms);
    assert_eq!(h.handle(&p.bytes()), Handled::Reply);
    let mut prev = reply_joints(&h).unwrap();
    let mut worst = 0.0f64;
    for seq in 2..400 {
        h.set_target(PlanarPose::new(0.6, 0.5, std::f64::consts::FRAC_PI_2));
        p.seq = seq;
        assert_eq!(h.handle(&p.bytes()), Handled::Reply);
        let q = reply_joints(&h).unwrap();
        worst = worst.max(max_step(&q, &prev));
        prev = q;
    }
    (worst, h.fault().map(str::to_string))
}

#[test]
fn the_guard_steps_with_this_sides_cycle_and_a_period_mismatch_is_a_fault() {
    // Matching period: the target is followed, within the per-cycle bound.
    let (worst, fault) = drive(1);
    assert!(fault.is_none(), "{fault:?}");
    assert!(worst > 0.0 && worst <= step_bound(0.001) + 1e-12, "{worst}");
    // A packet announcing 1000 ms used to make the guard take 1 s steps
    // (13 rad/s instead of ~0.5): now the guard keeps its 1 ms cycle and
    // the mismatch stops commanding.
    let (worst, fault) = drive(1000);
    assert!(worst <= step_bound(0.001) + 1e-12, "{worst} rad per reply");
    let fault = fault.expect("a period mismatch is a fault");
    assert!(fault.contains("send period 1000 ms"), "{fault}");
}

#[test]
fn a_robot_safety_stop_stops_commanding_and_is_reported() {
    let mut h = handler();
    let mut p = Packet::new(1, SessionState::CommandingActive);
    assert_eq!(h.handle(&p.bytes()), Handled::Reply);
    let q0 = reply_joints(&h).unwrap();
    p.safety = SafetyState::SafetyStop1;
    for seq in 2..200 {
        h.set_target(PlanarPose::new(0.6, 0.5, std::f64::consts::FRAC_PI_2));
        p.seq = seq;
        assert_eq!(h.handle(&p.bytes()), Handled::Reply);
    }
    let fault = h.fault().expect("safety stop raises a fault");
    assert!(fault.contains("SafetyStop1"), "{fault}");
    assert_eq!(h.telemetry().safety_state, Some(SafetyState::SafetyStop1));
    // No motion was commanded.
    assert!(max_step(&reply_joints(&h).unwrap(), &q0) < 1e-9);
}

#[test]
fn a_command_mode_other_than_joint_position_is_a_fault() {
    let mut h = handler();
    let mut p = Packet::new(1, SessionState::CommandingActive);
    p.mode = ClientCommandMode::Torque;
    assert_eq!(h.handle(&p.bytes()), Handled::Reply);
    assert!(h.fault().unwrap().contains("Torque"), "{:?}", h.fault());
}

#[test]
fn duplicates_and_reordered_packets_never_step_the_guard_twice() {
    let mut h = handler();
    let mut p = Packet::new(10, SessionState::CommandingActive);
    assert_eq!(h.handle(&p.bytes()), Handled::Reply);
    let mut replies = 1;
    for seq in 11..300u32 {
        h.set_target(PlanarPose::new(0.6, 0.5, std::f64::consts::FRAC_PI_2));
        p.seq = seq;
        assert_eq!(h.handle(&p.bytes()), Handled::Reply);
        replies += 1;
        p.seq = seq; // the same datagram again
        assert_eq!(h.handle(&p.bytes()), Handled::Stale);
        p.seq = seq - 1; // and an older one
        assert_eq!(h.handle(&p.bytes()), Handled::Stale);
    }
    let t = h.telemetry();
    assert_eq!((t.replies_sent, t.stale), (replies, 2 * 289));
    // A counter far behind is a restarted robot, not a stale message.
    p.seq = 1;
    assert_eq!(h.handle(&p.bytes()), Handled::Reply);
}

#[test]
fn the_robots_safety_state_stops_a_live_session() {
    let cfg = EmulatorConfig {
        period_s: 0.005,
        ready_slots: 5,
        ..EmulatorConfig::default()
    };
    let (emulator, mut arm) = loopback_pair(cfg, |c| c).unwrap();
    arm.wait_for_state(SessionState::CommandingActive, Duration::from_secs(5))
        .unwrap();
    let pose = arm.state().unwrap().pose;
    arm.command(pose).unwrap();
    emulator.set_safety_state(SafetyState::SafetyStop0);
    let t0 = Instant::now();
    while arm.fault().is_none() {
        assert!(t0.elapsed() < Duration::from_secs(2));
        sleep(Duration::from_millis(2));
    }
    let e = arm.command(pose).unwrap_err().to_string();
    assert!(e.contains("SafetyStop0"), "{e}");
    assert_eq!(arm.telemetry().safety_state, Some(SafetyState::SafetyStop0));
}

#[test]
fn client_only_holds_against_an_emulator_peer_in_every_state() {
    let port_probe = UdpSocket::bind("127.0.0.1:0").unwrap();
    let bind = port_probe.local_addr().unwrap();
    drop(port_probe);
    let robot = UdpSocket::bind("127.0.0.1:0").unwrap();
    let emu = Emulator::start(
        robot,
        bind,
        EmulatorConfig {
            period_s: 0.002,
            ready_slots: 5,
            ..EmulatorConfig::default()
        },
    )
    .unwrap();
    let mut cfg = FriConfig::new(bind);
    cfg.bind_addr = bind;
    cfg.learn_robot_addr = true;
    cfg.version = Some(FriVersion::V2_5);
    cfg.guard.cycle_s = 0.002;
    let r = run_holding(cfg, Duration::from_millis(800)).unwrap();
    let s = emu.stats();
    assert_eq!(r.fri_version.as_deref(), Some("2.5"));
    assert_eq!(r.robot, Some(emu.addr().to_string()));
    assert!(
        r.decoded > 100 && r.rejected == 0 && r.fault.is_none(),
        "{r:?}"
    );
    assert!(r.sent + 2 >= r.decoded, "{r:?}");
    for state in [
        "MonitoringWait",
        "MonitoringReady",
        "CommandingWait",
        "CommandingActive",
    ] {
        assert!(r.per_state[state] > 0, "never saw {state}: {r:?}");
    }
    // Holding: the robot did not move.
    let q0 = EmulatorConfig::default().initial_joints_rad;
    assert!(max_step(&s.joints_rad, &q0) < 1e-6, "{:?}", s.joints_rad);
    let json = serde_json::to_value(&r).unwrap();
    for key in ["received", "decoded", "rejected", "sent"] {
        assert!(json[key].is_u64(), "{key} missing in {json}");
    }
}

// ---- property: the guard never exceeds its limits for any sequence ----

#[derive(Debug, Clone)]
enum Event {
    Monitoring {
        state: u8,
        seq_step: i8,
        period_ms: u8,
        multiplier: u8,
        safety: u8,
        jitter: [i8; 7],
    },
    Garbage(Vec<u8>),
    Target(f64, f64, f64),
}

fn event() -> impl Strategy<Value = Event> {
    prop_oneof![
        6 => (0u8..5, -2i8..4, prop_oneof![9 => Just(1u8), 1 => 0u8..20], prop_oneof![9 => Just(1u8), 1 => 0u8..4], prop_oneof![9 => Just(0u8), 1 => 0u8..6], proptest::array::uniform7(-3i8..4))
            .prop_map(|(state, seq_step, period_ms, multiplier, safety, jitter)| Event::Monitoring {
                state, seq_step, period_ms, multiplier, safety, jitter
            }),
        1 => proptest::collection::vec(any::<u8>(), 0..80).prop_map(Event::Garbage),
        3 => (-2.0f64..2.0, -2.0f64..2.0, -7.0f64..7.0).prop_map(|(x, z, t)| Event::Target(x, z, t)),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn the_guard_never_exceeds_its_limits_for_any_packet_sequence(
        events in proptest::collection::vec(event(), 1..400)
    ) {
        let mut h = handler();
        let lbr = Lbr::iiwa7();
        let margin = GuardConfig::default().joint_margin_rad;
        let bound = step_bound(0.001) + 1e-12;
        let mut seq = 100u32;
        // The last commanded joints while the guard streamed (active, no
        // re-entry since), to bound the step between replies.
        let mut last_active: Option<[f64; 7]> = None;
        for ev in events {
            match ev {
                Event::Target(x, z, t) => h.set_target(PlanarPose::new(x, z, t)),
                Event::Garbage(g) => {
                    let r = h.handle(&g);
                    prop_assert!(matches!(r, Handled::Malformed | Handled::WrongId | Handled::Stale | Handled::Reply | Handled::NoReply));
                }
                Event::Monitoring { state, seq_step, period_ms, multiplier, safety, jitter } => {
                    seq = seq.wrapping_add(seq_step as u32);
                    let state = [SessionState::Idle, SessionState::MonitoringWait, SessionState::MonitoringReady, SessionState::CommandingWait, SessionState::CommandingActive][state as usize];
                    let mut joints = Q;
                    for (q, j) in joints.iter_mut().zip(jitter) {
                        *q += j as f64 * 1e-4;
                    }
                    let mut p = Packet::new(seq, state);
                    p.send_period_ms = Some(period_ms as u32);
                    p.multiplier = multiplier as u32;
                    p.joints = joints;
                    p.safety = SafetyState::try_from(safety as i32).unwrap_or(SafetyState::SafetyStop0);
                    let r = h.handle(&p.bytes());
                    if state != SessionState::CommandingActive {
                        last_active = None;
                    }
                    if r == Handled::Reply {
                        if let Some(q) = reply_joints(&h) {
                            prop_assert!(q.iter().all(|v| v.is_finite()));
                            if state == SessionState::CommandingActive {
                                for (i, (v, lim)) in q.iter().zip(lbr.limits.position_rad).enumerate() {
                                    prop_assert!(v.abs() <= lim - margin + 1e-9, "joint {} at {}", i + 1, v);
                                }
                                if let Some(prev) = last_active {
                                    let s = max_step(&q, &prev);
                                    prop_assert!(s <= bound, "step {} > {}", s, bound);
                                }
                                last_active = Some(q);
                            }
                        }
                    }
                }
            }
        }
    }
}

// ---- soak ----

#[test]
#[ignore = "minutes long; run by hand (see the module docs)"]
fn soak_at_1_khz_with_every_fault() {
    let seconds: f64 = std::env::var("NTI_SOAK_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(600.0);
    let cfg = EmulatorConfig {
        period_s: 0.001,
        // A 1 kHz robot on a shared 2-core machine: judge quality over 1 s.
        quality_window: 1000,
        idle_after_slots: 1000,
        ..EmulatorConfig::default()
    };
    let (emulator, mut arm) = loopback_pair(cfg, |c| c).unwrap();
    arm.wait_for_state(SessionState::CommandingActive, Duration::from_secs(10))
        .unwrap();
    let base = Faults {
        reply_loss_probability: 0.002,
        monitoring_loss_probability: 0.002,
        monitoring_delay_s: 0.0,
        malformed_probability: 0.002,
        wrong_id_probability: 0.001,
        duplicate_probability: 0.002,
        reorder_probability: 0.002,
    };
    emulator.set_faults(base);
    let start = arm.state().unwrap().pose;
    let t0 = Instant::now();
    let (mut commands, mut refused, mut aborts_seen, mut delay_bursts) = (0u64, 0u64, 0u64, 0u64);
    let mut last_burst = 0.0;
    while t0.elapsed().as_secs_f64() < seconds {
        let t = t0.elapsed().as_secs_f64();
        // Every 10 s, 50 ms of 3 ms delays on every monitoring message.
        if t - last_burst > 10.0 {
            last_burst = t;
            delay_bursts += 1;
            emulator.set_faults(Faults {
                monitoring_delay_s: 0.003,
                ..base
            });
            sleep(Duration::from_millis(50));
            emulator.set_faults(base);
        }
        if arm.session_state() == Some(SessionState::CommandingActive) {
            let w = std::f64::consts::TAU * t / 4.0;
            let target = PlanarPose::new(
                start.x_m + 0.01 * w.sin(),
                start.z_m + 0.01 * (1.0 - w.cos()),
                start.theta_rad,
            );
            match arm.command(target) {
                Ok(()) => commands += 1,
                Err(_) => refused += 1,
            }
        } else {
            // Commanding aborted (poor quality): ask again, as an operator would.
            aborts_seen += 1;
            emulator.request_commanding(true);
        }
        sleep(Duration::from_millis(50));
    }
    let t = arm.telemetry();
    let e = emulator.stats();
    let report = serde_json::json!({
        "seconds": seconds,
        "load_average": std::fs::read_to_string("/proc/loadavg").unwrap_or_default().trim(),
        "faults_per_message": {"reply_loss": 0.002, "monitoring_loss": 0.002, "malformed": 0.002,
            "wrong_id": 0.001, "duplicate": 0.002, "reorder": 0.002,
            "delay_bursts": format!("{delay_bursts} x 50 ms of 3 ms delay")},
        "robot": {"monitoring_sent": e.monitoring_sent, "replies_received": e.replies_received,
            "replies_missed": e.replies_missed, "replies_late": e.replies_late,
            "replies_dropped_by_fault": e.replies_dropped_by_fault,
            "malformed_received": e.malformed_received, "commanding_aborts": e.commanding_aborts,
            "max_command_step_rad": e.max_command_step_rad,
            "final_state": format!("{:?}", e.session_state)},
        "client": {"monitoring_received": t.monitoring_received, "replies_sent": t.replies_sent,
            "missed": t.missed, "stale": t.stale, "malformed": t.malformed, "wrong_id": t.wrong_id,
            "faults": t.faults, "latency_us": [t.latency_p50_us, t.latency_p99_us, t.latency_max_us]},
        "caller": {"commands": commands, "refused": refused, "polls_not_commanding": aborts_seen},
        "step_bound_rad": step_bound(0.001),
    });
    println!("{}", serde_json::to_string_pretty(&report).unwrap());
    assert!(arm.state().is_ok(), "the client survived");
    assert!(arm.fault().is_none(), "{:?}", arm.fault());
    assert!(
        e.max_command_step_rad <= step_bound(0.001) + 1e-9,
        "the robot saw a step of {} rad",
        e.max_command_step_rad
    );
    assert!(t.stale > 0 && t.malformed > 0 && t.wrong_id > 0);
}

/// An invalid guard configuration is refused when the client starts, naming the field,
/// instead of leaving a client that silently only holds.
#[test]
fn a_client_with_an_invalid_guard_does_not_start() {
    let mut cfg = FriConfig::new(SocketAddr::from(([127, 0, 0, 1], 30200)));
    cfg.bind_addr = SocketAddr::from(([127, 0, 0, 1], 0));
    cfg.guard = GuardConfig {
        cycle_s: f64::NAN,
        ..GuardConfig::default()
    };
    let Err(err) = nti_iiwa::fri::FriArm::start(cfg) else {
        panic!("started with a NaN cycle");
    };
    assert!(err.to_string().contains("cycle_s"), "{err}");
}
