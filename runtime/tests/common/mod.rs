//! Shared fixtures: the tiny golden model and spec builders.
#![allow(dead_code)]

use runtime::format::{InputFeatures, ModelSpec, NumericKind, TensorId};
use runtime::{AgentState, Policy};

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

/// Runs a candidate policy (other f32 kernels of the same weights) beside the reference over
/// the same inputs (teacher forcing: `last` is given per decision) and keeps the largest |ΔQ|
/// and |Δh|; panics on any differing greedy action.
pub struct Pair<'p> {
    candidate: Policy<'p>,
    reference: Policy<'p>,
    states: Vec<(AgentState<64>, AgentState<64>)>,
    /// Largest |ΔQ| so far.
    pub max_dq: f32,
    /// Largest |Δh| so far.
    pub max_dh: f32,
    /// Decisions compared.
    pub decisions: usize,
}

impl<'p> Pair<'p> {
    pub fn new(candidate: Policy<'p>, reference: Policy<'p>, agents: usize) -> Self {
        let states = (0..agents)
            .map(|_| {
                (
                    AgentState::new(&candidate).unwrap(),
                    AgentState::new(&reference).unwrap(),
                )
            })
            .collect();
        Pair {
            candidate,
            reference,
            states,
            max_dq: 0.0,
            max_dh: 0.0,
            decisions: 0,
        }
    }

    /// One decision of `agent` by both; returns the (common) action.
    pub fn decide(
        &mut self,
        agent: usize,
        obs: &[f32],
        avail: &[bool],
        last: Option<usize>,
    ) -> usize {
        let n = avail.len();
        let (mut qa, mut qb) = (vec![0.0; n], vec![0.0; n]);
        let (sa, sb) = &mut self.states[agent];
        let a = self
            .candidate
            .act_with_q_values(sa, agent, obs, avail, last, &mut qa)
            .unwrap();
        let b = self
            .reference
            .act_with_q_values(sb, agent, obs, avail, last, &mut qb)
            .unwrap();
        assert_eq!(
            a.action, b.action,
            "decision {}: Q {qa:?} vs {qb:?}",
            self.decisions
        );
        for (x, y) in qa.iter().zip(&qb) {
            self.max_dq = self.max_dq.max((x - y).abs());
        }
        for (x, y) in sa.hidden().iter().zip(sb.hidden()) {
            self.max_dh = self.max_dh.max((x - y).abs());
        }
        self.decisions += 1;
        a.action
    }
}

/// Asserts the pair stayed within `tolerance` (Q and h) and prints its figures.
pub fn assert_within(pair: &Pair<'_>, tolerance: f32, what: &str) {
    assert!(pair.max_dq <= tolerance, "{what}: max |dQ| {}", pair.max_dq);
    assert!(pair.max_dh <= tolerance, "{what}: max |dh| {}", pair.max_dh);
    println!(
        "{what}, {} decisions: identical actions, max |dQ| = {:e}, max |dh| = {:e}",
        pair.decisions, pair.max_dq, pair.max_dh
    );
}

fn u32_at(b: &[u8], at: usize) -> usize {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap()) as usize
}

fn firmware_file(name: &str) -> Vec<u8> {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../firmware/data/");
    std::fs::read(format!("{dir}{name}")).unwrap()
}

/// The trained 3m agent's f32 weights (`firmware/data/weights.bin`).
pub fn firmware_weights() -> Vec<u8> {
    firmware_file("weights.bin")
}

/// Replays the firmware's recorded episode (`firmware/data/episode.bin`) through both
/// policies of the trained 3m agent; every action must also equal the recording's.
pub fn replay_firmware_episode<'p>(candidate: Policy<'p>, reference: Policy<'p>) -> Pair<'p> {
    let episode = firmware_file("episode.bin");
    assert_eq!(&episode[..4], b"APSE");
    let (steps, agents, obs_dim, n_actions) = (
        u32_at(&episode, 4),
        u32_at(&episode, 8),
        u32_at(&episode, 12),
        u32_at(&episode, 16),
    );
    let mut pair = Pair::new(candidate, reference, agents);
    let mut last = vec![None; agents];
    let record = obs_dim * 4 + n_actions + 1;
    let mut at = 20;
    for _ in 0..steps {
        for agent in 0..agents {
            let rec = &episode[at..at + record];
            at += record;
            let obs: Vec<f32> = rec[..obs_dim * 4]
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect();
            let avail: Vec<bool> = rec[obs_dim * 4..record - 1]
                .iter()
                .map(|&b| b != 0)
                .collect();
            let action = pair.decide(agent, &obs, &avail, last[agent]);
            assert_eq!(action, usize::from(rec[record - 1]));
            last[agent] = Some(action);
        }
    }
    assert_eq!(pair.decisions, steps * agents);
    pair
}

/// Model shapes of the closed-loop comparisons: 3m-sized, bigger, odd and small.
pub fn closed_loop_specs() -> Vec<ModelSpec> {
    vec![
        spec(75, 8, 3, 64, 64),
        spec(127, 10, 5, 64, 64),
        spec(30, 9, 3, 33, 17),
        spec(5, 4, 2, 8, 6),
    ]
}

/// 40 steps of every agent of `s`, random observations and masks (seeded), closed loop.
pub fn closed_loop<'p>(
    s: &ModelSpec,
    candidate: Policy<'p>,
    reference: Policy<'p>,
    seed: u64,
) -> Pair<'p> {
    let mut rng = runtime::testing::SplitMix64::new(seed);
    let (agents, obs_dim, n_actions) = (
        s.n_agents as usize,
        s.obs_dim as usize,
        s.n_actions as usize,
    );
    let mut pair = Pair::new(candidate, reference, agents);
    let mut last = vec![None; agents];
    for _ in 0..40 {
        for agent in 0..agents {
            let obs: Vec<f32> = (0..obs_dim).map(|_| rng.next_signed_unit()).collect();
            let mut avail: Vec<bool> = (0..n_actions)
                .map(|_| rng.next_signed_unit() > -0.4)
                .collect();
            avail[0] = true;
            last[agent] = Some(pair.decide(agent, &obs, &avail, last[agent]));
        }
    }
    pair
}

/// f32 values as little-endian bytes (a weights-file tensor).
pub fn le(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// A `rows × cols` layer and an input, weights in `±1/√cols` (the trained range) and inputs in
/// ±4 (activations after ReLU and observations stay well inside).
pub fn layer(seed: u64, rows: usize, cols: usize) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut rng = runtime::testing::SplitMix64::new(seed);
    let bound = 1.0 / (cols.max(1) as f32).sqrt();
    let w = (0..rows * cols)
        .map(|_| rng.next_signed_unit() * bound)
        .collect();
    let b = (0..rows).map(|_| rng.next_signed_unit() * bound).collect();
    let x = (0..cols).map(|_| rng.next_signed_unit() * 4.0).collect();
    (w, b, x)
}

/// A random GRU cell case: `(w_ih, b_ih, w_hh, b_hh)` row-major, the input `x` and a state `h`
/// in ±1.
pub struct GruCase {
    pub w_ih: Vec<f32>,
    pub b_ih: Vec<f32>,
    pub w_hh: Vec<f32>,
    pub b_hh: Vec<f32>,
    pub x: Vec<f32>,
    pub h: Vec<f32>,
    /// The weights as file bytes, in the order above.
    pub bytes: [Vec<u8>; 4],
}

impl GruCase {
    pub fn new(seed: u64, units: usize, input: usize) -> Self {
        let (w_ih, b_ih, x) = layer(seed, 3 * units, input);
        let (w_hh, b_hh, h4) = layer(seed ^ 0x5555, 3 * units, units);
        let h = h4.iter().map(|v| v / 4.0).collect();
        let bytes = [le(&w_ih), le(&b_ih), le(&w_hh), le(&b_hh)];
        GruCase {
            w_ih,
            b_ih,
            w_hh,
            b_hh,
            x,
            h,
            bytes,
        }
    }

    /// The reference cell's parameters over `bytes`.
    pub fn params(&self, units: usize, input: usize) -> runtime::kernels::GruParams<'_> {
        use runtime::kernels::{F32Le, MatrixLe};
        runtime::kernels::GruParams {
            w_ih: MatrixLe::new(&self.bytes[0], 3 * units, input).unwrap(),
            b_ih: F32Le::new(&self.bytes[1]).unwrap(),
            w_hh: MatrixLe::new(&self.bytes[2], 3 * units, units).unwrap(),
            b_hh: F32Le::new(&self.bytes[3]).unwrap(),
        }
    }
}
