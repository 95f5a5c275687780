#!/usr/bin/env bash
# cargo runner (.cargo/config.toml): `cargo run --release` boots the ELF under qemu with
# instruction counting and decodes its defmt log; the exit status is qemu's (0 = all bit-exact).
set -uo pipefail
elf="$1"
qemu-system-arm -cpu cortex-m7 -machine mps2-an500 -nographic \
  -semihosting-config enable=on,target=native -icount shift=0 -kernel "$elf" </dev/null \
  | defmt-print -e "$elf" --log-format '{L} {s}'
exit "${PIPESTATUS[0]}"
