#!/usr/bin/env bash
# The one test command (README "Test", and what .ci/run calls). It installs what the tests need —
# a Python venv with zarr-python for the interoperability tests — and then runs every test of the
# workspace. Safe to run twice: the venv is reused once built.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"

echo "== setting up the Python venv for interoperability tests"
VOLTILE_PYTHON=$(bash scripts/python-venv.sh | tail -n 1)
export VOLTILE_PYTHON
export VOLTILE_REQUIRE_PYTHON=1
"$VOLTILE_PYTHON" -c 'import zarr, numpy; print("zarr", zarr.__version__, "numpy", numpy.__version__)'

echo "== cargo test --workspace"
cargo test --workspace --locked "$@"
