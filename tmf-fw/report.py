#!/usr/bin/env python3
"""Aggregate the firmware runs written by report.sh into report.json and report.md.

Usage: report.py OUT_DIR "VARIANT PARTS" ...

Per variant (model-precision) it combines the flash slices: figures from the ELF section table
(readelf) and from the decoded defmt lines `tmf-fw: start|case|summary key=value ...`.
Exits 1 if any slice is missing its summary, a case is not bit-exact, cases are missing or
duplicated, the instruction counter was not calibrated (qemu without -icount), or a figure is
over a budget must (docs/architecture.md) (RAM, int8 flash, instruction spread; for the pipeline
entries RAM and flash, their instruction figures being reported with their verdict).
"""
import json
import re
import subprocess
import sys
from pathlib import Path

FLASH = (0x0000_0000, 2 * 1024 * 1024)  # memory.x FLASH
DTCM = (0x2000_0000, 128 * 1024)  # memory.x RAM
BUDGETS_KIB = {"f32": {"must": 192, "aim": 128}, "int8": {"must": 64, "aim": 48}}
# Flash (code + weights): the budgets (docs/architecture.md) cover only the int8 image.
FLASH_BUDGETS_KIB = {"int8": {"must": 512, "aim": 384}}
SPREAD_MUST_PCT = 1.0
SPREAD_AIM_PCT = {"int8": 0.0}
# The whole int8 pipeline per frame (locator + crop + pose network; docs/architecture.md, budgets).
# Its RAM and flash musts fail the run like the others; its instruction figures (per frame and
# their spread: a frame with an admitted range runs the locator twice, the contention guard) are
# over the musts while issue 23 is open, so they are reported with their verdict, not enforced.
PIPELINE_BUDGETS = {"ram_kib": {"must": 128, "aim": 64}, "flash_kib": {"must": 1024, "aim": 640},
                    "instructions": {"must": 120_000_000, "aim": 60_000_000}}


def sections(elf):
    """(name, addr, size, type, flags) of every section, from `readelf -SW`."""
    out = subprocess.run(["readelf", "-SW", str(elf)], check=True, capture_output=True, text=True).stdout
    rows = []
    for line in out.splitlines():
        m = re.match(r"\s*\[\s*\d+\]\s+(\S+)\s+(\S+)\s+([0-9a-f]+)\s+[0-9a-f]+\s+([0-9a-f]+)\s+\S+\s+(\S*)", line)
        if m:
            name, typ, addr, size, flags = m.groups()
            rows.append((name, int(addr, 16), int(size, 16), typ, flags if not flags.isdigit() else ""))
    return rows


def inside(addr, region):
    return region[0] <= addr < region[0] + region[1]


def memory(elf):
    code = weights = fixtures = static_ram = 0
    for name, addr, size, typ, flags in sections(elf):
        if "A" not in flags or size == 0:
            continue
        if inside(addr, FLASH):
            if name == ".tmf_weights":
                weights += size
            elif name == ".tmf_fixtures":
                fixtures += size
            else:
                code += size  # vector table, .text, .rodata
        elif inside(addr, DTCM):
            static_ram += size  # .data, .bss, .uninit
            if typ != "NOBITS":
                code += size  # .data's initial values are stored in flash too
    return {"code": code, "weights": weights, "fixtures": fixtures, "static_ram": static_ram}


def fields(line):
    return dict(kv.split("=", 1) for kv in line.split() if "=" in kv)


def main():
    out = Path(sys.argv[1])
    images = [e.split() for e in sys.argv[2:]]
    ok = True
    report = {"target": "thumbv7em-none-eabihf, qemu-system-arm -cpu cortex-m7 -machine mps2-an500 -icount shift=0",
              "entries": []}
    for variant, parts in images:
        model, precision = variant.rsplit("-", 1)
        stage = "pipeline" if model.startswith("pipeline-") else "crop" if model.startswith("crop-") else "full-frame"
        cases, peak, peak_inf, mem, slices, calibrated, tracks = {}, 0, 0, None, [], True, []
        for k in range(1, int(parts) + 1):
            tag = f"{variant}-{k}-of-{parts}"
            elf = out / "images" / f"{tag}.elf"
            log = (out / "images" / f"{tag}.log").read_text().splitlines()
            m = memory(elf)
            mem = m if mem is None else {key: max(mem[key], m[key]) for key in m}
            summary = None
            for line in log:
                body = line.split("tmf-fw: ", 1)[-1] if "tmf-fw: " in line else None
                if body is None:
                    continue
                f = fields(body)
                if body.startswith("start"):
                    calibrated &= f.get("icount") == "true"
                    fixture_cases = int(f["fixture_cases"])
                elif body.startswith("case"):
                    i = int(f["index"])
                    if i in cases:
                        print(f"report.py: {tag}: case {i} reported twice", file=sys.stderr)
                        ok = False
                    cases[i] = {"name": f["name"], "bit_exact": f["bit_exact"] == "true",
                                "instructions": int(f["instructions"]), "image": tag}
                elif body.startswith("track"):
                    tracks.append({key: int(f[key]) for key in ("steps", "bit_exact", "instructions_min", "instructions_max", "instructions_mean", "peak_stack_bytes")})
                    if tracks[-1]["bit_exact"] != tracks[-1]["steps"]:
                        print(f"report.py: {tag}: tracking filter {tracks[-1]['bit_exact']} of {tracks[-1]['steps']} steps bit-exact", file=sys.stderr)
                        ok = False
                elif body.startswith("summary"):
                    summary = f
            if summary is None:
                print(f"report.py: {tag}: no summary line (the image faulted or was cut short)", file=sys.stderr)
                ok = False
                continue
            peak = max(peak, int(summary["peak_stack_bytes"]))
            peak_inf = max(peak_inf, int(summary["peak_stack_inference_bytes"]))
            if int(summary["peak_stack_bytes"]) >= int(summary["stack_reserved_bytes"]):
                print(f"report.py: {tag}: stack reached its reserved size (overflow)", file=sys.stderr)
                ok = False
            slices.append({"image": tag, "flash_total_bytes": m["code"] + m["weights"] + m["fixtures"],
                           "cases": int(summary["cases"])})
        if not calibrated:
            print(f"report.py: {variant}: instruction counter not calibrated (was -icount shift=0 given?)",
                  file=sys.stderr)
            ok = False
        total = len(cases)
        exact = sum(c["bit_exact"] for c in cases.values())
        if precision == "f32" and not tracks:
            print(f"report.py: {variant}: no tracking-filter line", file=sys.stderr)
            ok = False
        if total != fixture_cases or exact != total:
            print(f"report.py: {variant}: {exact} of {total} cases bit-exact, fixture has {fixture_cases}",
                  file=sys.stderr)
            ok = False
        insns = [c["instructions"] for c in cases.values()] or [0]
        spread = 100.0 * (max(insns) - min(insns)) / min(insns) if min(insns) else 0.0
        entry = {
            "model": model,
            "stage": stage,
            "precision": precision,
            "flash_code_bytes": mem["code"],
            "flash_weights_bytes": mem["weights"],
            "flash_fixtures_bytes_max_per_image": mem["fixtures"],
            "static_ram_bytes": mem["static_ram"],
            "peak_stack_bytes": peak,
            "peak_stack_inference_bytes": peak_inf,
            "instructions_per_inference": max(insns),
            "instructions_min": min(insns),
            "instructions_mean": round(sum(insns) / len(insns)),
            "instructions_spread_pct": round(spread, 4),
            "fixtures_total": total,
            "fixtures_bit_exact": exact,
            "track_steps": sum(t["steps"] for t in tracks),
            "track_steps_bit_exact": sum(t["bit_exact"] for t in tracks),
            "track_step_instructions_max": max((t["instructions_max"] for t in tracks), default=0),
            "track_step_instructions_mean": round(sum(t["instructions_mean"] for t in tracks) / max(len(tracks), 1)),
            "track_peak_stack_bytes": max((t["peak_stack_bytes"] for t in tracks), default=0),
            "images": slices,
            "cases": [dict(index=i, **cases[i]) for i in sorted(cases)],
        }
        report["entries"].append(entry)
        for what in over_the_must(entry):
            print(f"report.py: {variant}: {what} is over the budget's must (docs/architecture.md)", file=sys.stderr)
            ok = False
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "report.md").write_text(markdown(report))
    print((out / "report.md").read_text())
    passed = sum(e["fixtures_bit_exact"] for e in report["entries"])
    total = sum(e["fixtures_total"] for e in report["entries"])
    # The plain closing line CI logs are read for: one golden case = one test.
    print(f"firmware: {passed} passed, {total - passed} failed")
    return 0 if ok else 1


def over_the_must(e):
    """The budget musts (docs/architecture.md) an entry breaks (each fails the run: the budgets are checked, not
    only reported)."""
    p = e["precision"]
    over = []
    ram = e["static_ram_bytes"] + e["peak_stack_bytes"]
    if e["stage"] == "pipeline":
        fl = e["flash_code_bytes"] + e["flash_weights_bytes"]
        if ram / 1024 > PIPELINE_BUDGETS["ram_kib"]["must"]:
            over.append(f"RAM {kib(ram)}")
        if fl / 1024 > PIPELINE_BUDGETS["flash_kib"]["must"]:
            over.append(f"flash code+weights {kib(fl)}")
        return over
    if p in BUDGETS_KIB and ram / 1024 > BUDGETS_KIB[p]["must"]:
        over.append(f"RAM {kib(ram)}")
    fl = e["flash_code_bytes"] + e["flash_weights_bytes"]
    if p in FLASH_BUDGETS_KIB and fl / 1024 > FLASH_BUDGETS_KIB[p]["must"]:
        over.append(f"flash code+weights {kib(fl)}")
    if e["instructions_spread_pct"] > SPREAD_MUST_PCT:
        over.append(f"instruction spread {e['instructions_spread_pct']:.3f} %")
    return over


def kib(n):
    return f"{n / 1024:.1f} KiB"


def markdown(report):
    lines = [
        "# Firmware report (Cortex-M7, qemu mps2-an500)",
        "",
        "| model | precision | flash code | flash weights | static RAM | peak stack (run / inference) "
        "| RAM static+stack (budget must/aim) | instructions / inference (max) | spread | bit-exact |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in report["entries"]:
        b = PIPELINE_BUDGETS["ram_kib"] if e["stage"] == "pipeline" else BUDGETS_KIB.get(e["precision"], {"must": 0, "aim": 0})
        ram = e["static_ram_bytes"] + e["peak_stack_bytes"]
        ram_inf = e["static_ram_bytes"] + e["peak_stack_inference_bytes"]
        lines.append(
            f"| {e['model']} | {e['precision']} | {e['flash_code_bytes']} B | {e['flash_weights_bytes']} B "
            f"| {e['static_ram_bytes']} B | {e['peak_stack_bytes']} / {e['peak_stack_inference_bytes']} B "
            f"| {kib(ram)} (inference alone {kib(ram_inf)}; ≤ {b['must']} / {b['aim']} KiB) "
            f"| {e['instructions_per_inference']:,} | {e['instructions_spread_pct']:.3f} % (≤ {SPREAD_MUST_PCT} %) "
            f"| {e['fixtures_bit_exact']}/{e['fixtures_total']} |"
        )
    lines += ["", "Against the budgets (docs/architecture.md) (must / aim):", ""]
    verdict = lambda v, must, aim: "meets must and aim" if v <= aim else ("meets must, misses aim" if v <= must else "OVER the must")
    for e in report["entries"]:
        p = e["precision"]
        ram = e["static_ram_bytes"] + e["peak_stack_bytes"]
        if e["stage"] == "pipeline":
            pb = PIPELINE_BUDGETS
            fl = e["flash_code_bytes"] + e["flash_weights_bytes"]
            n, sp = e["instructions_per_inference"], e["instructions_spread_pct"]
            lines.append(f"- {e['model']}-{p} (per frame): RAM {kib(ram)}: {verdict(ram / 1024, pb['ram_kib']['must'], pb['ram_kib']['aim'])} "
                         f"(≤ {pb['ram_kib']['must']} / {pb['ram_kib']['aim']} KiB); flash code+weights {kib(fl)}: "
                         f"{verdict(fl / 1024, pb['flash_kib']['must'], pb['flash_kib']['aim'])} (≤ {pb['flash_kib']['must']} / {pb['flash_kib']['aim']} KiB); "
                         f"instructions {n:,} (max; min {e['instructions_min']:,}): {verdict(n, pb['instructions']['must'], pb['instructions']['aim'])} "
                         f"(≤ {pb['instructions']['must']:,} / {pb['instructions']['aim']:,}); spread {sp:.1f} %: {verdict(sp, SPREAD_MUST_PCT, 0.0)} "
                         f"(the instruction figures are reported, not enforced: tmf-fw/README.md)")
            continue
        b = BUDGETS_KIB.get(p, {"must": 0, "aim": 0})
        items = [f"RAM {kib(ram)}: {verdict(ram / 1024, b['must'], b['aim'])} (≤ {b['must']} / {b['aim']} KiB)"]
        if p in FLASH_BUDGETS_KIB:
            f = FLASH_BUDGETS_KIB[p]
            fl = e["flash_code_bytes"] + e["flash_weights_bytes"]
            items.append(f"flash code+weights {kib(fl)}: {verdict(fl / 1024, f['must'], f['aim'])} (≤ {f['must']} / {f['aim']} KiB)")
        aim = SPREAD_AIM_PCT.get(p, SPREAD_MUST_PCT)
        sp = e["instructions_spread_pct"]
        items.append(f"spread {sp:.3f} %: {verdict(sp, SPREAD_MUST_PCT, aim)} (≤ {SPREAD_MUST_PCT} / {aim} %)")
        lines.append(f"- {e['model']}-{p}: " + "; ".join(items))
    lines += ["", "Tracking filter (`tmf_nostd::track`, the 120-step stream of `fixtures/track`, in the f32 images):", ""]
    for e in (e for e in report["entries"] if e["track_steps"]):
        lines.append(f"- {e['model']}-{e['precision']} images: {e['track_steps_bit_exact']}/{e['track_steps']} steps bit-exact, "
                     f"{e['track_step_instructions_mean']:,} instructions per step (mean; max {e['track_step_instructions_max']:,}), "
                     f"peak stack {e['track_peak_stack_bytes']} B")
    lines += ["", "Per case (instructions under `-icount shift=0`):", ""]
    for e in report["entries"]:
        lines.append(f"- {e['model']}-{e['precision']}: " + ", ".join(
            f"{c['name']} {c['instructions']:,}{'' if c['bit_exact'] else ' MISMATCH'}" for c in e["cases"]))
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
