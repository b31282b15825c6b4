//! Records one episode of a skirmish or football map and writes it as an SVG strip of frames or prints it
//! as ASCII frames.
//!
//! ```text
//! cargo run --release -p aps-envs --example replay -- --map 2s3z --policy heuristic --format svg --out replay.svg
//! cargo run --release -p aps-envs --example replay -- --map corridor --format ascii --every 10
//! ```

use clap::{Parser, ValueEnum};
use envs::replay::{render_ascii, render_svg};
use envs::rollout::{record_episode, ScriptedPolicy};

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Format {
    Ascii,
    Svg,
}

/// Replay of one episode.
#[derive(Debug, Parser)]
struct Args {
    /// Map name.
    #[arg(long, default_value = "3m")]
    map: String,
    /// Ally policy: random, stop or heuristic.
    #[arg(long, default_value = "heuristic")]
    policy: ScriptedPolicy,
    /// Episode seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output format.
    #[arg(long, value_enum, default_value = "ascii")]
    format: Format,
    /// Output file (SVG); ASCII goes to stdout.
    #[arg(long, default_value = "replay.svg")]
    out: std::path::PathBuf,
    /// ASCII: print every n-th frame.
    #[arg(long, default_value_t = 5)]
    every: usize,
    /// ASCII width in characters.
    #[arg(long, default_value_t = 64)]
    cols: usize,
    /// SVG: at most this many panels.
    #[arg(long, default_value_t = 16)]
    panels: usize,
}

fn main() {
    let args = Args::parse();
    let (arena, frames) = match record_episode(&args.map, args.policy, args.seed) {
        Ok(recorded) => recorded,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(2);
        }
    };
    match args.format {
        Format::Ascii => {
            let last = frames.len() - 1;
            for (i, frame) in frames.iter().enumerate() {
                if i % args.every.max(1) == 0 || i == last {
                    println!("{}", render_ascii(&arena, frame, args.cols));
                }
            }
        }
        Format::Svg => {
            if let Err(e) = std::fs::write(&args.out, render_svg(&arena, &frames, args.panels)) {
                eprintln!("error: cannot write {}: {e}", args.out.display());
                std::process::exit(1);
            }
            eprintln!("wrote {} ({} frames)", args.out.display(), frames.len());
        }
    }
}
