"""Write a synthetic calibration shard for `tmf convert --int8 --calib DIR` until simulator
shards (tmf-sim) are available. Same tensor names, dtypes and shapes as a tmf-sim shard
(`visible` U8 [N,128,128], `thermal` U16 [N,128,128], `range_m` F32 [N] NaN when null,
`range_valid` U8 [N]); frames are `make_golden.scene` targets with a seed disjoint from the
golden vectors, plus a few dark (eclipse-like) and saturated frames.

    python training/make_calib.py --out fixtures/calib/synthetic.safetensors --frames 32
"""
from __future__ import annotations

import argparse

import numpy as np
from safetensors.numpy import save_file

from make_golden import FULL, scene


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="fixtures/calib/synthetic.safetensors")
    ap.add_argument("--frames", type=int, default=32)
    ap.add_argument("--seed", type=int, default=777)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    vis, tir, rng_m, valid = [], [], [], []
    for i in range(a.frames):
        v, t = scene(rng)
        kind = i % 8
        if kind == 5:  # eclipse: visible at the noise floor
            v = np.clip(rng.normal(3, 2, v.shape), 0, 255).astype(np.uint8)
        elif kind == 6:  # glint: a saturated blob
            yy, xx = np.mgrid[0:128, 0:128]
            cy, cx = rng.uniform(30, 98, 2)
            v = np.where((yy - cy) ** 2 + (xx - cx) ** 2 < rng.uniform(100, 900), 255, v).astype(np.uint8)
        null = kind == 7
        vis.append(v)
        tir.append(t)
        rng_m.append(np.nan if null else rng.uniform(3, 20))
        valid.append(0 if null else 1)
    save_file({"visible": np.stack(vis), "thermal": np.stack(tir),
               "range_m": np.array(rng_m, np.float32), "range_valid": np.array(valid, np.uint8)},
              a.out, metadata={"generator": "training/make_calib.py", "seed": str(a.seed)})
    print("wrote", a.out, a.frames, "frames")


if __name__ == "__main__":
    main()
