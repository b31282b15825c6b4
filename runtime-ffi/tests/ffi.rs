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
    assert_eq!(aps_policy_storage_size(), 512);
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

/// Runs 10 decisions through the C interface and through the runtime; returns whether all
/// actions and Q-values matched.
fn same_decisions(file: &[u8], fixed: bool) {
    let policy = Policy::from_bytes(file).unwrap();
    let mut reference = AgentState::<128>::new(&policy).unwrap();
    let mut p = zeroed_policy();
    let mut s = zeroed_state();
    // SAFETY: `file` outlives `p`; the storage is ours.
    unsafe {
        assert_eq!(
            aps_policy_load(file.as_ptr(), file.len(), &mut p),
            ApsStatus::Ok
        );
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
    same_decisions(&f32_file, false);
    let int_file = quantize_int8_file(&f32_file, &Default::default()).unwrap();
    same_decisions(&int_file, true);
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
