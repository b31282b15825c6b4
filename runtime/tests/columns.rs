//! The column-major f32 kernels (`runtime::columns`, `F32Kernels::Columns`) against the
//! scalar reference: layer sums bit-identical to `kernels::linear` on random shapes (every
//! block size and remainder), the polynomial activations against f64, the GRU cell and whole
//! policies within 1e-5 with the same greedy actions (the trained 3m agent's recorded episode
//! and random models), batched decisions equal to single ones, and the storage API's errors.

mod common;

use common::{layer, le, spec, GruCase};
use proptest::prelude::*;
use runtime::columns::{self, ColumnLinear};
use runtime::float::F32Kernels;
use runtime::kernels::{self, F32Le, MatrixLe};
use runtime::testing::{random_model, SplitMix64};
use runtime::{AgentState, Batch, LoadError, Policy};

const TOLERANCE: f32 = 1e-5;

/// `W` `[rows][cols]` as `Wᵀ` `[cols][rows]`.
fn transpose(w: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0.0; rows * cols];
    for r in 0..rows {
        for j in 0..cols {
            t[j * rows + r] = w[r * cols + j];
        }
    }
    t
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Every output of a column-major layer has the reference's bits (the same sequential
    /// sum), for row counts covering the 32-, 8- and 1-row blocks and their remainders.
    #[test]
    fn layer_sums_equal_the_reference_bits(
        seed in any::<u64>(),
        rows in 1usize..100,
        cols in 1usize..160,
    ) {
        let (w, b, x) = layer(seed, rows, cols);
        let (wb, bb) = (le(&w), le(&b));
        let mut reference = vec![0.0; rows];
        kernels::linear(MatrixLe::new(&wb, rows, cols).unwrap(), F32Le::new(&bb).unwrap(), &x, &mut reference);
        let wt = transpose(&w, rows, cols);
        let layer = ColumnLinear::new(&wt, &b, rows).unwrap();
        let mut out = vec![0.0; rows];
        layer.forward(&x, &mut out);
        for r in 0..rows {
            prop_assert_eq!(out[r].to_bits(), reference[r].to_bits(), "row {}", r);
            prop_assert_eq!(layer.row_value(r, &x).to_bits(), reference[r].to_bits());
        }
    }

    /// The GRU cell within 1e-5 of the reference cell.
    #[test]
    fn gru_cell_is_close_to_the_reference(
        seed in any::<u64>(),
        units in 1usize..80,
        input in 1usize..90,
    ) {
        let case = GruCase::new(seed, units, input);
        let mut reference = vec![0.0; units];
        kernels::gru_cell(&case.params(units, input), &case.x, &case.h, &mut reference);
        let (ih_t, hh_t) = (transpose(&case.w_ih, 3 * units, input), transpose(&case.w_hh, 3 * units, units));
        let ih = ColumnLinear::new(&ih_t, &case.b_ih, 3 * units).unwrap();
        let hh = ColumnLinear::new(&hh_t, &case.b_hh, 3 * units).unwrap();
        let mut out = vec![0.0; units];
        columns::gru_cell(&ih, &hh, &case.x, &case.h, &mut out);
        for u in 0..units {
            prop_assert!((out[u] - reference[u]).abs() <= TOLERANCE, "unit {}: {} vs {}", u, out[u], reference[u]);
        }
    }
}

/// `columns::exp` builds `2^n` from the rounding constant's bits; that gives the bits of the
/// plain `n as i32` construction on every input (every 97th f32 bit pattern, both signs, and
/// the clamping edges), so the step's bits did not change with it.
#[test]
fn exp_exponent_from_bits_equals_the_integer_conversion() {
    fn exp_by_cast(x: f32) -> f32 {
        let x = x.clamp(-87.0, 88.0);
        const ROUND: f32 = 12_582_912.0;
        let n = (x * core::f32::consts::LOG2_E + ROUND) - ROUND;
        let r = (x - n * 0.693_145_75) - n * 1.428_606_8e-6;
        let p = 1.0
            + r * (1.0
                + r * (0.5
                    + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
        f32::from_bits(((n as i32 + 127) as u32) << 23) * p
    }
    let edges = [
        -87.0f32, 88.0, -86.999, 87.999, 0.0, -0.0, 1e-30, -1e-30, 0.5, -0.5,
    ];
    let patterns = (0..u32::MAX / 1009).map(|i| f32::from_bits(i * 1009));
    let mut checked = 0u32;
    for x in edges.into_iter().chain(patterns) {
        if x.is_nan() {
            assert!(columns::exp(x).is_nan());
            continue;
        }
        assert_eq!(
            columns::exp(x).to_bits(),
            exp_by_cast(x).to_bits(),
            "x = {x:e}"
        );
        checked += 1;
    }
    assert!(checked > 4_000_000);
}

/// `columns::exp` within 2.5 ε relative (3e-7) of `e^x` (f64) over its range, and saturating outside it;
/// `sigmoid`/`tanh` within 2.5e-7 of libm's everywhere the GRU meets them.
#[test]
fn activations_are_accurate() {
    let mut worst_ulp = 0.0f64;
    let mut x = -87.0f32;
    while x <= 88.0 {
        let exact = f64::from(x).exp();
        let got = f64::from(columns::exp(x));
        let eps = f64::from(f32::EPSILON) * exact.abs();
        worst_ulp = worst_ulp.max((got - exact).abs() / eps);
        x += 0.001_3;
    }
    assert!(worst_ulp <= 2.5, "exp: {worst_ulp} ε");
    assert!(columns::exp(-200.0) > 0.0 && columns::exp(-200.0) < 1e-37);
    assert!(columns::exp(200.0).is_finite());
    assert!(columns::exp(f32::NAN).is_nan());
    let mut worst = 0.0f32;
    let mut x = -30.0f32;
    while x <= 30.0 {
        worst = worst.max((columns::sigmoid(x) - kernels::sigmoid(x)).abs());
        worst = worst.max((columns::tanh(x) - kernels::tanh(x)).abs());
        x += 0.000_7;
    }
    assert!(worst <= 2.5e-7, "sigmoid/tanh: {worst}");
    assert_eq!(columns::sigmoid(200.0), 1.0);
    assert_eq!(columns::tanh(100.0), 1.0);
    assert_eq!(columns::tanh(-100.0), -1.0);
    println!("exp: {worst_ulp:.2} ε relative; sigmoid/tanh vs libm: {worst:e}");
}

/// Storage of `policy.column_storage_len()` f32, filled.
fn with_columns<'s>(policy: Policy<'s>, storage: &'s mut Vec<f32>) -> Policy<'s> {
    *storage = vec![0.0; policy.column_storage_len()];
    policy.with_column_storage(storage).unwrap()
}

/// The trained 3m agent on the firmware's recorded episode: the recorded and the reference's
/// actions, Q and h within 1e-5.
#[test]
fn columns_take_the_recorded_actions_of_the_trained_agent() {
    let weights = common::firmware_weights();
    let policy = Policy::from_bytes(&weights).unwrap();
    let mut storage = Vec::new();
    let fast = with_columns(policy, &mut storage);
    assert_eq!(fast.f32_kernels(), Some(F32Kernels::Columns));
    let pair =
        common::replay_firmware_episode(fast, policy.with_f32_kernels(F32Kernels::Reference));
    common::assert_within(&pair, TOLERANCE, "trained 3m agent, recorded episode");
}

/// Random models (3m-sized, bigger, odd, small), closed loop: identical actions, Q and h
/// within 1e-5.
#[test]
fn columns_take_the_reference_actions_on_random_models() {
    for (k, s) in common::closed_loop_specs().into_iter().enumerate() {
        let bytes = random_model(&s, 100 + k as u64).unwrap();
        let policy = Policy::from_bytes(&bytes).unwrap();
        let mut storage = Vec::new();
        let fast = with_columns(policy, &mut storage);
        let reference = policy.with_f32_kernels(F32Kernels::Reference);
        let pair = common::closed_loop(&s, fast, reference, 2026 + k as u64);
        common::assert_within(&pair, TOLERANCE, &format!("{s:?}"));
    }
}

/// Models without the intention encoder, the previous action or the agent id: the same.
#[test]
fn columns_follow_every_input_layout() {
    for (k, (last_action, agent_id, intention_encoder)) in [
        (false, false, false),
        (true, false, false),
        (false, true, true),
    ]
    .into_iter()
    .enumerate()
    {
        let mut s = spec(21, 6, 3, 40, 12);
        s.features = runtime::format::InputFeatures {
            last_action,
            agent_id,
            intention_encoder,
        };
        let bytes = random_model(&s, 7 + k as u64).unwrap();
        let policy = Policy::from_bytes(&bytes).unwrap();
        let mut storage = Vec::new();
        let fast = with_columns(policy, &mut storage);
        let reference = policy.with_f32_kernels(F32Kernels::Reference);
        let pair = common::closed_loop(&s, fast, reference, 99 + k as u64);
        common::assert_within(&pair, TOLERANCE, &format!("{s:?}"));
    }
}

/// `act_batch` on a column policy equals one `act_with_q_values` per slot, bit for bit.
#[test]
fn batched_column_decisions_equal_single_ones() {
    let s = spec(75, 8, 3, 64, 64);
    let bytes = random_model(&s, 5).unwrap();
    let mut storage = Vec::new();
    let policy = with_columns(Policy::from_bytes(&bytes).unwrap(), &mut storage);
    let n = 70;
    let mut rng = SplitMix64::new(3);
    let ids: Vec<usize> = (0..n).map(|i| i % 3).collect();
    let obs: Vec<f32> = (0..n * 75).map(|_| rng.next_signed_unit()).collect();
    let avail: Vec<bool> = (0..n * 8).map(|i| i % 8 != 3).collect();
    let last: Vec<Option<usize>> = (0..n).map(|i| (i % 4 != 0).then_some(i % 8)).collect();
    let mut batch_states: Vec<AgentState<64>> =
        (0..n).map(|_| AgentState::new(&policy).unwrap()).collect();
    let mut single_states = batch_states.clone();
    let (mut actions, mut q) = (vec![0; n], vec![0.0; n * 8]);
    for _ in 0..3 {
        let batch = Batch {
            agent_ids: &ids,
            obs: &obs,
            avail: &avail,
            last_actions: &last,
        };
        policy
            .act_batch(&mut batch_states, &batch, &mut actions, Some(&mut q))
            .unwrap();
        for i in 0..n {
            let mut qi = vec![0.0; 8];
            let d = policy
                .act_with_q_values(
                    &mut single_states[i],
                    ids[i],
                    &obs[i * 75..(i + 1) * 75],
                    &avail[i * 8..(i + 1) * 8],
                    last[i],
                    &mut qi,
                )
                .unwrap();
            assert_eq!(d.action, actions[i]);
            let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&qi), bits(&q[i * 8..(i + 1) * 8]));
            assert_eq!(
                bits(single_states[i].hidden()),
                bits(batch_states[i].hidden())
            );
        }
    }
}

/// `act` (no Q out) picks the same action and value as `act_with_q_values`.
#[test]
fn act_without_q_values_agrees() {
    let s = spec(30, 9, 3, 33, 17);
    let bytes = random_model(&s, 11).unwrap();
    let mut storage = Vec::new();
    let policy = with_columns(Policy::from_bytes(&bytes).unwrap(), &mut storage);
    let mut rng = SplitMix64::new(4);
    let (mut a, mut b): (AgentState<64>, AgentState<64>) = (
        AgentState::new(&policy).unwrap(),
        AgentState::new(&policy).unwrap(),
    );
    let avail = [true, false, true, true, true, false, true, true, true];
    let mut last = None;
    for t in 0..20 {
        let obs: Vec<f32> = (0..30).map(|_| rng.next_signed_unit()).collect();
        let d = policy.act(&mut a, t % 3, &obs, &avail, last).unwrap();
        let mut q = [0.0; 9];
        let e = policy
            .act_with_q_values(&mut b, t % 3, &obs, &avail, last, &mut q)
            .unwrap();
        assert_eq!(
            (d.action, d.q_value.to_bits()),
            (e.action, e.q_value.to_bits())
        );
        last = Some(d.action);
    }
}

/// Too short a storage is refused with the lengths; an int8 policy is returned unchanged; a
/// policy without storage cannot be switched to the column kernels.
#[test]
fn column_storage_is_checked() {
    let s = spec(5, 4, 2, 8, 6);
    let bytes = random_model(&s, 1).unwrap();
    let policy = Policy::from_bytes(&bytes).unwrap();
    let needed = policy.column_storage_len();
    // The weights once more, each column and bias padded to 16 elements, a header and slack:
    // here 5 layers (no encoder) of at most 15 padding elements per column and bias.
    let weights = (policy.weight_bytes() / 4) as usize;
    assert!(needed >= weights + 16, "{needed} vs {weights}");
    assert!(
        needed <= weights + 16 + 15 * (8 + 10 + 3 + 1) * 4,
        "{needed} vs {weights}"
    );
    let mut short = vec![0.0f32; needed - 1];
    match policy.with_column_storage(&mut short) {
        Err(LoadError::ColumnStorageTooShort { needed: n, actual }) => {
            assert_eq!((n, actual), (needed, needed - 1));
        }
        other => panic!("expected ColumnStorageTooShort, got {other:?}"),
    }
    assert!(short.iter().all(|&v| v == 0.0), "nothing written");
    assert_eq!(
        policy.with_f32_kernels(F32Kernels::Columns).f32_kernels(),
        Some(F32Kernels::DEFAULT)
    );
    let mut storage = vec![0.0f32; needed + 3];
    let fast = policy.with_column_storage(&mut storage).unwrap();
    assert_eq!(fast.f32_kernels(), Some(F32Kernels::Columns));
    // Switching away and back keeps the storage.
    let back = fast
        .with_f32_kernels(F32Kernels::Reference)
        .with_f32_kernels(F32Kernels::Columns);
    assert_eq!(back.f32_kernels(), Some(F32Kernels::Columns));
    let q = runtime::format::quantize_int8_file(&bytes, &Default::default()).unwrap();
    let int8 = Policy::from_bytes(&q).unwrap();
    assert_eq!(int8.column_storage_len(), 0);
    let mut none: Vec<f32> = Vec::new();
    let int8 = int8.with_column_storage(&mut none).unwrap();
    assert_eq!(int8.f32_kernels(), None);
}

/// Storage filled by `fill_column_storage` and handed back shared runs exactly as
/// `with_column_storage`; a changed or foreign storage is refused with the first difference.
#[test]
fn filled_storage_is_checked_before_use() {
    let s = spec(30, 9, 3, 33, 17);
    let bytes = random_model(&s, 12).unwrap();
    let policy = Policy::from_bytes(&bytes).unwrap();
    let mut filled = vec![0.0f32; policy.column_storage_len()];
    policy.fill_column_storage(&mut filled).unwrap();
    let mut direct = Vec::new();
    let a = with_columns(policy, &mut direct);
    let b = policy.with_filled_column_storage(&filled).unwrap();
    assert_eq!(b.f32_kernels(), Some(F32Kernels::Columns));
    let pair = common::closed_loop(&s, b, a, 5);
    assert_eq!((pair.max_dq, pair.max_dh), (0.0, 0.0), "bit-identical");
    drop(pair);
    // Filled at another address, the layers may start elsewhere; they hold the same values.
    let layers = |v: &[f32]| v[v[0].to_bits() as usize..].to_vec();
    let (start, direct_start) = (filled[0].to_bits() as usize, direct[0].to_bits() as usize);
    assert!((1..=16).contains(&start) && (1..=16).contains(&direct_start));
    assert_eq!(
        filled.as_ptr().wrapping_add(start) as usize % 64,
        0,
        "layers on a line"
    );
    let tail = filled.len() - 16;
    assert_eq!(layers(&filled)[..tail], layers(&direct)[..tail]);
    // A copy at another address (its layers perhaps unaligned) runs exactly as the original.
    let copy = filled.clone();
    let c = policy.with_filled_column_storage(&copy).unwrap();
    let pair = common::closed_loop(&s, c, b, 5);
    assert_eq!((pair.max_dq, pair.max_dh), (0.0, 0.0), "bit-identical");
    drop(pair);
    let mut no_header = filled.clone();
    no_header[0] = 0.0;
    assert!(matches!(
        policy.with_filled_column_storage(&no_header),
        Err(LoadError::ColumnStorageMismatch { index: 0 })
    ));

    let mut changed = filled.clone();
    changed[1234] = f32::from_bits(changed[1234].to_bits() ^ 1);
    match policy.with_filled_column_storage(&changed) {
        Err(LoadError::ColumnStorageMismatch { index }) => assert_eq!(index, 1234),
        other => panic!("expected ColumnStorageMismatch, got {other:?}"),
    }
    let other = random_model(&s, 13).unwrap();
    let other = Policy::from_bytes(&other).unwrap();
    match other.with_filled_column_storage(&filled) {
        Err(LoadError::ColumnStorageMismatch { index }) => assert_eq!(index, start),
        other => panic!("expected ColumnStorageMismatch, got {other:?}"),
    }
    assert!(matches!(
        policy.with_filled_column_storage(&filled[..10]),
        Err(LoadError::ColumnStorageTooShort { .. })
    ));
    let mut short = vec![0.0f32; 3];
    assert!(matches!(
        policy.fill_column_storage(&mut short),
        Err(LoadError::ColumnStorageTooShort { .. })
    ));
    assert_eq!(short, [0.0; 3], "nothing written");
}

/// One batch of `n` slots of `spec` (ids, observations, masks, previous actions) from `seed`.
fn batch_inputs(
    s: &runtime::format::ModelSpec,
    n: usize,
    seed: u64,
) -> (Vec<usize>, Vec<f32>, Vec<bool>, Vec<Option<usize>>) {
    let (d_o, a) = (s.obs_dim as usize, s.n_actions as usize);
    let mut rng = SplitMix64::new(seed);
    let ids = (0..n).map(|i| i % s.n_agents as usize).collect();
    let obs = (0..n * d_o).map(|_| 2.0 * rng.next_signed_unit()).collect();
    let avail = (0..n * a).map(|i| i % a != 1 || i % 3 == 0).collect();
    let last = (0..n).map(|i| (i % 5 != 0).then_some(i % a)).collect();
    (ids, obs, avail, last)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// On every vector unit this processor has, single decisions and `act_batch` (grouped in
    /// fours on AVX2 / AVX-512F, with any remainder) give the baseline's bits: Q-values,
    /// actions and hidden states, over three steps, for shapes whose sizes hit every block
    /// size (64, 32, 16, 8, 1 outputs) and remainder.
    #[test]
    fn every_vector_unit_gives_the_baseline_bits(
        seed in any::<u64>(),
        obs in 1u32..90,
        actions in 2u32..12,
        agents in 1u32..5,
        d_h in 1u32..70,
        d_e in 1u32..40,
        n in 1usize..23,
    ) {
        let s = spec(obs, actions, agents, d_h, d_e);
        let bytes = random_model(&s, seed).unwrap();
        let mut storage = Vec::new();
        let columns = with_columns(Policy::from_bytes(&bytes).unwrap(), &mut storage);
        let a = actions as usize;
        let baseline = columns.with_vector_unit(columns::VectorUnit::Baseline);
        let (ids, obs_all, avail, last) = batch_inputs(&s, n, seed ^ 1);
        let batch = Batch { agent_ids: &ids, obs: &obs_all, avail: &avail, last_actions: &last };
        let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
        let mut want_states: Vec<AgentState<128>> =
            (0..n).map(|_| AgentState::new(&baseline).unwrap()).collect();
        let mut want_q = vec![vec![0.0; a]; n];
        let mut want_actions = vec![vec![0; n]; 3];
        for step in 0..3 {
            for i in 0..n {
                let d = baseline
                    .act_with_q_values(
                        &mut want_states[i], ids[i], &obs_all[i * obs as usize..(i + 1) * obs as usize],
                        &avail[i * a..(i + 1) * a], last[i], &mut want_q[i],
                    )
                    .unwrap();
                want_actions[step][i] = d.action;
            }
        }
        for unit in columns::VectorUnit::ALL.into_iter().filter(|u| u.available() == *u) {
            let policy = columns.with_vector_unit(unit);
            prop_assert_eq!(policy.vector_unit(), Some(unit));
            let mut states: Vec<AgentState<128>> =
                (0..n).map(|_| AgentState::new(&policy).unwrap()).collect();
            let (mut got_actions, mut q) = (vec![0; n], vec![0.0; n * a]);
            for step in 0..3 {
                policy.act_batch(&mut states, &batch, &mut got_actions, Some(&mut q)).unwrap();
                prop_assert_eq!(&got_actions, &want_actions[step], "{:?} step {}", unit, step);
            }
            for i in 0..n {
                prop_assert_eq!(bits(&q[i * a..(i + 1) * a]), bits(&want_q[i]), "{:?} slot {}", unit, i);
                prop_assert_eq!(bits(states[i].hidden()), bits(want_states[i].hidden()));
            }
        }
    }
}

/// `with_vector_unit` reports what runs: the detected unit after `with_column_storage`, the
/// baseline for a unit the processor lacks, and `None` off the column kernels.
#[test]
fn the_vector_unit_is_reported() {
    let s = spec(12, 4, 2, 16, 8);
    let bytes = random_model(&s, 2).unwrap();
    let policy = Policy::from_bytes(&bytes).unwrap();
    assert_eq!(policy.vector_unit(), None);
    let mut storage = Vec::new();
    let columns = with_columns(policy, &mut storage);
    assert_eq!(columns.vector_unit(), Some(columns::VectorUnit::detected()));
    for unit in columns::VectorUnit::ALL {
        assert_eq!(
            columns.with_vector_unit(unit).vector_unit(),
            Some(unit.available())
        );
    }
    assert_eq!(
        columns.with_f32_kernels(F32Kernels::Lanes).vector_unit(),
        None
    );
}
