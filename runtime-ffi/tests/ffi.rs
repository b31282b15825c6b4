//! The C interface called from Rust: storage tags, NULL and misaligned pointers, status codes,
//! and decisions equal to the runtime's.
#![allow(unsafe_code)]

use aps_runtime::*;
use runtime::format::{quantize_int8_file, InputFeatures, ModelSpec, NumericKind};
use runtime::{AgentState, Policy};

fn spec() -> ModelSpec {
    ModelSpec {
        numeric_kind: NumericKind::F32,
        obs_dim: 5,
        n_actions: 4,
        n_agents: 2,
        d_h: 8,
        d_e: 6,
        features: InputFeatures {
            last_action: true,
            agent_id: true,
            intention_encoder: true,
        },
    }
}

fn zeroed_policy() -> ApsPolicy {
    // SAFETY: `ApsPolicy` is plain `u64` words; all-zero is a valid (uninitialised) value.
    unsafe { std::mem::zeroed() }
}

fn zeroed_state() -> ApsAgentState {
    // SAFETY: as above.
    unsafe { std::mem::zeroed() }
}

#[test]
fn sizes_are_the_documented_ones() {
    assert_eq!(aps_policy_storage_size(), 1024);
    assert_eq!(aps_agent_state_size(), 552);
}

#[test]
fn uninitialised_storage_and_null_pointers_are_refused() {
    let p = zeroed_policy();
    let mut s = zeroed_state();
    let mut action = 0u32;
    // SAFETY: every pointer is valid or NULL as the functions allow.
    unsafe {
        assert_eq!(aps_agent_state_init(&p, &mut s), ApsStatus::BadStorage);
        assert_eq!(aps_agent_state_reset(&mut s), ApsStatus::BadStorage);
        let st = aps_act(
            &p,
            &mut s,
            0,
            std::ptr::null(),
            0,
            std::ptr::null(),
            0,
            -1,
            std::ptr::null_mut(),
            0,
            &mut action,
        );
        assert_eq!(st, ApsStatus::BadStorage);
        assert_eq!(
            aps_policy_load(std::ptr::null(), 0, &mut zeroed_policy()),
            ApsStatus::NullPointer
        );
        let bytes = [0u8; 4];
        assert_eq!(
            aps_policy_load(bytes.as_ptr(), 4, std::ptr::null_mut()),
            ApsStatus::NullPointer
        );
        let mut q = zeroed_policy();
        assert_eq!(
            aps_policy_load(bytes.as_ptr(), 4, &mut q),
            ApsStatus::Truncated
        );
        let bad = *b"XXXXXXXXXXXXXXXXXXXX";
        assert_eq!(
            aps_policy_load(bad.as_ptr(), bad.len(), &mut q),
            ApsStatus::BadMagic
        );
        // A failed load leaves the storage marked uninitialised.
        assert_eq!(aps_agent_state_init(&q, &mut s), ApsStatus::BadStorage);
        assert!(!aps_status_str(ApsStatus::BadMagic).is_null());
    }
}

/// Runs 10 decisions through the C interface and through the runtime (with the column
/// kernels on both sides when `columns`); asserts that all actions and Q-values match.
fn same_decisions(file: &[u8], fixed: bool, columns: bool) {
    let mut rust_storage = vec![0.0f32; Policy::from_bytes(file).unwrap().column_storage_len()];
    let mut c_storage = rust_storage.clone();
    let mut policy = Policy::from_bytes(file).unwrap();
    if columns {
        policy = policy.with_column_storage(&mut rust_storage).unwrap();
    }
    let mut reference = AgentState::<128>::new(&policy).unwrap();
    let mut p = zeroed_policy();
    let mut s = zeroed_state();
    // SAFETY: `file` and `c_storage` outlive `p`; the storage is ours.
    unsafe {
        assert_eq!(
            aps_policy_load(file.as_ptr(), file.len(), &mut p),
            ApsStatus::Ok
        );
        let mut unit = u32::MAX;
        assert_eq!(aps_policy_vector_unit(&p, &mut unit), ApsStatus::Ok);
        assert_eq!(unit, APS_VECTOR_UNIT_NONE);
        assert_eq!(
            aps_policy_vector_unit(&p, std::ptr::null_mut()),
            ApsStatus::NullPointer
        );
        if columns {
            let mut len = usize::MAX;
            assert_eq!(aps_policy_column_storage_len(&p, &mut len), ApsStatus::Ok);
            assert_eq!(len, c_storage.len());
            if len > 0 {
                // Too short: refused, nothing changes.
                assert_eq!(
                    aps_policy_use_columns(&mut p, c_storage.as_mut_ptr(), len - 1),
                    ApsStatus::ColumnStorageTooShort
                );
            }
            assert_eq!(
                aps_policy_use_columns(&mut p, c_storage.as_mut_ptr(), len),
                ApsStatus::Ok
            );
            // An f32 policy now reports the detected unit, an int8 one stays without.
            assert_eq!(aps_policy_vector_unit(&p, &mut unit), ApsStatus::Ok);
            let want = match (fixed, runtime::columns::VectorUnit::detected()) {
                (true, _) => APS_VECTOR_UNIT_NONE,
                (false, runtime::columns::VectorUnit::Baseline) => APS_VECTOR_UNIT_BASELINE,
                (false, runtime::columns::VectorUnit::Avx2) => APS_VECTOR_UNIT_AVX2,
                (false, runtime::columns::VectorUnit::Avx512) => APS_VECTOR_UNIT_AVX512,
            };
            assert_eq!(unit, want);
        }
        assert_eq!(aps_agent_state_init(&p, &mut s), ApsStatus::Ok);
        let mut info = ApsPolicyInfo::default();
        assert_eq!(aps_policy_info(&p, &mut info), ApsStatus::Ok);
        assert_eq!((info.obs_dim, info.n_actions, info.d_e), (5, 4, 6));
    }
    let mut last = None;
    for t in 0..10 {
        let obs: Vec<f32> = (0..5).map(|k| ((t * 5 + k) as f32 * 0.37).sin()).collect();
        let obs_q: Vec<i16> = obs
            .iter()
            .map(|&v| runtime::policy::observation_to_q12(v))
            .collect();
        let avail = [1u8, u8::from(t % 2 == 0), 1, 0];
        let mask: Vec<bool> = avail.iter().map(|&a| a != 0).collect();
        let mut action = 0u32;
        let raw_last = last.map_or(-1, |a: usize| a as i32);
        if fixed {
            let mut q = [0i32; 4];
            let mut q_ref = [0i32; 4];
            // SAFETY: valid pointers and lengths.
            let st = unsafe {
                aps_act_fixed(
                    &p,
                    &mut s,
                    1,
                    obs_q.as_ptr(),
                    5,
                    avail.as_ptr(),
                    4,
                    raw_last,
                    q.as_mut_ptr(),
                    4,
                    &mut action,
                )
            };
            assert_eq!(st, ApsStatus::Ok);
            let d = policy
                .act_fixed_with_q_values(&mut reference, 1, &obs_q, &mask, last, &mut q_ref)
                .unwrap();
            assert_eq!((action as usize, q), (d.action, q_ref));
        } else {
            let mut q = [0f32; 4];
            let mut q_ref = [0f32; 4];
            // SAFETY: valid pointers and lengths.
            let st = unsafe {
                aps_act(
                    &p,
                    &mut s,
                    1,
                    obs.as_ptr(),
                    5,
                    avail.as_ptr(),
                    4,
                    raw_last,
                    q.as_mut_ptr(),
                    4,
                    &mut action,
                )
            };
            assert_eq!(st, ApsStatus::Ok);
            let d = policy
                .act_with_q_values(&mut reference, 1, &obs, &mask, last, &mut q_ref)
                .unwrap();
            assert_eq!(action as usize, d.action);
            assert_eq!(q.map(f32::to_bits), q_ref.map(f32::to_bits));
        }
        last = Some(action as usize);
    }
}

#[test]
fn decisions_equal_the_runtime_for_both_kinds() {
    let f32_file = runtime::testing::random_model(&spec(), 3).unwrap();
    same_decisions(&f32_file, false, false);
    same_decisions(&f32_file, false, true);
    let int_file = quantize_int8_file(&f32_file, &Default::default()).unwrap();
    same_decisions(&int_file, true, false);
    // An int8 policy needs no column storage and keeps its kernels.
    same_decisions(&int_file, true, true);
}

#[test]
fn refusals_map_to_status_codes() {
    let f32_file = runtime::testing::random_model(&spec(), 3).unwrap();
    let mut p = zeroed_policy();
    let mut s = zeroed_state();
    let obs = [0.0f32; 5];
    let obs_q = [0i16; 5];
    let mut action = 0;
    // SAFETY: valid pointers and lengths (or NULL where allowed).
    unsafe {
        assert_eq!(
            aps_policy_load(f32_file.as_ptr(), f32_file.len(), &mut p),
            ApsStatus::Ok
        );
        assert_eq!(aps_agent_state_init(&p, &mut s), ApsStatus::Ok);
        let none = [0u8; 4];
        let all = [1u8; 4];
        let act = |s: &mut ApsAgentState, agent, avail: &[u8], last, a: &mut u32| {
            aps_act(
                &p,
                s,
                agent,
                obs.as_ptr(),
                5,
                avail.as_ptr(),
                avail.len(),
                last,
                std::ptr::null_mut(),
                0,
                a,
            )
        };
        assert_eq!(
            act(&mut s, 0, &none, -1, &mut action),
            ApsStatus::NoAvailableAction
        );
        assert_eq!(
            act(&mut s, 2, &all, -1, &mut action),
            ApsStatus::AgentIdOutOfRange
        );
        assert_eq!(
            act(&mut s, 0, &all, 4, &mut action),
            ApsStatus::LastActionOutOfRange
        );
        assert_eq!(
            act(&mut s, 0, &all[..3], -1, &mut action),
            ApsStatus::MaskLength
        );
        assert_eq!(act(&mut s, 0, &all, -1, &mut action), ApsStatus::Ok);
        let st = aps_act_fixed(
            &p,
            &mut s,
            0,
            obs_q.as_ptr(),
            5,
            all.as_ptr(),
            4,
            -1,
            std::ptr::null_mut(),
            0,
            &mut action,
        );
        assert_eq!(st, ApsStatus::NumericKindMismatch);
        let st = aps_act(
            &p,
            &mut s,
            0,
            obs.as_ptr(),
            5,
            all.as_ptr(),
            4,
            -1,
            std::ptr::null_mut(),
            0,
            std::ptr::null_mut(),
        );
        assert_eq!(st, ApsStatus::NullPointer);
        let nan = [f32::NAN; 5];
        let st = aps_act(
            &p,
            &mut s,
            0,
            nan.as_ptr(),
            5,
            all.as_ptr(),
            4,
            -1,
            std::ptr::null_mut(),
            0,
            &mut action,
        );
        assert_eq!(st, ApsStatus::NonFiniteObservation);
        // Misaligned observation pointer.
        let raw = [0u8; 64];
        let mis = raw
            .as_ptr()
            .wrapping_add(1 + (raw.as_ptr() as usize).wrapping_neg() % 4);
        let st = aps_act(
            &p,
            &mut s,
            0,
            mis.cast::<f32>(),
            5,
            all.as_ptr(),
            4,
            -1,
            std::ptr::null_mut(),
            0,
            &mut action,
        );
        assert_eq!(st, ApsStatus::InvalidArgument);
    }
}

/// The tag, hidden-state words and width of a state's storage (the first 66 words: the
/// numeric-kind byte that follows shares its word with padding, which is not compared).
fn state_words(s: &ApsAgentState) -> [u64; 66] {
    // SAFETY: `ApsAgentState` is 69 initialised-or-written `u64` words; the first 66 are the
    // tag, 128 `u32` hidden words and the width, all written by `aps_agent_state_init`.
    unsafe { std::ptr::read((s as *const ApsAgentState).cast::<[u64; 66]>()) }
}

/// `n` agents of a batch and their C arrays.
struct CBatchInputs {
    ids: Vec<u32>,
    obs: Vec<f32>,
    avail: Vec<u8>,
    last: Vec<i32>,
}

fn c_batch(n: usize, t: usize) -> CBatchInputs {
    CBatchInputs {
        ids: (0..n).map(|i| (i % 2) as u32).collect(),
        obs: (0..n * 5)
            .map(|k| ((t * 97 + k) as f32 * 0.37).sin())
            .collect(),
        avail: (0..n * 4)
            .map(|k| u8::from(k % 4 == 0 || !(k + t).is_multiple_of(3)))
            .collect(),
        last: vec![-1; n],
    }
}

/// Calls `aps_act_batch` on `states` (all `n` of them); returns the status and failed index.
///
/// # Safety
/// `p` is a loaded policy.
unsafe fn act_batch(
    p: &ApsPolicy,
    states: &mut [ApsAgentState],
    b: &CBatchInputs,
    q: Option<&mut [f32]>,
    actions: &mut [u32],
) -> (ApsStatus, usize) {
    let mut failed = 0usize;
    let (q_ptr, q_len) = match q {
        Some(q) => (q.as_mut_ptr(), q.len()),
        None => (std::ptr::null_mut(), 0),
    };
    // SAFETY: every array is valid for its length; `states` are ours.
    let st = unsafe {
        aps_act_batch(
            p,
            states.as_mut_ptr(),
            states.len(),
            b.ids.as_ptr(),
            b.obs.as_ptr(),
            b.obs.len(),
            b.avail.as_ptr(),
            b.avail.len(),
            b.last.as_ptr(),
            q_ptr,
            q_len,
            actions.as_mut_ptr(),
            &mut failed,
        )
    };
    (st, failed)
}

/// The batched C call equals one `aps_act` per slot bit for bit (actions, Q-values and the
/// states after), over several steps, for batches smaller and larger than a chunk.
#[test]
fn batch_call_equals_single_calls_for_both_kinds() {
    let f32_file = runtime::testing::random_model(&spec(), 4).unwrap();
    let int_file = quantize_int8_file(&f32_file, &Default::default()).unwrap();
    for file in [&f32_file, &int_file] {
        for n in [1, 3, APS_BATCH_CHUNK, APS_BATCH_CHUNK + 5, 70] {
            let mut p = zeroed_policy();
            // SAFETY: `file` outlives `p`; the storage is ours.
            unsafe {
                assert_eq!(
                    aps_policy_load(file.as_ptr(), file.len(), &mut p),
                    ApsStatus::Ok
                );
            }
            let init = |_| {
                let mut s = zeroed_state();
                // SAFETY: `p` is loaded; `s` is ours.
                assert_eq!(unsafe { aps_agent_state_init(&p, &mut s) }, ApsStatus::Ok);
                s
            };
            let mut batched: Vec<ApsAgentState> = (0..n).map(init).collect();
            let mut single: Vec<ApsAgentState> = (0..n).map(init).collect();
            let mut last = vec![-1i32; n];
            for t in 0..4 {
                let mut b = c_batch(n, t);
                b.last.clone_from(&last);
                let mut q = vec![f32::NAN; n * 4];
                let mut actions = vec![u32::MAX; n];
                // SAFETY: `p` is loaded.
                let (st, failed) =
                    unsafe { act_batch(&p, &mut batched, &b, Some(&mut q), &mut actions) };
                assert_eq!((st, failed), (ApsStatus::Ok, usize::MAX), "n {n} t {t}");
                for i in 0..n {
                    let mut q1 = [0.0f32; 4];
                    let mut a1 = 0u32;
                    // SAFETY: valid pointers and lengths.
                    let st = unsafe {
                        aps_act(
                            &p,
                            &mut single[i],
                            b.ids[i],
                            b.obs[i * 5..].as_ptr(),
                            5,
                            b.avail[i * 4..].as_ptr(),
                            4,
                            b.last[i],
                            q1.as_mut_ptr(),
                            4,
                            &mut a1,
                        )
                    };
                    assert_eq!(st, ApsStatus::Ok);
                    assert_eq!(actions[i], a1, "n {n} t {t} slot {i}");
                    let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
                    assert_eq!(
                        bits(&q[i * 4..(i + 1) * 4]),
                        bits(&q1),
                        "n {n} t {t} slot {i}"
                    );
                    assert_eq!(
                        state_words(&batched[i]),
                        state_words(&single[i]),
                        "n {n} t {t} slot {i}"
                    );
                }
                last = actions.iter().map(|&a| a as i32).collect();
            }
        }
    }
}

/// Refusals: wrong lengths, a bad slot in a later chunk, an uninitialised state; each leaves
/// every state unchanged, names the slot and writes no action.
#[test]
fn batch_refusals_name_the_slot_and_change_no_state() {
    let file = runtime::testing::random_model(&spec(), 5).unwrap();
    let mut p = zeroed_policy();
    // SAFETY: `file` outlives `p`; the storage is ours.
    unsafe {
        assert_eq!(
            aps_policy_load(file.as_ptr(), file.len(), &mut p),
            ApsStatus::Ok
        );
    }
    let n = APS_BATCH_CHUNK + 4;
    let mut states: Vec<ApsAgentState> = (0..n)
        .map(|_| {
            let mut s = zeroed_state();
            // SAFETY: `p` is loaded; `s` is ours.
            assert_eq!(unsafe { aps_agent_state_init(&p, &mut s) }, ApsStatus::Ok);
            s
        })
        .collect();
    let good = c_batch(n, 0);
    let mut actions = vec![u32::MAX; n];
    // Advance the states once so that "unchanged" is a real check.
    // SAFETY: `p` is loaded.
    let (st, _) = unsafe { act_batch(&p, &mut states, &good, None, &mut actions) };
    assert_eq!(st, ApsStatus::Ok);
    let before: Vec<[u64; 66]> = states.iter().map(state_words).collect();
    let untouched = |states: &[ApsAgentState]| {
        states
            .iter()
            .zip(&before)
            .all(|(s, b)| state_words(s) == *b)
    };
    actions.fill(u32::MAX);

    let mut bad = c_batch(n, 1);
    bad.ids[APS_BATCH_CHUNK + 2] = 2; // only 2 agents: slot 18 is refused, in the second chunk
                                      // SAFETY: `p` is loaded.
    let (st, failed) = unsafe { act_batch(&p, &mut states, &bad, None, &mut actions) };
    assert_eq!(
        (st, failed),
        (ApsStatus::AgentIdOutOfRange, APS_BATCH_CHUNK + 2)
    );
    let mut bad = c_batch(n, 1);
    bad.obs[3 * 5 + 1] = f32::NAN;
    // SAFETY: `p` is loaded.
    let (st, failed) = unsafe { act_batch(&p, &mut states, &bad, None, &mut actions) };
    assert_eq!((st, failed), (ApsStatus::NonFiniteObservation, 3));
    let mut bad = c_batch(n, 1);
    bad.avail[(n - 1) * 4..].fill(0);
    // SAFETY: `p` is loaded.
    let (st, failed) = unsafe { act_batch(&p, &mut states, &bad, None, &mut actions) };
    assert_eq!((st, failed), (ApsStatus::NoAvailableAction, n - 1));
    let mut bad = c_batch(n, 1);
    bad.last[5] = 4;
    // SAFETY: `p` is loaded.
    let (st, failed) = unsafe { act_batch(&p, &mut states, &bad, None, &mut actions) };
    assert_eq!((st, failed), (ApsStatus::LastActionOutOfRange, 5));

    // Wrong lengths: not about one slot.
    let mut short = c_batch(n, 1);
    short.obs.pop();
    // SAFETY: `p` is loaded.
    let (st, failed) = unsafe { act_batch(&p, &mut states, &short, None, &mut actions) };
    assert_eq!((st, failed), (ApsStatus::BatchLength, usize::MAX));
    let mut short = c_batch(n, 1);
    short.avail.push(1);
    // SAFETY: `p` is loaded.
    let (st, failed) = unsafe { act_batch(&p, &mut states, &short, None, &mut actions) };
    assert_eq!((st, failed), (ApsStatus::BatchLength, usize::MAX));
    let mut q = vec![0.0f32; n * 4 - 1];
    // SAFETY: `p` is loaded.
    let (st, failed) = unsafe { act_batch(&p, &mut states, &good, Some(&mut q), &mut actions) };
    assert_eq!((st, failed), (ApsStatus::BatchLength, usize::MAX));
    assert!(q.iter().all(|&v| v == 0.0));

    // An uninitialised state in the batch.
    // SAFETY: a bitwise copy of plain `u64` storage.
    let mut mixed: Vec<ApsAgentState> = states
        .iter()
        .map(|s| unsafe { std::ptr::read(s) })
        .collect();
    mixed[7] = zeroed_state();
    // SAFETY: `p` is loaded.
    let (st, failed) = unsafe { act_batch(&p, &mut mixed, &good, None, &mut actions) };
    assert_eq!((st, failed), (ApsStatus::BadStorage, 7));

    // NULL arrays.
    let mut failed = 0usize;
    // SAFETY: NULL where the function must refuse it.
    let st = unsafe {
        aps_act_batch(
            &p,
            states.as_mut_ptr(),
            n,
            std::ptr::null(),
            good.obs.as_ptr(),
            good.obs.len(),
            good.avail.as_ptr(),
            good.avail.len(),
            good.last.as_ptr(),
            std::ptr::null_mut(),
            0,
            actions.as_mut_ptr(),
            &mut failed,
        )
    };
    assert_eq!((st, failed), (ApsStatus::NullPointer, usize::MAX));

    assert!(untouched(&states), "no state changed");
    assert!(actions.iter().all(|&a| a == u32::MAX), "no action written");
    // The good batch still runs, and an empty batch is fine.
    // SAFETY: `p` is loaded.
    let (st, _) = unsafe { act_batch(&p, &mut states, &good, None, &mut actions) };
    assert_eq!(st, ApsStatus::Ok);
    // SAFETY: `p` is loaded.
    let (st, _) = unsafe { act_batch(&p, &mut [], &c_batch(0, 0), None, &mut []) };
    assert_eq!(st, ApsStatus::Ok);
    assert_eq!(
        // SAFETY: returns a static string.
        unsafe { std::ffi::CStr::from_ptr(aps_status_str(ApsStatus::BatchLength)) }
            .to_str()
            .unwrap(),
        "wrong batch array length"
    );
}
