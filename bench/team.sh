#!/usr/bin/env bash
# A real team against the simulated run: for each scenario, `cfgslam team` (one process per
# robot over zenoh on loopback) and `cfgslam run` (the same robots in one process over the
# simulated network), both with the defaults and a complete network. Prints wall time, the
# protocol's bytes (the messages themselves), the bytes handed to zenoh (frames), the bytes the
# kernel sent on loopback (TCP/IP, zenoh's own framing and keep-alives included; inside a fresh
# network namespace when `unshare -n` works, so nothing else is counted), the largest peak
# memory of a robot process, and the largest distance of a robot's map from the offline solve.
#
# Usage: bench/team.sh [OUT]     (OUT defaults to /tmp/cfgslam-team-bench)
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q
B=$PWD/target/release/cfgslam
OUT=${1:-/tmp/cfgslam-team-bench}
rm -rf "$OUT" && mkdir -p "$OUT"
$B simulate box --seed 1 --out "$OUT/box" > /dev/null
$B simulate city --robots 8 --steps 500 --landmarks 400 --seed 1 --out "$OUT/city8x500" > /dev/null

team() { # NAME DIR TEAM_FLAGS...
  local name=$1 dir=$2; shift 2
  local run="$B team $dir --out $OUT/$name $* > $OUT/$name.table 2> $OUT/$name.log"
  if unshare -n true 2> /dev/null; then
    unshare -n bash -c "ip link set lo up; a=\$(awk '/lo:/{print \$10}' /proc/net/dev); $run; \
      b=\$(awk '/lo:/{print \$10}' /proc/net/dev); echo \$((b-a)) > $OUT/$name.loopback"
  else
    bash -c "$run"; echo "-" > "$OUT/$name.loopback"
  fi
  python3 - "$OUT/$name" "$(cat "$OUT/$name.loopback")" "$(tail -1 "$OUT/$name.table")" <<'PY'
import glob, json, re, sys
d, loopback, last = sys.argv[1], sys.argv[2], sys.argv[3]
st = [json.load(open(f)) for f in sorted(glob.glob(d + "/status_*.json"))]
wall = re.search(r"in ([0-9.]+) s", last).group(1)
off = re.search(r"offline solve: ([0-9.e+-]+) m", last)
print(f"{d.split('/')[-1]:<16} team {wall:>6} s  protocol {sum(s['protocol']['bytes_sent'] for s in st):>11,} B"
      f"  frames {sum(s['transport']['bytes_sent'] for s in st):>11,} B  loopback {loopback:>11} B"
      f"  peak {max(s['peak_rss_kib'] or 0 for s in st) / 1024:.0f} MiB"
      f"  rounds {max(s['feedback_rounds'] for s in st)}  from offline {off.group(1) if off else '-'} m")
PY
}
sim() { # NAME DIR
  local line
  line=$($B run "$2" --out "$OUT/$1-sim" 2>&1 | grep "bytes sent in all")
  echo "$1 (simulated run): $line"
}
team box "$OUT/box"
team box-chain-tls "$OUT/box" --topology chain --tls
sim box "$OUT/box"
team city8x500 "$OUT/city8x500"
sim city8x500 "$OUT/city8x500"
