#!/usr/bin/env bash
# One table of vservo's speed figures, each beside its baseline measured in the same run.
#
#   scripts/bench.sh            # about 5 minutes on a 2-core machine, after a release build
#   scripts/bench.sh --quick    # shorter criterion runs (noisier)
#
# Rows (figure / baseline = ratio):
# - tracker: one feature, 25x25 template, 3 cells x 250 clones, against the exhaustive
#   zero-mean NCC over an 80x80 ROI (the brute-force search it replaces), on this CPU's own path
#   and on the AVX2 path (VSERVO_NO_AVX512=1: what a CPU without AVX-512 runs);
# - renderer: one 640x480 frame of each scene, against the camera's frame period (33.3 ms),
#   and its radiance pass against the per-pixel tracer that pass replaces through a pinhole;
# - chain: `vservo sim`'s simulated seconds per wall second (the real-time factor), against 1;
# - bus: the simulated 6-board v2 sync cycle against the wire minimum of its bytes;
# - control: one control step of each law, against the loop's 5 ms tick at 200 Hz.
#
# The machine's speed varies from day to day, so only the ratios of one run compare; paste
# the table into docs/benchmarks.md with the date it prints.
set -euo pipefail
cd "$(dirname "$0")/.."

measure=3
warm=1
[ "${1:-}" = "--quick" ] && { measure=1; warm=0.5; }
crit=(--output-format bencher --warm-up-time "$warm" --measurement-time "$measure")
log=$(mktemp -d)
trap 'rm -rf "$log"' EXIT

cargo build -q --release -p host
cargo bench -q -p host --no-run >/dev/null 2>&1

# "test NAME ... bench: N ns/iter (+/- M)" -> N (ns) of the first line whose NAME matches.
ns_of() { grep -F "test $2 " "$1" | head -1 | sed -E 's/.*bench: *([0-9,]+) ns\/iter.*/\1/' | tr -d ,; }
us() { awk -v n="$1" 'BEGIN { printf "%.1f µs", n / 1e3 }'; }
ms() { awk -v n="$1" 'BEGIN { printf "%.2f ms", n / 1e6 }'; }
ratio() { awk -v a="$1" -v b="$2" 'BEGIN { if (b > 0) printf "%.2f", a / b; else print "-" }'; }

track="track 1 feature, template 25x25, 3 cells x 250 clones"
ncc="exhaustive zero-mean NCC, 25x25 template over an 80x80 ROI"
cargo bench -q -p vservo-vision --bench vision -- "${crit[@]}" "template 25x25, 3 cells|exhaustive" \
  >"$log/vision" 2>/dev/null
VSERVO_NO_AVX512=1 cargo bench -q -p vservo-vision --bench vision -- "${crit[@]}" \
  "template 25x25, 3 cells|exhaustive" >"$log/vision-avx2" 2>/dev/null
cargo bench -q -p host --bench render -- "${crit[@]}" "^(render|radiance|radiance-traced)/[a-z0-9-]+$" \
  >"$log/render" 2>/dev/null
cargo bench -q -p host --bench control -- "${crit[@]}" "control_step" >"$log/control" 2>/dev/null
cargo bench -q -p vservo-bus --bench bus -- "${crit[@]}" "v2_6_boards_1000000" >"$log/bus" 2>/dev/null
target/release/vservo sim --json >"$log/sim.json"

cpu=$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//')
# a virtual machine's model name can be as bare as "AMD EPYC": the family and model tell its
# generation (AMD family 25 is Zen 3 and Zen 4, 26 is Zen 5)
field() { grep -m1 "^$1[[:space:]]*:" /proc/cpuinfo | cut -d: -f2 | tr -d ' '; }
cpu="$cpu, family $(field 'cpu family') model $(field model)"
flags=$(grep -m1 '^flags' /proc/cpuinfo | tr ' ' '\n' | grep -Ex 'avx2|fma|avx512f|avx512bw|avx512_vnni|avx512vnni' | sort -u | paste -sd' ')
echo "date: $(date -u +%Y-%m-%d), CPU: $cpu ($(nproc) cores; $flags)"
echo "command: scripts/bench.sh $*"
echo
echo "| figure | value | baseline (same run) | ratio |"
echo "|---|---|---|---|"
t=$(ns_of "$log/vision" "$track"); n=$(ns_of "$log/vision" "$ncc")
echo "| tracker, one feature-frame (this CPU's path) | $(us "$t") | exhaustive NCC $(us "$n") | $(ratio "$t" "$n") |"
t=$(ns_of "$log/vision-avx2" "$track"); n=$(ns_of "$log/vision-avx2" "$ncc")
echo "| tracker, one feature-frame (AVX2 path, no AVX-512) | $(us "$t") | exhaustive NCC $(us "$n") | $(ratio "$t" "$n") |"
for scene in planar-translation planar-rotation scene-3d; do
  r=$(ns_of "$log/render" "render/$scene")
  if [ -n "$r" ]; then echo "| renderer, one 640×480 frame, $scene | $(ms "$r") | frame period 33.33 ms | $(ratio "$r" 33333333) |"; fi
done
for scene in planar-translation planar-rotation scene-3d; do
  r=$(ns_of "$log/render" "radiance/$scene"); t=$(ns_of "$log/render" "radiance-traced/$scene")
  if [ -n "$r" ] && [ -n "$t" ]; then echo "| renderer, radiance pass, $scene | $(ms "$r") | per-pixel tracer $(ms "$t") | $(ratio "$r" "$t") |"; fi
done
rtf=$(sed -nE 's/.*"sim_seconds_per_wall_second": *([0-9.eE+-]+).*/\1/p' "$log/sim.json" | head -1)
rtf=$(awk -v x="${rtf:-}" 'BEGIN { if (x == "") print "?"; else printf "%.2f", x }')
echo "| chain, \`vservo sim\` real-time factor | ${rtf:-?}× | real time 1× | ${rtf:-?} |"
b=$(ns_of "$log/bus" "bus_sync_cpu/v2_6_boards_1000000")
wire=$(grep -m1 "v2 sync, 6 boards, 1000000 baud" "$log/bus" | sed -E 's/.*simulated cycle ([0-9.]+) µs, wire minimum ([0-9.]+) µs, ratio ([0-9.]+).*/\1 \2 \3/')
read -r sim_us min_us wratio <<<"${wire:-? ? ?}"
echo "| bus, 6-board v2 sync cycle at 1 Mbaud (simulated wire time) | $sim_us µs | wire minimum $min_us µs | $wratio |"
if [ -n "$b" ]; then echo "| bus, host CPU per simulated sync cycle | $(us "$b") | wire time $sim_us µs | $(ratio "$b" "$(awk -v x="$sim_us" 'BEGIN{print x*1000}')") |"; fi
for law in proportional quasi-newton robust; do
  c=$(ns_of "$log/control" "control_step/$law")
  if [ -n "$c" ]; then echo "| control step, $law | $(us "$c") | loop tick 5 ms (200 Hz) | $(ratio "$c" 5000000) |"; fi
done
