"""Simulator shards (tmf-sim, `tmf simulate`) as in-memory tensors for training and evaluation."""
from __future__ import annotations

import glob
import json
import os

import numpy as np
import torch
from safetensors.numpy import load_file

FIELDS = ("visible", "thermal", "range_m", "range_valid", "t", "q", "dq", "centroid_c", "case", "cycle_deg")


def load_dir(path: str) -> dict[str, torch.Tensor]:
    """Concatenate every shard listed in `path/manifest.json` (or every shard file)."""
    manifest = os.path.join(path, "manifest.json")
    if os.path.exists(manifest):
        with open(manifest) as f:
            m = json.load(f)
        files = [os.path.join(path, s["file"]) for s in m["shards"]]
    else:
        files = sorted(glob.glob(os.path.join(path, "*.safetensors")))
    if not files:
        raise SystemExit(f"no shards in {path}")
    parts = [load_file(f) for f in files]
    side = parts[0]["visible"].shape[-1]
    if side != 128:
        raise SystemExit(f"{path}: {side}×{side} images; the networks read 128×128 "
                         "(make the shards with `tmf simulate --image render` or `--image binned`)")
    out = {}
    for k in FIELDS:
        a = np.concatenate([p[k] for p in parts])
        if k == "thermal":
            a = a.astype(np.int16)  # 14-bit counts fit; torch has no general uint16 support
        out[k] = torch.from_numpy(np.ascontiguousarray(a))
    out["range_valid"] = out["range_valid"].bool()
    return out


def stats(d: dict[str, torch.Tensor]) -> dict[str, float]:
    """Input normalisation from the training set (stored in the blob)."""
    v = d["visible"][:4096].float() / 255.0
    t = d["thermal"][:4096].float() / 16383.0
    return {"visible_mean": float(v.mean()), "visible_std": float(v.std()),
            "thermal_mean": float(t.mean()), "thermal_std": float(t.std())}
