//! Integer path against f32 over recorded episodes: quantises an f32 `weights.bin` (or takes a
//! given int8 file), replays a recording through both and prints JSON with greedy-action
//! agreement, max/mean |ΔQ| and hidden-state drift.
//!
//! ```text
//! cargo run --release -p aps-export --example int8_vs_f32 -- WEIGHTS_F32 RECORDING.jsonl \
//!     [--int8 WEIGHTS_INT8] [--recurrent-bits 16] [--write-int8 OUT]
//! cargo run --release -p aps-export --example int8_vs_f32 -- --synthesize OUT.jsonl \
//!     WEIGHTS_F32 [--episodes 8] [--steps 60] [--seed 1]
//! ```
//!
//! # Recording
//! A decision recording as `trainer eval --record` writes it (`trainer::recording`, read here
//! by that module's reader): inputs are replayed as recorded (teacher forcing), so both paths
//! see the same observations and last actions; hidden states reset at each episode start
//! (a new `episode`, or `t` going back).
//!
//! `--random-model OUT d_o,n_actions,n_agents,d_h,d_e SEED` writes a random f32 model
//! (`runtime::testing::random_model`, every input feature on) to test with.
//!
//! `--synthesize` writes such a recording from the f32 policy itself (closed loop, synthetic
//! smooth observations in [−1, 1] with noise, random masks), for testing without a trainer.

use std::collections::HashSet;
use std::error::Error;

use runtime::format::{quantize_int8_file, QuantizeOptions};
use runtime::testing::SplitMix64;
use runtime::{AgentState, Policy};
use serde_json::{json, Value};
use trainer::recording::{read_decisions, RecordLine};

/// State capacity: covers d_h and d_e up to 256.
const H: usize = 256;

fn arg_value(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn main() -> Result<(), Box<dyn Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if let Some(out) = arg_value(&args, "--random-model") {
        let rest: Vec<&String> = args.iter().skip_while(|a| *a != "--random-model").collect();
        let dims: Vec<u32> = rest
            .get(2)
            .ok_or("--random-model OUT d_o,n_actions,n_agents,d_h,d_e SEED")?
            .split(',')
            .map(str::parse)
            .collect::<Result<_, _>>()?;
        let [obs_dim, n_actions, n_agents, d_h, d_e] = dims[..] else {
            return Err("five dimensions: d_o,n_actions,n_agents,d_h,d_e".into());
        };
        let seed: u64 = rest.get(3).map_or(Ok(1), |s| s.parse())?;
        let spec = runtime::format::ModelSpec {
            numeric_kind: runtime::format::NumericKind::F32,
            obs_dim,
            n_actions,
            n_agents,
            d_h,
            d_e,
            features: runtime::format::InputFeatures {
                last_action: true,
                agent_id: true,
                intention_encoder: d_e > 0,
            },
        };
        std::fs::write(&out, runtime::testing::random_model(&spec, seed)?)?;
        eprintln!("wrote {out}");
        return Ok(());
    }
    if let Some(out) = arg_value(&args, "--synthesize") {
        let weights = args
            .iter()
            .skip_while(|a| *a != "--synthesize")
            .nth(2)
            .ok_or("--synthesize OUT WEIGHTS_F32")?;
        let num = |name: &str, default: u64| -> Result<u64, Box<dyn Error>> {
            Ok(arg_value(&args, name).map_or(Ok(default), |v| v.parse())?)
        };
        return synthesize(
            &std::fs::read(weights)?,
            &out,
            num("--episodes", 8)? as usize,
            num("--steps", 60)? as usize,
            num("--seed", 1)?,
        );
    }
    let positional: Vec<&String> = {
        let mut v = Vec::new();
        let mut skip = false;
        for a in &args {
            if skip {
                skip = false;
            } else if a == "--compact" {
                // a flag: takes no value
            } else if a.starts_with("--") {
                skip = true;
            } else {
                v.push(a);
            }
        }
        v
    };
    let [weights_path, recording_path] = positional[..] else {
        return Err(
            "usage: int8_vs_f32 WEIGHTS_F32 RECORDING.jsonl [--int8 FILE] \
                    [--recurrent-bits N] [--compact] [--write-int8 OUT] [--time REPEATS]"
                .into(),
        );
    };
    let f32_file = std::fs::read(weights_path)?;
    let compact = args.iter().any(|a| a == "--compact");
    let options = QuantizeOptions {
        recurrent_bits: arg_value(&args, "--recurrent-bits")
            .map_or(Ok(if compact { 8 } else { 16 }), |v| v.parse())?,
        compact_recurrent: compact,
        row_quads: false,
    };
    let int_file = match arg_value(&args, "--int8") {
        Some(path) => std::fs::read(path)?,
        None => quantize_int8_file(&f32_file, &options)?,
    };
    if let Some(out) = arg_value(&args, "--write-int8") {
        std::fs::write(out, &int_file)?;
    }
    let report = compare(&f32_file, &int_file, recording_path)?;
    let mut report = report;
    report["weights"] = json!(weights_path);
    report["recording"] = json!(recording_path);
    report["recurrent_bits"] = json!(options.recurrent_bits);
    report["int8_file_bytes"] = json!(int_file.len());
    report["f32_file_bytes"] = json!(f32_file.len());
    if let Some(repeats) = arg_value(&args, "--time") {
        report["timing"] = time_paths(&f32_file, &int_file, recording_path, repeats.parse()?)?;
    }
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

#[derive(Default)]
struct Episode {
    steps: u64,
    max_dh: f64,
    final_dh: f64,
}

fn compare(f32_file: &[u8], int_file: &[u8], recording: &str) -> Result<Value, Box<dyn Error>> {
    let pf = Policy::from_bytes(f32_file)?;
    let pq = Policy::from_bytes(int_file)?;
    if pf.spec().obs_dim != pq.spec().obs_dim || pf.spec().n_actions != pq.spec().n_actions {
        return Err("the f32 and int8 files describe different models".into());
    }
    let n_agents = pf.spec().n_agents as usize;
    let n_actions = pf.spec().n_actions as usize;
    let mut sf: Vec<AgentState<H>> = (0..n_agents)
        .map(|_| AgentState::new(&pf))
        .collect::<Result<_, _>>()?;
    let mut sq: Vec<AgentState<H>> = (0..n_agents)
        .map(|_| AgentState::new(&pq))
        .collect::<Result<_, _>>()?;

    let (mut decisions, mut agree, mut sum_dq, mut n_dq, mut max_dq) =
        (0u64, 0u64, 0f64, 0u64, 0f64);
    let (mut max_dh, mut rec_q_max, mut rec_action_agree, mut rec_actions) =
        (0f64, 0f64, 0u64, 0u64);
    let mut episodes: Vec<Episode> = Vec::new();
    let (mut last_t, mut seen): (Option<u64>, HashSet<usize>) = (None, HashSet::new());

    let mut last_episode: Option<u64> = None;
    for (n, rec) in read_decisions(std::path::Path::new(recording))?
        .iter()
        .enumerate()
    {
        let new_episode = episodes.is_empty()
            || last_episode != Some(rec.episode)
            || last_t.is_some_and(|t| rec.t < t)
            || (last_t == Some(rec.t) && seen.contains(&rec.agent));
        if new_episode {
            sf.iter_mut().for_each(AgentState::reset);
            sq.iter_mut().for_each(AgentState::reset);
            episodes.push(Episode::default());
            seen.clear();
        } else if last_t != Some(rec.t) {
            seen.clear();
        }
        if last_t != Some(rec.t) || new_episode {
            if let Some(e) = episodes.last_mut() {
                e.steps += 1;
            }
        }
        seen.insert(rec.agent);
        last_t = Some(rec.t);
        last_episode = Some(rec.episode);

        let (avail, last_action) = (&rec.avail, rec.last_action);
        let (mut qf, mut qq) = (vec![0.0f32; n_actions], vec![0.0f32; n_actions]);
        let (Some(f_state), Some(q_state)) = (sf.get_mut(rec.agent), sq.get_mut(rec.agent)) else {
            return Err(format!("{recording}:{}: agent {} out of range", n + 1, rec.agent).into());
        };
        let df = pf.act_with_q_values(f_state, rec.agent, &rec.obs, avail, last_action, &mut qf)?;
        let dq = pq.act_with_q_values(q_state, rec.agent, &rec.obs, avail, last_action, &mut qq)?;
        decisions += 1;
        agree += u64::from(df.action == dq.action);
        for (a, b) in qf.iter().zip(&qq) {
            let d = f64::from((a - b).abs());
            sum_dq += d;
            n_dq += 1;
            max_dq = max_dq.max(d);
        }
        let dh = f_state
            .hidden()
            .iter()
            .zip(q_state.hidden_q15())
            .map(|(&a, &b)| (f64::from(a) - f64::from(b) / 32768.0).abs())
            .fold(0.0, f64::max);
        max_dh = max_dh.max(dh);
        if let Some(e) = episodes.last_mut() {
            e.max_dh = e.max_dh.max(dh);
            e.final_dh = dh;
        }
        for (a, b) in qf.iter().zip(&rec.q) {
            rec_q_max = rec_q_max.max(f64::from((a - b).abs()));
        }
        rec_actions += 1;
        rec_action_agree += u64::from(rec.action == df.action);
    }
    let longest = episodes
        .iter()
        .enumerate()
        .max_by_key(|(i, e)| (e.steps, std::cmp::Reverse(*i)))
        .map(|(i, e)| (i, e.steps, e.max_dh, e.final_dh));
    let ratio = |a: u64, b: u64| {
        if b == 0 {
            Value::Null
        } else {
            json!(a as f64 / b as f64)
        }
    };
    Ok(json!({
        "episodes": episodes.len(),
        "decisions": decisions,
        "action_agreement": ratio(agree, decisions),
        "action_disagreements": decisions - agree,
        "max_abs_dq": max_dq,
        "mean_abs_dq": if n_dq == 0 { 0.0 } else { sum_dq / n_dq as f64 },
        "max_hidden_drift": max_dh,
        "longest_episode": longest.map(|(i, steps, max_dh, final_dh)| json!({
            "index": i, "steps": steps, "max_hidden_drift": max_dh, "final_hidden_drift": final_dh,
        })),
        "recorded_q_max_abs_diff_f32": if rec_actions > 0 || rec_q_max > 0.0 { json!(rec_q_max) } else { Value::Null },
        "recorded_action_agreement_f32": ratio(rec_action_agree, rec_actions),
    }))
}

/// One recorded decision prepared for timing: agent, episode start, f32 and Q3.12
/// observation, mask, last action.
type Timed = (usize, bool, Vec<f32>, Vec<i16>, Vec<bool>, Option<usize>);
/// One decision of one path.
type ActFn<'a> = dyn FnMut(&mut AgentState<H>, &Timed) -> Result<(), runtime::ActError> + 'a;

/// Host time per decision of both paths over the recording's decisions (inputs as recorded,
/// states reset at each `t = 0`), `repeats` passes each: median and fastest pass, in ns per
/// decision. The int8 path is timed as a user with f32 observations calls it
/// (`act_with_q_values`, which converts them to Q3.12) and on Q3.12 inputs (`act_fixed`).
fn time_paths(
    f32_file: &[u8],
    int_file: &[u8],
    recording: &str,
    repeats: usize,
) -> Result<Value, Box<dyn Error>> {
    let lines = read_decisions(std::path::Path::new(recording))?;
    let inputs: Vec<Timed> = lines
        .iter()
        .map(|r| {
            let obs_q = r
                .obs
                .iter()
                .map(|&v| runtime::policy::observation_to_q12(v))
                .collect();
            (
                r.agent,
                r.t == 0,
                r.obs.clone(),
                obs_q,
                r.avail.clone(),
                r.last_action,
            )
        })
        .collect();
    let pf = Policy::from_bytes(f32_file)?;
    let pq = Policy::from_bytes(int_file)?;
    let n_agents = pf.spec().n_agents as usize;
    let n_actions = pf.spec().n_actions as usize;
    // One pass over every decision with `act`; returns seconds.
    let pass = |act: &mut ActFn<'_>, policy: &Policy<'_>| -> Result<f64, Box<dyn Error>> {
        let mut states: Vec<AgentState<H>> = (0..n_agents)
            .map(|_| AgentState::new(policy))
            .collect::<Result<_, _>>()?;
        let start = std::time::Instant::now();
        for input in &inputs {
            let state = states.get_mut(input.0).ok_or("agent out of range")?;
            if input.1 {
                state.reset();
            }
            act(state, input)?;
        }
        Ok(start.elapsed().as_secs_f64())
    };
    let mut q = vec![0.0f32; n_actions];
    let mut q_fixed = vec![0i32; n_actions];
    let stats = |name: &str,
                 policy: &Policy<'_>,
                 act: &mut ActFn<'_>|
     -> Result<(String, Value), Box<dyn Error>> {
        pass(act, policy)?; // warm-up
        let mut ns: Vec<f64> = (0..repeats.max(1))
            .map(|_| pass(act, policy).map(|s| s * 1e9 / inputs.len().max(1) as f64))
            .collect::<Result<_, _>>()?;
        ns.sort_by(f64::total_cmp);
        Ok((
            name.to_string(),
            json!({"ns_per_decision_median": ns[ns.len() / 2], "ns_per_decision_min": ns[0]}),
        ))
    };
    let f32_path = stats("f32", &pf, &mut |s, i| {
        pf.act_with_q_values(s, i.0, &i.2, &i.4, i.5, &mut q)
            .map(|_| ())
    })?;
    let mut q2 = vec![0.0f32; n_actions];
    let int_f32_in = stats("int8_f32_obs", &pq, &mut |s, i| {
        pq.act_with_q_values(s, i.0, &i.2, &i.4, i.5, &mut q2)
            .map(|_| ())
    })?;
    let int_fixed = stats("int8_q12_obs", &pq, &mut |s, i| {
        pq.act_fixed_with_q_values(s, i.0, &i.3, &i.4, i.5, &mut q_fixed)
            .map(|_| ())
    })?;
    Ok(json!({
        "decisions": inputs.len(),
        "repeats": repeats,
        f32_path.0: f32_path.1,
        int_f32_in.0: int_f32_in.1,
        int_fixed.0: int_fixed.1,
    }))
}

/// Writes a closed-loop recording of the f32 policy on synthetic observations.
fn synthesize(
    f32_file: &[u8],
    out: &str,
    episodes: usize,
    steps: usize,
    seed: u64,
) -> Result<(), Box<dyn Error>> {
    let policy = Policy::from_bytes(f32_file)?;
    let spec = *policy.spec();
    let (obs_dim, n_actions, n_agents) = (
        spec.obs_dim as usize,
        spec.n_actions as usize,
        spec.n_agents as usize,
    );
    let mut rng = SplitMix64::new(seed);
    let mut lines = Vec::new();
    for episode in 0..episodes {
        let mut states: Vec<AgentState<H>> = (0..n_agents)
            .map(|_| AgentState::new(&policy))
            .collect::<Result<_, _>>()?;
        let mut last: Vec<Option<usize>> = vec![None; n_agents];
        // Episodes of different lengths, so "longest" means something.
        let len = steps / 2 + (rng.next_u64() as usize % (steps / 2 + 1));
        for t in 0..len {
            for (agent, state) in states.iter_mut().enumerate() {
                let obs: Vec<f32> = (0..obs_dim)
                    .map(|k| {
                        let phase =
                            (k * 13 + agent * 7 + episode * 3) as f32 * 0.1 + t as f32 * 0.3;
                        0.8 * phase.sin() + 0.2 * rng.next_signed_unit()
                    })
                    .collect();
                let mut mask: Vec<bool> = (0..n_actions)
                    .map(|_| !rng.next_u64().is_multiple_of(4))
                    .collect();
                mask[(rng.next_u64() % n_actions as u64) as usize] = true;
                let mut q = vec![0.0f32; n_actions];
                let d = policy.act_with_q_values(state, agent, &obs, &mask, last[agent], &mut q)?;
                lines.push(RecordLine {
                    episode: episode as u64,
                    t: t as u64,
                    agent,
                    obs,
                    avail: mask,
                    last_action: last[agent],
                    q,
                    action: d.action,
                    attention: None,
                });
                last[agent] = Some(d.action);
            }
        }
    }
    trainer::recording::write_decisions(&lines, std::path::Path::new(out))?;
    eprintln!("wrote {out}: {episodes} episodes of up to {steps} steps, {n_agents} agents");
    Ok(())
}
