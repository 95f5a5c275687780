#!/usr/bin/env bash
# Firmware suite: the flight crate on a Cortex-M7 under qemu mps2-an500.
#   1. installs what it needs, idempotently: the thumbv7em-none-eabihf target, qemu-system-arm
#      (Debian), defmt-print (crates.io, pinned), readelf (binutils);
#   2. checks that the panic-never mechanism bites: an image with one deliberately reachable
#      panic (feature panic-probe) must FAIL to link with panic-never's error;
#   3. runs tmf-fw/report.sh: builds every image in release with panic-never (so the
#      panic-free flight build must link), runs each under qemu -icount, and fails unless every
#      golden case is bit-exact; writes out/firmware/report.{json,md}.
# Takes ~1 minute with the tools present; installing defmt-print adds a few minutes once.
set -euo pipefail
cd "$(dirname "$0")/../.."

rustup target list --installed | grep -qx thumbv7em-none-eabihf || rustup target add thumbv7em-none-eabihf
need_apt=()
command -v qemu-system-arm >/dev/null || need_apt+=(qemu-system-arm)
command -v readelf >/dev/null || need_apt+=(binutils)
if [ "${#need_apt[@]}" -gt 0 ]; then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need_apt[@]}"
fi
# defmt-print decodes the firmware's defmt frames with the ELF; 1.2 reads defmt wire format 4.
if ! defmt-print --version 2>/dev/null | grep -q '^defmt-print 1\.2\.'; then
  cargo install --locked defmt-print --version 1.2.0
fi
qemu-system-arm --version | head -1

# Any failure before the images run ends the suite with a failed line too.
trap 'rc=$?; [ "$rc" -eq 0 ] || [ -n "${line:-}" ] || echo "firmware: 0 passed, 1 failed"' EXIT

echo "-- panic-never probe: a reachable panic must be a link error"
probe_log=$(mktemp)
if (cd tmf-fw && cargo build --locked --release --features panic-never,panic-probe) >"$probe_log" 2>&1; then
  echo "firmware.sh: the panic-probe image linked: panic-never does not catch panics" >&2
  exit 1
fi
if ! grep -q 'error(panic-never)' "$probe_log"; then
  cat "$probe_log" >&2
  echo "firmware.sh: the panic-probe build failed for another reason than panic-never" >&2
  exit 1
fi
rm -f "$probe_log"
echo "ok: panic-probe fails to link with panic-never's error"

echo "-- clippy (firmware, every engine: the variant picks the cfg(tmf_precision, tmf_network) module)"
TMF_FW_FRAMES=$(tmf-fw/pipeline-frames.sh out/firmware-clippy-frames)
export TMF_FW_FRAMES
for v in fusion-f32 fusion-int8 crop-fusion-int8 "pipeline-fusion-int8 1/6"; do
  read -r variant part <<<"$v"
  (cd tmf-fw && TMF_FW_VARIANT=$variant TMF_FW_PART=${part:-1/1} cargo clippy --locked --release --features panic-never -- -D warnings)
done
rm -rf out/firmware-clippy-frames

echo "-- firmware images under qemu (f32 and int8, every slice)"
# The suite's last line is report.py's `firmware: N passed, M failed`, over the golden cases of
# every image (f32: 2 slices per model, tier 2; int8: 1 image per model, tier 3). If report.sh
# stops before report.py (a build or tool failure), an explicit failed line is printed instead.
report_log=$(mktemp)
set +e
bash tmf-fw/report.sh 2>&1 | tee "$report_log"
rc=${PIPESTATUS[0]}
set -e
line=$(grep -E '^firmware: [0-9]+ passed, [0-9]+ failed$' "$report_log" | tail -1 || true)
rm -f "$report_log"
if [ -z "$line" ]; then
  echo "firmware.sh: report.sh exited with $rc before the report" >&2
  line="firmware: 0 passed, 1 failed"
elif [ "$rc" -ne 0 ] && [[ "$line" == *", 0 failed" ]]; then
  # Every case matched but something else failed (stack overflow, no calibration, ...).
  echo "firmware.sh: report.sh exited with $rc (see above)" >&2
  line="${line%, 0 failed}, 1 failed"
fi
echo "$line"
[ "$rc" -eq 0 ]
