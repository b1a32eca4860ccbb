//! Per-packet handling time of the FRI client: decode a monitoring message,
//! update the state, step the command guard (planar IK and limits) and
//! encode the reply — everything the real-time thread does between receipt
//! and send, without the socket.

use criterion::{criterion_group, criterion_main, Criterion};
use nti_iiwa::fri::messages::*;
use nti_iiwa::fri::{Framing, FriConfig, Handled, PacketHandler, SessionState};
use prost::Message;
use std::hint::black_box;
use std::net::SocketAddr;

const Q: [f64; 7] = [0.0, 0.3257, 0.0, -1.9827, 0.0, -0.7375, 0.0];

fn datagram(seq: u32, state: SessionState, framing: Framing) -> Vec<u8> {
    let m = FriMonitoringMessage {
        header: MessageHeader {
            message_identifier: MONITOR_MESSAGE_ID,
            sequence_counter: seq,
            reflected_sequence_counter: seq,
        },
        robot_info: Some(RobotInfo {
            number_of_joints: Some(7),
            safety_state: Some(0),
            operation_mode: Some(2),
            client_command_mode: Some(1),
        }),
        monitor_data: Some(MessageMonitorData {
            measured_joint_position: Some(joint_values(&Q)),
            measured_torque: Some(joint_values(&[0.1; 7])),
            commanded_joint_position: Some(joint_values(&Q)),
            commanded_torque: None,
            external_torque: Some(joint_values(&[0.1; 7])),
            timestamp: Some(TimeStamp { sec: 1, nanosec: 0 }),
            measured_cartesian_pose: None,
        }),
        connection_info: Some(ConnectionInfo {
            session_state: state as i32,
            quality: ConnectionQuality::Excellent as i32,
            send_period: Some(1),
            receive_multiplier: Some(1),
        }),
        ipo_data: Some(MessageIpoData {
            joint_position: Some(joint_values(&Q)),
            tracking_performance: Some(1.0),
        }),
        end_of_message_data: None,
    };
    let mut out = Vec::new();
    framing.encode_into(&m.encode_to_vec(), &mut out);
    out
}

fn bench(c: &mut Criterion) {
    for (name, state, framing) in [
        (
            "monitoring_bare",
            SessionState::MonitoringReady,
            Framing::Bare,
        ),
        (
            "commanding_bare",
            SessionState::CommandingActive,
            Framing::Bare,
        ),
        (
            "commanding_crc",
            SessionState::CommandingActive,
            Framing::LengthCrc32,
        ),
    ] {
        let mut cfg = FriConfig::new(SocketAddr::from(([127, 0, 0, 1], 30200)));
        cfg.framing = framing;
        let mut h = PacketHandler::new(cfg);
        let packets: Vec<Vec<u8>> = (1..=1000).map(|s| datagram(s, state, framing)).collect();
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
