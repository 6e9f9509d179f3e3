#!/usr/bin/env bash
# Writes the maps a refactor must keep byte-identical: the four reference scenarios solved by
# every method and merge (the paper's method behind --paper, and the defaults), and asynchronous
# runs on box with loss and a failure.
#
#   bench/snapshot_maps.sh REFERENCE_DIR OUT_DIR [CFGSLAM]
#   (cd OUT_DIR && sha256sum -c ../before.sha256)
#
# REFERENCE_DIR holds box_s1, hallway_s1, tracking_s1 and city_small (tests/data/reference in
# this repository). Prints one sha256 line per map. A binary from before `run --paper` existed
# (its run defaulted to the paper's method) takes RUN_PAPER= (empty).
set -euo pipefail
ref=$1
out=$2
bin=${3:-target/release/cfgslam}
paper=${RUN_PAPER---paper}
mkdir -p "$out"
for s in box_s1 hallway_s1 tracking_s1 city_small; do
  "$bin" solve "$ref/$s" --method centralized --out "$out/$s.centralized.g2o" >/dev/null
  "$bin" solve "$ref/$s" --paper --out "$out/$s.distributed.g2o" >/dev/null
  "$bin" solve "$ref/$s" --paper --backend clarabel --out "$out/$s.clarabel.g2o" >/dev/null
  "$bin" solve "$ref/$s" --paper --backend substitution --keyframes auto --out "$out/$s.substitution-auto.g2o" >/dev/null
  "$bin" solve "$ref/$s" --paper --keyframes 10 --feedback 2 --out "$out/$s.keyframes10-feedback2.g2o" >/dev/null
  "$bin" solve "$ref/$s" --out "$out/$s.defaults.g2o" >/dev/null
done
"$bin" solve "$ref/box_s1" --paper --reject-associations --out "$out/box_s1.reject.g2o" >/dev/null
"$bin" solve "$ref/box_s1" --reject-associations --out "$out/box_s1.defaults-reject.g2o" >/dev/null
"$bin" run "$ref/box_s1" $paper --loss 0.2 --fail r1@40 --seed 3 --out "$out/box_s1.run" >/dev/null
"$bin" run "$ref/box_s1" $paper --loss 0.2 --fail r2@50 --keyframes auto --feedback 2 --out "$out/box_s1.run-auto" >/dev/null
"$bin" run "$ref/box_s1" --loss 0.2 --fail r1@40 --seed 3 --out "$out/box_s1.run.defaults" >/dev/null
(cd "$out" && find . -name '*.g2o' | sort | xargs sha256sum)
