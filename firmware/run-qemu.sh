#!/usr/bin/env bash
# Builds the firmware example and runs it under QEMU (MPS2 AN386, Cortex-M4F), then prints its
# flash/RAM sizes. Exit status: the firmware's (0 = actions and Q bits identical to the host).
#
#   firmware/run-qemu.sh         f32 variant (data/weights.bin)
#   firmware/run-qemu.sh int8    integer variant (data/weights_int8.bin, feature `int8`)
#   firmware/run-qemu.sh int8-compact   W_hh in i8 too (data/weights_int8_compact.bin)
#   firmware/run-qemu.sh int8-interleaved   the same numbers, rows in quads (numeric kind 3)
#
# Installs nothing. Needs:
#   rustup target add thumbv7em-none-eabihf
#   apt-get install -y qemu-system-arm binutils-arm-none-eabi
set -euo pipefail
cd "$(dirname "$0")"

need() {
  if ! command -v "$1" >/dev/null 2>&1; then
    echo "run-qemu.sh: ERROR: '$1' not found. Install it with: $2" >&2
    exit 2
  fi
}
need qemu-system-arm "apt-get install -y qemu-system-arm"
if ! rustup target list --installed 2>/dev/null | grep -x thumbv7em-none-eabihf >/dev/null; then
  echo "run-qemu.sh: ERROR: target thumbv7em-none-eabihf missing: rustup target add thumbv7em-none-eabihf" >&2
  exit 2
fi

# f32 is built for speed (`release`); the integer variants, the small ones, for size
# (`release-size`: the harness at opt-level z, the runtime at 3; see Cargo.toml).
case "${1:-f32}" in
  f32) features=(); profile=release ;;
  int8) features=(--features int8); profile=release-size ;;
  int8-compact) features=(--features int8-compact); profile=release-size ;;
  int8-interleaved) features=(--features int8-interleaved); profile=release-size ;;
  *) echo "run-qemu.sh: ERROR: unknown variant '$1' (f32, int8, int8-compact or int8-interleaved)" >&2; exit 2 ;;
esac
echo "run-qemu.sh: variant ${1:-f32}"
cargo build --profile "$profile" "${features[@]}"
# Honour CARGO_TARGET_DIR (relative paths are relative to this directory, as cargo reads them).
elf="${CARGO_TARGET_DIR:-target}/thumbv7em-none-eabihf/$profile/aps-firmware-demo"

if command -v arm-none-eabi-size >/dev/null 2>&1; then size_tool=arm-none-eabi-size
elif command -v llvm-size >/dev/null 2>&1; then size_tool=llvm-size
else size_tool=""; echo "run-qemu.sh: note: no arm-none-eabi-size/llvm-size, sizes not shown" >&2
fi
if [ -n "$size_tool" ]; then
  flash=$("$size_tool" -A "$elf" | awk '
    $1==".vector_table"||$1==".text"||$1==".rodata"||$1==".data"{flash+=$2}
    END{print flash}')
  "$size_tool" -A "$elf" | awk '
    $1==".vector_table"||$1==".text"||$1==".rodata"{flash+=$2}
    $1==".data"{flash+=$2; ram+=$2}
    $1==".bss"||$1==".uninit"{ram+=$2}
    END{printf "firmware size: flash %d bytes, static RAM %d bytes\n", flash, ram}'
  # The all-i8 images' budget (issue 17): 80 000 bytes of flash without the recorded
  # episode, which only the demo carries. A change that needs more must raise it on purpose.
  if [ "${1:-f32}" = int8-compact ] || [ "${1:-f32}" = int8-interleaved ]; then
    episode=$(stat -c %s data/episode_int8_compact.bin)
    budget=${APS_FLASH_BUDGET:-80000}
    echo "flash without the episode: $((flash - episode)) of $budget bytes"
    if [ $((flash - episode)) -gt $budget ]; then
      echo "run-qemu.sh: ERROR: the ${1} firmware is over its flash budget" >&2
      exit 1
    fi
  fi
fi

# The integer firmware must contain no floating-point instruction at all (not only in act).
if [ "${1:-f32}" != f32 ] && command -v arm-none-eabi-objdump >/dev/null 2>&1; then
  vfp=$(arm-none-eabi-objdump -d "$elf" | grep -cE $'\tv[a-z]' || true)
  echo "int8 firmware: $vfp floating-point (VFP) instructions in the whole binary"
  if [ "$vfp" -ne 0 ]; then
    echo "run-qemu.sh: ERROR: the int8 firmware uses floating point" >&2
    exit 1
  fi
fi

# A hang (no semihosting exit) must fail, not block CI.
timeout 120 qemu-system-arm -machine mps2-an386 -cpu cortex-m4 -nographic -icount shift=5 \
  -semihosting-config enable=on,target=native -kernel "$elf"
