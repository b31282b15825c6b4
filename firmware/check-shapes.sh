#!/usr/bin/env bash
# The firmware's kernels on model shapes other than the committed policy's: random models
# (export/examples/make_demo_weights with APS_DEMO_DIMS) whose row counts leave partial quads
# and triples, whose widths leave 1-3 groups of four before the unrolled loops, and whose
# intention columns start at an odd and at an even fc1 column. Each runs under QEMU as
# int8-interleaved (numeric kind 3), int8-compact (kind 2) and f32 (the FPU kernels), in a
# scratch copy of this directory with the generated data; exit status non-zero on any
# difference from the host.
#   firmware/check-shapes.sh
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
# Built as `cargo test --workspace` builds the examples (dev profile, the whole workspace's
# features: `-p aps-export` alone would unify fewer features and rebuild burn), so CI reuses
# that build instead of compiling burn again (in release: ≈ 10 min on 2 cores). The generator
# only draws seeded random weights: its output is the same in any profile.
cargo build -q --workspace --examples
target="${CARGO_TARGET_DIR:-$root/target}"
case $target in /*) ;; *) target="$root/$target" ;; esac
gen="$target/debug/examples/make_demo_weights"
# One target directory for every shape (the dependencies build once); the firmware crate itself
# is cleaned before each shape, and each run must report the shape it was built for.
fw_target="$target/check-shapes"
for shape in 77,11,3,36,21 70,9,5,40,22; do
  IFS=, read -r d_o actions agents d_h d_e <<<"$shape"
  work=$(mktemp -d)
  cp -r firmware/.cargo firmware/Cargo.toml firmware/Cargo.lock firmware/build.rs \
    firmware/device.x firmware/memory.x firmware/run-qemu.sh firmware/src "$work/"
  mkdir "$work/data"
  APS_DEMO_DIMS=$shape "$gen" "$work/data" >/dev/null
  sed -i "s#path = \"../runtime\"#path = \"$root/runtime\"#" "$work/Cargo.toml"
  cargo clean -q --manifest-path "$work/Cargo.toml" --target-dir "$fw_target" -p aps-firmware-demo
  for variant in int8-interleaved int8-compact f32; do
    echo "check-shapes.sh: d_o,actions,agents,d_h,d_e = $shape, $variant"
    # (A budget for these small models is meaningless: the real one is checked by run-qemu.sh.)
    out=$(cd "$work" && CARGO_TARGET_DIR="$fw_target" APS_FLASH_BUDGET=999999 bash run-qemu.sh "$variant") \
      || { echo "$out" | tail -20; echo "check-shapes.sh: ERROR: $variant on $shape" >&2; exit 1; }
    echo "$out" | grep -E "^(policy|instructions per decision|PASS)"
    echo "$out" | grep -q "^policy: d_o $d_o actions $actions agents $agents d_h $d_h d_e $d_e;" \
      || { echo "check-shapes.sh: ERROR: the $variant build does not hold the $shape model" >&2; exit 1; }
  done
  rm -rf "$work"
done
echo "check-shapes.sh: PASS"
