//! Shared fixtures: the tiny golden model and spec builders.
#![allow(dead_code)]

use runtime::format::{InputFeatures, ModelSpec, NumericKind, TensorId};

/// A spec with every feature on.
pub fn spec(obs: u32, actions: u32, agents: u32, d_h: u32, d_e: u32) -> ModelSpec {
    ModelSpec {
        numeric_kind: NumericKind::F32,
        obs_dim: obs,
        n_actions: actions,
        n_agents: agents,
        d_h,
        d_e,
        features: InputFeatures {
            last_action: true,
            agent_id: true,
            intention_encoder: true,
        },
    }
}

/// The golden model: d_o 2, 3 actions, 2 agents, d_h 2, d_e 2, every feature on.
pub fn tiny_spec() -> ModelSpec {
    spec(2, 3, 2, 2, 2)
}

/// Tensors of the golden model: parameter k (counted over the whole file) is
/// `((k % 17) − 8) / 16`, exact in binary.
pub fn tiny_tensors() -> Vec<(TensorId, Vec<f32>)> {
    let mut k = 0u32;
    tiny_spec()
        .tensor_table()
        .iter()
        .map(|&(id, shape)| {
            let v = (0..shape.len())
                .map(|_| {
                    let x = ((k % 17) as f32 - 8.0) / 16.0;
                    k += 1;
                    x
                })
                .collect();
            (id, v)
        })
        .collect()
}

/// The golden model's file bytes, written through the runtime's writer.
pub fn tiny_bytes() -> Vec<u8> {
    runtime::testing::write_tensors(&tiny_spec(), &tiny_tensors()).expect("valid tiny model")
}

/// Path of a file under `tests/golden/`.
pub fn golden_path(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/golden")
        .join(name)
}

/// Whether golden files should be rewritten (`APS_BLESS=1`).
pub fn bless() -> bool {
    std::env::var_os("APS_BLESS").is_some_and(|v| v == "1")
}
