#!/usr/bin/env bash
# Side-by-side latency, one thread each, same model, same inputs:
# tmf-nostd f32 and int8 (the default build, which picks its kernels at run time, and the same
# binary forced to each lower kernel tier this CPU has), ONNX Runtime f32 and int8
# (quantize_static of the same ONNX, calibrated on the golden inputs), tract f32, PyTorch
# eager f32. Interleaved rounds; prints medians and ratios to ONNX Runtime f32 and writes
# out/peers/peers.json (+ peers-detail.json). Method: benches/compare_peers.py.
#
#   benches/compare_peers.sh [--model auto|shipped|fixture] [--native] [--rounds N] [--iters N] [--warmup N]
#
# --native also builds the harness with -C target-cpu=native (benches/peers/target-native; a
# second tract build the first time) and adds the crate's rows for that build.
#
# --model auto (default) uses the shipped weights/tmf-net-s.* when all three f32 files
# are there, else the fixture model (fixtures/blobs|models/fusion-random.*).
# Python: a local venv .venv-peers/ with the pinned packages of benches/peers/requirements.txt
# is created on first use; PEERS_PYTHON=/path/to/python uses an existing environment instead.
# Slow (minutes: tract build, quantisation, timing); not part of CI. Run it niced on a
# shared machine: `nice -n 19 benches/compare_peers.sh`.
set -euo pipefail
cd "$(dirname "$0")/.."

model=auto
native=no
py_args=()
while [ $# -gt 0 ]; do
  case "$1" in
    --model) model=${2:?--model needs auto, shipped or fixture}; shift 2 ;;
    --native) native=yes; shift ;;
    --rounds|--iters|--warmup) py_args+=("$1" "${2:?$1 needs a number}"); shift 2 ;;
    -h|--help) sed -n '2,19p' "$0"; exit 0 ;;
    *) echo "compare_peers.sh: unknown argument $1 (try --help)" >&2; exit 2 ;;
  esac
done

shipped=(weights/tmf-net-s.f32.postcard weights/tmf-net-s.onnx weights/tmf-net-s.safetensors)
have_shipped() { for f in "${shipped[@]}"; do [ -f "$f" ] || return 1; done; }
case "$model" in
  auto) if have_shipped; then model=shipped; else model=fixture; fi ;;
  shipped) have_shipped || { echo "compare_peers.sh: --model shipped needs ${shipped[*]}" >&2; exit 1; } ;;
  fixture) ;;
  *) echo "compare_peers.sh: --model must be auto, shipped or fixture, not $model" >&2; exit 2 ;;
esac
if [ "$model" = shipped ]; then
  blob=weights/tmf-net-s.f32.postcard onnx=weights/tmf-net-s.onnx st=weights/tmf-net-s.safetensors
  int8=weights/tmf-net-s.int8.postcard label="shipped TMF-Net-S (weights/tmf-net-s.*)"
else
  blob=fixtures/blobs/fusion-random.f32.postcard onnx=fixtures/models/fusion-random.onnx
  st=fixtures/models/fusion-random.safetensors int8=fixtures/blobs/fusion-random.int8.postcard
  label="fixture fusion model, random weights (fixtures/*/fusion-random.*)"
fi
# The golden inputs are model-independent frames (every lighting case and the LRF edge cases).
inputs=fixtures/tier1/fusion.safetensors

# The crate's int8 row needs the int8 blob.
int8_args=() int8_note=""
if [ ! -f "$int8" ]; then
  int8_note="pending: $int8 is missing"
else
  int8_args=(--blob-int8 "$int8")
fi

echo "== building the Rust engines (benches/peers: tmf-nostd + tract-onnx, release) =="
cargo build --release --locked --quiet --manifest-path benches/peers/Cargo.toml
native_args=()
if [ "$native" = yes ]; then
  echo "== building the same harness with -C target-cpu=native (benches/peers/target-native) =="
  CARGO_TARGET_DIR=benches/peers/target-native RUSTFLAGS="-C target-cpu=native" \
    cargo build --release --locked --quiet --manifest-path benches/peers/Cargo.toml
  native_args=(--peers-bin-native benches/peers/target-native/release/tmf-peers)
fi

. benches/peers/python.sh

echo "== timing =="
# CARGO_TARGET_DIR, when set, is where cargo put the binary.
exec "$py" benches/compare_peers.py --peers-bin "${CARGO_TARGET_DIR:-benches/peers/target}/release/tmf-peers" \
  "${native_args[@]}" --blob-f32 "$blob" "${int8_args[@]}" --onnx "$onnx" --safetensors "$st" --inputs "$inputs" \
  --label "$label" --int8-note "$int8_note" "${py_args[@]}"
