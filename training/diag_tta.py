"""Test-time quarter turns: does running the crop pose network on the crop turned by 0, 90, 180 and
270 degrees, and combining the four answers, beat one pass? On validation crops, by the pilot's own
validation arithmetic (OpenCV EPnP + LM, the tie-break), scored against the truth.

Combining: each view's keypoints are turned back into the crop and solved alone; every view's rotation
is brought to view 0's labelling (the body symmetry S_m nearest to it), the rotations averaged (the
chordal mean: the SVD projection of their sum), and the tie-break's log-probabilities summed with
their indices shifted by the same m.

    python training/diag_tta.py CHECKPOINT VAL_DIR [N]
"""
import json
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(__file__))
from pilot_crops import FusionNet, load, pnp_allo, quarter_turn_images, quarter_turn_px, SYM_R, angle_deg

torch.set_num_threads(1)
ck = torch.load(sys.argv[1], weights_only=False)
net = FusionNet(*ck["norm"], depth_head=True)
net.load_state_dict(ck["model"])
net.eval()
va = load(sys.argv[2])
n = int(sys.argv[3]) if len(sys.argv) > 3 else len(va["q"])
S = SYM_R.double().numpy()
crop, r_ray = va["crop"][:n].numpy(), va["r_ray"][:n].numpy()
r_gt = va["r_allo"][:n].double()

views = []  # per view: (rotations [n,3,3] in the unturned crop, tie-break log-probabilities [n,4])
with torch.no_grad():
    for q in range(4):
        k = torch.full((n,), q)
        kps, ties = [], []
        for s in range(0, n, 250):
            sl = slice(s, min(s + 250, n))
            vis = quarter_turn_images(va["visible"][sl], k[sl])
            tir = quarter_turn_images(va["thermal"][sl], k[sl])
            kp, tie, _ = net(vis, tir, va["range_m"][sl], va["range_valid"][sl])
            kps.append(kp.view(-1, 11, 2) * 64 + 64)
            ties.append(torch.log_softmax(tie.float(), 1))
        kp = torch.cat(kps)
        # Back into the unturned crop: (4 - q) more quarter turns.
        kp = quarter_turn_px(kp, torch.full((n,), (4 - q) % 4))
        r, _ = pnp_allo(kp.double().numpy(), crop, r_ray)
        views.append((r, torch.cat(ties).double().numpy()))


def score(r, logp):
    r = torch.from_numpy(r)
    per = torch.stack([angle_deg(r, r_gt @ SYM_R[k].double()) for k in range(4)], 1)
    sym, kstar = per.min(1)
    khat = torch.from_numpy(logp.argmax(1))
    plain = angle_deg(r @ SYM_R.double()[khat].transpose(1, 2), r_gt)
    cases = {c: float(plain[va["case"][:n] == i].median()) for i, c in enumerate("ABCY")}
    return {"phi_mean": float(plain.mean()), "phi_median": float(plain.median()),
            "phi_lt10": float((plain < 10).double().mean()), "sym_mean": float(sym.mean()),
            "sym_median": float(sym.median()), "tie_acc": float((khat == kstar).double().mean()),
            "phi_median_by_case": cases}


def combine(idx):
    r0, lp0 = views[idx[0]]
    acc, lp = r0.copy(), lp0.copy()
    for v in idx[1:]:
        rv, lpv = views[v]
        for i in range(n):
            # R_v ≈ R_0 S_m: the symmetry that brings view v to view 0's labelling.
            m = int(np.argmax([np.trace(r0[i].T @ rv[i] @ S[j].T) for j in range(4)]))
            acc[i] += rv[i] @ S[m].T
            # View v's answer R_v S_k^T = R_0 S_(k-m)^T: its vote for k goes to k - m.
            lp[i] += np.roll(lpv[i], -m)
    u, _, vt = np.linalg.svd(acc)
    d = np.sign(np.linalg.det(u @ vt))
    fix = np.ones((n, 3))
    fix[:, 2] = d
    return (u * fix[:, None, :]) @ vt, lp


out = {"checkpoint": sys.argv[1], "val": sys.argv[2], "crops": n,
       "one_view": score(*views[0]),
       "two_views_0_180": score(*combine([0, 2])),
       "four_views": score(*combine([0, 1, 2, 3]))}
print(json.dumps(out, indent=1))
