"""Reference poses for the flight crate's keypoint PnP (`tmf_nostd::pnp`), solved by OpenCV.

    cd training && python pnp_ref.py --checkpoint pilot/kpconv/checkpoint.pt --train ../data/pilot/train \
        --val ../data/pilot/val --out ../fixtures/pnp/pnp.safetensors

The keypoints are realistic ones: the crop pilot's keypoint network (`pilot_crops.py`, variant
`kpconv`) predicts them on validation crops, errors and all, so the fixture exercises the solve on
the inputs it will get, not only on exact projections. Each case is solved with OpenCV's EPnP
refined by its Levenberg–Marquardt (`solvePnP` + `solvePnPRefineLM`, float64), on the crop camera.
The first `--exact` cases are exact projections of the true pose instead (the truth is then known).

Tensors: `points` [N,11,2] f32 crop pixels; `camera` [N,3] f32 (focal, cx, cy; crop pixels);
`rotation` [N,4] f32 OpenCV's body → camera quaternion `[w, x, y, z]`, `w ≥ 0`; `translation` [N,3]
f32 (m); `rms_px` [N] f32 OpenCV's RMS reprojection error (float64 arithmetic, rounded);
`truth_rotation` [N,4], `truth_translation` [N,3] f32 the simulator's pose.
"""
from __future__ import annotations

import argparse
import os

import cv2
import numpy as np
import torch
from safetensors.numpy import save_file

from pilot_crops import PilotNet, crop_camera, keypoints_px, load
from train import KEYPOINTS


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """3×3 rotation → `[w, x, y, z]` with `w ≥ 0` (float64)."""
    # Shepperd: branch on the largest of the four squared components (well conditioned).
    t = np.trace(r)
    cand = np.array([1 + t, 1 + 2 * r[0, 0] - t, 1 + 2 * r[1, 1] - t, 1 + 2 * r[2, 2] - t])
    k = int(np.argmax(cand))
    s = np.sqrt(cand[k]) * 2
    if k == 0:
        q = [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif k == 1:
        q = [(r[2, 1] - r[1, 2]) / s, s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif k == 2:
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s]
    else:
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4]
    q = np.array(q)
    return -q if q[0] < 0 else q


def rms(obj, pts, cam, rv, tv) -> float:
    proj, _ = cv2.projectPoints(obj, rv, tv, cam, None)
    return float(np.sqrt(((proj[:, 0] - pts) ** 2).sum(1).mean()))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--train", required=True, help="the checkpoint's training set (for its input normalisation)")
    ap.add_argument("--val", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--cases", type=int, default=300)
    ap.add_argument("--exact", type=int, default=20)
    a = ap.parse_args()
    torch.set_num_threads(1)
    va = load(a.val)
    v = load(a.train)["visible"][:4096].float() / 255  # the normalisation pilot_crops.py trained with
    ck = torch.load(a.checkpoint, weights_only=False)
    net = PilotNet(ck["variant"], float(v.mean()), float(v.std()))
    net.load_state_dict(ck["model"])
    net.eval()
    n = a.cases
    with torch.no_grad():
        kp, _ = net(va["visible"][:n])
    pred = (kp.view(-1, 11, 2) * 64 + 64).numpy().astype(np.float32)
    exact = keypoints_px(va["r_cam"][:n], va["t"][:n], va["crop"][:n]).numpy().astype(np.float32)
    points = np.concatenate([exact[: a.exact], pred[a.exact:]])
    f, cx, cy = (x.numpy().astype(np.float32) for x in crop_camera(va["crop"][:n]))
    obj = KEYPOINTS.double().numpy()
    rot, trans, err = np.zeros((n, 4)), np.zeros((n, 3)), np.zeros(n)
    for i in range(n):
        cam = np.array([[f[i], 0, cx[i]], [0, f[i], cy[i]], [0, 0, 1]], dtype=np.float64)
        p = points[i].astype(np.float64)
        ok, rv, tv = cv2.solvePnP(obj, p, cam, None, flags=cv2.SOLVEPNP_EPNP)
        assert ok, i
        rv, tv = cv2.solvePnPRefineLM(obj, p, cam, None, rv, tv)
        rot[i] = matrix_to_quat(cv2.Rodrigues(rv)[0])
        trans[i] = tv[:, 0]
        err[i] = rms(obj, p, cam, rv, tv)
    truth_q = np.stack([matrix_to_quat(r) for r in va["r_cam"][:n].double().numpy()])
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    save_file({"points": points, "camera": np.stack([f, cx, cy], 1).astype(np.float32),
               "rotation": rot.astype(np.float32), "translation": trans.astype(np.float32),
               "rms_px": err.astype(np.float32), "truth_rotation": truth_q.astype(np.float32),
               "truth_translation": va["t"][:n].numpy().astype(np.float32)},
              a.out, metadata={"exact": str(a.exact), "source": "training/pnp_ref.py",
                               "checkpoint": os.path.basename(os.path.dirname(a.checkpoint))})
    print(f"pnp_ref: {n} cases ({a.exact} exact) -> {a.out}; OpenCV rms median {np.median(err[a.exact:]):.2f} px")


if __name__ == "__main__":
    main()
