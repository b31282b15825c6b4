#!/usr/bin/env bash
# Deployment figures for trained policies: for each RUN_DIR[@CHECKPOINT], exports weights.bin
# and agent.onnx, records greedy test episodes with the trainer's own forward, then measures
#   - runtime f32 vs the trainer (export verify),
#   - runtime int8 vs f32 (agreement, |ΔQ|, hidden drift) and host ns per decision of both,
#   - onnxruntime vs the trainer (onnx_check.py) and its per-step latency,
# writing JSON under OUT_DIR/<map>/. Needs release builds of trainer, export and export's
# int8_vs_f32 example (`cargo build --release -p aps-trainer -p aps-export --bins --examples`), and `pip install onnx onnxruntime numpy`.
#
#   export/scripts/deploy_table.sh OUT_DIR EPISODES RUN_DIR[@CHECKPOINT]...
set -euo pipefail
out=$1; episodes=$2; shift 2
T=${TRAINER:-target/release/trainer}
E=${EXPORT:-target/release/export}
X=${INT8_VS_F32:-target/release/examples/int8_vs_f32}
for spec in "$@"; do
  run=${spec%@*}; ckpt=""; [ "$spec" != "$run" ] && ckpt=${spec#*@}
  map=$(grep -m1 '^map = ' "$run/config.toml" | cut -d'"' -f2)
  d=$out/$map; mkdir -p "$d"
  flag=(); [ -n "$ckpt" ] && flag=(--checkpoint "$ckpt")
  echo "== $map: $run ${ckpt:+(checkpoint $ckpt)}" >&2
  $E --run "$run" "${flag[@]}" --to "$d/weights.bin" >&2
  $E --weights "$d/weights.bin" --format onnx --to "$d/agent.onnx" >&2
  $T eval --run "$run" "${flag[@]}" --episodes "$episodes" --record "$d/recording.jsonl" > "$d/eval.json"
  $E verify --weights "$d/weights.bin" --record "$d/recording.jsonl" > "$d/verify_f32.json"
  $E --weights "$d/weights.bin" --quantize int8 --to "$d/w8.bin" >&2
  $E verify --weights "$d/w8.bin" --record "$d/recording.jsonl" > "$d/verify_int8.json"
  $X "$d/weights.bin" "$d/recording.jsonl" --time 20 > "$d/int8_vs_f32.json"
  $X "$d/weights.bin" "$d/recording.jsonl" --recurrent-bits 8 > "$d/int8_vs_f32_rec8.json"
  python3 export/tests/onnx_check.py --onnx "$d/agent.onnx" --record "$d/recording.jsonl" --latency 20 > "$d/onnx.json"
  rm -f "$d/weights.bin" "$d/w8.bin" "$d/agent.onnx"
done
python3 - "$out" <<'PY'
import json, pathlib, sys
out = pathlib.Path(sys.argv[1])
print("| map | decisions | f32 vs trainer: agreement, max abs dQ | int8 vs f32: agreement, max / mean abs dQ, max drift | int8 (W_hh int8): agreement | ONNX vs trainer: max abs dQ | ns/decision: f32, int8, onnxruntime |")
print("|---|---|---|---|---|---|---|")
for d in sorted(p for p in out.iterdir() if p.is_dir()):
    v = json.load(open(d / "verify_f32.json"))
    q = json.load(open(d / "int8_vs_f32.json"))
    q8 = json.load(open(d / "int8_vs_f32_rec8.json"))
    lines = open(d / "onnx.json").read().split("\n")
    o = json.loads(lines[0]); lat = json.loads(lines[1])["latency"]
    t = q["timing"]
    print(f"| {d.name} | {q['decisions']} | {v['action_agreement']:.4f}, {v['max_abs_dq']:.1e} | "
          f"{q['action_agreement']:.4f} ({q['action_disagreements']} differ), {q['max_abs_dq']:.1e} / {q['mean_abs_dq']:.1e}, {q['max_hidden_drift']:.1e} | "
          f"{q8['action_agreement']:.4f} | {o['max_abs_dq']:.1e} | "
          f"{t['f32']['ns_per_decision_median']:.0f}, {t['int8_f32_obs']['ns_per_decision_median']:.0f}, {lat['ns_per_decision_median']:.0f} |")
PY
