#!/usr/bin/env python3
"""Forward kinematics and Jacobian goldens of the LBR iiwa 7 R800 and 14 R820
from lbr-stack's robot descriptions (an FK independent of nti's).

Input: the `iiwa7_description.xacro` and `iiwa14_description.xacro` files of
the public lbr-stack/lbr_fri_ros2_stack repository (folder
lbr_description/urdf/<model>/). The script reads each <joint> of the macro
(origin xyz/rpy, axis, parent, child: plain XML, no xacro expansion needed,
the joint origins hold no expressions) and evaluates the chain with numpy:

    T_ee(q) = prod_i  Origin_i * Rot(axis_i, q_i)   (then the fixed joint_ee)

and the geometric Jacobian at link_ee in the base (link_0) frame,
J_i = [z_i x (p_ee - p_i); z_i]. nti's flange frame is lbr's link_ee and
nti's base frame is link_0 (both z up, x forwards, same orientation at
q = 0), so no fixed transform is needed; the script checks that at q = 0.

Writes testdata/iiwa/fk_<model>.json: the chain (facts), 300 random joint
configurations within the limits (seeded), and per configuration the 4x4
flange pose (row-major) and the 6x7 Jacobian (row-major).

Usage: python scripts/iiwa_fk_goldens.py IIWA7_XACRO IIWA14_XACRO
(needs numpy)
"""

import json
import os
import sys
import xml.etree.ElementTree as ET

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "testdata", "iiwa")
LIMITS_DEG = [170, 120, 170, 120, 170, 120, 175]
N = 300


def chain(path):
    root = ET.parse(path).getroot()
    joints = []
    for j in root.iter("joint"):
        origin = j.find("origin")
        axis = j.find("axis")
        joints.append({
            "name": j.get("name").replace("${robot_name}_", ""),
            "type": j.get("type"),
            "parent": j.find("parent").get("link").replace("${robot_name}_", ""),
            "child": j.find("child").get("link").replace("${robot_name}_", ""),
            "xyz": [float(v) for v in origin.get("xyz").split()],
            "rpy": [float(v) for v in origin.get("rpy").split()],
            "axis": [float(v) for v in axis.get("xyz").split()] if axis is not None else None,
        })
    # Order from link_0 to link_ee.
    ordered, link = [], "link_0"
    while True:
        nxt = [j for j in joints if j["parent"] == link]
        if not nxt:
            break
        ordered.append(nxt[0])
        link = nxt[0]["child"]
    assert [j["name"] for j in ordered] == [f"A{i}" for i in range(1, 8)] + ["joint_ee"], ordered
    return ordered


def rot(axis, angle):
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def rpy(r, p, y):
    return rot([0, 0, 1], y) @ rot([0, 1, 0], p) @ rot([1, 0, 0], r)


def homogeneous(r, t):
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = t
    return m


def fk(ch, q):
    """Flange pose and the joint (axis, position) in the base frame."""
    t = np.eye(4)
    axes = []
    k = 0
    for j in ch:
        t = t @ homogeneous(rpy(*j["rpy"]), j["xyz"])
        if j["type"] == "revolute":
            axes.append((t[:3, :3] @ np.asarray(j["axis"]), t[:3, 3].copy()))
            t = t @ homogeneous(rot(j["axis"], q[k]), [0, 0, 0])
            k += 1
    return t, axes


def jacobian(ch, q):
    t, axes = fk(ch, q)
    p = t[:3, 3]
    jac = np.zeros((6, 7))
    for i, (z, pi) in enumerate(axes):
        jac[:3, i] = np.cross(z, p - pi)
        jac[3:, i] = z
    return jac


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    os.makedirs(OUT, exist_ok=True)
    rng = np.random.default_rng(20261215)
    lim = np.radians(LIMITS_DEG)
    for model, path in (("iiwa7", sys.argv[1]), ("iiwa14", sys.argv[2])):
        ch = chain(path)
        t0, _ = fk(ch, np.zeros(7))
        assert np.allclose(t0[:3, :3], np.eye(3)), "link_ee is not aligned with link_0 at q = 0"
        qs = rng.uniform(-lim, lim, size=(N, 7))
        qs[0] = 0.0
        qs[1] = [0, 0.3257, 0, -1.9827, 0, -0.7375, 0]  # nti's planar start
        poses, jacs = [], []
        for q in qs:
            t, _ = fk(ch, q)
            poses.append(t.reshape(-1).tolist())
            jacs.append(jacobian(ch, q).reshape(-1).tolist())
            # The Jacobian agrees with finite differences of the FK (a check
            # of this script, not of nti).
            h = 1e-7
            for i in range(7):
                dq = np.zeros(7)
                dq[i] = h
                tp, _ = fk(ch, q + dq)
                tm, _ = fk(ch, q - dq)
                v = (tp[:3, 3] - tm[:3, 3]) / (2 * h)
                assert np.allclose(v, jacobian(ch, q)[:3, i], atol=1e-6)
        doc = {
            "source": "lbr-stack/lbr_fri_ros2_stack lbr_description/urdf/"
                      f"{model}/{model}_description.xacro (joint origins and axes)",
            "frames": "base = link_0, flange = link_ee; poses row-major 4x4, Jacobians row-major 6x7 "
                      "(linear then angular velocity of the flange, base frame)",
            "chain": [{k: j[k] for k in ("name", "type", "xyz", "rpy", "axis")} for j in ch],
            "q": qs.tolist(),
            "flange": poses,
            "jacobian": jacs,
        }
        dst = os.path.join(OUT, f"fk_{model}.json")
        json.dump(doc, open(dst, "w"))
        height = t0[2, 3]
        print(f"{model}: {N} configurations, flange height at q = 0: {height:.4f} m -> {os.path.relpath(dst, ROOT)}")


if __name__ == "__main__":
    main()
