#!/usr/bin/env bash
# Render the tier-3 pipeline fixture's 512×512 sensor frames again with the simulator (`tmf
# simulate --image sensor`; its seed and frame count from the fixture's metadata) into DIR, and
# print the shard's path, which the pipeline images take as TMF_FW_FRAMES (build.rs checks each
# frame's SHA-256 against the fixture). Usage: tmf-fw/pipeline-frames.sh DIR
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
dir=${1:?output directory}
read -r seed frames < <(python3 - "$ROOT/fixtures/tier3/pipeline-fusion.safetensors" <<'PY'
import json, struct, sys
with open(sys.argv[1], "rb") as f:
    meta = json.loads(f.read(struct.unpack("<Q", f.read(8))[0]))["__metadata__"]
print(meta["seed"], 1 + max(c["frame_index"] for c in json.loads(meta["cases"])))
PY
)
TMF_BIN=${TMF_BIN:-$ROOT/target/release/tmf}
[ -x "$TMF_BIN" ] || (cd "$ROOT" && cargo build --locked --release -p tmf-host --bin tmf >&2)
rm -rf "$dir"
"$TMF_BIN" simulate --out "$dir" --frames "$frames" --seed "$seed" --case mixed --image sensor >&2
# Absolute: build.rs runs in tmf-fw/.
echo "$(cd "$dir" && pwd)/shard-00000.safetensors"
