#!/usr/bin/env bash
# The known-fragile tests, each run N times with the other tier's load beside it: a pytest
# worker going through the quick tier over and over (what the second xdist worker does in
# the suite). Each run is a pytest of its own; the tally is printed at the end, one line a
# test, for docs/BENCHMARKS.md.
#   bash tools/stress.sh [RUNS] [TEST_ID ...]        (RUNS: 20; the tests: FRAGILE below)
# The load and the test take disjoint ROS domains (each passes for one of two xdist workers).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
python="${WMR_VENV:-$root/.venv}/bin/python"
runs="${1:-20}"
shift || true
FRAGILE=(
  'test/test_firmware.py::test_a_line_rate_flood_neither_starves_the_telemetry_nor_resets_the_board[ping]'
  'test/test_launch.py::test_every_node_exits_within_2_s_of_sigint_under_load_zero_commanded_first'
  'test/test_ros_users.py::test_a_planner_replanning_once_a_second_brings_the_robot_to_its_goal_pose'
  'test/test_ros_users.py::test_a_plan_that_takes_a_second_to_time_is_followed_as_if_timed_at_once'
  'test/test_ros_users.py::test_teleop_drives_the_simulated_base_started_as_the_readme_says'
  'test/test_serial_link.py::test_stop_closes_the_port_once_the_firmware_says_it_acted_on_the_zero'
  'test/test_hil.py::test_stamps_follow_the_firmware_clock_and_wheel_telemetry_has_counts_and_duty'
  'test/test_hil.py::test_ctrl_c_of_the_bridge_beside_two_busy_processes_stops_the_motors_with_its_zero'
)
if [ "$#" -gt 0 ]; then FRAGILE=("$@"); fi
log=$(mktemp -d)
load() {
  while true; do
    PYTEST_XDIST_WORKER=gw1 PYTEST_XDIST_WORKER_COUNT=2 WMR_TEST_TIER=quick \
      "$python" -m pytest -q -p no:cacheprovider -m 'not serial and not firmware' \
      >>"$log/load.txt" 2>&1 || true
  done
}
set -m                    # the load in a process group of its own, ended with it
load &
loader=$!
set +m
trap 'kill -- -"$loader" 2>/dev/null || true' EXIT
sleep 20      # the load under way (its collection done) before the first run
for test in "${FRAGILE[@]}"; do
  passed=0
  start=$(date +%s)
  for run in $(seq 1 "$runs"); do
    if PYTEST_XDIST_WORKER=gw0 PYTEST_XDIST_WORKER_COUNT=2 \
        "$python" -m pytest -q -p no:cacheprovider "$test" >"$log/run.txt" 2>&1; then
      passed=$((passed + 1))
    else
      echo "FAILED run $run of $test:" >&2
      grep -E '^(E |FAILED|ERROR)' "$log/run.txt" | head -20 >&2 || tail -20 "$log/run.txt" >&2
    fi
  done
  echo "$passed/$runs passed in $(( $(date +%s) - start )) s: $test"
done
