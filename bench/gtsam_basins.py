#!/usr/bin/env python3
"""Which optimum GTSAM 4.3 reaches on a graph that cfgslam exported, by three routes.

    python3 bench/gtsam_basins.py GRAPH.g2o [GRAPH2.g2o ...]

Each GRAPH is what `cfgslam solve DIR --method centralized --export-graph GRAPH` writes: the
centralized graph with cfgslam's initial values. For each, GTSAM's
  1. batch Levenberg-Marquardt with its default parameters (at most 100 iterations) from the
     file's initial values,
  2. iSAM2 (default parameters) fed one pose at a time in id order with the factors whose last
     pose it is, each new pose and landmark placed on the current estimate as the file's initial
     values place them (for a chain: dead reckoning, and each landmark from its first sighting);
     then batch LM from iSAM2's estimate,
and prints the error (GTSAM's: half the whitened squared error) and iterations of each. Give the
graph of a scenario whose initial values come from another solve (e.g. a stitched distributed
solution) to see where LM goes from there.
"""
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from compare_gtsam import ensure_venv, read_graph  # noqa: E402


def batch(graph, initial):
    import gtsam

    p = gtsam.LevenbergMarquardtParams()
    opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, p)
    t = time.perf_counter()
    result = opt.optimize()
    return result, opt.iterations(), time.perf_counter() - t


def incremental(graph, initial):
    """iSAM2 over the poses in id order; a factor joins with the last of its poses. A new pose is
    placed as the file's initial values place it relative to the previous pose, a new landmark
    as they place it relative to the pose that first sees it."""
    import gtsam

    isam = gtsam.ISAM2(gtsam.ISAM2Params())
    is_pose = lambda k: gtsam.Symbol(k).chr() == 0  # noqa: E731 (landmarks are symbols 'l')
    poses = sorted(k for k in initial.keys() if is_pose(k))
    by_pose = {p: [] for p in poses}
    for i in range(graph.size()):
        f = graph.at(i)
        by_pose[max(k for k in f.keys() if is_pose(k))].append(f)
    estimate, placed, previous = gtsam.Values(), set(), None
    t = time.perf_counter()
    for pose in poses:
        new_values = gtsam.Values()
        here = initial.atPose2(pose)
        if previous is None:
            new_values.insert(pose, here)
        else:
            before = initial.atPose2(previous)
            new_values.insert(pose, estimate.atPose2(previous).compose(before.between(here)))
        placed.add(pose)
        x_new, x_file = new_values.atPose2(pose), here
        ready = gtsam.NonlinearFactorGraph()
        for f in by_pose[pose]:
            for k in f.keys():
                if k not in placed:
                    new_values.insert(k, x_new.transformFrom(x_file.transformTo(initial.atPoint2(k))))
                    placed.add(k)
            ready.add(f)
        isam.update(ready, new_values)
        estimate = isam.calculateEstimate()
        previous = pose
    return estimate, time.perf_counter() - t


def main():
    ensure_venv()
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    for path in sys.argv[1:]:
        graph, initial, _ = read_graph(path)
        print(f"{path}: {graph.size()} factors, initial error {graph.error(initial):.6g}", flush=True)
        result, iterations, seconds = batch(graph, initial)
        print(f"  batch LM (GTSAM defaults)     error {graph.error(result):.10g}  {iterations} iterations  {seconds:.1f} s",
              flush=True)
        estimate, seconds = incremental(graph, initial)
        print(f"  iSAM2, one pose at a time      error {graph.error(estimate):.10g}  {seconds:.1f} s", flush=True)
        result, iterations, seconds = batch(graph, estimate)
        print(f"  then batch LM                  error {graph.error(result):.10g}  {iterations} iterations  {seconds:.1f} s",
              flush=True)


if __name__ == "__main__":
    main()
