//! Writes the firmware example's inputs: a model in the runtime's format and an observation
//! sequence with the host's decisions, in f32 and int8.
//!
//! ```text
//! # a trained policy and the first episode of its recording (what firmware/data holds):
//! cargo run -p aps-export --example make_demo_weights -- firmware/data \
//!     --trained firmware/data/trained/weights.bin firmware/data/trained/episode0.jsonl
//! # a deterministic random-weight model on synthetic observations:
//! cargo run -p aps-export --example make_demo_weights -- OUT_DIR
//! ```
//!
//! Inputs of `--trained WEIGHTS RECORDING`: an f32 `weights.bin` (e.g. from `trainer run`) and a
//! `trainer eval --record` JSONL; its first episode's observations and masks are used, and the
//! host's actions must equal the recorded (trainer's) ones, or the tool fails.
//! Without `--trained`: d_o 75, 8 actions, 3 agents, d_h 64, d_e 64 (or the five numbers of
//! `APS_DEMO_DIMS="d_o,n_actions,n_agents,d_h,d_e"`, to check the firmware's kernels on other
//! shapes), every input feature on,
//! weights from `runtime::testing::random_model` with seed 2026, 20 steps of smooth synthetic
//! observations in [-1, 1] and random masks with at least one action available.
//!
//! Outputs:
//! - `weights.bin`: the f32 model.
//! - `episode.bin`, all little endian: magic `b"APSE"`, u32 steps, u32 agents, u32 obs_dim,
//!   u32 n_actions; then per step and agent: obs_dim f32 observation, n_actions bytes of mask
//!   (0/1), one byte expected action; then u32 CRC-32 of every Q-value's bits in decision order.
//!   Last actions are the policy's own, fed back as in a rollout.
//! - `weights_int8.bin`: `weights.bin` quantised to numeric kind 1
//!   (`runtime::format::quantize_int8_file`, default options).
//! - `episode_int8.bin`: the same layout with magic `b"APSQ"`, observations as `i16` Q3.12
//!   (the same values through `runtime::policy::observation_to_q12`), the same masks,
//!   the int8 policy's own actions (its closed loop), then a CRC-32 of every Q.12 `i32`.
//! - `weights_int8_compact.bin` and `episode_int8_compact.bin`: the same for numeric kind 2
//!   (`QuantizeOptions::COMPACT`, `W_hh` in `i8` too).
//! - `weights_int8_interleaved.bin`: numeric kind 3 (`QuantizeOptions::INTERLEAVED`, kind 2's
//!   numbers with the rows in quads). Its decisions are kind 2's, so it has no episode of its
//!   own: the firmware replays `episode_int8_compact.bin` with it.

use std::path::PathBuf;

use runtime::float::F32Kernels;
use runtime::format::{
    quantize_int8_file, Crc32, InputFeatures, ModelSpec, NumericKind, QuantizeOptions,
};
use runtime::policy::observation_to_q12;
use runtime::testing::{random_model, SplitMix64};
use runtime::{AgentState, Policy};

const STEPS: u32 = 20;
const SEED: u64 = 2026;

/// Observations and masks, `[step][agent]`.
type Inputs = Vec<Vec<(Vec<f32>, Vec<bool>)>>;

/// A model, its inputs and (for a recording) the trainer's actions `[step][agent]`.
type Source = (Vec<u8>, Inputs, Option<Vec<Vec<usize>>>);

/// The random demo model and its synthetic inputs.
fn synthetic() -> Result<Source, Box<dyn std::error::Error>> {
    let dims: Vec<u32> = match std::env::var("APS_DEMO_DIMS") {
        Ok(v) => v
            .split(',')
            .map(|d| d.trim().parse::<u32>())
            .collect::<Result<_, _>>()
            .map_err(|e| format!("APS_DEMO_DIMS={v:?}: {e}"))?,
        Err(_) => vec![75, 8, 3, 64, 64],
    };
    let &[obs_dim, n_actions, n_agents, d_h, d_e] = dims.as_slice() else {
        return Err("APS_DEMO_DIMS needs five numbers: d_o,n_actions,n_agents,d_h,d_e".into());
    };
    let spec = ModelSpec {
        numeric_kind: NumericKind::F32,
        obs_dim,
        n_actions,
        n_agents,
        d_h,
        d_e,
        features: InputFeatures {
            last_action: true,
            agent_id: true,
            intention_encoder: true,
        },
    };
    let weights = random_model(&spec, SEED)?;
    let (n_agents, obs_dim, n_actions) = (n_agents as usize, obs_dim as usize, n_actions as usize);
    let mut rng = SplitMix64::new(SEED + 1);
    let inputs = (0..STEPS as usize)
        .map(|step| {
            (0..n_agents)
                .map(|agent| {
                    let obs: Vec<f32> = (0..obs_dim)
                        .map(|k| {
                            let phase = (k * 13 + agent * 7) as f32 * 0.1 + step as f32 * 0.3;
                            0.8 * libm::sinf(phase) + 0.2 * rng.next_signed_unit()
                        })
                        .collect();
                    let mut avail: Vec<bool> = (0..n_actions)
                        .map(|_| !rng.next_u64().is_multiple_of(4))
                        .collect();
                    avail[(rng.next_u64() % n_actions as u64) as usize] = true;
                    (obs, avail)
                })
                .collect()
        })
        .collect();
    Ok((weights, inputs, None))
}

/// A trained model and the first episode of its recording, with the recorded actions.
fn trained(weights: &str, recording: &str) -> Result<Source, Box<dyn std::error::Error>> {
    let weights = std::fs::read(weights).map_err(|e| format!("{weights}: {e}"))?;
    let lines = trainer::recording::read_decisions(std::path::Path::new(recording))?;
    let mut inputs: Inputs = Vec::new();
    let mut actions: Vec<Vec<usize>> = Vec::new();
    for (n, rec) in lines.into_iter().enumerate() {
        let t = rec.t as usize;
        if rec.episode != 0 {
            break;
        }
        if t == inputs.len() {
            inputs.push(Vec::new());
            actions.push(Vec::new());
        }
        if t + 1 != inputs.len() || rec.agent != inputs[t].len() {
            return Err(format!("{recording}: decision {} out of order", n + 1).into());
        }
        inputs[t].push((rec.obs, rec.avail));
        actions[t].push(rec.action);
    }
    if inputs.is_empty() {
        return Err(format!("{recording}: no decisions in episode 0").into());
    }
    Ok((weights, inputs, Some(actions)))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let out = PathBuf::from(args.first().map_or("firmware/data", String::as_str));
    let (weights, inputs, recorded) = match args.get(1).map(String::as_str) {
        None => synthetic()?,
        Some("--trained") if args.len() == 4 => trained(&args[2], &args[3])?,
        Some(_) => {
            return Err(
                "usage: make_demo_weights OUT_DIR [--trained WEIGHTS.bin RECORDING.jsonl]".into(),
            )
        }
    };
    // The firmware runs the reference summation order (the Cortex-M default), so the recorded
    // Q bits must be of that order, not of the host's default lane kernels.
    let policy = Policy::from_bytes(&weights)?.with_f32_kernels(F32Kernels::Reference);
    let spec = policy.spec();
    let (n_agents, n_actions) = (inputs[0].len(), spec.n_actions as usize);
    let steps = u32::try_from(inputs.len())?;
    let header = [
        steps,
        u32::try_from(n_agents)?,
        spec.obs_dim,
        spec.n_actions,
    ];

    let mut episode = b"APSE".to_vec();
    for v in header {
        episode.extend_from_slice(&v.to_le_bytes());
    }
    let mut states: Vec<AgentState<64>> = (0..n_agents)
        .map(|_| AgentState::new(&policy))
        .collect::<Result<_, _>>()?;
    let mut last = vec![None; n_agents];
    let mut f32_actions = vec![vec![0usize; n_agents]; inputs.len()];
    let mut crc = Crc32::new();
    let mut actions = String::new();
    for (step, row) in inputs.iter().enumerate() {
        for (agent, (obs, avail)) in row.iter().enumerate() {
            let mut q = vec![0.0; n_actions];
            let d = policy.act_with_q_values(
                &mut states[agent],
                agent,
                obs,
                avail,
                last[agent],
                &mut q,
            )?;
            for v in &q {
                crc.update(&v.to_le_bytes());
            }
            if let Some(want) = recorded.as_ref().map(|r| r[step][agent]) {
                if want != d.action {
                    return Err(format!(
                        "step {step} agent {agent}: runtime action {} but the trainer took {want}",
                        d.action
                    )
                    .into());
                }
            }
            last[agent] = Some(d.action);
            f32_actions[step][agent] = d.action;
            push_decision(
                &mut episode,
                obs.iter().map(|v| v.to_le_bytes()),
                avail,
                d.action,
            )?;
            actions += &d.action.to_string();
        }
        actions.push(' ');
    }
    let q_crc = crc.finish();
    episode.extend_from_slice(&q_crc.to_le_bytes());

    std::fs::create_dir_all(&out)?;
    std::fs::write(out.join("weights.bin"), &weights)?;
    std::fs::write(out.join("episode.bin"), &episode)?;
    println!(
        "wrote {} ({} bytes, {} of weights, {} MACs per decision) and {} ({} bytes)",
        out.join("weights.bin").display(),
        weights.len(),
        policy.weight_bytes(),
        policy.macs_per_decision(),
        out.join("episode.bin").display(),
        episode.len()
    );
    if recorded.is_some() {
        println!(
            "host actions equal the recorded trainer actions on all {} decisions",
            inputs.len() * n_agents
        );
    }
    println!("host actions per step (agents 0..{n_agents}): {actions}");
    println!("host Q-bits CRC-32: {q_crc:#010x}");

    // The integer variants: kind 1 (W_hh in i16) and kind 2 (W_hh in i8).
    for (name, options) in [
        ("int8", QuantizeOptions::default()),
        ("int8_compact", QuantizeOptions::COMPACT),
    ] {
        let weights_int = quantize_int8_file(&weights, &options)?;
        let policy_int = Policy::from_bytes(&weights_int)?;
        let run = integer_episode(&policy_int, header, &inputs, &f32_actions)?;
        let (weights_path, episode_path) = (
            out.join(format!("weights_{name}.bin")),
            out.join(format!("episode_{name}.bin")),
        );
        std::fs::write(&weights_path, &weights_int)?;
        std::fs::write(&episode_path, &run.episode)?;
        println!(
            "{name}: wrote {} ({} bytes, {} of weights) and {}",
            weights_path.display(),
            weights_int.len(),
            policy_int.weight_bytes(),
            episode_path.display()
        );
        println!("{name} host actions per step: {}", run.actions);
        let decisions = inputs.len() * n_agents;
        println!(
            "{name} actions equal to f32 on {} of {decisions} decisions",
            run.same_as_f32
        );
        println!("{name} host Q.12 CRC-32: {:#010x}", run.q_crc);
    }
    let interleaved = quantize_int8_file(&weights, &QuantizeOptions::INTERLEAVED)?;
    let path = out.join("weights_int8_interleaved.bin");
    std::fs::write(&path, &interleaved)?;
    println!(
        "int8_interleaved: wrote {} ({} bytes)",
        path.display(),
        interleaved.len()
    );
    println!(
        "per-agent state: {} bytes (AgentState<64> on this host)",
        std::mem::size_of::<AgentState<64>>()
    );
    Ok(())
}

/// An integer policy's closed loop over the inputs: the `APSQ` episode file and its summary.
struct IntegerEpisode {
    episode: Vec<u8>,
    q_crc: u32,
    actions: String,
    same_as_f32: usize,
}

fn integer_episode(
    policy: &Policy<'_>,
    header: [u32; 4],
    inputs: &Inputs,
    f32_actions: &[Vec<usize>],
) -> Result<IntegerEpisode, Box<dyn std::error::Error>> {
    let n_agents = header[1] as usize;
    let n_actions = header[3] as usize;
    let mut episode = b"APSQ".to_vec();
    for v in header {
        episode.extend_from_slice(&v.to_le_bytes());
    }
    let mut states: Vec<AgentState<64>> = (0..n_agents)
        .map(|_| AgentState::new(policy))
        .collect::<Result<_, _>>()?;
    let mut last = vec![None; n_agents];
    let mut crc = Crc32::new();
    let (mut actions, mut same_as_f32) = (String::new(), 0usize);
    for (row, f32_row) in inputs.iter().zip(f32_actions) {
        for (agent, (obs, avail)) in row.iter().enumerate() {
            let obs_q: Vec<i16> = obs.iter().map(|&v| observation_to_q12(v)).collect();
            let mut q = vec![0i32; n_actions];
            let d = policy.act_fixed_with_q_values(
                &mut states[agent],
                agent,
                &obs_q,
                avail,
                last[agent],
                &mut q,
            )?;
            for v in &q {
                crc.update(&v.to_le_bytes());
            }
            same_as_f32 += usize::from(d.action == f32_row[agent]);
            last[agent] = Some(d.action);
            push_decision(
                &mut episode,
                obs_q.iter().map(|v| v.to_le_bytes()),
                avail,
                d.action,
            )?;
            actions += &d.action.to_string();
        }
        actions.push(' ');
    }
    let q_crc = crc.finish();
    episode.extend_from_slice(&q_crc.to_le_bytes());
    Ok(IntegerEpisode {
        episode,
        q_crc,
        actions,
        same_as_f32,
    })
}

/// One decision of an episode file: the observation's little-endian bytes, the mask (0/1 per
/// action), the expected action.
fn push_decision<const N: usize>(
    episode: &mut Vec<u8>,
    obs: impl Iterator<Item = [u8; N]>,
    avail: &[bool],
    action: usize,
) -> Result<(), std::num::TryFromIntError> {
    for bytes in obs {
        episode.extend_from_slice(&bytes);
    }
    episode.extend(avail.iter().map(|&a| u8::from(a)));
    episode.push(u8::try_from(action)?);
    Ok(())
}
