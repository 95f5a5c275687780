"""Pilot: which formulation learns the attitude on crops? (the locate → crop → estimate design's first question)

    python training/pilot_crops.py --variant symtb --train data/pilot/train --val data/pilot/val \
        --out runs/pilot-symtb --minutes 45 --threads 1

Data: `tmf-sim`'s `crop_pilot` example (128×128 crop windows around the true centroid, ±10 % centre and
±15 % side jitter, side = f·1.8 m/|c_C| on the 512×512 sensor). The network is TMF-Net-S's encoder
(D 64, 4 heads, 4 layers, MLP 256) on `[CLS, T_v (64)]`, visible only: the question is the head and
stem formulation, not the fusion. Rotation targets are allocentric: `R_allo = R_ray^T R`, with `R_ray`
the shortest arc taking +z onto the ray through the crop centre.

Variants (each one change from `symtb`, except `plain`):
- `plain`:  6-D rotation (Gram–Schmidt), chordal loss to the true rotation.
- `symtb`:  chordal loss taken as the minimum over the body's four near-symmetries about z
            (`R S_k`), plus a 4-way tie-break head trained to name the symmetry the rotation head chose
            (cross-entropy on argmin_k); the answer is `R̂ S_k̂^T`.
- `conv`:   `symtb` with a convolutional stem (four 3×3 stride-2 convolutions, 1→16→32→64→64, GELU)
            in place of the 16-px patch projection: the same 8×8 token grid.
- `kpsym`:  the 11 Tango keypoints regressed in crop pixels from CLS, the loss the minimum over the four
            symmetric labellings, the same tie-break head; the pose is solved by EPnP + LM (OpenCV) on the
            crop camera, then the tie-break applied.
- `curric`: `symtb`, but training frames are drawn only from allocentric attitudes within θ of the
            identity, θ widening from 60° to 180° over the first half of the time budget.
- `kpconv`, `kpcurric`: `kpsym` with the convolutional stem, or with the curriculum.
- `fusion`: the flight crate's crop pose network itself (`tmf_net.CropPoseNet`, fusion: the `kpconv`
            visible stem, thermal patches, the LRF range token) with `kpsym`'s loss; 10 % of the training
            frames have their range replaced by a null return so that the null token is learned.
            With `--depth-head`, a third head regresses `ln(|c_C| / d_crop)` (the centroid's distance
            over the one the crop side is sized for: smooth L1, weight `DEPTH_WEIGHT`), the depth the
            crate's decode uses when no range is; validation logs its error and the PnP's on the
            validation crops without a range return.

The budget is the process's CPU time (`time.process_time`), not wall time, so runs side by side on a
shared machine get equal compute whatever else runs; with one thread the two agree on an idle core.

Validation every `--val-every` steps on the whole validation set logs φ (plain: after the tie-break),
φ modulo the symmetry, their medians, the shares under 10°, and the tie-break accuracy to `OUT/log.csv`;
`OUT/curve.png` plots them. Resumable: `OUT/checkpoint.pt` is picked up (the time already spent counts).
"""
from __future__ import annotations

import argparse
import csv
import glob
import json
import math
import os
import time

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.numpy import load_file
from torch import nn

from tmf_net import KEYPOINT_COUNT, Config, ConvStem, EncoderLayer, Head, Linear, TMFNet
from train import BODY_Z_SYMMETRY, KEYPOINTS, quat_to_matrix

VARIANTS = ("plain", "symtb", "conv", "kpsym", "curric", "kpconv", "kpcurric", "fusion")
KEYPOINT_HEAD = ("kpsym", "kpconv", "kpcurric", "fusion")
RANGE_DROPOUT = 0.1
KEYPOINT_MAP_ROLES = (None, "output", "aux")  # FusionNet's keypoint map: none, the keypoints, an auxiliary loss
AUX_MAP_WEIGHT = 0.5  # `--aux-map`: the auxiliary keypoint map's loss beside the CLS keypoint head's
DEPTH_WEIGHT = 1.0  # `--depth-head`: the depth loss beside the keypoints' (both smooth L1 on ~0.05-sized errors)  # `fusion`: share of training frames whose LRF return is replaced by a null one
CONV_STEM = ("conv", "kpconv")
CURRICULUM = ("curric", "kpcurric")
SENSOR_F = 256.0 / math.tan(math.radians(15.0))  # 512×512 sensor, 30° field of view
CROP = 128
SYM_R = quat_to_matrix(BODY_Z_SYMMETRY)  # [4,3,3] S_k


def load(path: str) -> dict[str, torch.Tensor]:
    shards = sorted(glob.glob(os.path.join(path, "shard-*.safetensors")))
    if not shards:
        raise SystemExit(f"no shards in {path}")
    parts = [(load_file(s), load_file(s.replace("shard-", "crop-"))["crop"]) for s in shards]
    vis = np.concatenate([p["visible"] for p, _ in parts])
    out = {"visible": torch.from_numpy(vis)}
    out["thermal"] = torch.from_numpy(np.concatenate([p["thermal"] for p, _ in parts]).astype(np.int16))  # 14-bit counts
    out["range_valid"] = torch.from_numpy(np.concatenate([p["range_valid"] for p, _ in parts]).astype(bool))
    for k in ("q", "t", "centroid_c", "range_m"):
        out[k] = torch.from_numpy(np.concatenate([p[k] for p, _ in parts]))
    out["case"] = torch.from_numpy(np.concatenate([p["case"] for p, _ in parts]).astype(np.int64))  # 0 A, 1 B, 2 C, 3 cycle
    out["crop"] = torch.from_numpy(np.concatenate([c for _, c in parts]))
    r_cam = quat_to_matrix(out["q"])
    r_ray = ray_rotation(out["crop"])
    out["r_cam"], out["r_ray"] = r_cam, r_ray
    out["r_allo"] = r_ray.transpose(1, 2) @ r_cam
    return out


def ray_rotation(crop: torch.Tensor) -> torch.Tensor:
    """[N,3] crop windows → [N,3,3]: the shortest arc taking +z onto the ray through the window centre."""
    d = torch.stack([(crop[:, 0] - 256.0) / SENSOR_F, (crop[:, 1] - 256.0) / SENSOR_F, torch.ones(len(crop))], -1)
    d = d / d.norm(dim=-1, keepdim=True)
    z = torch.tensor([0.0, 0.0, 1.0]).expand_as(d)
    axis = torch.cross(z, d, dim=-1)
    s, c = axis.norm(dim=-1), d[:, 2]
    k = axis / s.clamp_min(1e-12)[:, None]
    kx = torch.zeros(len(d), 3, 3)
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx = kx - kx.transpose(1, 2)
    eye = torch.eye(3).expand(len(d), 3, 3)
    return eye + s[:, None, None] * kx + (1 - c)[:, None, None] * (kx @ kx)


def crop_camera(crop: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """[N,3] windows → focal length and principal point (crop pixels) of the crop's pinhole camera."""
    k = CROP / crop[:, 2]
    return SENSOR_F * k, CROP / 2 - (crop[:, 0] - 256.0) * k, CROP / 2 - (crop[:, 1] - 256.0) * k


def keypoints_px(r_cam: torch.Tensor, t: torch.Tensor, crop: torch.Tensor) -> torch.Tensor:
    """[N,3,3], [N,3], [N,3] → [N,11,2] keypoints projected into the crop (pixels)."""
    p = r_cam @ KEYPOINTS.T.to(r_cam.device) + t[:, :, None]  # [N,3,11]
    f, cx, cy = crop_camera(crop)
    uv = p[:, :2] / p[:, 2:].clamp_min(0.1)
    return torch.stack([f[:, None] * uv[:, 0] + cx[:, None], f[:, None] * uv[:, 1] + cy[:, None]], -1)


def quarter_turn_images(img: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """[B,H,W] images, [B] quarter turns (0..3) → each image turned by `torch.rot90(·, k, (-2, -1))`."""
    out = img.clone()
    for q in range(1, 4):
        m = k == q
        if m.any():
            out[m] = torch.rot90(img[m], q, (-2, -1))
    return out


def quarter_turn_px(kp: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """[B,N,2] crop-pixel points (x, y; pixel i spans [i, i+1)), [B] quarter turns → the same points in
    the crop turned by `quarter_turn_images`: one turn maps (x, y) to (y, 128 − x)."""
    x, y = kp[..., 0], kp[..., 1]
    turns = torch.stack([torch.stack([x, y], -1), torch.stack([y, CROP - x], -1),
                         torch.stack([CROP - x, CROP - y], -1), torch.stack([CROP - y, x], -1)])  # [4,B,N,2]
    return turns[k, torch.arange(len(k))]


def check_quarter_turn() -> None:
    """The label turn matches the image turn: a marked pixel lands where the turned point says."""
    g = torch.Generator().manual_seed(0)
    pts = torch.rand(64, 1, 2, generator=g) * CROP
    img = torch.zeros(64, CROP, CROP)
    ij = pts.floor().long()
    img[torch.arange(64), ij[:, 0, 1], ij[:, 0, 0]] = 1.0
    k = torch.arange(64) % 4
    turned, moved = quarter_turn_images(img, k), quarter_turn_px(pts, k).floor().long()
    hit = turned[torch.arange(64), moved[:, 0, 1].clamp(0, CROP - 1), moved[:, 0, 0].clamp(0, CROP - 1)]
    if not bool((hit == 1.0).all()):
        raise SystemExit("quarter_turn_px does not match quarter_turn_images")


def gram_schmidt(x: torch.Tensor) -> torch.Tensor:
    """[N,6] → [N,3,3] rotation with the first two columns from the two 3-vectors."""
    a, b = x[:, :3], x[:, 3:]
    e1 = F.normalize(a, dim=-1)
    e2 = F.normalize(b - (e1 * b).sum(-1, keepdim=True) * e1, dim=-1)
    return torch.stack([e1, e2, torch.cross(e1, e2, dim=-1)], -1)


def angle_deg(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    tr = (a.transpose(1, 2) @ b).diagonal(dim1=1, dim2=2).sum(-1)
    return torch.rad2deg(torch.acos(((tr - 1) / 2).clamp(-1, 1)))


def log_depth_ratio(b) -> torch.Tensor:
    """[N] the depth head's target: ln(|c_C| / d_crop), d_crop = f · 1.8 m / side."""
    d_crop = SENSOR_F * 1.8 / b["crop"][:, 2]
    return torch.log(b["centroid_c"].norm(dim=-1) / d_crop)


class PilotNet(nn.Module):
    def __init__(self, variant: str, mean: float, std: float):
        super().__init__()
        cfg = Config()
        d = cfg.dim
        self.variant, self.mean, self.std, self.patch = variant, mean, std, cfg.patch
        self.stem = ConvStem(d) if variant in CONV_STEM else nn.Linear(cfg.patch * cfg.patch, d)
        self.cls = nn.Parameter(torch.randn(d) * 0.02)
        self.pos = nn.Parameter(torch.randn(1 + cfg.patches, d) * 0.02)
        self.layers = nn.ModuleList(EncoderLayer(cfg, 1e-5) for _ in range(cfg.layers))
        self.norm = nn.LayerNorm(d)
        self.main = Head(cfg, 22 if variant in KEYPOINT_HEAD else 6)
        self.tie = Head(cfg, 4)

    def forward(self, vis, *_):
        """`vis` [B,128,128] u8 (the thermal image and range, passed to every variant, are unused)."""
        x = (vis.float() / 255.0 - self.mean) / self.std
        tok = self.stem(x) if self.variant in CONV_STEM else self.stem(TMFNet.patchify_static(x, self.patch))
        x = torch.cat([self.cls.expand(len(tok), 1, -1), tok], 1) + self.pos
        for layer in self.layers:
            x = layer(x)
        c = self.norm(x[:, 0])
        return self.main(c), self.tie(c)


class KeypointMap(nn.Module):
    """The keypoint map, a spatial keypoint head (measured here, not in the flight crate:
    training/README.md, "The keypoint map"): on each of the 64 visible token states entering the
    last layer (its own LayerNorm, then
    64 → 64 → 33 with GELU), 11 logits and 11 offsets `(du, dv)`; keypoint k is the softmax over the
    tokens of its logits weighting the token's cell centre plus its offset (integral regression).
    Cell centres and offsets are in the keypoint head's units, `(px − 64) / 64`: cell `(row, col)`
    of the 8×8 grid is centred at `((col − 3.5) / 4, (row − 3.5) / 4)`, and an offset of 1 raw unit
    is a quarter of that range (one cell). Output `[B, 22]`, `u, v` per point, as the CLS head's."""

    OFFSET_SCALE = 0.25

    def __init__(self, cfg: Config, eps: float):
        super().__init__()
        g = int(round(math.sqrt(cfg.patches)))
        self.norm = nn.LayerNorm(cfg.dim, eps=eps)
        self.fc1 = Linear(cfg.dim, cfg.head_hidden)
        self.fc2 = Linear(cfg.head_hidden, 3 * KEYPOINT_COUNT)
        idx = torch.arange(cfg.patches)
        centres = torch.stack([(idx % g).float(), (idx // g).float()], -1)
        self.register_buffer("centres", ((centres - (g - 1) / 2) / (g / 2)), persistent=False)  # [64, 2]

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        """tokens [B, 64, D] → keypoints [B, 22]."""
        k = KEYPOINT_COUNT
        h = self.fc2(F.gelu(self.fc1(self.norm(tokens))))  # [B, 64, 33]
        p = h[..., :k].softmax(dim=1)  # [B, 64, 11]: over the tokens
        off = h[..., k:].reshape(*h.shape[:2], k, 2) * self.OFFSET_SCALE  # [B, 64, 11, 2]
        kp = (p[..., None] * (self.centres.to(h.dtype)[None, :, None, :] + off)).sum(1)  # [B, 11, 2]
        return kp.reshape(len(kp), 2 * k)


class FusionNet(nn.Module):
    """`fusion`: the crate's `CropPoseNet`, called like the other variants."""

    def __init__(self, vis_mean: float, vis_std: float, tir_mean: float, tir_std: float, depth_head: bool = False,
                 keypoint_map: str | None = None):
        super().__init__()
        from tmf_net import CropPoseNet, Normalisation
        self.variant = "fusion"
        self.net = CropPoseNet(Config(), "fusion", Normalisation(visible_mean=vis_mean, visible_std=vis_std,
                                                                 thermal_mean=tir_mean, thermal_std=tir_std),
                               depth_head=depth_head)
        # `--keypoint-map` ("output"): the map's keypoints replace the CLS head's (which stays, unused);
        # `--aux-map` ("aux"): the map is trained beside the CLS head, its loss an auxiliary one.
        # Either way the map lives here, not in the exported network.
        assert keypoint_map in KEYPOINT_MAP_ROLES
        self.map_role = keypoint_map
        self.kp_map = KeypointMap(Config(), self.net.norm.layernorm_eps) if keypoint_map else None

    def forward(self, vis, tir, rng, valid):
        """(keypoints, tie-break, depth), then the auxiliary map's keypoints in training with `aux`."""
        feats = [] if self.kp_map is not None else None
        kp, tie, depth, _ = self.net.forward_all(vis, tir, rng, valid, features_out=feats)
        if feats is None:
            return kp, tie, depth
        mapped = self.kp_map(feats[0][:, 1:1 + self.net.cfg.patches])
        if self.map_role == "output":
            return mapped, tie, depth
        return (kp, tie, depth, mapped) if self.training else (kp, tie, depth)


def symmetric_keypoint_loss(kp, b):
    """[N, 22] keypoints → [N, 4]: the smooth-L1 loss against each of the four symmetric labellings."""
    sym = SYM_R.to(kp.device)
    kp = kp.float().view(-1, 11, 2)

    def target(k):
        px = keypoints_px(b["r_cam"] @ sym[k], b["t"], b["crop"])
        return quarter_turn_px(px, b["quarter"]) if "quarter" in b else px
    return torch.stack([F.smooth_l1_loss(kp, (target(k) - 64) / 64, beta=0.02, reduction="none").mean((1, 2))
                        for k in range(4)], 1)


def loss_fn(variant: str, out, tie, b, depth=None, aux=None):
    """Returns (loss, k*): k* the symmetry the main head's answer is closest to (the tie-break label).
    `depth`: the depth head's output [N,1], when the network has one."""
    r_gt = b["r_allo"]
    sym = SYM_R.to(r_gt.device)
    if variant in KEYPOINT_HEAD:
        per = symmetric_keypoint_loss(out, b)
    else:
        r = gram_schmidt(out.float())
        per = torch.stack([((r - r_gt @ sym[k]) ** 2).sum((1, 2)) for k in range(4)], 1)  # chordal²
    if variant == "plain":
        return per[:, 0].mean(), torch.zeros(len(per), dtype=torch.long, device=per.device)
    lmin, kstar = per.min(1)
    loss = lmin.mean() + 0.5 * F.cross_entropy(tie.float(), kstar)
    if depth is not None:
        loss = loss + DEPTH_WEIGHT * F.smooth_l1_loss(depth.float()[:, 0], log_depth_ratio(b), beta=0.02)
    if aux is not None:
        loss = loss + AUX_MAP_WEIGHT * symmetric_keypoint_loss(aux, b).min(1).values.mean()
    return loss, kstar


CENTROID_B = np.array([0.0, 0.009496761, 0.16883956])  # Tango's centroid, body frame (m), as the crate's


def pnp_allo(kp: np.ndarray, crop: np.ndarray, r_ray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[N,11,2] crop-pixel keypoints → ([N,3,3] allocentric rotations, [N] centroid distances |c_C|)
    by EPnP refined with LM."""
    import cv2
    f, cx, cy = (a.numpy() for a in crop_camera(torch.from_numpy(crop)))
    out, dist = np.tile(np.eye(3), (len(kp), 1, 1)), np.full(len(kp), np.nan)
    obj = KEYPOINTS.double().numpy()
    for i in range(len(kp)):
        cam = np.array([[f[i], 0, cx[i]], [0, f[i], cy[i]], [0, 0, 1]])
        ok, rv, tv = cv2.solvePnP(obj, kp[i].astype(np.float64), cam, None, flags=cv2.SOLVEPNP_EPNP)
        if ok:
            rv, tv = cv2.solvePnPRefineLM(obj, kp[i].astype(np.float64), cam, None, rv, tv)
            r = cv2.Rodrigues(rv)[0]
            out[i] = r_ray[i].T @ r
            dist[i] = np.linalg.norm(r @ CENTROID_B + tv[:, 0])
    return out, dist


def validate(net, variant, val, batch=250):
    dev = next(net.parameters()).device
    net.eval()
    with torch.no_grad():
        outs = [net(*(val[k][s:s + batch].to(dev) for k in ("visible", "thermal", "range_m", "range_valid")))
                for s in range(0, len(val["q"]), batch)]
    net.train()
    main = torch.cat([o[0] for o in outs]).float().cpu()
    tie = torch.cat([o[1] for o in outs]).float().cpu()
    depth_m = {}
    if variant in KEYPOINT_HEAD:
        kp = (main.view(-1, 11, 2) * 64 + 64).numpy()
        r, pnp_dist = pnp_allo(kp, val["crop"].numpy(), val["r_ray"].numpy())
        r = torch.from_numpy(r).float()
        # The depth without a range: on the crops whose LRF return is null, the PnP's and the head's.
        null = ~val["range_valid"]
        true_d = val["centroid_c"].norm(dim=-1).double()
        rel = lambda d: float(((torch.as_tensor(d) - true_d).abs() / true_d)[null].median() * 100)  # noqa: E731
        depth_m["depth_null_pnp_pct"] = rel(pnp_dist)
        if len(outs[0]) > 2 and outs[0][2] is not None:
            head = torch.cat([o[2] for o in outs]).float().cpu()[:, 0].double()
            d_crop = SENSOR_F * 1.8 / val["crop"][:, 2].double()
            depth_m["depth_null_head_pct"] = rel(d_crop * head.exp())
    else:
        r = gram_schmidt(main)
    r_gt = val["r_allo"]
    per = torch.stack([angle_deg(r, r_gt @ SYM_R[k]) for k in range(4)], 1)
    sym, kstar = per.min(1)
    khat = torch.zeros_like(kstar) if variant == "plain" else tie.argmax(1)
    plain = angle_deg(r @ SYM_R[khat].transpose(1, 2), r_gt)
    by_case = {f"phi_median_{c}": float(plain[val["case"] == k].median()) if bool((val["case"] == k).any()) else float("nan")
               for k, c in enumerate(CASES)}
    return {"phi_mean": float(plain.mean()), "phi_median": float(plain.median()),
            "phi_lt10": float((plain < 10).float().mean()), "sym_mean": float(sym.mean()),
            "sym_median": float(sym.median()), "sym_lt10": float((sym < 10).float().mean()),
            "tie_acc": float((khat == kstar).float().mean()), **by_case,
            "depth_null_pnp_pct": float("nan"), "depth_null_head_pct": float("nan"), **depth_m}


CASES = ("a", "b", "c", "cycle")  # the shards' `case` codes 0..3
FIELDS = ["step", "elapsed_s", "wall_s", "lr", "train_loss", "phi_mean", "phi_median", "phi_lt10", "sym_mean", "sym_median",
          "sym_lt10", "tie_acc", "curriculum_deg"] + [f"phi_median_{c}" for c in CASES] + ["depth_null_pnp_pct", "depth_null_head_pct"]


def plot(log_path, png_path, title):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = [r for r in csv.DictReader(open(log_path)) if r["phi_mean"]]
    if not rows:
        return
    m = [float(r["elapsed_s"]) / 60 for r in rows]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    for key, lab in (("phi_mean", "φ mean"), ("phi_median", "φ median"), ("sym_mean", "φ mod sym mean"),
                     ("sym_median", "φ mod sym median")):
        ax[0].plot(m, [float(r[key]) for r in rows], "o-", ms=3, label=lab)
    ax[0].set_ylabel("deg"); ax[0].legend(fontsize=7)
    ax[1].plot(m, [float(r["tie_acc"]) for r in rows], "o-", ms=3, label="tie-break accuracy")
    ax[1].plot(m, [float(r["phi_lt10"]) for r in rows], "o-", ms=3, label="share φ < 10°")
    ax[1].plot(m, [float(r["sym_lt10"]) for r in rows], "o-", ms=3, label="share φ mod sym < 10°")
    ax[1].legend(fontsize=7)
    ax[2].plot(m, [float(r["train_loss"]) for r in rows]); ax[2].set_yscale("log"); ax[2].set_title("train loss")
    for a in ax:
        a.set_xlabel("CPU minutes"); a.grid(alpha=.3)
    fig.suptitle(title); fig.tight_layout(); fig.savefig(png_path, dpi=100); plt.close(fig)


def export_crop_net(net: nn.Module, path: str) -> None:
    """A `kpconv` pilot network as the flight crate's crop pose network (visual): the same stem, encoder
    and heads; the pilot has no modality embeddings, so they are zero. A `fusion` network is one."""
    from tmf_net import CropPoseNet, Normalisation, export_safetensors
    if net.variant == "fusion" and net.map_role == "output":
        raise SystemExit("the flight crate has no keypoint map: a --keypoint-map network is not exported")
    if net.variant == "fusion":
        export_safetensors(net.net.eval(), path)
        return
    assert net.variant == "kpconv", "only the kpconv and fusion pilots have the crop pose network's structure"
    out = CropPoseNet(Config(), "visual", Normalisation(visible_mean=net.mean, visible_std=net.std))
    sd = {"visible_stem." + k[len("stem."):] if k.startswith("stem.") else
          "norm_f." + k[len("norm."):] if k.startswith("norm.") else
          "keypoints." + k[len("main."):] if k.startswith("main.") else
          "tie_break." + k[len("tie."):] if k.startswith("tie.") else k: v for k, v in net.state_dict().items()}
    sd["modality"] = torch.zeros_like(out.modality)
    out.load_state_dict(sd)
    export_safetensors(out.eval(), path)


def case_sampling_weights(spec: str, case: torch.Tensor) -> torch.Tensor:
    """Per-crop sampling weights from `A,B,C,CYCLE` case weights (the shards' case codes 0..3)."""
    try:
        w = [float(x) for x in spec.split(",")]
    except ValueError:
        raise SystemExit(f"--case-weights {spec!r}: four numbers, A,B,C,CYCLE")
    if len(w) != len(CASES) or any(not math.isfinite(x) or x < 0 for x in w) or sum(w) <= 0:
        raise SystemExit(f"--case-weights {spec!r}: four finite non-negative numbers (A,B,C,CYCLE), not all zero")
    per_crop = torch.tensor(w, dtype=torch.float64)[case]
    shares = [float(per_crop[case == k].sum() / per_crop.sum()) for k in range(len(CASES))]
    print("case sampling shares (A B C cycle): " + " ".join(f"{x:.3f}" for x in shares))
    return per_crop


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--variant", choices=VARIANTS, required=True)
    ap.add_argument("--export", help="write the checkpoint as the crate's crop pose network (safetensors) and stop")
    ap.add_argument("--train", required=True)
    ap.add_argument("--val", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--minutes", type=float, default=45.0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--val-every", type=int, default=500)
    ap.add_argument("--bf16", action="store_true", help="bf16 autocast (AMX / AVX-512 BF16 CPUs, CUDA)")
    ap.add_argument("--device", default="cpu", help="cpu or cuda; on cuda the budget is wall time")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--max-steps", type=int, default=0, help="stop after this many steps (smoke tests)")
    ap.add_argument("--rot90", action="store_true",
                    help="keypoint variants: turn each training crop (both images) by a random multiple of 90° in its "
                         "plane, the keypoint labels turned with it")
    ap.add_argument("--depth-head", action="store_true",
                    help="fusion: add the depth head (ln |c_C| / d_crop); a run --init'ed from a network without one "
                         "starts it from its initial weights")
    ap.add_argument("--keypoint-map", action="store_true",
                    help="fusion: the keypoints from the spatial head (KeypointMap) on the visible tokens entering "
                         "the last layer, in place of the CLS head's (measured, not in the flight crate: not exported)")
    ap.add_argument("--aux-map", action="store_true",
                    help="fusion: train a keypoint map beside the CLS keypoint head as an auxiliary loss "
                         "(AUX_MAP_WEIGHT; training only, not exported)")
    ap.add_argument("--head-warmup", type=int, default=0,
                    help="train only the keypoint map for the first N steps (the encoder and the other heads frozen), "
                         "so that a fresh head does not disturb a trained encoder")
    ap.add_argument("--case-weights", default=None, metavar="A,B,C,CYCLE",
                    help="hard-example sampling by case: draw each training crop with probability proportional to "
                         "its case's weight (e.g. 1,3,1,1 triples the eclipse crops); default uniform over crops")
    ap.add_argument("--init", help="a new run starts from this checkpoint's weights and input normalisation "
                                   "(fresh optimiser, schedule and log): fine-tuning on other data or hardware")
    a = ap.parse_args()
    if a.rot90:
        if a.variant not in KEYPOINT_HEAD:
            raise SystemExit("--rot90 needs a keypoint variant (its labels are turned with the image)")
        check_quarter_turn()
    torch.set_num_threads(a.threads)
    os.makedirs(a.out, exist_ok=True)
    ck_path, log_path = os.path.join(a.out, "checkpoint.pt"), os.path.join(a.out, "log.csv")
    ck = torch.load(ck_path, weights_only=False) if os.path.exists(ck_path) else None
    if a.export and ck is not None and ck.get("norm") is not None:
        # The checkpoint carries its input normalisation: exporting reads no shards.
        net = FusionNet(*ck["norm"], depth_head=ck.get("depth_head", False), keypoint_map=ck.get("keypoint_map")) if a.variant == "fusion" else PilotNet(a.variant, *ck["norm"])
        net.load_state_dict(ck["model"])
        export_crop_net(net, a.export)
        print(f"exported {a.out} (step {ck['step']}) -> {a.export}")
        return
    tr, va = load(a.train), load(a.val)
    init = torch.load(a.init, weights_only=False) if a.init and ck is None else None
    if init is not None and init.get("variant", a.variant) != a.variant:
        raise SystemExit(f"--init {a.init}: a {init['variant']} checkpoint, not {a.variant}")
    # The input normalisation is the first run's (kept in the checkpoint): a run resumed on other
    # shards goes on with the statistics it was trained with. A checkpoint without one takes it
    # from the shards given.
    norm = (ck or init or {}).get("norm")
    if norm is None:
        v = tr["visible"][:4096].float() / 255
        norm = [float(v.mean()), float(v.std())]
        if a.variant == "fusion":
            th = tr["thermal"][:4096].float() / 16383.0
            norm += [float(th.mean()), float(th.std())]
    torch.manual_seed(a.seed)
    dev = torch.device(a.device)
    if a.depth_head and a.variant != "fusion":
        raise SystemExit("--depth-head: the fusion variant only")
    if a.keypoint_map and a.variant != "fusion":
        raise SystemExit("--keypoint-map: the fusion variant only")
    if a.keypoint_map and a.aux_map:
        raise SystemExit("--keypoint-map and --aux-map: one role for the keypoint map")
    if a.aux_map and a.variant != "fusion":
        raise SystemExit("--aux-map: the fusion variant only")
    depth_head = ck.get("depth_head", False) if ck is not None else a.depth_head
    keypoint_map = ck.get("keypoint_map") if ck is not None else "output" if a.keypoint_map else "aux" if a.aux_map else None
    net = (FusionNet(*norm, depth_head=depth_head, keypoint_map=keypoint_map) if a.variant == "fusion" else PilotNet(a.variant, *norm)).to(dev)
    # CPU: the process's CPU time (equal compute beside other work); CUDA: wall time.
    clock = time.process_time if dev.type == "cpu" else time.time
    opt = torch.optim.AdamW(net.parameters(), lr=a.lr, weight_decay=0.05)
    budget, warm = a.minutes * 60, 300
    step, elapsed = 0, 0.0
    g = torch.Generator().manual_seed(a.seed)
    if a.export and ck is None:
        raise SystemExit(f"--export: no checkpoint in {a.out}")
    if ck is not None:
        net.load_state_dict(ck["model"]); opt.load_state_dict(ck["opt"]); g.set_state(ck["gen"])
        step, elapsed = ck["step"], ck["elapsed"]
        print(f"resumed at step {step} ({elapsed / 60:.1f} min)")
        if a.export:
            export_crop_net(net, a.export)
            print(f"exported {a.out} (step {step}) -> {a.export}")
            return
    else:
        if init is not None:
            missing, unexpected = net.load_state_dict(init["model"], strict=False)
            # Only a head the --init network lacks may start fresh.
            if unexpected or any(not k.startswith(("net.depth.", "kp_map.")) for k in missing):
                raise SystemExit(f"--init {a.init}: missing {missing}, unexpected {unexpected}")
            print(f"initialised from {a.init} (its step {init['step']}, {init['elapsed'] / 60:.1f} min)")
        with open(log_path, "w") as f:
            csv.writer(f).writerow(FIELDS)
        json.dump(vars(a), open(os.path.join(a.out, "args.json"), "w"), indent=1)
    allo_deg = angle_deg(tr["r_allo"], torch.eye(3).expand_as(tr["r_allo"]))
    crop_weight = case_sampling_weights(a.case_weights, tr["case"]) if a.case_weights else None
    if crop_weight is not None and a.variant in CURRICULUM:
        raise SystemExit("--case-weights and the curriculum variant: one sampling rule at a time")
    # A log begun before a column was added keeps its own columns.
    fields = next(csv.reader(open(log_path))) if os.path.exists(log_path) else FIELDS
    t0 = clock() - elapsed
    w0 = time.time()
    run, run_n = 0.0, 0
    def freeze(frozen: bool) -> None:
        for name, prm in net.named_parameters():
            prm.requires_grad_(not frozen or name.startswith("kp_map."))

    if a.head_warmup and keypoint_map != "output":
        raise SystemExit("--head-warmup needs --keypoint-map")
    freeze(step < a.head_warmup)
    while True:
        if step == a.head_warmup and a.head_warmup:
            freeze(False)
        p = elapsed / budget
        theta = 60 + 120 * min(1.0, p / 0.5) if a.variant in CURRICULUM else 180.0
        pool = torch.nonzero(allo_deg <= theta + 1e-3)[:, 0] if theta < 180 else None
        if crop_weight is not None:
            idx = torch.multinomial(crop_weight, a.batch, replacement=True, generator=g)
        elif pool is None:
            idx = torch.randint(len(tr["q"]), (a.batch,), generator=g)
        else:
            idx = pool[torch.randint(len(pool), (a.batch,), generator=g)]
        b = {k: tr[k][idx].to(dev, non_blocking=True)
             for k in ("visible", "thermal", "range_m", "range_valid", "r_allo", "r_cam", "t", "crop", "centroid_c")}
        if a.variant == "fusion":
            keep = torch.rand(a.batch, generator=g) >= RANGE_DROPOUT
            b["range_valid"] = b["range_valid"] & keep.to(dev)
        if a.rot90:
            b["quarter"] = torch.randint(4, (a.batch,), generator=g).to(dev)
            b["visible"], b["thermal"] = quarter_turn_images(b["visible"], b["quarter"]), quarter_turn_images(b["thermal"], b["quarter"])
        lr = a.lr * (step + 1) / warm if step < warm else 2e-5 + 0.5 * (a.lr - 2e-5) * (1 + math.cos(math.pi * min(1, p)))
        for pg in opt.param_groups:
            pg["lr"] = lr
        with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=a.bf16):
            out, tie, *rest = net(b["visible"], b["thermal"], b["range_m"], b["range_valid"])
        loss, _ = loss_fn(a.variant, out, tie, b, rest[0] if rest else None, rest[1] if len(rest) > 1 else None)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        step += 1
        run += loss.item(); run_n += 1
        elapsed = clock() - t0
        last = elapsed >= budget or (a.max_steps and step >= a.max_steps)
        if step % a.val_every == 0 or last:
            m = validate(net, a.variant, va)
            row = {"step": step, "elapsed_s": round(elapsed, 1), "wall_s": round(time.time() - w0, 1), "lr": f"{lr:.3g}", "train_loss": f"{run / run_n:.5g}",
                   **{k: f"{x:.4f}" for k, x in m.items()}, "curriculum_deg": round(theta, 1)}
            with open(log_path, "a") as f:
                csv.DictWriter(f, fields, extrasaction="ignore").writerow(row)
            print(f"{a.variant} step {step} {elapsed / 60:.1f} min loss {run / run_n:.4f} φ {m['phi_mean']:.1f}° "
                  f"(median {m['phi_median']:.1f}) mod sym {m['sym_mean']:.1f}° (median {m['sym_median']:.1f}) "
                  f"tie {m['tie_acc']:.3f} by case (A B C cycle) " + " ".join(f"{m['phi_median_' + c]:.1f}" for c in CASES)
                  + f"; depth without range: PnP {m['depth_null_pnp_pct']:.1f} %, head {m['depth_null_head_pct']:.1f} %", flush=True)
            run, run_n = 0.0, 0
            tmp = ck_path + ".tmp"
            torch.save({"model": net.state_dict(), "opt": opt.state_dict(), "gen": g.get_state(), "step": step,
                        "elapsed": elapsed, "variant": a.variant, "norm": norm, "depth_head": depth_head,
                        "keypoint_map": keypoint_map}, tmp)
            os.replace(tmp, ck_path)
            plot(log_path, os.path.join(a.out, "curve.png"),
                 f"pilot {a.variant} ({'crops, fusion' if a.variant == 'fusion' else 'crops, visible'})")
        if last:
            break


if __name__ == "__main__":
    main()
