#!/usr/bin/env bash
# Install what the project needs, only what is missing: Debian packages, a virtual
# environment with the pinned pip packages, and this package in it (editable).
# Quick when everything is there already. Source it or run it; WMR_VENV overrides the venv path.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
venv="${WMR_VENV:-$root/.venv}"
python="${WMR_PYTHON:-python3}"

# Debian packages: the AVR toolchain and simulator for the firmware, a host C compiler for
# the harness and the codec's tests, cmake and a C++ compiler for tf2_msgs, venv support, and
# gdb (a test names where a process that does not exit is stuck).
apt_packages=(gcc-avr avr-libc arduino-core-avr simavr libsimavr-dev libelf-dev pkg-config make
              gcc g++ libc6-dev cmake gdb)
"$python" -c 'import ensurepip, venv' 2>/dev/null || apt_packages+=(python3-venv)
missing=()
for package in "${apt_packages[@]}"; do
  dpkg-query -W -f='${Status}' "$package" 2>/dev/null | grep -q 'install ok installed' \
    || missing+=("$package")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing Debian packages: ${missing[*]}" >&2
  sudo_cmd=()
  [ "$(id -u)" -eq 0 ] || sudo_cmd=(sudo)
  "${sudo_cmd[@]}" apt-get update -qq
  DEBIAN_FRONTEND=noninteractive "${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends \
    "${missing[@]}" >/dev/null
fi

stamp="$venv/.wmr-requirements.sha256"
wanted=$(cat "$root/requirements.txt" "$root/requirements-dev.txt" "$root/setup.py" | sha256sum)
if [ ! -x "$venv/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$wanted" ]; then
  echo "setup: preparing the virtual environment in $venv (about a minute)" >&2
  [ -x "$venv/bin/python" ] || "$python" -m venv "$venv"
  "$venv/bin/python" -m pip install -q --disable-pip-version-check \
    -r "$root/requirements-dev.txt" 2> >(grep -v "^WARNING: Location" >&2)
  "$venv/bin/python" -m pip install -q --disable-pip-version-check --no-deps -e "$root" \
    2> >(grep -v "^WARNING: Location" >&2)
  echo "$wanted" > "$stamp"
fi

# tf2_msgs (for /tf) is no wheel: build it from its one message when it is missing.
if ! "$venv/bin/python" -c 'import tf2_msgs.msg' 2>/dev/null; then
  echo "setup: building tf2_msgs into $venv (about 20 s)" >&2
  bash "$root/tools/build_tf2_msgs.sh" "$venv"
fi
