#!/usr/bin/env bash
# End-to-end scale check of the CLI (issue 12): simulate 100k and 1M probe poses (UR10e DH,
# 100 / 1000 series x 1000 poses) and time `kincal calibrate` with /usr/bin/time -v (wall,
# CPU, peak RSS). Usage: bash benches/scale_cli.sh [WORKDIR] (default: a temporary directory).
# Needs `cargo build --release` first. Set RAYON_NUM_THREADS=1 to compare thread counts.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
bin="$root/target/release/kincal"
work="${1:-$(mktemp -d)}"
mkdir -p "$work"
for series in 100 1000; do
  spec="$work/spec$series.yaml"
  sed -e "s/^points: 3/points: $series/" -e "s/^poses_per_point: 21/poses_per_point: 1000/" \
      -e "s#\.\./\.\./robots#$root/robots#" \
      -e "s#dh: ur10e-paper-identified#dh: $root/configs/sim/ur10e-paper-identified#" \
      "$root/configs/sim/ur10e-paper.yaml" > "$spec"
  if [ ! -f "$work/sim$series/config.yaml" ]; then
    echo "== simulate $series x 1000"
    /usr/bin/time -f "   wall %e s, cpu %U+%S s, peak RSS %M kB" \
      "$bin" simulate "$spec" --out "$work/sim$series" --quiet
  fi
  echo "== calibrate $series x 1000 poses"
  /usr/bin/time -f "   wall %e s, cpu %U+%S s, peak RSS %M kB" \
    "$bin" calibrate "$work/sim$series/config.yaml" --out "$work/out$series" --quiet
done
