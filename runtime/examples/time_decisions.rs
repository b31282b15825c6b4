//! Host time per decision of a weights file on a recording (`trainer eval --record` JSON
//! lines), the way `export/tests/onnx_check.py --latency` times onnxruntime: passes over every
//! recorded decision in order (the recorded last action fed in, hidden state reset at `t = 0`),
//! median and fastest pass in ns per decision, the passes of the variants alternating. Timed:
//! f32 with the column kernels (`Policy::with_column_storage`), with the default (lane)
//! kernels and with the reference kernels, the int8 quantisations of the same file (kinds 1, 2
//! and 3, f32 observations in),
//! and `Policy::act_batch` over `--batch` slots (decisions per second). Prints one JSON object.
//!
//! ```text
//! cargo run --release -p aps-runtime --example time_decisions -- WEIGHTS.bin RECORD.jsonl \
//!     [--repeats 20] [--batch 1024]
//! ```

use std::time::Instant;

use runtime::columns::VectorUnit;
use runtime::float::F32Kernels;
use runtime::format::{quantize_int8_file, QuantizeOptions};
use runtime::{AgentState, Batch, Policy};
use serde_json::{json, Value};

/// One recorded decision's inputs.
struct Row {
    first: bool,
    agent: usize,
    obs: Vec<f32>,
    avail: Vec<bool>,
    last: Option<usize>,
}

fn rows(path: &str) -> Result<Vec<Row>, Box<dyn std::error::Error>> {
    let mut out = Vec::new();
    for line in std::fs::read_to_string(path)?.lines() {
        if line.trim().is_empty() {
            continue;
        }
        let r: Value = serde_json::from_str(line)?;
        let floats = |v: &Value| -> Option<Vec<f32>> {
            v.as_array()?
                .iter()
                .map(|x| x.as_f64().map(|f| f as f32))
                .collect()
        };
        let bools =
            |v: &Value| -> Option<Vec<bool>> { v.as_array()?.iter().map(Value::as_bool).collect() };
        out.push(Row {
            first: r["t"].as_u64() == Some(0),
            agent: r["agent"].as_u64().ok_or("agent")? as usize,
            obs: floats(&r["obs"]).ok_or("obs")?,
            avail: bools(&r["avail"]).ok_or("avail")?,
            last: r["last_action"].as_u64().map(|a| a as usize),
        });
    }
    Ok(out)
}

/// For each policy, median and fastest of `repeats` passes (after one warm-up pass), ns per
/// decision. The policies' passes alternate, so that a change of machine load hits all alike.
fn time_passes(
    policies: &[Policy<'_>],
    rows: &[Row],
    repeats: usize,
) -> Result<Vec<Value>, runtime::ActError> {
    let pass = |policy: &Policy<'_>| -> Result<f64, runtime::ActError> {
        let n_agents = policy.spec().n_agents as usize;
        let mut states: Vec<AgentState<128>> = (0..n_agents)
            .map(|_| AgentState::new(policy))
            .collect::<Result<_, _>>()?;
        let start = Instant::now();
        for r in rows {
            let state = &mut states[r.agent];
            if r.first {
                state.reset();
            }
            std::hint::black_box(policy.act(state, r.agent, &r.obs, &r.avail, r.last)?);
        }
        Ok(start.elapsed().as_nanos() as f64 / rows.len().max(1) as f64)
    };
    let mut times = vec![Vec::new(); policies.len()];
    for round in 0..=repeats.max(1) {
        for (p, t) in policies.iter().zip(&mut times) {
            let ns = pass(p)?;
            if round > 0 {
                t.push(ns);
            }
        }
    }
    Ok(times
        .into_iter()
        .map(|mut t| {
            t.sort_by(f64::total_cmp);
            json!({
                "ns_per_decision_median": t[t.len() / 2],
                "ns_per_decision_min": t[0],
            })
        })
        .collect())
}

/// For each policy, `act_batch` over `batch` slots filled from the recording's decisions in
/// turn (the states run on, so this times the arithmetic, not the episodes): median and best
/// decisions per second over `repeats` calls, the policies' calls alternating.
fn time_batch(
    policies: &[Policy<'_>],
    rows: &[Row],
    batch: usize,
    repeats: usize,
) -> Result<Vec<Value>, Box<dyn std::error::Error>> {
    let pick = |i: usize| &rows[i % rows.len()];
    let agent_ids: Vec<usize> = (0..batch).map(|i| pick(i).agent).collect();
    let obs: Vec<f32> = (0..batch).flat_map(|i| pick(i).obs.clone()).collect();
    let avail: Vec<bool> = (0..batch).flat_map(|i| pick(i).avail.clone()).collect();
    let last: Vec<Option<usize>> = (0..batch).map(|i| pick(i).last).collect();
    let inputs = Batch {
        agent_ids: &agent_ids,
        obs: &obs,
        avail: &avail,
        last_actions: &last,
    };
    let mut states = Vec::new();
    for p in policies {
        if obs.len() != batch * p.spec().obs_dim as usize {
            return Err("the recording's observations do not fit the model".into());
        }
        let s: Vec<AgentState<128>> = (0..batch)
            .map(|_| AgentState::new(p))
            .collect::<Result<_, _>>()?;
        states.push(s);
    }
    let mut actions = vec![0usize; batch];
    let mut rates = vec![Vec::new(); policies.len()];
    for round in 0..=repeats.max(1) {
        for ((p, s), r) in policies.iter().zip(&mut states).zip(&mut rates) {
            let start = Instant::now();
            p.act_batch(s, &inputs, &mut actions, None)?;
            if round > 0 {
                r.push(batch as f64 / start.elapsed().as_secs_f64());
            }
        }
    }
    Ok(rates
        .into_iter()
        .map(|mut r| {
            r.sort_by(f64::total_cmp);
            json!({
                "batch": batch,
                "decisions_per_s_median": r[r.len() / 2],
                "decisions_per_s_max": r[r.len() - 1],
            })
        })
        .collect())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (mut repeats, mut batch) = (20usize, 1024usize);
    let mut positional = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--repeats" => repeats = it.next().ok_or("--repeats N")?.parse()?,
            "--batch" => batch = it.next().ok_or("--batch N")?.parse()?,
            _ => positional.push(a.clone()),
        }
    }
    let [weights, record] = &positional[..] else {
        return Err(
            "usage: time_decisions WEIGHTS.bin RECORD.jsonl [--repeats N] [--batch N]".into(),
        );
    };
    let bytes = std::fs::read(weights)?;
    let rows = rows(record)?;
    if rows.is_empty() {
        return Err("empty recording".into());
    }
    let policy = Policy::from_bytes(&bytes)?;
    let int8_bytes = quantize_int8_file(&bytes, &Default::default())?;
    let int8 = Policy::from_bytes(&int8_bytes)?;
    let compact_bytes = quantize_int8_file(&bytes, &QuantizeOptions::COMPACT)?;
    let compact = Policy::from_bytes(&compact_bytes)?;
    let quads_bytes = quantize_int8_file(&bytes, &QuantizeOptions::INTERLEAVED)?;
    let quads = Policy::from_bytes(&quads_bytes)?;
    let reference = policy.with_f32_kernels(F32Kernels::Reference);
    let lanes = policy.with_f32_kernels(F32Kernels::Lanes);
    let mut storage = vec![0.0f32; policy.column_storage_len()];
    let columns = policy.with_column_storage(&mut storage)?;
    let unit = columns.vector_unit().unwrap_or(VectorUnit::Baseline);
    let variants = [columns, lanes, reference, int8, compact, quads];
    let singles = time_passes(&variants, &rows, repeats)?;
    let batches = time_batch(&[columns, lanes, reference], &rows, batch, repeats)?;
    // The column kernels on every vector unit this processor has (same bits on each).
    let mut units = serde_json::Map::new();
    for u in VectorUnit::ALL.into_iter().filter(|u| u.available() == *u) {
        let p = columns.with_vector_unit(u);
        let single = time_passes(&[p], &rows, repeats)?;
        let batched = time_batch(&[p], &rows, batch, repeats)?;
        units.insert(
            format!("{u:?}"),
            json!({ "single": single[0], "batch": batched[0] }),
        );
    }
    let report = json!({
        "vector_unit": format!("{unit:?}"),
        "columns_by_vector_unit": units,
        "decisions": rows.len(),
        "repeats": repeats,
        "macs_per_decision": policy.spec().macs_per_decision(),
        "f32_columns": singles[0],
        "f32_lanes": singles[1],
        "f32_reference": singles[2],
        "int8_f32_obs": singles[3],
        "int8_compact_f32_obs": singles[4],
        "int8_interleaved_f32_obs": singles[5],
        "batch_f32_columns": batches[0],
        "batch_f32_lanes": batches[1],
        "batch_f32_reference": batches[2],
    });
    println!("{report}");
    Ok(())
}
