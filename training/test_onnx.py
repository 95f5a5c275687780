"""CI check (numpy + onnxruntime, no torch): the committed ONNX of the random-init fixture
model reproduces the tier-1 PyTorch (float64) outputs in ONNX Runtime.

    python training/test_onnx.py
"""
import os
import sys

import numpy as np
import onnxruntime as ort
from safetensors.numpy import load_file

ROOT = os.path.join(os.path.dirname(__file__), "..")
TOL = 1e-5  # f32 engine vs float64 reference; observed 3e-7 (as export_onnx.ONNX_TOLERANCE)


def main() -> int:
    t1 = load_file(os.path.join(ROOT, "fixtures/tier1/fusion.safetensors"))
    sess = ort.InferenceSession(os.path.join(ROOT, "fixtures/models/fusion-random.onnx"), providers=["CPUExecutionProvider"])
    feeds = {"visible": t1["visible"], "thermal": t1["thermal"].astype(np.int32),
             "range_m": t1["range_m"], "range_present": t1["range_present"].astype(bool)}
    out = dict(zip(["translation", "rotation", "pointing"], sess.run(None, feeds)))
    worst = 0.0
    for k, v in out.items():
        worst = max(worst, float(np.abs(v - t1[f"expected.raw.{k}"]).max()))
    print(f"onnx: {len(feeds['range_m'])} cases, max |ORT - PyTorch(f64)| = {worst:.3g} (tolerance {TOL})")
    ok = worst <= TOL
    print(f"{int(ok)} passed, {int(not ok)} failed")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
