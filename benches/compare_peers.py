"""Side-by-side latency of TMF-Net on one thread: the flight crate (f32; int8 when present),
ONNX Runtime f32 and int8 (its own static quantisation of the same ONNX), tract f32 and
PyTorch eager f32, on the same model and the same inputs.

Run through benches/compare_peers.sh, which builds the Rust engines and the Python
environment; see docs/perf/README.md.

Method. Every engine runs batch-1 frames over the golden inputs in order. After a warm-up,
the engines take turns: each round runs every engine for `--iters` frames, and the order of
the engines rotates from round to round, so that slow drifts of the machine (the host may be
loaded) fall on all engines alike rather than on whichever runs last. Latency is the median
of all timed frames. The Rust engines time themselves (no pipe round-trip inside the timed
region); ONNX Runtime and PyTorch are timed around their Python call, which is how they are
used. Before timing, every engine's outputs on all golden inputs are compared with the
crate's, so a row cannot come from a different model.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

# One thread each. These must be set before numpy/torch/onnxruntime load their thread pools.
for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[var] = "1"

import numpy as np  # noqa: E402
import onnxruntime as ort  # noqa: E402
import torch  # noqa: E402
from safetensors.numpy import load_file  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "training"))
from tmf_net import load_safetensors  # noqa: E402

# Agreement bound for f32 engines against the crate: the tier-1 tolerance (1e-5, see
# tmf-host/src/fixtures.rs) is for float64 PyTorch; between two f32 engines with different
# summation orders 1e-4 is still far below any semantic difference (≥ 1e-3).
F32_AGREEMENT = 1e-4


def cpu_model() -> str:
    """`model name` from /proc/cpuinfo, with family/model/stepping, clock, logical CPUs and the
    widest SIMD (a virtual machine may report only a generic name)."""
    text = Path("/proc/cpuinfo").read_text()
    first = text.split("\n\n")[0]
    f = dict((k.strip(), v.strip()) for k, _, v in (line.partition(":") for line in first.splitlines()))
    if "model name" not in f:
        return "unknown (no `model name` in /proc/cpuinfo)"
    flags = set(f.get("flags", "").split())
    simd = next((x for x in ("avx512_vnni", "avx512f", "avx2", "avx", "sse4_2") if x in flags), "none listed")
    cpus = text.count("processor\t:")
    return (f"{f['model name']} (family {f.get('cpu family', '?')} model {f.get('model', '?')} stepping "
            f"{f.get('stepping', '?')}, {float(f.get('cpu MHz', 'nan')):.0f} MHz, {cpus} logical CPUs, {simd})")


def load_cases(path: Path) -> list[dict[str, np.ndarray]]:
    """Golden inputs as batch-1 ONNX feeds (thermal counts as int32, as the graph takes them)."""
    d = load_file(str(path))
    n = d["range_m"].shape[0]
    return [{"visible": d["visible"][i:i + 1].copy(),
             "thermal": d["thermal"][i:i + 1].astype(np.int32),
             "range_m": d["range_m"][i:i + 1].copy(),
             "range_present": d["range_present"][i:i + 1].astype(bool)} for i in range(n)]


def ort_session(path: Path) -> ort.InferenceSession:
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def quantise(onnx_f32: Path, cases: list[dict], out: Path) -> Path:
    """ORT static quantisation of the same ONNX, MinMax-calibrated on the golden inputs.

    Configuration, chosen as the fastest of those tried on this model (docs/perf/README.md):
    MatMul/Gemm only (every weight matmul and both attention matmuls), QOperator format (fused
    QLinearMatMul kernels), uint8 activations with int8 per-output-channel weights (ORT's
    recommended U8S8 for x86-64). Quantising every op, or the QDQ format, leaves this small
    graph dominated by standalone Quantize/DequantizeLinear nodes and was 2-10x slower."""
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.it = iter(cases)

        def get_next(self):
            return next(self.it, None)

    pre = out.with_suffix(".pre.onnx")
    # ORT's recommended pre-processing (shape inference + graph optimisation) before quantising.
    quant_pre_process(str(onnx_f32), str(pre))
    quantize_static(str(pre), str(out), Reader(), quant_format=QuantFormat.QOperator,
                    op_types_to_quantize=["MatMul", "Gemm"], per_channel=True,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8)
    pre.unlink()
    return out


def tract_compatible(onnx_f32: Path, out: Path) -> Path:
    """The same graph with one exact rewrite tract 0.23 needs.

    PyTorch exports `torch.isfinite(r)` for the f32 range as Cast(to=DOUBLE) → IsInf, and
    tract's IsInf takes only f32/f16 (it rejects the graph: "No super type for F64 and
    Bool"). Widening f32 to f64 maps ±inf to ±inf and finite to finite, so testing the f32
    value directly is exact: each Cast-to-DOUBLE of an f32 tensor that feeds only IsInf
    becomes Cast-to-FLOAT. Any other f64 use is left alone (tract then reports it)."""
    import onnx

    m = onnx.load(str(onnx_f32))
    producers = {o: n for n in m.graph.node for o in n.output}
    consumers: dict[str, list] = {}
    for n in m.graph.node:
        for i in n.input:
            consumers.setdefault(i, []).append(n)
    f32_casts = {o for n in m.graph.node if n.op_type == "Cast"
                 for a in n.attribute if a.name == "to" and a.i == onnx.TensorProto.FLOAT for o in n.output}
    rewritten = 0
    for n in m.graph.node:
        to = next((a for a in n.attribute if a.name == "to"), None)
        if (n.op_type == "Cast" and to is not None and to.i == onnx.TensorProto.DOUBLE and n.input[0] in f32_casts
                and producers.get(n.input[0]) is not None
                and all(c.op_type == "IsInf" for c in consumers.get(n.output[0], []))):
            to.i = onnx.TensorProto.FLOAT
            rewritten += 1
    onnx.save(m, str(out))
    print(f"tract: {rewritten} f64 IsInf input(s) rewritten to f32 in {out}", flush=True)
    return out


class PyEngine:
    """An engine run in this process; `step(i)` runs golden case i and returns 11 raw outputs."""

    def __init__(self, name: str, precision: str, step):
        self.name, self.precision, self.step = name, precision, step

    def outputs(self, n: int) -> np.ndarray:
        return np.stack([self.step(i) for i in range(n)])

    def run(self, n: int, cases: int) -> list[int]:
        times = []
        for i in range(n):
            t0 = time.perf_counter_ns()
            self.step(i % cases)
            times.append(time.perf_counter_ns() - t0)
        return times


def ort_engine(name: str, precision: str, path: Path, cases: list[dict]) -> PyEngine:
    sess = ort_session(path)

    def step(i):
        t, q, dq = sess.run(None, cases[i])
        return np.concatenate([t[0], q[0], dq[0]])

    return PyEngine(name, precision, step)


def torch_engine(safetensors: Path, cases: list[dict]) -> PyEngine:
    torch.set_num_threads(1)
    torch.set_num_interop_threads(1)
    model = load_safetensors(str(safetensors)).eval()
    feeds = [tuple(torch.from_numpy(c[k]) for k in ("visible", "thermal", "range_m", "range_present")) for c in cases]

    def step(i):
        with torch.inference_mode():
            t, q, dq, _ = model(*feeds[i])
        return np.concatenate([t[0].numpy(), q[0].numpy(), dq[0].numpy()])

    return PyEngine("pytorch", "f32", step)


# The crate's run-time kernel tiers, lowest first (`tmf_nostd::dispatch::KernelTier::ALL`).
KERNEL_TIERS = ["baseline", "avx2", "avx512", "avx512-vnni", "avx512-vbmi"]


class RustEngines:
    """The tmf-peers process (crate f32/int8 and tract), driven over its line protocol."""

    def __init__(self, binary: Path, args: list[str], kernels: str | None = None):
        env = dict(os.environ, TMF_KERNELS=kernels) if kernels else None
        self.proc = subprocess.Popen([str(binary), *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
        ready = self.proc.stdout.readline().split()
        if not ready or ready[0] != "ready":
            self.proc.wait()
            raise SystemExit(f"tmf-peers failed to start (exit {self.proc.returncode}); see its error above")
        self.names = ready[1:]
        self.kernels = self.ask("kernels")[0]

    def ask(self, command: str) -> list[str]:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            self.proc.wait()
            raise SystemExit(f"tmf-peers died on `{command}` (exit {self.proc.returncode}); see its error above")
        return line.split()

    def engine(self, name: str, build: str = "") -> "RustEngine":
        return RustEngine(self, name, build)

    def close(self):
        self.proc.stdin.close()
        self.proc.wait()


class RustEngine:
    def __init__(self, server: RustEngines, name: str, build: str = ""):
        self.server, self.remote = server, name
        engine, precision = name.split("-")
        self.name = {"crate": "tmf-nostd", "tract": "tract"}[engine] + build
        self.precision = precision

    def outputs(self, n: int) -> np.ndarray:
        return np.array([float(v) for v in self.server.ask(f"outputs {self.remote}")]).reshape(n, 11)

    def run(self, n: int, cases: int) -> list[int]:
        return [int(v) for v in self.server.ask(f"run {self.remote} {n}")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--peers-bin", type=Path, required=True, help="benches/peers/target/release/tmf-peers")
    ap.add_argument("--peers-bin-native", type=Path,
                    help="the same harness built with -C target-cpu=native: adds the crate rows of that build")
    ap.add_argument("--blob-f32", type=Path, required=True)
    ap.add_argument("--blob-int8", type=Path, help="the crate's int8 blob (only when the crate has Int8Model)")
    ap.add_argument("--onnx", type=Path, required=True)
    ap.add_argument("--safetensors", type=Path, required=True)
    ap.add_argument("--inputs", type=Path, required=True, help="tier-1 fixture holding the golden inputs")
    ap.add_argument("--label", default="", help="which model this is, for the report")
    ap.add_argument("--int8-note", default="", help="why there is no crate int8 row, if there is none")
    ap.add_argument("--rounds", type=int, default=30)
    ap.add_argument("--iters", type=int, default=10, help="frames per engine per round")
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--out", type=Path, default=ROOT / "out/peers")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)

    cases = load_cases(a.inputs)
    n = len(cases)
    print(f"model: {a.label}\ninputs: {a.inputs} ({n} golden cases)", flush=True)
    tract_onnx = tract_compatible(a.onnx, a.out / (a.onnx.stem + ".tract.onnx"))
    rust_args = ["--blob-f32", str(a.blob_f32), "--onnx", str(tract_onnx), "--inputs", str(a.inputs)]
    if a.blob_int8:
        rust_args += ["--blob-int8", str(a.blob_int8)]
    # The default build picks its kernels at run time (`tmf_nostd::dispatch`): its main rows
    # run the tier it picks here; one more process per lower tier, forced by TMF_KERNELS, adds
    # that tier's rows (what the default build runs on CPUs with fewer features; `baseline` is
    # what it ran before run-time selection).
    server = RustEngines(a.peers_bin, rust_args)
    int8_onnx = quantise(a.onnx, cases, a.out / (a.onnx.stem + ".ort-int8.onnx"))
    crate = [server.engine(name, f" (default build, {server.kernels} kernels)") for name in server.names if name.startswith("crate-")]
    others = [server.engine(name) for name in server.names if not name.startswith("crate-")]
    lower = KERNEL_TIERS[:KERNEL_TIERS.index(server.kernels)] if server.kernels in KERNEL_TIERS else []
    forced_servers = [RustEngines(a.peers_bin, rust_args, kernels=tier) for tier in reversed(lower)]
    for forced in forced_servers:
        crate += [forced.engine(name, f" (default build, {forced.kernels} kernels forced)")
                  for name in forced.names if name.startswith("crate-")]
    # The crate built for this CPU (AVX-512 here, as ONNX Runtime picks its kernels at run time):
    # the same bits (tier 2 runs in that build too), wider vectors.
    native_server = RustEngines(a.peers_bin_native, rust_args) if a.peers_bin_native else None
    if native_server:
        crate += [native_server.engine(name, " (target-cpu=native)") for name in native_server.names
                  if name.startswith("crate-")]
    # Report order: the crate (reference of the output check), ONNX Runtime, tract, PyTorch.
    engines = [*crate, ort_engine("onnxruntime", "f32", a.onnx, cases),
               ort_engine("onnxruntime", "int8", int8_onnx, cases), *others, torch_engine(a.safetensors, cases)]

    # Same model: every engine's raw outputs on every golden case, against the crate's f32.
    ref = engines[0].outputs(n)
    agreement = {}
    for e in engines[1:]:
        err = float(np.nanmax(np.abs(e.outputs(n) - ref)))
        agreement[f"{e.name} {e.precision}"] = err
        if e.precision == "f32" and not err <= F32_AGREEMENT:
            raise SystemExit(f"{e.name} f32 differs from the crate by {err:.3g} > {F32_AGREEMENT}: not the same model")
    print("max |outputs − crate f32| over the golden cases: "
          + ", ".join(f"{k} {v:.2g}" for k, v in agreement.items()), flush=True)

    load_before = os.getloadavg()
    for e in engines:
        e.run(a.warmup, n)
    times: dict[int, list[int]] = {i: [] for i in range(len(engines))}
    for r in range(a.rounds):
        order = list(range(len(engines)))
        order = order[r % len(order):] + order[:r % len(order)]
        for i in order:
            times[i] += engines[i].run(a.iters, n)
    load_after = os.getloadavg()
    server.close()
    for forced in forced_servers:
        forced.close()
    if native_server:
        native_server.close()

    med = {i: float(np.median(t)) / 1e6 for i, t in times.items()}
    ort_ix = next(i for i, e in enumerate(engines) if (e.name, e.precision) == ("onnxruntime", "f32"))
    rows = []
    for i, e in enumerate(engines):
        t = np.array(times[i]) / 1e6
        rows.append({"engine": e.name, "precision": e.precision, "median_ms": round(med[i], 4),
                     "ratio_to_ort_f32": round(med[i] / med[ort_ix], 3),
                     "p10_ms": round(float(np.percentile(t, 10)), 4), "p90_ms": round(float(np.percentile(t, 90)), 4),
                     "frames": len(t)})
    cpu = cpu_model()
    print(f"\nCPU: {cpu}; one thread per engine; {a.rounds} interleaved rounds × {a.iters} frames; "
          f"load average {load_before[0]:.1f} before, {load_after[0]:.1f} after")
    print(f"\n| engine | precision | median ms | p10 ms | p90 ms | ratio to ORT f32 |\n|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['engine']} | {r['precision']} | {r['median_ms']:.3f} | {r['p10_ms']:.3f} | {r['p90_ms']:.3f} | "
              f"{r['ratio_to_ort_f32']:.2f} |")
    if a.int8_note:
        print(f"\ntmf-nostd int8: {a.int8_note}")

    keys = ("engine", "precision", "median_ms", "ratio_to_ort_f32")
    (a.out / "peers.json").write_text(json.dumps({"cpu": cpu, "results": [{k: r[k] for k in keys} for r in rows]},
                                                 indent=2) + "\n")
    detail = {"cpu": cpu, "model": a.label, "blob_f32": str(a.blob_f32), "blob_int8": str(a.blob_int8 or ""),
              "onnx": str(a.onnx), "ort_int8_onnx": str(int8_onnx), "tract_onnx": str(tract_onnx), "safetensors": str(a.safetensors),
              "inputs": str(a.inputs), "cases": n, "rounds": a.rounds, "iters": a.iters, "warmup": a.warmup,
              "loadavg_before": load_before, "loadavg_after": load_after, "int8_note": a.int8_note,
              "versions": {"onnxruntime": ort.__version__, "torch": torch.__version__, "numpy": np.__version__},
              "max_abs_output_diff_vs_crate_f32": agreement, "results": rows}
    (a.out / "peers-detail.json").write_text(json.dumps(detail, indent=2) + "\n")
    print(f"\nwrote {a.out / 'peers.json'} and {a.out / 'peers-detail.json'}")


if __name__ == "__main__":
    main()
