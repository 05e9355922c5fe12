#!/usr/bin/env bash
# The main job on an embedded default: build voltile, generate a 256³ demo volume, import it into a
# store next to the checkout (demo-store/), and show what the store knows about it.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
cargo build --release --locked -p voltile
v=target/release/voltile
store="$root/demo-store"
mkdir -p demo-data
$v generate blobs --dims 256x256x256 --dtype u8 -o demo-data/blobs.raw
$v import demo-data/blobs.raw --dims 256x256x256 --dtype u8 --spacing 1,1,1 --name blobs --store "$store" --overwrite
$v list --store "$store"
$v info blobs --store "$store"
