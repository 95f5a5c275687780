#!/usr/bin/env bash
# The project's test command (README "Test"). Installs what the tests need, then runs:
#   1. cargo test --workspace (debug): unit, integration, doc tests, golden tiers 1-2;
#   2. the golden conformance tests again in release, in each run-time kernel tier this CPU has
#      (TMF_KERNELS), and with -C target-cpu=native (tier 2
#      and 3, and the flight crate's kernel unit tests in those builds;
#      must be bit-identical in every build, docs/architecture.md, golden tiers);
#   3. the flight crate for thumbv7em-none-eabihf (Cortex-M7);
#   4. clippy -D warnings and rustdoc without warnings;
#   5. the suites in scripts/ci.d/ (bench, ffi, firmware, fuzz smoke, int8, onnx).
set -euo pipefail
cd "$(dirname "$0")/.."

step() { printf '\n== %s ==\n' "$*"; }

step "toolchain"
rustup target list --installed | grep -qx thumbv7em-none-eabihf || rustup target add thumbv7em-none-eabihf
rustup component list --installed | grep -q '^clippy' || rustup component add clippy
# The simulator's Python check reads shards with numpy + safetensors (no torch needed).
python3 -c 'import numpy, safetensors' 2>/dev/null || python3 -m pip install --quiet numpy==2.4.6 safetensors==0.8.0

step "cargo test --workspace (debug)"
cargo test --workspace --locked

# The default build selects its kernels at run time (tmf-nostd's `dispatch` feature): the
# golden tiers in release once per kernel tier this CPU has, each forced by TMF_KERNELS (a
# test fails if the run's tier is not the one named), with the kernel unit tests beside them.
# This CPU's tiers, highest first (tmf_nostd::dispatch::KernelTier::detected's tests).
flags=$(grep -m1 '^flags' /proc/cpuinfo || true)
has() { for f in "$@"; do [[ " $flags " == *" $f "* ]] || return 1; done; }
# Each tier needs the one before it and its own flags (tier:flags, lowest first).
tiers=baseline
for tier in "avx2:avx2 fma" "avx512:avx512f avx512bw avx512vl" "avx512-vnni:avx512_vnni" "avx512-vbmi:avx512vbmi"; do
  # shellcheck disable=SC2086 # the flags are words
  has ${tier#*:} || break
  tiers="${tier%%:*} $tiers"
done
for tier in $tiers; do
  step "golden tiers, release, kernel tier $tier (TMF_KERNELS=$tier)"
  TMF_KERNELS=$tier cargo test --release --locked -p tmf-workspace --test conformance --test int8_conformance --test int8_crop_conformance --test crop_conformance --test pnp_reference --test crop_model_conformance --test pipeline --test pipeline_reference --test track_conformance
  TMF_KERNELS=$tier cargo test --release --locked -p tmf-nostd --features dispatch --lib
done
echo "run-time kernel tiers exercised: $tiers (target-cpu=native below)"

step "golden tiers and kernel unit tests, release + target-cpu=native (expf = libm with the wider vectors; the AVX-512 int8 kernels where the CPU has them)"
CARGO_TARGET_DIR=target/native RUSTFLAGS="-C target-cpu=native" \
  cargo test --release --locked -p tmf-workspace --test conformance --test int8_conformance --test int8_crop_conformance --test crop_conformance --test pnp_reference --test crop_model_conformance --test pipeline --test pipeline_reference --test track_conformance --test expf
# On a CPU with AVX-512 VNNI the native build must compile the int8::avx512 kernels (and with
# VBMI too, their GELU); a unit test checks the cfgs against TMF_EXPECT_AVX512, so they are
# tested here. On a VBMI machine the VNNI-only combination (Cascade Lake: portable GELU beside
# the AVX-512 kernels) is built and tested as well, with VBMI switched off.
if grep -qw avx512_vnni /proc/cpuinfo && grep -qw avx512vbmi /proc/cpuinfo; then
  expect_avx512=vnni+vbmi
elif grep -qw avx512_vnni /proc/cpuinfo; then
  expect_avx512=vnni
else
  expect_avx512=
fi
echo "this CPU's AVX-512 int8 kernels: ${expect_avx512:-none (the native build uses the portable int8 kernels; int8::avx512 not tested here)}"
CARGO_TARGET_DIR=target/native RUSTFLAGS="-C target-cpu=native" TMF_EXPECT_AVX512=$expect_avx512 \
  cargo test --release --locked -p tmf-nostd --lib
if [ "$expect_avx512" = vnni+vbmi ]; then
  CARGO_TARGET_DIR=target/native-novbmi RUSTFLAGS="-C target-cpu=native -C target-feature=-avx512vbmi" TMF_EXPECT_AVX512=vnni \
    cargo test --release --locked -p tmf-nostd --lib
fi

step "flight crate for Cortex-M7"
cargo build --locked -p tmf-nostd --target thumbv7em-none-eabihf --release

step "clippy"
cargo clippy --locked --workspace --all-targets -- -D warnings
cargo clippy --locked -p tmf-nostd --target thumbv7em-none-eabihf -- -D warnings

step "rustdoc"
RUSTDOCFLAGS="-D warnings" cargo doc --locked --workspace --no-deps

# Further suites (firmware under qemu, C ABI, ...) each add one script here.
for extra in scripts/ci.d/*.sh; do
  [ -e "$extra" ] || continue
  step "$extra"
  bash "$extra"
done

echo
echo "all checks passed"
