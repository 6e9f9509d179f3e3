#!/usr/bin/env bash
# Runs every fuzz target for SECONDS (default 600), two at a time, on a working copy of the
# committed seed corpus (new inputs stay out of the repository), and prints each target's
# executions and coverage. A crash or hang is written to fuzz/artifacts/TARGET/; fix it, then
# keep the input as fuzz/regressions/TARGET/<what-it-found> (tests/tests/fuzz_regressions.rs
# replays it on stable).
#
# Usage: fuzz/run.sh [SECONDS] [TARGET...]     (needs the nightly toolchain and cargo-fuzz:
#        rustup toolchain install nightly && cargo install cargo-fuzz)
set -euo pipefail
cd "$(dirname "$0")"
SECONDS_EACH=${1:-600}
shift || true
TARGETS=("$@")
[ ${#TARGETS[@]} -gt 0 ] || TARGETS=(robot_file map_file shared_file node_receive mrclam victoria_park dlr)
WORK=${FUZZ_WORK:-/tmp/cfgslam-fuzz}
mkdir -p "$WORK"
cargo +nightly fuzz build -O
run() {
  local t=$1
  rm -rf "${WORK:?}/$t" && mkdir -p "$WORK/$t" && cp corpus/"$t"/* "$WORK/$t/"
  cargo +nightly fuzz run -O "$t" "$WORK/$t" -- -max_total_time="$SECONDS_EACH" -timeout=10 \
    -rss_limit_mb=2048 -print_final_stats=1 > "$WORK/$t.log" 2>&1 || true
  local execs cov
  execs=$(grep -o 'stat::number_of_executed_units: [0-9]*' "$WORK/$t.log" | awk '{print $2}')
  cov=$(grep -o 'cov: [0-9]*' "$WORK/$t.log" | tail -1 | awk '{print $2}')
  local found="no crash or hang"
  if grep -q 'SUMMARY\|ERROR: libFuzzer' "$WORK/$t.log"; then found="FOUND: see $WORK/$t.log and fuzz/artifacts/$t"; fi
  echo "$t: ${execs:-?} executions in ${SECONDS_EACH} s, coverage ${cov:-?} edges, corpus $(ls "$WORK/$t" | wc -l) inputs; $found"
}
for ((i = 0; i < ${#TARGETS[@]}; i += 2)); do
  run "${TARGETS[i]}" &
  if [ $((i + 1)) -lt ${#TARGETS[@]} ]; then run "${TARGETS[i + 1]}" & fi
  wait
done
