#!/usr/bin/env python3
"""Golden FRI datagrams from an independent codec (Google's protobuf).

The messages of each FRI version are described by the .proto files in
testdata/fri/ (transcribed by hand from the nanopb descriptors of KUKA's FRI
client SDK, public in github.com/lbr-stack/fri). This script compiles them
with protoc (PyPI grpcio-tools) and Google's protobuf runtime (PyPI protobuf)
and, for FRI 1.15, 2.5 and 2.7:

1. writes monitoring datagrams for every session state and command datagrams
   in joint-position mode to testdata/fri/<version>/<name>.bin, framed as the
   version frames them, with the values they carry in expected.json;
2. writes testdata/fri/schema.json: every (message, tag) -> (wire type,
   sub-message) of each version, for nti's private-field test;
3. checks nti's own encodings, testdata/fri/<version>/nti_*.bin (written by
   `NTI_WRITE_GOLDENS=1 cargo test -p nti-iiwa --test fri_goldens`): each must
   decode here to the values in nti_expected.json with no unknown field.

Optionally, `--sdk DIR` (a directory holding fri-1.15/, fri-2.5/, fri-2.7/,
each an unpacked FRI-Client-SDK_Cpp.zip) checks the .proto transcription
against the SDK's FRIMessages.pb.c field by field.

Usage: python scripts/fri_goldens.py [--sdk DIR] [--check-only]
(needs: pip install protobuf grpcio-tools)
"""

import argparse
import importlib.util
import json
import os
import re
import struct
import sys
import tempfile
import zlib

from google.protobuf import descriptor as _d
from google.protobuf.internal import decoder as _dec  # noqa: F401 (protobuf present)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA = os.path.join(ROOT, "testdata", "fri")
VERSIONS = {"1.15": "fri_1_15", "2.5": "fri_2_5", "2.7": "fri_2_7"}
MONITOR_ID = 0x245142
COMMAND_ID = 0x34001
STATES = ["IDLE", "MONITORING_WAIT", "MONITORING_READY", "COMMANDING_WAIT", "COMMANDING_ACTIVE"]
QUALITY = {"IDLE": "POOR", "MONITORING_WAIT": "FAIR", "MONITORING_READY": "GOOD",
           "COMMANDING_WAIT": "EXCELLENT", "COMMANDING_ACTIVE": "EXCELLENT"}


def compile_protos():
    from grpc_tools import protoc

    out = tempfile.mkdtemp(prefix="fri_pb_")
    mods = {}
    for ver, stem in VERSIONS.items():
        rc = protoc.main(["protoc", f"-I{DATA}", f"--python_out={out}", f"{stem}.proto"])
        if rc != 0:
            sys.exit(f"protoc failed on {stem}.proto")
        spec = importlib.util.spec_from_file_location(f"{stem}_pb2", os.path.join(out, f"{stem}_pb2.py"))
        m = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(m)
        mods[ver] = m
    return mods


def frame(ver, payload):
    if ver == "2.7":
        return struct.pack("<I", len(payload)) + payload + struct.pack("<I", zlib.crc32(payload) & 0xFFFFFFFF)
    return payload


def unframe(ver, datagram):
    if ver != "2.7":
        return datagram
    (n,) = struct.unpack("<I", datagram[:4])
    assert n == len(datagram) - 8, "2.7 frame length"
    payload = datagram[4:4 + n]
    (crc,) = struct.unpack("<I", datagram[4 + n:])
    assert crc == zlib.crc32(payload) & 0xFFFFFFFF, "2.7 frame CRC"
    return payload


def joints(seed, scale=1.0):
    # Exactly representable values (multiples of 2^-10) keep JSON exact.
    return [round(scale * (((seed * 37 + i * 11) % 41) - 20) / 16.0 * 1024) / 1024 for i in range(7)]


def monitoring(pb, ver, state, k):
    """One monitoring message in session `state`; returns (message, expected)."""
    m = pb.FRIMonitoringMessage()
    seq = 1000 + 17 * k
    m.header.messageIdentifier = MONITOR_ID
    m.header.sequenceCounter = seq
    m.header.reflectedSequenceCounter = seq - 3
    q = joints(k)
    tau = joints(k + 5, 4.0)
    ext = joints(k + 9, 0.5)
    ipo = [v + 1.0 / 512 for v in q]
    ri = m.robotInfo
    ri.numberOfJoints = 7
    ri.safetyState = pb.NORMAL_OPERATION
    ri.driveState.extend([pb.ACTIVE] * 6 + [pb.TRANSITIONING])
    ri.operationMode = [pb.TEST_MODE_1, pb.TEST_MODE_2, pb.AUTOMATIC_MODE][k % 3]
    ri.controlMode = [pb.POSITION_CONTROLMODE, pb.JOINT_IMPEDANCE_CONTROLMODE,
                      pb.CARTESIAN_IMPEDANCE_CONTROLMODE][k % 3]
    md = m.monitorData
    md.measuredJointPosition.value.extend(q)
    md.measuredTorque.value.extend(tau)
    md.externalTorque.value.extend(ext)
    md.timestamp.sec = 1_700_000_000 + k
    md.timestamp.nanosec = 125_000_000 * k
    pose = None
    if ver == "1.15":
        md.commandedJointPosition.value.extend(ipo)
    else:
        pose = [512.25, -13.5, 431.0, 0.5, 0.5, -0.5, 0.5]  # mm, then w x y z
        md.measuredCartesianPose.name = "tcp"
        md.measuredCartesianPose.element.extend(pose)
    io = md.readIORequest.add()  # a field nti does not read: must be skipped
    io.name = "Out1"
    io.type = pb.BOOLEAN
    io.direction = pb.OUTPUT
    io.digitalValue = 1
    ci = m.connectionInfo
    ci.sessionState = getattr(pb, state)
    ci.quality = getattr(pb, QUALITY[state])
    ci.sendPeriod = 1
    ci.receiveMultiplier = 1
    ip = m.ipoData
    ip.jointPosition.value.extend(ipo)
    position_mode = pb.POSITION if ver == "1.15" else pb.JOINT_POSITION
    ip.clientCommandMode = position_mode if state.startswith("COMMANDING") else pb.NO_COMMAND_MODE
    ip.overlayType = pb.JOINT
    ip.trackingPerformance = 0.875
    if ver != "2.7":
        m.endOfMessageData.messageLength = 0  # nti ignores it, as the SDK does
    expected = {
        "message_identifier": MONITOR_ID,
        "sequence_counter": seq,
        "reflected_sequence_counter": seq - 3,
        "number_of_joints": 7,
        "safety_state": 0,
        "drive_state": [2] * 6 + [1],
        "operation_mode": ri.operationMode,
        "control_mode": ri.controlMode,
        "measured_joint_position": q,
        "measured_torque": tau,
        "external_torque": ext,
        "commanded_joint_position": ipo if ver == "1.15" else None,
        "measured_cartesian_pose": pose,
        "timestamp": [md.timestamp.sec, md.timestamp.nanosec],
        "session_state": STATES.index(state),
        "quality": ci.quality,
        "send_period": 1,
        "receive_multiplier": 1,
        "ipo_joint_position": ipo,
        "client_command_mode": ip.clientCommandMode,
        "overlay_type": 1,
        "tracking_performance": 0.875,
    }
    return m, expected


def command(pb, seq, reflected, q):
    c = pb.FRICommandMessage()
    c.header.messageIdentifier = COMMAND_ID
    c.header.sequenceCounter = seq
    c.header.reflectedSequenceCounter = reflected
    if q is not None:
        c.commandData.jointPosition.value.extend(q)
    return c


def command_values(c):
    return {
        "message_identifier": c.header.messageIdentifier,
        "sequence_counter": c.header.sequenceCounter,
        "reflected_sequence_counter": c.header.reflectedSequenceCounter,
        "joint_position": list(c.commandData.jointPosition.value) if c.HasField("commandData") else None,
    }


def no_unknown_fields(msg, path="message"):
    from google.protobuf import unknown_fields

    unknown = unknown_fields.UnknownFieldSet(msg)
    if len(unknown):
        tags = [unknown[i].field_number for i in range(len(unknown))]
        raise AssertionError(f"{path} carries fields not in the published descriptors: tags {tags}")
    for fd, value in msg.ListFields():
        if fd.type == _d.FieldDescriptor.TYPE_MESSAGE:
            items = value if fd.is_repeated else [value]
            for v in items:
                no_unknown_fields(v, f"{path}.{fd.name}")


def schema(pb):
    wire = {
        _d.FieldDescriptor.TYPE_DOUBLE: 1, _d.FieldDescriptor.TYPE_UINT32: 0,
        _d.FieldDescriptor.TYPE_UINT64: 0, _d.FieldDescriptor.TYPE_INT32: 0,
        _d.FieldDescriptor.TYPE_ENUM: 0, _d.FieldDescriptor.TYPE_STRING: 2,
        _d.FieldDescriptor.TYPE_MESSAGE: 2,
    }
    out = {}
    for name, md in pb.DESCRIPTOR.message_types_by_name.items():
        fields = {}
        for f in md.fields:
            w = wire[f.type]
            packable = f.is_repeated and f.type != _d.FieldDescriptor.TYPE_MESSAGE \
                and f.type != _d.FieldDescriptor.TYPE_STRING
            fields[str(f.number)] = {
                "name": f.name,
                # Wire types a conforming encoder may use: a repeated scalar
                # may be packed (2) or not.
                "wire_types": sorted({w, 2}) if packable else [w],
                "message": f.message_type.name if f.message_type else None,
            }
        out[name] = fields
    return out


PB_TYPES = {"DOUBLE": "TYPE_DOUBLE", "UINT32": "TYPE_UINT32", "UINT64": "TYPE_UINT64", "INT32": "TYPE_INT32",
            "ENUM": "TYPE_ENUM", "STRING": "TYPE_STRING", "MESSAGE": "TYPE_MESSAGE"}
def label_of(f):
    if f.is_repeated:
        return "REPEATED"
    return "REQUIRED" if f.is_required else "OPTIONAL"


def check_against_sdk(mods, sdk):
    """Every PB_FIELD2 of the SDK's FRIMessages.pb.c against the .proto."""
    pat = re.compile(r"PB_FIELD2\(\s*(\d+),\s*(\w+)\s*,\s*(\w+)\s*,\s*(\w+)\s*,\s*\w+\s*,\s*(\w+)\s*,\s*(\w+)\s*,")
    for ver, pb in mods.items():
        path = os.path.join(sdk, f"fri-{ver}", "src", "protobuf_gen", "FRIMessages.pb.c")
        seen = {}
        for line in open(path):
            m = pat.search(line)
            if not m:
                continue
            tag, typ, label, _alloc, msg, field = m.groups()
            seen.setdefault(msg, {})[int(tag)] = (field, typ, label)
        for msg, fields in seen.items():
            md = pb.DESCRIPTOR.message_types_by_name[msg]
            ours = {f.number: f for f in md.fields}
            assert set(ours) == set(fields), f"{ver} {msg}: tags {sorted(ours)} vs SDK {sorted(fields)}"
            for tag, (field, typ, label) in fields.items():
                f = ours[tag]
                assert f.name == field, f"{ver} {msg}.{tag}: {f.name} vs {field}"
                assert f.type == getattr(_d.FieldDescriptor, PB_TYPES[typ]), f"{ver} {msg}.{field} type"
                assert label_of(f) == label, f"{ver} {msg}.{field} label"
        assert set(seen) == set(pb.DESCRIPTOR.message_types_by_name), f"{ver}: message set differs"
        print(f"FRI {ver}: {sum(len(v) for v in seen.values())} fields of {len(seen)} messages match the SDK")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sdk", help="directory with fri-1.15/, fri-2.5/, fri-2.7/ (unpacked SDK zips)")
    ap.add_argument("--check-only", action="store_true", help="only check nti's encodings")
    args = ap.parse_args()
    mods = compile_protos()
    if args.sdk:
        check_against_sdk(mods, args.sdk)
    if not args.check_only:
        sch = {}
        for ver, pb in mods.items():
            d = os.path.join(DATA, ver)
            os.makedirs(d, exist_ok=True)
            expected = {}
            for k, state in enumerate(STATES):
                m, exp = monitoring(pb, ver, state, k)
                name = f"monitoring_{state.lower()}"
                open(os.path.join(d, name + ".bin"), "wb").write(frame(ver, m.SerializeToString()))
                expected[name] = exp
            # Joint-position commands: the reply to each commanding golden
            # (the client's first reply, its counter 1) and a mid-stream one.
            for k, state in ((3, "COMMANDING_WAIT"), (4, "COMMANDING_ACTIVE")):
                _, exp = monitoring(pb, ver, state, k)
                c = command(pb, 1, exp["sequence_counter"], exp["ipo_joint_position"])
                name = f"command_reply_to_{state.lower()}"
                open(os.path.join(d, name + ".bin"), "wb").write(frame(ver, c.SerializeToString()))
                expected[name] = command_values(c)
            c = command(pb, 4_000_000_000, 123_456, joints(11))
            open(os.path.join(d, "command_joint_position.bin"), "wb").write(frame(ver, c.SerializeToString()))
            expected["command_joint_position"] = command_values(c)
            c = command(pb, 7, 6, None)
            open(os.path.join(d, "command_monitoring.bin"), "wb").write(frame(ver, c.SerializeToString()))
            expected["command_monitoring"] = command_values(c)
            json.dump(expected, open(os.path.join(d, "expected.json"), "w"), indent=1, sort_keys=True)
            sch[ver] = schema(pb)
            print(f"FRI {ver}: {len(expected)} goldens in {os.path.relpath(d, ROOT)}")
        json.dump(sch, open(os.path.join(DATA, "schema.json"), "w"), indent=1, sort_keys=True)
    # nti's encodings, decoded by Google's protobuf.
    checked = 0
    for ver, pb in mods.items():
        d = os.path.join(DATA, ver)
        path = os.path.join(d, "nti_expected.json")
        if not os.path.exists(path):
            print(f"FRI {ver}: no nti encodings yet (run the Rust test with NTI_WRITE_GOLDENS=1)")
            continue
        for name, exp in json.load(open(path)).items():
            raw = open(os.path.join(d, name + ".bin"), "rb").read()
            kind = pb.FRICommandMessage if exp["kind"] == "command" else pb.FRIMonitoringMessage
            msg = kind()
            msg.ParseFromString(unframe(ver, raw))
            no_unknown_fields(msg, f"{ver}/{name}")
            if exp["kind"] == "command":
                got = command_values(msg)
                for key in ("message_identifier", "sequence_counter", "reflected_sequence_counter", "joint_position"):
                    assert got[key] == exp[key], f"{ver}/{name}: {key} {got[key]} != {exp[key]}"
                ref = command(pb, exp["sequence_counter"], exp["reflected_sequence_counter"], exp["joint_position"])
                assert frame(ver, ref.SerializeToString()) == raw, f"{ver}/{name}: bytes differ from protobuf's"
            else:
                assert msg.header.messageIdentifier == MONITOR_ID
                assert msg.connectionInfo.sessionState == exp["session_state"], f"{ver}/{name}: state"
                assert list(msg.monitorData.measuredJointPosition.value) == exp["measured_joint_position"]
                # Unknown fields were ruled out above, so a field this
                # version does not declare cannot be there.
                has_cmd = ver == "1.15" and msg.monitorData.HasField("commandedJointPosition")
                has_pose = ver != "1.15" and msg.monitorData.HasField("measuredCartesianPose")
                assert has_cmd == (ver == "1.15"), f"{ver}/{name}: commandedJointPosition presence"
                assert has_pose == (ver != "1.15"), f"{ver}/{name}: measuredCartesianPose presence"
                if has_pose:
                    assert list(msg.monitorData.measuredCartesianPose.element) == exp["measured_cartesian_pose"]
            checked += 1
    print(f"{checked} nti encodings decode with Google's protobuf to the expected values, no unknown fields")


if __name__ == "__main__":
    main()
