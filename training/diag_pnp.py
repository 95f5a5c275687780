"""Diagnostic: is the attitude in the features even though the rotation head does not
learn it? A finished run's training-only keypoint head (`Trainee.aux`, `train.py`) predicts, from
every image token entering the last layer, where the 11 Tango keypoints project. This script
averages those predictions per frame, solves PnP (OpenCV, EPnP then Levenberg-Marquardt) against
the body-frame keypoints, and compares that attitude's error with the rotation head's, on a
validation set, per range bin. It also reports the head's keypoint error in pixels against a
constant prediction (the mean target), split into the keypoints' common offset (where the target
is: translation) and their layout about it (how it is turned: attitude). With `--symmetric`,
every error is taken modulo the body's four near-symmetries about z (per frame, the nearest of
the equivalent poses), and the rotation head is also compared with its own predictions shuffled
across frames (the error of an attitude unrelated to the image).

    python training/diag_pnp.py --run runs/fusion --val data/val [--frames 4000] [--out out/diag-pnp.json]

Needs `opencv-python-headless` (not in requirements.txt: diagnostics only). PyTorch figures,
not the flight crate's: this asks what the network has learned, not what ships.
"""
from __future__ import annotations

import argparse
import json
import math

import numpy as np
import torch

from data import load_dir
from tmf_net import TMFNet, load_safetensors, postprocess
from train import BODY_Z_SYMMETRY, FOCAL_PX, GRID, KEYPOINTS, R_SCALE, Trainee, keypoint_targets, quat_mul, quat_to_matrix

RANGE_BINS = [(3.0, 8.0), (8.0, 13.0), (13.0, 20.0)]


def angle_deg(r_a: np.ndarray, r_b: np.ndarray) -> float:
    """Geodesic angle between two rotation matrices, degrees."""
    c = (np.trace(r_a.T @ r_b) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def main():
    import cv2  # diagnostics only

    ap = argparse.ArgumentParser()
    ap.add_argument("--run", required=True, help="training output directory (model.safetensors, checkpoint.pt)")
    ap.add_argument("--val", required=True)
    ap.add_argument("--frames", type=int, default=0, help="first N validation frames (0: all)")
    ap.add_argument("--out", default="")
    ap.add_argument("--symmetric", action="store_true",
                    help="every error modulo the body's four near-symmetries about z (train.BODY_Z_SYMMETRY)")
    args = ap.parse_args()
    torch.set_num_threads(1)

    net = load_safetensors(f"{args.run}/model.safetensors")  # configuration and normalisation
    trainee = Trainee(net)
    ck = torch.load(f"{args.run}/checkpoint.pt", weights_only=False)
    trainee.load_state_dict(ck["model"])  # the last checkpoint, aux head included
    trainee.eval()

    val = load_dir(args.val)
    n = len(val["t"]) if args.frames <= 0 else min(args.frames, len(val["t"]))
    for k in ("visible", "thermal"):
        val[k] = TMFNet.patchify_static(val[k])
    c = (torch.arange(GRID, dtype=torch.float32) + 0.5) * 16.0
    cy, cx = torch.meshgrid(c, c, indexing="ij")
    centre = torch.stack([cx.reshape(-1), cy.reshape(-1)], -1)  # [64, 2]
    cam = np.array([[FOCAL_PX, 0, 64.0], [0, FOCAL_PX, 64.0], [0, 0, 1]], dtype=np.float64)
    kp3 = KEYPOINTS.numpy().astype(np.float64)

    syms = BODY_Z_SYMMETRY if args.symmetric else BODY_Z_SYMMETRY[:1]
    shuffle = torch.randperm(n, generator=torch.Generator().manual_seed(5))
    q_all = []
    rows, kp_err = [], {"head": [], "constant": [], "layout_head": [], "layout_constant": []}
    # The constant prediction: the mean target over the frames evaluated.
    mean_target = keypoint_targets(val["q"][:n], val["t"][:n]).mean(0, keepdim=True)  # [1, 64, 22]
    with torch.no_grad():
        for s in range(0, n, 256):
            b = {k: v[s:min(s + 256, n)] for k, v in val.items()}
            (t_raw, q_raw, dq_raw, _), kp = trainee(b["visible"], b["thermal"], b["range_m"], b["range_valid"])
            t_hat, q_hat, *_ = postprocess(t_raw, q_raw, dq_raw, R_SCALE)
            # [B, tokens, 22] offsets in half-image units from each patch centre → pixels, then the
            # mean over the image tokens (visible and thermal share the grid).
            off = kp.float().view(kp.shape[0], -1, GRID * GRID, 2, 11)
            q_all.append(q_hat)
            tgts = [keypoint_targets(quat_mul(b["q"], sy.expand_as(b["q"])), b["t"]).view(len(off), 1, GRID * GRID, 2, 11) for sy in syms]
            const = mean_target.view(1, 1, GRID * GRID, 2, 11)
            for name, pred in (("head", off), ("constant", const.expand_as(tgts[0]))):
                ds = torch.stack([(pred - tg) * 64.0 for tg in tgts])  # pixels, [S, B, T, 64, 2, 11]
                best = ds.norm(dim=4).mean(dim=(2, 3, 4)).argmin(0)  # per frame, the nearest equivalent pose
                d = ds[best, torch.arange(len(off))]
                kp_err[name].append(d.norm(dim=3).flatten())
                lay = d - d.mean(dim=4, keepdim=True)  # about the keypoints' common offset
                kp_err["layout_" + name].append(lay.norm(dim=3).flatten())
            uv = (off * 64.0 + centre[None, None, :, :, None]).mean(dim=(1, 2))  # [B, 2, 11]
            r_head = quat_to_matrix(q_hat).numpy()
            r_gts = [quat_to_matrix(quat_mul(b["q"], sy.expand_as(b["q"]))).numpy() for sy in syms]
            for i in range(len(uv)):
                pts = uv[i].T.numpy().astype(np.float64)  # [11, 2]
                ok, rvec, tvec = cv2.solvePnP(kp3, pts, cam, None, flags=cv2.SOLVEPNP_EPNP)
                if ok:
                    ok, rvec, tvec = cv2.solvePnP(kp3, pts, cam, None, rvec, tvec, True, cv2.SOLVEPNP_ITERATIVE)
                r_pnp = cv2.Rodrigues(rvec)[0] if ok else np.eye(3)
                rows.append({
                    "range_m": float(b["t"][i].norm()),
                    "head_deg": min(angle_deg(r_head[i], rg[i]) for rg in r_gts),
                    "pnp_deg": min(angle_deg(r_pnp, rg[i]) for rg in r_gts),
                    "pnp_t_err_m": float(np.linalg.norm(tvec.ravel() - b["t"][i].numpy())) if ok else float("nan"),
                    "head_t_err_m": float((t_hat[i] - b["t"][i]).norm()),
                })

    def summary(sel):
        if not sel:
            return {}
        out = {"frames": len(sel)}
        for k in ("head_deg", "pnp_deg", "head_t_err_m", "pnp_t_err_m"):
            v = np.array([r[k] for r in sel])
            out[k] = {"mean": float(np.nanmean(v)), "median": float(np.nanmedian(v))}
        out["pnp_within_10deg"] = float(np.mean([r["pnp_deg"] < 10 for r in sel]))
        out["pnp_within_30deg"] = float(np.mean([r["pnp_deg"] < 30 for r in sel]))
        return out

    q_all = torch.cat(q_all)
    r_shuf = quat_to_matrix(q_all[shuffle]).numpy()
    r_gts = [quat_to_matrix(quat_mul(val["q"][:n], sy.expand_as(val["q"][:n]))).numpy() for sy in syms]
    shuffled = float(np.mean([min(angle_deg(r_shuf[i], rg[i]) for rg in r_gts) for i in range(n)]))
    px = {k: float(torch.cat(v).median()) for k, v in kp_err.items()}
    report = {"run": args.run, "val": args.val, "step": ck["step"], "symmetric": args.symmetric,
              "head_deg_shuffled_mean": shuffled,
              "keypoint_px_median": {"head": px["head"], "constant": px["constant"]},
              "layout_px_median": {"head": px["layout_head"], "constant": px["layout_constant"]},
              "all": summary(rows),
              "bins": {f"{lo:g}-{hi:g} m": summary([r for r in rows if lo <= r["range_m"] < hi]) for lo, hi in RANGE_BINS}}
    print(json.dumps(report, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(report, f, indent=1)


if __name__ == "__main__":
    main()
