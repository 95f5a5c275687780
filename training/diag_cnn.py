"""Diagnostic, not shipped: does a conventional CNN learn attitude from the same simulator frames
in a comparable CPU budget? Visible image only. `--target quaternion` (default): the training
loss's rotation terms (sign-invariant quaternion + keypoint distance). `--target keypoints`: the
11 keypoints' image positions (22 numbers, smooth L1), validated by their pixel error against a
constant prediction, split into common offset and layout, and by a PnP solve (OpenCV, as
`diag_pnp.py`). `--target keypoints-sym`: the same, but loss and metrics take the minimum over
the body's four near-symmetries about its z axis (`train.BODY_Z_SYMMETRY`: the keypoints of
`q ∘ s`, i.e. their identities permuted), so a network that cannot tell the symmetric faces
apart is not pulled to their average. `--target tiebreak`: the part those losses leave out, as a
4-way classification: which of the body axes +x, +y, −x, −y (the axes the four symmetric poses
swap) points most nearly along the camera's +x axis; a network that sees only the symmetric box
cannot beat the most frequent class (~25 %). See training/README.md.

    python training/diag_cnn.py --train data/train --val data/val --minutes 25 [--target keypoints]
"""
import argparse
import os
import sys
import time

import torch
from torch import nn

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from data import load_dir  # noqa: E402
from train import BODY_Z_SYMMETRY, FOCAL_PX, KEYPOINTS, keypoint_rotation_loss, quat_loss, quat_mul, quat_to_matrix  # noqa: E402


def block(i, o):
    return nn.Sequential(nn.Conv2d(i, o, 3, 2, 1), nn.BatchNorm2d(o), nn.ReLU(),
                         nn.Conv2d(o, o, 3, 1, 1), nn.BatchNorm2d(o), nn.ReLU())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--train", required=True)
    ap.add_argument("--val", required=True)
    ap.add_argument("--minutes", type=float, default=25.0)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--target", choices=["quaternion", "keypoints", "keypoints-sym", "tiebreak"], default="quaternion")
    a = ap.parse_args()
    kp_mode = a.target.startswith("keypoints")
    syms = BODY_Z_SYMMETRY if a.target == "keypoints-sym" else BODY_Z_SYMMETRY[:1]
    torch.set_num_threads(a.threads)
    torch.manual_seed(7)
    tr, va = load_dir(a.train), load_dir(a.val)

    def prep(v):
        return ((v.float() / 255.0 - 0.27) / 0.37)[:, None]

    # 128 → 4 px in five stride-2 blocks; 1.1 M parameters.
    net = nn.Sequential(block(1, 16), block(16, 32), block(32, 64), block(64, 128), block(128, 128),
                        nn.Flatten(), nn.Linear(128 * 16, 256), nn.ReLU(), nn.Linear(256, 22 if kp_mode else 4))
    # (the tie-break's 4 outputs are class logits, the quaternion's 4 a quaternion)
    opt = torch.optim.AdamW(net.parameters(), 1e-3, weight_decay=1e-4)

    def val_deg():
        net.eval()
        errs = []
        with torch.no_grad():
            for s in range(0, len(va["q"]), 250):
                q = net(prep(va["visible"][s:s + 250]))
                q = q / q.norm(dim=-1, keepdim=True)
                d = (q * va["q"][s:s + 250]).sum(-1).abs().clamp(max=1)
                errs.append(torch.rad2deg(2 * torch.acos(d)))
        net.train()
        e = torch.cat(errs)
        return float(e.mean()), float(e.median())

    def keypoints(q, t):
        """[B, 22]: the projected keypoints (u then v, 11 each), in half-image units from the centre."""
        pc = quat_to_matrix(q) @ KEYPOINTS.T + t[:, :, None]
        return (FOCAL_PX * pc[:, :2] / pc[:, 2:].clamp_min(0.1) / 64.0).reshape(len(q), 22)

    def keypoints_sym(q, t):
        """[S, B, 22]: the keypoints of every pose equivalent under `syms`."""
        return torch.stack([keypoints(quat_mul(q, s.expand_as(q)), t) for s in syms])

    def val_keypoints():
        import cv2  # diagnostics only
        import numpy as np
        net.eval()
        with torch.no_grad():
            pred = torch.cat([net(prep(va["visible"][s:s + 250])) for s in range(0, len(va["q"]), 250)])
        net.train()
        tgt = keypoints_sym(va["q"], va["t"])  # [S, N, 22]
        const = tgt[0].mean(0, keepdim=True).expand_as(tgt[0])
        out = {}
        for name, p in (("cnn", pred), ("constant", const)):
            d = ((p[None] - tgt) * 64.0).view(len(syms), -1, 2, 11)
            # Per frame, the equivalent pose its prediction is nearest to.
            best = d.norm(dim=2).mean(-1).argmin(0)
            d = d[best, torch.arange(d.shape[1])]
            out[name + "_px"] = float(d.norm(dim=1).median())
            out[name + "_layout_px"] = float((d - d.mean(-1, keepdim=True)).norm(dim=1).median())
        cam = np.array([[FOCAL_PX, 0, 64.0], [0, FOCAL_PX, 64.0], [0, 0, 1]])
        r_gts = [quat_to_matrix(quat_mul(va["q"], s.expand_as(va["q"]))).numpy() for s in syms]
        errs = []
        for i in range(len(pred)):
            uv = (pred[i].view(2, 11).T * 64.0 + 64.0).double().numpy()
            ok, rv, tv = cv2.solvePnP(KEYPOINTS.double().numpy(), uv, cam, None, flags=cv2.SOLVEPNP_EPNP)
            r = cv2.Rodrigues(rv)[0] if ok else np.eye(3)
            errs.append(min(np.degrees(np.arccos(np.clip((np.trace(r.T @ rg[i]) - 1) / 2, -1, 1))) for rg in r_gts))
        out["pnp_phi_mean"], out["pnp_phi_median"] = float(np.mean(errs)), float(np.median(errs))
        # The same solve on the constant prediction: the error of knowing nothing (per frame, the
        # nearest equivalent pose, as above).
        uv = (const[0].view(2, 11).T * 64.0 + 64.0).double().numpy()
        ok, rv, _ = cv2.solvePnP(KEYPOINTS.double().numpy(), uv, cam, None, flags=cv2.SOLVEPNP_EPNP)
        r = cv2.Rodrigues(rv)[0] if ok else np.eye(3)
        base = [min(np.degrees(np.arccos(np.clip((np.trace(r.T @ rg[i]) - 1) / 2, -1, 1))) for rg in r_gts) for i in range(len(pred))]
        out["constant_pnp_phi_mean"] = float(np.mean(base))
        return out

    def tiebreak_label(q):
        """[B]: k maximising the camera-x component of R(q ∘ s_k) x̂, i.e. of R(q) (x̂, ŷ, −x̂, −ŷ)_k."""
        r = quat_to_matrix(q)  # [B, 3, 3], body → camera
        return torch.stack([r[:, 0, 0], r[:, 0, 1], -r[:, 0, 0], -r[:, 0, 1]], -1).argmax(-1)

    def val_tiebreak():
        net.eval()
        with torch.no_grad():
            pred = torch.cat([net(prep(va["visible"][s:s + 250])) for s in range(0, len(va["q"]), 250)]).argmax(-1)
        net.train()
        lab = tiebreak_label(va["q"])
        rng = va["centroid_c"].norm(dim=-1)
        out = {"accuracy": float((pred == lab).float().mean()),
               "most_frequent_class": float(torch.bincount(lab, minlength=4).max() / len(lab))}
        for lo, hi in ((3, 8), (8, 13), (13, 20.01)):
            m = (rng >= lo) & (rng < hi)
            out[f"accuracy_{lo}-{int(hi)}m"] = float((pred[m] == lab[m]).float().mean())
        return out

    def validate():
        if a.target == "tiebreak":
            return val_tiebreak()
        return val_keypoints() if kp_mode else "val phi mean %.1f median %.1f" % val_deg()

    t0, step, n = time.time(), 0, len(tr["q"])
    while time.time() - t0 < 60 * a.minutes:
        idx = torch.randint(0, n, (a.batch,))
        y, qg = net(prep(tr["visible"][idx])), tr["q"][idx]
        if a.target == "tiebreak":
            loss = nn.functional.cross_entropy(y, tiebreak_label(qg))
        elif kp_mode:
            per = nn.functional.smooth_l1_loss(y[None].expand(len(syms), -1, -1), keypoints_sym(qg, tr["t"][idx]), beta=0.05, reduction="none").mean(-1)
            loss = per.min(0).values.mean()
        else:
            loss = (quat_loss(y, qg) + keypoint_rotation_loss(y, qg)).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        step += 1
        if step % 250 == 0:
            print(f"step {step} t {time.time() - t0:.0f}s loss {loss.item():.4f} {validate()}", flush=True)
    v = validate()
    print(f"final step {step} {v}", flush=True)


if __name__ == "__main__":
    main()
