#!/usr/bin/env python3
"""The distributed defaults against `--paper` and against the centralized solve, side by side.

For each city size (robots x steps, landmarks) and seed this script simulates the scenario with
`cfgslam simulate city`, then runs, each with `--report`:
  1. `cfgslam solve D --method centralized` (the baseline; if its error per degree of freedom
     says it stopped in a wrong basin, also `--init incremental`, and the better of the two is
     the reference map),
  2. `cfgslam solve D` (the defaults),
  3. `cfgslam solve D --paper` (only where --paper-up-to allows: the paper's dense maps take
     minutes on long runs).
It prints one row per run: wall time, the team's critical path (over all rounds, the slowest
robot's condensation plus the merge), both against the centralized wall time, contributed bytes
against raw, the largest landmark difference from the reference map, and the landmark RMSE.
Times are of single runs on the machine it runs on, or with --reps N the medians of N runs.

The centralized solve and the defaults then run again with `--threads 1`, and these two rows'
ratios are to the one-thread centralized solve: each robot's condensation in the critical path
runs on one thread, as if on a core of its own, while the plain centralized solve linearises on
every core, so the one-thread rows compare like with like.

    python3 bench/pipeline.py                                  # 4x500, 8x1500, 16x2000, seed 1
    python3 bench/pipeline.py --sizes 4x500x200 --seeds 1 2 3  # ROBOTSxSTEPSxLANDMARKS
    python3 bench/pipeline.py --compare OLD_BINARY             # also the defaults of another build
    python3 bench/pipeline.py --reps 3                         # each solve run 3 times, medians

With --compare, the defaults of the other binary (e.g. a build of an older commit) run on the
same scenario right after this one's, and are measured against the same reference.
"""
import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "cfgslam")


def cfgslam(*args, binary=None):
    subprocess.run([binary or BIN, *args], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def read_map(path):
    landmarks = {}
    with open(path) as f:
        for line in f:
            t = line.split()
            if t and t[0] == "VERTEX_XY":
                landmarks[int(t[1])] = (float(t[2]), float(t[3]))
    return landmarks


def largest_difference(a, b):
    common = set(a) & set(b)
    if not common:
        return math.inf
    return max(math.dist(a[k], b[k]) for k in common)


REPS = 1


def solve(scenario, out, name, *flags, binary=None):
    """The map and report of `cfgslam solve`, run REPS times: the report's times are the medians
    (the map is the same bits every time)."""
    m, r = os.path.join(out, name + ".g2o"), os.path.join(out, name + ".json")
    reports = []
    for _ in range(REPS):
        cfgslam("solve", scenario, *flags, "--out", m, "--report", r, binary=binary)
        with open(r) as f:
            reports.append(json.load(f))
    report = reports[-1]
    for key in ("solve_seconds", "critical_path_seconds"):
        if key in report:
            report[key] = statistics.median(x[key] for x in reports)
    return read_map(m), report


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", nargs="+", default=["4x500x200", "8x1500x1200", "16x2000x2000"])
    p.add_argument("--seeds", nargs="+", type=int, default=[1])
    p.add_argument("--paper-up-to", type=int, default=4000, help="robots x steps up to which --paper runs")
    p.add_argument("--compare", help="another cfgslam binary whose defaults run too")
    p.add_argument("--reps", type=int, default=1, help="runs of each solve; times are their medians")
    a = p.parse_args()
    global REPS
    REPS = max(1, a.reps)
    if not os.path.exists(BIN):
        sys.exit(f"{BIN} is missing: run `cargo build --release` first")
    print("| city | seed | run | wall time | x centralized | critical path | x centralized | rounds (refitted) | bytes / raw | from reference | landmark RMSE |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for size in a.sizes:
        robots, steps, landmarks = (int(x) for x in size.split("x"))
        for seed in a.seeds:
            with tempfile.TemporaryDirectory() as out:
                scenario = os.path.join(out, "city")
                cfgslam("simulate", "city", "--robots", str(robots), "--steps", str(steps),
                        "--landmarks", str(landmarks), "--seed", str(seed), "--out", scenario)
                rows = []
                central, c = solve(scenario, out, "central", "--method", "centralized")
                baseline = c["solve_seconds"]
                rows.append(("centralized", central, c, baseline))
                reference = central
                if c.get("error_per_dof", 1.0) > 2.0:
                    inc, ci = solve(scenario, out, "incremental", "--method", "centralized", "--init", "incremental")
                    rows.append(("centralized --init incremental", inc, ci, baseline))
                    if ci["final_error"] < c["final_error"]:
                        reference = inc
                rows.append(("defaults",) + solve(scenario, out, "defaults") + (baseline,))
                if a.compare:
                    rows.append(("defaults, --compare",) + solve(scenario, out, "other", binary=a.compare) + (baseline,))
                if robots * steps <= a.paper_up_to:
                    rows.append(("--paper",) + solve(scenario, out, "paper", "--paper") + (baseline,))
                # Like for like: a robot's work in the critical path runs on one core, so does the
                # centralized solve of these rows (their ratios are to it).
                central1, c1 = solve(scenario, out, "central1", "--method", "centralized", "--threads", "1")
                one_core = c1["solve_seconds"]
                rows.append(("centralized, --threads 1", central1, c1, one_core))
                rows.append(("defaults, --threads 1",) + solve(scenario, out, "defaults1", "--threads", "1") + (one_core,))
                for name, m, r, baseline in rows:
                    wall = r["solve_seconds"]
                    cp = r.get("critical_path_seconds")
                    cp_text = f"{cp:.2f} s | {cp / baseline:.2f}" if cp is not None else " | "
                    rounds = r.get("rounds")
                    refitted = sum(1 for x in rounds[1:] if x.get("refitted")) if rounds else 0
                    rounds_text = f"{len(rounds) - 1} ({refitted})" if rounds else ""
                    sent = r.get("contributed_map_bytes")
                    bytes_text = f"{sent / r['raw_measurement_bytes']:.2f}" if sent is not None else ""
                    d = largest_difference(m, reference)
                    rmse = r.get("landmark_rmse")
                    print(f"| {robots} x {steps}, {landmarks} | {seed} | {name} | {wall:.2f} s | {wall / baseline:.2f} | "
                          f"{cp_text} | {rounds_text} | {bytes_text} | {d:.1e} m | {rmse * 1e3:.1f} mm |", flush=True)


if __name__ == "__main__":
    main()
