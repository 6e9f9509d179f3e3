#!/usr/bin/env python3
"""Side-by-side: cfgslam's centralized Levenberg-Marquardt against GTSAM 4.3's, same input.

For each scenario directory (docs/FORMAT.md) this script
  1. asks `cfgslam solve DIR --method centralized --export-graph G` to write the centralized graph
     exactly as cfgslam builds it (same factors, noise, anchor FIX and initial values, one file),
  2. builds the same graph in GTSAM from that file and runs its LevenbergMarquardtOptimizer with
     the settings cfgslam uses (relative error tol 1e-10, absolute 1e-12, at most 100
     iterations or --max-iterations N, initial lambda 1e-5, lambda factor 10; GTSAM's defaults
     otherwise: COLAMD, multifrontal Cholesky),
  3. times GTSAM's optimize() and cfgslam's optimiser ("optimize_seconds" of its JSON report),
     several repetitions, and prints the medians, the ratio (ours / GTSAM), both final errors and
     the largest landmark difference between the two solutions,
  4. times the whole process too: `cfgslam solve --threads 1` (read, build, optimise, write; and
     with `--threads 2` as its own column, the same results) against GTSAM's
     read + build + optimize (a Python loop over the file builds the graph: GTSAM has no C++
     reader of these lines; for a pose graph its C++ readG2o of the original file is timed too),
  5. with --peers, solves the same exported graph with factrs 0.3 and tiny-solver 0.18 (the crate
     bench/peers, built on first use: cfgslam's own residuals from the same start, the same
     stopping rule, each library's own autodiff and sparse Cholesky), whole process and
     optimiser, and cfgslam's objective at each one's solution.

It creates its own virtualenv (bench/.venv) with gtsam==4.3.0 and numpy on first use.

    python3 bench/compare_gtsam.py [--reps 3] DIR [DIR ...]
    python3 bench/compare_gtsam.py --simulate-city      # city at four sizes, up to 16 x 2000
    python3 bench/compare_gtsam.py --simulate-single    # one robot: 5k poses / ~500 landmarks, 20k / ~2k
    python3 bench/compare_gtsam.py --peers --simulate-city   # ... and factrs, tiny-solver
    python3 bench/compare_gtsam.py --pose-graphs ../shared/data/pose_graphs_2d   # M3500, Intel, MIT, CSAIL

Every library minimises the same objective: GTSAM's BetweenFactorPose2 measures a relative
pose's error by Pose2's Logmap, and so do cfgslam (`--pose-error logmap`) and the peers
(`--logmap`). `--pose-error coordinates` compares cfgslam's default (the error pose's
coordinates, as g2o's EdgeSE2) instead; each solution is also evaluated in the other's objective.
A pose graph (`cfgslam import g2o`) has no landmarks: its rows compare the final costs only.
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
# How cfgslam's and the peers' pose factors measure their errors (--pose-error).
POSE_ERROR = "logmap"
# Every library's iteration cap (--max-iterations).
MAX_ITERATIONS = 100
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
        p.setMaxIterations(MAX_ITERATIONS)
        p.setlambdaInitial(1e-5)
        p.setlambdaFactor(10.0)
        opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, p)
        t0 = time.perf_counter()
        result = opt.optimize()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result, graph.error(initial), graph.error(result)


def gtsam_solution_in_our_objective(scenario, result, tmp):
    """For a one-robot scenario (a pose graph, whose frame is the global one): cfgslam's
    objective at GTSAM's solution, from a copy of the scenario started there, poses and landmarks
    (the initial error of a solve of one iteration). NaN for a team."""
    import gtsam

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
            elif f and f[0] == "VERTEX_XY" and result.exists(gtsam.symbol("l", int(f[1]))):
                p = result.atPoint2(gtsam.symbol("l", int(f[1])))
                line = f"VERTEX_XY {f[1]} {float(p[0])!r} {float(p[1])!r}\n"
            dst.write(line)
    report = os.path.join(tmp, "gtsam_start.json")
    cfgslam("solve", start, "--method", "centralized", "--pose-error", POSE_ERROR, "--max-iterations", "1", "--out",
            os.path.join(tmp, "gtsam_start.g2o"), "--report", report)
    return json.load(open(report))["initial_error"]


PEERS = ["factrs", "tiny-solver"]


def peers_binary():
    manifest = os.path.join(ROOT, "bench", "peers", "Cargo.toml")
    exe = os.path.join(ROOT, "bench", "peers", "target", "release", "cfgslam-peers")
    if not os.path.exists(exe):
        print("building bench/peers (factrs 0.3, tiny-solver 0.18) ...", flush=True)
        subprocess.check_call(["cargo", "build", "--release", "-q", "--manifest-path", manifest])
    return exe


def timed(cmd, env=None):
    """Runs cmd, returns (wall seconds, stdout)."""
    t0 = time.perf_counter()
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
    return time.perf_counter() - t0, out.stdout


def read_solution(path):
    import gtsam
    import numpy as np

    values = gtsam.Values()
    for line in open(path):
        f = line.split()
        if f[0] == "VERTEX_SE2":
            values.insert(int(f[1]), gtsam.Pose2(*map(float, f[2:5])))
        else:
            values.insert(gtsam.symbol("l", int(f[1])), np.array([float(f[2]), float(f[3])]))
    return values


def run_peer(library, g2o, graph, reps, tmp, threads):
    """The peer's medians over reps (whole process and its phases), its cfgslam objective and its
    solution in GTSAM's."""
    env = dict(os.environ, RAYON_NUM_THREADS=str(threads))
    sol = os.path.join(tmp, f"{library}.sol")
    walls, reports = [], []
    for _ in range(reps):
        logmap = ["--logmap"] if POSE_ERROR == "logmap" else []
        wall, out = timed([peers_binary(), library, g2o, "--solution", sol, "--max-iterations", str(MAX_ITERATIONS), *logmap],
                          env)
        walls.append(wall)
        reports.append(json.loads(out))
    r = reports[-1]
    med = lambda k: statistics.median(x[k] for x in reports)
    return {
        "whole_s": statistics.median(walls), "optimize_s": med("optimize_seconds"),
        "read_build_s": med("read_seconds") + med("build_seconds"), "iterations": r["iterations"],
        "iteration_is": r["iteration_is"], "cost": r["final_cost"], "initial_cost": r["initial_cost"],
        "converged": r["converged"], "in_gtsam": graph.error(read_solution(sol)),
    }


def compare(scenario, reps, tmp, peers=False, original_g2o=None):
    import gtsam
    import numpy as np

    g2o = os.path.join(tmp, "graph.g2o")
    traj = os.path.join(tmp, "trajectories")
    shutil.rmtree(traj, ignore_errors=True)
    cfgslam("solve", scenario, "--method", "centralized", "--pose-error", POSE_ERROR, "--max-iterations", str(MAX_ITERATIONS),
            "--out", os.path.join(tmp, "map.g2o"),
            "--export-graph", g2o, "--trajectories", traj)
    exe = os.path.join(ROOT, "target", "release", "cfgslam")
    # One thread (the comparison's rows) and two (cfgslam's own rows: it linearises on both cores
    # with the same results), alternated.
    ours_times, ours_walls, ours2_times, ours2_walls, report = [], [], [], [], None
    for _ in range(reps):
        for threads, times, walls in ((1, ours_times, ours_walls), (2, ours2_times, ours2_walls)):
            wall, _ = timed([exe, "solve", scenario, "--method", "centralized", "--pose-error", POSE_ERROR, "--threads", str(threads),
                             "--max-iterations", str(MAX_ITERATIONS),
                             "--out", os.path.join(tmp, "map.g2o"), "--report", os.path.join(tmp, "r.json")])
            report = json.load(open(os.path.join(tmp, "r.json")))
            times.append(report["optimize_seconds"])
            walls.append(wall)
    ours_map = {}
    for line in open(os.path.join(tmp, "map.g2o")):
        f = line.split()
        if f and f[0] == "VERTEX_XY":
            ours_map[int(f[1])] = np.array([float(f[2]), float(f[3])])
    reads = []
    for _ in range(reps):
        t0 = time.perf_counter()
        graph, initial, points = read_graph(g2o)
        reads.append(time.perf_counter() - t0)
    t_read = statistics.median(reads)
    t_read_cpp = float("nan")
    if original_g2o:
        cpp = []
        for _ in range(reps):
            t0 = time.perf_counter()
            gtsam.readG2o(original_g2o, False)
            cpp.append(time.perf_counter() - t0)
        t_read_cpp = statistics.median(cpp)
    t_gtsam, result, e0, e1 = run_gtsam(graph, initial, reps)
    common = [j for j in points if j in ours_map]
    # A pose graph has no landmarks: then only the final errors are compared.
    diff = max((np.linalg.norm(result.atPoint2(gtsam.symbol("l", j)) - ours_map[j]) for j in common), default=float("nan"))
    # Our solution under GTSAM's objective (with --pose-error coordinates the two objectives
    # differ by terms of third order in the residuals, so each library's own final error is not
    # comparable; with logmap, the default, they are the same objective).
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
    row = {
        "scenario": os.path.basename(scenario.rstrip("/")), "factors": graph.size(),
        "ours_s": statistics.median(ours_times), "ours_whole_s": statistics.median(ours_walls),
        "ours2_s": statistics.median(ours2_times), "ours2_whole_s": statistics.median(ours2_walls),
        "ours_iterations": report["iterations"], "gtsam_s": t_gtsam, "gtsam_read_s": t_read,
        "gtsam_read_cpp_s": t_read_cpp, "ours_error": report["final_error"], "gtsam_error": e1,
        "initial_error_gtsam": e0, "initial_error_ours": report["initial_error"], "max_landmark_diff_m": diff,
        "ours_under_gtsam": ours_under_gtsam, "gtsam_under_ours": gtsam_under_ours, "peers": {},
    }
    if peers:
        for library in PEERS:
            row["peers"][library] = run_peer(library, g2o, graph, reps, tmp, threads=1)
    return row


def print_rows(rows, peers):
    print()
    print("time (medians; 'whole' is the process: read, build, optimise, write; GTSAM's is its Python read loop + optimize())")
    head = (f"{'scenario':<22} {'factors':>8} {'ours':>8} {'GTSAM':>8} {'ratio':>6} {'ours whole':>10} {'GTSAM whole':>11} {'ratio':>6}"
            f" {'2 threads':>9} {'ratio':>6}")
    if peers:
        head += "".join(f" {p + ' whole':>18} {'ours/' + p:>16}" for p in PEERS)
    print(head)
    for r in rows:
        g_whole = r["gtsam_read_s"] + r["gtsam_s"]
        line = (f"{r['scenario']:<22} {r['factors']:>8} {r['ours_s']:>8.3f} {r['gtsam_s']:>8.3f} {r['ours_s'] / r['gtsam_s']:>6.2f} "
                f"{r['ours_whole_s']:>10.3f} {g_whole:>11.3f} {r['ours_whole_s'] / g_whole:>6.2f}"
                f" {r['ours2_whole_s']:>9.3f} {r['ours2_whole_s'] / g_whole:>6.2f}")
        for p in PEERS if peers else []:
            q = r["peers"][p]
            line += f" {q['whole_s']:>18.3f} {r['ours_whole_s'] / q['whole_s']:>16.2f}"
        print(line)
    print()
    print("optimiser alone and iterations (cfgslam and GTSAM: LM iterations; factrs: its steps; tiny-solver: passes of its loop)")
    head = f"{'scenario':<22} {'ours (it)':>14} {'GTSAM read':>10} {'readG2o (C++)':>13}"
    if peers:
        head += "".join(f" {p + ' opt (it)':>22} {'ratio':>6}" for p in PEERS)
    print(head)
    for r in rows:
        line = f"{r['scenario']:<22} {r['ours_s']:>9.3f} ({r['ours_iterations']:>2}) {r['gtsam_read_s']:>10.3f} {r['gtsam_read_cpp_s']:>13.3f}"
        for p in PEERS if peers else []:
            q = r["peers"][p]
            line += f" {q['optimize_s']:>17.3f} ({q['iterations']:>2}) {r['ours_s'] / q['optimize_s']:>6.2f}"
        print(line)
    print()
    print(f"final cost in cfgslam's objective (pose errors by {POSE_ERROR}; the peers minimise it too) and in GTSAM's (Logmap between factors)")
    head = f"{'scenario':<22} {'ours':>16} {'GTSAM in ours':>16}"
    if peers:
        head += "".join(f" {p:>16}" for p in PEERS)
    head += f" {'GTSAM':>16} {'ours in GTSAM':>16} {'max diff (m)':>12}"
    if peers:
        head += "".join(f" {p + ' in GTSAM':>20}" for p in PEERS)
    print(head)
    for r in rows:
        line = f"{r['scenario']:<22} {r['ours_error']:>16.6f} {r['gtsam_under_ours']:>16.6f}"
        for p in PEERS if peers else []:
            line += f" {r['peers'][p]['cost']:>16.6f}"
        line += f" {r['gtsam_error']:>16.6f} {r['ours_under_gtsam']:>16.6f} {r['max_landmark_diff_m']:>12.2e}"
        for p in PEERS if peers else []:
            line += f" {r['peers'][p]['in_gtsam']:>20.6f}"
        print(line)


CITIES = [(4, 500, 200), (8, 1000, 1000), (8, 1500, 1200), (16, 2000, 2000)]
# One robot, bearing-range: a heading drift of 2 mrad a step (instead of 10) keeps dead reckoning
# in the optimum's basin over 20,000 steps; these landmark counts give about 500 and 2,000 seen
# (520 and 2,122 at seed 3).
SINGLES = [(5000, 700), (20000, 4000)]


def main():
    ensure_venv()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dirs", nargs="*")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1, help="seed of the simulated scenarios")
    ap.add_argument("--simulate-city", action="store_true", help="simulate city 4x500/200, 8x1000/1000, 8x1500/1200, 16x2000/2000 and compare on them")
    ap.add_argument("--simulate-single", action="store_true", help="simulate one robot of 5,000 and of 20,000 steps (bearing-range) and compare on them")
    ap.add_argument("--pose-graphs", metavar="DIR", help="import manhattan, intel, input_INTEL_g2o, MIT and CSAIL from DIR (cfgslam import g2o) and compare on them")
    ap.add_argument("--peers", action="store_true", help="factrs 0.3 and tiny-solver 0.18 too (bench/peers)")
    ap.add_argument("--pose-error", choices=["logmap", "coordinates"], default="logmap",
                    help="how cfgslam and the peers measure pose factors' errors (default logmap: GTSAM's objective)")
    ap.add_argument("--max-iterations", type=int, default=100,
                    help="every library's iteration cap (default 100); a larger one lets each run to its own stopping rule")
    a = ap.parse_args()
    global POSE_ERROR, MAX_ITERATIONS
    POSE_ERROR = a.pose_error
    MAX_ITERATIONS = a.max_iterations
    dirs = [(d, None) for d in a.dirs]
    tmp = tempfile.mkdtemp(prefix="compare_gtsam_")
    seed = ["--seed", str(a.seed)]
    if a.pose_graphs:
        for name in ["manhattan", "intel", "input_INTEL_g2o", "MIT", "CSAIL"]:
            d = os.path.join(tmp, name)
            original = os.path.join(a.pose_graphs, name + ".g2o")
            cfgslam("import", "g2o", original, "--out", d)
            dirs.append((d, original))
    if a.simulate_single:
        for steps, lms in SINGLES:
            d = os.path.join(tmp, f"single_{steps}")
            cfgslam("simulate", "city", "--robots", "1", "--steps", str(steps), "--landmarks", str(lms),
                    "--odometry-theta-sigma", "0.002", "--out", d, *seed)
            dirs.append((d, None))
    if a.simulate_city:
        for robots, steps, lms in CITIES:
            d = os.path.join(tmp, f"city_{robots}x{steps}")
            cfgslam("simulate", "city", "--robots", str(robots), "--steps", str(steps), "--landmarks", str(lms), "--out", d, *seed)
            dirs.append((d, None))
    if not dirs:
        ap.error("give scenario directories, --simulate-city, --simulate-single or --pose-graphs")
    rows = []
    for d, original in dirs:
        r = compare(d, a.reps, tmp, a.peers, original)
        rows.append(r)
        print(f"{r['scenario']}: ours {r['ours_s']:.3f} s ({r['ours_whole_s']:.3f} s whole), GTSAM {r['gtsam_s']:.3f} s "
              f"(+{r['gtsam_read_s']:.3f} s read), " + ", ".join(f"{p} {q['optimize_s']:.3f} s ({q['whole_s']:.3f} s whole)" for p, q in r["peers"].items()),
              flush=True)
    print_rows(rows, a.peers)


if __name__ == "__main__":
    main()
