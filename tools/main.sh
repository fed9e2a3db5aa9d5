#!/usr/bin/env bash
# The main job on a new machine: set up what is missing, then run the paper's study.
# Arguments, if any, go to `study` instead (e.g. `bash tools/main.sh run --config b`).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bash "$root/tools/setup.sh"
python="${WMR_VENV:-$root/.venv}/bin/python"
if [ $# -gt 0 ]; then
  exec "$python" -m wmr_control.study "$@"
fi
"$python" -m wmr_control.study compare --trajectory square --out "$root/out/square"
"$python" -m wmr_control.study compare --trajectory figure8 --out "$root/out/figure8"
