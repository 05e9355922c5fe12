#!/usr/bin/env bash
# The one test command (README "Test", and what .ci/run calls). It installs what the tests need —
# Chromium + ChromeDriver for the browser tests, OpenMPI + clang for the MPI wall test, ffmpeg for
# the movie tests (`voltile movie -o X.mp4`, checked with ffprobe), Xvfb + xdotool for the wall's
# window tiles (a real X server, input sent as a user's), the S3-compatible server s3s-fs for the
# object-storage tests (built once from crates.io into ~/.cache/voltile-tools), a Python
# venv with zarr-python and pynrrd for the interoperability tests — checks formatting and lints
# (rustfmt, clippy with warnings as errors), runs every test of the workspace, and then the MPI
# wall test under mpirun (voltile built with its `mpi` feature). Safe to run twice: the venv is
# reused once built, and packages already there are not installed again.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"

echo "== system packages: Chromium and ChromeDriver for the browser tests"
if ! command -v chromium >/dev/null || ! command -v chromedriver >/dev/null; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null
  else
    echo "chromium / chromedriver missing and not root: install them (apt-get install chromium chromium-driver)" >&2
    exit 1
  fi
fi
export VOLTILE_REQUIRE_BROWSER=1

echo "== system packages: OpenMPI and clang (bindgen) for the MPI wall test"
if ! command -v mpirun >/dev/null || ! pkg-config --exists ompi-c || ! command -v clang >/dev/null \
  || ! ls /usr/lib/llvm-*/lib/libclang*.so* >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libopenmpi-dev openmpi-bin libclang-dev clang pkg-config >/dev/null
  else
    echo "OpenMPI / clang missing and not root: install them (apt-get install libopenmpi-dev openmpi-bin libclang-dev clang pkg-config)" >&2
    exit 1
  fi
fi
# mpirun as root in CI, with more ranks than cores.
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_rmaps_base_oversubscribe=1

echo "== system packages: Xvfb and xdotool for the wall's window tiles"
if ! command -v Xvfb >/dev/null || ! command -v xdotool >/dev/null; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends xvfb xdotool >/dev/null
  else
    echo "Xvfb / xdotool missing and not root: install them (apt-get install xvfb xdotool)" >&2
    exit 1
  fi
fi
export VOLTILE_REQUIRE_XVFB=1

echo "== system packages: ffmpeg (and ffprobe) for the movie tests"
if ! command -v ffmpeg >/dev/null || ! command -v ffprobe >/dev/null; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends ffmpeg >/dev/null
  else
    echo "ffmpeg missing and not root: install it (apt-get install ffmpeg)" >&2
    exit 1
  fi
fi
export VOLTILE_REQUIRE_FFMPEG=1

echo "== s3s-fs, an S3-compatible server on loopback, for the object-storage tests"
# From crates.io, built once into a cache outside the checkout (later runs reuse it). 0.14.1 is
# the newest release that builds with this machine's Rust (1.95); later ones need 1.96.
S3S_FS_VERSION=0.14.1
s3s_root="${XDG_CACHE_HOME:-$HOME/.cache}/voltile-tools/s3s-fs-$S3S_FS_VERSION"
if [ ! -x "$s3s_root/bin/s3s-fs" ]; then
  cargo install s3s-fs --version "$S3S_FS_VERSION" --features binary --locked --quiet --root "$s3s_root"
fi
export VOLTILE_S3S_FS="$s3s_root/bin/s3s-fs"
export VOLTILE_REQUIRE_S3=1

echo "== setting up the Python venv for interoperability tests"
VOLTILE_PYTHON=$(bash scripts/python-venv.sh | tail -n 1)
export VOLTILE_PYTHON
export VOLTILE_REQUIRE_PYTHON=1
"$VOLTILE_PYTHON" -c 'import zarr, numpy; print("zarr", zarr.__version__, "numpy", numpy.__version__)'

# A clean build gains nothing from incremental state, and on CI's shared disk it cost
# gigabytes; a developer's own setting is kept.
if [ "${CI:-}" = true ]; then
  export CARGO_INCREMENTAL="${CARGO_INCREMENTAL:-0}"
fi

echo "== cargo fmt --check"
cargo fmt --all --check

echo "== cargo clippy (warnings are errors)"
cargo clippy --workspace --all-targets --locked -- -D warnings

echo "== fuzz smoke (every reader's seed corpus + 3 s of fuzzing each)"
bash scripts/fuzz.sh --smoke

echo "== cargo test --workspace"
cargo test --workspace --locked "$@"

echo "== the MPI wall under mpirun (voltile built with the mpi feature)"
cargo test --workspace --locked --features voltile/mpi --test wall_mpi "$@"
