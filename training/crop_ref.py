"""Independent numpy reference of the sensor binning and crop, written from `docs/crop-spec.md`.

    python training/crop_ref.py --out fixtures/crop/crop.safetensors
    python training/crop_ref.py --check fixtures/crop/crop.safetensors   # CI: the fixture is this file's

writes the crop golden vectors: two pseudo-random sensor frames (visible u8, thermal u16, from the
xorshift32 stream below so the fixture need not store them), their 4×4 binnings, and crops for a set of
windows covering the edge cases (smallest and largest side, windows leaving the frame, one-pixel overlaps
at the corners, windows from float centres with rounding ties and non-finite inputs).
`tests/crop_conformance.rs` checks `tmf_nostd::crop` against it bit for bit.
"""
from __future__ import annotations

import argparse
import os

import numpy as np

SENSOR, OUT, SIDE_MIN, SIDE_MAX = 512, 128, 32, 1024


def xorshift_frame(seed: int) -> np.ndarray:
    """[512, 512] uint32 from xorshift32 (13, 17, 5), state seeded `seed * 2654435761 + 1` (mod 2^32)."""
    x = (seed * 2654435761 + 1) & 0xFFFFFFFF
    out = np.empty(SENSOR * SENSOR, dtype=np.uint32)
    for i in range(SENSOR * SENSOR):
        x ^= (x << 13) & 0xFFFFFFFF
        x ^= x >> 17
        x ^= (x << 5) & 0xFFFFFFFF
        out[i] = x
    return out.reshape(SENSOR, SENSOR)


def bin4(img: np.ndarray) -> np.ndarray:
    s = img.astype(np.uint64).reshape(OUT, 4, OUT, 4).sum(axis=(1, 3))
    return ((s + 8) // 16).astype(img.dtype)


def round_half_away(x: np.float32) -> float:
    """binary32 value → the nearest integer, ties away from zero (exact in float64)."""
    y = float(x)
    return float(np.sign(y) * np.floor(abs(y) + 0.5))


def window_from_centre(u: float, v: float, side: float) -> tuple[int, int, int]:
    """`docs/crop-spec.md` §2, every step in binary32."""
    u, v, side = np.float32(u), np.float32(v), np.float32(side)
    s = SIDE_MAX if not np.isfinite(side) else int(min(max(round_half_away(side), SIDE_MIN), SIDE_MAX))
    h = np.float32(s) * np.float32(0.5)

    def corner(c):
        if not np.isfinite(c):
            x = 256 - s // 2
        else:
            with np.errstate(over="ignore"):
                x = round_half_away(np.float32(c - h))
        return int(min(max(x, 1 - s), SENSOR - 1))

    return corner(u), corner(v), s


def overlaps(origin: int, s: int) -> np.ndarray:
    """[128, s + 1]: wx(k, x) for the sensor columns x = origin .. origin + s, every one a footprint
    of a window with that origin and side can touch."""
    xs = np.arange(origin, origin + s + 1, dtype=np.int64)
    k = np.arange(OUT, dtype=np.int64)[:, None]
    a = 128 * origin + k * s
    lo = np.maximum(128 * xs[None, :], a)
    hi = np.minimum(128 * xs[None, :] + 128, a + s)
    return np.maximum(hi - lo, 0)


def crop(img: np.ndarray, x0: int, y0: int, s: int) -> np.ndarray:
    assert SIDE_MIN <= s <= SIDE_MAX and 1 - s <= x0 <= SENSOR - 1 and 1 - s <= y0 <= SENSOR - 1
    pad = SIDE_MAX + 1
    padded = np.zeros((SENSOR + 2 * pad,) * 2, dtype=np.int64)  # fill 0 outside the frame
    padded[pad:pad + SENSOR, pad:pad + SENSOR] = img
    region = padded[pad + y0:pad + y0 + s + 1, pad + x0:pad + x0 + s + 1]
    wy, wx = overlaps(y0, s), overlaps(x0, s)
    assert (wx.sum(1) == s).all() and (wy.sum(1) == s).all()
    acc = wy @ region @ wx.T  # < s² · 65535 < 2^37: exact in int64
    s2 = s * s
    return ((acc + s2 // 2) // s2).astype(img.dtype)


# (name, integer window) or (name, float centre u, v and side): the fixture's windows.
WINDOWS = [
    ("whole_frame", (0, 0, 512)), ("copy_128", (37, 300, 128)), ("largest_top_left_pixel", (-1023, -1023, 1024)),
    ("largest_bottom_right_pixel", (511, 511, 1024)), ("smallest_at_corner", (511, 511, 32)),
    ("smallest_inside", (100, 200, 32)), ("largest_leaving_left", (-300, 50, 1024)), ("upsample_odd", (200, 13, 77)),
    ("just_over_128", (5, 400, 129)), ("leaving_top_right", (450, -60, 250)),
    ("centre_3m_target", (300.7, 211.2, 573.4)), ("centre_rounding_ties", (10.5, 500.49997, 85.5)),
    ("centre_non_finite", (float("nan"), float("inf"), float("nan"))),
    ("centre_far_outside_tiny_side", (-5000.0, 5000.0, 3.0)),
]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="fixtures/crop/crop.safetensors")
    ap.add_argument("--check", help="recompute and compare with this fixture instead of writing")
    a = ap.parse_args()
    from safetensors.numpy import load_file, save_file

    raw = xorshift_frame(1)
    vis = (raw % 256).astype(np.uint8)
    tir = (raw % 16384).astype(np.uint16)
    t = {"bin4.visible": bin4(vis), "bin4.thermal": bin4(tir)}
    names = []
    for name, w in WINDOWS:
        if len(w) == 3 and all(isinstance(c, int) for c in w):
            x0, y0, s = w
            centre = [np.nan, np.nan, np.nan]
        else:
            centre = list(w)
            x0, y0, s = window_from_centre(*w)
        names.append(name)
        t[f"{name}.centre"] = np.array(centre, dtype=np.float32)
        t[f"{name}.window"] = np.array([x0, y0, s], dtype=np.int32)
        t[f"{name}.visible"] = crop(vis, x0, y0, s)
        t[f"{name}.thermal"] = crop(tir, x0, y0, s)
    if a.check:
        have = load_file(a.check)
        bad = sorted(k for k in set(t) | set(have) if k not in t or k not in have
                     or t[k].dtype != have[k].dtype or not np.array_equal(t[k], have[k], equal_nan=t[k].dtype.kind == "f"))
        if bad:
            raise SystemExit(f"crop_ref: {a.check} differs from the reference in {bad}")
        print(f"crop_ref: {a.check} matches the numpy reference ({len(names)} windows, bit for bit)")
        return
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    save_file(t, a.out, metadata={"generator": "training/crop_ref.py", "frame": "xorshift32 seed 1",
                                  "windows": ",".join(names)})
    print(f"wrote {a.out}: {len(names)} windows")


if __name__ == "__main__":
    main()
