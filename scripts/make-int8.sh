#!/usr/bin/env bash
# Regenerate the int8 blobs (post-training calibration) and, for the fixtures, the tier-3
# golden vectors from the numpy reference. docs/int8-spec.md §9-10.
#
#   scripts/make-int8.sh                    fixtures/models/M-random.safetensors → fixtures/blobs/M-random.int8.postcard
#                                           (M = fusion, visual, crop-fusion, crop-visual)
#                                           (calibrated on fixtures/calib), fixtures/tier3/M.safetensors
#   scripts/make-int8.sh weights SHARD_DIR  weights/tmf-net-s.safetensors → weights/tmf-net-s.int8.postcard,
#                                           weights/visual-baseline.safetensors → weights/visual-baseline.int8.postcard,
#                                           calibrated on the simulator shards in SHARD_DIR
#                                           (128×128: `tmf simulate --image render`)
#   scripts/make-int8.sh weights SHARD_DIR CROP_SHARD
#                                           also weights/{tmf-net-s,visual-baseline}-crop.safetensors →
#                                           weights/*-crop.int8.postcard, calibrated on the crops of
#                                           CROP_SHARD (tmf-sim's crop_pilot example, e.g. 256 crops:
#                                           --frames 256 --seed 3003 --case mixed --centre-jitter 0.2 --scale-jitter 0.2)
# Each conversion writes its calibration report (all range methods, the one kept) beside the blob.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --locked -p tmf-host --bin tmf
tmf=target/release/tmf
py=${PYTHON:-python3}
case "${1:-fixtures}" in
  fixtures)
    # The full-frame networks and the crop pose networks (M = fusion, visual, crop-fusion, crop-visual).
    for m in fusion visual crop-fusion crop-visual; do
      $tmf convert --safetensors fixtures/models/$m-random.safetensors --int8 --calib fixtures/calib \
        --out fixtures/blobs/$m-random.int8.postcard --report fixtures/blobs/$m-random.int8.calib.json
      $py training/int8_ref.py --blob fixtures/blobs/$m-random.int8.postcard \
        --tier1 fixtures/tier1/$m.safetensors --write fixtures/tier3/$m.safetensors
    done
    # The int8 pipelines' tier 3 (the shipped int8 locators with the fixture crop pose networks) on
    # six simulator sensor frames.
    frames=$(mktemp -d)
    $tmf simulate --out "$frames" --frames 6 --seed 31 --case mixed
    for m in fusion visual; do
      PYTHONPATH=training $py training/pipeline_ref.py --frames "$frames/shard-00000.safetensors" --int8 \
        --out fixtures/tier3/pipeline-$m.safetensors --modalities $m
    done
    rm -rf "$frames"
    ;;
  weights)
    dir=${2:?usage: scripts/make-int8.sh weights SHARD_DIR [CROP_SHARD]}
    for m in tmf-net-s visual-baseline; do
      $tmf convert --safetensors weights/$m.safetensors --int8 --calib "$dir" \
        --out weights/$m.int8.postcard --report weights/$m.int8.calib.json
    done
    # The crop pose networks, calibrated on crops (one crop_pilot shard).
    if [ -n "${3:-}" ]; then
      for m in tmf-net-s-crop visual-baseline-crop; do
        $tmf convert --safetensors weights/$m.safetensors --int8 --calib "$3" \
          --out weights/$m.int8.postcard --report weights/$m.int8.calib.json
      done
    fi
    ;;
  *) echo "usage: scripts/make-int8.sh [fixtures | weights SHARD_DIR [CROP_SHARD]]" >&2; exit 2 ;;
esac
