//! Prints the decisions the Rust runtime takes on a recorded episode, in the format of the C
//! example (`examples/c/main.c`), so `examples/c/run.sh` can diff the two.
//!
//! ```text
//! cargo run -p aps-runtime-ffi --example expected -- WEIGHTS.bin EPISODE.bin
//! ```

use runtime::{AgentState, Policy};

fn u32_at(b: &[u8], at: usize) -> usize {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]]) as usize
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [weights, episode] = &args[..] else {
        return Err("usage: expected WEIGHTS.bin EPISODE.bin".into());
    };
    let weights = std::fs::read(weights)?;
    let ep = std::fs::read(episode)?;
    let policy = Policy::from_bytes(&weights)?;
    let fixed = &ep[..4] == b"APSQ";
    let (steps, agents, obs_dim, n_actions) = (
        u32_at(&ep, 4),
        u32_at(&ep, 8),
        u32_at(&ep, 12),
        u32_at(&ep, 16),
    );
    let obs_bytes = if fixed { 2 } else { 4 };
    let record = obs_dim * obs_bytes + n_actions + 1;
    let mut states: Vec<AgentState<128>> = (0..agents)
        .map(|_| AgentState::new(&policy))
        .collect::<Result<_, _>>()?;
    let mut last = vec![None; agents];
    let mut at = 20;
    for t in 0..steps {
        for a in 0..agents {
            let rec = ep.get(at..at + record).ok_or("episode truncated")?;
            at += record;
            let avail: Vec<bool> = rec[obs_dim * obs_bytes..obs_dim * obs_bytes + n_actions]
                .iter()
                .map(|&b| b != 0)
                .collect();
            let (action, q) = if fixed {
                let obs: Vec<i16> = rec[..obs_dim * 2]
                    .chunks_exact(2)
                    .map(|c| i16::from_le_bytes([c[0], c[1]]))
                    .collect();
                let mut q = vec![0i32; n_actions];
                let d = policy.act_fixed_with_q_values(
                    &mut states[a],
                    a,
                    &obs,
                    &avail,
                    last[a],
                    &mut q,
                )?;
                (
                    d.action,
                    q.iter().map(|v| format!(" {v}")).collect::<String>(),
                )
            } else {
                let obs: Vec<f32> = rec[..obs_dim * 4]
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect();
                let mut q = vec![0f32; n_actions];
                let d =
                    policy.act_with_q_values(&mut states[a], a, &obs, &avail, last[a], &mut q)?;
                let bits = q.iter().map(|v| format!(" {:08x}", v.to_bits())).collect();
                (d.action, bits)
            };
            println!("{t} {a} {action}{q}");
            last[a] = Some(action);
        }
    }
    Ok(())
}
