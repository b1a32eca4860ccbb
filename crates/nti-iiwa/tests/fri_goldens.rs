//! nti's FRI messages against golden datagrams made by Google's protobuf
//! from `.proto` files transcribed from the FRI SDKs' published descriptors
//! (`scripts/fri_goldens.py`, data in `testdata/fri/`).
//!
//! `NTI_WRITE_GOLDENS=1 cargo test -p nti-iiwa --test fri_goldens` rewrites
//! nti's own encodings (`nti_*.bin`); the script then decodes them with
//! protobuf and checks their values.

use nti_iiwa::fri::messages::*;
use nti_iiwa::fri::{
    Emulator, EmulatorConfig, FriConfig, FriVersion, Handled, PacketHandler, SessionState,
};
use prost::Message;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::time::{Duration, Instant};

const STATES: [&str; 5] = [
    "idle",
    "monitoring_wait",
    "monitoring_ready",
    "commanding_wait",
    "commanding_active",
];

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../testdata/fri")
}

fn vdir(v: FriVersion) -> PathBuf {
    dir().join(v.as_str())
}

fn golden(v: FriVersion, name: &str) -> Vec<u8> {
    let p = vdir(v).join(format!("{name}.bin"));
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn expected(v: FriVersion) -> Value {
    let p = vdir(v).join("expected.json");
    serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap()
}

fn monitoring(v: FriVersion, state: &str) -> FriMonitoringMessage {
    let raw = golden(v, &format!("monitoring_{state}"));
    let payload = v.framing().decode(&raw).unwrap();
    FriMonitoringMessage::decode(payload)
        .unwrap_or_else(|e| panic!("FRI {v} {state}: nti cannot decode protobuf's bytes: {e}"))
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn handler(v: Option<FriVersion>) -> PacketHandler {
    let mut cfg = FriConfig::new(SocketAddr::from(([127, 0, 0, 1], 30200)));
    cfg.version = v;
    cfg.guard.cycle_s = 0.001; // the goldens announce 1 ms x 1
    PacketHandler::new(cfg)
}

#[test]
fn every_monitoring_golden_decodes_to_protobufs_values() {
    for v in FriVersion::ALL {
        let exp = expected(v);
        for state in STATES {
            let e = &exp[format!("monitoring_{state}")];
            let m = monitoring(v, state);
            let ctx = format!("FRI {v} {state}");
            assert_eq!(m.header.message_identifier as u64, e["message_identifier"]);
            assert_eq!(m.header.sequence_counter as u64, e["sequence_counter"]);
            assert_eq!(
                m.header.reflected_sequence_counter as u64,
                e["reflected_sequence_counter"]
            );
            let ri = m.robot_info.as_ref().unwrap();
            assert_eq!(
                ri.number_of_joints.map(i64::from),
                e["number_of_joints"].as_i64()
            );
            assert_eq!(ri.safety_state.map(i64::from), e["safety_state"].as_i64());
            assert_eq!(json!(ri.drive_state), e["drive_state"], "{ctx}");
            assert_eq!(
                ri.operation_mode.map(i64::from),
                e["operation_mode"].as_i64(),
                "{ctx}"
            );
            assert_eq!(
                ri.control_mode.map(i64::from),
                e["control_mode"].as_i64(),
                "{ctx}"
            );
            let md = m.monitor_data.as_ref().unwrap();
            let vals = |j: &Option<JointValues>| j.as_ref().map(|j| j.value.clone());
            assert_eq!(
                vals(&md.measured_joint_position),
                Some(floats(&e["measured_joint_position"]))
            );
            assert_eq!(
                vals(&md.measured_torque),
                Some(floats(&e["measured_torque"]))
            );
            assert_eq!(
                vals(&md.external_torque),
                Some(floats(&e["external_torque"]))
            );
            match &e["commanded_joint_position"] {
                Value::Null => assert!(md.commanded_joint_position.is_none(), "{ctx}"),
                q => assert_eq!(vals(&md.commanded_joint_position), Some(floats(q)), "{ctx}"),
            }
            match &e["measured_cartesian_pose"] {
                Value::Null => assert!(md.measured_cartesian_pose.is_none(), "{ctx}"),
                p => {
                    let got = md.measured_cartesian_pose.as_ref().unwrap();
                    assert_eq!(got.element, floats(p), "{ctx}");
                    assert_eq!(got.name, "tcp");
                }
            }
            let ts = md.timestamp.as_ref().unwrap();
            assert_eq!(json!([ts.sec, ts.nanosec]), e["timestamp"]);
            let ci = m.connection_info.as_ref().unwrap();
            assert_eq!(
                ci.session_state as i64,
                e["session_state"].as_i64().unwrap()
            );
            assert_eq!(ci.quality as i64, e["quality"].as_i64().unwrap());
            assert_eq!(ci.send_period.map(i64::from), e["send_period"].as_i64());
            assert_eq!(
                ci.receive_multiplier.map(i64::from),
                e["receive_multiplier"].as_i64()
            );
            let ipo = m.ipo_data.as_ref().unwrap();
            assert_eq!(
                vals(&ipo.joint_position),
                Some(floats(&e["ipo_joint_position"]))
            );
            assert_eq!(
                ipo.client_command_mode.map(i64::from),
                e["client_command_mode"].as_i64(),
                "{ctx}"
            );
            assert_eq!(
                ipo.overlay_type.map(i64::from),
                e["overlay_type"].as_i64(),
                "{ctx}"
            );
            assert_eq!(
                ipo.tracking_performance,
                e["tracking_performance"].as_f64(),
                "{ctx}"
            );
        }
    }
}

// ---- one test per mismatch of the old hand-written layout ----

#[test]
fn message_header_counters_are_uint32_varints() {
    // Old layout: fixed32. protobuf's bytes must decode and re-encode to the
    // same bytes, which a fixed32 header cannot do.
    for v in FriVersion::ALL {
        let raw = golden(v, "command_joint_position");
        let payload = v.framing().decode(&raw).unwrap();
        // Byte 2 onwards is the header: key 0x08 = field 1, wire type 0.
        assert_eq!(payload[0], 0x0a, "header is field 1, length-delimited");
        assert_eq!(payload[2], 0x08, "messageIdentifier must be a varint");
        let m = FriCommandMessage::decode(payload).unwrap();
        assert_eq!(m.header.sequence_counter, 4_000_000_000);
        assert_eq!(m.header.reflected_sequence_counter, 123_456);
        assert_eq!(m.encode_to_vec(), payload);
    }
}

#[test]
fn robot_info_operation_mode_is_tag_6_and_control_mode_tag_7() {
    for v in FriVersion::ALL {
        let exp = expected(v);
        for state in STATES {
            let ri = monitoring(v, state).robot_info.unwrap();
            let e = &exp[format!("monitoring_{state}")];
            assert_eq!(
                ri.operation_mode,
                Some(e["operation_mode"].as_i64().unwrap() as i32)
            );
            assert_eq!(
                ri.control_mode,
                Some(e["control_mode"].as_i64().unwrap() as i32)
            );
        }
    }
    // And a hand-made check of the keys: field 6 varint = 0x30, 7 = 0x38.
    let ri = RobotInfo {
        operation_mode: Some(OperationMode::Automatic as i32),
        control_mode: Some(ControlMode::JointImpedance as i32),
        ..Default::default()
    };
    assert_eq!(ri.encode_to_vec(), [0x30, 0x02, 0x38, 0x02]);
}

#[test]
fn ipo_data_command_mode_is_10_overlay_11_tracking_12() {
    for v in FriVersion::ALL {
        let ipo = monitoring(v, "commanding_active").ipo_data.unwrap();
        assert_eq!(
            ipo.client_command_mode,
            Some(ClientCommandMode::JointPosition as i32)
        );
        assert_eq!(ipo.overlay_type, Some(OverlayType::Joint as i32));
        assert_eq!(ipo.tracking_performance, Some(0.875));
    }
    let ipo = MessageIpoData {
        client_command_mode: Some(1),
        overlay_type: Some(2),
        tracking_performance: Some(0.5),
        ..Default::default()
    };
    let b = ipo.encode_to_vec();
    assert_eq!(&b[..4], &[0x50, 0x01, 0x58, 0x02]);
    assert_eq!(b[4], 0x61, "field 12, fixed64");
}

#[test]
fn fri_2_pose_is_measured_cartesian_pose_tag_9_in_millimetres() {
    for v in [FriVersion::V2_5, FriVersion::V2_7] {
        let raw = golden(v, "monitoring_monitoring_ready");
        let mut h = handler(Some(v));
        assert_eq!(h.handle(&raw), Handled::Reply);
        let md = monitoring(v, "monitoring_ready").monitor_data.unwrap();
        let p = md.measured_cartesian_pose.unwrap();
        assert_eq!(p.element, [512.25, -13.5, 431.0, 0.5, 0.5, -0.5, 0.5]);
    }
    // The 1.15 goldens carry commandedJointPosition (tag 3) and no pose.
    let md = monitoring(FriVersion::V1_15, "monitoring_ready")
        .monitor_data
        .unwrap();
    assert!(md.measured_cartesian_pose.is_none() && md.commanded_joint_position.is_some());
}

#[test]
fn framing_follows_the_version_plain_for_1_15_and_2_5_length_crc_for_2_7() {
    for v in FriVersion::ALL {
        let raw = golden(v, "command_joint_position");
        let e = &expected(v)["command_joint_position"];
        let msg = FriCommandMessage {
            header: MessageHeader {
                message_identifier: COMMAND_MESSAGE_ID,
                sequence_counter: e["sequence_counter"].as_u64().unwrap() as u32,
                reflected_sequence_counter: e["reflected_sequence_counter"].as_u64().unwrap()
                    as u32,
            },
            command_data: Some(MessageCommandData {
                joint_position: Some(JointValues {
                    value: floats(&e["joint_position"]),
                }),
                ..Default::default()
            }),
            end_of_message_data: None,
        };
        let mut framed = Vec::new();
        v.framing().encode_into(&msg.encode_to_vec(), &mut framed);
        assert_eq!(framed, raw, "FRI {v}: nti's bytes differ from protobuf's");
        assert_eq!(FriVersion::detect(&golden(v, "monitoring_idle")), Some(v));
    }
}

#[test]
fn the_client_answers_every_golden_with_protobufs_bytes() {
    for v in FriVersion::ALL {
        for auto in [false, true] {
            for state in STATES {
                let mut h = handler((!auto).then_some(v));
                let raw = golden(v, &format!("monitoring_{state}"));
                assert_eq!(h.handle(&raw), Handled::Reply, "FRI {v} {state}");
                assert_eq!(h.version(), Some(v));
                assert!(h.fault().is_none(), "{v} {state}: {:?}", h.fault());
                let t = h.telemetry();
                assert_eq!(t.monitoring_received, 1);
                if state.starts_with("commanding") {
                    let want = golden(v, &format!("command_reply_to_{state}"));
                    assert_eq!(h.reply(), want, "FRI {v} {state}: reply bytes");
                } else {
                    let payload = v.framing().decode(h.reply()).unwrap();
                    let r = FriCommandMessage::decode(payload).unwrap();
                    assert!(r.command_data.is_none(), "no command data while monitoring");
                }
            }
        }
    }
}

// ---- the emulator and the client speak only the published fields ----

type Schema = BTreeMap<String, BTreeMap<String, Value>>;

fn schema(v: FriVersion) -> Schema {
    let s: Value =
        serde_json::from_str(&std::fs::read_to_string(dir().join("schema.json")).unwrap()).unwrap();
    serde_json::from_value(s[v.as_str()].clone()).unwrap()
}

fn varint(b: &[u8], i: &mut usize) -> Result<u64, String> {
    let mut x = 0u64;
    for k in 0..10 {
        let byte = *b.get(*i).ok_or("truncated varint")?;
        *i += 1;
        x |= ((byte & 0x7f) as u64) << (7 * k);
        if byte & 0x80 == 0 {
            return Ok(x);
        }
    }
    Err("varint too long".into())
}

/// Walks protobuf bytes of `msg` and fails on any field the version's
/// published descriptors do not declare, or declare with another wire type.
fn check_fields(s: &Schema, msg: &str, b: &[u8], path: &str) -> Result<(), String> {
    let fields = s.get(msg).ok_or(format!("{path}: unknown message {msg}"))?;
    let mut i = 0;
    while i < b.len() {
        let key = varint(b, &mut i)?;
        let (tag, wt) = (key >> 3, key & 7);
        let f = fields
            .get(&tag.to_string())
            .ok_or(format!("{path}: field {tag} is not in the published {msg}"))?;
        let allowed: Vec<u64> = f["wire_types"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_u64().unwrap())
            .collect();
        if !allowed.contains(&wt) {
            return Err(format!(
                "{path}.{}: wire type {wt}, published {allowed:?}",
                f["name"]
            ));
        }
        match wt {
            0 => {
                varint(b, &mut i)?;
            }
            1 => i += 8,
            5 => i += 4,
            2 => {
                let n = varint(b, &mut i)? as usize;
                let body = b.get(i..i + n).ok_or("truncated field")?;
                if let Some(sub) = f["message"].as_str() {
                    check_fields(s, sub, body, &format!("{path}.{}", f["name"]))?;
                }
                i += n;
            }
            _ => return Err(format!("{path}: wire type {wt}")),
        }
    }
    if i != b.len() {
        return Err(format!("{path}: trailing bytes"));
    }
    Ok(())
}

#[test]
fn the_field_checker_catches_a_private_tag() {
    // The nti-only tag 100 of the old layout would be caught.
    let s = schema(FriVersion::V2_5);
    let mut md = MessageMonitorData::default().encode_to_vec();
    md.extend_from_slice(&[0xa2, 0x06, 0x00]); // field 100, length 0
    let e = check_fields(&s, "MessageMonitorData", &md, "m").unwrap_err();
    assert!(e.contains("field 100"), "{e}");
    // And so would FRI 1.15's commandedJointPosition in a 2.5 message.
    let md = MessageMonitorData {
        commanded_joint_position: Some(joint_values(&[0.0; 7])),
        ..Default::default()
    }
    .encode_to_vec();
    assert!(check_fields(&s, "MessageMonitorData", &md, "m").is_err());
    assert!(check_fields(&schema(FriVersion::V1_15), "MessageMonitorData", &md, "m").is_ok());
}

/// A monitoring datagram and the session state it carried.
type Seen = (SessionState, Vec<u8>);

/// Runs the emulator against a bare socket driven by a [`PacketHandler`]
/// until commanding is active; returns (monitoring datagrams, replies).
fn converse(v: FriVersion) -> (Vec<Seen>, Vec<Vec<u8>>) {
    let client = UdpSocket::bind("127.0.0.1:0").unwrap();
    client
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let robot = UdpSocket::bind("127.0.0.1:0").unwrap();
    let robot_addr = robot.local_addr().unwrap();
    let cfg = EmulatorConfig {
        period_s: 0.002,
        version: v,
        ready_slots: 3,
        ..EmulatorConfig::default()
    };
    let _emu = Emulator::start(robot, client.local_addr().unwrap(), cfg).unwrap();
    let mut fcfg = FriConfig::new(robot_addr);
    fcfg.version = Some(v);
    fcfg.guard.cycle_s = 0.002;
    let mut h = PacketHandler::new(fcfg);
    let (mut seen, mut replies) = (Vec::new(), Vec::new());
    let mut buf = [0u8; 4096];
    let t0 = Instant::now();
    let mut active = 0;
    while active < 20 {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "FRI {v}: never commanding"
        );
        let Ok((n, _)) = client.recv_from(&mut buf) else {
            continue;
        };
        let d = buf[..n].to_vec();
        if h.handle(&d) == Handled::Reply {
            client.send_to(h.reply(), robot_addr).unwrap();
            replies.push(h.reply().to_vec());
        }
        let state = h.telemetry().session_state.unwrap_or(SessionState::Idle);
        if state == SessionState::CommandingActive {
            active += 1;
            if active == 10 {
                h.set_target(nti_core::PlanarPose::new(
                    0.551,
                    0.45,
                    std::f64::consts::FRAC_PI_2,
                ));
            }
        }
        seen.push((state, d));
    }
    assert!(h.fault().is_none(), "{:?}", h.fault());
    (seen, replies)
}

#[test]
fn emulator_and_client_share_no_private_field() {
    let write = std::env::var_os("NTI_WRITE_GOLDENS").is_some();
    for v in FriVersion::ALL {
        let s = schema(v);
        let (seen, replies) = converse(v);
        let mut per_state = BTreeMap::new();
        for (state, d) in &seen {
            let payload = v.framing().decode(d).unwrap();
            check_fields(&s, "FRIMonitoringMessage", payload, "monitoring")
                .unwrap_or_else(|e| panic!("FRI {v} emulator, {state:?}: {e}"));
            per_state.entry(*state).or_insert_with(|| d.clone());
        }
        assert!(
            per_state.len() >= 4,
            "FRI {v}: states {:?}",
            per_state.keys()
        );
        for r in &replies {
            let payload = v.framing().decode(r).unwrap();
            check_fields(&s, "FRICommandMessage", payload, "command")
                .unwrap_or_else(|e| panic!("FRI {v} client: {e}"));
        }
        if write {
            let mut exp = serde_json::Map::new();
            for (state, d) in &per_state {
                let name = format!("nti_emulator_{state:?}").to_lowercase();
                std::fs::write(vdir(v).join(format!("{name}.bin")), d).unwrap();
                let m = FriMonitoringMessage::decode(v.framing().decode(d).unwrap()).unwrap();
                let md = m.monitor_data.unwrap();
                exp.insert(
                    name,
                    json!({
                        "kind": "monitoring",
                        "session_state": *state as i32,
                        "measured_joint_position": md.measured_joint_position.unwrap().value,
                        "measured_cartesian_pose": md.measured_cartesian_pose.map(|p| p.element),
                    }),
                );
            }
            for (name, e) in nti_replies(v) {
                exp.insert(name, e);
            }
            std::fs::write(
                vdir(v).join("nti_expected.json"),
                serde_json::to_string_pretty(&exp).unwrap(),
            )
            .unwrap();
        }
    }
}

/// nti's replies to the commanding goldens and a joint command, written as
/// `nti_*.bin`; also compared with the committed ones.
fn nti_replies(v: FriVersion) -> Vec<(String, Value)> {
    let mut out = Vec::new();
    for state in ["commanding_wait", "commanding_active"] {
        let mut h = handler(Some(v));
        assert_eq!(
            h.handle(&golden(v, &format!("monitoring_{state}"))),
            Handled::Reply
        );
        let name = format!("nti_reply_to_{state}");
        std::fs::write(vdir(v).join(format!("{name}.bin")), h.reply()).unwrap();
        let r = FriCommandMessage::decode(v.framing().decode(h.reply()).unwrap()).unwrap();
        out.push((
            name,
            json!({
                "kind": "command",
                "message_identifier": r.header.message_identifier,
                "sequence_counter": r.header.sequence_counter,
                "reflected_sequence_counter": r.header.reflected_sequence_counter,
                "joint_position": r.command_data.and_then(|c| c.joint_position).map(|j| j.value),
            }),
        ));
    }
    out
}

#[test]
fn nti_replies_match_the_committed_nti_goldens() {
    for v in FriVersion::ALL {
        for state in ["commanding_wait", "commanding_active"] {
            let mut h = handler(Some(v));
            assert_eq!(
                h.handle(&golden(v, &format!("monitoring_{state}"))),
                Handled::Reply
            );
            let committed = golden(v, &format!("nti_reply_to_{state}"));
            assert_eq!(h.reply(), committed, "FRI {v} {state}");
        }
    }
}
