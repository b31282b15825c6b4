//! Cross-check against PyTorch (`torch.nn.Linear` + `torch.nn.GRUCell`): Q-values and hidden
//! states within 1e-5, identical greedy actions. The JSON comes from
//! `tests/golden/make_reference.py`; its weights are regenerated here from the same seed and
//! proven identical by their CRC-32.

use runtime::format::{Crc32, InputFeatures, ModelSpec, NumericKind};
use runtime::testing::random_tensors;
use runtime::{AgentState, Policy};
use serde_json::Value;

const TOLERANCE: f32 = 1e-5;

fn spec_of(v: &Value) -> ModelSpec {
    let u = |k: &str| v[k].as_u64().unwrap() as u32;
    let b = |k: &str| v[k].as_bool().unwrap();
    ModelSpec {
        numeric_kind: NumericKind::F32,
        obs_dim: u("obs_dim"),
        n_actions: u("n_actions"),
        n_agents: u("n_agents"),
        d_h: u("d_h"),
        d_e: u("d_e"),
        features: InputFeatures {
            last_action: b("last_action"),
            agent_id: b("agent_id"),
            intention_encoder: b("intention_encoder"),
        },
    }
}

fn floats(v: &Value) -> Vec<f32> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect()
}

#[test]
fn policy_matches_pytorch() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/golden/reference.json");
    let json: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let cases = json["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 4);
    let mut compared = 0;
    let mut max_q_err = 0.0f32;
    let mut max_h_err = 0.0f32;
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let spec = spec_of(&case["spec"]);
        let tensors = random_tensors(&spec, case["seed"].as_u64().unwrap());
        let mut crc = Crc32::new();
        for (_, values) in &tensors {
            for v in values {
                crc.update(&v.to_le_bytes());
            }
        }
        assert_eq!(
            u64::from(crc.finish()),
            case["weights_crc32"].as_u64().unwrap(),
            "{name}: weights differ from the Python side"
        );
        let bytes = runtime::testing::write_tensors(&spec, &tensors).unwrap();
        let policy = Policy::from_bytes(&bytes).unwrap();
        let mut states: Vec<AgentState<64>> = (0..spec.n_agents)
            .map(|_| AgentState::new(&policy).unwrap())
            .collect();
        for rec in case["records"].as_array().unwrap() {
            let agent = rec["agent"].as_u64().unwrap() as usize;
            let obs = floats(&rec["obs"]);
            let avail: Vec<bool> = rec["avail"]
                .as_array()
                .unwrap()
                .iter()
                .map(|b| b.as_bool().unwrap())
                .collect();
            let last = rec["last_action"].as_u64().map(|a| a as usize);
            let mut q = vec![0.0; spec.n_actions as usize];
            let d = policy
                .act_with_q_values(&mut states[agent], agent, &obs, &avail, last, &mut q)
                .unwrap();
            for (got, want) in q.iter().zip(floats(&rec["q"])) {
                let err = (got - want).abs();
                max_q_err = max_q_err.max(err);
                assert!(err <= TOLERANCE, "{name} {rec}: Q {got} vs torch {want}");
            }
            for (got, want) in states[agent].hidden().iter().zip(floats(&rec["h"])) {
                let err = (got - want).abs();
                max_h_err = max_h_err.max(err);
                assert!(err <= TOLERANCE, "{name}: h {got} vs torch {want}");
            }
            assert_eq!(d.action as u64, rec["action"].as_u64().unwrap(), "{name}");
            compared += 1;
        }
    }
    println!(
        "compared {compared} decisions with PyTorch {}: max |dQ| = {max_q_err:e}, max |dh| = {max_h_err:e}",
        json["torch"]
    );
}
