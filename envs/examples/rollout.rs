//! Plays a map with a scripted ally policy against the built-in opponents and prints one JSON
//! line: `{map, policy, episodes, win_rate, mean_return, mean_len, timeout_frac}`.
//!
//! ```text
//! cargo run --release -p aps-envs --example rollout -- --map 3m --policy heuristic --episodes 1024 --seed 0
//! ```

use clap::Parser;
use envs::rollout::{rollout, ScriptedPolicy};

/// Scripted rollouts of a multi-agent map.
#[derive(Debug, Parser)]
struct Args {
    /// Map name (e.g. 3m, 2s3z, MMM2, corridor).
    #[arg(long, default_value = "3m")]
    map: String,
    /// Ally policy: random, stop or heuristic (a mirror match).
    #[arg(long, default_value = "random")]
    policy: ScriptedPolicy,
    /// Number of episodes.
    #[arg(long, default_value_t = 1024)]
    episodes: usize,
    /// Seed of the episode seeds and of the policy's randomness.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

fn main() {
    let args = Args::parse();
    match rollout(&args.map, args.policy, args.episodes, args.seed) {
        Ok(summary) => match serde_json::to_string(&summary) {
            Ok(line) => println!("{line}"),
            Err(e) => {
                eprintln!("error: {e}");
                std::process::exit(1);
            }
        },
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(2);
        }
    }
}
