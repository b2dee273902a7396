#!/usr/bin/env bash
# The main job: F-TSDF and labels of one scene, with a summary.
#   bash scripts/demo.sh [SCENE.bin SCENE.png]
set -euo pipefail
cd "$(dirname "$0")/.."
ssc=build/bin/ssc
out=build/demo
mkdir -p "$out"
if [ $# -ge 2 ]; then bin="$1"; png="$2"; else
  echo "usage: bash scripts/demo.sh SCENE.bin SCENE.png" >&2; exit 2
fi
"$ssc" info "$bin"
"$ssc" info "$png"
"$ssc" tsdf --depth "$png" --bin "$bin" --out "$out/tsdf.npy"
"$ssc" labels --bin "$bin" --res 60 --out "$out/labels60.npy"
"$ssc" info "$out/tsdf.npy"
"$ssc" info "$out/labels60.npy"
