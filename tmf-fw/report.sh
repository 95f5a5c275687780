#!/usr/bin/env bash
# Build every firmware image (model × precision × flash slice), run each under qemu with
# -icount, decode its defmt log, and write out/firmware/report.json and report.md.
# Exits non-zero if any image fails to build, faults, times out, or any case is not bit-exact.
#
# Needs: the thumbv7em-none-eabihf target, qemu-system-arm, defmt-print, readelf, python3
# (scripts/ci.d/firmware.sh installs the first three). Usage: tmf-fw/report.sh
set -euo pipefail
FW="$(cd "$(dirname "$0")" && pwd)"
ROOT="$(dirname "$FW")"
OUT="$ROOT/out/firmware"
# Each entry: variant name (a VARIANTS entry in build.rs) and how many flash slices its
# cases are split into. An f32 image holds a ~1 MB blob; with all 20 cases × 48 KiB the
# fusion image would leave under 7 KiB of the 2 MiB, so two slices keep headroom
# (tmf-fw/README.md, "flash budget"). An int8 image (~0.3 MB blob + 23 tier-3 cases × 48 KiB)
# fits in one slice.
# The int8 pipelines: one 512×512 sensor frame per image (768 KiB), one image per frame of the
# tier-3 pipeline fixture (build.rs, `Pipeline`).
IMAGES=("fusion-f32 2" "visual-f32 2" "fusion-int8 1" "visual-int8 1" "crop-fusion-int8 1" "crop-visual-int8 1"
        "pipeline-fusion-int8 6" "pipeline-visual-int8 6")
# A slice runs ~10 inferences of ~1.5e8 instructions: seconds under qemu. The timeout only
# catches a hung image (e.g. a fault loop).
QEMU_TIMEOUT=${QEMU_TIMEOUT:-300}

die() { echo "report.sh: $*" >&2; exit 1; }
for tool in qemu-system-arm defmt-print readelf python3 cargo; do
  command -v "$tool" >/dev/null || die "$tool not found (scripts/ci.d/firmware.sh installs the toolchain)"
done

rm -rf "$OUT" && mkdir -p "$OUT/images"

# The pipeline images' sensor frames (pipeline-frames.sh: rendered again by the simulator).
TMF_FW_FRAMES=$("$FW/pipeline-frames.sh" "$OUT/pipeline-frames")
export TMF_FW_FRAMES
cd "$FW"
failed=0
for entry in "${IMAGES[@]}"; do
  read -r variant parts <<<"$entry"
  for ((k = 1; k <= parts; k++)); do
    tag="$variant-$k-of-$parts"
    echo "== $tag: build (release, panic-never)"
    # --locked: the firmware's own Cargo.lock pins every dependency.
    TMF_FW_VARIANT="$variant" TMF_FW_PART="$k/$parts" \
      cargo build --locked --release --features panic-never
    cp target/thumbv7em-none-eabihf/release/tmf-fw "$OUT/images/$tag.elf"
    echo "== $tag: run under qemu"
    set +e
    timeout "$QEMU_TIMEOUT" qemu-system-arm -cpu cortex-m7 -machine mps2-an500 -nographic \
      -semihosting-config enable=on,target=native -icount shift=0 \
      -kernel "$OUT/images/$tag.elf" >"$OUT/images/$tag.defmt" </dev/null
    rc=$?
    set -e
    echo "$rc" >"$OUT/images/$tag.rc"
    defmt-print -e "$OUT/images/$tag.elf" --log-format '{L} {s}' <"$OUT/images/$tag.defmt" \
      | tee "$OUT/images/$tag.log"
    if [ "$rc" -ne 0 ]; then
      echo "report.sh: $tag: qemu exited with $rc (124 = timeout)" >&2
      failed=1
    fi
  done
done

python3 "$FW/report.py" "$OUT" "${IMAGES[@]}" || failed=1
[ "$failed" -eq 0 ] || die "firmware check FAILED (see $OUT/images/*.log)"
echo "report.sh: all images bit-exact; wrote $OUT/report.json and $OUT/report.md"
