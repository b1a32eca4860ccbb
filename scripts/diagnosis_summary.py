#!/usr/bin/env python3
"""Summarise the failures of `policy_study --diagnose` runs (docs/policy.md, seventeenth sitting).

Usage: scripts/diagnosis_summary.py STUDY.jsonl [--below-m 0.040] [--rise-m 0.040]

For every line with a "diagnosis" array: each failed trial's end, where the tip ended
(came out of the nose after entering it, or stuck in its region) and the net z motion the
arm made while the tip was less than --below-m along the airway (the sum of the increments
sent over those steps, `TrialDiagnosis::sent_below`). Then, over all lines, how many
failures and successes exceed --rise-m of it, and at the steps of the failures that do
where z rose by 1.5 mm or more, how often the operator's plan moved z down.
Standard library only.
"""
import argparse, collections, json


def classify(end, d):
    last = d["last"]
    if d["deepest_progress_m"] > 0.01 and last["tip_progress_m"] < 0:
        where = "came out of the nose"
    else:
        where = "ended in " + last["region"]
    if "end-effector" in end:
        kind = "end-effector halt"
    elif "no tube" in end:
        kind = "tube lost by the camera"
    elif "arm command" in end:
        kind = "arm command fault"
    else:
        kind = end.split(": ", 1)[1]
    return kind, where


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("study")
    ap.add_argument("--below-m", type=float, default=0.040)
    ap.add_argument("--rise-m", type=float, default=0.040)
    a = ap.parse_args()
    kinds, rises = collections.Counter(), {True: [], False: []}
    down = steps = 0
    for line in open(a.study):
        row = json.loads(line)
        if "diagnosis" not in row:
            continue
        for end, entry in zip(row["ends"], row["diagnosis"]):
            d = entry["diagnosis"]
            if d is None:
                continue
            ok = end.endswith("success")
            shallow = [(s, x) for p, s, x in zip(d["progress_m"], d["sent"], d["expert"]) if p < a.below_m]
            rise = sum(s[1] for s, _ in shallow)
            rises[ok].append(rise)
            if ok:
                continue
            kind, where = classify(end, d)
            kinds[(kind, where)] += 1
            print(f"{row['tag']} {end[:70]:70s} {where:22s} z moved {rise * 1000:6.1f} mm shallow")
            if rise > a.rise_m:
                for s, x in shallow:
                    if s[1] >= 0.0015:
                        steps += 1
                        down += x[1] < 0
    print()
    for (kind, where), n in kinds.most_common():
        print(f"{n:4d}  {kind}, {where}")
    for ok in (False, True):
        r = rises[ok]
        over = sum(v > a.rise_m for v in r)
        print(f"{'successes' if ok else 'failures'}: {len(r)}, z rose more than {a.rise_m * 1000:.0f} mm "
              f"with the tip < {a.below_m * 1000:.0f} mm in: {over}")
    print(f"at the {steps} steps of those failures with z rising >= 1.5 mm, the operator's plan moved z down at {down}")


if __name__ == "__main__":
    main()
