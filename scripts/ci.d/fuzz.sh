#!/usr/bin/env bash
# Fuzz smoke (#9): each cargo-fuzz target for 60 s from the committed corpus. Long runs
# (≥ 30 min each) are made with scripts/fuzz.sh and reported in docs/reliability/fuzzing.md.
set -euo pipefail
cd "$(dirname "$0")/../.."
log=$(mktemp)
trap 'rm -f "$log"' EXIT
for t in blob_loader inference pipeline track; do
    if ! bash scripts/fuzz.sh "$t" 60 > "$log" 2>&1; then
        tail -n 60 "$log"
        echo "fuzz: $t failed (a crash input, if any, is in fuzz/artifacts/$t)"
        exit 1
    fi
    echo "fuzz: $t: $(grep -E '^stat::number_of_executed_units' "$log" | tr -s ' ') in 60 s"
done
echo "fuzz: smoke runs passed"
