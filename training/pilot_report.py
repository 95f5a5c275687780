"""Summarise the crop pilot's runs (`pilot_crops.py`): one table, one figure.

    python training/pilot_report.py --runs runs --out training/pilot

Copies each run's `log.csv` and `args.json` to `OUT/RUN/`, writes `OUT/summary.json` (per run: the last
validation row, and the row at the CPU minute every run reached) and `OUT/curves.png` (φ modulo the
symmetry, plain φ and the tie-break accuracy against CPU minutes, every run on one set of axes).
"""
from __future__ import annotations

import argparse
import csv
import glob
import json
import os
import shutil

NUMERIC = ("step", "elapsed_s", "phi_mean", "phi_median", "phi_lt10", "sym_mean", "sym_median", "sym_lt10", "tie_acc")


def rows(path):
    out = []
    for r in csv.DictReader(open(path)):
        if r.get("phi_mean"):
            out.append({k: float(r[k]) for k in NUMERIC})
    return out


def at_minute(rs, minute):
    """The last validation row by `minute` CPU minutes (half a minute of slack)."""
    before = [r for r in rs if r["elapsed_s"] <= minute * 60 + 30]  # the final row lands just past the budget
    return before[-1] if before else None


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", default="runs")
    ap.add_argument("--out", default="training/pilot")
    a = ap.parse_args()
    logs = sorted(glob.glob(os.path.join(a.runs, "pilot-*", "log.csv")))
    runs = {os.path.basename(os.path.dirname(p))[len("pilot-"):]: rows(p) for p in logs}
    runs = {k: v for k, v in runs.items() if v}
    if not runs:
        raise SystemExit(f"no pilot logs under {a.runs}")
    os.makedirs(a.out, exist_ok=True)
    for name in runs:
        dst = os.path.join(a.out, name)
        os.makedirs(dst, exist_ok=True)
        for f in ("log.csv", "args.json"):
            src = os.path.join(a.runs, f"pilot-{name}", f)
            if os.path.exists(src):
                shutil.copy(src, dst)
    common = min(v[-1]["elapsed_s"] for v in runs.values()) / 60
    marks = (10, 20, 30, 45, 90, 160)
    summary = {"common_cpu_minutes": round(common, 2),
               "runs": {k: {"last": v[-1], "at_common": at_minute(v, common),
                            "at_minutes": {str(m): at_minute(v, m) for m in marks if v[-1]["elapsed_s"] >= m * 60 - 30}}
                        for k, v in runs.items()}}
    json.dump(summary, open(os.path.join(a.out, "summary.json"), "w"), indent=1)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(15, 4))
    for name, v in runs.items():
        m = [r["elapsed_s"] / 60 for r in v]
        ax[0].plot(m, [r["sym_median"] for r in v], "-", label=name)
        ax[1].plot(m, [r["phi_median"] for r in v], "-", label=name)
        ax[2].plot(m, [r["tie_acc"] for r in v], "-", label=name)
    ax[0].axhline(93.7, ls=":", c="k", lw=1)
    ax[1].axhline(126.5, ls=":", c="k", lw=1)
    ax[2].axhline(0.25, ls=":", c="k", lw=1)
    for a_, t in zip(ax, ("φ modulo the symmetry, median (°)", "φ after the tie-break, median (°)",
                          "tie-break accuracy")):
        a_.set_title(t); a_.set_xlabel("CPU minutes (one thread)"); a_.grid(alpha=.3)
    ax[0].legend(fontsize=8)
    fig.suptitle("crop pilot: validation (2 000 frames; case A, except fusion: mixed cases and ±20 % jitter, "
                 "its own set; dotted: a random attitude / chance)")
    fig.tight_layout()
    fig.savefig(os.path.join(a.out, "curves.png"), dpi=100)
    print("φ modulo the symmetry, median (°), at CPU minutes " + ", ".join(map(str, marks)))
    for k, v in summary["runs"].items():
        print(f"{k:12s} " + "  ".join(f"{v['at_minutes'][str(m)]['sym_median']:5.1f}" if str(m) in v["at_minutes"] else "    -"
                                     for m in marks))
    for k, v in summary["runs"].items():
        r = v["last"]
        print(f"{k:12s} {r['elapsed_s'] / 60:5.1f} min  step {int(r['step']):6d}  φ {r['phi_mean']:5.1f} / "
              f"{r['phi_median']:5.1f}  mod sym {r['sym_mean']:5.1f} / {r['sym_median']:5.1f}  "
              f"<10° {r['phi_lt10']:.3f} (sym {r['sym_lt10']:.3f})  tie {r['tie_acc']:.3f}")


if __name__ == "__main__":
    main()
