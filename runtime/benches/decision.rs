//! Host nanoseconds per agent decision (`Policy::act`) and per load (`Policy::from_bytes`,
//! which checksums and validates the whole file), for the f32 file and its int8 quantisation
//! (`decision_int8/…`: `Policy::act_fixed` on a Q3.12 observation, no floating point).
//!
//! The f32 decision runs three times in the same process, one after another per model:
//! `decision/…` with the default kernels (lane-parallel on hosts), `decision_reference/…` with
//! the scalar reference (the old sequential order) and `decision_columns/…` with the column
//! kernels (`Policy::with_column_storage`).
//! `decision_batch64/…` and `decision_batch1024/…` (and their `_reference`/`_columns` twins) time one
//! `Policy::act_batch` over 64 / 1024 agents; criterion reports the throughput in decisions/s
//! (`Kelem/s`).
//!
//! `cargo bench -p aps-runtime --bench decision`

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use runtime::columns::VectorUnit;
use runtime::float::F32Kernels;
use runtime::format::{quantize_int8_file, InputFeatures, ModelSpec, NumericKind};
use runtime::policy::observation_to_q12;
use runtime::testing::random_model;
use runtime::{AgentState, Batch, Policy};

/// Agents per batched call.
const BATCHES: [usize; 2] = [64, 1024];

fn spec(obs: u32, actions: u32, agents: u32) -> ModelSpec {
    ModelSpec {
        numeric_kind: NumericKind::F32,
        obs_dim: obs,
        n_actions: actions,
        n_agents: agents,
        d_h: 64,
        d_e: 64,
        features: InputFeatures {
            last_action: true,
            agent_id: true,
            intention_encoder: true,
        },
    }
}

fn bench(c: &mut Criterion) {
    let models = [
        ("3m_obs75_act8_agents3", spec(75, 8, 3)),
        ("obs127_act10_agents5", spec(127, 10, 5)),
    ];
    for (name, spec) in models {
        let bytes = random_model(&spec, 7).expect("valid spec");
        let policy = Policy::from_bytes(&bytes).expect("valid file");
        println!(
            "{name}: {} MACs/decision, {} weight bytes, file {} bytes",
            policy.macs_per_decision(),
            policy.weight_bytes(),
            bytes.len()
        );
        let obs: Vec<f32> = (0..spec.obs_dim).map(|k| (k as f32 * 0.37).sin()).collect();
        let avail = vec![true; spec.n_actions as usize];
        let n_agents = spec.n_agents as usize;
        let mut storage = vec![0.0f32; policy.column_storage_len()];
        let columns = policy
            .with_column_storage(&mut storage)
            .expect("storage of the right length");
        // `_columns` runs on the widest vector unit; `_columns_baseline` / `_columns_avx2` on
        // narrower ones (the latter where the processor has AVX2 and something wider).
        let variants = [
            ("", policy.with_f32_kernels(F32Kernels::DEFAULT)),
            ("_reference", policy.with_f32_kernels(F32Kernels::Reference)),
            ("_columns", columns),
            (
                "_columns_baseline",
                columns.with_vector_unit(VectorUnit::Baseline),
            ),
            ("_columns_avx2", columns.with_vector_unit(VectorUnit::Avx2)),
        ];
        for (label, policy) in variants {
            let mut states: Vec<AgentState<64>> = (0..n_agents)
                .map(|_| AgentState::new(&policy).expect("capacity"))
                .collect();
            let mut agent = 0;
            let mut last = None;
            c.bench_function(&format!("decision{label}/{name}"), |b| {
                b.iter(|| {
                    agent = (agent + 1) % n_agents;
                    let d = policy
                        .act(
                            &mut states[agent],
                            black_box(agent),
                            black_box(&obs),
                            black_box(&avail),
                            last,
                        )
                        .expect("valid input");
                    last = Some(d.action);
                    d
                })
            });
        }
        for (batch, (label, policy)) in BATCHES.into_iter().flat_map(|b| variants.map(|v| (b, v))) {
            let mut states: Vec<AgentState<64>> = (0..batch)
                .map(|_| AgentState::new(&policy).expect("capacity"))
                .collect();
            let agent_ids: Vec<usize> = (0..batch).map(|i| i % n_agents).collect();
            let batch_obs: Vec<f32> = (0..batch * spec.obs_dim as usize)
                .map(|k| (k as f32 * 0.37).sin())
                .collect();
            let batch_avail = vec![true; batch * spec.n_actions as usize];
            let mut last_actions = vec![None; batch];
            let mut actions = vec![0usize; batch];
            let mut group = c.benchmark_group(format!("decision_batch{batch}{label}"));
            group.throughput(Throughput::Elements(batch as u64));
            group.bench_function(name, |b| {
                b.iter(|| {
                    let inputs = Batch {
                        agent_ids: &agent_ids,
                        obs: black_box(&batch_obs),
                        avail: black_box(&batch_avail),
                        last_actions: &last_actions,
                    };
                    policy
                        .act_batch(&mut states, &inputs, &mut actions, None)
                        .expect("valid batch");
                    for (l, &a) in last_actions.iter_mut().zip(&actions) {
                        *l = Some(a);
                    }
                })
            });
            group.finish();
        }
        let mut agent = 0;
        let mut last = None;
        c.bench_function(&format!("load/{name}"), |b| {
            b.iter(|| Policy::from_bytes(black_box(&bytes)).expect("valid file"))
        });

        let int8 = quantize_int8_file(&bytes, &Default::default()).expect("quantisable");
        let policy = Policy::from_bytes(&int8).expect("valid int8 file");
        println!(
            "{name} int8: {} weight bytes, file {} bytes",
            policy.weight_bytes(),
            int8.len()
        );
        let obs_q: Vec<i16> = obs.iter().map(|&v| observation_to_q12(v)).collect();
        let mut states: Vec<AgentState<64>> = (0..n_agents)
            .map(|_| AgentState::new(&policy).expect("capacity"))
            .collect();
        c.bench_function(&format!("decision_int8/{name}"), |b| {
            b.iter(|| {
                agent = (agent + 1) % n_agents;
                let d = policy
                    .act_fixed(
                        &mut states[agent],
                        black_box(agent),
                        black_box(&obs_q),
                        black_box(&avail),
                        last,
                    )
                    .expect("valid input");
                last = Some(d.action);
                d
            })
        });
        c.bench_function(&format!("load_int8/{name}"), |b| {
            b.iter(|| Policy::from_bytes(black_box(&int8)).expect("valid file"))
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .sample_size(50);
    targets = bench
}
criterion_main!(benches);
