#!/usr/bin/env python3
"""Write a Rerun blueprint (.rbl) that lays out an nti recording (docs/rerun.md).

    python scripts/rerun_blueprint.py --app autonomous_nti --out nti.rbl
    rerun run.rrd nti.rbl

Needs the Python `rerun-sdk` (0.34.1, the version nti's `rerun` feature is built with).
The layout: the Camera-1 frame with the tube's skeleton and quadratic fit, and the mask
the policy sees, on the left; the prosthesis forces, the end-effector force and the pose in
the middle; the increment sent and the confidence, the predicted chunk, and the safety
verdicts on the right. The time panel follows the newest step, so a finished recording
opens at its last step. `--app` must be the application id the recording was made with
(the example's name: autonomous_nti, collect_demos or sim_demo).
"""

import argparse

import rerun as rr
import rerun.blueprint as rrb


def blueprint() -> rrb.Blueprint:
    camera = rrb.Vertical(
        rrb.Spatial2DView(name="Camera 1, skeleton (green), quadratic fit (red)", origin="camera"),
        rrb.Spatial2DView(name="mask the policy sees", origin="mask"),
        row_shares=[3, 2],
    )
    forces = rrb.Vertical(
        rrb.TimeSeriesView(name="prosthesis forces (N)", origin="forces/prosthesis"),
        rrb.TimeSeriesView(name="end-effector force (N)", origin="forces/ee"),
        rrb.TimeSeriesView(name="pose", origin="pose"),
    )
    policy = rrb.Vertical(
        rrb.TimeSeriesView(
            name="increment sent, confidence, halt",
            contents=["command/**", "policy/confidence", "safety/halt"],
        ),
        rrb.BarChartView(name="predicted chunk: dx (m) per future step", origin="policy/chunk/dx_m"),
        rrb.TextLogView(name="safety verdicts and runs", contents=["safety/verdict", "run"]),
    )
    return rrb.Blueprint(
        rrb.Horizontal(camera, forces, policy, column_shares=[4, 3, 3]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="step", play_state="following"),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--app", default="autonomous_nti", help="the recording's application id")
    parser.add_argument("--out", required=True, help="the .rbl file to write")
    args = parser.parse_args()
    blueprint().save(args.app, args.out)
    print(f"blueprint for {args.app} written to {args.out} (rerun RECORDING.rrd {args.out})")


if __name__ == "__main__":
    main()
