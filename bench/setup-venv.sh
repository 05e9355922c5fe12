#!/usr/bin/env bash
# Creates (or reuses) bench/.venv with the peer tools the side-by-side benchmarks compare against:
# VTK (the `vtk` wheel), numpy and scikit-image. Safe to run twice; prints the python path last.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
venv="$here/.venv"
stamp="$venv/.voltile-bench-1"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv" >&2
fi
if [ ! -f "$stamp" ]; then
  "$venv/bin/pip" install --quiet --disable-pip-version-check numpy vtk scikit-image >&2
  touch "$stamp"
fi
echo "$venv/bin/python"
