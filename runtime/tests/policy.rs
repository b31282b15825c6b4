//! `Policy::act`: argument errors, masking, state handling, an independent forward, and the
//! golden decisions of the tiny model.
//!
//! `APS_BLESS=1 cargo test -p aps-runtime --test policy` rewrites `tiny_v1.decisions.txt`.

mod common;

use common::{bless, golden_path, spec, tiny_bytes};
use runtime::float::F32Kernels;
use runtime::format::{InputFeatures, ModelSpec, TensorId};
use runtime::testing::{random_model, random_tensors};
use runtime::{ActError, AgentState, Dim, Policy};

const OBS: [f32; 2] = [0.3, -0.7];
const ALL: [bool; 3] = [true, true, true];

#[test]
fn wrong_observation_length_is_refused() {
    let bytes = tiny_bytes();
    let policy = Policy::from_bytes(&bytes).unwrap();
    let mut state = AgentState::<8>::new(&policy).unwrap();
    assert_eq!(
        policy.act(&mut state, 0, &[1.0; 3], &ALL, None),
        Err(ActError::ObservationLength {
            expected: 2,
            actual: 3
        })
    );
    assert_eq!(
        policy.act(&mut state, 0, &[], &ALL, None),
        Err(ActError::ObservationLength {
            expected: 2,
            actual: 0
        })
    );
    assert_eq!(
        policy.act(&mut state, 0, &[0.0, f32::NAN], &ALL, None),
        Err(ActError::NonFiniteObservation { index: 1 })
    );
}

#[test]
fn an_empty_or_wrong_mask_is_refused_and_leaves_the_state() {
    let bytes = tiny_bytes();
    let policy = Policy::from_bytes(&bytes).unwrap();
    let mut state = AgentState::<8>::new(&policy).unwrap();
    policy.act(&mut state, 0, &OBS, &ALL, None).unwrap();
    let before = state.clone();
    assert_eq!(
        policy.act(&mut state, 0, &OBS, &[false; 3], None),
        Err(ActError::NoAvailableAction)
    );
    assert_eq!(
        policy.act(&mut state, 0, &OBS, &[true; 2], None),
        Err(ActError::MaskLength {
            expected: 3,
            actual: 2
        })
    );
    assert_eq!(state, before);
}

#[test]
fn ids_and_last_actions_out_of_range_are_refused() {
    let bytes = tiny_bytes();
    let policy = Policy::from_bytes(&bytes).unwrap();
    let mut state = AgentState::<8>::new(&policy).unwrap();
    assert_eq!(
        policy.act(&mut state, 2, &OBS, &ALL, None),
        Err(ActError::AgentIdOutOfRange {
            agent_id: 2,
            n_agents: 2
        })
    );
    assert_eq!(
        policy.act(&mut state, 0, &OBS, &ALL, Some(3)),
        Err(ActError::LastActionOutOfRange {
            action: 3,
            n_actions: 3
        })
    );
}

#[test]
fn unavailable_actions_are_never_chosen() {
    let s = spec(10, 6, 3, 16, 8);
    let bytes = random_model(&s, 9).unwrap();
    let policy = Policy::from_bytes(&bytes).unwrap();
    let obs: Vec<f32> = (0..10).map(|k| (k as f32 * 0.37).sin()).collect();
    let mut q = [0.0; 6];
    let mut state = AgentState::<16>::new(&policy).unwrap();
    let greedy = policy
        .act_with_q_values(&mut state, 1, &obs, &[true; 6], None, &mut q)
        .unwrap();
    assert_eq!(greedy.q_value, q.iter().copied().fold(f32::MIN, f32::max));
    // Mask out the greedy action: the runner-up among the rest must be chosen.
    let mut avail = [true; 6];
    avail[greedy.action] = false;
    let mut state = AgentState::<16>::new(&policy).unwrap();
    let masked = policy.act(&mut state, 1, &obs, &avail, None).unwrap();
    let runner_up = (0..6)
        .filter(|&a| a != greedy.action)
        .max_by(|&a, &b| q[a].total_cmp(&q[b]))
        .unwrap();
    assert_eq!(masked.action, runner_up);
    assert_eq!(masked.q_value, q[runner_up]);
    // Only one action available: it is chosen whatever its value.
    for only in 0..6 {
        let mut avail = [false; 6];
        avail[only] = true;
        let mut state = AgentState::<16>::new(&policy).unwrap();
        assert_eq!(
            policy
                .act(&mut state, 1, &obs, &avail, None)
                .unwrap()
                .action,
            only
        );
    }
}

#[test]
fn state_capacity_and_width_are_checked() {
    let bytes = tiny_bytes();
    let policy = Policy::from_bytes(&bytes).unwrap();
    assert_eq!(
        AgentState::<1>::new(&policy).unwrap_err(),
        ActError::StateCapacity {
            dim: Dim::Hidden,
            needed: 2,
            capacity: 1
        }
    );
    let wide = random_model(&spec(2, 3, 2, 4, 2), 1).unwrap();
    let wide = Policy::from_bytes(&wide).unwrap();
    let mut state = AgentState::<8>::new(&wide).unwrap();
    assert_eq!(
        policy.act(&mut state, 0, &OBS, &ALL, None),
        Err(ActError::StateMismatch {
            expected: 2,
            actual: 4
        })
    );
    let big_embed = random_model(&spec(2, 3, 2, 4, 9), 1).unwrap();
    let big_embed = Policy::from_bytes(&big_embed).unwrap();
    assert_eq!(
        AgentState::<8>::new(&big_embed).unwrap_err(),
        ActError::StateCapacity {
            dim: Dim::Embed,
            needed: 9,
            capacity: 8
        }
    );
    let mut q = [0.0; 2];
    let mut state = AgentState::<8>::new(&policy).unwrap();
    assert_eq!(
        policy.act_with_q_values(&mut state, 0, &OBS, &ALL, None, &mut q),
        Err(ActError::QBufferTooShort {
            needed: 3,
            actual: 2
        })
    );
}

#[test]
fn the_state_carries_memory_and_reset_clears_it() {
    let bytes = random_model(&spec(4, 3, 2, 8, 4), 5).unwrap();
    let policy = Policy::from_bytes(&bytes).unwrap();
    let obs = [0.5, -0.25, 1.0, 0.0];
    let mut state = AgentState::<8>::new(&policy).unwrap();
    assert_eq!(state.hidden(), [0.0; 8]);
    let (mut q1, mut q2, mut q3) = ([0.0; 3], [0.0; 3], [0.0; 3]);
    policy
        .act_with_q_values(&mut state, 0, &obs, &[true; 3], None, &mut q1)
        .unwrap();
    assert_ne!(state.hidden(), [0.0; 8]);
    policy
        .act_with_q_values(&mut state, 0, &obs, &[true; 3], None, &mut q2)
        .unwrap();
    assert_ne!(q1, q2, "same input, different hidden state");
    state.reset();
    policy
        .act_with_q_values(&mut state, 0, &obs, &[true; 3], None, &mut q3)
        .unwrap();
    assert_eq!(q1, q3);
}

/// The forward written the textbook way, in f64, with `x` materialised by concatenation.
fn textbook_q(
    spec: &ModelSpec,
    t: &[(TensorId, Vec<f32>)],
    h: &mut [f64],
    agent: usize,
    obs: &[f32],
    last: Option<usize>,
) -> Vec<f64> {
    let get = |id: TensorId| -> Vec<f64> {
        t.iter()
            .find(|(i, _)| *i == id)
            .map(|(_, v)| v.iter().map(|&x| x as f64).collect())
            .unwrap()
    };
    let lin = |w: &[f64], b: &[f64], x: &[f64]| -> Vec<f64> {
        b.iter()
            .enumerate()
            .map(|(r, bias)| bias + (0..x.len()).map(|j| w[r * x.len() + j] * x[j]).sum::<f64>())
            .collect()
    };
    let o: Vec<f64> = obs.iter().map(|&v| v as f64).collect();
    let (n_a, n_ag) = (spec.n_actions as usize, spec.n_agents as usize);
    let mut x = o.clone();
    if spec.features.last_action {
        x.extend((0..n_a).map(|a| if Some(a) == last { 1.0 } else { 0.0 }));
    }
    if spec.features.agent_id {
        x.extend((0..n_ag).map(|i| if i == agent { 1.0 } else { 0.0 }));
    }
    if spec.features.intention_encoder {
        let e: Vec<f64> = lin(
            &get(TensorId::InputEncoderWeight),
            &get(TensorId::InputEncoderBias),
            &o,
        )
        .into_iter()
        .map(|v| v.max(0.0))
        .collect();
        x.extend(lin(
            &get(TensorId::IntentionWeight),
            &get(TensorId::IntentionBias),
            &e,
        ));
    }
    let y: Vec<f64> = lin(&get(TensorId::Fc1Weight), &get(TensorId::Fc1Bias), &x)
        .into_iter()
        .map(|v| v.max(0.0))
        .collect();
    let gi = lin(&get(TensorId::GruWeightIh), &get(TensorId::GruBiasIh), &y);
    let gh = lin(&get(TensorId::GruWeightHh), &get(TensorId::GruBiasHh), h);
    let d_h = h.len();
    let sig = |v: f64| 1.0 / (1.0 + (-v).exp());
    let new_h: Vec<f64> = (0..d_h)
        .map(|j| {
            let r = sig(gi[j] + gh[j]);
            let z = sig(gi[d_h + j] + gh[d_h + j]);
            let n = (gi[2 * d_h + j] + r * gh[2 * d_h + j]).tanh();
            (1.0 - z) * n + z * h[j]
        })
        .collect();
    h.copy_from_slice(&new_h);
    lin(&get(TensorId::Fc2Weight), &get(TensorId::Fc2Bias), h)
}

/// Both f32 summation orders.
#[test]
fn forward_matches_a_textbook_f64_implementation_for_every_feature_combination() {
    for bits in 0..8u32 {
        let mut s = spec(7, 5, 3, 12, 6);
        s.features = InputFeatures {
            last_action: bits & 1 != 0,
            agent_id: bits & 2 != 0,
            intention_encoder: bits & 4 != 0,
        };
        let tensors = random_tensors(&s, 100 + u64::from(bits));
        let bytes = runtime::testing::write_tensors(&s, &tensors).unwrap();
        let loaded = Policy::from_bytes(&bytes).unwrap();
        for (agent, kernels) in
            (0..3).flat_map(|a| [(a, F32Kernels::Reference), (a, F32Kernels::Lanes)])
        {
            let policy = loaded.with_f32_kernels(kernels);
            let mut state = AgentState::<16>::new(&policy).unwrap();
            let mut h = vec![0.0f64; 12];
            let mut last = None;
            for step in 0..5 {
                let obs: Vec<f32> = (0..7)
                    .map(|k| ((k * 7 + step * 3 + agent) as f32 * 0.61).sin() * 2.0)
                    .collect();
                let mut q = [0.0f32; 5];
                let d = policy
                    .act_with_q_values(&mut state, agent, &obs, &[true; 5], last, &mut q)
                    .unwrap();
                let want = textbook_q(&s, &tensors, &mut h, agent, &obs, last);
                for (a, (&got, &want)) in q.iter().zip(&want).enumerate() {
                    assert!(
                        (got as f64 - want).abs() < 1e-5,
                        "features {bits:03b} {kernels:?} agent {agent} step {step} action {a}: {got} vs {want}"
                    );
                }
                for (&got, &want) in state.hidden().iter().zip(&h) {
                    assert!((got as f64 - want).abs() < 1e-5);
                }
                last = Some(d.action);
            }
        }
    }
}

/// Bit-exact decisions of the golden model over a fixed sequence (a change in any kernel's
/// arithmetic shows up here), in each f32 summation order. Both give the same bits on this
/// model: its weights are multiples of 1/16, and its only row longer than a lane chunk (`fc1`,
/// 9 columns: 8 lanes and a tail) sums to the same value in either order.
#[test]
fn golden_decisions_of_the_tiny_model() {
    golden_tiny_decisions(F32Kernels::Reference);
    golden_tiny_decisions(F32Kernels::Lanes);
}

fn golden_tiny_decisions(kernels: F32Kernels) {
    let bytes = tiny_bytes();
    let policy = Policy::from_bytes(&bytes)
        .unwrap()
        .with_f32_kernels(kernels);
    let mut out = String::new();
    let mut states = [
        AgentState::<2>::new(&policy).unwrap(),
        AgentState::<2>::new(&policy).unwrap(),
    ];
    let mut last = [None, None];
    for step in 0..6 {
        for (agent, state) in states.iter_mut().enumerate() {
            let obs = [
                (step as f32) * 0.5 - 1.0,
                if agent == 0 { 0.75 } else { -0.25 },
            ];
            let avail = [step % 3 != 0, true, step % 2 == 0];
            let mut q = [0.0f32; 3];
            let d = policy
                .act_with_q_values(state, agent, &obs, &avail, last[agent], &mut q)
                .unwrap();
            last[agent] = Some(d.action);
            let bits: Vec<String> = q.iter().map(|v| format!("{:08x}", v.to_bits())).collect();
            out += &format!("{step} {agent} {} {}\n", d.action, bits.join(" "));
        }
    }
    let path = golden_path("tiny_v1.decisions.txt");
    if bless() {
        std::fs::write(&path, &out).unwrap();
    }
    let golden = std::fs::read_to_string(&path).expect("golden decisions (APS_BLESS=1)");
    assert_eq!(out, golden);
}

/// Bit-exact decisions of the golden model quantised to int8 (kind 1): actions and Q.12
/// values, and the Q0.15 hidden state, over the same sequence.
#[test]
fn golden_decisions_of_the_tiny_int8_model() {
    let bytes = runtime::format::quantize_int8_file(&tiny_bytes(), &Default::default()).unwrap();
    let policy = Policy::from_bytes(&bytes).unwrap();
    let mut out = String::new();
    let mut states = [
        AgentState::<2>::new(&policy).unwrap(),
        AgentState::<2>::new(&policy).unwrap(),
    ];
    let mut last = [None, None];
    for step in 0..6 {
        for (agent, state) in states.iter_mut().enumerate() {
            let obs = [
                (step as i16) * 2048 - 4096,
                if agent == 0 { 3072 } else { -1024 },
            ];
            let avail = [step % 3 != 0, true, step % 2 == 0];
            let mut q = [0i32; 3];
            let d = policy
                .act_fixed_with_q_values(state, agent, &obs, &avail, last[agent], &mut q)
                .unwrap();
            last[agent] = Some(d.action);
            out += &format!(
                "{step} {agent} {} {:?} {:?}\n",
                d.action,
                q,
                state.hidden_q15()
            );
        }
    }
    let path = golden_path("tiny_v1_int8.decisions.txt");
    if bless() {
        std::fs::write(&path, &out).unwrap();
    }
    let golden = std::fs::read_to_string(&path).expect("golden decisions (APS_BLESS=1)");
    assert_eq!(out, golden);
}
