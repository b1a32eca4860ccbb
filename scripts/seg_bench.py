#!/usr/bin/env python3
"""Time the scikit-image/SciPy/NumPy equivalent of nti-seg's post-processing
on the same 640x480 mask the Rust benchmark uses
(testdata/seg/masks/bench_tube_640x480.png), on one core, median of many runs.

    taskset -c 1 /work/venvs/seg/bin/python scripts/seg_bench.py [--criterion DIR]

With --criterion DIR (criterion's output folder, $CARGO_TARGET_DIR/criterion,
after `taskset -c 1 cargo bench -p nti-seg --bench postprocess`), the Rust
medians of the same stages are printed beside the Python ones, with the load
average (the machine may be shared).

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
    crit = None
    if "--criterion" in sys.argv:
        crit = os.path.join(sys.argv[sys.argv.index("--criterion") + 1], "postprocess_640x480")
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


if __name__ == "__main__":
    main()
