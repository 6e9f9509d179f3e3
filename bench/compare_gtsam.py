#!/usr/bin/env python3
"""Side-by-side: cfgslam's centralized Levenberg-Marquardt against GTSAM 4.3's, same input.

For each scenario directory (docs/FORMAT.md) this script
  1. asks `cfgslam solve DIR --method centralized --export-graph G` to write the centralized graph
     exactly as cfgslam builds it (same factors, noise, anchor FIX and initial values, one file),
  2. builds the same graph in GTSAM from that file and runs its LevenbergMarquardtOptimizer with
     the settings cfgslam uses (relative error tol 1e-10, absolute 1e-12, at most 100
     iterations, initial lambda 1e-5, lambda factor 10; GTSAM's defaults otherwise: COLAMD,
     multifrontal Cholesky),
  3. times GTSAM's optimize() and cfgslam's optimiser ("optimize_seconds" of its JSON report),
     several repetitions, and prints the medians, the ratio (ours / GTSAM), both final errors and
     the largest landmark difference between the two solutions.

It creates its own virtualenv (bench/.venv) with gtsam==4.3.0 and numpy on first use.

    python3 bench/compare_gtsam.py [--reps 3] DIR [DIR ...]
    python3 bench/compare_gtsam.py --simulate-city      # city at three sizes, up to 16 x 2000
    python3 bench/compare_gtsam.py --pose-graphs ../shared/data/pose_graphs_2d   # M3500, Intel, MIT, CSAIL

A pose graph (`cfgslam import g2o`) has no landmarks: its rows compare the final costs only, each
also in the other library's objective (GTSAM's BetweenFactorPose2 measures a residual by Pose2's
Logmap, cfgslam by the relative pose error's coordinates, as g2o's EdgeSE2 does).
"""
import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VENV = os.path.join(ROOT, "bench", ".venv")


def ensure_venv():
    """Re-runs this script inside bench/.venv, creating it (with gtsam and numpy) if needed."""
    py = os.path.join(VENV, "bin", "python")
    if os.path.realpath(sys.prefix) == os.path.realpath(VENV):
        return
    if not os.path.exists(py):
        print("creating bench/.venv with gtsam==4.3.0 and numpy ...", flush=True)
        subprocess.check_call([sys.executable, "-m", "venv", VENV])
        subprocess.check_call([py, "-m", "pip", "install", "-q", "gtsam==4.3.0", "numpy"])
    os.execv(py, [py] + sys.argv)


def cfgslam(*args):
    exe = os.path.join(ROOT, "target", "release", "cfgslam")
    if not os.path.exists(exe):
        subprocess.check_call(["cargo", "build", "--release", "-q"], cwd=ROOT)
    return subprocess.run([exe, *args], check=True, capture_output=True, text=True)


def read_graph(path):
    import gtsam
    import numpy as np

    graph = gtsam.NonlinearFactorGraph()
    initial = gtsam.Values()
    poses, points = set(), set()

    def info3(v):
        a = [float(x) for x in v]
        return np.array([[a[0], a[1], a[2]], [a[1], a[3], a[4]], [a[2], a[4], a[5]]])

    def info2(v):
        a = [float(x) for x in v]
        return np.array([[a[0], a[1]], [a[1], a[2]]])

    def L(j):  # landmark keys apart from pose ids
        return gtsam.symbol("l", j)

    fixed = None
    lines = [l.split() for l in open(path) if l.strip() and not l.startswith("#")]
    for f in lines:
        if f[0] == "VERTEX_SE2":
            initial.insert(int(f[1]), gtsam.Pose2(float(f[2]), float(f[3]), float(f[4])))
            poses.add(int(f[1]))
        elif f[0] == "VERTEX_XY":
            initial.insert(L(int(f[1])), np.array([float(f[2]), float(f[3])]))
            points.add(int(f[1]))
        elif f[0] == "FIX":
            fixed = int(f[1])
    for f in lines:
        t = f[0]
        if t == "EDGE_SE2":
            graph.add(gtsam.BetweenFactorPose2(int(f[1]), int(f[2]), gtsam.Pose2(*map(float, f[3:6])),
                                               gtsam.noiseModel.Gaussian.Information(info3(f[6:12]))))
        elif t == "EDGE_PRIOR_SE2":
            graph.add(gtsam.PriorFactorPose2(int(f[1]), gtsam.Pose2(*map(float, f[2:5])),
                                             gtsam.noiseModel.Gaussian.Information(info3(f[5:11]))))
        elif t == "BR":
            graph.add(gtsam.BearingRangeFactor2D(int(f[1]), L(int(f[2])), gtsam.Rot2(float(f[3])), float(f[4]),
                                                 gtsam.noiseModel.Diagonal.Sigmas(np.array([float(f[5]), float(f[6])]))))
        elif t == "EDGE_XY_XY":
            graph.add(gtsam.BetweenFactorPoint2(L(int(f[1])), L(int(f[2])), np.array([float(f[3]), float(f[4])]),
                                                gtsam.noiseModel.Gaussian.Information(info2(f[5:8]))))
        elif t == "EDGE_PRIOR_XY":
            graph.add(gtsam.PriorFactorPoint2(L(int(f[1])), np.array([float(f[2]), float(f[3])]),
                                              gtsam.noiseModel.Gaussian.Information(info2(f[4:7]))))
        elif t == "EDGE_SE2_XY":
            raise SystemExit(f"{path}: EDGE_SE2_XY has no built-in GTSAM factor; use BR scenarios")
    if fixed is not None:
        graph.add(gtsam.NonlinearEqualityPose2(fixed, initial.atPose2(fixed)))
    return graph, initial, points


def run_gtsam(graph, initial, reps):
    import gtsam

    times, result = [], None
    for _ in range(reps):
        p = gtsam.LevenbergMarquardtParams()
        p.setRelativeErrorTol(1e-10)
        p.setAbsoluteErrorTol(1e-12)
        p.setMaxIterations(100)
        p.setlambdaInitial(1e-5)
        p.setlambdaFactor(10.0)
        opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, p)
        t0 = time.perf_counter()
        result = opt.optimize()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result, graph.error(initial), graph.error(result)


def gtsam_solution_in_our_objective(scenario, result, tmp):
    """For a one-robot scenario (a pose graph, whose frame is the global one): cfgslam's
    objective at GTSAM's solution, from a copy of the scenario started there (the initial error
    of a solve of one iteration). NaN for a team."""
    robots = [f for f in os.listdir(scenario) if f.startswith("robot_")]
    if len(robots) != 1:
        return float("nan")
    start = os.path.join(tmp, "gtsam_start")
    shutil.rmtree(start, ignore_errors=True)
    os.makedirs(start)
    with open(os.path.join(scenario, robots[0])) as src, open(os.path.join(start, robots[0]), "w") as dst:
        for line in src:
            f = line.split()
            if f and f[0] == "VERTEX_SE2":
                p = result.atPose2(10_000_000 + int(f[1]))
                line = f"VERTEX_SE2 {f[1]} {p.x()!r} {p.y()!r} {p.theta()!r}\n"
            dst.write(line)
    report = os.path.join(tmp, "gtsam_start.json")
    cfgslam("solve", start, "--method", "centralized", "--max-iterations", "1", "--out",
            os.path.join(tmp, "gtsam_start.g2o"), "--report", report)
    return json.load(open(report))["initial_error"]


def compare(scenario, reps, tmp):
    import gtsam
    import numpy as np

    g2o = os.path.join(tmp, "graph.g2o")
    ours_times, report = [], None
    for _ in range(reps):
        traj = os.path.join(tmp, "trajectories")
        shutil.rmtree(traj, ignore_errors=True)
        out = cfgslam("solve", scenario, "--method", "centralized", "--out", os.path.join(tmp, "map.g2o"),
                      "--report", os.path.join(tmp, "r.json"), "--export-graph", g2o, "--trajectories", traj)
        report = json.load(open(os.path.join(tmp, "r.json")))
        ours_times.append(report["optimize_seconds"])
    ours_map = {}
    for line in open(os.path.join(tmp, "map.g2o")):
        f = line.split()
        if f and f[0] == "VERTEX_XY":
            ours_map[int(f[1])] = np.array([float(f[2]), float(f[3])])
    graph, initial, points = read_graph(g2o)
    t_gtsam, result, e0, e1 = run_gtsam(graph, initial, reps)
    common = [j for j in points if j in ours_map]
    # A pose graph has no landmarks: then only the final errors are compared.
    diff = max((np.linalg.norm(result.atPoint2(gtsam.symbol("l", j)) - ours_map[j]) for j in common), default=float("nan"))
    # Our solution under GTSAM's objective (its BetweenFactorPose2 measures the residual by
    # Pose2's Logmap, ours by the relative pose's coordinates: the two objectives differ by terms
    # of third order in the residuals, so each library's own final error is not comparable).
    ours_values = gtsam.Values()
    names = sorted(f[len("trajectory_"):-len(".g2o")] for f in os.listdir(traj))
    for r, name in enumerate(names):  # the scenario's robots, in name order, as the export numbers them
        for line in open(os.path.join(traj, f"trajectory_{name}.g2o")):
            f = line.split()
            if f and f[0] == "VERTEX_SE2":
                ours_values.insert((r + 1) * 10_000_000 + int(f[1]), gtsam.Pose2(*map(float, f[2:5])))
    for j, p in ours_map.items():
        ours_values.insert(gtsam.symbol("l", j), p)
    try:
        ours_under_gtsam = graph.error(ours_values)
    except RuntimeError:
        ours_under_gtsam = float("nan")
    gtsam_under_ours = gtsam_solution_in_our_objective(scenario, result, tmp)
    t_ours = statistics.median(ours_times)
    return {
        "scenario": scenario, "factors": graph.size(), "ours_s": t_ours, "gtsam_s": t_gtsam,
        "ratio": t_ours / t_gtsam, "ours_error": report["final_error"], "gtsam_error": e1,
        "initial_error_gtsam": e0, "initial_error_ours": report["initial_error"], "max_landmark_diff_m": diff,
        "ours_under_gtsam": ours_under_gtsam, "gtsam_under_ours": gtsam_under_ours,
    }


def main():
    ensure_venv()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dirs", nargs="*")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--simulate-city", action="store_true", help="simulate city 4x500/200, 8x1000/1000, 16x2000/2000 and compare on them")
    ap.add_argument("--pose-graphs", metavar="DIR", help="import manhattan, intel, input_INTEL_g2o, MIT and CSAIL from DIR (cfgslam import g2o) and compare on them")
    a = ap.parse_args()
    dirs = list(a.dirs)
    tmp = tempfile.mkdtemp(prefix="compare_gtsam_")
    if a.pose_graphs:
        for name in ["manhattan", "intel", "input_INTEL_g2o", "MIT", "CSAIL"]:
            d = os.path.join(tmp, name)
            cfgslam("import", "g2o", os.path.join(a.pose_graphs, name + ".g2o"), "--out", d)
            dirs.append(d)
    if a.simulate_city:
        for robots, steps, lms in [(4, 500, 200), (8, 1000, 1000), (16, 2000, 2000)]:
            d = os.path.join(tmp, f"city_{robots}x{steps}")
            cfgslam("simulate", "city", "--robots", str(robots), "--steps", str(steps), "--landmarks", str(lms), "--out", d)
            dirs.append(d)
    if not dirs:
        ap.error("give scenario directories or --simulate-city")
    print(f"{'scenario':<28} {'factors':>8} {'ours (s)':>9} {'GTSAM (s)':>10} {'ratio':>7} {'our error':>14} {'GTSAM error':>14} "
          f"{'ours in GTSAM':>14} {'GTSAM in ours':>14} {'max diff (m)':>12}")
    for d in dirs:
        r = compare(d, a.reps, tmp)
        rel = (r["ours_under_gtsam"] - r["gtsam_error"]) / max(abs(r["gtsam_error"]), 1e-300)
        print(f"{os.path.basename(d.rstrip('/')):<28} {r['factors']:>8} {r['ours_s']:>9.3f} {r['gtsam_s']:>10.3f} {r['ratio']:>7.2f} "
              f"{r['ours_error']:>14.6f} {r['gtsam_error']:>14.6f} {r['ours_under_gtsam']:>14.6f} {r['gtsam_under_ours']:>14.6f} "
              f"{r['max_landmark_diff_m']:>12.2e}"
              f"  (ours is {rel:+.1e} relative in GTSAM's objective)", flush=True)


if __name__ == "__main__":
    main()
