#!/usr/bin/env bash
# Bench suite, light: the criterion benches compile (release, sharing artifacts with
# the release conformance run) and the peer/cost-growth drivers parse. It does NOT time
# anything and does not build benches/peers (tract): the timed runs are slow and need a
# quiet machine, so they are run by hand (docs/perf/README.md).
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo bench --locked --no-run --bench forward --bench stages
# Each bench once, untimed: the stage copy must reproduce the crate's output bits.
cargo bench --locked --bench stages -- --test
bash -n benches/compare_peers.sh
bash -n benches/cost_growth.sh
bash -n benches/peers/python.sh
python3 - <<'PY'
# Syntax only: compiling does not import torch/onnxruntime, which CI does not install.
import py_compile
for f in ("benches/compare_peers.py", "benches/cost_growth.py"):
    py_compile.compile(f, doraise=True)
PY
echo "bench suite: benches compile, the stage copy matches the crate, peer scripts parse"
