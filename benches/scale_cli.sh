#!/usr/bin/env bash
# End-to-end scale check of the CLI (issue 12): simulate 1k, 10k, 100k and 1M probe poses
# (UR10e DH, 1 / 10 / 100 / 1000 series x 1000 poses; 10M = 10000 series with
# KINCAL_SCALE_10M=1) and time `kincal calibrate` with /usr/bin/time (wall, CPU, peak RSS).
# Prints one table: per size the simulate and calibrate wall and peak RSS, and the growth
# exponent of the calibrate wall time vs poses between consecutive sizes
# (log(t2/t1) / log(n2/n1); 1 = linear).
# Usage: bash benches/scale_cli.sh [WORKDIR] (default: a temporary directory; the simulated
# data are kept there and reused). Needs `cargo build --release` first. Set
# RAYON_NUM_THREADS=1 to compare thread counts, KINCAL_SCALE_SIZES="1 10 100" to choose the
# sizes (series of 1000 poses). The 10M set is ~1.2 GB of CSV.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
bin="${KINCAL_BIN:-$root/target/release/kincal}"
work="${1:-$(mktemp -d)}"
mkdir -p "$work"
sizes="${KINCAL_SCALE_SIZES:-1 10 100 1000}"
if [ "${KINCAL_SCALE_10M:-0}" = 1 ]; then
  sizes="$sizes 10000"
fi
timed() { # command...: runs it under /usr/bin/time, sets $wall (s) and $rss (kB); fails with it
  local t
  t="$(mktemp)"
  if ! /usr/bin/time -f "%e %M" -o "$t" "$@" > /dev/null; then
    echo "failed: $*" >&2
    cat "$t" >&2
    rm -f "$t"
    exit 1
  fi
  read -r wall rss < "$t"
  rm -f "$t"
}
table="$work/scale_table.txt"
printf "%10s %12s %12s %13s %13s %9s\n" poses "sim wall s" "sim RSS MB" "calib wall s" "calib RSS MB" exponent > "$table"
prev_n=""
prev_t=""
for series in $sizes; do
  spec="$work/spec$series.yaml"
  sed -e "s/^points: 3/points: $series/" -e "s/^poses_per_point: 21/poses_per_point: 1000/" \
      -e "s#\.\./\.\./robots#$root/robots#" \
      -e "s#dh: ur10e-paper-identified#dh: $root/configs/sim/ur10e-paper-identified#" \
      "$root/configs/sim/ur10e-paper.yaml" > "$spec"
  sim_wall="-"
  sim_rss="-"
  if [ ! -f "$work/sim$series/config.yaml" ]; then
    echo "== simulate $series x 1000" >&2
    timed "$bin" simulate "$spec" --out "$work/sim$series" --quiet
    sim_wall="$wall"
    sim_rss=$((rss / 1024))
  fi
  echo "== calibrate $series x 1000 poses" >&2
  timed "$bin" calibrate "$work/sim$series/config.yaml" --out "$work/out$series" --quiet
  n=$((series * 1000))
  exponent="-"
  if [ -n "$prev_n" ]; then
    exponent="$(awk -v t1="$prev_t" -v t2="$wall" -v n1="$prev_n" -v n2="$n" \
      'BEGIN { if (t1 > 0) printf "%.2f", log(t2 / t1) / log(n2 / n1); else print "-" }')"
  fi
  printf "%10d %12s %12s %13s %13d %9s\n" "$n" "$sim_wall" "$sim_rss" "$wall" $((rss / 1024)) "$exponent" >> "$table"
  prev_n="$n"
  prev_t="$wall"
done
cat "$table"
