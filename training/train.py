"""Train TMF-Net-S (fusion) or the visual baseline on simulator shards (training/README.md).

    python training/train.py --config training/configs/fusion.json \
        --train data/train --val data/val --out runs/fusion [--threads 2]

Multi-process (DDP, gloo on CPU):  torchrun --nproc_per_node 2 training/train.py ...

Resumable: the newest `OUT/checkpoint.pt` is picked up automatically. Writes `OUT/log.csv`,
`OUT/curve.png`, and at the end `OUT/model.safetensors` (the best validation checkpoint).
Stops after `epochs` or after `time_budget_min` minutes, whichever comes first.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import time

import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import nn

from data import load_dir, stats
from tmf_net import Config, Normalisation, TMFNet, export_safetensors, postprocess

R_SCALE = 20.0

# Tango keypoints (body frame, metres; ../shared/data/tango_keypoints.csv, embedded in tmf-sim).
KEYPOINTS = torch.tensor([
    [-0.370, -0.385, 0.3215], [-0.370, 0.385, 0.3215], [0.370, 0.385, 0.3215], [0.370, -0.385, 0.3215],
    [-0.370, -0.264, 0.0], [-0.370, 0.304, 0.0], [0.370, 0.304, 0.0], [0.370, -0.264, 0.0],
    [-0.5427, 0.4877, 0.2535], [0.5427, 0.4877, 0.2591], [0.305, -0.579, 0.2515]])
FOCAL_PX = 64.0 / math.tan(math.radians(15.0))  # tmf-sim Camera: 128 px, 30° field of view
GRID = 8  # patch grid side (128 / 16)


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """[B,4] scalar-first (need not be unit) → [B,3,3] rotation matrices."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1).view(-1, 3, 3)


def keypoint_rotation_loss(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Mean distance (m) between the keypoints rotated by q̂ and by q: the pose error as it
    shows in the image, well conditioned at every angle (unlike 1 - |<q̂, q>| near 180°)."""
    d = (quat_to_matrix(pred) - quat_to_matrix(gt)) @ KEYPOINTS.T  # [B,3,11]
    return d.norm(dim=1).mean(-1)


def keypoint_targets(q: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Per patch, the offsets of the 11 projected keypoints from the patch centre, in units
    of half an image: [B, 64, 22]. Dense supervision for the auxiliary head."""
    pc = quat_to_matrix(q) @ KEYPOINTS.T + t[:, :, None]  # [B,3,11]
    uv = FOCAL_PX * pc[:, :2] / pc[:, 2:].clamp_min(0.1) + 64.0  # [B,2,11] pixels
    c = (torch.arange(GRID, dtype=torch.float32) + 0.5) * 16.0
    cy, cx = torch.meshgrid(c, c, indexing="ij")
    centre = torch.stack([cx.reshape(-1), cy.reshape(-1)], -1)  # [64,2] (u, v), row-major grid
    off = (uv[:, None, :, :] - centre[None, :, :, None]) / 64.0  # [B,64,2,11]
    return off.reshape(off.shape[0], GRID * GRID, 22)


class Trainee(nn.Module):
    """The exported network plus the training-only auxiliary keypoint head (never exported):
    from each image token entering the last layer, regress where every keypoint projects.
    Only the CLS query is computed in the crate's last layer, and it attends to exactly these
    token states, so the head shapes the features the pose heads read."""

    def __init__(self, net: TMFNet):
        super().__init__()
        self.net = net
        self.aux = nn.Linear(net.cfg.dim, 22)

    def forward(self, vis, tir, rng, valid):
        feats = []
        out = self.net(vis, tir, rng, valid, patched=True, features_out=feats, cls_only_last=True)
        p = self.net.cfg.patches
        img = feats[0][:, 1:1 + p] if not self.net.fused else torch.cat(
            [feats[0][:, 1:1 + p], feats[0][:, 1 + p:1 + 2 * p]], 1)
        return out, self.aux(img)


# Rotations about the body z axis by 0°, 90°, 180°, 270° (scalar-first): the near-symmetries
# of Tango's body seen from its solar-cell face (top 0.74 × 0.77 m). Only the antennas and the
# bottom's narrower y extent tell them apart, a few pixels at most ranges.
BODY_Z_SYMMETRY = torch.tensor([[1.0, 0.0, 0.0, 0.0], [math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)],
                                [0.0, 0.0, 0.0, 1.0], [math.sqrt(0.5), 0.0, 0.0, -math.sqrt(0.5)]])


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product, scalar-first, broadcasting."""
    w1, x1, y1, z1 = a.unbind(-1)
    w2, x2, y2, z2 = b.unbind(-1)
    return torch.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], -1)


def quat_loss(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Sign-invariant: 1 - |<q̂/|q̂|, q>| per sample (q and -q are the same rotation)."""
    p = pred / pred.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    return 1 - (p * gt).sum(-1).abs()


def rotation_loss(q_raw: torch.Tensor, q_gt: torch.Tensor, cfg, symmetric: bool) -> torch.Tensor:
    """Per sample. With `symmetric`, the minimum over the body's near-symmetries (`q_gt ∘ s`):
    the bootstrap phase learns attitude up to them before the full loss breaks the tie."""
    def one(q):
        return quat_loss(q_raw, q) + cfg.get("lambda_rot_keypoints", 0.0) * keypoint_rotation_loss(q_raw, q)
    if not symmetric:
        return one(q_gt)
    return torch.stack([one(quat_mul(q_gt, s.expand_as(q_gt))) for s in BODY_Z_SYMMETRY]).min(0).values


def losses(model, batch, cfg, train: bool, gen: torch.Generator | None = None, symmetric: bool = False):
    vis, tir, rng, valid = batch["visible"], batch["thermal"], batch["range_m"], batch["range_valid"]
    if train and model_fused(model):
        b = vis.shape[0]
        u = torch.rand(b, 3, generator=gen)
        drop_v, drop_t, drop_r = u[:, 0] < cfg["dropout_visible"], u[:, 1] < cfg["dropout_thermal"], u[:, 2] < cfg["dropout_range"]
        drop_t &= ~drop_v  # never drop both images
        vis = torch.where(drop_v[:, None, None], torch.zeros_like(vis), vis)
        tir = torch.where(drop_t[:, None, None], torch.zeros_like(tir), tir)
        valid = valid & ~drop_r
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.get("bf16", False)):
        (t_raw, q_raw, dq_raw, _), kp_pred = model(vis, tir, rng, valid)
    t_raw, q_raw, dq_raw = t_raw.float(), q_raw.float(), dq_raw.float()
    t_gt = batch["t"]
    l_t = F.smooth_l1_loss(t_raw, t_gt / R_SCALE, beta=0.01, reduction="none").sum(-1)
    l_q = rotation_loss(q_raw, batch["q"], cfg, symmetric)
    l_aux = torch.zeros(())
    if cfg.get("lambda_aux_keypoints", 0.0) > 0:
        # `aux_symmetric`: per sample the minimum over the body's near-symmetries about z (the
        # keypoints of q ∘ s, identities permuted), so features that cannot yet tell the
        # symmetric faces apart are not pulled to their average (training/README.md).
        syms = BODY_Z_SYMMETRY if cfg.get("aux_symmetric", False) else BODY_Z_SYMMETRY[:1]
        per = []
        for sym in syms:
            kt = keypoint_targets(quat_mul(batch["q"], sym.expand_as(batch["q"])), t_gt)
            kt = kt.repeat(1, kp_pred.shape[1] // kt.shape[1], 1)  # visible and thermal share the grid
            per.append(F.smooth_l1_loss(kp_pred.float(), kt, beta=0.05, reduction="none").mean(dim=(1, 2)))
        l_aux = torch.stack(per).min(0).values.mean()
    # Pointing: scaled by 1 / r_gt, with r_gt clamped from below (the paper's close-range
    # gradient blow-up), normalised so that the weight is 1 at the clamp... then divided by its
    # batch mean so λ3 keeps its meaning.
    r_gt = batch["centroid_c"].norm(dim=-1).clamp_min(cfg["point_range_clamp_m"])
    w = 1.0 / r_gt
    l_p = quat_loss(dq_raw, batch["dq"]) * (w / w.mean())
    total = (cfg["lambda_trans"] * l_t.mean() + cfg["lambda_rot"] * l_q.mean() + cfg["lambda_point"] * l_p.mean()
             + cfg.get("lambda_aux_keypoints", 0.0) * l_aux)
    return total, (t_raw, q_raw, dq_raw)


def model_fused(model) -> bool:
    return getattr(model, "module", model).net.fused


def metrics(model, data, batch=256):
    """Mean translation error (m), rotation error (deg) and rotation error modulo the body's
    near-symmetries (deg, `BODY_Z_SYMMETRY`; as `tmf eval`'s `rot_err_sym_deg`), in PyTorch
    (training-time only; shipped figures come from the flight crate)."""
    model.eval()
    te, re, rs, n = 0.0, 0.0, 0.0, 0
    with torch.no_grad():
        for s in range(0, len(data["t"]), batch):
            b = {k: v[s:s + batch] for k, v in data.items()}
            t_raw, q_raw, dq_raw, _ = model(b["visible"], b["thermal"], b["range_m"], b["range_valid"], patched=True)
            t, q, *_ = postprocess(t_raw, q_raw, dq_raw, R_SCALE)
            te += (t - b["t"]).norm(dim=-1).sum().item()
            d = (q * b["q"]).sum(-1).abs().clamp(max=1)
            re += torch.rad2deg(2 * torch.acos(d)).sum().item()
            d_sym = torch.stack([(q * quat_mul(b["q"], sym.expand_as(b["q"]))).sum(-1).abs()
                                 for sym in BODY_Z_SYMMETRY]).max(0).values.clamp(max=1)
            rs += torch.rad2deg(2 * torch.acos(d_sym)).sum().item()
            n += len(t)
    model.train()
    return te / n, re / n, rs / n


def plot(log_path, png_path, title):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(open(log_path)))
    if not rows:
        return
    step = [int(r["step"]) for r in rows]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    ax[0].plot(step, [float(r["train_loss"]) for r in rows])
    ax[0].set_title("train loss"); ax[0].set_yscale("log")
    v = [(int(r["step"]), float(r["val_t_err_m"]), float(r["val_rot_err_deg"])) for r in rows if r["val_t_err_m"]]
    if v:
        ax[1].plot([a for a, _, _ in v], [b for _, b, _ in v], "o-"); ax[1].set_title("val t_err (m)")
        ax[2].plot([a for a, _, _ in v], [c for _, _, c in v], "o-", label="plain")
        vs = [(int(r["step"]), float(r["val_rot_err_sym_deg"])) for r in rows if r.get("val_rot_err_sym_deg")]
        if vs:  # logs written before this column have none
            ax[2].plot([a for a, _ in vs], [b for _, b in vs], "s-", label="mod sym")
            ax[2].legend()
        ax[2].set_title("val φ_err (°)")
    for a in ax:
        a.set_xlabel("step"); a.grid(alpha=.3)
    fig.suptitle(title); fig.tight_layout(); fig.savefig(png_path, dpi=110); plt.close(fig)


def parse_args():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", required=True)
    ap.add_argument("--train", required=True)
    ap.add_argument("--val", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--threads", type=int, default=0, help="torch threads per process (0: torch default)")
    ap.add_argument("--max-steps", type=int, default=0, help="stop after this many steps (smoke tests)")
    return ap.parse_args()


def load_data(args):
    """Training and validation shards, patchified once (a permutation: commutes with normalisation)."""
    train, val = load_dir(args.train), load_dir(args.val)
    for d in (train, val):
        for k in ("visible", "thermal"):
            d[k] = TMFNet.patchify_static(d[k])
    return train, val


def build(cfg, train):
    """The exported network (its input normalisation from the training set), the trainee with the
    auxiliary head, the optimiser and the run's generator."""
    norm = Normalisation(**stats(train), range_scale_m=R_SCALE)
    torch.manual_seed(cfg["seed"])
    g = torch.Generator().manual_seed(cfg["seed"])
    model = TMFNet(Config(), cfg["modalities"], norm, fourier_sigma=cfg["fourier_sigma"], generator=g)
    trainee = Trainee(model)  # the aux head is created after the model: the model's init is unchanged
    opt = torch.optim.AdamW(trainee.parameters(), lr=cfg["lr"], weight_decay=cfg["weight_decay"])
    return model, trainee, opt, g


class Run:
    """Where a run stands (step, best validation score, time spent) and its files in `out`:
    `checkpoint.pt` (resumable), `best.pt`, `log.csv`."""

    def __init__(self, out, trainee, opt, g, cfg):
        self.trainee, self.opt, self.g, self.cfg = trainee, opt, g, cfg
        self.ckpt_path, self.best_path = os.path.join(out, "checkpoint.pt"), os.path.join(out, "best.pt")
        self.log_path = os.path.join(out, "log.csv")
        self.step, self.best, self.elapsed = 0, math.inf, 0.0

    def resume_or_start(self, rank):
        if os.path.exists(self.ckpt_path):
            ck = torch.load(self.ckpt_path, weights_only=False)
            self.trainee.load_state_dict(ck["model"]); self.opt.load_state_dict(ck["opt"])
            self.step, self.best, self.elapsed = ck["step"], ck["best"], ck["elapsed"]
            self.g.set_state(ck["gen"])
            if rank == 0:
                print(f"resumed at step {self.step} ({self.elapsed / 60:.1f} min)")
        elif rank == 0:
            with open(self.log_path, "w") as f:
                f.write("step,epoch,lr,train_loss,val_t_err_m,val_rot_err_deg,elapsed_s,val_rot_err_sym_deg\n")

    def save(self, path):
        torch.save({"model": self.trainee.state_dict(), "opt": self.opt.state_dict(), "step": self.step,
                    "best": self.best, "elapsed": self.elapsed, "gen": self.g.get_state(), "config": self.cfg},
                   path + ".tmp")
        os.replace(path + ".tmp", path)


def lr_schedule(cfg, total_steps, budget):
    """Linear warm-up, then cosine over whichever budget runs out first, steps or wall time, so a
    run cut by the time budget still ends annealed."""
    def lr_at(s, elapsed):
        if s < cfg["warmup_steps"]:
            return cfg["lr"] * (s + 1) / cfg["warmup_steps"]
        p = min(1.0, max((s - cfg["warmup_steps"]) / max(1, total_steps - cfg["warmup_steps"]),
                         elapsed / budget))
        return cfg["min_lr"] + 0.5 * (cfg["lr"] - cfg["min_lr"]) * (1 + math.cos(math.pi * p))
    return lr_at


def train_loop(run, net, model, train, val, cfg, rank, world, max_steps):
    """Epochs of shuffled batches until the step or time budget (or `max_steps`) is spent;
    validates at each epoch end and at the last step, logs every 50 steps, checkpoints every 200."""
    n = len(train["t"])
    steps_per_epoch = n // (cfg["batch"] * world)
    total_steps = steps_per_epoch * cfg["epochs"]
    budget = cfg["time_budget_min"] * 60
    lr_at = lr_schedule(cfg, total_steps, budget)
    t0 = time.time() - run.elapsed
    run_loss, run_n = 0.0, 0
    while True:
        epoch = run.step // steps_per_epoch
        # The permutation depends only on (seed, epoch): resuming mid-epoch continues it.
        perm = torch.randperm(n, generator=torch.Generator().manual_seed(cfg["seed"] * 1000 + epoch))
        perm = perm[rank::world]
        for i in range(run.step % steps_per_epoch, steps_per_epoch):
            idx = perm[i * cfg["batch"]:(i + 1) * cfg["batch"]]
            batch = {k: v[idx] for k, v in train.items()}
            for pg in run.opt.param_groups:
                pg["lr"] = lr_at(run.step, run.elapsed)
            loss, _ = losses(net, batch, cfg, True, run.g, symmetric=run.step < cfg.get("symmetric_steps", 0))
            run.opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(run.trainee.parameters(), 1.0)
            run.opt.step()
            run.step += 1
            run_loss += loss.item(); run_n += 1
            run.elapsed = time.time() - t0
            last = run.step >= total_steps or run.elapsed > budget or (max_steps and run.step >= max_steps)
            end_of_epoch = i == steps_per_epoch - 1
            if rank == 0 and (run.step % 50 == 0 or last or end_of_epoch):
                vt = vr = vs = ""
                if end_of_epoch or last:
                    vt, vr, vs = metrics(model, val)
                    if vt / 0.1 + vr / 1.0 < run.best:  # 10 cm ~ 1 degree
                        run.best = vt / 0.1 + vr / 1.0
                        run.save(run.best_path)
                with open(run.log_path, "a") as f:
                    f.write(f"{run.step},{epoch},{lr_at(run.step, run.elapsed):.6g},{run_loss / max(run_n, 1):.6g},"
                            f"{vt},{vr},{run.elapsed:.1f},{vs}\n")
                print(f"step {run.step}/{total_steps} epoch {epoch} loss {run_loss / max(run_n, 1):.4f}"
                      + (f" val t {vt:.3f} m rot {vr:.2f} deg (mod sym {vs:.2f})" if vt != "" else "")
                      + f" {run.elapsed / 60:.1f} min", flush=True)
                run_loss, run_n = 0.0, 0
            if rank == 0 and (run.step % 200 == 0 or last):
                run.save(run.ckpt_path)
            if last:
                return


def export_best(run, model, out, cfg):
    """The curve, then the best validation checkpoint (the latest if none) as safetensors."""
    plot(run.log_path, os.path.join(out, "curve.png"), f"TMF-Net-S {cfg['modalities']}")
    ck = torch.load(run.best_path if os.path.exists(run.best_path) else run.ckpt_path, weights_only=False)
    run.trainee.load_state_dict(ck["model"])
    export_safetensors(model.eval(), os.path.join(out, "model.safetensors"))
    print(f"exported {out}/model.safetensors (best val score {run.best:.3f}) after {run.elapsed / 60:.1f} min")


def main():
    args = parse_args()
    cfg = json.load(open(args.config))
    ddp = "WORLD_SIZE" in os.environ and int(os.environ["WORLD_SIZE"]) > 1
    if ddp:
        dist.init_process_group("gloo")
    rank = dist.get_rank() if ddp else 0
    world = dist.get_world_size() if ddp else 1
    if args.threads:
        torch.set_num_threads(args.threads)
    os.makedirs(args.out, exist_ok=True)
    train, val = load_data(args)
    model, trainee, opt, g = build(cfg, train)
    run = Run(args.out, trainee, opt, g, cfg)
    run.resume_or_start(rank)
    net = torch.nn.parallel.DistributedDataParallel(trainee) if ddp else trainee
    net.train()
    train_loop(run, net, model, train, val, cfg, rank, world, args.max_steps)
    if rank == 0:
        export_best(run, model, args.out, cfg)
    if ddp:
        dist.destroy_process_group()


if __name__ == "__main__":
    main()
