#!/usr/bin/env bash
# Set up a fresh machine for leapbot-lite: Debian packages (headless GL; chromium for the
# browser tests with --test), then a virtual environment in .venv with the exact tested versions
# (constraints.txt). Safe to run again: it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
with_test=0
[[ "${1:-}" == "--test" ]] && with_test=1

debs=(libegl1 libegl-mesa0 libgl1-mesa-dri libglx-mesa0 libosmesa6)
((with_test)) && debs+=(chromium fonts-dejavu-core)
missing=()
for p in "${debs[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
if ((${#missing[@]})); then
  if [[ $(id -u) -eq 0 ]]; then
    echo "bootstrap: installing Debian packages: ${missing[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  elif command -v sudo >/dev/null; then
    sudo apt-get update -qq
    sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
  else
    echo "bootstrap: please install these Debian packages first: ${missing[*]}" >&2
    exit 1
  fi
fi

PY=${PYTHON:-python3}
[[ -x .venv/bin/python ]] || "$PY" -m venv .venv
extras="notebooks"
((with_test)) && extras="notebooks,test"
.venv/bin/python -m pip install -q --disable-pip-version-check -c constraints.txt -e ".[${extras}]"
echo "bootstrap: ready (.venv, extras: ${extras})"
