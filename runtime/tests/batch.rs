//! `Policy::act_batch`: `N` decisions in one call equal `N` single calls bit for bit (actions,
//! Q-values, new states) for both numeric kinds and both f32 kernels; arrays of the wrong
//! length and bad slots are refused before any state changes.

use runtime::float::F32Kernels;
use runtime::format::{quantize_int8_file, InputFeatures, ModelSpec, NumericKind};
use runtime::testing::{random_model, SplitMix64};
use runtime::{ActError, AgentState, Batch, BatchError, BatchPart, Policy};

fn spec() -> ModelSpec {
    ModelSpec {
        numeric_kind: NumericKind::F32,
        obs_dim: 11,
        n_actions: 5,
        n_agents: 3,
        d_h: 16,
        d_e: 9,
        features: InputFeatures {
            last_action: true,
            agent_id: true,
            intention_encoder: true,
        },
    }
}

/// The batch's inputs, owned: `n` slots over `n_agents` agent ids.
#[derive(Clone)]
struct Inputs {
    agent_ids: Vec<usize>,
    obs: Vec<f32>,
    avail: Vec<bool>,
    last_actions: Vec<Option<usize>>,
}

impl Inputs {
    fn random(rng: &mut SplitMix64, s: &ModelSpec, n: usize) -> Self {
        let (d_o, n_a) = (s.obs_dim as usize, s.n_actions as usize);
        let avail = (0..n * n_a)
            .map(|k| k % n_a == 0 || rng.next_signed_unit() > -0.3)
            .collect();
        Inputs {
            agent_ids: (0..n).map(|i| i % s.n_agents as usize).collect(),
            obs: (0..n * d_o).map(|_| rng.next_signed_unit() * 2.0).collect(),
            avail,
            last_actions: vec![None; n],
        }
    }

    fn batch(&self) -> Batch<'_> {
        Batch {
            agent_ids: &self.agent_ids,
            obs: &self.obs,
            avail: &self.avail,
            last_actions: &self.last_actions,
        }
    }
}

fn states<const H: usize>(policy: &Policy<'_>, n: usize) -> Vec<AgentState<H>> {
    (0..n).map(|_| AgentState::new(policy).unwrap()).collect()
}

/// Several steps of `n` slots through `act_batch` and through single calls on a copy of the
/// states: identical actions, Q bits and states after every step.
fn batch_equals_single_calls(policy: &Policy<'_>, n: usize, seed: u64) {
    let s = policy.spec();
    let (d_o, n_a) = (s.obs_dim as usize, s.n_actions as usize);
    let mut rng = SplitMix64::new(seed);
    let mut batched: Vec<AgentState<16>> = states(policy, n);
    let mut single = batched.clone();
    let mut inputs = Inputs::random(&mut rng, s, n);
    for step in 0..6 {
        let mut actions = vec![usize::MAX; n];
        let mut q = vec![f32::NAN; n * n_a];
        policy
            .act_batch(&mut batched, &inputs.batch(), &mut actions, Some(&mut q))
            .unwrap();
        // Without Q-values: the same actions (and the same states, checked via a copy).
        let mut no_q_states = single.clone();
        let mut no_q_actions = vec![usize::MAX; n];
        policy
            .act_batch(&mut no_q_states, &inputs.batch(), &mut no_q_actions, None)
            .unwrap();
        assert_eq!(no_q_actions, actions);
        for i in 0..n {
            let mut q1 = vec![0.0f32; n_a];
            let d = policy
                .act_with_q_values(
                    &mut single[i],
                    inputs.agent_ids[i],
                    &inputs.obs[i * d_o..(i + 1) * d_o],
                    &inputs.avail[i * n_a..(i + 1) * n_a],
                    inputs.last_actions[i],
                    &mut q1,
                )
                .unwrap();
            assert_eq!(actions[i], d.action, "step {step} slot {i}");
            let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&q[i * n_a..(i + 1) * n_a]),
                bits(&q1),
                "step {step} slot {i}"
            );
            assert_eq!(batched[i], single[i], "step {step} slot {i}");
            assert_eq!(no_q_states[i], single[i], "step {step} slot {i}");
        }
        let next = Inputs::random(&mut rng, s, n);
        inputs.obs = next.obs;
        inputs.avail = next.avail;
        inputs.last_actions = actions.iter().map(|&a| Some(a)).collect();
    }
}

#[test]
fn batch_equals_single_calls_for_both_kinds_and_kernels() {
    let bytes = random_model(&spec(), 5).unwrap();
    let f32_policy = Policy::from_bytes(&bytes).unwrap();
    let int8_bytes = quantize_int8_file(&bytes, &Default::default()).unwrap();
    let int8_policy = Policy::from_bytes(&int8_bytes).unwrap();
    for n in [0, 1, 3, 7, 64] {
        for kernels in [F32Kernels::Reference, F32Kernels::Lanes] {
            batch_equals_single_calls(&f32_policy.with_f32_kernels(kernels), n, n as u64);
        }
        batch_equals_single_calls(&int8_policy, n, 1000 + n as u64);
    }
}

/// A simulator's storage can wrap each state (the C interface does): `AsMut` is enough.
#[test]
fn batch_takes_wrapped_states() {
    struct Slot {
        state: AgentState<16>,
        _label: u32,
    }
    impl AsMut<AgentState<16>> for Slot {
        fn as_mut(&mut self) -> &mut AgentState<16> {
            &mut self.state
        }
    }
    let bytes = random_model(&spec(), 6).unwrap();
    let policy = Policy::from_bytes(&bytes).unwrap();
    let inputs = Inputs::random(&mut SplitMix64::new(1), policy.spec(), 4);
    let mut slots: Vec<Slot> = (0..4)
        .map(|k| Slot {
            state: AgentState::new(&policy).unwrap(),
            _label: k,
        })
        .collect();
    let mut plain: Vec<AgentState<16>> = states(&policy, 4);
    let (mut a, mut b) = (vec![0; 4], vec![0; 4]);
    policy
        .act_batch(&mut slots, &inputs.batch(), &mut a, None)
        .unwrap();
    policy
        .act_batch(&mut plain, &inputs.batch(), &mut b, None)
        .unwrap();
    assert_eq!(a, b);
    for (slot, state) in slots.iter().zip(&plain) {
        assert_eq!(&slot.state, state);
    }
}

/// Advanced states (not all zero), so that "unchanged" is a real check.
fn warmed_up(policy: &Policy<'_>, inputs: &Inputs) -> Vec<AgentState<16>> {
    let n = inputs.agent_ids.len();
    let mut st = states(policy, n);
    let mut actions = vec![0; n];
    policy
        .act_batch(&mut st, &inputs.batch(), &mut actions, None)
        .unwrap();
    assert!(st.iter().any(|s| s.hidden().iter().any(|&v| v != 0.0)));
    st
}

#[test]
fn wrong_lengths_are_refused_and_no_state_changes() {
    let bytes = random_model(&spec(), 7).unwrap();
    let policy = Policy::from_bytes(&bytes).unwrap();
    let n = 4;
    let inputs = Inputs::random(&mut SplitMix64::new(2), policy.spec(), n);
    let mut st = warmed_up(&policy, &inputs);
    let before = st.clone();
    let (d_o, n_a) = (11, 5);
    let length = |part, expected, actual| BatchError {
        agent: None,
        error: ActError::BatchLength {
            part,
            expected,
            actual,
        },
    };
    let mut actions = vec![usize::MAX; n];
    let mut q = vec![0.0f32; n * n_a];
    let b = inputs.batch();

    let short_ids = Batch {
        agent_ids: &inputs.agent_ids[..n - 1],
        ..b
    };
    assert_eq!(
        policy.act_batch(&mut st, &short_ids, &mut actions, None),
        Err(length(BatchPart::AgentIds, n, n - 1))
    );
    let long_obs = [inputs.obs.as_slice(), &[0.0]].concat();
    let bad_obs = Batch {
        obs: &long_obs,
        ..b
    };
    assert_eq!(
        policy.act_batch(&mut st, &bad_obs, &mut actions, None),
        Err(length(BatchPart::Observations, n * d_o, n * d_o + 1))
    );
    let bad_avail = Batch {
        avail: &inputs.avail[..n * n_a - 2],
        ..b
    };
    assert_eq!(
        policy.act_batch(&mut st, &bad_avail, &mut actions, None),
        Err(length(BatchPart::Masks, n * n_a, n * n_a - 2))
    );
    let bad_last = Batch {
        last_actions: &[],
        ..b
    };
    assert_eq!(
        policy.act_batch(&mut st, &bad_last, &mut actions, None),
        Err(length(BatchPart::LastActions, n, 0))
    );
    assert_eq!(
        policy.act_batch(&mut st, &b, &mut actions[..2], None),
        Err(length(BatchPart::Actions, n, 2))
    );
    assert_eq!(
        policy.act_batch(&mut st, &b, &mut actions, Some(&mut q[..n * n_a - 1])),
        Err(length(BatchPart::QValues, n * n_a, n * n_a - 1))
    );
    // Fewer states than rows is a length error of the rows (N is `states.len()`).
    assert_eq!(
        policy.act_batch(&mut st[..3], &b, &mut actions[..3], None),
        Err(length(BatchPart::AgentIds, 3, n))
    );
    assert_eq!(st, before);
    assert_eq!(actions, vec![usize::MAX; n], "no output written");
    assert!(q.iter().all(|&v| v == 0.0), "no Q-value written");
}

#[test]
fn a_bad_slot_is_refused_with_its_index_and_no_state_changes() {
    let bytes = random_model(&spec(), 8).unwrap();
    let policy = Policy::from_bytes(&bytes).unwrap();
    let other = random_model(&ModelSpec { d_h: 12, ..spec() }, 8).unwrap();
    let other = Policy::from_bytes(&other).unwrap();
    let n = 5;
    let good = Inputs::random(&mut SplitMix64::new(3), policy.spec(), n);
    let mut st = warmed_up(&policy, &good);
    let before = st.clone();
    let (d_o, n_a) = (11, 5);
    let mut actions = vec![usize::MAX; n];
    let mut q = vec![0.0f32; n * n_a];
    let refused = |agent, error| {
        Err(BatchError {
            agent: Some(agent),
            error,
        })
    };

    let mut bad = good.clone();
    bad.agent_ids[3] = 3;
    assert_eq!(
        policy.act_batch(&mut st, &bad.batch(), &mut actions, Some(&mut q)),
        refused(
            3,
            ActError::AgentIdOutOfRange {
                agent_id: 3,
                n_agents: 3
            }
        )
    );
    let mut bad = good.clone();
    bad.obs[4 * d_o + 2] = f32::NAN;
    assert_eq!(
        policy.act_batch(&mut st, &bad.batch(), &mut actions, Some(&mut q)),
        refused(4, ActError::NonFiniteObservation { index: 2 })
    );
    let mut bad = good.clone();
    bad.obs[d_o] = f32::INFINITY;
    assert_eq!(
        policy.act_batch(&mut st, &bad.batch(), &mut actions, None),
        refused(1, ActError::NonFiniteObservation { index: 0 })
    );
    let mut bad = good.clone();
    bad.avail[2 * n_a..3 * n_a].fill(false);
    assert_eq!(
        policy.act_batch(&mut st, &bad.batch(), &mut actions, None),
        refused(2, ActError::NoAvailableAction)
    );
    let mut bad = good.clone();
    bad.last_actions[4] = Some(5);
    assert_eq!(
        policy.act_batch(&mut st, &bad.batch(), &mut actions, None),
        refused(
            4,
            ActError::LastActionOutOfRange {
                action: 5,
                n_actions: 5
            }
        )
    );
    // A state made for another model in the last slot.
    let mut mixed = st.clone();
    mixed[4] = AgentState::new(&other).unwrap();
    let mixed_before = mixed.clone();
    assert_eq!(
        policy.act_batch(&mut mixed, &good.batch(), &mut actions, None),
        refused(
            4,
            ActError::StateMismatch {
                expected: 16,
                actual: 12
            }
        )
    );
    assert_eq!(mixed, mixed_before);
    // An int8 state in an f32 batch.
    let int8_bytes = quantize_int8_file(&bytes, &Default::default()).unwrap();
    let int8 = Policy::from_bytes(&int8_bytes).unwrap();
    let mut mixed = st.clone();
    mixed[0] = AgentState::new(&int8).unwrap();
    assert!(matches!(
        policy.act_batch(&mut mixed, &good.batch(), &mut actions, None),
        Err(BatchError {
            agent: Some(0),
            error: ActError::NumericKindMismatch { .. }
        })
    ));

    assert_eq!(st, before, "no state changed");
    assert_eq!(actions, vec![usize::MAX; n], "no output written");
    assert!(q.iter().all(|&v| v == 0.0), "no Q-value written");
    // The good batch still runs on the unchanged states.
    policy
        .act_batch(&mut st, &good.batch(), &mut actions, Some(&mut q))
        .unwrap();
    assert!(actions.iter().all(|&a| a < n_a));
}

#[test]
fn batch_errors_print_the_slot_and_the_part() {
    let e = BatchError {
        agent: Some(7),
        error: ActError::NoAvailableAction,
    };
    assert_eq!(
        e.to_string(),
        format!("batch agent 7: {}", ActError::NoAvailableAction)
    );
    let e = BatchError {
        agent: None,
        error: ActError::BatchLength {
            part: BatchPart::Observations,
            expected: 10,
            actual: 9,
        },
    };
    assert_eq!(
        e.to_string(),
        "batch: obs has 9 entries, the batch needs 10"
    );
}
