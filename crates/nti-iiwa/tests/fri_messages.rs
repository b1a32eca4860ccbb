//! Messages, framing and the packet handler, without a network.

use nti_iiwa::fri::messages::*;
use nti_iiwa::fri::{Framing, FriConfig, FriVersion, Handled, PacketHandler, SessionState};
use prost::Message;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::net::SocketAddr;

const Q: [f64; 7] = [0.0, 0.3257, 0.0, -1.9827, 0.0, -0.7375, 0.0];

fn monitoring(seq: u32, state: SessionState, multiplier: u32) -> FriMonitoringMessage {
    FriMonitoringMessage {
        header: MessageHeader {
            message_identifier: MONITOR_MESSAGE_ID,
            sequence_counter: seq,
            reflected_sequence_counter: 0,
        },
        robot_info: None,
        monitor_data: Some(MessageMonitorData {
            measured_joint_position: Some(joint_values(&Q)),
            ..Default::default()
        }),
        connection_info: Some(ConnectionInfo {
            session_state: state as i32,
            quality: ConnectionQuality::Excellent as i32,
            send_period: Some(1),
            receive_multiplier: Some(multiplier),
        }),
        ipo_data: Some(MessageIpoData {
            joint_position: Some(joint_values(&Q)),
            ..Default::default()
        }),
        end_of_message_data: None,
    }
}

fn handler(version: FriVersion) -> PacketHandler {
    let mut cfg = FriConfig::new(SocketAddr::from(([127, 0, 0, 1], 30200)));
    cfg.version = Some(version);
    cfg.guard.cycle_s = 0.001; // the messages here announce 1 ms x 1
    PacketHandler::new(cfg)
}

fn handler_for(framing: Framing) -> PacketHandler {
    handler(match framing {
        Framing::Bare => FriVersion::V2_5,
        Framing::LengthCrc32 => FriVersion::V2_7,
    })
}

#[test]
fn a_monitoring_message_round_trips_through_protobuf() {
    let m = monitoring(7, SessionState::MonitoringReady, 1);
    let back = FriMonitoringMessage::decode(m.encode_to_vec().as_slice()).unwrap();
    assert_eq!(back, m);
    assert_eq!(
        joints7(&back.monitor_data.unwrap().measured_joint_position),
        Some(Q)
    );
}

#[test]
fn header_counters_are_uint32_varints_on_the_wire() {
    // Field 1, wire type 0 (varint): key byte 0x08, then 0x245142 as a
    // varint (0xc2 0xa2 0x91 0x01); counters 1 and 2 take one byte each.
    let h = MessageHeader {
        message_identifier: MONITOR_MESSAGE_ID,
        sequence_counter: 1,
        reflected_sequence_counter: 2,
    };
    let b = h.encode_to_vec();
    assert_eq!(b, [0x08, 0xc2, 0xa2, 0x91, 0x01, 0x10, 0x01, 0x18, 0x02]);
}

#[test]
fn length_crc_framing_round_trips_and_detects_corruption() {
    let payload = monitoring(1, SessionState::Idle, 1).encode_to_vec();
    let mut framed = Vec::new();
    Framing::LengthCrc32.encode_into(&payload, &mut framed);
    assert_eq!(framed.len(), payload.len() + 8);
    assert_eq!(
        Framing::LengthCrc32.decode(&framed).unwrap(),
        payload.as_slice()
    );
    let mut flipped = framed.clone();
    flipped[10] ^= 0x01;
    let e = Framing::LengthCrc32.decode(&flipped).unwrap_err();
    assert!(e.to_string().contains("CRC-32"), "{e}");
    let e = Framing::LengthCrc32
        .decode(&framed[..framed.len() - 1])
        .unwrap_err();
    assert!(e.to_string().contains("announces"), "{e}");
    assert!(Framing::LengthCrc32.decode(&framed[..3]).is_err());
}

#[test]
fn replies_count_up_and_reflect_the_robot_sequence_counter() {
    let mut h = handler(FriVersion::V2_5);
    for (k, seq) in [100u32, 101, 102].into_iter().enumerate() {
        let m = monitoring(seq, SessionState::MonitoringWait, 1).encode_to_vec();
        assert_eq!(h.handle(&m), Handled::Reply);
        let r = FriCommandMessage::decode(h.reply()).unwrap();
        assert_eq!(r.header.message_identifier, COMMAND_MESSAGE_ID);
        assert_eq!(r.header.sequence_counter, k as u32 + 1);
        assert_eq!(r.header.reflected_sequence_counter, seq);
        assert!(r.command_data.is_none(), "no commands while monitoring");
    }
}

#[test]
fn the_receive_multiplier_sets_how_often_the_client_replies() {
    let mut h = handler(FriVersion::V2_5);
    let got: Vec<Handled> = (1..=6)
        .map(|seq| h.handle(&monitoring(seq, SessionState::MonitoringWait, 3).encode_to_vec()))
        .collect();
    use Handled::*;
    assert_eq!(got, [NoReply, NoReply, Reply, NoReply, NoReply, Reply]);
    let r = FriCommandMessage::decode(h.reply()).unwrap();
    assert_eq!(r.header.reflected_sequence_counter, 6);
}

#[test]
fn while_commanding_waits_the_client_echoes_the_interpolator() {
    let mut h = handler(FriVersion::V2_7);
    let mut framed = Vec::new();
    let m = monitoring(1, SessionState::CommandingWait, 1).encode_to_vec();
    Framing::LengthCrc32.encode_into(&m, &mut framed);
    assert_eq!(h.handle(&framed), Handled::Reply);
    let payload = Framing::LengthCrc32.decode(h.reply()).unwrap();
    let r = FriCommandMessage::decode(payload).unwrap();
    let q = joints7(&r.command_data.unwrap().joint_position).unwrap();
    assert_eq!(q, Q);
}

#[test]
fn garbage_and_truncated_packets_are_malformed_never_a_panic() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for framing in [Framing::Bare, Framing::LengthCrc32] {
        let mut h = handler_for(framing);
        for _ in 0..5000 {
            let n = rng.random_range(0..200);
            let junk: Vec<u8> = (0..n).map(|_| rng.random()).collect();
            let r = h.handle(&junk);
            assert!(matches!(r, Handled::Malformed | Handled::WrongId), "{r:?}");
        }
        let mut whole = Vec::new();
        framing.encode_into(
            &monitoring(1, SessionState::CommandingActive, 1).encode_to_vec(),
            &mut whole,
        );
        for cut in 0..whole.len() {
            let r = h.handle(&whole[..cut]);
            // A bare message cut at a field boundary is a valid shorter
            // message; the length + CRC frame rejects every cut.
            if framing == Framing::LengthCrc32 {
                assert_eq!(r, Handled::Malformed, "a {cut}-byte cut was accepted");
            }
        }
    }
}

#[test]
fn a_message_without_seven_finite_joints_is_malformed() {
    let mut h = handler(FriVersion::V2_5);
    let mut m = monitoring(1, SessionState::MonitoringWait, 1);
    m.monitor_data = Some(MessageMonitorData {
        measured_joint_position: Some(JointValues {
            value: vec![0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0],
        }),
        ..Default::default()
    });
    assert_eq!(h.handle(&m.encode_to_vec()), Handled::Malformed);
}

#[test]
fn a_command_message_id_in_a_monitoring_slot_is_a_wrong_id() {
    let mut h = handler(FriVersion::V2_5);
    let mut m = monitoring(1, SessionState::MonitoringWait, 1);
    m.header.message_identifier = COMMAND_MESSAGE_ID;
    assert_eq!(h.handle(&m.encode_to_vec()), Handled::WrongId);
}
