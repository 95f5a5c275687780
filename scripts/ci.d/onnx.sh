#!/usr/bin/env bash
# The exported ONNX runs in ONNX Runtime and matches the PyTorch reference (numpy + onnxruntime; no torch).
set -euo pipefail
cd "$(dirname "$0")/../.."
python3 -c 'import numpy, safetensors, onnxruntime' 2>/dev/null \
  || python3 -m pip install --quiet numpy==2.4.6 safetensors==0.8.0 onnxruntime==1.32.0
python3 training/test_onnx.py
