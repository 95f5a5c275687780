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
    ;;
  weights)
    dir=${2:?usage: scripts/make-int8.sh weights SHARD_DIR}
    for m in tmf-net-s visual-baseline; do
      $tmf convert --safetensors weights/$m.safetensors --int8 --calib "$dir" \
        --out weights/$m.int8.postcard --report weights/$m.int8.calib.json
    done
    ;;
  *) echo "usage: scripts/make-int8.sh [fixtures | weights SHARD_DIR]" >&2; exit 2 ;;
esac
