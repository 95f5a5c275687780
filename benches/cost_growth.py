"""Cost growth of TMF-Net with the token count: latency and multiply-
accumulates for image sizes 64, 96, 128, 192 at P = 16, fusion model.

The flight crate is compiled for 128 × 128 only (sizes are compile-time, docs/architecture.md), so the
growth is measured with the engines that take any size: PyTorch eager and ONNX Runtime f32,
one thread each, on the PyTorch reference (training/tmf_net.py) built per size with random
weights (latency does not depend on the weight values) and exported to ONNX per size.
Engines and sizes are interleaved in rounds, as in compare_peers.py.

MACs: `macs(n)` generalises `tmf_nostd::ModalitySet::macs` to `n` tokens (the crate computes
only the CLS query in the last layer); `macs_full(n)` is what PyTorch and ONNX Runtime
compute (every query in every layer), the count their latency should be compared with.

    python benches/cost_growth.py [--rounds N] [--iters N]    (run via benches/cost_growth.sh)

Writes docs/perf/cost-growth.{md,png} and out/perf/cost-growth.json.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[var] = "1"

import numpy as np  # noqa: E402
import onnxruntime as ort  # noqa: E402
import torch  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "training"))
sys.path.insert(0, str(ROOT / "benches"))
from compare_peers import cpu_model, ort_session  # noqa: E402
from export_onnx import Wrapped  # noqa: E402
from tmf_net import Config, TMFNet  # noqa: E402

SIZES = (64, 96, 128, 192)
CFG = Config()
HEAD_OUTPUTS = 3 + 4 + 4


def tokens(image: int) -> int:
    """Fusion sequence length: [CLS, T_v, T_t, T_r]."""
    return 1 + 2 * (image // CFG.patch) ** 2 + 1


def _macs(n: int, last_layer_queries: int) -> int:
    d, p = CFG.dim, (n - 2) // 2
    tokenise = 2 * p * CFG.patch ** 2 * d
    rng = 2 * CFG.fourier * CFG.range_hidden + CFG.range_hidden * d
    kv = n * 2 * d * d
    per_query = d * d + 2 * n * d + d * d + 2 * d * CFG.mlp_hidden
    encoder = CFG.layers * kv + ((CFG.layers - 1) * n + last_layer_queries) * per_query
    heads = 3 * d * CFG.head_hidden + CFG.head_hidden * HEAD_OUTPUTS
    return tokenise + rng + encoder + heads


def macs(n: int) -> int:
    """As the crate computes (only CLS queries the last layer): `ModalitySet::macs` at n tokens."""
    return _macs(n, 1)


def macs_full(n: int) -> int:
    """As PyTorch and ONNX Runtime compute: every query in every layer."""
    return _macs(n, n)


# `ModalitySet::Fusion.macs()` of the compiled 128 configuration (tmf-nostd/src/config.rs);
# guards the Python generalisation against drifting from the crate's formula.
assert macs(130) == 28_897_728, macs(130)


def build(image: int, out: Path):
    """Random-weight reference model at `image`, its ONNX export, and one batch-1 input."""
    # nn.Linear initialises from the global generator, the embeddings from `generator`.
    torch.manual_seed(image)
    model = TMFNet(Config(image=image), "fusion", generator=torch.Generator().manual_seed(image)).eval()
    rng = np.random.default_rng(image)
    feed = {"visible": rng.integers(0, 256, (1, image, image), dtype=np.uint8),
            "thermal": rng.integers(0, 16384, (1, image, image)).astype(np.int32),
            "range_m": np.array([9.5], dtype=np.float32), "range_present": np.array([True])}
    path = out / f"fusion-{image}.onnx"
    ex = tuple(torch.from_numpy(feed[k]) for k in ("visible", "thermal", "range_m", "range_present"))
    torch.onnx.export(Wrapped(model), ex, str(path), opset_version=17, dynamo=False,
                      input_names=["visible", "thermal", "range_m", "range_present"],
                      output_names=["translation", "rotation", "pointing"])
    sess = ort_session(path)
    with torch.no_grad():
        ref = Wrapped(model)(*ex)
    err = max(float(np.abs(o - r.numpy()).max()) for o, r in zip(sess.run(None, feed), ref))
    if err > 1e-4:
        raise SystemExit(f"size {image}: ONNX Runtime differs from PyTorch by {err:.3g}")
    return model, sess, feed, ex


def main() -> None:
    ap = argparse.ArgumentParser(description="latency and MACs vs token count")
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--iters", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=10)
    a = ap.parse_args()
    torch.set_num_threads(1)
    torch.set_num_interop_threads(1)
    out = ROOT / "out/perf"
    out.mkdir(parents=True, exist_ok=True)
    docs = ROOT / "docs/perf"
    docs.mkdir(parents=True, exist_ok=True)

    runners = {}
    for s in SIZES:
        model, sess, feed, ex = build(s, out)
        wrapped = Wrapped(model)

        def torch_step(w=wrapped, ex=ex):
            with torch.inference_mode():
                w(*ex)

        runners[("pytorch", s)] = torch_step
        runners[("onnxruntime", s)] = lambda sess=sess, feed=feed: sess.run(None, feed)
    keys = list(runners)
    for k in keys:
        for _ in range(a.warmup):
            runners[k]()
    times = {k: [] for k in keys}
    load_before = os.getloadavg()
    for r in range(a.rounds):
        for k in keys[r % len(keys):] + keys[:r % len(keys)]:
            for _ in range(a.iters):
                t0 = time.perf_counter_ns()
                runners[k]()
                times[k].append(time.perf_counter_ns() - t0)
    load_after = os.getloadavg()
    med = {k: float(np.median(v)) / 1e6 for k, v in times.items()}

    rows = []
    for s in SIZES:
        n = tokens(s)
        rows.append({"image": s, "tokens": n, "macs_crate": macs(n), "macs_full": macs_full(n),
                     "pytorch_ms": med[("pytorch", s)], "onnxruntime_ms": med[("onnxruntime", s)]})
    base = next(r for r in rows if r["image"] == 128)
    for r in rows:
        r["macs_full_rel"] = r["macs_full"] / base["macs_full"]
        r["pytorch_rel"] = r["pytorch_ms"] / base["pytorch_ms"]
        r["onnxruntime_rel"] = r["onnxruntime_ms"] / base["onnxruntime_ms"]
        r["onnxruntime_ns_per_mac"] = r["onnxruntime_ms"] * 1e6 / r["macs_full"]
        r["pytorch_ns_per_mac"] = r["pytorch_ms"] * 1e6 / r["macs_full"]
    # Log-log slope between the smallest and largest size: the growth exponent in tokens.
    lo, hi = rows[0], rows[-1]
    slope = {k: float(np.log(hi[k] / lo[k]) / np.log(hi["tokens"] / lo["tokens"]))
             for k in ("macs_full", "macs_crate", "pytorch_ms", "onnxruntime_ms")}
    # Does latency follow the MAC count? Least-squares fit latency = a + b · MACs(full): a is
    # the per-frame cost that does not scale with work (dispatch, allocation, Python call), b
    # the cost per MAC; the residuals say how well the straight line holds.
    fit = {}
    for k in ("pytorch_ms", "onnxruntime_ms"):
        x = np.array([r["macs_full"] / 1e6 for r in rows])
        y = np.array([r[k] for r in rows])
        b, a0 = np.polyfit(x, y, 1)
        fit[k] = {"fixed_ms": float(a0), "ps_per_mac": float(b * 1e3),
                  "max_rel_residual": float(np.max(np.abs(a0 + b * x - y) / y))}
    cpu = cpu_model()
    meta = {"cpu": cpu, "rounds": a.rounds, "iters": a.iters, "loadavg_before": load_before,
            "loadavg_after": load_after, "slope_vs_tokens": slope, "fit_latency_vs_macs_full": fit, "rows": rows,
            "versions": {"onnxruntime": ort.__version__, "torch": torch.__version__}}
    (out / "cost-growth.json").write_text(json.dumps(meta, indent=2) + "\n")

    md = [f"# Cost growth with the token count (fusion, P = 16)\n",
          f"Written by `benches/cost_growth.sh`. CPU: {cpu}; one thread per engine; "
          f"{a.rounds} interleaved rounds × {a.iters} frames per engine and size; load average "
          f"{load_before[0]:.1f} before, {load_after[0]:.1f} after (shared, loaded machine). Random weights, "
          f"batch 1. MACs (crate) = `ModalitySet::macs` generalised to N tokens (CLS-only last layer); "
          f"MACs (full) = every query in every layer, as PyTorch and ONNX Runtime compute.\n",
          "| image | tokens N | MACs (crate) | MACs (full) | full MACs ÷ 128's | PyTorch ms | ÷ 128's | ORT ms | ÷ 128's | ORT ns/MAC |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['image']} | {r['tokens']} | {r['macs_crate'] / 1e6:.2f} M | {r['macs_full'] / 1e6:.2f} M | "
                  f"{r['macs_full_rel']:.2f} | {r['pytorch_ms']:.3f} | {r['pytorch_rel']:.2f} | "
                  f"{r['onnxruntime_ms']:.3f} | {r['onnxruntime_rel']:.2f} | {r['onnxruntime_ns_per_mac']:.3f} |")
    md.append(f"\nGrowth exponent in N (log-log slope, N = {lo['tokens']} → {hi['tokens']}): "
              f"full MACs {slope['macs_full']:.2f}, crate MACs {slope['macs_crate']:.2f}, "
              f"PyTorch {slope['pytorch_ms']:.2f}, ONNX Runtime {slope['onnxruntime_ms']:.2f}.\n")
    for k, name in (("onnxruntime_ms", "ONNX Runtime"), ("pytorch_ms", "PyTorch")):
        f = fit[k]
        md.append(f"Fit {name}: latency ≈ {f['fixed_ms']:.3f} ms + {f['ps_per_mac']:.1f} ps × MACs(full); "
                  f"largest residual {100 * f['max_rel_residual']:.1f} % of the measured latency.\n")
    (docs / "cost-growth.md").write_text("\n".join(md))

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["tokens"] for r in rows]
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    ax.plot(n, [r["pytorch_ms"] for r in rows], "o-", label="PyTorch eager f32 (ms)")
    ax.plot(n, [r["onnxruntime_ms"] for r in rows], "s-", label="ONNX Runtime f32 (ms)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("tokens N (image 64, 96, 128, 192 at P = 16)")
    ax.set_ylabel("latency, median ms (1 thread)")
    ax.set_xticks(n, [f"{t}\n({s}²)" for t, s in zip(n, SIZES)])
    ax.minorticks_off()
    ax2 = ax.twinx()
    ax2.set_yscale("log")
    ax2.plot(n, [r["macs_full"] / 1e6 for r in rows], "k--", label="MACs, full (M)")
    ax2.plot(n, [r["macs_crate"] / 1e6 for r in rows], "k:", label="MACs, crate (M)")
    ax2.set_ylabel("multiply-accumulates (M)")
    # Same decades on both axes, with full MACs anchored on ONNX Runtime at 128: a latency
    # line parallel to the MAC line means latency ∝ MACs.
    k = base["macs_full"] / 1e6 / base["onnxruntime_ms"]
    ys = [v for r in rows for v in (r["pytorch_ms"], r["onnxruntime_ms"], r["macs_full"] / 1e6 / k,
                                    r["macs_crate"] / 1e6 / k)]
    y0, y1 = min(ys) * 0.8, max(ys) * 1.25
    ax.set_ylim(y0, y1)
    ax2.set_ylim(y0 * k, y1 * k)
    from matplotlib.ticker import LogLocator, NullLocator, ScalarFormatter
    for axis in (ax.yaxis, ax2.yaxis):
        axis.set_major_locator(LogLocator(subs=(1, 2, 5)))
        axis.set_major_formatter(ScalarFormatter())
        axis.set_minor_locator(NullLocator())
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="upper left", fontsize=8)
    ax.set_title("TMF-Net fusion: latency and MACs vs token count", fontsize=10)
    fig.tight_layout()
    fig.savefig(docs / "cost-growth.png")
    print("\n".join(md))
    print(f"wrote {docs / 'cost-growth.md'}, {docs / 'cost-growth.png'}, {out / 'cost-growth.json'}")


if __name__ == "__main__":
    main()
