"""Independent numpy reference of the TMF-Net int8 forward pass, written from
`docs/int8-spec.md` (and `docs/blob-format.md` for reading the blob). numpy + stdlib only.

The datapath is integer arithmetic only (numpy int64 arrays, Python ints for isqrt); the only
floats are the f32 range input's conversion to fixed point (§4, exact) and the final
dequantisation of the Q16 head outputs (§8, exact), exactly as the spec defines them.

    python training/int8_ref.py --check fixtures/tier3          # self-check against tier 3
    python training/int8_ref.py --blob B --tier1 T --write OUT  # write tier-3 vectors

The self-check is what CI runs (scripts/ci.d/int8.sh).
"""
from __future__ import annotations

import argparse
import json
import math
import struct
import sys
import zlib

import numpy as np

DIM, HEADS, HEAD_DIM, LAYERS, PATCH, GRID, FOURIER = 64, 4, 16, 4, 16, 8, 16
PATCHES = GRID * GRID
DTYPES = {0: np.float32, 1: np.int8, 2: np.int16, 3: np.int32}


# --- blob reader (docs/blob-format.md) ----------------------------------------------------------
class Reader:
    def __init__(self, b: bytes):
        self.b, self.i = b, 0

    def varint(self) -> int:
        v = shift = 0
        while True:
            byte = self.b[self.i]
            self.i += 1
            v |= (byte & 0x7F) << shift
            shift += 7
            if byte < 0x80:
                return v

    def f32(self) -> float:
        (v,) = struct.unpack_from("<f", self.b, self.i)
        self.i += 4
        return v

    def string(self) -> str:
        n = self.varint()
        s = self.b[self.i:self.i + n].decode()
        self.i += n
        return s


def read_blob(path: str):
    """(modalities, norm dict, {name: ndarray}, stage) of a blob; checks magic, version and CRCs."""
    b = open(path, "rb").read()
    assert b[:8] == b"TMFBLOB\0", "bad magic"
    version, hlen = struct.unpack_from("<II", b, 8)
    assert version == 3, version
    assert zlib.crc32(b[:-4]) == struct.unpack_from("<I", b, len(b) - 4)[0], "blob CRC"
    r = Reader(b[16:16 + hlen])
    config = [r.varint() for _ in range(9)]
    assert config == [128, 16, 64, 4, 4, 256, 16, 64, 64], config
    modalities = ["fusion", "visual"][r.varint()]
    stage = ["full-frame", "crop"][r.varint()]
    # The pipeline geometry the network was trained for: sensor side, focal length, crop extent.
    geometry = (r.varint(), r.f32(), r.f32())
    # The compiled pipeline's, exactly (the f32 fields as the crate's f32 constants).
    assert geometry == (512, float(np.float32(955.4041)), float(np.float32(1.8))), geometry
    keys = ["visible_mean", "visible_std", "thermal_full_scale", "thermal_mean", "thermal_std",
            "range_scale_m", "layernorm_eps"]
    norm = {k: r.f32() for k in keys}
    data_offset, data_len = r.varint(), r.varint()
    tensors = {}
    for _ in range(r.varint()):
        name = r.string()
        dtype = DTYPES[r.varint()]
        shape = tuple(r.varint() for _ in range(r.varint()))
        off, n, crc = r.varint(), r.varint(), r.varint()
        raw = b[data_offset + off:data_offset + off + n]
        assert zlib.crc32(raw) == crc, f"tensor {name} CRC"
        tensors[name] = np.frombuffer(raw, dtype=dtype).reshape(shape)
    assert r.i == hlen and data_offset + data_len + 4 == len(b)
    return modalities, norm, tensors, stage


# --- arithmetic (docs/int8-spec.md §2) -------------------------------------------------------------
def rshift_round(x, s):
    """The one rounding rule: floor((x + 2^(s-1)) / 2^s) for s >= 1; x for s = 0."""
    x = np.asarray(x, np.int64)
    s = np.asarray(s, np.int64)
    half = np.where(s > 0, np.left_shift(np.int64(1), np.maximum(s - 1, 0)), 0)
    return np.right_shift(x + half, s)


def requant(acc, m, s):
    return rshift_round(np.asarray(acc, np.int64) * np.asarray(m, np.int64), s)


def sat(x, lo, hi):
    return np.clip(x, lo, hi).astype(np.int64)


def accumulate(t, base, x):
    """acc = bias + x @ W for x [N, I] int; returns [N, O] int64."""
    w = t[f"{base}.wt"].astype(np.int64).T  # stored [out, in]
    rq = t[f"{base}.rq"].astype(np.int64)
    acc = np.asarray(x, np.int64) @ w + rq[0]
    assert np.all(np.abs(acc) < 2**31), f"{base}: accumulator leaves i32"
    return acc, rq[1], rq[2]


def linear8(t, base, x):
    acc, m, s = accumulate(t, base, x)
    return sat(requant(acc, m, s), -128, 127)


def to_resid(t, base, x):
    acc, m, s = accumulate(t, base, x)
    return requant(acc, m, s)


def gelu(t, name, a):
    return t[name].astype(np.int64)[np.asarray(a) + 128]


def layer_norm(t, name, x):
    """x [N, 64] i16 values -> [N, 64] int8 (spec §6)."""
    p = t[name].astype(np.int64)
    g, b, e, q = p[:DIM], p[DIM:2 * DIM], int(p[2 * DIM]), int(p[2 * DIM + 1])
    x = np.asarray(x, np.int64)
    d = DIM * x - x.sum(axis=1, keepdims=True)
    v = (d * d).sum(axis=1)
    den = np.array([max(math.isqrt(int(vi) // 64 + e), 1) for vi in v], np.int64)
    r = (1 << 40) // den
    n = rshift_round(d * r[:, None], 24)
    return sat(rshift_round(n * g + b, q), -128, 127)


def softmax(exp2, m, s, scores):
    """scores [N, T] raw q.k -> Q15 probabilities (spec §7)."""
    scores = np.asarray(scores, np.int64)
    delta = scores.max(axis=1, keepdims=True) - scores
    u = requant(delta, m, s)
    k = u >> 6
    e = np.where(k > 31, 0, rshift_round(exp2[u & 63], np.minimum(k, 31)))
    recip = (1 << 46) // e.sum(axis=1, keepdims=True)
    return rshift_round(e * recip, 31)


def patches(img):
    """[128,128] -> [64, 256], patch p = gy*8+gx, pixel dy*16+dx."""
    return img.reshape(GRID, PATCH, GRID, PATCH).transpose(0, 2, 1, 3).reshape(PATCHES, PATCH * PATCH)


def range_fixed(r: float) -> int:
    """floor(r * 2^10) of the f32 range, saturating to u32 (spec §4)."""
    v = float(np.float32(r) * np.float32(1024.0))
    return int(min(math.floor(v), 2**32 - 1)) if math.isfinite(v) else 2**32 - 1


def conv_taps(x, pad):
    """[H, W, C] codes -> [(H/2)·(W/2), 9·C]: each output pixel's 3×3 stride-2 taps in (ky, kx, c)
    order, row-major over the output; taps outside the input read `pad` (spec §11)."""
    h, w, c = x.shape
    p = np.full((h + 2, w + 2, c), pad, np.int64)
    p[1:-1, 1:-1] = x
    cols = [p[ky:ky + h:2, kx:kx + w:2] for ky in range(3) for kx in range(3)]
    return np.concatenate(cols, axis=-1).reshape(-1, 9 * c)


def stem(t, visible):
    """The crop pose network's visible stem (spec §11): [128,128] pixels -> [64, 64] residual values
    (before embeddings)."""
    x = (np.asarray(visible, np.int64) - 128)[:, :, None]
    pad = int(t["visible.stem.0.pad"][0])
    for l in range(3):
        a = gelu(t, f"visible.stem.{l}.gelu", linear8(t, f"visible.stem.{l}", conv_taps(x, pad)))
        side = x.shape[0] // 2
        x = a.reshape(side, side, -1)
        pad = int(t[f"visible.stem.{l}.gelu"][128])  # the code of GELU(0) = 0
    return to_resid(t, "visible.stem.3", conv_taps(x, pad))


HEADS_OF = {"full-frame": ("translation", "rotation", "pointing"), "crop": ("keypoints", "tie_break")}
DEPTH_HEAD = "depth"  # the crop pose network's optional third head: present when the blob has its tensors


def heads_of(t, stage):
    """The heads a network of `stage` with tensors `t` has, in blob order."""
    optional = (DEPTH_HEAD,) if stage == "crop" and f"head.{DEPTH_HEAD}.fc1.wt" in t else ()
    return HEADS_OF[stage] + optional


def forward(model, visible, thermal, range_m):
    """One frame. Returns (q16 head outputs [11], [26], or [27] with a depth head, int64, range_used)."""
    modalities, norm, t, stage = model
    fused = modalities == "fusion"
    tokens = 130 if fused else 65
    emb = t["embed"].astype(np.int64)
    rows = [sat(t["cls"].astype(np.int64) + emb[0], -32768, 32767)[None, :]]
    if stage == "crop":
        vis_tok = stem(t, visible)
    else:
        vis_tok = to_resid(t, "visible.proj", patches(np.asarray(visible, np.int64)) - 128)
    rows.append(sat(vis_tok + emb[1:1 + PATCHES], -32768, 32767))
    used = False
    if fused:
        xt = patches(np.minimum(np.asarray(thermal, np.int64), 16383)) - 8192
        rows.append(sat(to_resid(t, "thermal.proj", xt) + emb[1 + PATCHES:1 + 2 * PATCHES], -32768, 32767))
        used = range_m is not None and math.isfinite(range_m) and range_m > 0
        if used:
            rq = range_fixed(range_m)
            # Wrapping u32 product, in Python ints (the int64 product could overflow).
            phase = np.array([(int(ph) * rq) % (1 << 32) for ph in t["fourier.phase"]], np.int64)
            idx = ((phase + (1 << 21)) % (1 << 32)) >> 22
            sin_t = t["fourier.sin"].astype(np.int64)
            gamma = np.concatenate([sin_t[(idx + 256) % 1024], sin_t[idx % 1024]])[None, :]
            h = gelu(t, "range.gelu", linear8(t, "range.fc1", gamma))
            tok = to_resid(t, "range.fc2", h)[0]
        else:
            tok = t["range.null"].astype(np.int64)
        rows.append(sat(tok + emb[tokens - 1], -32768, 32767)[None, :])
    x = np.concatenate(rows)
    assert x.shape == (tokens, DIM)
    exp2 = t["softmax.exp2"].astype(np.int64)
    for l in range(LAYERS):
        p = f"layers.{l}."
        h = layer_norm(t, p + "ln1", x)
        k = linear8(t, p + "attn.k", h)
        v = linear8(t, p + "attn.v", h)
        nq = tokens if l + 1 < LAYERS else 1
        q = linear8(t, p + "attn.q", h[:nq])
        m_sm, s_sm, m_c, s_c = (int(a) for a in t[p + "attn.rq"])
        ctx = np.zeros((nq, DIM), np.int64)
        for hd in range(HEADS):
            c = slice(hd * HEAD_DIM, (hd + 1) * HEAD_DIM)
            prob = softmax(exp2, m_sm, s_sm, q[:, c] @ k[:, c].T)
            ctx[:, c] = sat(requant(prob @ v[:, c], m_c, s_c), -128, 127)
        xq = sat(x[:nq] + to_resid(t, p + "attn.out", ctx), -32768, 32767)
        a = gelu(t, p + "mlp.gelu", linear8(t, p + "mlp.fc1", layer_norm(t, p + "ln2", xq)))
        x = x.copy()
        x[:nq] = sat(xq + to_resid(t, p + "mlp.fc2", a), -32768, 32767)
    c = layer_norm(t, "norm", x[:1])
    out = []
    for head in heads_of(t, stage):
        a = gelu(t, f"head.{head}.gelu", linear8(t, f"head.{head}.fc1", c))
        acc, m, s = accumulate(t, f"head.{head}.fc2", a)
        out.append(sat(requant(acc, m, s), -2**31, 2**31 - 1)[0])
    return np.concatenate(out), used


def dequantise(q16):
    """Raw head outputs: q16 / 2^16 in f32 (exact)."""
    return np.asarray(q16, np.int64).astype(np.float32) * np.float32(1.0 / 65536.0)


# --- tier 3 -------------------------------------------------------------------------------------
def load_cases(path):
    from safetensors.numpy import load_file
    from safetensors import safe_open

    with safe_open(path, framework="np") as f:
        meta = f.metadata() or {}
    d = load_file(path)
    names = json.loads(meta["cases"])
    present = d.get("range_present", d.get("range_valid"))
    return meta, names, d["visible"], d["thermal"], d["range_m"], present


def run_cases(model, vis, tir, rng, present):
    q16, used = [], []
    for i in range(len(vis)):
        r = float(rng[i]) if present[i] else None
        o, u = forward(model, vis[i], tir[i], r)
        q16.append(o)
        used.append(u)
    return np.stack(q16).astype(np.int32), np.array(used, np.uint8)


def write_tier3(blob, tier1, out):
    import hashlib

    from safetensors.numpy import save_file

    model = read_blob(blob)
    meta, names, vis, tir, rng, present = load_cases(tier1)
    # Int8-specific edge cases on top of tier 1's: thermal counts above the 14-bit full scale
    # (clamped, §4), a huge range (saturating fixed point, wrapping phase), a tiny range.
    base = names.index("scene-0")
    extra = [("thermal-above-14bit", vis[base], np.full_like(tir[base], 65535), 8.0),
             ("range-huge-1e30m", vis[base], tir[base], 1e30),
             ("range-tiny-0.5mm", vis[base], tir[base], 0.0005)]
    names = names + [e[0] for e in extra]
    vis = np.concatenate([vis, np.stack([e[1] for e in extra])])
    tir = np.concatenate([tir, np.stack([e[2] for e in extra])])
    rng = np.concatenate([rng, np.array([e[3] for e in extra], np.float32)])
    present = np.concatenate([present, np.ones(len(extra), present.dtype)])
    q16, used = run_cases(model, vis, tir, rng, present)
    tensors = {"visible": vis, "thermal": tir, "range_m": rng, "range_present": present.astype(np.uint8),
               "expected.q16": q16, "expected.raw": dequantise(q16).reshape(q16.shape),
               "expected.range_used": used}
    save_file({k: np.ascontiguousarray(v) for k, v in tensors.items()}, out, metadata={
        "cases": json.dumps(names), "modalities": model[0], "stage": model[3], "blob": blob,
        "blob_sha256": hashlib.sha256(open(blob, "rb").read()).hexdigest(),
        "reference": "training/int8_ref.py (numpy integer reference of docs/int8-spec.md)",
        "inputs": tier1})
    print(f"{out}: {len(names)} cases")


def check(tier3_dir):
    import glob
    import hashlib
    import os

    files = sorted(glob.glob(os.path.join(tier3_dir, "*.safetensors")))
    assert files, f"no tier-3 files in {tier3_dir}"
    for f in files:
        from safetensors import safe_open
        from safetensors.numpy import load_file

        with safe_open(f, framework="np") as h:
            meta = h.metadata()
        if meta.get("stage") == "pipeline":
            continue  # the int8 pipeline's tier 3: re-checked by `pipeline_ref.py --int8 --check`
        blob = meta["blob"]
        assert hashlib.sha256(open(blob, "rb").read()).hexdigest() == meta["blob_sha256"], f"{f}: blob changed"
        d = load_file(f)
        model = read_blob(blob)
        q16, used = run_cases(model, d["visible"], d["thermal"], d["range_m"], d["range_present"])
        bad = [n for n, a, b in zip(json.loads(meta["cases"]), q16, d["expected.q16"]) if not np.array_equal(a, b)]
        assert not bad, f"{f}: q16 differs on {bad}"
        assert np.array_equal(used, d["expected.range_used"]), f"{f}: range_used differs"
        raw = dequantise(q16).reshape(q16.shape)
        assert np.array_equal(raw.view(np.uint32), d["expected.raw"].view(np.uint32)), f"{f}: raw differs"
        print(f"{f}: {len(q16)} cases bit-exact")


def self_test():
    """Unit checks of the primitives against their definitions."""
    assert list(rshift_round([5, 6, 7, -5, -6, -7], 1)) == [3, 3, 4, -2, -3, -3]
    assert list(rshift_round([3, -3], 0)) == [3, -3]
    assert int(requant(1000, 1 << 30, 31)) == 500
    assert range_fixed(3.0) == 3072 and range_fixed(1e30) == 2**32 - 1


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--check", help="directory of tier-3 files to verify")
    ap.add_argument("--blob")
    ap.add_argument("--tier1")
    ap.add_argument("--write")
    a = ap.parse_args()
    self_test()
    if a.check:
        check(a.check)
    elif a.blob and a.tier1 and a.write:
        write_tier3(a.blob, a.tier1, a.write)
    else:
        ap.error("give --check DIR or --blob, --tier1 and --write")


if __name__ == "__main__":
    sys.exit(main())
