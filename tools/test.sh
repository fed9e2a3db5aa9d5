#!/usr/bin/env bash
# The whole test suite on a new machine: set up what is missing, then run pytest.
# Arguments, if any, go to pytest (e.g. `bash tools/test.sh -k kanayama`).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bash "$root/tools/setup.sh"
cd "$root"
python="${WMR_VENV:-$root/.venv}/bin/python"
pytest=("$python" -m pytest -q -p no:cacheprovider)
# 1. The ROS tests two at a time (pytest-xdist; each test has ROS domains of its own).
# 2. The tests marked serial (they measure real time against a simulator that a second test
#    would slow) with nothing beside them but the pure tier (numpy only: no ROS, no clock)
#    at the lowest CPU priority: the serial tests use about one core of two, and the
#    scheduler gives the pure ones only what they leave. Their report follows the serial's.
# Exit 5 (no test selected, e.g. by -k) is fine for any part, not for all.
set +e
"${pytest[@]}" -n 2 -m 'not serial and not pure' "$@"
ros=$?
pure_log=$(mktemp)
nice -n 19 "${pytest[@]}" -m 'pure and not serial' "$@" > "$pure_log" 2>&1 &
pure_pid=$!
"${pytest[@]}" -m serial "$@"
alone=$?
wait "$pure_pid"
pure=$?
echo '--- the pure tier (run beside the serial tests, nice 19):'
cat "$pure_log"
rm -f "$pure_log"
set -e
codes=("$ros" "$alone" "$pure")
for code in "${codes[@]}"; do
  if [ "$code" -ne 0 ] && [ "$code" -ne 5 ]; then exit "$code"; fi
done
if [ "$ros" -eq 5 ] && [ "$alone" -eq 5 ] && [ "$pure" -eq 5 ]; then exit 5; fi
exit 0
