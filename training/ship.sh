#!/usr/bin/env bash
# Turn finished training runs into the shipped weights:
#   RUNS/fusion/model.safetensors  -> weights/tmf-net-s.{safetensors,onnx,f32.postcard}
#   RUNS/visual/model.safetensors  -> weights/visual-baseline.{safetensors,onnx,f32.postcard}
# Usage: training/ship.sh RUNS [PYTHON]
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:?usage: training/ship.sh RUNS [PYTHON]}
py=${2:-python3}
mkdir -p weights
cargo build --release -q -p tmf-host --bin tmf
for pair in fusion:tmf-net-s visual:visual-baseline; do
  run=${pair%%:*}; stem=${pair#*:}
  cp "$runs/$run/model.safetensors" "weights/$stem.safetensors"
  (cd training && "$py" export_onnx.py "../weights/$stem.safetensors" "../weights/$stem.onnx")
  ./target/release/tmf convert --safetensors "weights/$stem.safetensors" --out "weights/$stem.f32.postcard"
done
