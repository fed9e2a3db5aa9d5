#!/usr/bin/env bash
# The whole test suite on a new machine: set up what is missing, then run pytest.
# Arguments, if any, go to pytest (e.g. `bash tools/test.sh -k kanayama`).
# `bash tools/test.sh --quick [...]`: the daily loop, every test that needs neither real time
# (marked serial) nor the firmware (marked firmware), two at a time.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bash "$root/tools/setup.sh"
cd "$root"
python="${WMR_VENV:-$root/.venv}/bin/python"
if [ "${1:-}" = "--quick" ]; then
  shift
  # firmware_helpers refuses to build or start the firmware in this tier: an unmarked test
  # that needs it fails here, named, instead of slowing the loop.
  WMR_TEST_TIER=quick exec "$python" -m pytest -q -p no:cacheprovider -n 2 \
    -m 'not serial and not firmware' "$@"
fi
# Two at a time (pytest-xdist; each test has a ROS domain of its own), then the tests marked
# serial alone: they measure real time against a simulator that a second test would slow.
# Exit 5 (no test selected, e.g. by -k) is fine for either part, not for both.
set +e
"$python" -m pytest -q -p no:cacheprovider -n 2 -m 'not serial' "$@"
parallel=$?
"$python" -m pytest -q -p no:cacheprovider -m serial "$@"
alone=$?
set -e
for code in "$parallel" "$alone"; do
  if [ "$code" -ne 0 ] && [ "$code" -ne 5 ]; then exit "$code"; fi
done
if [ "$parallel" -eq 5 ] && [ "$alone" -eq 5 ]; then exit 5; fi
exit 0
