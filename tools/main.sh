#!/usr/bin/env bash
# The main job on a new machine: set up what is missing, then run the tracker: the whole ROS 2
# pipeline (trajectory, Kanayama, computed torque, simulated robot) on the figure-eight, as fast
# as the loop runs, printing the metrics and writing out/tracker.json.
# Arguments go to the tracker as ROS arguments, e.g.
#   bash tools/main.sh -p trajectory:=square -p config:=b -p real_time_factor:=1.0
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bash "$root/tools/setup.sh"
mkdir -p "$root/out"
exec "${WMR_VENV:-$root/.venv}/bin/python" -m wmr_control.cli.tracker --ros-args \
  -p trajectory:=figure8 -p real_time_factor:=0.0 -p json:="$root/out/tracker.json" "$@"
