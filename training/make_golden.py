"""Write the tier-1 golden vectors (docs/architecture.md, golden tiers): a fixed-seed TMF-Net per modality set,
exported to safetensors, and reference outputs computed by the PyTorch model in float64 on
the same (f32) weights, so the expectation carries no f32 rounding of its own.

    python training/make_golden.py --out fixtures

writes, per modality set M in {fusion, visual}:
    fixtures/models/M-random.safetensors   the weights (convert with `tmf convert`)
    fixtures/tier1/M.safetensors           inputs and float64 expected outputs

The same for the shipped, trained weights (their activations have the trained ranges that
random weights do not reach), on the synthetic cases plus real simulator frames:

    python training/make_golden.py --trained weights --frames SHARD.safetensors --out fixtures

writes fixtures/tier1/trained-{fusion,visual}.safetensors for weights/{tmf-net-s,visual-baseline}.

The crop pose network (`CropPoseNet`: convolutional visible stem, keypoint and tie-break heads):

    python training/make_golden.py --crop --out fixtures

writes fixtures/models/crop-M-random.safetensors and fixtures/tier1/crop-M.safetensors (the same
cases as 128×128 crops; expected raw keypoints and tie-break logits in float64). And for the
shipped crop pose networks, on the synthetic cases plus real crops (a crop shard of the pilot's
`crop_pilot` example):

    python training/make_golden.py --trained weights --crop --frames CROP_SHARD.safetensors --out fixtures

writes fixtures/tier1/trained-crop-{fusion,visual}.safetensors for weights/{tmf-net-s,visual-baseline}-crop.
"""
from __future__ import annotations

import argparse
import json
import math
import os

import numpy as np
import torch
from safetensors.numpy import save_file

from tmf_net import Config, CropPoseNet, Normalisation, TMFNet, export_safetensors, postprocess

SEEDS = {"fusion": 1234, "visual": 1235}
CROP_SEEDS = {"fusion": 1236, "visual": 1237}
NORM = Normalisation(visible_mean=0.2, visible_std=0.25, thermal_mean=0.3, thermal_std=0.2)
FULL = 16383


def random_model(modalities: str, crop: bool = False) -> TMFNet | CropPoseNet:
    seed = (CROP_SEEDS if crop else SEEDS)[modalities]
    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed + 1)
    model = (CropPoseNet if crop else TMFNet)(Config(), modalities, NORM, generator=g)
    with torch.no_grad():
        # Non-trivial LayerNorm affines so the golden vectors exercise g and b too.
        for name, p in model.named_parameters():
            if name.endswith(("ln1.weight", "ln2.weight", "norm_f.weight")):
                p.copy_(1 + 0.1 * torch.randn(p.shape, generator=g))
            elif name.endswith(("ln1.bias", "ln2.bias", "norm_f.bias")):
                p.copy_(0.1 * torch.randn(p.shape, generator=g))
    return model.eval()


def scene(rng: np.random.Generator, n: int = 128):
    """A crude target: a bright rotated rectangle with a panel grid on a dark, noisy background;
    the thermal image a warm silhouette with a gradient on cold space."""
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float64)
    cx, cy = rng.uniform(30, 98, size=2)
    a, b = rng.uniform(10, 35, size=2)
    th = rng.uniform(0, math.pi)
    u = (xx - cx) * math.cos(th) + (yy - cy) * math.sin(th)
    v = -(xx - cx) * math.sin(th) + (yy - cy) * math.cos(th)
    mask = (np.abs(u) < a) & (np.abs(v) < b)
    grid = 0.7 + 0.3 * ((np.floor(u / 4) + np.floor(v / 4)) % 2)
    vis = np.where(mask, rng.uniform(80, 230) * grid, 3) + rng.normal(0, 4, (n, n))
    hot = rng.uniform(0.45, 0.8) * FULL
    tir = np.where(mask, hot + 0.05 * FULL * u / a, 0.08 * FULL) + rng.normal(0, 30, (n, n))
    return (np.clip(np.rint(vis), 0, 255).astype(np.uint8),
            np.clip(np.rint(tir), 0, FULL).astype(np.uint16))


def cases():
    """(name, visible, thermal, range_m, range_present): at least 16, edge cases first."""
    rng = np.random.default_rng(20261212)
    n = 128
    out = []
    vis, tir = scene(rng)
    out.append(("zero-image", np.zeros((n, n), np.uint8), np.zeros((n, n), np.uint16), 10.0, True))
    out.append(("saturated-image", np.full((n, n), 255, np.uint8), np.full((n, n), FULL, np.uint16), 10.0, True))
    out.append(("lrf-null", vis, tir, math.nan, False))
    out.append(("min-range-3m", vis, tir, 3.0, True))
    out.append(("max-range-20m", vis, tir, 20.0, True))
    out.append(("range-nan", vis, tir, math.nan, True))
    out.append(("range-negative", vis, tir, -1.0, True))
    out.append(("range-inf", vis, tir, math.inf, True))
    out.append(("range-zero", vis, tir, 0.0, True))
    out.append(("checkerboard", ((np.indices((n, n)).sum(0) % 2) * 255).astype(np.uint8),
                ((np.indices((n, n)).sum(0) % 2) * FULL).astype(np.uint16), 7.5, True))
    out.append(("noise", rng.integers(0, 256, (n, n), dtype=np.uint8),
                rng.integers(0, FULL + 1, (n, n)).astype(np.uint16), 12.0, True))
    for i in range(9):
        v, t = scene(rng)
        present = i != 4
        out.append((f"scene-{i}", v, t, float(rng.uniform(3, 20)) if present else math.nan, present))
    return out


TRAINED = {"fusion": "tmf-net-s", "visual": "visual-baseline"}
# Simulator frames added to the trained tiers: the first frame of each case code
# (0 A, 1 B, 2 C, 3 cycle) in the shard, with its LRF reading as recorded.
FRAME_CASES = (0, 1, 2, 3)


def sim_frames(path: str):
    from safetensors.numpy import load_file
    d = load_file(path)
    out = []
    for code in FRAME_CASES:
        i = int(np.flatnonzero(d["case"] == code)[0])
        present = bool(d["range_valid"][i])
        out.append((f"sim-case{code}-frame{int(d['frame_index'][i])}", d["visible"][i], d["thermal"][i],
                    float(d["range_m"][i]) if present else math.nan, present))
    return out


def stack(cs):
    """The cases' inputs as arrays: visible, thermal, range (f32), range present."""
    return (np.stack([c[1] for c in cs]), np.stack([c[2] for c in cs]), np.array([c[3] for c in cs], np.float32),
            np.array([c[4] for c in cs], bool))


def write_tier1(model, modalities, cs, path, model_ref, seed):
    vis, tir, rng_m, present = stack(cs)
    ref = model.double()
    with torch.no_grad():
        t_raw, q_raw, dq_raw, used = ref(torch.from_numpy(vis), torch.from_numpy(tir.astype(np.int32)),
                                         torch.from_numpy(rng_m.astype(np.float64)), torch.from_numpy(present))
        t, q, dq, err, q_ok, dq_ok = postprocess(t_raw, q_raw, dq_raw, model.norm.range_scale_m)
    tensors = {
        "visible": vis, "thermal": tir, "range_m": rng_m, "range_present": present.astype(np.uint8),
        "expected.raw.translation": t_raw.numpy(), "expected.raw.rotation": q_raw.numpy(),
        "expected.raw.pointing": dq_raw.numpy(), "expected.translation_m": t.numpy(),
        "expected.rotation": q.numpy(), "expected.pointing": dq.numpy(),
        "expected.pointing_error_rad": err.numpy(), "expected.range_used": used.numpy().astype(np.uint8),
    }
    meta = {"cases": json.dumps([c[0] for c in cs]), "modalities": modalities, "model": model_ref, "seed": seed,
            "reference": f"training/tmf_net.py in float64, torch {torch.__version__}"}
    save_file({k: np.ascontiguousarray(v) for k, v in tensors.items()}, path, metadata=meta)
    return ref, vis, tir, rng_m, present


def write_crop_tier1(model, modalities, cs, path, model_ref, seed, f32_reference=False):
    """With `f32_reference`, also PyTorch's own float32 outputs (`reference_f32.raw.*`, stored as
    float64): the crate's tier-1 bound on a case where f32 rounding alone moves the reference by
    more than the tolerance (`CropCase::tier1_bound` in tmf-host/src/fixtures.rs)."""
    vis, tir, rng_m, present = stack(cs)
    tensors = {}
    if f32_reference:
        with torch.no_grad():
            kp32, tie32, depth32, _ = model.float().forward_all(torch.from_numpy(vis), torch.from_numpy(tir.astype(np.int32)),
                                                                torch.from_numpy(rng_m), torch.from_numpy(present))
        tensors |= {"reference_f32.raw.keypoints": kp32.double().numpy(),
                    "reference_f32.raw.tie_break": tie32.double().numpy()}
        if depth32 is not None:
            tensors["reference_f32.raw.depth"] = depth32[:, 0].double().numpy()
    ref = model.double()
    with torch.no_grad():
        kp, tie, depth, used = ref.forward_all(torch.from_numpy(vis), torch.from_numpy(tir.astype(np.int32)),
                                               torch.from_numpy(rng_m.astype(np.float64)), torch.from_numpy(present))
    if depth is not None:  # the optional depth head: `[cases]`
        tensors["expected.raw.depth"] = depth[:, 0].numpy()
    tensors |= {"visible": vis, "thermal": tir, "range_m": rng_m, "range_present": present.astype(np.uint8),
                "expected.raw.keypoints": kp.numpy(), "expected.raw.tie_break": tie.numpy(),
                "expected.range_used": used.numpy().astype(np.uint8)}
    meta = {"cases": json.dumps([c[0] for c in cs]), "modalities": modalities, "model": model_ref, "seed": seed,
            "stage": "crop", "reference": f"training/tmf_net.py CropPoseNet in float64, torch {torch.__version__}"}
    save_file({k: np.ascontiguousarray(v) for k, v in tensors.items()}, path, metadata=meta)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="fixtures")
    ap.add_argument("--crop", action="store_true", help="write the crop pose network's fixtures only")
    ap.add_argument("--trained", help="directory of the shipped safetensors: write the trained tiers instead")
    ap.add_argument("--frames", help="simulator shard whose frames join the trained tiers")
    args = ap.parse_args()
    os.makedirs(f"{args.out}/models", exist_ok=True)
    os.makedirs(f"{args.out}/tier1", exist_ok=True)
    cs = cases()
    if args.crop and not args.trained:
        for modalities in CROP_SEEDS:
            model = random_model(modalities, crop=True)
            export_safetensors(model, f"{args.out}/models/crop-{modalities}-random.safetensors")
            write_crop_tier1(model, modalities, cs, f"{args.out}/tier1/crop-{modalities}.safetensors",
                             f"models/crop-{modalities}-random.safetensors", str(CROP_SEEDS[modalities]))
            print(f"crop-{modalities}", "cases", len(cs), "params", sum(p.numel() for p in model.parameters()))
        return
    if args.trained:
        from tmf_net import load_safetensors
        if not args.frames:
            raise SystemExit("--trained needs --frames SHARD.safetensors")
        cs = cs + sim_frames(args.frames)
        if args.crop:
            for modalities, stem in TRAINED.items():
                model = load_safetensors(f"{args.trained}/{stem}-crop.safetensors").eval()
                write_crop_tier1(model, modalities, cs, f"{args.out}/tier1/trained-crop-{modalities}.safetensors",
                                 f"weights/{stem}-crop.safetensors", "trained", f32_reference=True)
                print(f"trained-crop-{modalities}: cases {len(cs)}")
            return
        for modalities, stem in TRAINED.items():
            model = load_safetensors(f"{args.trained}/{stem}.safetensors").eval()
            write_tier1(model, modalities, cs, f"{args.out}/tier1/trained-{modalities}.safetensors",
                        f"weights/{stem}.safetensors", "trained")
            print(f"trained-{modalities}: cases {len(cs)}")
        return
    for modalities in SEEDS:
        model = random_model(modalities)
        export_safetensors(model, f"{args.out}/models/{modalities}-random.safetensors")
        ref, vis, tir, rng_m, present = write_tier1(model, modalities, cs, f"{args.out}/tier1/{modalities}.safetensors",
                                                    f"models/{modalities}-random.safetensors", str(SEEDS[modalities]))
        print(modalities, "cases", len(cs), "params", sum(p.numel() for p in model.parameters()))
        if modalities == "fusion":
            write_rollout(ref, vis, tir, rng_m, present, f"{args.out}/tier1/rollout-fusion.safetensors")


def rollout(attn: list[torch.Tensor]) -> torch.Tensor:
    """Attention rollout (Abnar & Zuidema 2020): head mean, + identity, row renormalisation,
    product through the layers; the CLS row. attn: per layer [B, H, N, N] → [B, N]."""
    r = None
    for p in attn:
        a = p.mean(dim=1)
        a = 0.5 * a + 0.5 * torch.eye(a.shape[-1], dtype=a.dtype)
        a = a / a.sum(dim=-1, keepdim=True)
        r = a if r is None else a @ r
    return r[:, 0, :]


ROLLOUT_CASE = "scene-0"


def write_rollout(model, vis, tir, rng_m, present, path):
    """The rollout of one case, for the host's observer-based rollout test."""
    i = [c[0] for c in cases()].index(ROLLOUT_CASE)
    attn = []
    with torch.no_grad():
        model(torch.from_numpy(vis[i:i + 1]), torch.from_numpy(tir[i:i + 1].astype(np.int32)),
              torch.from_numpy(rng_m[i:i + 1].astype(np.float64)), torch.from_numpy(present[i:i + 1]), attn_out=attn)
    save_file({"rollout": rollout(attn)[0].numpy()}, path, metadata={"case": ROLLOUT_CASE, "case_index": str(i)})


if __name__ == "__main__":
    main()
