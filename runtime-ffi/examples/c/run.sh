#!/usr/bin/env bash
# Builds the staticlib, compiles the C example with gcc, runs it on the firmware's demo data
# (f32, int8, int8-compact and int8-interleaved weights) and diffs its output with the Rust runtime's decisions. Exit status
# non-zero on any build failure, action mismatch or output difference.
set -euo pipefail
root="$(cd "$(dirname "$0")/../../.." && pwd)"
cd "$root"
command -v gcc >/dev/null 2>&1 || { echo "run.sh: ERROR: gcc not found" >&2; exit 2; }

cargo build -p aps-runtime-ffi --release
target_dir="$(cargo metadata --format-version 1 --no-deps | sed -n 's/.*"target_directory":"\([^"]*\)".*/\1/p')"
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
gcc -std=c99 -O2 -Wall -Wextra -Werror -I runtime-ffi/include runtime-ffi/examples/c/main.c \
  "$target_dir/release/libaps_runtime.a" -lpthread -ldl -lm -o "$out/aps_demo"

for variant in f32 int8 int8_compact int8_interleaved; do
  case $variant in
    int8_interleaved) w=firmware/data/weights_int8_interleaved.bin; e=firmware/data/episode_int8_compact.bin ;;
    f32) w=firmware/data/weights.bin; e=firmware/data/episode.bin ;;
    *) w=firmware/data/weights_$variant.bin; e=firmware/data/episode_$variant.bin ;;
  esac
  echo "run.sh: $variant: $w on $e"
  "$out/aps_demo" "$w" "$e" >"$out/c_$variant.txt"
  cargo run -q -p aps-runtime-ffi --release --example expected -- "$w" "$e" >"$out/rust_$variant.txt"
  if ! diff -u "$out/rust_$variant.txt" "$out/c_$variant.txt"; then
    echo "run.sh: ERROR: $variant: C output differs from the Rust runtime's" >&2
    exit 1
  fi
  echo "run.sh: $variant: $(wc -l <"$out/c_$variant.txt") decisions identical (actions and Q-values) to the Rust runtime"
done
