"""CI check (numpy + onnxruntime, no torch): the committed ONNX of the random-init fixture
models (the full-frame fusion network and the fusion crop pose network) reproduces the tier-1
PyTorch (float64) outputs in ONNX Runtime.

    python training/test_onnx.py
"""
import os
import sys

import numpy as np
import onnxruntime as ort
from safetensors.numpy import load_file

ROOT = os.path.join(os.path.dirname(__file__), "..")
TOL = 1e-5  # f32 engine vs float64 reference; observed 3e-7 (as export_onnx.ONNX_TOLERANCE)


# (ONNX model, tier-1 fixture, raw outputs in graph order)
CASES = [("fusion-random.onnx", "fusion.safetensors", ["translation", "rotation", "pointing"]),
         ("crop-fusion-random.onnx", "crop-fusion.safetensors", ["keypoints", "tie_break"])]


def check(model: str, tier1: str, outputs: list[str]) -> bool:
    t1 = load_file(os.path.join(ROOT, "fixtures/tier1", tier1))
    sess = ort.InferenceSession(os.path.join(ROOT, "fixtures/models", model), providers=["CPUExecutionProvider"])
    feeds = {"visible": t1["visible"], "thermal": t1["thermal"].astype(np.int32),
             "range_m": t1["range_m"], "range_present": t1["range_present"].astype(bool)}
    got = dict(zip(outputs, sess.run(outputs, feeds)))
    worst = max(float(np.abs(v - t1[f"expected.raw.{k}"]).max()) for k, v in got.items())
    print(f"onnx {model}: {len(feeds['range_m'])} cases, max |ORT - PyTorch(f64)| = {worst:.3g} (tolerance {TOL})")
    return worst <= TOL


def main() -> int:
    ok = [check(*c) for c in CASES]
    print(f"{sum(ok)} passed, {len(ok) - sum(ok)} failed")
    return 0 if all(ok) else 1


if __name__ == "__main__":
    sys.exit(main())
