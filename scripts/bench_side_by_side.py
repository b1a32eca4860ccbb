"""Side-by-side timings of nti-policy (Candle) and the same models in PyTorch, each at the
same thread count, interleaved (nti, torch, nti, torch, ...) so that both see the same
machine load; prints the table of issue 15 with ratios nti / PyTorch, or one JSON object.

Run from the repository root (builds the release example first):

    python scripts/bench_side_by_side.py [--paper-batch 2] [--steps 3] [--rounds 2]
        [--threads 2] [--only small|paper] [--no-train] [--json]
        [--python /work/venv-torch/bin/python] [--passive] [--candle-threads N]

nti's binaries run Candle's element-wise ops on the calling thread (its own
CANDLE_NUM_THREADS default of 1, nti_policy::threads; gemm and nti's kernels on
--threads rayon threads); --candle-threads N sets CANDLE_NUM_THREADS=N for the nti
runs instead (N = --threads is what the harness set before 2026-12-21).

--passive runs both without spinning worker pools (CANDLE_NUM_THREADS=1, and
OMP_WAIT_POLICY=PASSIVE for PyTorch's OpenMP pool): the fair setting on a machine
that other jobs load, where a spinning pool waits for a descheduled worker.

Each figure is the minimum over the rounds (the least disturbed run); the load
average is read before every run and reported. Timings on a machine that other jobs
share are upper bounds: say so beside them.
"""

import argparse
import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
KEYS = [
    ("small_infer_ms", "small, inference per control step"),
    ("small_train_ms", "small, training step (batch 8)"),
    ("paper_infer_ms", "paper, inference per control step (480x640)"),
    ("paper_train_ms", "paper, training step (batch {b})"),
]


def last_json(text):
    for line in reversed(text.strip().splitlines()):
        line = line.strip()
        if line.startswith("{"):
            return json.loads(line)
    raise RuntimeError(f"no JSON object in output:\n{text}")


def run(cmd, env):
    load = os.getloadavg()[0]
    out = subprocess.run(cmd, cwd=ROOT, env=env, check=True, capture_output=True, text=True)
    result = last_json(out.stdout)
    result["loadavg_before"] = load
    return result


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--paper-batch", type=int, default=2)
    p.add_argument("--steps", type=int, default=3)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--only", choices=["small", "paper"])
    p.add_argument("--no-train", action="store_true")
    p.add_argument("--json", action="store_true")
    p.add_argument("--python", default=os.environ.get("TORCH_PYTHON", sys.executable),
                   help="a Python with torch (default: this one, or $TORCH_PYTHON)")
    p.add_argument("--no-build", action="store_true")
    p.add_argument("--passive", action="store_true",
                   help="no spinning pools: CANDLE_NUM_THREADS=1, OMP_WAIT_POLICY=PASSIVE")
    p.add_argument("--candle-threads", type=int,
                   help="CANDLE_NUM_THREADS for the nti runs (default: the binary's, 1)")
    a = p.parse_args()

    common = ["--steps", str(a.steps)]
    if a.only:
        common += ["--only", a.only]
    if a.no_train:
        common += ["--no-train"]
    nti_cmd = [os.path.join(ROOT, "target", "release", "examples", "policy_bench"),
               "--paper-batch", str(a.paper_batch), "--json"] + common
    torch_cmd = [a.python, os.path.join(ROOT, "scripts", "policy_bench.py"),
                 str(a.paper_batch), str(a.steps), "--threads", str(a.threads), "--json"]
    if a.only:
        torch_cmd += ["--only", a.only]
    if a.no_train:
        torch_cmd += ["--no-train"]
    if not a.no_build:
        subprocess.run(["cargo", "build", "--release", "-q", "-p", "nti-policy",
                        "--example", "policy_bench"], cwd=ROOT, check=True)
    env = dict(os.environ)
    env["RAYON_NUM_THREADS"] = str(a.threads)
    if a.candle_threads is not None:
        env["CANDLE_NUM_THREADS"] = str(a.candle_threads)
    env["OMP_NUM_THREADS"] = str(a.threads)
    if a.passive:
        env["CANDLE_NUM_THREADS"] = "1"
        env["OMP_WAIT_POLICY"] = "PASSIVE"

    runs = {"nti": [], "torch": []}
    for r in range(a.rounds):
        for name, cmd in (("nti", nti_cmd), ("torch", torch_cmd)):
            res = run(cmd, env)
            runs[name].append(res)
            if not a.json:
                print(f"round {r + 1} {name}: load {res['loadavg_before']:.2f}: "
                      + ", ".join(f"{k} {res.get(k)}" for k, _ in KEYS), file=sys.stderr)

    def best(name, key):
        vals = [x[key] for x in runs[name] if x.get(key) is not None]
        return min(vals) if vals else None

    table, cpu = {}, {}
    for key, _ in KEYS:
        n, t = best("nti", key), best("torch", key)
        table[key] = {"nti": n, "torch": t, "ratio": (n / t) if n and t else None}
        ck = key.replace("_ms", "_cpu_ms")
        n, t = best("nti", ck), best("torch", ck)
        cpu[ck] = {"nti": n, "torch": t, "ratio": (n / t) if n and t else None}
    loads = [x["loadavg_before"] for v in runs.values() for x in v]
    summary = {
        "table": table,
        "cpu_table": cpu,
        "threads": a.threads,
        "candle_num_threads": runs["nti"][0].get("candle_threads",
                                                 env.get("CANDLE_NUM_THREADS")),
        "omp_wait_policy": env.get("OMP_WAIT_POLICY"),
        "paper_batch": a.paper_batch,
        "steps": a.steps,
        "rounds": a.rounds,
        "loadavg_min": min(loads),
        "loadavg_max": max(loads),
        "torch": runs["torch"][0].get("torch"),
        "runs": runs,
    }
    if a.json:
        print(json.dumps(summary))
        return
    print(f"| | Candle (nti) | PyTorch {summary['torch']} | nti / PyTorch |")
    print("|---|---:|---:|---:|")
    for key, label in KEYS:
        row = table[key]
        if row["nti"] is None and row["torch"] is None:
            continue
        fmt = lambda v: "-" if v is None else f"{v:.1f} ms"  # noqa: E731
        ratio = "-" if row["ratio"] is None else f"{row['ratio']:.2f}x"
        print(f"| {label.format(b=a.paper_batch)} | {fmt(row['nti'])} | {fmt(row['torch'])} | {ratio} |")
    print("\nCPU time per step (all threads; less sensitive to the machine's load):\n")
    print("| | Candle (nti) | PyTorch | nti / PyTorch |")
    print("|---|---:|---:|---:|")
    for key, label in KEYS:
        row = cpu[key.replace("_ms", "_cpu_ms")]
        if row["nti"] is None and row["torch"] is None:
            continue
        fmt = lambda v: "-" if v is None else f"{v:.1f} ms"  # noqa: E731
        ratio = "-" if row["ratio"] is None else f"{row['ratio']:.2f}x"
        print(f"| {label.format(b=a.paper_batch)} | {fmt(row['nti'])} | {fmt(row['torch'])} | {ratio} |")
    print(f"\n{a.threads} threads each (CANDLE_NUM_THREADS={summary['candle_num_threads']}, "
          f"OMP_WAIT_POLICY={env.get('OMP_WAIT_POLICY', 'default')}), best of {a.rounds} "
          "interleaved rounds; load average "
          f"{summary['loadavg_min']:.2f} to {summary['loadavg_max']:.2f} (a shared machine "
          "gives upper bounds).")


if __name__ == "__main__":
    main()
