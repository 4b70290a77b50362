#!/usr/bin/env bash
# Measures fleet-agent at a robot's rates: CPU share and resident memory of the agent process
# while examples/robot_rates publishes odometry at 50 Hz, commands at 20 Hz and a 760 x 760
# grid; with --nav2, as a nav2 robot does: TF at 50 Hz (odom -> base) and 20 Hz (map -> odom),
# a 200 x 200 local costmap at 5 Hz and a scan at 10 Hz, the agent measuring d on the costmap,
# goals through the navigate_to_pose action (status, feedback at 10 Hz, the plan at 1 Hz).
# With --floor, it measures instead a bare Zenoh session (with the agent's Zenoh runtimes)
# subscribed to the same topics
# (examples/subscriber_floor): what Zenoh alone costs at those rates.
# With --nav2 --people, a people tracker's 20 people at 10 Hz too (people_msgs/People in odom).
# With --side-by-side, the agent and the bare session at once, subscribed to the same robot:
# both see the same machine at the same moments (the ratio of runs in turns spreads with the
# load of the machine between them), and a last line gives the agent's CPU over the bare
# session's.
# Usage: scripts/measure-agent.sh [--nav2 [--people]] [--floor | --side-by-side] [SECONDS]
#   (default 60)
set -euo pipefail
cd "$(dirname "$0")/.."
mode=""
floor=""
people=""
agent_args=()
while [[ "${1:-}" == --* ]]; do
  case "$1" in
    --nav2) mode=nav2; agent_args=(--distance-from local-costmap) ;;
    --people) people=1 ;;
    --floor) floor=1 ;;
    --side-by-side) floor=both ;;
    *) echo "unknown option $1" >&2; exit 2 ;;
  esac
  shift
done
secs=${1:-60}
if [[ -n "$people" ]]; then
  [[ "$mode" == nav2 ]] || { echo "--people needs --nav2" >&2; exit 2; }
  mode=nav2+people
fi
port=$((20000 + RANDOM % 20000))
cargo build --release -q -p fleet-agent --bin fleet-agent --example robot_rates \
  --example subscriber_floor
bin="${CARGO_TARGET_DIR:-target}/release"
spool=$(mktemp -d)
"$bin/examples/robot_rates" "tcp/127.0.0.1:$port" bot1 "$((secs + 5))" $mode &
robot=$!
sleep 1
pids=(); names=()
if [[ "$floor" != 1 ]]; then
  "$bin/fleet-agent" run --robot bot1 --planner dwa --namespace bot1 --spool "$spool" \
    --connect "tcp/127.0.0.1:$port" --no-multicast-scouting "${agent_args[@]}" &
  pids+=($!); names+=(fleet-agent)
fi
if [[ -n "$floor" ]]; then
  "$bin/examples/subscriber_floor" "tcp/127.0.0.1:$port" bot1 >/dev/null &
  pids+=($!); names+=("Zenoh alone (subscriber_floor)")
fi
sleep 5   # warm-up: connection, first grid, distance field
# CPU time: each thread's time on a CPU in nanoseconds (`/proc/<pid>/task/<tid>/schedstat`),
# read every second, so that a thread ending in between loses at most its last second. The
# user+system clock ticks of `/proc/<pid>/stat` (100 a second) would count 10 to 20 ticks
# for either process over 30 s, charged to whatever ran at each tick: a count that spreads
# by about a quarter from run to run. Without schedstat (a kernel built without it), the ticks.
work=$(mktemp -d)
schedstat=1
for p in "${pids[@]}"; do [[ -r "/proc/$p/task/$p/schedstat" ]] || schedstat=""; done
ticks=$(getconf CLK_TCK)
cpu_ticks() { awk '{print $14 + $15}' "/proc/$1/stat"; }
# Appends every thread of process $1's schedstat line, after its path, to file $2: one
# process a second, not one per thread.
threads() { grep -sH '' /proc/"$1"/task/*/schedstat >> "$2" || true; }
c0=(); for i in "${!pids[@]}"; do
  c0+=("$(cpu_ticks "${pids[$i]}")")
  [[ -n "$schedstat" ]] && threads "${pids[$i]}" "$work/first.$i"
done
t0=$(date +%s.%N)
peak=(); for p in "${pids[@]}"; do peak+=(0); done
for _ in $(seq "$secs"); do
  sleep 1
  for i in "${!pids[@]}"; do
    rss=$(awk '/VmRSS/ {print $2}' "/proc/${pids[$i]}/status")
    (( rss > peak[i] )) && peak[i]=$rss
    [[ -n "$schedstat" ]] && threads "${pids[$i]}" "$work/seen.$i"
  done
done
c1=(); for p in "${pids[@]}"; do c1+=("$(cpu_ticks "$p")"); done
t1=$(date +%s.%N)
for p in "${pids[@]}"; do kill -INT "$p"; done
for p in "${pids[@]}"; do wait "$p" || true; done
kill $robot 2>/dev/null; wait $robot 2>/dev/null || true
rm -rf "$spool"
# Each process's CPU seconds over the run: per thread, the latest time seen less the time at
# the start (nothing for a thread started since); or the ticks.
cpu=()
for i in "${!pids[@]}"; do
  if [[ -n "$schedstat" ]]; then
    cpu+=("$(awk -F '[/:]' '{ split($7, v, " "); ns = v[1] + 0; t = $5 }
      FNR == NR { first[t] = ns; next } ns > last[t] { last[t] = ns }
      END { for (t in last) s += last[t] - first[t]; printf "%.4f", s / 1e9 }' \
      "$work/first.$i" "$work/seen.$i")")
  else
    cpu+=("$(awk -v a="${c0[$i]}" -v b="${c1[$i]}" -v hz="$ticks" 'BEGIN { printf "%.4f", (b - a) / hz }')")
  fi
done
rm -rf "$work"
what=$([[ -n "$schedstat" ]] && echo "on a CPU" || echo "user+system")
for i in "${!pids[@]}"; do
  awk -v cpu="${cpu[$i]}" -v t0="$t0" -v t1="$t1" -v what="$what" \
    -v peak="${peak[$i]}" -v name="${names[$i]}" 'BEGIN {
    wall = t1 - t0;
    printf "%s over %.0f s: %.2f%% of one core (%s %.3f s), peak RSS %.1f MB\n", name, wall, 100 * cpu / wall, what, cpu, peak / 1024 }'
done
if [[ "$floor" == both ]]; then
  awk -v a="${cpu[0]}" -v f="${cpu[1]}" 'BEGIN {
    if (f > 0) printf "side by side: the agent at %.2fx the bare session\n", a / f }'
fi
