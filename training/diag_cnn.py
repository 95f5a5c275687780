"""Diagnostic, not shipped: does a conventional CNN learn attitude from the same simulator frames
in a comparable CPU budget? Visible image only; the training loss's rotation terms
(sign-invariant quaternion + keypoint distance). See training/README.md.

    python training/diag_cnn.py --train data/train --val data/val --minutes 25
"""
import argparse
import os
import sys
import time

import torch
from torch import nn

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from data import load_dir  # noqa: E402
from train import keypoint_rotation_loss, quat_loss  # noqa: E402


def block(i, o):
    return nn.Sequential(nn.Conv2d(i, o, 3, 2, 1), nn.BatchNorm2d(o), nn.ReLU(),
                         nn.Conv2d(o, o, 3, 1, 1), nn.BatchNorm2d(o), nn.ReLU())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--train", required=True)
    ap.add_argument("--val", required=True)
    ap.add_argument("--minutes", type=float, default=25.0)
    ap.add_argument("--batch", type=int, default=64)
    a = ap.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(7)
    tr, va = load_dir(a.train), load_dir(a.val)

    def prep(v):
        return ((v.float() / 255.0 - 0.27) / 0.37)[:, None]

    # 128 → 4 px in five stride-2 blocks; 1.1 M parameters.
    net = nn.Sequential(block(1, 16), block(16, 32), block(32, 64), block(64, 128), block(128, 128),
                        nn.Flatten(), nn.Linear(128 * 16, 256), nn.ReLU(), nn.Linear(256, 4))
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

    t0, step, n = time.time(), 0, len(tr["q"])
    while time.time() - t0 < 60 * a.minutes:
        idx = torch.randint(0, n, (a.batch,))
        q, qg = net(prep(tr["visible"][idx])), tr["q"][idx]
        loss = (quat_loss(q, qg) + keypoint_rotation_loss(q, qg)).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        step += 1
        if step % 250 == 0:
            m, md = val_deg()
            print(f"step {step} t {time.time() - t0:.0f}s loss {loss.item():.4f} val phi mean {m:.1f} median {md:.1f}", flush=True)
    m, md = val_deg()
    print(f"final step {step} val phi mean {m:.1f} median {md:.1f}", flush=True)


if __name__ == "__main__":
    main()
