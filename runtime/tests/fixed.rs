//! The integer path: the sigmoid table and the error bounds of σ/tanh, the kernels against
//! their one-row references, no floating point in `src/fixed.rs`, and int8 against f32 on
//! random models over synthetic episodes.

mod common;

use proptest::prelude::*;
use runtime::fixed::{self, dot4_i8, dot_i8, sigmoid_q15, tanh_q15, SIGMOID_Q24};
use runtime::format::{quantize_int8_file, quantize_int8_with, QuantizeOptions};
use runtime::testing::{random_model, SplitMix64};
use runtime::{ActError, AgentState, Policy};

fn exact_sigmoid_q15(x: i32) -> f64 {
    let v = f64::from(x) / 4096.0;
    32768.0 / (1.0 + (-v).exp())
}

fn exact_tanh_q15(x: i32) -> f64 {
    (f64::from(x) / 4096.0).tanh() * 32768.0
}

#[test]
fn sigmoid_table_is_the_rounded_exact_sigmoid() {
    for (k, &entry) in SIGMOID_Q24.iter().enumerate() {
        let x = k as f64 / 32.0;
        let want = (16_777_216.0 / (1.0 + (-x).exp())).round();
        assert_eq!(f64::from(entry), want, "entry {k}");
    }
    assert_eq!(SIGMOID_Q24.len(), 513);
}

/// Every Q.12 input in ±20 (327 681 values) plus the extremes; returns the max error in LSB.
fn max_error(f: fn(i32) -> i32, exact: fn(i32) -> f64) -> f64 {
    let inputs = (-20 * 4096..=20 * 4096).chain([i32::MIN, i32::MIN + 1, i32::MAX, -i32::MAX]);
    inputs
        .map(|x| (f64::from(f(x)) - exact(x)).abs())
        .fold(0.0, f64::max)
}

#[test]
fn sigmoid_error_is_at_most_one_lsb() {
    let err = max_error(sigmoid_q15, exact_sigmoid_q15);
    println!("sigmoid_q15: max error {err:.3} LSB of Q0.15");
    assert!(err <= 1.0, "sigmoid error {err} LSB");
}

#[test]
fn tanh_error_is_at_most_one_and_a_half_lsb() {
    let err = max_error(tanh_q15, exact_tanh_q15);
    println!("tanh_q15: max error {err:.3} LSB of Q0.15");
    assert!(err <= 1.5, "tanh error {err} LSB");
}

#[test]
fn sigmoid_and_tanh_are_monotone_and_symmetric() {
    let mut prev_s = sigmoid_q15(-20 * 4096);
    let mut prev_t = tanh_q15(-20 * 4096);
    for x in -20 * 4096..=20 * 4096 {
        let (s, t) = (sigmoid_q15(x), tanh_q15(x));
        assert!(s >= prev_s && t >= prev_t, "not monotone at {x}");
        assert_eq!(s + sigmoid_q15(-x), 32768, "σ(x) + σ(−x) at {x}");
        assert_eq!(t, -tanh_q15(-x), "tanh odd at {x}");
        (prev_s, prev_t) = (s, t);
    }
    assert_eq!(sigmoid_q15(0), 16384);
    assert_eq!(tanh_q15(0), 0);
}

#[test]
fn requantize_rounds_half_up_and_saturates() {
    // m / 2^shift = 0.5: 3 · 0.5 = 1.5 → 2, −3 · 0.5 = −1.5 → −1 (half towards +∞).
    assert_eq!(fixed::requantize(3, 1 << 30, 31), 2);
    assert_eq!(fixed::requantize(-3, 1 << 30, 31), -1);
    assert_eq!(fixed::requantize(i32::MAX, i32::MAX, 1), i32::MAX);
    assert_eq!(
        fixed::requantize(5, 1, 0),
        0,
        "shift 0 is refused on load and gives 0"
    );
    assert_eq!(fixed::requantize_wide(3, 1 << 30, 31), 2);
    assert_eq!(fixed::requantize_wide(i64::MAX, i32::MAX, 1), i32::MAX);
    assert_eq!(fixed::requantize_wide(i64::MIN, i32::MAX, 1), i32::MIN);
}

/// The integer module must not name a float type (the "no floating point in the integer hot
/// path" rule, checked on the source).
#[test]
fn the_integer_module_names_no_float_type() {
    for (name, src) in [
        ("fixed.rs", include_str!("../src/fixed.rs")),
        ("fixed_table.rs", include_str!("../src/fixed_table.rs")),
    ] {
        for word in ["f32", "f64", "libm", "as f"] {
            assert!(!src.contains(word), "{name} contains `{word}`");
        }
    }
}

proptest! {
    #[test]
    fn dot4_equals_four_dots(
        rows in proptest::collection::vec(proptest::collection::vec(any::<i8>(), 0..40), 4),
        x in proptest::collection::vec(any::<i16>(), 0..40),
    ) {
        let w = [&rows[0][..], &rows[1][..], &rows[2][..], &rows[3][..]];
        let four = dot4_i8(w, &x);
        let n = w.iter().map(|r| r.len()).min().unwrap_or(0);
        for k in 0..4 {
            prop_assert_eq!(four[k], dot_i8(&w[k][..n], &x));
        }
        let three = fixed::dot3_i8([w[0], w[1], w[2]], &x);
        let n3 = w[..3].iter().map(|r| r.len()).min().unwrap_or(0);
        for k in 0..3 {
            prop_assert_eq!(three[k], dot_i8(&w[k][..n3], &x));
        }
    }

    /// The three-row `i16` kernel equals one `dot_i16` per row, on aligned and unaligned
    /// byte views (the native-load path and the byte-decoding path).
    #[test]
    fn dot3_i16_equals_three_dots(
        rows in proptest::collection::vec(proptest::collection::vec(any::<i16>(), 0..40), 3),
        x in proptest::collection::vec(any::<i16>(), 0..40),
        offset in 0usize..2,
    ) {
        let n = rows.iter().map(Vec::len).min().unwrap_or(0).min(x.len());
        let bytes: Vec<Vec<u8>> = rows
            .iter()
            .map(|r| {
                let mut b = vec![0u8; offset];
                b.extend(r[..n].iter().flat_map(|v| v.to_le_bytes()));
                b
            })
            .collect();
        let views = [0, 1, 2].map(|k| fixed::I16Le::new(&bytes[k][offset..], n));
        let three = fixed::dot3_i16(views, &x);
        for k in 0..3 {
            let want: i64 = rows[k][..n].iter().zip(&x).map(|(&a, &b)| i64::from(a) * i64::from(b)).sum();
            prop_assert_eq!(three[k], want);
            prop_assert_eq!(fixed::dot_i16(views[k], &x), want);
        }
    }
}

proptest! {
    /// The 64-bit split requantisation equals the 128-bit reference everywhere (both paths of
    /// it: small sums and large shifts take the split, the rest the reference).
    #[test]
    fn requantize_wide_equals_the_128_bit_reference(
        acc in prop_oneof![
            -(1i64 << 46)..(1i64 << 46),
            -(1i64 << 40)..(1i64 << 40),
            any::<i64>(),
            Just((1i64 << 46) - 1),
            Just(-(1i64 << 46)),
        ],
        m in prop_oneof![0i32..=i32::MAX, Just(i32::MAX), Just(1 << 30), Just(0)],
        shift in 0u32..=64,
    ) {
        prop_assert_eq!(
            fixed::requantize_wide(acc, m, shift),
            fixed::requantize_wide_reference(acc, m, shift)
        );
    }
}

proptest! {
    /// The `i8` rows' requantisation (its high-word path for `shift ≥ 33` and the 64-bit path
    /// below) equals the 128-bit reference for every shift.
    #[test]
    fn requantize_equals_the_128_bit_reference(
        acc in prop_oneof![any::<i32>(), Just(i32::MAX), Just(i32::MIN), -4096i32..4096],
        m in prop_oneof![0i32..=i32::MAX, any::<i32>(), Just(i32::MAX), Just(i32::MIN), Just(1 << 30)],
        shift in 0u32..=64,
    ) {
        prop_assert_eq!(
            fixed::requantize(acc, m, shift),
            fixed::requantize_wide_reference(i64::from(acc), m, shift)
        );
    }
}

/// Synthetic episode inputs: smooth per-agent signals in [-1, 1] plus noise, random masks.
fn synthetic_step(
    rng: &mut SplitMix64,
    obs_dim: usize,
    n_actions: usize,
    agent: usize,
    t: usize,
) -> (Vec<f32>, Vec<bool>) {
    let obs = (0..obs_dim)
        .map(|k| {
            let phase = (k * 13 + agent * 7) as f32 * 0.1 + t as f32 * 0.3;
            0.8 * phase.sin() + 0.2 * rng.next_signed_unit()
        })
        .collect();
    let mut avail: Vec<bool> = (0..n_actions)
        .map(|_| !rng.next_u64().is_multiple_of(4))
        .collect();
    avail[(rng.next_u64() % n_actions as u64) as usize] = true;
    (obs, avail)
}

struct Agreement {
    steps: usize,
    agree: usize,
    max_dq: f32,
    max_dh: f32,
}

/// Runs the f32 and int8 policies side by side (the f32 policy's actions fed back).
fn compare(
    f32_file: &[u8],
    int_file: &[u8],
    episodes: usize,
    steps: usize,
    seed: u64,
) -> Agreement {
    let pf = Policy::from_bytes(f32_file).unwrap();
    let pq = Policy::from_bytes(int_file).unwrap();
    let spec = *pf.spec();
    let (obs_dim, n_actions, n_agents) = (
        spec.obs_dim as usize,
        spec.n_actions as usize,
        spec.n_agents as usize,
    );
    let mut rng = SplitMix64::new(seed);
    let mut out = Agreement {
        steps: 0,
        agree: 0,
        max_dq: 0.0,
        max_dh: 0.0,
    };
    for _ in 0..episodes {
        let mut sf: Vec<AgentState<64>> = (0..n_agents)
            .map(|_| AgentState::new(&pf).unwrap())
            .collect();
        let mut sq: Vec<AgentState<64>> = (0..n_agents)
            .map(|_| AgentState::new(&pq).unwrap())
            .collect();
        let mut last = vec![None; n_agents];
        for t in 0..steps {
            for agent in 0..n_agents {
                let (obs, avail) = synthetic_step(&mut rng, obs_dim, n_actions, agent, t);
                let (mut qf, mut qq) = (vec![0.0; n_actions], vec![0.0; n_actions]);
                let df = pf
                    .act_with_q_values(&mut sf[agent], agent, &obs, &avail, last[agent], &mut qf)
                    .unwrap();
                let dq = pq
                    .act_with_q_values(&mut sq[agent], agent, &obs, &avail, last[agent], &mut qq)
                    .unwrap();
                out.steps += 1;
                out.agree += usize::from(df.action == dq.action);
                for (a, b) in qf.iter().zip(&qq) {
                    out.max_dq = out.max_dq.max((a - b).abs());
                }
                let hf = sf[agent].hidden();
                let hq = sq[agent].hidden_q15();
                for (a, &b) in hf.iter().zip(hq) {
                    out.max_dh = out.max_dh.max((a - f32::from(b) / 32768.0).abs());
                }
                last[agent] = Some(df.action);
            }
        }
    }
    out
}

#[test]
fn int8_tracks_f32_on_random_models() {
    for (name, spec, seed) in [
        ("3m-sized", common::spec(75, 8, 3, 64, 64), 2026),
        ("bigger", common::spec(127, 10, 5, 64, 64), 7),
        ("small d_h", common::spec(30, 6, 2, 32, 16), 11),
        // More actions than the integer path's Q-value chunk (24): the second chunk too.
        ("30 actions", common::spec(40, 30, 2, 32, 16), 13),
    ] {
        let f32_file = random_model(&spec, seed).unwrap();
        let int_file = quantize_int8_file(&f32_file, &QuantizeOptions::default()).unwrap();
        let a = compare(&f32_file, &int_file, 4, 60, seed + 1);
        let agreement = a.agree as f64 / a.steps as f64;
        println!(
            "{name}: agreement {:.4} over {} steps, max |ΔQ| {:.4}, max |Δh| {:.4}",
            agreement, a.steps, a.max_dq, a.max_dh
        );
        assert!(agreement >= 0.99, "{name}: agreement {agreement}");
        assert!(a.max_dq < 0.05, "{name}: max |ΔQ| {}", a.max_dq);
        assert!(a.max_dh < 0.05, "{name}: max |Δh| {}", a.max_dh);
    }
}

#[test]
fn int16_recurrent_weights_drift_less_than_int8_ones() {
    let spec = common::spec(75, 8, 3, 64, 64);
    let f32_file = random_model(&spec, 2026).unwrap();
    let drift = |bits| {
        let q = quantize_int8_file(
            &f32_file,
            &QuantizeOptions {
                recurrent_bits: bits,
                compact_recurrent: false,
                row_quads: false,
            },
        )
        .unwrap();
        compare(&f32_file, &q, 4, 60, 99).max_dh
    };
    let (d16, d8) = (drift(16), drift(8));
    println!("max |Δh|: i16 W_hh {d16:.5}, i8 W_hh {d8:.5}");
    assert!(d16 < d8, "i16 {d16} vs i8 {d8}");
}

/// Numeric kind 2 (`W_hh` in `i8`) is kind 1 with 8 recurrent bits in half the recurrent
/// bytes: the same actions, Q.12 values and Q0.15 states, bit for bit, on the portable kernels
/// (and on the M4's, `firmware/run-qemu.sh int8-compact`).
#[test]
fn compact_kind_decides_like_eight_recurrent_bits_in_i16() {
    // (d_o, n_actions, n_agents, d_h, d_e), seed
    type Case = ((usize, usize, usize, usize, usize), u64);
    let cases: [Case; 3] = [
        ((75, 8, 3, 64, 64), 5),
        ((9, 4, 3, 7, 6), 2),
        ((80, 14, 8, 33, 16), 8),
    ];
    for (dims, seed) in cases {
        let d = |v: usize| u32::try_from(v).unwrap();
        let spec = common::spec(d(dims.0), d(dims.1), d(dims.2), d(dims.3), d(dims.4));
        let f32_file = random_model(&spec, seed).unwrap();
        let wide = quantize_int8_file(
            &f32_file,
            &QuantizeOptions {
                recurrent_bits: 8,
                compact_recurrent: false,
                row_quads: false,
            },
        )
        .unwrap();
        let compact = quantize_int8_file(&f32_file, &QuantizeOptions::COMPACT).unwrap();
        let d_h = dims.3;
        let saved = 3 * d_h * (fixed::row_stride(d_h, 2) - fixed::row_stride(d_h, 1));
        assert_eq!(wide.len() - compact.len(), saved, "{dims:?}");
        let (pw, pc) = (
            Policy::from_bytes(&wide).unwrap(),
            Policy::from_bytes(&compact).unwrap(),
        );
        assert_eq!(pc.numeric_kind(), runtime::format::NumericKind::Int8Compact);
        assert_same_decisions(&pw, &pc, dims, seed);
    }
}

/// Numeric kind 3 is kind 2 with the rows stored in quads: the same actions, Q.12 values and
/// Q0.15 states, bit for bit, on the portable twin of the M4's quad kernel (and on the M4,
/// `firmware/run-qemu.sh int8-interleaved`), including row counts that leave a partial quad,
/// odd column counts and an intention part that starts at an odd column (the scalar path).
#[test]
fn interleaved_kind_decides_like_the_compact_kind() {
    // (d_o, n_actions, n_agents, d_h, d_e), seed
    type Case = ((usize, usize, usize, usize, usize), u64);
    let cases: [Case; 5] = [
        ((75, 8, 3, 64, 64), 5),
        ((9, 4, 3, 7, 6), 2),
        ((80, 14, 8, 33, 16), 8),
        ((10, 5, 2, 13, 9), 4),
        ((127, 11, 5, 64, 64), 6),
    ];
    for (dims, seed) in cases {
        let d = |v: usize| u32::try_from(v).unwrap();
        let spec = common::spec(d(dims.0), d(dims.1), d(dims.2), d(dims.3), d(dims.4));
        let f32_file = random_model(&spec, seed).unwrap();
        let compact = quantize_int8_file(&f32_file, &QuantizeOptions::COMPACT).unwrap();
        let quads = quantize_int8_file(&f32_file, &QuantizeOptions::INTERLEAVED).unwrap();
        let (pc, pq) = (
            Policy::from_bytes(&compact).unwrap(),
            Policy::from_bytes(&quads).unwrap(),
        );
        assert_eq!(
            pq.numeric_kind(),
            runtime::format::NumericKind::Int8Interleaved
        );
        if dims.3 % 4 == 0 && dims.1 % 4 == 0 {
            // Whole quads: the same bytes, re-laid out.
            assert_eq!(compact.len(), quads.len(), "{dims:?}");
        }
        assert_same_decisions(&pc, &pq, dims, seed);
    }
}

/// Two integer policies of one model decide alike over 40 steps of synthetic observations:
/// actions, every Q.12 value and every Q0.15 state, bit for bit.
fn assert_same_decisions(
    pw: &Policy<'_>,
    pc: &Policy<'_>,
    dims: (usize, usize, usize, usize, usize),
    seed: u64,
) {
    {
        let n_agents = dims.2;
        let mut sw: Vec<AgentState<64>> = (0..n_agents)
            .map(|_| AgentState::new(pw).unwrap())
            .collect();
        let mut sc: Vec<AgentState<64>> = (0..n_agents)
            .map(|_| AgentState::new(pc).unwrap())
            .collect();
        let mut rng = SplitMix64::new(seed);
        let mut last = vec![None; n_agents];
        for t in 0..40 {
            for agent in 0..n_agents {
                let (obs, avail) = synthetic_step(&mut rng, dims.0, dims.1, agent, t);
                let obs_q: Vec<i16> = obs
                    .iter()
                    .map(|&v| runtime::policy::observation_to_q12(v))
                    .collect();
                let (mut qw, mut qc) = (vec![0i32; dims.1], vec![0i32; dims.1]);
                let dw = pw
                    .act_fixed_with_q_values(
                        &mut sw[agent],
                        agent,
                        &obs_q,
                        &avail,
                        last[agent],
                        &mut qw,
                    )
                    .unwrap();
                let dc = pc
                    .act_fixed_with_q_values(
                        &mut sc[agent],
                        agent,
                        &obs_q,
                        &avail,
                        last[agent],
                        &mut qc,
                    )
                    .unwrap();
                assert_eq!(
                    (dw.action, &qw),
                    (dc.action, &qc),
                    "{dims:?} t {t} agent {agent}"
                );
                assert_eq!(sw[agent].hidden_q15(), sc[agent].hidden_q15());
                last[agent] = Some(dc.action);
            }
        }
    }
}

#[test]
fn fixed_entry_point_equals_the_f32_boundary_conversion() {
    let spec = common::spec(75, 8, 3, 64, 64);
    let int_file =
        quantize_int8_file(&random_model(&spec, 5).unwrap(), &Default::default()).unwrap();
    let p = Policy::from_bytes(&int_file).unwrap();
    let mut a = AgentState::<64>::new(&p).unwrap();
    let mut b = AgentState::<64>::new(&p).unwrap();
    let mut rng = SplitMix64::new(3);
    for t in 0..20 {
        let (obs, avail) = synthetic_step(&mut rng, 75, 8, 1, t);
        let obs_q: Vec<i16> = obs
            .iter()
            .map(|&v| runtime::policy::observation_to_q12(v))
            .collect();
        let mut q = [0i32; 8];
        let d1 = p.act(&mut a, 1, &obs, &avail, None).unwrap();
        let d2 = p
            .act_fixed_with_q_values(&mut b, 1, &obs_q, &avail, None, &mut q)
            .unwrap();
        assert_eq!(d1.action, d2.action);
        assert_eq!(d1.q_value, runtime::policy::q12_to_f32(d2.q_value));
        assert_eq!(q[d2.action], d2.q_value);
        assert_eq!(a.hidden_q15(), b.hidden_q15());
    }
}

#[test]
fn kinds_do_not_mix() {
    let spec = common::spec(5, 3, 2, 4, 4);
    let f32_file = random_model(&spec, 1).unwrap();
    let int_file = quantize_int8_file(&f32_file, &Default::default()).unwrap();
    let pf = Policy::from_bytes(&f32_file).unwrap();
    let pq = Policy::from_bytes(&int_file).unwrap();
    let mut sf = AgentState::<8>::new(&pf).unwrap();
    let mut sq = AgentState::<8>::new(&pq).unwrap();
    let avail = [true; 3];
    assert!(matches!(
        pf.act_fixed(&mut sf, 0, &[0; 5], &avail, None),
        Err(ActError::NumericKindMismatch { .. })
    ));
    assert!(matches!(
        pq.act(&mut sf, 0, &[0.0; 5], &avail, None),
        Err(ActError::NumericKindMismatch { .. })
    ));
    assert!(matches!(
        pf.act(&mut sq, 0, &[0.0; 5], &avail, None),
        Err(ActError::NumericKindMismatch { .. })
    ));
    assert!(pq.act_fixed(&mut sq, 0, &[0; 5], &avail, None).is_ok());
    assert!(
        sf.hidden().iter().all(|&v| v == 0.0),
        "refused calls leave the state"
    );
}

#[test]
fn quantiser_is_deterministic_and_recurrent_bits_change_only_w_hh() {
    let spec = common::spec(9, 4, 3, 8, 6);
    let f32_file = random_model(&spec, 4).unwrap();
    let a = quantize_int8_file(&f32_file, &Default::default()).unwrap();
    let b = quantize_int8_file(&f32_file, &Default::default()).unwrap();
    assert_eq!(a, b);
    let eight_bits = QuantizeOptions {
        recurrent_bits: 8,
        compact_recurrent: false,
        row_quads: false,
    };
    let c = quantize_int8_file(&f32_file, &eight_bits).unwrap();
    assert_eq!(a.len(), c.len());
    assert_ne!(a, c);
    // An f32 file is required.
    assert_eq!(
        quantize_int8_file(&a, &Default::default()).unwrap_err(),
        runtime::WriteError::NumericKind
    );
    // The in-memory entry point writes the same bytes as the file one.
    let tensors = runtime::testing::random_tensors(&spec, 4);
    let get = |id| {
        tensors
            .iter()
            .find(|(t, _)| *t == id)
            .map(|(_, v)| v.as_slice())
            .unwrap()
    };
    use runtime::format::{F32Weights, LinearF32, TensorId as T};
    let lin = |w, b| LinearF32 {
        weight: get(w),
        bias: get(b),
    };
    let weights = F32Weights {
        input_encoder: Some(lin(T::InputEncoderWeight, T::InputEncoderBias)),
        intention: Some(lin(T::IntentionWeight, T::IntentionBias)),
        fc1: lin(T::Fc1Weight, T::Fc1Bias),
        gru_ih: lin(T::GruWeightIh, T::GruBiasIh),
        gru_hh: lin(T::GruWeightHh, T::GruBiasHh),
        fc2: lin(T::Fc2Weight, T::Fc2Bias),
    };
    assert_eq!(
        quantize_int8_with(&spec, &weights, &Default::default()).unwrap(),
        a
    );
    assert_eq!(runtime::format::quantize_int8(&spec, &weights).unwrap(), a);
}

/// The GRU's 32-bit `z · (h − n)` equals the saturating 64-bit [`fixed::mul_q15`] over its
/// whole domain's corners and a sweep inside it.
#[test]
fn gate_product_in_32_bits_equals_mul_q15_on_its_domain() {
    let zs = [0, 1, 2, 16_383, 16_384, 32_767, 32_768];
    let ds = [
        -65_536, -65_535, -32_769, -2, -1, 0, 1, 2, 32_768, 65_534, 65_535,
    ];
    for &z in &zs {
        for &d in &ds {
            assert_eq!(
                fixed::mul_q15_gate(z, d),
                fixed::mul_q15(z, d),
                "z {z} d {d}"
            );
        }
    }
    let mut rng = SplitMix64::new(17);
    for _ in 0..200_000 {
        let z = (rng.next_u64() % 32_769) as i32;
        let d = (rng.next_u64() % 131_072) as i32 - 65_536;
        assert_eq!(
            fixed::mul_q15_gate(z, d),
            fixed::mul_q15(z, d),
            "z {z} d {d}"
        );
    }
}
