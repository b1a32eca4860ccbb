#!/usr/bin/env python3
"""Time the scikit-image/SciPy/NumPy equivalent of nti-seg's post-processing
on the same 640x480 mask the Rust benchmark uses
(testdata/seg/masks/bench_tube_640x480.png), on one core, median of many runs.

    taskset -c 1 python scripts/seg_bench.py [--criterion DIR]

(a Python with numpy, scipy, scikit-image and pillow, e.g. a venv outside the
repository).

With --criterion DIR (criterion's output folder, $CARGO_TARGET_DIR/criterion,
after `taskset -c 1 cargo bench -p nti-seg --bench postprocess`), the Rust
medians of the same stages are printed beside the Python ones, with the load
average (the machine may be shared).

Also the coarse segmenter's equivalent (skimage.color.rgb2hsv, the default
thresholds, scipy.ndimage binary opening r=1, the highlights within 6 px of the
line, closing r=4, dilation r=2, square structuring elements) on a 640x480
random-colour frame (their cost does not depend on the content), printed beside
the Rust `perception_640x480/coarse` (after `cargo bench -p nti-seg --bench
perception`). That is a timing equivalent, not a pixel-exact one: scipy's
erosion treats the border as background.

Stages: scipy.ndimage.label (4-connectivity), removal of components of area
<= 50 (skimage.morphology.remove_small_objects, max_size=50), skimage
skeletonize, per-component skeleton measures (distance_transform_edt for the
width, pixel count as a stand-in for the path), numpy.polyfit of degree 2 and
the curvature on the selected skeleton. The Python side does less analysis
than nti-seg (no spur pruning, no path ordering), so the ratio is a lower
bound on nti-seg's advantage.
"""
import json
import os
import statistics
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
from PIL import Image
from scipy import ndimage as ndi
from skimage.morphology import remove_small_objects, skeletonize

MASK = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "testdata", "seg", "masks", "bench_tube_640x480.png")
MAX_AREA = 50


def label(mask):
    return ndi.label(mask)


def remove(mask):
    return remove_small_objects(mask, max_size=MAX_AREA, connectivity=1)


def analyze(cleaned, skel):
    labels, n = ndi.label(cleaned)
    out = []
    for sl_index, sl in enumerate(ndi.find_objects(labels), start=1):
        comp = labels[sl] == sl_index
        edt = ndi.distance_transform_edt(comp)
        s = skel[sl] & comp
        width = 2.0 * edt[s].mean() - 1.0 if s.any() else 0.0
        ys, xs = np.nonzero(comp)
        out.append((sl_index, width, int(s.sum()), xs.mean()))
    return labels, out


def fit(skel_sel):
    ys, xs = np.nonzero(skel_sel)
    if np.ptp(ys) > np.ptp(xs):
        t, v = ys.astype(float), xs.astype(float)
    else:
        t, v = xs.astype(float), ys.astype(float)
    a, b, c = np.polyfit(t, v, 2)
    kappa = 2 * abs(a) / (1 + (2 * a * t + b) ** 2) ** 1.5
    return 1.0 / (1.0 + kappa.mean())


def whole(mask):
    cleaned = remove(mask)
    skel = skeletonize(cleaned)
    labels, comps = analyze(cleaned, skel)
    passing = [c for c in comps if c[2] >= 40 and 2 <= c[1] <= 60]
    best = max(passing, key=lambda c: c[3])
    return fit(skel & (labels == best[0]))


def coarse(frame):
    from skimage.color import rgb2hsv

    hsv = rgb2hsv(frame)
    h, s, v = hsv[..., 0] * 360.0, hsv[..., 1], hsv[..., 2]
    line = (h >= 190) & (h <= 260) & (s >= 0.35) & (v >= 0.15)
    bright = ~line & (s <= 0.2) & (v >= 0.85)
    square = lambda r: np.ones((2 * r + 1, 2 * r + 1), bool)
    line = ndi.binary_opening(line, structure=square(1))
    mask = line | (bright & ndi.binary_dilation(line, structure=square(6)))
    mask = ndi.binary_closing(mask, structure=square(4))
    return ndi.binary_dilation(mask, structure=square(2))


def median_ms(f, *args, repeat=60):
    f(*args)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f(*args)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def main():
    mask = np.array(Image.open(MASK)) > 0
    cleaned = remove(mask)
    skel = skeletonize(cleaned)
    labels, comps = analyze(cleaned, skel)
    best = max((c for c in comps if c[2] >= 40 and 2 <= c[1] <= 60), key=lambda c: c[3])
    sel = skel & (labels == best[0])
    rows = [
        ("1_label_4conn", median_ms(label, mask)),
        ("2_remove_small", median_ms(remove, mask)),
        ("3_skeletonize", median_ms(skeletonize, cleaned)),
        ("4_analyze_all_components", median_ms(analyze, cleaned, skel)),
        ("5_fit_and_curvature", median_ms(fit, sel)),
        ("whole_postprocessing", median_ms(whole, mask)),
    ]
    frame = np.random.default_rng(5).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    coarse_ms = median_ms(coarse, frame, repeat=30)
    crit = None
    if "--criterion" in sys.argv:
        crit_root = sys.argv[sys.argv.index("--criterion") + 1]
        crit = os.path.join(crit_root, "postprocess_640x480")
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
    print(f"{mask.shape[1]}x{mask.shape[0]} mask, medians (python: of 60 runs; nti-seg: criterion)")
    print(f"  {'stage':32s} {'python':>10s} {'nti-seg':>10s} {'ratio':>7s}")
    names = [r[0] for r in rows]
    if crit:
        names += sorted(d for d in os.listdir(crit) if d not in names and not d.startswith("report"))
    py = dict(rows)
    for name in names:
        rust = None
        if crit and os.path.exists(os.path.join(crit, name, "new", "estimates.json")):
            with open(os.path.join(crit, name, "new", "estimates.json")) as f:
                rust = json.load(f)["median"]["point_estimate"] / 1e6
        p = f"{py[name]:8.3f}ms" if name in py else " " * 10
        r = f"{rust:8.3f}ms" if rust is not None else " " * 10
        ratio = f"{py[name] / rust:6.1f}x" if name in py and rust else ""
        print(f"  {name:32s} {p} {r} {ratio}")
    rust = None
    if crit:
        est = os.path.join(crit_root, "perception_640x480", "coarse", "new", "estimates.json")
        if os.path.exists(est):
            with open(est) as f:
                rust = json.load(f)["median"]["point_estimate"] / 1e6
    r = f"{rust:8.3f}ms" if rust is not None else " " * 10
    ratio = f"{coarse_ms / rust:6.1f}x" if rust else ""
    print(f"  {'coarse (HSV, open/close)':32s} {coarse_ms:8.3f}ms {r} {ratio}")


if __name__ == "__main__":
    main()
