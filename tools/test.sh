#!/usr/bin/env bash
# The whole test suite on a new machine: set up what is missing, then run pytest.
# Arguments, if any, go to pytest (e.g. `bash tools/test.sh -k kanayama`).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bash "$root/tools/setup.sh"
cd "$root"
exec "${WMR_VENV:-$root/.venv}/bin/python" -m pytest -q -p no:cacheprovider "$@"
