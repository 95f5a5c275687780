"""Does fixing the centroid's depth to the LRF range help the pose solve? On validation crops with a
range, the crop pose network's keypoints solved by free PnP (OpenCV EPnP + LM) and by PnP with the
centroid constrained to |c| = r + 0.20 m (the crate's LRF depth; rotation + centroid direction, a
small LM here), both scored modulo the body symmetry against the truth.

    python training/diag_depth_pnp.py CHECKPOINT VAL_DIR [N]
"""
import os
import sys

import cv2
import numpy as np
import torch

sys.path.insert(0, os.path.dirname(__file__))
from pilot_crops import FusionNet, load, crop_camera, SYM_R
from train import KEYPOINTS
torch.set_num_threads(1)
ck = torch.load(sys.argv[1], weights_only=False)
net = FusionNet(*ck["norm"]); net.load_state_dict(ck["model"]); net.eval()
va = load(sys.argv[2])
n = int(sys.argv[3]) if len(sys.argv) > 3 else 600
with torch.no_grad():
    kp, tie, *_ = net(va["visible"][:n], va["thermal"][:n], va["range_m"][:n], va["range_valid"][:n])
pred = (kp.view(-1, 11, 2) * 64 + 64).numpy().astype(np.float64)
f, cx, cy = (x.numpy().astype(np.float64) for x in crop_camera(va["crop"][:n]))
obj = KEYPOINTS.double().numpy()
# The centroid in the body frame (the crate's CENTROID_BODY_M).
cB = np.array([0.0, 0.009496761, 0.16883956])
Rgt = va["r_cam"][:n].double().numpy()
S = SYM_R.double().numpy()

def rodrigues(v):
    return cv2.Rodrigues(v.reshape(3, 1))[0]

def proj(R, t, cam):
    X = obj @ R.T + t
    return np.stack([cam[0] * X[:, 0] / X[:, 2] + cam[1], cam[0] * X[:, 1] / X[:, 2] + cam[2]], 1)

def ang(Ra, Rb):
    c = (np.trace(Ra.T @ Rb) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1, 1)))

def symerr(R, Rg):
    return min(ang(R, Rg @ S[k]) for k in range(4))

def constrained(R0, t0, d, pts, cam):
    # params: rotation vector (3), centroid direction as (a, b) with u = normalise(a, b, 1)
    c0 = t0 + R0 @ cB
    x = np.concatenate([cv2.Rodrigues(R0)[0][:, 0], [c0[0] / c0[2], c0[1] / c0[2]]])
    def res(x):
        R = rodrigues(x[:3]); u = np.array([x[3], x[4], 1.0]); u /= np.linalg.norm(u)
        t = d * u - R @ cB
        return (proj(R, t, cam) - pts).ravel()
    lam = 1e-3
    r = res(x)
    for _ in range(30):
        J = np.stack([(res(x + e) - r) / 1e-6 for e in np.eye(5) * 1e-6], 1)
        H = J.T @ J; g = J.T @ r
        dx = np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-9), -g)
        rn = res(x + dx)
        if rn @ rn < r @ r:
            x, r, lam = x + dx, rn, lam * 0.3
        else:
            lam *= 10
    R = rodrigues(x[:3])
    return R

free, cons, fz, cz = [], [], [], []
for i in range(n):
    if not bool(va["range_valid"][i]):
        continue
    cam = (f[i], cx[i], cy[i]); K = np.array([[f[i], 0, cx[i]], [0, f[i], cy[i]], [0, 0, 1]])
    ok, rv, tv = cv2.solvePnP(obj, pred[i], K, None, flags=cv2.SOLVEPNP_EPNP)
    rv, tv = cv2.solvePnPRefineLM(obj, pred[i], K, None, rv, tv)
    R0, t0 = rodrigues(rv[:, 0]), tv[:, 0]
    d = float(va["range_m"][i]) + 0.20
    Rc = constrained(R0, t0, d, pred[i], cam)
    free.append(symerr(R0, Rgt[i])); cons.append(symerr(Rc, Rgt[i]))
    c_true = np.linalg.norm(va["centroid_c"][i].double().numpy())
    fz.append(abs(np.linalg.norm(t0 + R0 @ cB) - c_true))
free, cons = np.array(free), np.array(cons)
print(f"{len(free)} crops with a range: rot err mod sym free PnP mean {free.mean():.1f} median {np.median(free):.1f} <10° {np.mean(free<10):.3f}; "
      f"depth-fixed mean {cons.mean():.1f} median {np.median(cons):.1f} <10° {np.mean(cons<10):.3f}; free PnP centroid depth err median {np.median(fz):.2f} m")
d = cons - free
print(f"paired diff mean {d.mean():+.2f} median {np.median(d):+.2f}; better in {np.mean(d<0):.2f}")
