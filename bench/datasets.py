#!/usr/bin/env python3
"""Victoria Park and DLR cut into K robots: the team's map against the centralized optima.

    python3 bench/datasets.py [--data ../shared/data] [--robots 1 2 4 8] [--sets vp vp-cartesian dlr dlr-clean dlr-split dlr-reject]

For each data set and K this script runs `cfgslam import ... --robots K`, then
  1. `cfgslam solve D --method centralized` from the files' dead reckoning,
  2. `cfgslam solve D` (the distributed defaults), with the centralized objective at the team's
     solution (`centralized_error` of the report) and its trajectories,
  3. `cfgslam solve D --method centralized` started from the team's solution (trajectories and
     landmarks written into the robot files as initial values),
and takes as the cut scenario's centralized optimum the lower of 1 and 3. The whole file's best
optimum is the K = 1 centralized solve started from the largest K's team solution (the cut
scenario's frame is the whole file's: the first segment starts at pose 0). Every LM may take
1000 iterations. Rows: K, the centralized objective from dead reckoning and at the optimum,
the team's objective, the team's largest landmark difference from the cut scenario's optimum,
the landmark RMSE against the whole file's best optimum (both in the first robot's frame, no
alignment), bytes against raw, the team's wall time and critical path, the centralized wall
time; for DLR also the ATE of the team's trajectories against the data set's reference
trajectory (an estimate, not measured truth; after SE(2) alignment). `dlr-reject` (not run by
default) solves DLR's teams with `--reject-associations` and lists the copies released.
"""
import argparse
import glob
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from pipeline import BIN, largest_difference, read_map  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ITERATIONS = "1000"


def run(*args):
    t = time.perf_counter()
    subprocess.run([BIN, *args], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t


def read_poses(path):
    poses = {}
    for line in open(path):
        t = line.split()
        if t and t[0] == "VERTEX_SE2":
            poses[int(t[1])] = tuple(map(float, t[2:5]))
    return poses


def compose(a, b):
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2])


def inverse(a):
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2])


def apply(a, p):
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * p[0] - s * p[1], a[1] + s * p[0] + c * p[1])


def seeded(scenario, team_map, trajectory_dir, out):
    """A copy of `scenario` whose robot files start at the team's solution, in each robot's frame."""
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(scenario, out)
    landmarks = read_map(team_map)
    for path in glob.glob(os.path.join(out, "robot_*.g2o")):
        name = os.path.basename(path)[len("robot_"):-len(".g2o")]
        trajectory = read_poses(os.path.join(trajectory_dir, f"trajectory_{name}.g2o"))
        lines = open(path).read().splitlines()
        fix = next(int(l.split()[1]) for l in lines if l.startswith("FIX "))
        to_local = inverse(trajectory[fix])
        seen = set()
        with open(path, "w") as f:
            for l in lines:
                t = l.split()
                if t and t[0] == "VERTEX_SE2":
                    x = compose(to_local, trajectory[int(t[1])])
                    f.write(f"VERTEX_SE2 {t[1]} {x[0]!r} {x[1]!r} {x[2]!r}\n")
                    continue
                if t and t[0] in ("BR", "EDGE_SE2_XY"):
                    seen.add(int(t[2]))
                f.write(l + "\n")
            for j in sorted(seen & set(landmarks)):
                p = apply(to_local, landmarks[j])
                f.write(f"VERTEX_XY {j} {p[0]!r} {p[1]!r}\n")


def centralized(scenario, out):
    """A centralized solve; (wall seconds, final error, map file)."""
    seconds = run("solve", scenario, "--method", "centralized", "--max-iterations", ITERATIONS,
                  "--out", out + ".g2o", "--report", out + ".json")
    return seconds, json.load(open(out + ".json"))["final_error"], out + ".g2o"


def rmse(a, b):
    common = sorted(set(a) & set(b))
    return math.sqrt(sum(math.dist(a[k], b[k]) ** 2 for k in common) / len(common))


def ate(estimate, reference):
    """Pose RMSE after the least-squares SE(2) alignment of estimate onto reference."""
    ids = sorted(set(estimate) & set(reference))
    a = [estimate[i][:2] for i in ids]
    b = [reference[i][:2] for i in ids]
    n = len(ids)
    ma = (sum(p[0] for p in a) / n, sum(p[1] for p in a) / n)
    mb = (sum(p[0] for p in b) / n, sum(p[1] for p in b) / n)
    sxx = sum((p[0] - ma[0]) * (q[0] - mb[0]) + (p[1] - ma[1]) * (q[1] - mb[1]) for p, q in zip(a, b))
    sxy = sum((p[0] - ma[0]) * (q[1] - mb[1]) - (p[1] - ma[1]) * (q[0] - mb[0]) for p, q in zip(a, b))
    th = math.atan2(sxy, sxx)
    c, s = math.cos(th), math.sin(th)
    err = 0.0
    for p, q in zip(a, b):
        x, y = p[0] - ma[0], p[1] - ma[1]
        err += (c * x - s * y + mb[0] - q[0]) ** 2 + (s * x + c * y + mb[1] - q[1]) ** 2
    return math.sqrt(err / n)


def poses_in(directory, prefix):
    """Every robot's poses from the `PREFIX*.g2o` files in `directory` (`truth_`: the scenario's
    reference; `trajectory_`: what `cfgslam solve --trajectories` wrote)."""
    poses = {}
    for path in glob.glob(os.path.join(directory, prefix + "*.g2o")):
        poses.update(read_poses(path))
    return poses


def rejection(tmp, source, robots):
    """DLR's association errors found by the team: `cfgslam solve --reject-associations` per K,
    the copies it released (robot:landmark), and the ATE against the reference estimate."""
    print(f"{'K':>2} {'released (robot:landmark)':<44} {'ATE (m)':>8} {'team (s)':>8}")
    for k in sorted(r for r in robots if r > 1):
        d = os.path.join(tmp, f"dlr-reject{k}")
        run("import", *source, "--robots", str(k), "--out", d)
        s = run("solve", d, "--reject-associations", "--max-iterations", ITERATIONS, "--out", d + "_d.g2o",
                "--report", d + "_d.json", "--trajectories", d + "_traj")
        r = json.load(open(d + "_d.json"))
        released = " ".join(f"{x['robot']}:{x['landmark']}" for x in r["rejected_associations"])
        error = ate(poses_in(d + "_traj", "trajectory_"), poses_in(d, "truth_"))
        print(f"{k:>2} {released:<44} {error:>8.3f} {s:>8.2f}", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=os.path.join(ROOT, "..", "shared", "data"))
    ap.add_argument("--robots", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--sets", nargs="+", default=["vp", "vp-cartesian", "dlr", "dlr-clean", "dlr-split"])
    a = ap.parse_args()
    if not os.path.exists(BIN):
        subprocess.check_call(["cargo", "build", "--release", "-q"], cwd=ROOT)
    tmp = tempfile.mkdtemp(prefix="datasets_")
    sources = {
        "vp": ["victoria-park", os.path.join(a.data, "victoria_park", "victoria_park.txt")],
        "vp-cartesian": ["victoria-park", os.path.join(a.data, "victoria_park", "victoria_park.txt"), "--cartesian"],
        "dlr": ["dlr", os.path.join(a.data, "dlr_spatial_cognition", "map.circles.txt")],
        "dlr-clean": ["dlr", os.path.join(a.data, "dlr_spatial_cognition", "map.circles.txt"), "--drop-misassociated"],
        "dlr-split": ["dlr", os.path.join(a.data, "dlr_spatial_cognition", "map.circles.txt"), "--split-ids", "0.5"],
    }
    for name in a.sets:
        print(f"\n{name}")
        if name == "dlr-reject":
            rejection(tmp, sources["dlr"], a.robots)
            continue
        rows = {}
        for k in sorted(set(a.robots) | {1}):
            d = os.path.join(tmp, f"{name}{k}")
            run("import", *sources[name], "--robots", str(k), "--out", d)
            row = {"k": k}
            row["c_s"], row["c_dr"], c_map = centralized(d, d + "_c")
            row["best"], row["best_map"] = row["c_dr"], c_map
            if k > 1:
                t0 = time.perf_counter()
                run("solve", d, "--max-iterations", ITERATIONS, "--out", d + "_d.g2o", "--report", d + "_d.json",
                    "--trajectories", d + "_traj")
                row["d_s"] = time.perf_counter() - t0
                r = json.load(open(d + "_d.json"))
                row.update(team=r["centralized_error"], bytes=r["contributed_map_bytes"] / r["raw_measurement_bytes"],
                           critical=r["critical_path_seconds"], d_map=d + "_d.g2o", traj=d + "_traj")
                seeded(d, d + "_d.g2o", d + "_traj", d + "_seeded")
                _, e, m = centralized(d + "_seeded", d + "_cs")
                if e < row["best"]:
                    row["best"], row["best_map"] = e, m
                row["diff"] = largest_difference(read_map(row["best_map"]), read_map(d + "_d.g2o"))
                if glob.glob(os.path.join(d, "truth_*.g2o")):
                    row["ate"] = ate(poses_in(d + "_traj", "trajectory_"), poses_in(d, "truth_"))
            rows[k] = row
        # The whole file's best optimum: K = 1 from the largest K's team solution.
        largest = max(rows)
        whole = os.path.join(tmp, f"{name}1")
        if largest > 1:
            # The K = 1 file names its one robot seg1; the team's trajectories are per segment.
            merged = poses_in(rows[largest]["traj"], "trajectory_")
            os.makedirs(whole + "_whole_traj", exist_ok=True)
            with open(os.path.join(whole + "_whole_traj", "trajectory_seg1.g2o"), "w") as f:
                for i, x in sorted(merged.items()):
                    f.write(f"VERTEX_SE2 {i} {x[0]!r} {x[1]!r} {x[2]!r}\n")
            seeded(whole, rows[largest]["d_map"], whole + "_whole_traj", whole + "_seeded")
            _, e, m = centralized(whole + "_seeded", whole + "_cs")
            if e < rows[1]["best"]:
                rows[1]["best"], rows[1]["best_map"] = e, m
        best_whole = read_map(rows[1]["best_map"])
        print(f"whole file: centralized LM from dead reckoning {rows[1]['c_dr']:.6g}, best optimum {rows[1]['best']:.10g}")
        head = (f"{'K':>2} {'LM from DR':>12} {'optimum':>14} {'team':>14} {'team-opt (m)':>12} {'vs whole (m)':>12} "
                f"{'bytes/raw':>9} {'team (s)':>8} {'crit (s)':>8} {'central (s)':>11}")
        if name.startswith("dlr"):
            head += f" {'ATE (m)':>8}"
        print(head)
        for k, r in sorted(rows.items()):
            if k == 1:
                continue
            line = (f"{k:>2} {r['c_dr']:>12.6g} {r['best']:>14.10g} {r['team']:>14.10g} {r['diff']:>12.2e} "
                    f"{rmse(read_map(r['d_map']), best_whole):>12.3f} {r['bytes']:>9.2f} {r['d_s']:>8.2f} "
                    f"{r['critical']:>8.2f} {r['c_s']:>11.2f}")
            if "ate" in r:
                line += f" {r['ate']:>8.3f}"
            print(line, flush=True)


if __name__ == "__main__":
    main()
