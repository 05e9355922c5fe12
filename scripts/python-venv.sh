#!/usr/bin/env bash
# Creates (or reuses) the Python venv used by the interoperability tests: zarr-python 3 and numpy,
# pynrrd, segyio and nibabel, to open what Voltile writes and to write the zarr v3 / OME-Zarr 0.4 fixtures Voltile must read;
# fsspec's HTTP filesystem, through which zarr-python reads a server's /zarr/ export, and s3fs,
# through which it reads what Voltile puts in S3-compatible object storage;
# and schemathesis, which fuzzes the server's HTTP API from its OpenAPI document
# (crates/cli/tests/schemathesis.rs; its CLI flags are those of 4.x).
# Safe to run twice. Prints the venv's python path on the last line.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
venv="${VOLTILE_VENV:-$root/.venv}"
stamp="$venv/.voltile-interop-8"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv" >&2
fi
if [ ! -f "$stamp" ]; then
  "$venv/bin/pip" install --quiet --disable-pip-version-check 'zarr>=3,<4' 'numcodecs' 'numpy' 'pynrrd' \
    'schemathesis==4.32.5' 'segyio==1.9.14' 'nibabel==5.3.2' 'pydicom==3.0.1' \
    'fsspec[http]==2026.9.0' 'aiohttp==3.14.5' 's3fs==2026.9.0' >&2
  touch "$stamp"
fi
echo "$venv/bin/python"
