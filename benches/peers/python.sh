# Sourced by benches/compare_peers.sh and benches/cost_growth.sh (from the repository root):
# sets $py to a Python with the pinned peers (benches/peers/requirements.txt).
# PEERS_PYTHON=/path/to/python uses an existing environment; otherwise a local venv
# .venv-peers/ is created on first use (torch from PyPI, ~1 GB) and reinstalled when the
# pins change (the stamp is a copy of the requirements last installed).
if [ -n "${PEERS_PYTHON:-}" ]; then
  py=$PEERS_PYTHON
else
  py=.venv-peers/bin/python
  req=benches/peers/requirements.txt
  if ! cmp -s "$req" .venv-peers/installed.txt 2>/dev/null; then
    echo "== creating .venv-peers (pinned: $req) =="
    python3 -m venv .venv-peers
    .venv-peers/bin/python -m pip install --quiet --upgrade pip
    .venv-peers/bin/python -m pip install --quiet -r "$req"
    cp "$req" .venv-peers/installed.txt
  fi
fi
"$py" -c 'import torch, onnxruntime, onnx, numpy, safetensors, matplotlib' \
  || { echo "$py lacks the pinned peers (benches/peers/requirements.txt)" >&2; exit 1; }
