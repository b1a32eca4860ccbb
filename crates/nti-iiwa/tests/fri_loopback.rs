//! The client and the emulator on 127.0.0.1, ephemeral ports, each test
//! bounded to a second or two. The period is 5 ms so that a busy CI machine
//! needs a stall of about 50 ms (10 % of the quality window) to abort
//! commanding.

use nti_core::{Force3, PlanarPose};
use nti_iiwa::fri::messages::*;
use nti_iiwa::fri::{
    loopback_pair, ConnectionQuality, EmulatorConfig, Faults, FriArm, FriConfig, FriVersion,
    SessionState,
};
use nti_iiwa::Arm;
use prost::Message;
use std::net::{SocketAddr, UdpSocket};
use std::thread::sleep;
use std::time::{Duration, Instant};

const UP_TO: Duration = Duration::from_secs(3);

fn emu(period_s: f64) -> EmulatorConfig {
    EmulatorConfig {
        period_s,
        ..EmulatorConfig::default()
    }
}

#[test]
fn the_session_reaches_commanding_active_and_tracks_a_planar_trajectory() {
    let (emulator, mut arm) = loopback_pair(emu(0.005), |c| c).unwrap();
    if let Err(e) = arm.wait_for_state(SessionState::CommandingActive, UP_TO) {
        panic!("{e} {:?} {:?}", emulator.stats(), arm.telemetry());
    }
    let start = arm.state().unwrap().pose;
    let mut target = start;
    for _ in 0..20 {
        // A 40 Hz caller: 1.5 mm forwards and 1 mm down per step.
        target = PlanarPose::new(target.x_m + 0.0015, target.z_m - 0.001, target.theta_rad);
        arm.command(target).unwrap();
        sleep(Duration::from_millis(25));
    }
    sleep(Duration::from_millis(500));
    let s = arm.state().unwrap();
    let err = ((s.pose.x_m - target.x_m).powi(2) + (s.pose.z_m - target.z_m).powi(2)).sqrt();
    assert!(
        err < 3e-4,
        "tracking error {err} m, pose {:?} target {target:?}",
        s.pose
    );
    assert!(
        s.pose.x_m > start.x_m + 0.025,
        "moved {:?} -> {:?}",
        start,
        s.pose
    );
    // The emulator's joints are the ones the client reports.
    let q_emu = emulator.stats().joints_rad;
    let q = s.joint_positions_rad.unwrap();
    assert!(q.iter().zip(q_emu).all(|(a, b)| (a - b).abs() < 0.01));
    let t = arm.telemetry();
    assert!(t.replies_sent > 150 && t.malformed == 0 && t.foreign == 0);
    assert_eq!(
        emulator.stats().session_state,
        SessionState::CommandingActive
    );
}

#[test]
fn lost_replies_lower_the_quality_and_the_client_reports_it() {
    let cfg = EmulatorConfig {
        version: FriVersion::V2_7,
        ..emu(0.005)
    };
    let (emulator, arm) = loopback_pair(cfg, |c| c).unwrap();
    arm.wait_for_state(SessionState::CommandingActive, UP_TO)
        .unwrap();
    assert!(arm.telemetry().quality >= Some(ConnectionQuality::Good));
    emulator.set_faults(Faults {
        reply_loss_probability: 0.5,
        ..Faults::default()
    });
    let t0 = Instant::now();
    while arm.telemetry().quality != Some(ConnectionQuality::Poor) {
        assert!(
            t0.elapsed() < UP_TO,
            "quality stayed {:?}",
            arm.telemetry().quality
        );
        sleep(Duration::from_millis(5));
    }
    let s = emulator.stats();
    assert!(
        s.replies_dropped_by_fault >= 5 && s.replies_missed >= 5,
        "{s:?}"
    );
    // The robot aborts commanding on a poor connection, and the client sees it.
    arm.wait_for_state(SessionState::MonitoringWait, UP_TO)
        .unwrap();
    assert!(emulator.stats().commanding_aborts >= 1);
}

#[test]
fn malformed_and_wrong_id_packets_are_counted_and_the_client_keeps_answering() {
    let (emulator, mut arm) = loopback_pair(emu(0.005), |c| c).unwrap();
    arm.wait_for_state(SessionState::MonitoringReady, UP_TO)
        .or_else(|_| arm.wait_for_state(SessionState::CommandingActive, UP_TO))
        .unwrap();
    emulator.set_faults(Faults {
        malformed_probability: 0.3,
        wrong_id_probability: 0.1,
        ..Faults::default()
    });
    sleep(Duration::from_millis(400));
    emulator.set_faults(Faults::default());
    let t = arm.telemetry();
    assert!(t.malformed > 5 && t.wrong_id > 0, "{t:?}");
    let before = t.replies_sent;
    sleep(Duration::from_millis(200));
    assert!(arm.telemetry().replies_sent > before + 20);
    assert!(arm.state().is_ok());
}

fn monitoring_bytes(seq: u32, joints: [f64; 7], state: SessionState) -> Vec<u8> {
    FriMonitoringMessage {
        header: MessageHeader {
            message_identifier: MONITOR_MESSAGE_ID,
            sequence_counter: seq,
            reflected_sequence_counter: 0,
        },
        robot_info: None,
        monitor_data: Some(MessageMonitorData {
            measured_joint_position: Some(joint_values(&joints)),
            ..Default::default()
        }),
        connection_info: Some(ConnectionInfo {
            session_state: state as i32,
            quality: ConnectionQuality::Excellent as i32,
            send_period: Some(1),
            receive_multiplier: Some(1),
        }),
        ipo_data: None,
        end_of_message_data: None,
    }
    .encode_to_vec()
}

#[test]
fn packets_from_another_address_are_dropped() {
    let robot = UdpSocket::bind("127.0.0.1:0").unwrap();
    let intruder = UdpSocket::bind("127.0.0.2:0").unwrap();
    let mut cfg = FriConfig::new(robot.local_addr().unwrap());
    cfg.bind_addr = SocketAddr::from(([127, 0, 0, 1], 0));
    let mut arm = FriArm::start(cfg).unwrap();
    let to = arm.local_addr();
    let q_intruder = [0.0, 1.0, 0.0, -1.0, 0.0, 0.5, 0.0];
    intruder
        .send_to(
            &monitoring_bytes(1, q_intruder, SessionState::CommandingActive),
            to,
        )
        .unwrap();
    let q_robot = [0.0, 0.3, 0.0, -1.5, 0.0, -0.5, 0.0];
    robot
        .send_to(
            &monitoring_bytes(1, q_robot, SessionState::MonitoringWait),
            to,
        )
        .unwrap();
    // The robot gets its reply; the intruder gets nothing.
    robot
        .set_read_timeout(Some(Duration::from_secs(2)))
        .unwrap();
    let mut buf = [0u8; 2048];
    let (n, _) = robot.recv_from(&mut buf).unwrap();
    let reply = FriCommandMessage::decode(&buf[..n]).unwrap();
    assert_eq!(reply.header.reflected_sequence_counter, 1);
    assert_eq!(reply.header.message_identifier, COMMAND_MESSAGE_ID);
    intruder
        .set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    assert!(intruder.recv_from(&mut buf).is_err());
    let t = arm.telemetry();
    assert_eq!((t.foreign, t.monitoring_received), (1, 1));
    assert_eq!(arm.state().unwrap().joint_positions_rad, Some(q_robot));
    assert_eq!(t.session_state, Some(SessionState::MonitoringWait));
}

#[test]
fn replies_follow_the_receive_multiplier_with_reflected_counters() {
    let cfg = EmulatorConfig {
        receive_multiplier: 2,
        ..emu(0.005)
    };
    let (emulator, arm) = loopback_pair(cfg, |c| c).unwrap();
    arm.wait_for_state(SessionState::CommandingActive, UP_TO)
        .unwrap();
    sleep(Duration::from_millis(200));
    let t = arm.telemetry();
    // One reply per two messages; the telemetry may be read between a message and
    // its reply, so the counts may be one cycle apart (a ratio test at ±0.05 failed
    // under load on about 40 messages for that reason alone).
    let (received, replies) = (t.monitoring_received as i64, t.replies_sent as i64);
    assert!(received >= 20, "{t:?}");
    assert!((received - 2 * replies).abs() <= 2, "{t:?}");
    let s = emulator.stats();
    // The robot accepts them: commanding needs matching reflected counters,
    // and (almost) none is late.
    assert!(s.replies_late * 50 <= s.replies_received, "{s:?}");
    assert!(s.replies_received * 2 + 4 >= s.monitoring_sent, "{s:?}");
}

#[test]
fn external_torques_become_the_tcp_force() {
    let cfg = EmulatorConfig {
        external_force_n: Force3::new(0.0, 0.0, -10.0),
        ..emu(0.005)
    };
    let (_emulator, mut arm) = loopback_pair(cfg, |mut c| {
        c.force_damping = 1e-6;
        c
    })
    .unwrap();
    arm.wait_for_state(SessionState::MonitoringWait, UP_TO)
        .or_else(|_| arm.wait_for_state(SessionState::MonitoringReady, UP_TO))
        .or_else(|_| arm.wait_for_state(SessionState::CommandingActive, UP_TO))
        .unwrap();
    let s = arm.state().unwrap();
    // The tool points along base +x (θ = π/2): base -z is tool +x.
    let f = s.ee_force;
    assert!((f.norm_n() - 10.0).abs() < 1e-3, "{f:?}");
    assert!((f.x_n - 10.0).abs() < 1e-2, "{f:?}");
}

#[test]
fn commands_are_refused_before_commanding() {
    let robot = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut cfg = FriConfig::new(robot.local_addr().unwrap());
    cfg.bind_addr = SocketAddr::from(([127, 0, 0, 1], 0));
    let mut arm = FriArm::start(cfg).unwrap();
    assert!(arm.state().is_err(), "no message yet");
    assert!(arm.command(PlanarPose::new(0.5, 0.4, 1.0)).is_err());
}

#[test]
fn the_pose_comes_from_the_message_when_the_robot_sends_one() {
    // The robot knows a 0.2 m tool the client's kinematics lack: the reported
    // pose must be the robot's, not the client's own FK.
    let tool = nti_iiwa::TcpOffset::straight(0.2);
    let cfg = EmulatorConfig {
        lbr: nti_iiwa::Lbr::iiwa7().with_tcp(tool),
        version: FriVersion::V2_5,
        ..emu(0.005)
    };
    let (_emulator, mut arm) = loopback_pair(cfg, |mut c| {
        c.lbr = nti_iiwa::Lbr::iiwa7();
        c
    })
    .unwrap();
    let t0 = Instant::now();
    while arm.state().is_err() {
        assert!(t0.elapsed() < UP_TO);
        sleep(Duration::from_millis(2));
    }
    let s = arm.state().unwrap();
    let q = s.joint_positions_rad.unwrap();
    let robot = nti_iiwa::Lbr::iiwa7().with_tcp(tool).fk_planar(&q);
    let own = nti_iiwa::Lbr::iiwa7().fk_planar(&q);
    assert!((s.pose.x_m - robot.x_m).abs() < 1e-9 && (s.pose.z_m - robot.z_m).abs() < 1e-9);
    assert!((s.pose.x_m - own.x_m).abs() > 0.1);
}

#[test]
fn the_robot_ends_the_session_when_the_client_goes_silent() {
    let cfg = EmulatorConfig {
        idle_after_slots: 50,
        ..emu(0.005)
    };
    let (emulator, mut arm) = loopback_pair(cfg, |c| c).unwrap();
    arm.wait_for_state(SessionState::CommandingActive, UP_TO)
        .unwrap();
    arm.shutdown();
    let t0 = Instant::now();
    while emulator.stats().session_state != SessionState::Idle {
        assert!(t0.elapsed() < UP_TO, "{:?}", emulator.stats());
        sleep(Duration::from_millis(5));
    }
    let s = emulator.stats();
    assert!(
        s.replies_missed >= 50 && s.quality == ConnectionQuality::Poor,
        "{s:?}"
    );
}

#[test]
fn a_stopped_arm_refuses_targets_until_restarted() {
    let (_emulator, mut arm) = loopback_pair(emu(0.005), |c| c).unwrap();
    arm.wait_for_state(SessionState::CommandingActive, UP_TO)
        .unwrap();
    let pose = arm.state().unwrap().pose;
    arm.stop().unwrap();
    assert!(matches!(
        arm.command(pose),
        Err(nti_iiwa::IiwaError::Stopped)
    ));
    arm.restart();
    arm.command(pose).unwrap();
}

#[test]
fn fri_1_15_has_no_pose_so_the_client_uses_its_kinematics() {
    // Same tool mismatch as above, but FRI 1.15 sends no Cartesian pose:
    // the reported pose is the client's own FK of the measured joints.
    let tool = nti_iiwa::TcpOffset::straight(0.2);
    let cfg = EmulatorConfig {
        lbr: nti_iiwa::Lbr::iiwa7().with_tcp(tool),
        version: FriVersion::V1_15,
        ..emu(0.005)
    };
    let (_emulator, mut arm) = loopback_pair(cfg, |mut c| {
        c.lbr = nti_iiwa::Lbr::iiwa7();
        c.version = None; // detected: 1.15 from commandedJointPosition
        c
    })
    .unwrap();
    let t0 = Instant::now();
    while arm.state().is_err() {
        assert!(t0.elapsed() < UP_TO);
        sleep(Duration::from_millis(2));
    }
    let s = arm.state().unwrap();
    let q = s.joint_positions_rad.unwrap();
    let own = nti_iiwa::Lbr::iiwa7().fk_planar(&q);
    assert!((s.pose.x_m - own.x_m).abs() < 1e-9 && (s.pose.z_m - own.z_m).abs() < 1e-9);
    let t = arm.telemetry();
    assert_eq!(t.fri_version, Some(FriVersion::V1_15));
    assert_eq!(t.pose_disagreement_max_mm, 0.0);
}
