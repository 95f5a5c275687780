#!/usr/bin/env python3
"""Read a tmf-sim dataset directory with the `safetensors` and `numpy` packages and check it.

Usage: python3 tmf-sim/tests/read_shard.py DIR

Checks every shard listed by the directory's manifest(s): SHA-256, tensor names, dtypes and shapes, and label
sanity (unit quaternions with w >= 0, NaN exactly where the LRF returned null, pose/centroid consistency,
14-bit thermal counts, case codes). Prints a per-case summary; exits non-zero on the first failure.
"""
import glob
import hashlib
import json
import os
import sys

import numpy as np
from safetensors.numpy import load_file

# Image shapes come from the manifest's image kind: sensor 512×512, binned and render 128×128.
SIDES = {"sensor": 512, "binned": 128, "render": 128}
EXPECTED = {
    "visible": (np.uint8, None),
    "thermal": (np.uint16, None),
    "range_m": (np.float32, ()),
    "range_valid": (np.uint8, ()),
    "range_true_m": (np.float32, ()),
    "t": (np.float32, (3,)),
    "q": (np.float32, (4,)),
    "dq": (np.float32, (4,)),
    "centroid_c": (np.float32, (3,)),
    "case": (np.uint8, ()),
    "cycle_deg": (np.float32, ()),
    "sun_dir_c": (np.float32, (3,)),
    "sat_frac": (np.float32, ()),
    "outlier": (np.uint8, ()),
    "frame_index": (np.int64, ()),
}


def quat_rotate(q, v):
    """Rotate vectors v [N,3] by scalar-first quaternions q [N,4]."""
    w, u = q[:, :1], q[:, 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def check_shard(path, entry, manifest):
    with open(path, "rb") as f:
        digest = hashlib.sha256(f.read()).hexdigest()
    assert digest == entry["sha256"], f"{path}: sha256 mismatch"
    d = load_file(path)
    assert set(d) == set(EXPECTED), f"{path}: tensor names {sorted(d)}"
    n = entry["frames"]
    side = SIDES[manifest["image"]]
    for name, (dtype, shape) in EXPECTED.items():
        shape = (side, side) if shape is None else shape
        a = d[name]
        assert a.dtype == dtype, f"{name}: dtype {a.dtype}, want {dtype}"
        assert a.shape == (n,) + shape, f"{name}: shape {a.shape}, want {(n,) + shape}"
    idx = d["frame_index"]
    assert (idx == np.arange(entry["first_frame"], entry["first_frame"] + n)).all(), "frame_index"
    assert d["thermal"].max() <= 16383, "thermal exceeds 14 bits"
    for k in ("q", "dq"):
        q = d[k]
        assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-5), f"{k} not unit"
        assert (q[:, 0] >= 0).all(), f"{k} has w < 0"
    # c_C = R(q) c_B + t, with c_B from the centroid label of any frame.
    valid = d["range_valid"].astype(bool)
    assert np.isnan(d["range_m"][~valid]).all() and np.isnan(d["range_true_m"][~valid]).all()
    assert np.isfinite(d["range_m"][valid]).all() and np.isfinite(d["range_true_m"][valid]).all()
    assert (d["outlier"][~valid] == 0).all(), "outlier flagged on a null return"
    c = d["centroid_c"]
    cb = quat_rotate(d["q"] * np.array([1, -1, -1, -1], np.float32), c - d["t"])
    assert np.allclose(cb, cb[0], atol=1e-4), "centroid_c inconsistent with q, t"
    # dq takes +z onto c_C / |c_C|.
    z = np.tile(np.array([0, 0, 1], np.float32), (n, 1))
    assert np.allclose(quat_rotate(d["dq"], z), c / np.linalg.norm(c, axis=1, keepdims=True), atol=1e-4), "dq"
    rng = np.linalg.norm(c, axis=1)
    lo, hi = manifest["config"]["range_m"]
    assert (rng >= lo - 1e-3).all() and (rng <= hi + 1e-3).all(), "centroid range outside envelope"
    # Range truth is within the target's extent of the centroid distance.
    rt = d["range_true_m"][valid]
    assert (np.abs(rt - rng[valid]) < 1.0).all(), "range truth far from centroid range"
    good = valid & (d["outlier"] == 0)
    resid = d["range_m"][good] - d["range_true_m"][good]
    sig = 0.02 + 0.001 * d["range_true_m"][good]
    assert (np.abs(resid) < 6 * sig).all(), "LRF noise beyond 6 sigma"
    assert np.allclose(np.linalg.norm(d["sun_dir_c"], axis=1), 1.0, atol=1e-5)
    assert set(np.unique(d["case"])) <= {0, 1, 2, 3}
    cy = d["cycle_deg"]
    assert (cy >= 0).all() and (cy <= 180).all(), "cycle_deg outside [0, 180]"
    assert ((d["sat_frac"] >= 0) & (d["sat_frac"] <= 1)).all()
    return d


def main():
    if len(sys.argv) != 2:
        print("usage: read_shard.py DIR", file=sys.stderr)
        return 2
    root = sys.argv[1]
    manifests = sorted(glob.glob(os.path.join(root, "manifest*.json")))
    assert manifests, f"no manifest in {root}"
    parts = []
    for m in manifests:
        with open(m) as f:
            manifest = json.load(f)
        names = [t[0] for t in manifest["tensors"]]
        assert names == list(EXPECTED), f"manifest tensor table {names}"
        side = SIDES[manifest["image"]]
        assert manifest["tensors"][0][2] == [side, side], f"manifest visible shape for {manifest['image']}"
        for entry in manifest["shards"]:
            parts.append(check_shard(os.path.join(root, entry["file"]), entry, manifest))
    cat = {k: np.concatenate([p[k] for p in parts]) for k in EXPECTED}
    n = len(cat["case"])
    print(f"{n} frames in {len(parts)} shard(s): OK")
    for code, name in enumerate(["A", "B", "C", "cycle"]):
        s = cat["case"] == code
        if s.any():
            print(
                f"  case {name:5s}: {s.sum():5d} frames, LRF miss {1 - cat['range_valid'][s].mean():.3f}, "
                f"outliers {cat['outlier'][s].mean():.3f}, sat_frac mean {cat['sat_frac'][s].mean():.3f} "
                f"min {cat['sat_frac'][s].min():.3f} max {cat['sat_frac'][s].max():.3f}, "
                f"visible mean {cat['visible'][s].mean():.1f} DN"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
