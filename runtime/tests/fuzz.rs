//! Fuzzing with proptest: random and mutated byte strings never make `Policy::from_bytes`
//! panic, and whatever loads never makes `act` panic on random arguments.
//!
//! Each target prints how many inputs it tried (`cargo test -p aps-runtime --test fuzz --
//! --nocapture`); `APS_FUZZ_CASES` sets the number per target (default 10000).

mod common;

use std::sync::atomic::{AtomicUsize, Ordering};

use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use runtime::format::{
    quantize_int8_file, reseal, write_raw, InputFeatures, ModelSpec, NumericKind, QuantizeOptions,
    TensorEntry,
};
use runtime::{AgentState, Policy};

fn cases() -> u32 {
    std::env::var("APS_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10_000)
}

/// Runs `test` on `cases()` inputs of `strategy`, failing on any panic; returns the count.
/// `test` tells whether the input got through (`passed` names what that means in the report).
fn fuzz<S: Strategy>(
    name: &str,
    passed: &str,
    strategy: S,
    test: impl Fn(S::Value) -> bool,
) -> usize {
    let tried = AtomicUsize::new(0);
    let through = AtomicUsize::new(0);
    let mut runner = TestRunner::new(Config {
        cases: cases(),
        failure_persistence: None,
        ..Config::default()
    });
    runner
        .run(&strategy, |input| {
            tried.fetch_add(1, Ordering::Relaxed);
            if test(input) {
                through.fetch_add(1, Ordering::Relaxed);
            }
            Ok(())
        })
        .unwrap();
    let n = tried.load(Ordering::Relaxed);
    let k = through.load(Ordering::Relaxed);
    println!("fuzz {name}: {n} inputs, no panic; {k} {passed}");
    n
}

const LOADED: &str = "loaded as a valid policy";

/// Loads `bytes`; if that succeeds, runs a few decisions with odd arguments. Returns whether
/// the bytes loaded.
fn exercise(bytes: &[u8]) -> bool {
    let Ok(policy) = Policy::from_bytes(bytes) else {
        return false;
    };
    let spec = *policy.spec();
    let Ok(mut state) = AgentState::<64>::new(&policy) else {
        return true;
    };
    let obs = vec![0.5f32; spec.obs_dim as usize];
    let avail = vec![true; spec.n_actions as usize];
    // Valid arguments: a decision, or NaN Q-values when huge finite weights overflow a sum
    // (inf - inf); the fuzzer found such files, which is why `ActError::NonFiniteQ` exists.
    match policy.act(&mut state, 0, &obs, &avail, Some(0)) {
        Ok(d) => assert!(d.action < avail.len()),
        Err(e) => {
            // Integer arithmetic saturates: an int8 policy always decides.
            assert_eq!(policy.numeric_kind(), NumericKind::F32, "{e:?}");
            assert_eq!(e, runtime::ActError::NonFiniteQ);
        }
    }
    let _ = policy.act(&mut state, usize::MAX, &obs, &avail, Some(usize::MAX));
    if policy.numeric_kind().is_integer() {
        for extreme in [i16::MAX, i16::MIN] {
            let obs_q = vec![extreme; spec.obs_dim as usize];
            let d = policy
                .act_fixed(&mut state, 0, &obs_q, &avail, Some(0))
                .unwrap();
            assert!(d.action < avail.len());
        }
    }
    true
}

#[test]
fn random_bytes_never_panic() {
    let n = fuzz(
        "random bytes",
        LOADED,
        proptest::collection::vec(any::<u8>(), 0..600),
        |bytes| exercise(&bytes),
    );
    assert!(n >= 1);
}

/// Random bytes behind a valid magic, version, length and checksum: they reach the header
/// decoder and the table checks.
#[test]
fn random_headers_behind_a_valid_preamble_never_panic() {
    let strategy = (proptest::collection::vec(any::<u8>(), 0..400), any::<u16>());
    fuzz(
        "random sealed headers",
        LOADED,
        strategy,
        |(body, header_len)| {
            let mut bytes = b"APSW\x01\x00".to_vec();
            bytes.extend_from_slice(&header_len.to_le_bytes());
            let total = (16 + body.len()) as u32;
            bytes.extend_from_slice(&total.to_le_bytes());
            bytes.extend_from_slice(&[0; 4]);
            bytes.extend_from_slice(&body);
            reseal(&mut bytes);
            exercise(&bytes)
        },
    );
}

#[derive(Debug, Clone)]
enum Mutation {
    Flip(usize, u8),
    Set(usize, u8),
    Insert(usize, u8),
    Remove(usize),
    Truncate(usize),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 0u8..8).prop_map(|(p, b)| Mutation::Flip(p, b)),
        (any::<usize>(), any::<u8>()).prop_map(|(p, v)| Mutation::Set(p, v)),
        (any::<usize>(), any::<u8>()).prop_map(|(p, v)| Mutation::Insert(p, v)),
        any::<usize>().prop_map(Mutation::Remove),
        any::<usize>().prop_map(Mutation::Truncate),
    ]
}

/// Valid files (with and without the encoder) with 1–8 mutations; half of them resealed (new
/// length and checksum) so the mutation reaches the checks after the checksum.
#[test]
fn mutated_valid_files_never_panic() {
    let mut no_encoder = common::spec(4, 3, 2, 3, 0);
    no_encoder.features.intention_encoder = false;
    let no_encoder_f32 = runtime::testing::random_model(&no_encoder, 3).unwrap();
    let bases = [
        common::tiny_bytes(),
        quantize_int8_file(&common::tiny_bytes(), &Default::default()).unwrap(),
        quantize_int8_file(&no_encoder_f32, &Default::default()).unwrap(),
        no_encoder_f32,
    ];
    let strategy = (
        0..bases.len(),
        proptest::collection::vec(mutation(), 1..8),
        any::<bool>(),
    );
    fuzz(
        "mutated files",
        LOADED,
        strategy,
        |(base, mutations, seal)| {
            let mut b = bases[base].clone();
            for m in mutations {
                let len = b.len().max(1);
                match m {
                    Mutation::Flip(p, bit) => {
                        if let Some(x) = b.get_mut(p % len) {
                            *x ^= 1 << bit;
                        }
                    }
                    Mutation::Set(p, v) => {
                        if let Some(x) = b.get_mut(p % len) {
                            *x = v;
                        }
                    }
                    Mutation::Insert(p, v) => b.insert(p % (b.len() + 1), v),
                    Mutation::Remove(p) => {
                        if !b.is_empty() {
                            b.remove(p % len);
                        }
                    }
                    Mutation::Truncate(p) => b.truncate(p % len),
                }
            }
            if seal && b.len() >= 16 {
                let total = b.len() as u32;
                b[8..12].copy_from_slice(&total.to_le_bytes());
                reseal(&mut b);
            }
            exercise(&b)
        },
    );
}

/// Well-formed files of random small dimensions whose header, table and data length disagree
/// in random ways (or, when no edit is drawn and the length is exact, agree).
#[test]
fn inconsistent_headers_never_panic() {
    let strategy = (
        (0u32..5, 0u32..5, 0u32..4, 0u32..5, 0u32..5),
        any::<[bool; 3]>(),
        proptest::collection::vec((0usize..16, any::<u8>(), 0u32..12, 0u32..12), 0..3),
        prop_oneof![Just(None), (0usize..400).prop_map(Some)],
        prop_oneof![Just(0u8), 0u8..3],
    );
    fuzz(
        "inconsistent headers",
        LOADED,
        strategy,
        |((o, a, n, h, e), [la, ai, ie], edits, data_len, kind)| {
            let spec = ModelSpec {
                numeric_kind: NumericKind::F32,
                obs_dim: o,
                n_actions: a,
                n_agents: n,
                d_h: h,
                d_e: e,
                features: InputFeatures {
                    last_action: la,
                    agent_id: ai,
                    intention_encoder: ie,
                },
            };
            let mut header = spec.header();
            header.numeric_kind = kind;
            for (index, id, rows, cols) in edits {
                let entry = TensorEntry { id, rows, cols };
                match header.tensors.get_mut(index) {
                    Some(slot) => *slot = entry,
                    None => {
                        let _ = header.tensors.push(entry);
                    }
                }
            }
            // `None`: exactly as many values as the spec needs.
            let data_len = data_len.unwrap_or(spec.parameter_count() as usize);
            let data: Vec<f32> = (0..data_len).map(|k| (k as f32 * 0.1).cos()).collect();
            exercise(&write_raw(&header, &data).unwrap())
        },
    );
}

/// Random arguments to `act` on a valid policy: errors, never panics; a decision is always an
/// available action.
#[test]
fn random_act_arguments_never_panic() {
    let bytes = common::tiny_bytes();
    let policy = Policy::from_bytes(&bytes).unwrap();
    // Weighted towards valid arguments so both the refusals and the decisions get exercised.
    let value = || {
        prop_oneof![
            8 => -10.0f32..10.0,
            1 => Just(f32::NAN),
            1 => Just(f32::INFINITY),
            1 => Just(f32::MAX),
        ]
    };
    use proptest::collection::vec;
    let strategy = (
        prop_oneof![3 => vec(value(), 2..=2), 1 => vec(value(), 0..4)],
        prop_oneof![3 => vec(any::<bool>(), 3..=3), 1 => vec(any::<bool>(), 0..5)],
        0usize..3,
        proptest::option::of(0usize..4),
        0usize..5,
    );
    fuzz(
        "act arguments",
        "gave a decision",
        strategy,
        |(obs, avail, agent, last, q_len)| {
            let mut state = AgentState::<2>::new(&policy).unwrap();
            let mut q = vec![0.0; q_len];
            let results = [
                policy.act(&mut state, agent, &obs, &avail, last),
                policy.act_with_q_values(&mut state, agent, &obs, &avail, last, &mut q),
            ];
            let mut decided = false;
            for d in results.into_iter().flatten() {
                assert!(avail[d.action]);
                decided = true;
            }
            decided
        },
    );
}

/// Int8 files whose every requantisation pair, weight and bias is replaced by random or extreme
/// values (valid pairs, zero padding kept): the integer arithmetic saturates or wraps, never
/// panics, and always decides.
#[test]
fn int8_files_with_extreme_values_never_panic() {
    int8_file_with_extreme_values_never_panics(QuantizeOptions::default(), NumericKind::Int8);
    int8_file_with_extreme_values_never_panics(QuantizeOptions::COMPACT, NumericKind::Int8Compact);
    int8_file_with_extreme_values_never_panics(
        QuantizeOptions::INTERLEAVED,
        NumericKind::Int8Interleaved,
    );
}

fn int8_file_with_extreme_values_never_panics(options: QuantizeOptions, kind: NumericKind) {
    let spec = common::spec(6, 4, 3, 5, 3);
    let base =
        quantize_int8_file(&runtime::testing::random_model(&spec, 8).unwrap(), &options).unwrap();
    let int_spec = ModelSpec {
        numeric_kind: kind,
        ..spec
    };
    let layout: Vec<_> = {
        let mut at = base.len()
            - int_spec
                .tensor_table()
                .iter()
                .map(|&(id, s)| kind.tensor_bytes(id, s) as usize)
                .sum::<usize>();
        int_spec
            .tensor_table()
            .iter()
            .map(|&(id, s)| {
                let len = kind.tensor_bytes(id, s) as usize;
                at += len;
                (id, s, at - len)
            })
            .collect()
    };
    let word = || prop_oneof![Just(i32::MAX), Just(i32::MIN), Just(0), any::<i32>()];
    let strategy = (
        proptest::collection::vec((word(), 1i32..=62), 64),
        proptest::collection::vec(any::<u8>(), 64),
        proptest::collection::vec(word(), 64),
    );
    fuzz(
        "int8 extreme values",
        LOADED,
        strategy,
        |(pairs, weights, biases)| {
            let mut b = base.clone();
            let (mut p, mut w, mut q) = (
                pairs.iter().cycle(),
                weights.iter().cycle(),
                biases.iter().cycle(),
            );
            for &(id, shape, at) in &layout {
                let (rows, cols) = (shape.rows as usize, shape.cols as usize);
                if id.is_bias() {
                    for r in 0..rows {
                        let v = q.next().unwrap().to_le_bytes();
                        b[at + 4 * r..at + 4 * r + 4].copy_from_slice(&v);
                    }
                    continue;
                }
                let elem = kind.element_bytes(id);
                let stride = (cols * elem).div_ceil(4) * 4;
                for r in 0..rows {
                    let &(m, shift) = p.next().unwrap();
                    let m = m.checked_abs().unwrap_or(i32::MAX);
                    b[at + 8 * r..at + 8 * r + 4].copy_from_slice(&m.to_le_bytes());
                    b[at + 8 * r + 4..at + 8 * r + 8].copy_from_slice(&shift.to_le_bytes());
                    let row = at + 8 * rows + r * stride;
                    for k in 0..cols * elem {
                        // Row quads (kind 3) keep row r's element k elsewhere.
                        let at = if kind == NumericKind::Int8Interleaved {
                            at + 8 * rows + runtime::fixed::quad_offset(cols, r, k).0
                        } else {
                            row + k
                        };
                        b[at] = *w.next().unwrap();
                    }
                }
            }
            reseal(&mut b);
            assert!(exercise(&b), "valid pairs and padding must load");
            true
        },
    );
}

/// Random arguments to the integer entry points of an int8 policy.
#[test]
fn random_fixed_act_arguments_never_panic() {
    let bytes = quantize_int8_file(&common::tiny_bytes(), &Default::default()).unwrap();
    let policy = Policy::from_bytes(&bytes).unwrap();
    use proptest::collection::vec;
    let strategy = (
        prop_oneof![3 => vec(any::<i16>(), 2..=2), 1 => vec(any::<i16>(), 0..4)],
        prop_oneof![3 => vec(any::<bool>(), 3..=3), 1 => vec(any::<bool>(), 0..5)],
        0usize..3,
        proptest::option::of(0usize..4),
        0usize..5,
    );
    fuzz(
        "fixed act arguments",
        "gave a decision",
        strategy,
        |(obs, avail, agent, last, q_len)| {
            let mut state = AgentState::<2>::new(&policy).unwrap();
            let mut q = vec![0; q_len];
            let results = [
                policy.act_fixed(&mut state, agent, &obs, &avail, last),
                policy.act_fixed_with_q_values(&mut state, agent, &obs, &avail, last, &mut q),
            ];
            let mut decided = false;
            for d in results.into_iter().flatten() {
                assert!(avail[d.action]);
                decided = true;
            }
            decided
        },
    );
}
