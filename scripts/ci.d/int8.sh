#!/usr/bin/env bash
# Tier 3 from the numpy side (docs/architecture.md, golden tiers): the independent integer reference
# training/int8_ref.py must reproduce fixtures/tier3 bit for bit. numpy + safetensors only
# (no torch). The Rust side of tier 3 is tests/int8_conformance.rs (run by cargo test).
set -euo pipefail
cd "$(dirname "$0")/../.."
python3 -c 'import numpy, safetensors' 2>/dev/null || python3 -m pip install --quiet numpy==2.4.6 safetensors==0.8.0
python3 training/int8_ref.py --check fixtures/tier3
# The binning and crop: the committed fixture is what the numpy reference of docs/crop-spec.md
# computes (the Rust side is tests/crop_conformance.rs).
python3 training/crop_ref.py --check fixtures/crop/crop.safetensors
