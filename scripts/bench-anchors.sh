#!/usr/bin/env bash
# fleet-eval's performance figures beside their anchors, measured in one go on the machine at
# hand, in one table of ratios:
# - the distance field (4000 x 4000 grids at 2% and 0.01% obstacles, the 760 x 760
#   shopping_mall map, a 200 x 200 local costmap) against OpenCV's exact transform and scipy's, best of several runs each, in a throwaway Python venv
#   created outside the repository (default ~/.cache/fleet-eval/anchors-venv, or
#   $FLEET_ANCHORS_VENV);
# - `fleet-agent evaluate --map` against the same job in Python + OpenCV, as whole processes;
# - live records through Zenoh into the aggregator's archive (benches/ingest.rs) against Zenoh
#   alone on loopback; the archive alone sustained (aggregator/benches/archive.rs: its rate,
#   memory and every record counted back), then in turns with the mcap crate alone writing the
#   same messages with the same settings (15 rounds each, medians);
# - the statistics query's p99 at 1M runs, and the agent at a nav2 robot's rates with the
#   action's feedback and a tracker's 20 people (scripts/measure-agent.sh --nav2 --people),
#   against their budgets; the agent also beside a bare Zenoh
#   session subscribed to the same topics (--floor), in turns (five pairs back to back, the
#   median of their ratios) and side by side (--side-by-side: both at once on one robot,
#   the median of three ratios).
# Usage: scripts/bench-anchors.sh [SUSTAINED_SECONDS]   (the archive's sustained run; default
# 30, the issue's figure is 600). Run it on a quiet machine: it uses every core.
set -euo pipefail
cd "$(dirname "$0")/.."
sustained=${1:-30}
venv=${FLEET_ANCHORS_VENV:-${XDG_CACHE_HOME:-$HOME/.cache}/fleet-eval/anchors-venv}
if [[ ! -x "$venv/bin/python" ]] || ! "$venv/bin/python" -c "import cv2, scipy" 2>/dev/null; then
  echo "creating the Python venv of the anchors in $venv" >&2
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q numpy opencv-python-headless scipy
fi
py="$venv/bin/python"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
figures="$work/figures"
touch "$figures"
"$py" scripts/anchors/make_inputs.py "$work" maps/mrpb/shopping_mall/map.pgm

echo "building (release)" >&2
cargo build --release -q -p fleet-agent --bin fleet-agent
cargo bench -q --no-run -p fleet-tests --bench anchors --bench ingest 2>/dev/null
cargo bench -q --no-run -p fleet-aggregator --bench archive 2>/dev/null
cargo bench -q --no-run -p fleet-core --bench stats 2>/dev/null
bin="${CARGO_TARGET_DIR:-target}/release"

note() { echo "anchor $1 $2 $3" >> "$figures"; }
# The share of CPU time a hypervisor gave other machines (steal, /proc/stat) while the command
# after the name ran, noted under the name: on a shared virtual machine it moves every figure.
stolen() {
  local name=$1 before after
  shift
  before=$(head -1 /proc/stat)
  "$@"
  after=$(head -1 /proc/stat)
  note "steal_$name" "$(awk -v a="$before" -v b="$after" 'BEGIN {
    n = split(a, x, " "); split(b, y, " "); t = 0
    for (i = 2; i <= 9 && i <= n; i++) t += y[i] - x[i]
    printf "%.1f", (t > 0 ? 100 * (y[9] - x[9]) / t : 0) }')" %
}
value() { awk -v k="$1" '$1 == "anchor" && $2 == k { print $3; exit }' "$figures"; }
anchors() { cargo bench -q -p fleet-tests --bench anchors -- "$@" | grep '^anchor' | tee -a "$figures" >&2; }
# The best wall time of $1 runs of the command after it, in seconds.
best_of() {
  local n=$1 best="" t0 t1
  shift
  for _ in $(seq "$n"); do
    t0=$(date +%s.%N)
    "$@" > /dev/null 2>&1
    t1=$(date +%s.%N)
    best=$(awk -v a="$t0" -v b="$t1" -v m="$best" 'BEGIN { t = b - a; print (m == "" || t < m) ? t : m }')
  done
  echo "$best"
}

echo "distance fields" >&2
anchors distance "$work/random_4000.yaml" 10
note ours_4000_ms "$(value distance_ms)" ms
sed -i '/^anchor distance_ms /d' "$figures"
anchors distance "$work/costmap_200.yaml" 300
note ours_200_ms "$(value distance_ms)" ms
sed -i '/^anchor distance_ms /d' "$figures"
anchors distance "$work/open_4000.yaml" 10
note ours_open_ms "$(value distance_ms)" ms
sed -i '/^anchor distance_ms /d' "$figures"
anchors distance "$work/mall_760.yaml" 50
note ours_mall_ms "$(value distance_ms)" ms
"$py" scripts/anchors/distance.py 4000 "$work/random_4000.pgm" 10 | tee -a "$figures" >&2
"$py" scripts/anchors/distance.py 200 "$work/costmap_200.pgm" 300 | tee -a "$figures" >&2
"$py" scripts/anchors/distance.py open "$work/open_4000.pgm" 10 | tee -a "$figures" >&2
"$py" scripts/anchors/distance.py mall "$work/mall_760.pgm" 50 | tee -a "$figures" >&2

echo "whole processes: fleet-agent evaluate --map against Python + OpenCV" >&2
note evaluate_s "$(best_of 5 "$bin/fleet-agent" evaluate --map "$work/random_4000.yaml" "$work/run.txt")" s
note python_evaluate_s "$(best_of 5 "$py" scripts/anchors/evaluate_opencv.py "$work/random_4000.pgm" "$work/run.txt")" s

echo "live records: Zenoh and mcap alone, then fleet-eval's ingest and archive" >&2
anchors zenoh
anchors mcap
ingest=$(cargo bench -q -p fleet-tests --bench ingest | tee -a /dev/stderr | sed -n 's/^ingest:.*: \([0-9]*\) records\/s.*/\1/p')
note ingest_records_per_s "$ingest" records/s
archive_out=$(ARCHIVE_SUSTAINED_SECS=$sustained cargo bench -q -p fleet-aggregator --bench archive | tee -a /dev/stderr)
note archive_records_per_s "$(echo "$archive_out" | sed -n 's/^sustained.* = \([0-9]*\) records\/s.*/\1/p')" records/s
side=$(echo "$archive_out" | grep '^side by side')
note archive_side_records_per_s "$(echo "$side" | sed -n 's/.*: the archive \([0-9]*\) records\/s.*/\1/p')" records/s
note mcap_alone_records_per_s "$(echo "$side" | sed -n 's/.*the mcap crate alone ([^)]*) \([0-9]*\) records\/s.*/\1/p')" records/s
side_ratio=$(echo "$side" | sed -n 's/.*the archive at \([0-9.]*\)x.*/\1/p')
bytes_per_record=$(echo "$archive_out" | sed -n 's/^  files: .*(\([0-9.]*\) bytes\/record).*/\1/p')
rss=$(echo "$archive_out" | sed -n 's/^  RSS: .* \([0-9.]*\) to \([0-9.]*\) MB over.*/\1-\2/p')

echo "statistics at 1M runs" >&2
stolen stats env STATS_RUNS=1000000 cargo bench -q -p fleet-core --bench stats \
  -- no-criterion-bench-matches-this > "$work/stats"
stats=$(tee -a /dev/stderr < "$work/stats")
# The worst p99 of the lines whose first words are $1 (and $2 if given), and the line's
# second word (the query's filter).
worst_p99() {
  echo "$stats" | awk -v a="$1" -v b="${2:-}" '$1 == a && (b == "" || $2 == b) {
    for (i = 1; i < NF; i++) if ($i == "p99" && $(i+1) > m) { m = $(i+1); k = $2 } }
    END { print m, k }'
}
read -r p99 worst_filter < <(worst_p99 query)
read -r grouped_p99 _ < <(worst_p99 group_by=planner,map runs)

# This machine's noise moves both alike, but its load drifts over minutes: pairs taken
# back to back, the first of each pair in turn the agent and the bare session, and the
# median of the pairs' ratios (the medians of each alone are printed beside).
echo "the agent at a nav2 robot's rates with 20 people, and Zenoh alone subscribed to the same topics" >&2
share() { sed -n 's/.*: \([0-9.]*\)% of one core.*/\1/p'; }
ratio() { awk -v a="$1" -v b="$2" 'BEGIN { if (a == "" || b == "" || b == 0) print "-"; else printf "%.2f", a / b }'; }
median() { printf '%s\n' "$@" | sort -g | awk '{ v[NR] = $1 } END { print v[int((NR + 1) / 2)] }'; }
agent_cpus=(); floor_cpus=(); pair_ratios=(); agent_rss=0
agent_run() {
  local out
  out=$(scripts/measure-agent.sh --nav2 --people 30 | tee -a /dev/stderr | tail -1)
  agent_cpus+=("$(echo "$out" | share)")
  agent_rss=$(echo "$out" | sed -n 's/.*peak RSS \([0-9.]*\) MB.*/\1/p' \
    | awk -v m="$agent_rss" '{ print ($1 > m ? $1 : m) }')
}
floor_run() {
  floor_cpus+=("$(scripts/measure-agent.sh --nav2 --people --floor 30 | tee -a /dev/stderr | tail -1 | share)")
}
pairs() {
  for k in 1 2 3 4 5; do
    if (( k % 2 )); then agent_run; floor_run; else floor_run; agent_run; fi
    pair_ratios+=("$(ratio "${agent_cpus[-1]}" "${floor_cpus[-1]}")")
  done
}
stolen agent pairs
cpu=$(median "${agent_cpus[@]}")
floor_cpu=$(median "${floor_cpus[@]}")
# And side by side, both subscribed to one robot at once: the same machine at the same moments.
side_ratios=(); side_agent=(); side_floor=()
side_runs() {
  local out
  for _ in 1 2 3; do
    out=$(scripts/measure-agent.sh --nav2 --people --side-by-side 60 | tee -a /dev/stderr)
    side_agent+=("$(echo "$out" | sed -n 1p | share)")
    side_floor+=("$(echo "$out" | sed -n 2p | share)")
    side_ratios+=("$(echo "$out" | sed -n 's/.*the agent at \([0-9.]*\)x.*/\1/p')")
  done
}
stolen side side_runs

cpus=$(nproc)
model=$(awk -F': ' '/model name/ { print $2; exit }' /proc/cpuinfo)
echo
vector=$(grep -m1 '^flags' /proc/cpuinfo | tr ' ' '\n' | grep -xE 'sse4_2|avx|avx2|fma|bmi2|avx512[a-z]*' | tr '\n' ' ')
echo "fleet-eval beside its anchors on $cpus cores ($model), $(date -u +%Y-%m-%d)"
echo "vector extensions: ${vector:-none of sse4_2 avx avx2 fma bmi2 avx512}" | fold -s -w 100
printf '%-44s %14s %14s %8s  %s\n' "figure" "fleet-eval" "anchor" "ratio" "target"
row() { printf '%-44s %14s %14s %8s  %s\n' "$@"; }
row "distance field 4000x4000 2%, vs OpenCV" "$(value ours_4000_ms) ms" "$(value opencv_4000_ms) ms" \
  "$(ratio "$(value opencv_4000_ms)" "$(value ours_4000_ms)")x" ">= 4x"
row "distance field 4000x4000 0.01%, vs OpenCV" "$(value ours_open_ms) ms" "$(value opencv_open_ms) ms" \
  "$(ratio "$(value opencv_open_ms)" "$(value ours_open_ms)")x" ">= 2x"
row "distance field shopping_mall 760x760" "$(value ours_mall_ms) ms" "$(value opencv_mall_ms) ms" \
  "$(ratio "$(value opencv_mall_ms)" "$(value ours_mall_ms)")x" ">= 2x"
row "distance field 4000x4000 2%, vs scipy" "$(value ours_4000_ms) ms" "$(value scipy_4000_ms) ms" \
  "$(ratio "$(value scipy_4000_ms)" "$(value ours_4000_ms)")x" ""
row "local costmap 200x200 (1 thread), vs OpenCV" "$(value ours_200_ms) ms" "$(value opencv_200_ms) ms" \
  "$(ratio "$(value opencv_200_ms)" "$(value ours_200_ms)")x" ">= 1x"
row "evaluate --map, whole process, vs Python" "$(value evaluate_s) s" "$(value python_evaluate_s) s" \
  "$(ratio "$(value python_evaluate_s)" "$(value evaluate_s)")x" ">= 5x"
row "ingest through Zenoh, vs Zenoh alone" "$(value ingest_records_per_s)/s" "$(value zenoh_records_per_s)/s" \
  "$(ratio "$(value ingest_records_per_s)" "$(value zenoh_records_per_s)")" ">= 2M/s, 0.33"
row "archive ${sustained} s sustained" "$(value archive_records_per_s)/s" "" "" "flat RSS"
row "archive vs mcap alone, in turns (medians)" "$(value archive_side_records_per_s)/s" "$(value mcap_alone_records_per_s)/s" \
  "$side_ratio" ">= 0.9"
row "archive: bytes a record on disk" "$bytes_per_record" "23 (JSON)" \
  "$(ratio "$bytes_per_record" 23)" "<= 0.5"
row "stats query p99 at 1M runs (worst filter)" "$p99 ms" "" "" "< 5 ms"
row "stats group_by=planner,map p99 at 1M runs" "$grouped_p99 ms" "" "" "< 10 ms"
row "agent at nav2 rates + people, vs Zenoh alone" "$cpu%" "$floor_cpu%" "$(median "${pair_ratios[@]}")" \
  "<= 1.5"
row "agent vs Zenoh alone, side by side" "$(median "${side_agent[@]}")%" \
  "$(median "${side_floor[@]}")%" "$(median "${side_ratios[@]}")" "<= 1.5"
row "agent at nav2 rates: peak RSS" "$agent_rss MB" "" "" "< 30 MB"
echo
echo "the costmap: fleet-eval on one thread, OpenCV on every core"
echo "the archive sustained: RSS $rss MB; beside the mcap crate: the median of 15 rounds"
echo "the statistics' worst filter: $worst_filter"
echo "the agent in turns: pairs ${pair_ratios[*]}; the ratio of the medians $(ratio "$cpu" "$floor_cpu")"
echo "the agent side by side: runs ${side_ratios[*]}"
echo "CPU time stolen by the hypervisor: the statistics $(value steal_stats)%," \
  "the agent in turns $(value steal_agent)%, side by side $(value steal_side)%"
