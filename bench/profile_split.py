#!/usr/bin/env python3
"""Where the centralized solve's time goes: `perf record` of one `cfgslam solve --method
centralized`, its samples split into linearisation, assembly, ordering, symbolic and numeric
factorisation, solve, allocation (allocator and the kernel's page faults), reading/writing, rest.

    python3 bench/profile_split.py DIR [--binary target/release/cfgslam] [--binary OTHER ...]

Each binary (e.g. a build of an older commit) gets one column, so a change is measured before
and after on the same scenario in one run. Needs `perf` (Debian's linux-perf) and a binary
with symbols (the release profile keeps them). Percentages are of the whole process's samples;
the last row gives the process's CPU time.
"""
import argparse
import os
import re
import subprocess
import tempfile

# First match wins: (category, regex on the symbol).
CATEGORIES = [
    # The supernodal factorisation's dense kernels too (faer's matmul and Cholesky of a supernode,
    # pulp's SIMD loops, gemm's microkernels): a centralized solve uses them nowhere else.
    ("numeric factorisation", r"factorize_simplicial_numeric|factorize_supernodal_numeric|ereach|permute_self_adjoint"
                              r"|pulp::|gemm|faer::linalg::(matmul|cholesky|triangular)"),
    ("symbolic factorisation", r"factorize_simplicial_symbolic|factorize_supernodal_symbolic|prefactorize|etree|column_counts|try_new_from_indices|SymbolicLlt|factorize_symbolic"),
    ("ordering", r"amd::|colamd|Ordering::amd"),
    ("solve", r"solve_in_place|SimplicialLltRef|SupernodalLltRef|back_substitute|unpack"),
    ("assembly", r"SparseNormalEquations|new_from_argsort|for_each_product|for_each_entry"),
    ("linearisation", r"linearize|whiten|evaluate_into|::residual|Variables>::fetch|Values::get|Values::dim|JacobianFactor|relative_point|sincos|atan2|sin_fma|cos_fma|hypot|Evaluation|Values::retract|clone_boxed|JacobianFactor::error|NoiseModel::loss|::error|check_finite"),
    ("allocation", r"^mi_|_mi_|malloc|free|realloc|clear_page|page_fault|memset|memmove|memcpy|raw_vec|finish_grow|RawMat|alloc::"),
    ("reading and writing", r"parse|SplitWhitespace|from_str|dec2flt|fmt::|write|read_to|Scenario::load|io::"),
]


def profile(binary, scenario, tmp):
    data = os.path.join(tmp, "perf.data")
    subprocess.run(["perf", "record", "-q", "-o", data, binary, "solve", scenario, "--method", "centralized",
                    "--out", os.path.join(tmp, "map.g2o")], check=True, capture_output=True)
    out = subprocess.run(["perf", "report", "-i", data, "--no-children", "--stdio", "--sort", "symbol",
                          "--percent-limit", "0"], check=True, capture_output=True, text=True).stdout
    # cpu-clock counts nanoseconds.
    cpu_ms = int(re.search(r"Event count \(approx\.\): (\d+)", out).group(1)) / 1e6
    split = {c: 0.0 for c, _ in CATEGORIES}
    split["rest"] = 0.0
    for line in out.splitlines():
        m = re.match(r"\s+([\d.]+)%\s+\[[.k]\]\s+(.*)", line)
        if not m:
            continue
        pct, sym = float(m.group(1)), m.group(2)
        for c, rx in CATEGORIES:
            if re.search(rx, sym):
                split[c] += pct
                break
        else:
            split["rest"] += pct
    return split, cpu_ms


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario")
    ap.add_argument("--binary", action="append", help="cfgslam binaries to compare (default target/release/cfgslam)")
    a = ap.parse_args()
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    binaries = a.binary or [os.path.join(root, "target", "release", "cfgslam")]
    tmp = tempfile.mkdtemp(prefix="profile_split_")
    columns = [profile(b, a.scenario, tmp) for b in binaries]
    print(f"{'share of samples':<24}" + "".join(f" {os.path.relpath(b)[-28:]:>28}" for b in binaries))
    for c in [c for c, _ in CATEGORIES] + ["rest"]:
        print(f"{c:<24}" + "".join(f" {split[c]:>27.1f}%" for split, _ in columns))
    print(f"{'CPU time (ms)':<24}" + "".join(f" {n:>28.0f}" for _, n in columns))


if __name__ == "__main__":
    main()
