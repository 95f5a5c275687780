"""Export a TMF safetensors model to ONNX (opset 17) and check it in ONNX Runtime.

    python training/export_onnx.py IN.safetensors OUT.onnx

Inputs: `visible` uint8 [B,128,128], `thermal` int32 [B,128,128] (counts), `range_m` float32
[B], `range_present` bool [B] (the visual baseline's graph has only `visible`). Outputs of a
full-frame network: `translation` [B,3] (t / range_scale), `rotation` [B,4], `pointing` [B,4] —
the raw heads, as the flight crate's `HeadOutputs`; of a crop pose network (its inputs are the
128×128 crops): `keypoints` [B,22] (normalised crop pixels), `tie_break` [B,4] logits and, where the
network has one, `depth` [B,1] (`ln(|c_C| / d_crop)`), as the
crate's `KeypointHeads` (the PnP that turns them into a pose is the crate's, not the graph's).
After export the script runs both PyTorch and ONNX Runtime on random inputs and fails if
they differ by more than ONNX_TOLERANCE.
"""
from __future__ import annotations

import sys

import numpy as np
import torch

from tmf_net import CropPoseNet, load_safetensors

# Both engines compute in f32 with their own kernel orders; 1e-5 absolute on O(1) outputs
# is ~30x the observed f32 disagreement (3e-7) and far below any semantic difference.
ONNX_TOLERANCE = 1e-5


class Wrapped(torch.nn.Module):
    def __init__(self, m):
        super().__init__()
        self.m = m

    def forward(self, visible, thermal, range_m, range_present):
        if isinstance(self.m, CropPoseNet):
            kp, tie, depth, _ = self.m.forward_all(visible, thermal, range_m, range_present)
            return (kp, tie) if depth is None else (kp, tie, depth)
        return self.m(visible, thermal, range_m, range_present)[:3]


def output_names(model) -> list[str]:
    if isinstance(model, CropPoseNet):
        return ["keypoints", "tie_break"] + (["depth"] if model.depth is not None else [])
    return ["translation", "rotation", "pointing"]


def export(src: str, dst: str) -> float:
    model = load_safetensors(src).eval()
    b = 2
    ex = (torch.zeros(b, 128, 128, dtype=torch.uint8), torch.zeros(b, 128, 128, dtype=torch.int32),
          torch.full((b,), 10.0), torch.ones(b, dtype=torch.bool))
    torch.onnx.export(Wrapped(model), ex, dst, opset_version=17, dynamo=False,
                      input_names=["visible", "thermal", "range_m", "range_present"],
                      output_names=output_names(model),
                      dynamic_axes={n: {0: "batch"} for n in ["visible", "thermal", "range_m", "range_present",
                                                              *output_names(model)]})
    import onnxruntime as ort

    rng = np.random.default_rng(0)
    n = 8
    feeds = {"visible": rng.integers(0, 256, (n, 128, 128), dtype=np.uint8),
             "thermal": rng.integers(0, 16384, (n, 128, 128)).astype(np.int32),
             "range_m": rng.uniform(3, 20, n).astype(np.float32),
             "range_present": rng.random(n) < 0.7}
    sess = ort.InferenceSession(dst, providers=["CPUExecutionProvider"])
    # The visual baseline ignores thermal and range, so the exporter drops those inputs.
    declared = {i.name for i in sess.get_inputs()}
    got = sess.run(None, {k: v for k, v in feeds.items() if k in declared})
    with torch.no_grad():
        ref = Wrapped(model)(*(torch.from_numpy(feeds[k]) for k in ["visible", "thermal", "range_m", "range_present"]))
    err = max(float(np.abs(g - r.numpy()).max()) for g, r in zip(got, ref))
    if err > ONNX_TOLERANCE:
        raise SystemExit(f"ONNX Runtime differs from PyTorch by {err} > {ONNX_TOLERANCE}")
    return err


if __name__ == "__main__":
    e = export(sys.argv[1], sys.argv[2])
    print(f"wrote {sys.argv[2]}; max |ONNX Runtime - PyTorch| = {e:.3g}")
