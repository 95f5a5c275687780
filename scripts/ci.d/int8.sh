#!/usr/bin/env bash
# Tier 3 from the numpy side (docs/architecture.md, golden tiers): the independent integer reference
# training/int8_ref.py must reproduce fixtures/tier3 bit for bit. numpy + safetensors only
# (no torch). The Rust side of tier 3 is tests/int8_conformance.rs, tests/int8_crop_conformance.rs
# and tests/pipeline_reference.rs (run by cargo test).
set -euo pipefail
cd "$(dirname "$0")/../.."
python3 -c 'import numpy, safetensors' 2>/dev/null || python3 -m pip install --quiet numpy==2.4.6 safetensors==0.8.0
python3 training/int8_ref.py --check fixtures/tier3
# The binning and crop: the committed fixture is what the numpy reference of docs/crop-spec.md
# computes (the Rust side is tests/crop_conformance.rs).
python3 training/crop_ref.py --check fixtures/crop/crop.safetensors
# The int8 pipeline's tier 3: the numpy glue of pipeline_ref.py with int8_ref.py for both stages
# recomputes fixtures/tier3/pipeline-*.safetensors on the simulator's sensor frames (seed 31; the
# Rust side is tests/pipeline_reference.rs).
frames=$(mktemp -d)
trap 'rm -rf "$frames"' EXIT
cargo run --release --locked -q -p tmf-host --bin tmf -- simulate --out "$frames" --frames 6 --seed 31 --case mixed
for m in fusion visual; do
  PYTHONPATH=training python3 training/pipeline_ref.py --frames "$frames/shard-00000.safetensors" --int8 \
    --check fixtures/tier3/pipeline-$m.safetensors --modalities $m
done
