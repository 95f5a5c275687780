#!/usr/bin/env bash
# Turn finished training runs into the shipped weights.
#
# Full-frame networks (the pipeline's locators), from train.py runs:
#   training/ship.sh RUNS [PYTHON]
#   RUNS/fusion/model.safetensors  -> weights/tmf-net-s.{safetensors,onnx,f32.postcard}
#   RUNS/visual/model.safetensors  -> weights/visual-baseline.{safetensors,onnx,f32.postcard}
#
# Crop pose networks, from pilot_crops.py runs (their checkpoint.pt, which carries the input
# normalisation; the fusion run's validation shards, named in its args.json, give the golden crops):
#   training/ship.sh --crop FUSION_RUN VISUAL_RUN|- [PYTHON]     (`-`: keep the shipped visual network)
#   FUSION_RUN (variant fusion)  -> weights/tmf-net-s-crop.{safetensors,onnx,f32.postcard}
#   VISUAL_RUN (variant kpconv)  -> weights/visual-baseline-crop.{safetensors,onnx,f32.postcard}
#   and their golden tiers fixtures/tier1/trained-crop-{fusion,visual}.safetensors, fixtures/tier2/trained-crop-*.json,
#   and with CROP_CALIB (their int8 blobs) fixtures/tier3/trained-crop-*.safetensors
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p weights
cargo build --release -q -p tmf-host --bin tmf

# safetensors -> ONNX (checked in ONNX Runtime) and the f32 blob (checked by loading it).
finish() {
  local stem=$1 py=$2
  (cd training && "$py" export_onnx.py "../weights/$stem.safetensors" "../weights/$stem.onnx")
  ./target/release/tmf convert --safetensors "weights/$stem.safetensors" --out "weights/$stem.f32.postcard"
}

if [ "${1:-}" = --crop ]; then
  fusion=$(realpath "${2:?usage: training/ship.sh --crop FUSION_RUN VISUAL_RUN|- [PYTHON]}")
  py=${4:-python3}
  # VISUAL_RUN `-` keeps the shipped visual crop pose network (and its golden tiers) as they are.
  pairs=("$fusion:tmf-net-s-crop")
  models=(fusion:tmf-net-s)
  if [ "${3:?usage: training/ship.sh --crop FUSION_RUN VISUAL_RUN|- [PYTHON]}" != - ]; then
    pairs+=("$(realpath "$3"):visual-baseline-crop")
    models+=(visual:visual-baseline)
  fi
  for pair in "${pairs[@]}"; do
    run=${pair%%:*}; stem=${pair#*:}
    read -r variant train val < <("$py" -c 'import json, sys; a = json.load(open(sys.argv[1])); print(a["variant"], a["train"], a["val"])' "$run/args.json")
    # args.json names the shards relative to training/, where the run was started.
    (cd training && "$py" pilot_crops.py --variant "$variant" --train "$train" --val "$val" --out "$run" --export "../weights/$stem.safetensors")
    finish "$stem" "$py"
  done
  # Their int8 blobs, when a crop calibration shard is named (CROP_CALIB=data/calib-crops/shard-00000.safetensors;
  # scripts/make-int8.sh says how it is made).
  if [ -n "${CROP_CALIB:-}" ]; then
    for pair in "${pairs[@]}"; do
      stem=${pair#*:}
      ./target/release/tmf convert --safetensors "weights/$stem.safetensors" --int8 --calib "$CROP_CALIB" \
        --out "weights/$stem.int8.postcard" --report "weights/$stem.int8.calib.json"
    done
  fi
  # The shipped networks' golden tiers: PyTorch (tier 1, on the synthetic cases plus real crops of
  # the fusion run's validation shard) and the crate's frozen bits (tier 2).
  val=$("$py" -c 'import json, sys; print(json.load(open(sys.argv[1]))["val"])' "$fusion/args.json")
  keep=$(mktemp)
  cp fixtures/tier1/trained-crop-visual.safetensors "$keep"
  (cd training && "$py" make_golden.py --trained ../weights --crop --frames "$val/shard-00000.safetensors" --out ../fixtures)
  # make_golden writes both networks' tier 1; a kept visual network keeps its file byte for byte.
  [ "${#models[@]}" -eq 2 ] || cp "$keep" fixtures/tier1/trained-crop-visual.safetensors
  rm -f "$keep"
  for pair in "${models[@]}"; do
    m=${pair%%:*}; stem=${pair#*:}
    ./target/release/tmf golden --weights "weights/$stem-crop.f32.postcard" --tier1 "fixtures/tier1/trained-crop-$m.safetensors" \
      --freeze "fixtures/tier2/trained-crop-$m.json" --reason "shipped crop pose network ($stem-crop), frozen when it shipped (training/ship.sh --crop); tier 1 within its bounds"
    # Tier 3 of the int8 blobs just made: the numpy reference's Q16 heads on the tier-1 inputs.
    if [ -n "${CROP_CALIB:-}" ]; then
      "$py" training/int8_ref.py --blob "weights/$stem-crop.int8.postcard" --tier1 "fixtures/tier1/trained-crop-$m.safetensors" \
        --write "fixtures/tier3/trained-crop-$m.safetensors"
    fi
  done
  exit 0
fi

runs=${1:?usage: training/ship.sh RUNS [PYTHON]}
py=${2:-python3}
for pair in fusion:tmf-net-s visual:visual-baseline; do
  run=${pair%%:*}; stem=${pair#*:}
  cp "$runs/$run/model.safetensors" "weights/$stem.safetensors"
  finish "$stem" "$py"
done
