#!/usr/bin/env bash
# The main job, end to end on a scene made inside the project (nothing outside
# it is needed): synthesise an NYU-like scene with ssc synth, compute its F-TSDF,
# ground-truth labels and evaluation masks, and render pictures. When a shipped
# model is present (models/cgs-realtime.sscm) it also infers, evaluates the
# prediction with the SSCNet protocol and renders ground truth vs prediction.
#   bash scripts/demo.sh [OUT_DIR]        (default build/demo)
set -euo pipefail
cd "$(dirname "$0")/.."
ssc=build/bin/ssc
out="${1:-build/demo}"
mkdir -p "$out"
scene=SYN00001_0000

echo "== 1. synthesise one NYU-style scene (depth with Kinect-like noise, 240^3 labels)"
"$ssc" synth --out "$out/scenes" --count 1 --seed 2026 --style nyu
"$ssc" info "$out/scenes/$scene.bin" | head -12

echo "== 2. F-TSDF (SSCNet's, 240x144x240), ground truth at 60x36x60, evaluation codes"
"$ssc" tsdf --depth "$out/scenes/$scene.png" --bin "$out/scenes/$scene.bin" --out "$out/tsdf.npy"
"$ssc" labels --bin "$out/scenes/$scene.bin" --res 60 --out "$out/gt60.npy"
"$ssc" masks --depth "$out/scenes/$scene.png" --bin "$out/scenes/$scene.bin" --res 60 --out "$out/codes60.npy"

echo "== 3. pictures"
"$ssc" render --depth "$out/scenes/$scene.png" --out "$out/depth.png"
"$ssc" render --labels "$out/gt60.npy" --bin "$out/scenes/$scene.bin" --out "$out/ground_truth.png"

model=models/cgs-realtime.sscm
if [ -f "$model" ] && "$ssc" --help | grep -q '^ *infer'; then
  echo "== 4. infer with $model, evaluate, compare"
  mkdir -p "$out/pred"
  "$ssc" infer --model "$model" --depth "$out/scenes/$scene.png" --bin "$out/scenes/$scene.bin" \
    --out "$out/pred/$scene.npy"
  "$ssc" eval --pred "$out/pred" --gt "$out/scenes" --json "$out/eval.json" --csv "$out/eval.csv"
  "$ssc" render --labels "$out/gt60.npy" --compare "$out/pred/$scene.npy" --captions "GROUND TRUTH,CGS-REAL-TIME" \
    --bin "$out/scenes/$scene.bin" --out "$out/compare.png"
else
  echo "== 4. skipped: no trained model is shipped yet ($model); see README (Status)"
fi
echo "demo outputs in $out"
ls -la "$out"
