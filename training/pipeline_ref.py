"""Reference of the whole locate → crop → estimate pipeline on 512×512 sensor frames (tier 1):
the binning and crop of `crop_ref.py` (written from `docs/crop-spec.md`), the locator and the crop
pose network in float64 PyTorch (`tmf_net.py`), and the glue written again here from
`docs/architecture.md`: the contention guard, the window from the centroid estimate (sized by the
admitted LRF range, else by the estimate's own distance), every window step in binary32.

    tmf simulate --out /tmp/pipeline-frames --frames 6 --seed 31 --case mixed     # sensor frames
    python training/pipeline_ref.py --frames /tmp/pipeline-frames/shard-00000.safetensors \
        --out fixtures/tier1/pipeline-fusion.safetensors [--modalities visual]
    python training/pipeline_ref.py --frames ... --int8 --out fixtures/tier3/pipeline-fusion.safetensors

With `--int8` both networks are the int8 blobs run by `int8_ref.py` (numpy integers, written from
`docs/int8-spec.md`), so the head outputs are exact and the fixture is the int8 pipeline's tier 3:
the crate must match the locator's and the pose network's Q16 outputs bit for bit.

The fixture does not store the 512×512 frames: `tests/pipeline_reference.rs` renders them again from
(seed, case, index), checks their SHA-256 against the one recorded here, and applies the same
variants (the LRF reading as recorded, a null return, a contended short return, a far return that
clamps the side, the target shifted to the frame's corner). It then compares the crate's pipeline:
the locator's raw heads and the pose network's raw heads within the tier-1 tolerance, the range
decision and the window exactly (except where the reference sits within `MARGIN` of a rounding
boundary, recorded per case), and the crop bytes through their SHA-256.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math

import numpy as np
from safetensors.numpy import load_file, save_file

from crop_ref import bin4, crop, round_half_away

# torch (and the PyTorch model) only for the f32 reference: the int8 one is numpy alone, so CI can
# re-run it (scripts/ci.d/int8.sh).

F32 = np.float32
SENSOR_FOCAL_PX, SENSOR_CENTRE_PX, CROP_EXTENT_M = F32(955.4041), F32(256.0), F32(1.8)
GUARD_TOLERANCE_M, GUARD_TOLERANCE_FRAC = 0.0, 0.6  # RangeGuard::DEFAULT
SIDE_MIN, SIDE_MAX, SENSOR = 32, 1024, 512
WEIGHTS = {"fusion": ("weights/tmf-net-s.safetensors", "fixtures/models/crop-fusion-random.safetensors"),
           "visual": ("weights/visual-baseline.safetensors", "fixtures/models/crop-visual-random.safetensors")}
WEIGHTS_INT8 = {"fusion": ("weights/tmf-net-s.int8.postcard", "fixtures/blobs/crop-fusion-random.int8.postcard"),
                "visual": ("weights/visual-baseline.int8.postcard", "fixtures/blobs/crop-visual-random.int8.postcard")}
SHIFT = 150  # px: the corner variant moves the image content down and right by this much (fill 0)


def frame_sha256(vis: np.ndarray, tir: np.ndarray) -> str:
    return hashlib.sha256(vis.astype(np.uint8).tobytes() + tir.astype("<u2").tobytes()).hexdigest()


def shift(img: np.ndarray, d: int) -> np.ndarray:
    out = np.zeros_like(img)
    out[d:, d:] = img[:-d, :-d]
    return out


def torch_stages(locator, pose):
    """The two stages in float64 PyTorch: `(locate, estimate)` as `pipeline` calls them."""
    def locate(vis, tir, r, present):
        return locator_run(locator, vis, tir, r, present)

    def estimate(cv, ct, r, used):
        import torch
        with torch.no_grad():
            kp, tie, pose_used = pose(torch.from_numpy(cv[None]), torch.from_numpy(ct[None].astype(np.int32)),
                                      torch.tensor([r], dtype=torch.float64), torch.tensor([used]))
        return kp[0].numpy(), tie[0].numpy(), bool(pose_used[0]), None
    return locate, estimate


def int8_stages(locator, pose):
    """The two stages in int8 (`int8_ref.forward` on the blobs): exact Q16 outputs, dequantised."""
    import int8_ref
    scale = F32(locator[1]["range_scale_m"])

    def locate(vis, tir, r, present):
        q16, used = int8_ref.forward(locator, bin4(vis), bin4(tir), r if present else None)
        raw = int8_ref.dequantise(q16)
        t = raw[:3] * scale  # binary32, as the crate scales the translation head
        return raw[:3], raw[3:7], raw[7:11], used, t, q16

    def estimate(cv, ct, r, used):
        q16, pose_used = int8_ref.forward(pose, cv, ct, r if used else None)
        raw = int8_ref.dequantise(q16)
        return raw[:22], raw[22:26], pose_used, q16
    return locate, estimate


def locator_run(net, vis, tir, r, present):
    import torch
    from tmf_net import postprocess
    with torch.no_grad():
        t_raw, q_raw, dq_raw, used = net(torch.from_numpy(bin4(vis)[None]), torch.from_numpy(bin4(tir)[None].astype(np.int32)),
                                         torch.tensor([r], dtype=torch.float64), torch.tensor([present]))
        t, *_ = postprocess(t_raw, q_raw, dq_raw, net.norm.range_scale_m)
    return t_raw[0].numpy(), q_raw[0].numpy(), dq_raw[0].numpy(), bool(used[0]), t[0].numpy(), None


def window(c: np.ndarray, d: float):
    """`pipeline_geometry::crop_for` then `CropWindow::from_centre`, in binary32; with the distance of
    each rounded quantity from its nearest rounding boundary (px)."""
    cx, cy, cz = (F32(v) for v in c)
    if cz > 0:
        u, v = SENSOR_FOCAL_PX * cx / cz + SENSOR_CENTRE_PX, SENSOR_FOCAL_PX * cy / cz + SENSOR_CENTRE_PX
    else:
        u = v = F32(np.nan)
    d = F32(d)
    side = SENSOR_FOCAL_PX * CROP_EXTENT_M / d if np.isfinite(d) and d > 0 else F32(np.nan)
    margins = []
    if np.isfinite(side):
        s = int(min(max(round_half_away(side), SIDE_MIN), SIDE_MAX))
        if SIDE_MIN < float(side) < SIDE_MAX:
            margins.append(abs(abs(float(side) - math.floor(float(side))) - 0.5))
    else:
        s = SIDE_MAX
    h = F32(s) * F32(0.5)

    def corner(x):
        if not np.isfinite(x):
            return 256 - s // 2
        y = F32(x - h)
        margins.append(abs(abs(float(y) - math.floor(float(y))) - 0.5))
        return int(min(max(round_half_away(y), 1 - s), SENSOR - 1))

    return (corner(u), corner(v), s), min(margins, default=1.0)


def pipeline(locate, estimate, fused, vis, tir, r, present):
    """One pass: the guard, the window, the crop, the pose network (`locate`, `estimate` from
    `torch_stages` or `int8_stages`)."""
    usable = present and math.isfinite(r) and r > 0
    rr = r if math.isfinite(r) else 0.0
    if fused and usable:
        img = locate(vis, tir, rr, False)
        rho = float(np.linalg.norm(img[4]))
        admit_margin = abs((rho - r) - (GUARD_TOLERANCE_M + GUARD_TOLERANCE_FRAC * rho))
        est = locate(vis, tir, rr, True) if rho - r <= GUARD_TOLERANCE_M + GUARD_TOLERANCE_FRAC * rho else img
    else:
        admit_margin = math.inf
        est = locate(vis, tir, rr, usable and fused)
    t_raw, q_raw, dq_raw, used, centroid, loc_q16 = est
    distance = r if used else float(np.linalg.norm(centroid.astype(np.float32).astype(np.float64)))
    (x0, y0, s), margin = window(centroid, distance)
    cv, ct = crop(vis, x0, y0, s), crop(tir, x0, y0, s)
    kp, tie, pose_used, pose_q16 = estimate(cv, ct, rr if used else 0.0, used)
    out = {"locator.raw.translation": np.asarray(t_raw, np.float64), "locator.raw.rotation": np.asarray(q_raw, np.float64),
           "locator.raw.pointing": np.asarray(dq_raw, np.float64),
           "range_used": np.uint8(used), "window": np.array([x0, y0, s], np.int32),
           "window_margin_px": np.float64(margin), "guard_margin_m": np.float64(admit_margin),
           "crop_sha256": hashlib.sha256(cv.tobytes() + ct.astype("<u2").tobytes()).hexdigest(),
           "pose.raw.keypoints": np.asarray(kp, np.float64), "pose.raw.tie_break": np.asarray(tie, np.float64),
           "pose_range_used": np.uint8(bool(pose_used))}
    if loc_q16 is not None:
        out |= {"locator.q16": np.asarray(loc_q16, np.int32), "pose.q16": np.asarray(pose_q16, np.int32)}
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", required=True, help="a sensor-frame shard of `tmf simulate --seed 31 --case mixed`")
    ap.add_argument("--out", help="the fixture to write (or --check one)")
    ap.add_argument("--modalities", default="fusion", choices=sorted(WEIGHTS))
    ap.add_argument("--seed", type=int, default=31, help="the shard's seed, recorded for the test")
    ap.add_argument("--int8", action="store_true", help="the int8 blobs through int8_ref.py (tier 3)")
    ap.add_argument("--check", help="with --int8: recompute and compare with this committed fixture instead of writing")
    a = ap.parse_args()
    if not (a.out or (a.check and a.int8)):
        ap.error("give --out, or --int8 --check FIXTURE")
    d = load_file(a.frames)
    assert d["visible"].shape[1:] == (SENSOR, SENSOR), "need sensor frames (tmf simulate --image sensor)"
    if a.int8:
        import int8_ref
        loc_path, pose_path = WEIGHTS_INT8[a.modalities]
        locate, estimate = int8_stages(int8_ref.read_blob(loc_path), int8_ref.read_blob(pose_path))
        reference = "training/pipeline_ref.py --int8 (crop_ref.py, int8_ref.py: numpy integers)"
    else:
        import torch
        from tmf_net import load_safetensors
        loc_path, pose_path = WEIGHTS[a.modalities]
        locate, estimate = torch_stages(load_safetensors(loc_path).eval().double(), load_safetensors(pose_path).eval().double())
        reference = f"training/pipeline_ref.py (crop_ref.py, tmf_net.py in float64, torch {torch.__version__})"
    fused = a.modalities == "fusion"
    cases, rows = [], []
    for i in range(len(d["frame_index"])):
        vis, tir = d["visible"][i], d["thermal"][i]
        sha = frame_sha256(vis, tir)
        r, present = float(d["range_m"][i]), bool(d["range_valid"][i])
        true_d = float(np.linalg.norm(d["centroid_c"][i]))
        variants = [("measured", r, present, 0), ("null", math.nan, False, 0), ("contended", 0.3 * true_d, True, 0)]
        if i == 0:
            variants.append(("far-return", 100.0, True, 0))
        if i == 1:
            variants.append(("corner", r, present, SHIFT))
        for name, rv, pv, sh in variants:
            v, t = (shift(vis, sh), shift(tir, sh)) if sh else (vis, tir)
            out = pipeline(locate, estimate, fused, v, t, float(np.float32(rv)), pv)
            cases.append({"name": f"frame{int(d['frame_index'][i])}-{name}", "frame_index": int(d["frame_index"][i]),
                          "frame_sha256": sha, "range_m": None if math.isnan(rv) else float(np.float32(rv)),
                          "range_present": pv, "shift": sh,
                          "crop_sha256": out.pop("crop_sha256")})
            rows.append(out)
    tensors = {k: np.stack([r[k] for r in rows]) for k in rows[0]}
    if a.check:
        from safetensors import safe_open
        want = load_file(a.check)
        with safe_open(a.check, framework="np") as h:
            want_cases = json.loads(h.metadata()["cases"])
        assert want_cases == cases, f"{a.check}: the cases differ"
        bad = [k for k in want if not np.array_equal(want[k], tensors[k])]
        assert not bad and set(want) == set(tensors), f"{a.check}: {bad or sorted(set(want) ^ set(tensors))} differ"
        print(f"{a.check}: {len(cases)} cases bit-exact")
        return
    meta = {"cases": json.dumps(cases, allow_nan=False), "modalities": a.modalities, "seed": str(a.seed), "case_selection": "mixed",
            "locator": loc_path, "pose": pose_path, "stage": "pipeline", "precision": "int8" if a.int8 else "f32",
            "reference": reference}
    if a.int8:
        meta |= {f"{k}_sha256": hashlib.sha256(open(p, "rb").read()).hexdigest() for k, p in (("locator", loc_path), ("pose", pose_path))}
    save_file({k: np.ascontiguousarray(v) for k, v in tensors.items()}, a.out, metadata=meta)
    used = int(tensors["range_used"].sum())
    print(f"{a.out}: {len(cases)} cases, range used in {used}, min window margin {tensors['window_margin_px'].min():.4f} px")


if __name__ == "__main__":
    main()
