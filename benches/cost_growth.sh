#!/usr/bin/env bash
# Cost growth with the token count: PyTorch eager and ONNX Runtime f32, one
# thread, fusion model at image sizes 64, 96, 128, 192 (P = 16), against the MAC formula.
# Writes docs/perf/cost-growth.{md,png} and out/perf/cost-growth.json. Method: cost_growth.py.
#
#   benches/cost_growth.sh [--rounds N] [--iters N] [--warmup N]
#
# Python as in compare_peers.sh (.venv-peers/, or PEERS_PYTHON). Slow; not part of CI.
set -euo pipefail
cd "$(dirname "$0")/.."
. benches/peers/python.sh
exec "$py" benches/cost_growth.py "$@"
