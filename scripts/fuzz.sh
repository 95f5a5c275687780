#!/usr/bin/env bash
# Fuzz the flight crate with cargo-fuzz (libFuzzer, nightly) for a given time.
#
#   scripts/fuzz.sh TARGET SECONDS [extra libFuzzer flags]
#   TARGET: blob_loader | inference
#
# The committed corpus is fuzz/corpus/TARGET; new interesting inputs are added to it (commit
# the minimised corpus: `cargo +nightly fuzz cmin TARGET`). For blob_loader the shipped and
# fixture blobs are also used as seeds (from a scratch directory, so they are not copied into
# the committed corpus). A crash leaves its input in fuzz/artifacts/TARGET and fails the run.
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
if [ "$target" = blob_loader ]; then
    scratch=$(mktemp -d)
    trap 'rm -rf "$scratch"' EXIT
    # Input layout (fuzz_targets/blob_loader.rs): one mode byte, then the blob.
    for b in fixtures/blobs/*.postcard weights/*.postcard; do
        for mode in 0 1; do
            { printf "\\x0$mode"; cat "$b"; } > "$scratch/$mode-$(basename "$b")"
        done
    done
    seeds=("$scratch")
    set -- -max_len=1100000 "$@"
fi
cd fuzz
cargo +nightly fuzz run -O "$target" "corpus/$target" "${seeds[@]}" -- \
    -max_total_time="$seconds" -print_final_stats=1 "$@"
