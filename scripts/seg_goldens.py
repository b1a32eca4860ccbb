#!/usr/bin/env python3
"""Generate the nti-seg golden files in testdata/seg/ from scikit-image, SciPy and NumPy.

    python3 -m venv /work/venvs/seg && /work/venvs/seg/bin/pip install scikit-image scipy numpy
    /work/venvs/seg/bin/python scripts/seg_goldens.py

Writes, for each test mask NAME:
  masks/NAME.png       the input mask (0/255)
  skeleton/NAME.png    skimage.morphology.skeletonize(mask)            (0/255)
  label4/NAME.png      scipy.ndimage.label(mask) (default structure)   (16-bit)
  label8/NAME.png      scipy.ndimage.label(mask, np.ones((3, 3)))      (16-bit)
  removed/NAME_T.png   skimage.morphology.remove_small_objects(mask, max_size=T)
and goldens.json with the list of cases, the Euclidean distance transform
(scipy.ndimage.distance_transform_edt) at every skeleton pixel, and
numpy.polyfit cases. Everything is seeded: rerunning reproduces the files.
"""
import json
import os

import numpy as np
import scipy
import skimage
from PIL import Image
from scipy import ndimage as ndi
from skimage.morphology import remove_small_objects, skeletonize

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "testdata", "seg")


def save_mask(path, mask):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    Image.fromarray((mask.astype(np.uint8) * 255)).save(path, optimize=True)


def save_labels(path, labels):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    assert labels.max() < 65536
    Image.fromarray(labels.astype(np.uint16)).save(path)


def disk(mask, cx, cy, r):
    yy, xx = np.mgrid[0 : mask.shape[0], 0 : mask.shape[1]]
    mask[(xx - cx) ** 2 + (yy - cy) ** 2 <= r * r] = True


def thick_polyline(h, w, pts, r):
    """A tube of radius r along a polyline given by dense points."""
    m = np.zeros((h, w), bool)
    yy, xx = np.mgrid[0:h, 0:w]
    for (x, y) in pts:
        m |= (xx - x) ** 2 + (yy - y) ** 2 <= r * r
    return m


def tube_points(x0, x1, f, n):
    xs = np.linspace(x0, x1, n)
    return [(x, f(x)) for x in xs]


def curved_tube_with_spurs():
    h, w = 120, 160
    m = thick_polyline(h, w, tube_points(15, 145, lambda x: 20 + 0.006 * (x - 40) ** 2, 400), 4.5)
    # spurs: short thin stubs off the tube
    m |= thick_polyline(h, w, [(60, 20 + 0.006 * 20**2 - t) for t in np.linspace(0, 12, 30)], 1.2)
    m |= thick_polyline(h, w, [(110 + t * 0.5, 20 + 0.006 * 70**2 + t) for t in np.linspace(0, 10, 30)], 1.0)
    # a blob on the tube and two free blobs
    disk(m, 95, 20 + 0.006 * 55**2, 8)
    disk(m, 30, 90, 6)
    disk(m, 140, 100, 3)
    return m


def diagonal_2px():
    m = np.zeros((24, 24), bool)
    for i in range(2, 22):
        m[i, i] = True
        m[i, i - 1] = True
    return m


def square_2x2():
    m = np.zeros((6, 6), bool)
    m[2:4, 2:4] = True
    return m


def border_objects():
    m = np.zeros((40, 50), bool)
    m[0:6, 10:30] = True  # top
    m[34:40, 15:40] = True  # bottom
    m[12:30, 0:5] = True  # left
    m[8:28, 44:50] = True  # right
    m[0:4, 0:4] = True  # top-left corner
    m[37:40, 46:50] = True  # bottom-right corner
    return m


def ring():
    yy, xx = np.mgrid[0:41, 0:41]
    d2 = (xx - 20) ** 2 + (yy - 20) ** 2
    return (d2 <= 15**2) & (d2 >= 10**2)


def t_junction():
    m = np.zeros((40, 40), bool)
    m[5:10, 4:36] = True
    m[5:36, 18:23] = True
    return m


def x_junction():
    m = np.zeros((41, 41), bool)
    for i in range(41):
        for d in (-2, -1, 0, 1, 2):
            for (y, x) in ((i, i + d), (i, 40 - i + d)):
                if 0 <= x < 41:
                    m[y, x] = True
    return m


def random_blobs(seed, h=64, w=80, sigma=2.5, level=0.55):
    rng = np.random.default_rng(seed)
    noise = ndi.gaussian_filter(rng.random((h, w)), sigma)
    noise = (noise - noise.min()) / (noise.max() - noise.min())
    return noise > level


def random_pixels(seed, h=30, w=30, p=0.45):
    return np.random.default_rng(seed).random((h, w)) < p


def bench_tube():
    """The 640x480 mask both benchmarks time: a curved tube from the right
    border down-left, 18 px wide, with a spur, a blob on it, and clutter."""
    h, w = 480, 640
    yy, xx = np.mgrid[0:h, 0:w]
    m = np.zeros((h, w), bool)
    # tube centre line x(y) = 600 - 0.0012 (y - 40)^2 * ... sampled densely
    ys = np.linspace(30, 460, 900)
    xs = 610 - 0.0016 * (ys - 30) ** 2
    for (x, y) in zip(xs[::3], ys[::3]):
        m[(xx - x) ** 2 + (yy - y) ** 2 <= 9.0**2] = True
    disk(m, 540, 230, 14)  # a highlight gap filled as a blob
    m |= thick_polyline(h, w, [(470 - t, 300) for t in np.linspace(0, 14, 30)], 2.0)
    rng = np.random.default_rng(7)
    for _ in range(25):
        disk(m, rng.integers(0, 380), rng.integers(0, 480), rng.integers(1, 5))
    m[100:140, 60:120] = True  # a distractor rectangle
    return m


CASES = {
    "curved_tube_spurs": curved_tube_with_spurs(),
    "diagonal_2px": diagonal_2px(),
    "square_2x2": square_2x2(),
    "border_objects": border_objects(),
    "ring": ring(),
    "t_junction": t_junction(),
    "x_junction": x_junction(),
    "one_pixel": np.pad(np.ones((1, 1), bool), 3),
    "single_1x1": np.ones((1, 1), bool),
    "all_zero": np.zeros((8, 9), bool),
    "all_one": np.ones((9, 8), bool),
    "row_1xn": np.ones((1, 12), bool),
    "bench_tube_640x480": bench_tube(),
}
for s in range(6):
    CASES[f"random_blobs_{s}"] = random_blobs(100 + s)
for s in range(4):
    CASES[f"random_pixels_{s}"] = random_pixels(200 + s)

REMOVAL_THRESHOLDS = [0, 1, 5, 30, 200]


def polyfit_cases():
    rng = np.random.default_rng(11)
    cases = []
    specs = [
        ("small_range", np.arange(0, 40.0), (0.03, -1.1, 7.0), 0.3),
        ("image_scale", np.arange(400.0, 640.0, 1.0), (-0.0021, 2.3, -310.0), 0.7),
        ("uneven", np.sort(rng.uniform(100, 180, 60)), (0.5, -140.0, 9800.0), 2.0),
        ("steep", np.linspace(-3, 3, 25), (120.0, 4.0, -2.0), 0.01),
    ]
    for name, x, (a, b, c), noise in specs:
        y = a * x**2 + b * x + c + rng.normal(0, noise, x.size)
        coef = np.polyfit(x, y, 2)
        cases.append(
            {"name": name, "x": x.tolist(), "y": y.tolist(), "coefficients": [float(v) for v in coef]}
        )
    return cases


def main():
    manifest = {
        "versions": {"numpy": np.__version__, "scipy": scipy.__version__, "skimage": skimage.__version__},
        "removal_thresholds": REMOVAL_THRESHOLDS,
        "masks": [],
        "polyfit": polyfit_cases(),
    }
    for name, mask in CASES.items():
        mask = mask.astype(bool)
        save_mask(f"{ROOT}/masks/{name}.png", mask)
        skel = skeletonize(mask)
        save_mask(f"{ROOT}/skeleton/{name}.png", skel)
        l4, n4 = ndi.label(mask)
        l8, n8 = ndi.label(mask, structure=np.ones((3, 3), int))
        save_labels(f"{ROOT}/label4/{name}.png", l4)
        save_labels(f"{ROOT}/label8/{name}.png", l8)
        for t in REMOVAL_THRESHOLDS:
            cleaned = remove_small_objects(mask, max_size=t, connectivity=1)
            # The documented inequality, checked independently of skimage:
            sizes = np.bincount(l4.ravel())
            expect = mask & (sizes[l4] > t)
            assert (cleaned == expect).all(), (name, t)
            save_mask(f"{ROOT}/removed/{name}_{t}.png", cleaned)
        entry = {"name": name, "width": int(mask.shape[1]), "height": int(mask.shape[0]),
                 "labels4": int(n4), "labels8": int(n8)}
        if mask.any() and not mask.all():
            edt = ndi.distance_transform_edt(mask)
            ys, xs = np.nonzero(skel)
            entry["edt_on_skeleton"] = [[int(x), int(y), float(edt[y, x])] for y, x in zip(ys, xs)][:400]
        manifest["masks"].append(entry)
    with open(f"{ROOT}/goldens.json", "w") as f:
        json.dump(manifest, f, indent=1)


if __name__ == "__main__":
    main()
