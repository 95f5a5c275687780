#!/usr/bin/env bash
# Fuzz the flight crate with cargo-fuzz (libFuzzer, nightly) for a given time.
#
#   scripts/fuzz.sh TARGET SECONDS [extra libFuzzer flags]
#   TARGET: blob_loader | inference | pipeline | track
#
# The committed corpus is fuzz/corpus/TARGET; new interesting inputs are added to it (commit
# the minimised corpus: `cargo +nightly fuzz cmin TARGET`). For blob_loader the shipped and
# fixture blobs are also used as seeds, and for pipeline a few frame headers and the crop pose
# blobs in its loader mode (from a scratch directory, so they are not copied into the committed
# corpus). A crash leaves its input in fuzz/artifacts/TARGET and fails the run.
# Installs the nightly toolchain and cargo-fuzz when they are missing.
set -euo pipefail
cd "$(dirname "$0")/.."
target=${1:?usage: scripts/fuzz.sh TARGET SECONDS}
seconds=${2:?usage: scripts/fuzz.sh TARGET SECONDS}
shift 2
rustup toolchain list | grep -q '^nightly' || rustup toolchain install nightly --profile minimal
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked --version 0.13.2
mkdir -p "fuzz/corpus/$target"
seeds=()
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
if [ "$target" = blob_loader ]; then
    # Input layout (fuzz_targets/blob_loader.rs): one mode byte, then the blob.
    for b in fixtures/blobs/*.postcard weights/*.postcard; do
        for mode in 0 1; do
            { printf "\\x0$mode"; cat "$b"; } > "$scratch/$mode-$(basename "$b")"
        done
    done
    seeds=("$scratch")
    set -- -max_len=1300000 "$@"
elif [ "$target" = pipeline ]; then
    # Input layout (fuzz_targets/pipeline.rs): mode byte; inference: range bits, presence, pixels;
    # loader (mode 2, int8 6): a blob. Modes 4 and 5 run the int8 pipelines.
    for mode in 0 1 4 5; do
        printf "\\x0$mode\\x00\\x00\\x10\\x41\\x01\\x80\\x40\\x20\\x10" > "$scratch/frame-$mode"
        printf "\\x0$mode\\x00\\x00\\xc0\\x7f\\x01\\xff\\x00" > "$scratch/nan-$mode"
    done
    for b in fixtures/blobs/crop-*.f32.postcard weights/*-crop.f32.postcard; do
        { printf "\\x02"; cat "$b"; } > "$scratch/loader-$(basename "$b")"
    done
    for b in fixtures/blobs/crop-*.int8.postcard weights/*-crop.int8.postcard; do
        { printf "\\x06"; cat "$b"; } > "$scratch/loader-$(basename "$b")"
    done
    seeds=("$scratch")
    set -- -max_len=1300000 "$@"
elif [ "$target" = track ]; then
    # Input layout (fuzz_targets/track.rs): 41-byte step records. Seeds: a steady hold at 9 m
    # with ranges, and the same with a dropout and a repeated timestamp.
    python3 - "$scratch" <<'PY'
import struct, sys
def rec(dt, flags, q, t, r, logit):
    return struct.pack("<IB4f3ff", dt, flags, *q, *t, r) + struct.pack("<f", logit)
steady = b"".join(rec(1_000_000, 3, (1, 0, 0, 0), (0.1, -0.05, 9.0 - 0.01 * k), 8.8 - 0.01 * k, 1.0) for k in range(40))
gaps = b"".join(rec(0 if k == 5 else 1_000_000, 0 if 10 <= k < 20 else 3, (0.9, 0.1, 0.3, 0.2), (0.0, 0.2, 12.0), 11.7, -2.0) for k in range(30))
open(f"{sys.argv[1]}/steady", "wb").write(steady)
open(f"{sys.argv[1]}/gaps", "wb").write(gaps)
PY
    seeds=("$scratch")
    set -- -max_len=10496 "$@"
fi
cd fuzz
cargo +nightly fuzz run -O "$target" "corpus/$target" "${seeds[@]}" -- \
    -max_total_time="$seconds" -print_final_stats=1 "$@"
