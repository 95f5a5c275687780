"""PyTorch reference TMF-Net (docs/architecture.md), with the same semantics as `tmf-nostd`.

Written from the spec, not from the Rust code. Differences from the crate are only in
floating-point summation order (PyTorch's kernels choose their own), which tier 1 bounds.

Tensor names (see `export_safetensors`) are the blob names of `docs/blob-format.md`; in the
safetensors file linear weights keep PyTorch's `[out, in]` layout and `tmf convert`
transposes them to the blob's `[in, out]`.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class Config:
    """Mirrors `tmf_nostd::ModelConfig`."""

    image: int = 128
    patch: int = 16
    dim: int = 64
    heads: int = 4
    layers: int = 4
    mlp_hidden: int = 256
    fourier: int = 16
    range_hidden: int = 64
    head_hidden: int = 64

    @property
    def patches(self) -> int:
        return (self.image // self.patch) ** 2


@dataclass(frozen=True)
class Normalisation:
    """Mirrors `tmf_nostd::Normalisation`."""

    visible_mean: float = 0.0
    visible_std: float = 1.0
    thermal_full_scale: float = 16383.0
    thermal_mean: float = 0.0
    thermal_std: float = 1.0
    range_scale_m: float = 20.0
    layernorm_eps: float = 1e-5


MODALITIES = ("fusion", "visual")


class Linear(nn.Linear):
    """nn.Linear; named so the export mapping is explicit."""


class EncoderLayer(nn.Module):
    def __init__(self, cfg: Config, eps: float):
        super().__init__()
        d = cfg.dim
        self.heads = cfg.heads
        self.ln1 = nn.LayerNorm(d, eps=eps)
        self.q = Linear(d, d)
        self.k = Linear(d, d)
        self.v = Linear(d, d)
        self.out = Linear(d, d)
        self.ln2 = nn.LayerNorm(d, eps=eps)
        self.fc1 = Linear(d, cfg.mlp_hidden)
        self.fc2 = Linear(cfg.mlp_hidden, d)

    def forward(self, x: torch.Tensor, attn_out: list | None = None, queries: int | None = None) -> torch.Tensor:
        """With `queries`, only the first `queries` tokens are updated and returned (the
        crate's last layer computes only CLS; training uses this to skip the rest)."""
        b, n, d = x.shape
        hd = d // self.heads
        h = self.ln1(x)

        def split(t):
            return t.view(b, t.shape[1], self.heads, hd).transpose(1, 2)  # [B, H, N, hd]

        if queries is not None:
            x = x[:, :queries]
        q, k, v = split(self.q(h[:, :x.shape[1]])), split(self.k(h)), split(self.v(h))
        if self.training and attn_out is None:
            # Training only: the fused kernel, same mathematics, fewer copies.
            ctx = F.scaled_dot_product_attention(q, k, v)
        else:
            scores = (q @ k.transpose(-1, -2)) * (1.0 / math.sqrt(hd))
            p = scores.softmax(dim=-1)  # [B, H, N, N]
            if attn_out is not None:
                attn_out.append(p)
            ctx = p @ v
        ctx = ctx.transpose(1, 2).reshape(b, x.shape[1], d)
        x = x + self.out(ctx)
        x = x + self.fc2(F.gelu(self.fc1(self.ln2(x))))
        return x


class Head(nn.Module):
    def __init__(self, cfg: Config, k: int):
        super().__init__()
        self.fc1 = Linear(cfg.dim, cfg.head_hidden)
        self.fc2 = Linear(cfg.head_hidden, k)

    def forward(self, x):
        return self.fc2(F.gelu(self.fc1(x)))


def add_shared_parts(m: nn.Module, fourier_sigma: float, generator: torch.Generator | None) -> None:
    """What the full-frame network and the crop pose network share after their visible tokeniser:
    the thermal projection and the range encoder (fusion), CLS, positions, modality embeddings,
    the encoder and its final norm. Created in this order: the initial weights depend on it."""
    cfg, d, pdim = m.cfg, m.cfg.dim, m.cfg.patch * m.cfg.patch
    if m.fused:
        m.thermal_proj = Linear(pdim, d)
        # The static Gaussian kernel B: a buffer, never trained, stored exactly in the blob.
        b = torch.randn(cfg.fourier, generator=generator) * fourier_sigma
        m.register_buffer("fourier_b", b.float())
        m.range_fc1 = Linear(2 * cfg.fourier, cfg.range_hidden)
        m.range_fc2 = Linear(cfg.range_hidden, d)
        m.range_null = nn.Parameter(torch.randn(d, generator=generator) * 0.02)
    m.cls = nn.Parameter(torch.randn(d, generator=generator) * 0.02)
    m.pos = nn.Parameter(torch.randn(m.tokens, d, generator=generator) * 0.02)
    m.modality = nn.Parameter(torch.randn(4 if m.fused else 2, d, generator=generator) * 0.02)
    m.layers = nn.ModuleList(EncoderLayer(cfg, m.norm.layernorm_eps) for _ in range(cfg.layers))
    m.norm_f = nn.LayerNorm(d, eps=m.norm.layernorm_eps)


def normalised_visible(m: nn.Module, visible: torch.Tensor) -> torch.Tensor:
    """`(pixel / 255 − mean) / std` in the model's dtype."""
    return (visible.to(m.cls.dtype) / 255.0 - m.norm.visible_mean) / m.norm.visible_std


def encode_tokens(m: nn.Module, visible_tokens, patchify, thermal, range_m, range_present,
                  attn_out=None, cls_only_last=False, features_out=None):
    """`[CLS, T_v, (T_t, T_r)]` with their embeddings through the encoder: the final normed CLS
    state and the mask of ranges used. `visible_tokens` [B, 64, D] come from the network's own
    visible tokeniser; `patchify` makes the thermal patches."""
    n, p = m.norm, m.cfg.patches
    dt = m.cls.dtype
    toks = [m.cls.expand(visible_tokens.shape[0], 1, -1) + m.pos[0] + m.modality[0]]
    toks.append(visible_tokens + m.pos[1:1 + p] + m.modality[1])
    used = torch.zeros(visible_tokens.shape[0], dtype=torch.bool)
    if m.fused:
        t = (thermal.to(dt) / n.thermal_full_scale - n.thermal_mean) / n.thermal_std
        toks.append(m.thermal_proj(patchify(t)) + m.pos[1 + p:1 + 2 * p] + m.modality[2])
        r = range_m.to(dt)
        used = range_present & torch.isfinite(r) & (r > 0)
        safe = torch.where(used, r, torch.ones_like(r))  # keeps NaN out of the graph
        enc = m.range_fc2(F.gelu(m.range_fc1(m.fourier(safe / n.range_scale_m))))
        rt = torch.where(used[:, None], enc, m.range_null.expand_as(enc))
        toks.append((rt + m.pos[-1] + m.modality[3])[:, None, :])
    x = torch.cat(toks, dim=1)
    for i, layer in enumerate(m.layers):
        last = i == len(m.layers) - 1
        if features_out is not None and last:
            features_out.append(x)
        x = layer(x, attn_out, 1 if (last and cls_only_last) else None)
    return m.norm_f(x[:, 0]), used


class TMFNet(nn.Module):
    """TMF-Net-S. `modalities` is "fusion" ([CLS, T_v, T_t, T_r]) or "visual" ([CLS, T_v])."""

    def __init__(self, cfg: Config = Config(), modalities: str = "fusion",
                 norm: Normalisation = Normalisation(), fourier_sigma: float = 4.0,
                 generator: torch.Generator | None = None):
        super().__init__()
        assert modalities in MODALITIES
        self.cfg, self.modalities, self.norm = cfg, modalities, norm
        d, pdim = cfg.dim, cfg.patch * cfg.patch
        self.fused = modalities == "fusion"
        self.tokens = 1 + cfg.patches + (cfg.patches + 1 if self.fused else 0)
        self.visible_proj = Linear(pdim, d)
        add_shared_parts(self, fourier_sigma, generator)
        self.translation = Head(cfg, 3)
        self.rotation = Head(cfg, 4)
        self.pointing = Head(cfg, 4)

    # --- inputs ---------------------------------------------------------------------------
    def patchify(self, img: torch.Tensor) -> torch.Tensor:
        """[B, H, W] → [B, N, P*P], patches row-major over the grid, pixels row-major inside."""
        return TMFNet.patchify_static(img, self.cfg.patch)

    @staticmethod
    def patchify_static(img: torch.Tensor, p: int = 16) -> torch.Tensor:
        b, h, _ = img.shape
        g = h // p
        return img.reshape(b, g, p, g, p).permute(0, 1, 3, 2, 4).reshape(b, g * g, p * p).contiguous()

    def fourier(self, r_norm: torch.Tensor) -> torch.Tensor:
        """γ(r̃) = [cos(2π B r̃), sin(2π B r̃)]; r̃ = r / range_scale. [B] → [B, 2F]."""
        two_pi_b = torch.tensor(2 * math.pi, dtype=self.fourier_b.dtype) * self.fourier_b
        arg = two_pi_b[None, :] * r_norm[:, None]
        return torch.cat([torch.cos(arg), torch.sin(arg)], dim=-1)

    def forward(self, visible: torch.Tensor, thermal: torch.Tensor | None = None,
                range_m: torch.Tensor | None = None, range_present: torch.Tensor | None = None,
                attn_out: list | None = None, patched: bool = False,
                features_out: list | None = None, cls_only_last: bool = False):
        """visible: [B,H,W] u8; thermal: [B,H,W] counts; range_m: [B] metres;
        range_present: [B] bool (False = null return). With `patched`, the images come
        already patchified ([B, N, P*P], see `patchify`; training does it once per dataset).
        Returns raw head outputs (t / range_scale [B,3], q [B,4], Δq [B,4]) and the mask of
        ranges used. With `features_out`, the token states entering the last layer are appended
        to it (training's auxiliary keypoint head reads them; the crate never does). With
        `cls_only_last`, the last layer updates only CLS, as the crate does (same heads output)."""
        patchify = (lambda x: x) if patched else self.patchify
        v = normalised_visible(self, visible)
        c, used = encode_tokens(self, self.visible_proj(patchify(v)), patchify, thermal, range_m, range_present,
                                attn_out, cls_only_last, features_out)
        return self.translation(c), self.rotation(c), self.pointing(c), used


class ConvStem(nn.Module):
    """The crop pose network's visible stem: four 3×3 stride-2 convolutions with zero padding,
    1 → 16 → 32 → 64 → D channels, GELU after the first three: [B, 128, 128] → [B, 64 tokens, D]
    (the 8×8 grid row-major, as the patch tokens)."""

    CHANNELS = (1, 16, 32, 64)

    def __init__(self, d: int):
        super().__init__()
        ch = [*self.CHANNELS, d]
        self.convs = nn.ModuleList(nn.Conv2d(ch[i], ch[i + 1], 3, stride=2, padding=1) for i in range(4))

    def forward(self, x):
        x = x[:, None]
        for i, c in enumerate(self.convs):
            x = c(x)
            if i < 3:
                x = F.gelu(x)
        return x.flatten(2).transpose(1, 2)


KEYPOINT_COUNT = 11
# The pipeline geometry the networks are trained for (the simulator's sensor, the crop scale of
# `tmf-sim`'s crop_pilot): `tmf convert` records it in the blob, and the crate loads only its own.
# The focal length is the crate's constant (`config::SENSOR_FOCAL_PX`; the simulator's
# 256 / tan 15° is 955.40501, one part in a million away).
GEOMETRY = {"sensor_px": 512, "focal_px": 955.4041, "crop_extent_m": 1.8}


class CropPoseNet(nn.Module):
    """The pose network of locate → crop → estimate, on 128×128 crops: `[CLS, T_v (convolutional
    stem), T_t (16-px patches), T_r]` (fusion) or `[CLS, T_v]` (visual), TMF-Net-S's encoder, and two
    heads on the final CLS state: the 11 keypoints in crop pixels normalised as `(px − 64) / 64`
    (22 values, `u, v` per point) and the 4-way symmetry tie-break logits; optionally (`depth_head`)
    a third, `ln(|c_C| / d_crop)`: the centroid's distance over the distance the crop is sized for,
    the depth the decode uses when no range is. The thermal tokens keep
    the patch projection: a second convolutional stem would take the network over its 50 M MAC
    budget, and the symmetry-breaking detail is in the visible image."""

    def __init__(self, cfg: Config = Config(), modalities: str = "fusion",
                 norm: Normalisation = Normalisation(), fourier_sigma: float = 4.0,
                 generator: torch.Generator | None = None, depth_head: bool = False):
        super().__init__()
        assert modalities in MODALITIES
        self.cfg, self.modalities, self.norm = cfg, modalities, norm
        d = cfg.dim
        self.fused = modalities == "fusion"
        self.tokens = 1 + cfg.patches + (cfg.patches + 1 if self.fused else 0)
        self.visible_stem = ConvStem(d)
        add_shared_parts(self, fourier_sigma, generator)
        self.keypoints = Head(cfg, 2 * KEYPOINT_COUNT)
        self.tie_break = Head(cfg, 4)
        # Created last, so that a network without it has the same initial weights as before.
        self.depth = Head(cfg, 1) if depth_head else None

    fourier = TMFNet.fourier

    def forward(self, visible: torch.Tensor, thermal: torch.Tensor | None = None,
                range_m: torch.Tensor | None = None, range_present: torch.Tensor | None = None,
                attn_out: list | None = None, cls_only_last: bool = False):
        """visible: [B,128,128] u8 crop; thermal: [B,128,128] counts; range_m: [B] metres;
        range_present: [B] bool. Returns (keypoints [B,22], tie-break logits [B,4], ranges used);
        see `forward_all` for the depth head."""
        kp, tie, _, used = self.forward_all(visible, thermal, range_m, range_present, attn_out, cls_only_last)
        return kp, tie, used

    def forward_all(self, visible, thermal=None, range_m=None, range_present=None, attn_out=None,
                    cls_only_last=False, features_out=None):
        """As `forward`, with the depth head's `ln(|c_C| / d_crop)` [B,1] third (None without one).
        With `features_out`, the token states entering the last layer are appended to it (the
        training pilot's keypoint map reads them)."""
        v = normalised_visible(self, visible)
        patchify = lambda x: TMFNet.patchify_static(x, self.cfg.patch)  # noqa: E731
        c, used = encode_tokens(self, self.visible_stem(v), patchify, thermal, range_m, range_present,
                                attn_out, cls_only_last, features_out)
        return self.keypoints(c), self.tie_break(c), None if self.depth is None else self.depth(c), used


def postprocess(t_raw, q_raw, dq_raw, range_scale_m: float, min_norm: float = 1e-6):
    """The crate's output semantics: t in metres; unit quaternions with w ≥ 0 (identity and
    invalid when the norm is ≤ min_norm or not finite); pointing error = 2·acos(w)."""

    def unit(q):
        norm = q.norm(dim=-1, keepdim=True)
        ok = torch.isfinite(norm[:, 0]) & (norm[:, 0] > min_norm)
        sign = torch.where(q[:, :1] < 0, -1.0, 1.0).to(q.dtype)
        u = sign * q / norm
        ident = torch.zeros_like(q)
        ident[:, 0] = 1
        return torch.where(ok[:, None], u, ident), ok

    q, q_ok = unit(q_raw)
    dq, dq_ok = unit(dq_raw)
    t = t_raw * range_scale_m
    err = 2 * torch.acos(dq[:, 0].clamp(-1, 1))
    return t, q, dq, err, q_ok, dq_ok


# --- export ----------------------------------------------------------------------------------
def blob_names(model: TMFNet | CropPoseNet) -> dict[str, str]:
    """PyTorch state-dict key → blob tensor name."""
    m = {"cls": "cls", "pos": "pos", "modality": "modality",
         "norm_f.weight": "norm.g", "norm_f.bias": "norm.b"}
    crop = isinstance(model, CropPoseNet)
    if crop:
        for i in range(4):
            m[f"visible_stem.convs.{i}.weight"] = f"visible.stem.{i}.w"
            m[f"visible_stem.convs.{i}.bias"] = f"visible.stem.{i}.b"
    else:
        m.update({"visible_proj.weight": "visible.proj.w", "visible_proj.bias": "visible.proj.b"})
    if model.fused:
        m.update({"thermal_proj.weight": "thermal.proj.w", "thermal_proj.bias": "thermal.proj.b",
                  "fourier_b": "fourier.b", "range_null": "range.null",
                  "range_fc1.weight": "range.fc1.w", "range_fc1.bias": "range.fc1.b",
                  "range_fc2.weight": "range.fc2.w", "range_fc2.bias": "range.fc2.b"})
    for i in range(model.cfg.layers):
        for part, name in [("ln1", "ln1"), ("ln2", "ln2")]:
            m[f"layers.{i}.{part}.weight"] = f"layers.{i}.{name}.g"
            m[f"layers.{i}.{part}.bias"] = f"layers.{i}.{name}.b"
        for part, name in [("q", "attn.q"), ("k", "attn.k"), ("v", "attn.v"), ("out", "attn.out"),
                           ("fc1", "mlp.fc1"), ("fc2", "mlp.fc2")]:
            m[f"layers.{i}.{part}.weight"] = f"layers.{i}.{name}.w"
            m[f"layers.{i}.{part}.bias"] = f"layers.{i}.{name}.b"
    heads = ("keypoints", "tie_break") + (("depth",) if model.depth is not None else ()) if crop else ("translation", "rotation", "pointing")
    for head in heads:
        for fc in ("fc1", "fc2"):
            m[f"{head}.{fc}.weight"] = f"head.{head}.{fc}.w"
            m[f"{head}.{fc}.bias"] = f"head.{head}.{fc}.b"
    return m


def export_safetensors(model: TMFNet | CropPoseNet, path: str) -> None:
    """Write the model as safetensors (f32), with the configuration and stage in the metadata
    (convolution weights keep PyTorch's `[out, in, kh, kw]`; `tmf convert` rearranges them)."""
    from safetensors.torch import save_file

    names = blob_names(model)
    sd = model.state_dict()
    assert set(sd) == set(names), set(sd) ^ set(names)
    tensors = {names[k]: v.detach().float().contiguous() for k, v in sd.items()}
    meta = {"format": "tmf-net", "modalities": model.modalities,
            "stage": "crop" if isinstance(model, CropPoseNet) else "full-frame",
            "config": json.dumps(asdict(model.cfg)), "norm": json.dumps(asdict(model.norm)),
            "geometry": json.dumps(GEOMETRY)}
    save_file(tensors, path, metadata=meta)


def load_safetensors(path: str) -> TMFNet | CropPoseNet:
    """Inverse of `export_safetensors`."""
    from safetensors import safe_open

    with safe_open(path, framework="pt") as f:
        meta = f.metadata()
        args = (Config(**json.loads(meta["config"])), meta["modalities"], Normalisation(**json.loads(meta["norm"])))
        if meta.get("stage") == "crop":
            model = CropPoseNet(*args, depth_head="head.depth.fc1.w" in f.keys())
        else:
            model = TMFNet(*args)
        inv = {v: k for k, v in blob_names(model).items()}
        sd = {inv[k]: f.get_tensor(k) for k in f.keys()}
    model.load_state_dict(sd)
    return model
