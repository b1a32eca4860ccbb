#!/usr/bin/env python3
"""Where a policy loads the nostril more than the operator (docs/policy.md, nineteenth sitting).

Usage: scripts/nostril_phases.py STUDY.jsonl --operator TAG [POLICY_TAG ...]

Reads the lines of `policy_study --operator experienced --diagnose` (TAG) and of
`policy_study --checkpoint ... --diagnose` runs on the same seeds (every other tag, or the
ones named) and prints, per line, the mean peak of Fx, Fy and Fz over its successes, the
region the tip was in when each peaked, each region's mean peak and the mean time spent
per region; then, pooled over the policies and paired on the seeds where both the policy
and the operator succeeded, the mean policy-minus-operator difference of each channel's
peak, overall and per region (`nti::diagnosis::NostrilPeaks`). Standard library only.
"""
import argparse, collections, json, statistics

CHANNELS = ["Fx", "Fy", "Fz"]
REGIONS = ["Outside", "Nasal", "Bend", "Pharynx", "Trachea", "Oesophagus"]


def trials(line):
    """seed -> (success, NostrilPeaks as a dict or None)."""
    ends = {int(e.split(":")[0]): e.split(": ", 1)[1] for e in line["ends"]}
    out = {}
    for d in line["diagnosis"]:
        peaks = d.get("nostril_peaks")
        if peaks is None:
            peaks = (d.get("diagnosis") or {}).get("nostril_peaks")
        out[d["seed"]] = (ends[d["seed"]] == "success", peaks)
    return out


def region_peak(peaks, region, c):
    found = [r["peak_n"][c] for r in peaks["by_region"] if r["region"] == region]
    return found[0] if found else None


def summary(name, runs):
    ok = [s for s, (success, p) in sorted(runs.items()) if success and p]
    print(f"{name}: {len(ok)} successes")
    for c, ch in enumerate(CHANNELS):
        mean = statistics.mean(runs[s][1]["overall"][c]["peak_n"] for s in ok)
        where = collections.Counter(runs[s][1]["overall"][c]["region"] for s in ok)
        per = []
        for r in REGIONS:
            v = [x for x in (region_peak(runs[s][1], r, c) for s in ok) if x is not None]
            if v:
                per.append(f"{r} {statistics.mean(v):.2f}")
        print(f"  {ch}: mean peak {mean:.3f} N; peaked in {dict(where)}; per region " + ", ".join(per))
    spent = []
    for r in REGIONS:
        t = statistics.mean(
            sum(x["duration_s"] for x in runs[s][1]["by_region"] if x["region"] == r) for s in ok
        )
        if t > 0:
            spent.append(f"{r} {t:.1f}")
    print("  time per region (s): " + ", ".join(spent))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("study")
    ap.add_argument("--operator", required=True)
    ap.add_argument("tags", nargs="*")
    a = ap.parse_intermixed_args()
    lines = {}
    for text in open(a.study):
        line = json.loads(text)
        if "diagnosis" in line:
            lines[line["tag"]] = line
    operator = trials(lines[a.operator])
    summary(a.operator, operator)
    policies = {t: trials(l) for t, l in sorted(lines.items()) if t != a.operator and (not a.tags or t in a.tags)}
    for tag, runs in policies.items():
        summary(tag, runs)
    print("pooled over the policies, paired on the seeds where both succeeded (policy - operator, N):")
    for c, ch in enumerate(CHANNELS):
        overall, per = [], collections.defaultdict(list)
        for runs in policies.values():
            for seed, (success, p) in runs.items():
                o = operator.get(seed)
                if not success or p is None or o is None or not o[0] or o[1] is None:
                    continue
                overall.append(p["overall"][c]["peak_n"] - o[1]["overall"][c]["peak_n"])
                for r in REGIONS:
                    x, y = region_peak(p, r, c), region_peak(o[1], r, c)
                    if x is not None and y is not None:
                        per[r].append(x - y)
        text = ", ".join(f"{r} {statistics.mean(v):+.3f} (n {len(v)})" for r, v in per.items())
        print(f"  {ch}: overall {statistics.mean(overall):+.3f} (n {len(overall)}); per region {text}")


if __name__ == "__main__":
    main()
