#!/usr/bin/env bash
# onnxruntime against the Rust runtime on the same exported model, in one run of one script:
# exports WEIGHTS.bin to ONNX, replays RECORD.jsonl (`trainer eval --record` lines) through
# onnxruntime (`export/tests/onnx_check.py --latency`: checks the Q-values, then times one
# `session.run` per decision, 1 intra- and 1 inter-op thread) and through the runtime
# (`runtime/examples/time_decisions.rs`: the same passes over the same decisions, f32 with the
# column, lane and reference kernels, int8, and `act_batch`), then prints a table and the ratios.
# Defaults: the trained 3m agent and its recorded episode in firmware/data/.
#
#   export/scripts/ort_compare.sh [WEIGHTS.bin [RECORD.jsonl]]
#   REPEATS=100 BATCH=1024 EXPORT=target/release/export export/scripts/ort_compare.sh
#   ONNX=agent.onnx export/scripts/ort_compare.sh    # an already exported agent.onnx of WEIGHTS
#
# Needs `pip install onnx onnxruntime numpy`; builds the release `export` binary (burn, slow the
# first time) and the `time_decisions` example. Writes onnx.json / rust.json to $OUT (default a
# temporary directory that is removed).
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$root"
weights=${1:-firmware/data/weights.bin}
record=${2:-firmware/data/recording.jsonl}
repeats=${REPEATS:-100}
batch=${BATCH:-1024}
target_dir="$(cargo metadata --format-version 1 --no-deps | sed -n 's/.*"target_directory":"\([^"]*\)".*/\1/p')"
E=${EXPORT:-$target_dir/release/export}
if [ -n "${OUT:-}" ]; then
  out=$OUT; mkdir -p "$out"
else
  out="$(mktemp -d)"; trap 'rm -rf "$out"' EXIT
fi
python3 -c "import onnx, onnxruntime, numpy" || { echo "ort_compare.sh: ERROR: pip install onnx onnxruntime numpy" >&2; exit 2; }

cargo build --release -p aps-runtime --example time_decisions
if [ -n "${ONNX:-}" ]; then
  cp "$ONNX" "$out/agent.onnx"
else
  [ -x "$E" ] || cargo build --release -p aps-export --bin export
  "$E" --weights "$weights" --format onnx --to "$out/agent.onnx" >&2
fi
python3 export/tests/onnx_check.py --onnx "$out/agent.onnx" --record "$record" --latency "$repeats" >"$out/onnx.json"
"$target_dir/release/examples/time_decisions" "$weights" "$record" --repeats "$repeats" --batch "$batch" >"$out/rust.json"

python3 - "$out" "$weights" <<'PY'
import json, pathlib, sys
out, weights = pathlib.Path(sys.argv[1]), sys.argv[2]
lines = (out / "onnx.json").read_text().split("\n")
check, ort = json.loads(lines[0]), json.loads(lines[1])["latency"]
rust = json.loads((out / "rust.json").read_text())
ns = lambda d: d["ns_per_decision_median"]
print(f"{weights}: {rust['decisions']} recorded decisions, {rust['macs_per_decision']} MACs each, "
      f"median of {rust['repeats']} passes; onnxruntime {ort['onnxruntime']} agrees with the "
      f"recording: actions {check['action_agreement']:.4f}, max |dQ| {check['max_abs_dq']:.1e}")
print("| path | ns/decision (median) | fastest pass | vs onnxruntime |")
print("| --- | --- | --- | --- |")
# `f32_columns` alternates its passes with five other variants (each pass then starts with the
# weights out of the nearest caches and the vector unit cold); `columns_by_vector_unit` times the
# column kernels' passes back to back, as onnx_check.py times onnxruntime's.
warm = rust["columns_by_vector_unit"][rust["vector_unit"]]["single"]
rows = [("onnxruntime, 1 thread", ort),
        ("runtime f32, column kernels, passes back to back", warm),
        ("runtime f32, column kernels, alternating with the other variants", rust["f32_columns"]),
        ("runtime f32, lane kernels", rust["f32_lanes"]),
        ("runtime f32, reference kernels", rust["f32_reference"]),
        ("runtime int8 (f32 obs in)", rust["int8_f32_obs"])]
for name, d in rows:
    print(f"| {name} | {ns(d):.0f} | {d['ns_per_decision_min']:.0f} | {ns(ort) / ns(d):.1f}x |")
for key, name in [("batch_f32_columns", "column kernels"), ("batch_f32_lanes", "lane kernels"),
                  ("batch_f32_reference", "reference kernels")]:
    b = rust[key]
    print(f"act_batch, {b['batch']} agents, {name}: {b['decisions_per_s_median']:,.0f} decisions/s "
          f"(median; best {b['decisions_per_s_max']:,.0f})")
print(f"column kernels by vector unit (detected: {rust['vector_unit']}):")
for unit, v in rust["columns_by_vector_unit"].items():
    print(f"  {unit}: {ns(v['single']):.0f} ns/decision, act_batch "
          f"{v['batch']['decisions_per_s_median']:,.0f} decisions/s")
print(f"ratio onnxruntime / runtime f32 (columns, back to back): {ns(ort) / ns(warm):.1f}; "
      f"(columns, alternating): {ns(ort) / ns(rust['f32_columns']):.1f}; "
      f"(lanes): {ns(ort) / ns(rust['f32_lanes']):.1f}; columns vs lanes: "
      f"{ns(rust['f32_lanes']) / ns(rust['f32_columns']):.2f}x, vs reference: "
      f"{ns(rust['f32_reference']) / ns(rust['f32_columns']):.2f}x")
PY
