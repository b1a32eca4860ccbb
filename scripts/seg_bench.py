#!/usr/bin/env python3
"""Time the scikit-image/SciPy/NumPy equivalent of nti-seg's post-processing
on the same 640x480 mask the Rust benchmark uses
(testdata/seg/masks/bench_tube_640x480.png), on one core, median of many runs.

    taskset -c 0 /work/venvs/seg/bin/python scripts/seg_bench.py

Stages: scipy.ndimage.label (4-connectivity), removal of components of area
<= 50 (skimage.morphology.remove_small_objects, max_size=50), skimage
skeletonize, per-component skeleton measures (distance_transform_edt for the
width, pixel count as a stand-in for the path), numpy.polyfit of degree 2 and
the curvature on the selected skeleton. The Python side does less analysis
than nti-seg (no spur pruning, no path ordering), so the ratio is a lower
bound on nti-seg's advantage.
"""
import os
import statistics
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
    print(f"python stack on {mask.shape[1]}x{mask.shape[0]} mask, median of 60 runs:")
    for name, ms in rows:
        print(f"  {name:28s} {ms:9.3f} ms")


if __name__ == "__main__":
    main()
