//! The firmware example's committed inputs (`firmware/data/`) still match this runtime: the
//! weights load, and replaying the recorded episode on the host gives the recorded actions and
//! the recorded CRC-32 of every Q-value's bits — the same check the firmware makes on the
//! emulated Cortex-M4F. Regenerate the data with
//! `cargo run -p aps-export --example make_demo_weights -- firmware/data`.

use runtime::float::F32Kernels;
use runtime::format::Crc32;
use runtime::{AgentState, Policy};

fn data(name: &str) -> Vec<u8> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../firmware/data/");
    std::fs::read(format!("{path}{name}")).unwrap()
}

fn u32_at(b: &[u8], at: usize) -> usize {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap()) as usize
}

/// Replays a firmware episode file on the host: checks its magic and dimensions against the
/// policy, that every decision gives the recorded action, and the CRC-32 of every Q-value.
/// `obs_bytes` per observation entry, `decode` reads one, `act` decides (writing Q-values) and
/// `q_bytes` serialises one Q-value for the CRC.
fn replay<O: Copy + Default, Q: Copy + Default>(
    policy: &Policy<'_>,
    episode: &[u8],
    magic: &[u8; 4],
    obs_bytes: usize,
    decode: fn(&[u8]) -> O,
    act: impl Fn(&mut AgentState<64>, usize, &[O], &[bool], Option<usize>, &mut [Q]) -> usize,
    q_bytes: fn(Q) -> [u8; 4],
) {
    assert_eq!(&episode[..4], magic);
    let (steps, agents, obs_dim, n_actions) = (
        u32_at(episode, 4),
        u32_at(episode, 8),
        u32_at(episode, 12),
        u32_at(episode, 16),
    );
    assert_eq!(policy.spec().obs_dim as usize, obs_dim);
    assert_eq!(policy.spec().n_actions as usize, n_actions);
    let mut states: Vec<AgentState<64>> = (0..agents)
        .map(|_| AgentState::new(policy).unwrap())
        .collect();
    let mut last = vec![None; agents];
    let mut crc = Crc32::new();
    let record = obs_dim * obs_bytes + n_actions + 1;
    let mut at = 20;
    for _ in 0..steps {
        for agent in 0..agents {
            let rec = &episode[at..at + record];
            at += record;
            let obs: Vec<O> = rec[..obs_dim * obs_bytes]
                .chunks_exact(obs_bytes)
                .map(decode)
                .collect();
            let avail: Vec<bool> = rec[obs_dim * obs_bytes..record - 1]
                .iter()
                .map(|&b| b != 0)
                .collect();
            let mut q = vec![Q::default(); n_actions];
            let action = act(&mut states[agent], agent, &obs, &avail, last[agent], &mut q);
            assert_eq!(action, usize::from(rec[record - 1]));
            for &v in &q {
                crc.update(&q_bytes(v));
            }
            last[agent] = Some(action);
        }
    }
    assert_eq!(crc.finish() as usize, u32_at(episode, at));
    assert_eq!(at + 4, episode.len());
}

/// The recorded Q bits are of the reference summation order (the firmware's default on
/// Cortex-M), so the host replays with the reference kernels; `tests/lanes.rs` replays the same
/// episode with the lane kernels (same actions, Q within 1e-5).
#[test]
fn host_replay_of_the_firmware_episode_matches_the_recording() {
    let weights = data("weights.bin");
    let policy = Policy::from_bytes(&weights)
        .unwrap()
        .with_f32_kernels(F32Kernels::Reference);
    replay(
        &policy,
        &data("episode.bin"),
        b"APSE",
        4,
        |c| f32::from_le_bytes(c.try_into().unwrap()),
        |state, agent, obs, avail, last, q| {
            policy
                .act_with_q_values(state, agent, obs, avail, last, q)
                .unwrap()
                .action
        },
        f32::to_le_bytes,
    );
}

/// The int8 firmware's data: the integer path on the host gives the recorded actions and the
/// recorded CRC-32 of every Q.12 value (what `firmware/run-qemu.sh int8` checks on the M4F).
#[test]
fn host_replay_of_the_int8_firmware_episode_matches_the_recording() {
    replay_integer("int8", runtime::format::NumericKind::Int8);
}

/// The same for the compact int8 firmware (`W_hh` in `i8`, `run-qemu.sh int8-compact`).
#[test]
fn host_replay_of_the_int8_compact_firmware_episode_matches_the_recording() {
    replay_integer("int8_compact", runtime::format::NumericKind::Int8Compact);
}

/// The row-quad firmware (`run-qemu.sh int8-interleaved`): kind 3 replays kind 2's recorded
/// episode, every action and Q.12 value bit for bit.
#[test]
fn host_replay_of_the_int8_interleaved_weights_matches_the_compact_recording() {
    replay_integer_on(
        "int8_interleaved",
        "int8_compact",
        runtime::format::NumericKind::Int8Interleaved,
    );
}

fn replay_integer(name: &str, kind: runtime::format::NumericKind) {
    replay_integer_on(name, name, kind);
}

fn replay_integer_on(weights_name: &str, episode_name: &str, kind: runtime::format::NumericKind) {
    let weights = data(&format!("weights_{weights_name}.bin"));
    let policy = Policy::from_bytes(&weights).unwrap();
    assert_eq!(policy.numeric_kind(), kind);
    replay(
        &policy,
        &data(&format!("episode_{episode_name}.bin")),
        b"APSQ",
        2,
        |c| i16::from_le_bytes([c[0], c[1]]),
        |state, agent, obs, avail, last, q| {
            policy
                .act_fixed_with_q_values(state, agent, obs, avail, last, q)
                .unwrap()
                .action
        },
        i32::to_le_bytes,
    );
}

/// The committed int8 weights (both kinds) are exactly the quantiser's output for the
/// committed f32 ones.
#[cfg(feature = "std")]
#[test]
fn committed_int8_weights_are_the_quantised_f32_weights() {
    use runtime::format::{quantize_int8_file, QuantizeOptions};
    let q = quantize_int8_file(&data("weights.bin"), &Default::default()).unwrap();
    assert_eq!(q, data("weights_int8.bin"));
    let c = quantize_int8_file(&data("weights.bin"), &QuantizeOptions::COMPACT).unwrap();
    assert_eq!(c, data("weights_int8_compact.bin"));
    let i = quantize_int8_file(&data("weights.bin"), &QuantizeOptions::INTERLEAVED).unwrap();
    assert_eq!(i, data("weights_int8_interleaved.bin"));
}
