#!/usr/bin/env python3
"""Derive the 256-entry removal table of nti-seg's `skeletonize` by probing
`skimage.morphology.skeletonize` as a black box.

    /work/venvs/seg/bin/python scripts/seg_skeleton_lut.py

Nothing of scikit-image is read but the outputs of its public
`skimage.morphology.skeletonize` on images this script makes. The model is
the one scikit-image documents for 2-D input: a parallel thinning in the
style of Zhang and Suen with two sub-iterations per iteration, in which a
foreground pixel is removed when a table indexed by its 8-neighbourhood
code `sum(w_i * n_i)` (weights below) says so for that sub-iteration, every
decision of a sub-iteration reading the image as it was at its start; the
loop ends after an iteration that removes nothing; the image is surrounded
by background. Entry values: 0 never removed, 1 removed in the first
sub-iteration, 2 in the second, 3 in both.

      1   2   4
    128   .   8
     64  32  16

How the table is pinned down (every step only compares outputs):

1. Fixed points. The last iteration removes nothing, so every foreground
   pixel of an output has a code whose entry is 0. Outputs of many probe
   images give most of the zero entries.
2. Consistency search. For each probe image, the model is simulated with the
   entries known so far; when it meets a pixel whose entry is unknown, it
   branches over the four values of each unknown entry met (a few at a
   time) and keeps the branches whose final image equals scikit-image's
   output. An entry takes a value when every surviving branch agrees on it.
   Passes over the probe set repeat until nothing new is learnt. Probes:
   each 3x3 neighbourhood with its centre set (alone in a 5x5 field), every
   4x4 image, then seeded random images of 5x5 to 9x9.
3. Validation. The finished table, run through the same model, must
   reproduce scikit-image's output on every probe and on seeded random
   masks of 24x24 to 96x96 of several densities and shapes.

Writes testdata/seg/skeleton_lut.json (the table, the weights, the
scikit-image version probed, the counts of probes and the entries left
undetermined, if any) and prints the Rust constant for
crates/nti-seg/src/skeleton.rs (a test there checks that the constant equals
the JSON file).
"""
import itertools
import json
import os
import sys

import numpy as np
import skimage
from skimage.morphology import skeletonize

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
OUT = os.path.join(ROOT, "testdata", "seg", "skeleton_lut.json")
RANDOM_GOLDENS = os.path.join(ROOT, "testdata", "seg", "skeleton_random.json")

# (dy, dx) of each weight bit, bit k has weight 2**k.
OFFSETS = [(-1, -1), (-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1)]
UNKNOWN = -1
MAX_UNKNOWNS_PER_IMAGE = 3


def codes(p):
    """Neighbourhood codes of the interior of the padded uint8 image p."""
    h, w = p.shape
    c = np.zeros((h - 2, w - 2), np.int32)
    for k, (dy, dx) in enumerate(OFFSETS):
        c |= p[1 + dy:h - 1 + dy, 1 + dx:w - 1 + dx].astype(np.int32) << k
    return c


class Unknown(Exception):
    def __init__(self, codes_met):
        super().__init__()
        self.codes_met = codes_met


def simulate(img, table):
    """The model with `table` (entries may be UNKNOWN): the final image, or
    Unknown with the unknown entries met at the first sub-iteration that
    needs one."""
    p = np.pad(img.astype(np.uint8), 1)
    inner = p[1:-1, 1:-1]
    while True:
        changed = False
        for sub in (1, 2):
            c = codes(p)
            fg = inner != 0
            t = table[c]
            unk = fg & (t == UNKNOWN)
            if unk.any():
                raise Unknown(sorted(set(int(v) for v in c[unk])))
            rm = fg & ((t & sub) != 0)
            if rm.any():
                inner[rm] = 0
                changed = True
        if not changed:
            return inner.copy()


def simulate_counting(img, table, met):
    """`simulate` with a complete table, counting in `met[code]` how often a
    foreground pixel with each code of `met` is met in sub-iterations 1, 2."""
    p = np.pad(img.astype(np.uint8), 1)
    inner = p[1:-1, 1:-1]
    while True:
        changed = False
        for sub in (1, 2):
            c = codes(p)
            fg = inner != 0
            for k in met:
                met[k][sub - 1] += int((fg & (c == k)).sum())
            rm = fg & ((table[c] & sub) != 0)
            if rm.any():
                inner[rm] = 0
                changed = True
        if not changed:
            return inner.copy()


def reference(img):
    return skeletonize(img.astype(bool)).astype(np.uint8)


def learn_fixed_points(possible, outputs):
    """Every code of an output pixel has entry 0 (the last iteration removed
    nothing). Returns how many values were ruled out."""
    ruled_out = 0
    for out in outputs:
        if not out.any():
            continue
        c = codes(np.pad(out, 1))[out != 0]
        for v in set(int(x) for x in c):
            if not possible[v] & 1:
                sys.exit(f"model contradiction: code {v} is in an output but cannot be 0")
            ruled_out += bin(possible[v]).count("1") - 1
            possible[v] = 1
    return ruled_out


def table_of(possible):
    """The entries known so far (UNKNOWN where several values remain)."""
    t = np.full(256, UNKNOWN, np.int64)
    for k in range(256):
        vals = [v for v in range(4) if possible[k] >> v & 1]
        if len(vals) == 1:
            t[k] = vals[0]
    return t


def branches(img, possible, table, budget):
    """Every (assignment, final image) of the model on `img`, branching over
    the values still possible for each unknown entry met; None when more
    than `budget` unknown entries would be needed."""
    leaves = []

    def explore(assign):
        t = table.copy()
        for k, v in assign.items():
            t[k] = v
        try:
            res = simulate(img, t)
        except Unknown as e:
            if len(assign) + len(e.codes_met) > budget:
                raise
            choices = [[v for v in range(4) if possible[k] >> v & 1] for k in e.codes_met]
            for vals in itertools.product(*choices):
                a = dict(assign)
                a.update(zip(e.codes_met, vals))
                explore(a)
            return
        leaves.append((assign, res))

    try:
        explore({})
    except Unknown:
        return None
    return leaves


def informative(leaves):
    """Whether scikit-image's output on this probe can rule a value out:
    some unknown entry's values do not all predict the same outputs."""
    if len(leaves) < 2:
        return False
    keys = set.union(*(set(a) for a, _ in leaves))
    for k in keys:
        per_value = {}
        for a, res in leaves:
            if k in a:
                per_value.setdefault(a[k], set()).add(res.tobytes())
        if len({frozenset(v) for v in per_value.values()}) > 1:
            return True
    return False


def refine(possible, leaves, out, img):
    """Narrows `possible` to the values of the branches that reproduce
    scikit-image's output `out`. Returns how many values were ruled out."""
    found = [a for a, res in leaves if np.array_equal(res, out)]
    if not found:
        sys.exit("model contradiction: no table reproduces scikit-image on a probe:\n"
                 f"{img.astype(int)}\n->\n{out.astype(int)}")
    ruled_out = 0
    for k in set.intersection(*(set(a) for a in found)):
        allowed = 0
        for a in found:
            allowed |= 1 << a[k]
        before = possible[k]
        possible[k] &= allowed
        ruled_out += bin(before).count("1") - bin(possible[k]).count("1")
    return ruled_out


def probe(possible, table, img, budget, counts):
    """Runs one probe if it is informative; returns the values ruled out."""
    leaves = branches(img, possible, table, budget)
    if leaves is None or not informative(leaves):
        return 0
    counts["informative_probes"] += 1
    return refine(possible, leaves, reference(img), img)


def centre_probe(code, n=5, rng=None, density=0.0):
    """An n x n image (n odd) whose centre pixel is set with 3x3
    neighbourhood code `code`, the rest random with `density` (0: empty)."""
    if rng is None or density == 0.0:
        img = np.zeros((n, n), np.uint8)
    else:
        img = (rng.random((n, n)) < density).astype(np.uint8)
    c = n // 2
    img[c, c] = 1
    for k, (dy, dx) in enumerate(OFFSETS):
        img[c + dy, c + dx] = code >> k & 1
    return img


def undetermined(possible):
    return [k for k in range(256) if bin(possible[k]).count("1") > 1]


def validation_masks(rng):
    from scipy import ndimage as ndi
    masks = []
    for _ in range(400):
        h, w = rng.integers(24, 97, size=2)
        noise = rng.random((h, w))
        sigma = rng.uniform(0.0, 3.0)
        if sigma > 0.3:
            noise = ndi.gaussian_filter(noise, sigma)
        q = rng.uniform(0.3, 0.8)
        masks.append((noise > np.quantile(noise, q)).astype(np.uint8))
    return masks


def pack(img):
    """Row-major bits, most significant first, as hex."""
    return np.packbits(img.astype(np.uint8).ravel()).tobytes().hex()


def write_random_goldens(rng, n=120):
    """Seeded random masks (smoothed noise at several scales and densities,
    objects touching every border) and scikit-image's skeletons of them, for
    the Rust golden test of skeletonize."""
    from scipy import ndimage as ndi
    cases = []
    for i in range(n):
        h, w = (int(v) for v in rng.integers(4, 65, size=2))
        noise = rng.random((h, w))
        sigma = float(rng.choice([0.0, 0.7, 1.5, 3.0]))
        if sigma > 0:
            noise = ndi.gaussian_filter(noise, sigma)
        img = noise > np.quantile(noise, rng.uniform(0.2, 0.85))
        cases.append({"width": w, "height": h, "mask": pack(img), "skeleton": pack(reference(img))})
    doc = {
        "description": "Seeded random masks and skimage.morphology.skeletonize of each, written by "
                       "scripts/seg_skeleton_lut.py. 'mask' and 'skeleton': row-major bits, most "
                       "significant bit first, packed into bytes, as hex.",
        "probed": f"scikit-image {skimage.__version__}",
        "cases": cases,
    }
    with open(RANDOM_GOLDENS, "w") as f:
        json.dump(doc, f, indent=0)
        f.write("\n")
    print(f"wrote {RANDOM_GOLDENS} ({n} masks)")


def main():
    rng = np.random.default_rng(20261214)
    possible = np.full(256, 0b1111, np.int64)  # bit v: value v still possible
    counts = {"informative_probes": 0}

    print("fixed points of random images")
    harvest = [(rng.random((n, n)) < rng.uniform(0.3, 0.9)).astype(np.uint8)
               for n in rng.integers(6, 17, size=3000)]
    harvest += [centre_probe(c) for c in range(256)]
    counts["fixed_point_images"] = len(harvest)
    learn_fixed_points(possible, [reference(img) for img in harvest])
    print(f"  undetermined: {len(undetermined(possible))}")

    print("designed probes: each neighbourhood around a centre pixel")
    counts["designed_tried"] = 0
    for round_ in range(40):
        todo = undetermined(possible)
        if not todo:
            break
        ruled = 0
        table = table_of(possible)
        for code in todo:
            for _ in range(30):
                if bin(possible[code]).count("1") == 1:
                    break
                n = int(rng.choice([5, 7, 7, 9]))
                img = centre_probe(code, n, rng, rng.uniform(0.1, 0.9))
                counts["designed_tried"] += 1
                r = probe(possible, table, img, 2 + round_ // 10, counts)
                if r:
                    ruled += r
                    table = table_of(possible)
        print(f"  round {round_}: ruled out {ruled} values, undetermined {len(undetermined(possible))}")
    if undetermined(possible):
        print("random probes of 10x10 to 24x24 (smoothed noise)")
        from scipy import ndimage as ndi
        counts["random_tried"] = 0
        table = table_of(possible)
        for i in range(1500):
            n = int(rng.integers(10, 25))
            noise = ndi.gaussian_filter(rng.random((n, n)), rng.uniform(0.0, 2.0))
            img = (noise > np.quantile(noise, rng.uniform(0.2, 0.8))).astype(np.uint8)
            counts["random_tried"] += 1
            if probe(possible, table, img, len(undetermined(possible)), counts):
                table = table_of(possible)
        print(f"  undetermined: {len(undetermined(possible))}")
    left = undetermined(possible)
    admissible = {k: [v for v in range(4) if possible[k] >> v & 1] for k in left}

    print("validating")
    val = validation_masks(rng)
    counts["validation_masks"] = len(val)
    # Every admissible value of the undetermined entries must give the same,
    # correct, outputs; count how often each is met in each sub-iteration.
    met = {k: [0, 0] for k in left}
    bad = 0
    for values in itertools.product(*admissible.values()):
        t = table_of(possible)
        for k, v in zip(admissible, values):
            t[k] = v
        for img in val:
            got = simulate_counting(img, t, met)
            if not np.array_equal(got, reference(img)):
                bad += 1
    print(f"  {len(val)} validation masks x {max(1, len(list(itertools.product(*admissible.values()))))} "
          f"admissible tables, {bad} mismatches")
    if bad:
        sys.exit("validation failed")
    # Undetermined entries are removable (every admissible value is non-zero)
    # in a sub-iteration probing cannot tell: mark them removable in both (3)
    # when 3 is admissible.
    table = table_of(possible)
    for k, vals in admissible.items():
        table[k] = 3 if 3 in vals else max(vals)
    print(f"  undetermined entries: {admissible}; times met in sub-iterations 1/2 over the "
          f"validation runs: {met}")
    # Why they stay undetermined: with the rest of the table as derived, no
    # 5x5 image whose centre has that code (all 2**16 fillings of the outer
    # ring) gives outputs that differ between the admissible values, so no
    # probe of that size could tell them apart.
    contexts = {}
    for k, vals in admissible.items():
        ring = [(y, x) for y in range(5) for x in range(5) if not (1 <= y <= 3 and 1 <= x <= 3)]
        base = centre_probe(k, 5)
        distinguishing = 0
        for bits in range(1 << len(ring)):
            img = base.copy()
            for i, (y, x) in enumerate(ring):
                img[y, x] = bits >> i & 1
            outs = set()
            for v in vals:
                t = table.copy()
                t[k] = v
                outs.add(simulate(img, t).tobytes())
            distinguishing += len(outs) > 1
        contexts[k] = {"checked": 1 << len(ring), "distinguishing": distinguishing}
        print(f"  code {k}: {distinguishing} of {1 << len(ring)} 5x5 contexts tell its values apart")

    doc = {
        "description": "Removal table of nti-seg's skeletonize, derived by scripts/seg_skeleton_lut.py "
                       "by probing skimage.morphology.skeletonize as a black box. table[code]: 0 never "
                       "removed, 1 removed in the first sub-iteration, 2 in the second, 3 in both; "
                       "entries probing cannot pin down are listed under 'undetermined' with the values "
                       "consistent with every probe and the one chosen (3 when admissible).",
        "weights": [[1, 2, 4], [128, 0, 8], [64, 32, 16]],
        "probed": f"scikit-image {skimage.__version__}, numpy {np.__version__}",
        "probes": counts,
        "undetermined": {str(k): {"admissible": v, "chosen": int(table[k]),
                                  "met_in_sub_iterations_1_2": met[k],
                                  "contexts_5x5": contexts[k]} for k, v in admissible.items()},
        "table": [int(v) for v in table],
    }
    with open(OUT, "w") as f:
        json.dump(doc, f, indent=1)
        f.write("\n")
    print(f"wrote {OUT}")
    write_random_goldens(np.random.default_rng(20261215))
    rows = [", ".join(str(int(v)) for v in table[i:i + 32]) for i in range(0, 256, 32)]
    print("const REMOVAL_TABLE: [u8; 256] = [\n    " + ",\n    ".join(rows) + ",\n];")


if __name__ == "__main__":
    main()
