#!/usr/bin/env bash
# PSNR of jittered vs unjittered ray starts against an 8-samples-per-voxel reference (CT head
# phantom and blobs, shaded and unshaded, 1 / 2 / 4 samples per voxel); prints the Markdown
# table of bench/render/PSNR.md. Usage: bench/render/psnr.sh [SIZE] [IMAGE] [PNG_DIR]
# (volume side, default 160; image side, default 400; PNG_DIR: also write every image there).
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build --release --locked -p voltile-render --example psnr
if [ -n "${3:-}" ]; then export PSNR_PNG=$3; fi
target/release/examples/psnr "${1:-160}" "${2:-400}"
