//! Per-packet handling time of the FRI client: decode a monitoring message,
//! update the state, step the command guard (planar IK and limits) and
//! encode the reply — everything the real-time thread does between receipt
//! and send, without the socket.

use criterion::{criterion_group, criterion_main, Criterion};
use nti_iiwa::fri::messages::*;
use nti_iiwa::fri::{FriConfig, FriVersion, Handled, PacketHandler, SessionState};
use prost::Message;
use std::hint::black_box;
use std::net::SocketAddr;

const Q: [f64; 7] = [0.0, 0.3257, 0.0, -1.9827, 0.0, -0.7375, 0.0];

fn datagram(seq: u32, state: SessionState, version: FriVersion) -> Vec<u8> {
    let m = FriMonitoringMessage {
        header: MessageHeader {
            message_identifier: MONITOR_MESSAGE_ID,
            sequence_counter: seq,
            reflected_sequence_counter: seq,
        },
        robot_info: Some(RobotInfo {
            number_of_joints: Some(7),
            safety_state: Some(0),
            drive_state: vec![2; 7],
            operation_mode: Some(2),
            control_mode: Some(0),
        }),
        monitor_data: Some(MessageMonitorData {
            measured_joint_position: Some(joint_values(&Q)),
            measured_torque: Some(joint_values(&[0.1; 7])),
            commanded_joint_position: version
                .has_commanded_joint_position()
                .then(|| joint_values(&Q)),
            commanded_torque: None,
            external_torque: Some(joint_values(&[0.1; 7])),
            measured_cartesian_pose: version.has_measured_cartesian_pose().then(|| {
                quaternion_transformation(
                    "tcp",
                    [0.55, 0.0, 0.45],
                    [
                        std::f64::consts::FRAC_1_SQRT_2,
                        0.0,
                        std::f64::consts::FRAC_1_SQRT_2,
                        0.0,
                    ],
                )
            }),
            timestamp: Some(TimeStamp { sec: 1, nanosec: 0 }),
        }),
        connection_info: Some(ConnectionInfo {
            session_state: state as i32,
            quality: ConnectionQuality::Excellent as i32,
            send_period: Some(1),
            receive_multiplier: Some(1),
        }),
        ipo_data: Some(MessageIpoData {
            joint_position: Some(joint_values(&Q)),
            cartesian_pose: None,
            client_command_mode: Some(ClientCommandMode::JointPosition as i32),
            overlay_type: Some(OverlayType::Joint as i32),
            tracking_performance: Some(1.0),
        }),
        end_of_message_data: None,
    };
    let mut out = Vec::new();
    version.framing().encode_into(&m.encode_to_vec(), &mut out);
    out
}

fn bench(c: &mut Criterion) {
    for (name, state, version) in [
        (
            "monitoring_2.5",
            SessionState::MonitoringReady,
            FriVersion::V2_5,
        ),
        (
            "commanding_1.15",
            SessionState::CommandingActive,
            FriVersion::V1_15,
        ),
        (
            "commanding_2.5",
            SessionState::CommandingActive,
            FriVersion::V2_5,
        ),
        (
            "commanding_2.7",
            SessionState::CommandingActive,
            FriVersion::V2_7,
        ),
    ] {
        let mut cfg = FriConfig::new(SocketAddr::from(([127, 0, 0, 1], 30200)));
        cfg.version = Some(version);
        cfg.guard.cycle_s = 0.001;
        let mut h = PacketHandler::new(cfg);
        let packets: Vec<Vec<u8>> = (1..=1000).map(|s| datagram(s, state, version)).collect();
        // Enter the state once so that the guard exists.
        assert_eq!(h.handle(&packets[0]), Handled::Reply);
        let mut i = 0;
        c.bench_function(&format!("fri_handle_packet/{name}"), |b| {
            b.iter(|| {
                i = (i + 1) % packets.len();
                black_box(h.handle(black_box(&packets[i])))
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
