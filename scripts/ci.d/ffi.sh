#!/usr/bin/env bash
# C ABI suite, run by scripts/test.sh after the workspace tests; also runs alone.
#   1. include/tmf.h is what cbindgen generates from tmf-ffi/src/lib.rs (fails if stale);
#   2. the staticlib builds for the host and for thumbv7em-none-eabihf, exports exactly the
#      functions the header declares, and its own code references no panic path;
#   3. the header compiles as C99, C11 and C++17;
#   4. the C99 golden test (examples/c, -Wall -Wextra -Werror) matches tier 2 (f32 blobs) and
#      tier 3 (int8 blobs) bit-for-bit,
#      natively and under valgrind memcheck with no error and no leak.
# Takes ~2-3 minutes on 2 cores once the workspace is built (valgrind run ~1 minute).
set -euo pipefail
cd "$(dirname "$0")/../.."

step() { printf '\n-- ffi: %s --\n' "$*"; }
fail() { echo "ffi: $*" >&2; exit 1; }

step "tools"
missing=()
for tool in cc:gcc c++:g++ make:make valgrind:valgrind nm:binutils; do
  command -v "${tool%%:*}" >/dev/null || missing+=("${tool#*:}")
done
if [ ${#missing[@]} -gt 0 ]; then
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"
fi
rustup target list --installed | grep -qx thumbv7em-none-eabihf || rustup target add thumbv7em-none-eabihf

step "header is current"
cargo test --locked -q -p tmf-ffi --test header

step "staticlib, host and Cortex-M7"
cargo build --locked --release -p tmf-ffi
cargo build --locked --release -p tmf-ffi --target thumbv7em-none-eabihf
cargo clippy --locked -q -p tmf-ffi --target thumbv7em-none-eabihf -- -D warnings

# The functions declared in the header (declarations start in column 0; comments do not).
declared=$(grep -E '^[A-Za-z].*\btmf_[a-z0-9_]+\(' tmf-ffi/include/tmf.h | grep -oE '\btmf_[a-z0-9_]+\(' | tr -d '(' | sort -u)
[ -n "$declared" ] || fail "no function declarations found in tmf.h"
for lib in target/release/libtmf_ffi.a target/thumbv7em-none-eabihf/release/libtmf_ffi.a; do
  exported=$(nm -g --defined-only "$lib" 2>/dev/null | awk '$2 == "T" && $3 ~ /^tmf_/ {print $3}' | sort -u)
  [ "$declared" = "$exported" ] || fail "$lib exports [$exported] but tmf.h declares [$declared]"
  # The FFI layer must keep no panic path: on bare metal (panic = abort, so no unwinding
  # guards) no object of the tmf_ffi crate may reference core::panicking. (On the host,
  # extern "C" functions carry the compiler's abort-if-unwinding guard, panic_cannot_unwind,
  # so the check would only see that.) The core's own objects are tmf-nostd's contract.
  case "$lib" in
    *thumbv7em*)
      if nm -A "$lib" 2>/dev/null | grep -E 'tmf_ffi-[^:]*\.o:' | grep ' U ' | grep 'panicking' >&2; then
        fail "$lib: tmf_ffi code references a panic path"
      fi ;;
  esac
  echo "$lib: exports $(echo "$exported" | wc -l) functions, as declared"
done

step "header compiles as strict C99 and as C++ (F Prime)"
for std in c99 c11; do
  cc -std=$std -Wall -Wextra -Werror -pedantic -fsyntax-only -x c tmf-ffi/include/tmf.h
done
c++ -std=c++17 -Wall -Wextra -Werror -pedantic -fsyntax-only -x c++ tmf-ffi/include/tmf.h

step "C golden test"
make -C examples/c run

step "C golden test under valgrind"
make -C examples/c valgrind

echo "ffi: all checks passed"
