#!/usr/bin/env bash
# Record one autonomous trial with `--rerun` and take the Rerun viewer's own
# screenshot of it (docs/rerun.md, docs/images/rerun-autonomous.png).
#
#   scripts/rerun_screenshot.sh [OUT.png]
#
# Needs the Python rerun-sdk 0.34.1 (its `rerun` viewer, `rerun.blueprint` and
# `rerun.experimental.ViewerClient`) and Pillow in $RERUN_VENV (default
# /work/venv-rerun; else `python3 -m venv venv-rerun && venv-rerun/bin/pip
# install rerun-sdk==0.34.1 pillow`), and a Vulkan driver: without a GPU,
# Mesa's lavapipe (Debian: `apt-get install -y mesa-vulkan-drivers`). Set
# CARGO_PROFILE=dev to use the dev build instead of --release.
#
# The viewer runs headless (`rerun --headless`: no window, no X server; an X
# grab of a viewer window under Xvfb is black) and renders with wgpu on
# Vulkan (on llvmpipe the GL backend lacks the R32Float render target the
# viewer needs). Once it has loaded the recording and the blueprint, the
# screenshot is asked for over gRPC (`ViewerClient.save_screenshot`), so it is
# what the viewer drew, at the trial's last step; asked too early (the camera
# panel still black), it is asked again.
set -euo pipefail

out=${1:-docs/images/rerun-autonomous.png}
venv=${RERUN_VENV:-/work/venv-rerun}
work=$(mktemp -d)
viewer=
cleanup() {
    # The venv's `rerun` is a launcher with the viewer as its child: the
    # viewer's own process group goes.
    [[ -n $viewer ]] && kill -- "-$viewer" 2>/dev/null
    rm -rf "$work"
}
trap cleanup EXIT

profile=(--release)
[[ ${CARGO_PROFILE:-release} == dev ]] && profile=()
cargo run "${profile[@]}" --features rerun --example autonomous_nti -- \
    --trials 1 --report "$work/report" --rerun "$work/run.rrd"
"$venv/bin/python" scripts/rerun_blueprint.py --app autonomous_nti --out "$work/nti.rbl"

port=$("$venv/bin/python" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
mkdir -p "$work/xdg" && chmod 700 "$work/xdg"
XDG_RUNTIME_DIR="$work/xdg" WGPU_BACKEND=vulkan setsid "$venv/bin/rerun" --headless \
    --bind 127.0.0.1 --port "$port" --hide-welcome-screen --window-size 1600x1000 \
    "$work/run.rrd" "$work/nti.rbl" >"$work/viewer.log" 2>&1 &
viewer=$!

# 1600 x 1000, 256 colours: about 250 kB.
if ! "$venv/bin/python" - "$port" "$work/shot.png" "$out" <<'EOF'; then
import os
import sys
import time

from PIL import Image, ImageStat
from rerun.experimental import ViewerClient

port, shot_path, out = sys.argv[1:]
for attempt in range(12):
    time.sleep(10)
    try:
        ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy").save_screenshot(shot_path)
    except Exception as e:  # the viewer not listening yet
        print(f"attempt {attempt + 1}: {e}", file=sys.stderr)
        continue
    for _ in range(30):
        if os.path.exists(shot_path) and os.path.getsize(shot_path) > 0:
            break
        time.sleep(1)
    else:
        continue
    time.sleep(1)
    shot = Image.open(shot_path).convert("RGB")
    w, h = shot.size
    camera = shot.crop((0, int(0.1 * h), int(0.38 * w), int(0.5 * h)))
    if max(ImageStat.Stat(camera).mean) < 20:
        print(f"attempt {attempt + 1}: the recording is not loaded yet", file=sys.stderr)
        os.remove(shot_path)
        continue
    shot.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(out, optimize=True)
    print(f"{out}: {w} x {h}")
    sys.exit(0)
sys.exit("rerun_screenshot: the viewer showed no loaded recording in two minutes")
EOF
    tail -20 "$work/viewer.log" >&2
    exit 1
fi
