#!/usr/bin/env bash
# Instructions per source function for one golden case of one image:
#   tmf-fw/profile.sh VARIANT [PART] [TOP]      e.g. tmf-fw/profile.sh crop-fusion-int8 12/23
# builds the image holding only that slice of the cases (TMF_FW_PART, default the 12th of 23:
# scene-0 for the int8 images), runs it under qemu with the execution trace, and prints
# profile.py's table (the run's log goes to out/firmware/profile-VARIANT.log). Needs
# llvm-addr2line (Debian: llvm) besides firmware.sh's tools; ~20 s per image.
set -euo pipefail
cd "$(dirname "$0")"
variant=${1:?variant, e.g. crop-fusion-int8}
part=${2:-12/23}
TMF_FW_VARIANT=$variant TMF_FW_PART=$part cargo build --locked --release --features panic-never --quiet
elf=target/thumbv7em-none-eabihf/release/tmf-fw
mkdir -p ../out/firmware
log=../out/firmware/profile-$variant.log
qemu-system-arm -cpu cortex-m7 -machine mps2-an500 -nographic -semihosting-config enable=on,target=native \
  -icount shift=0 -kernel "$elf" -d in_asm,exec,nochain -D /dev/stderr </dev/null 2>&1 >"$log.defmt" \
  | python3 profile.py "$elf" "${3:-25}"
defmt-print -e "$elf" --log-format '{L} {s}' <"$log.defmt" >"$log"
rm -f "$log.defmt"
grep -E 'case index|summary' "$log"
