//! `export`: checkpoint → `weights.bin` / ONNX, plus `inspect` and `verify`.
//!
//! ```text
//! export --run runs/3m__aps__seed0__… [--checkpoint T] --to weights.bin [--format onnx]
//! export --run runs/3m__aps__seed0__… --quantize int8 [--recurrent-bits 16] --to w8.bin
//! export --weights weights.bin --quantize int8 --to w8.bin
//! export --weights weights.bin --format onnx --to agent.onnx
//! export inspect weights.bin
//! export verify --weights weights.bin --record episodes.jsonl
//! ```

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};
use export::record::{read_record, verify};
use export::{onnx, DeployModel};
use runtime::format::QuantizeOptions;
use runtime::Policy;

/// Turns a trained policy into deployable files and checks them.
#[derive(Debug, Parser)]
#[command(version, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    convert: ConvertArgs,
}

#[derive(Debug, clap::Args)]
struct ConvertArgs {
    /// Source: a trainer run directory (its latest checkpoint unless --checkpoint).
    #[arg(long, conflicts_with = "weights")]
    run: Option<PathBuf>,
    /// Checkpoint t_env to export (with --run).
    #[arg(long, requires = "run")]
    checkpoint: Option<u64>,
    /// Source: an existing weights.bin (e.g. to convert it to ONNX).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Output file.
    #[arg(long)]
    to: Option<PathBuf>,
    /// Output format.
    #[arg(long, value_enum, default_value = "bin")]
    format: Format,
    /// Numeric kind of the weights.bin written: f32 (as trained), int8 (the runtime's
    /// integer path: i8 weights with per-row requantisation, W_hh in i16, no floating point at
    /// run time) or int8-compact (W_hh in i8 too: smaller and faster on a microcontroller).
    #[arg(long, value_enum, default_value = "f32")]
    quantize: Quantize,
    /// int8: bits of the recurrent weights W_hh (default 16 for int8, in i16; 8 gives an
    /// all-8-bit model; int8-compact takes 2 to 8, default 8).
    #[arg(long, value_parser = clap::value_parser!(u32).range(2..=16))]
    recurrent_bits: Option<u32>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Quantize {
    /// Keep f32.
    F32,
    /// Quantise to int8 (numeric kind 1).
    Int8,
    /// Quantise to int8 with W_hh in i8 too (numeric kind 2).
    Int8Compact,
    /// int8-compact's numbers with the rows stored in quads (numeric kind 3): the same
    /// decisions, the Cortex-M4's fastest kernel.
    Int8Interleaved,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Format {
    /// The runtime's weights.bin.
    Bin,
    /// ONNX (opset 14, GRU op).
    Onnx,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Prints the header and sizes of a weights file, or the loader's error (exit 2).
    Inspect {
        /// The weights file.
        file: PathBuf,
    },
    /// Replays a recording through the runtime: greedy-action agreement and |ΔQ| as JSON.
    Verify {
        /// The weights file.
        #[arg(long)]
        weights: PathBuf,
        /// The recording (`trainer eval --record`).
        #[arg(long)]
        record: PathBuf,
        /// Fail (exit 1) if the largest |ΔQ| exceeds this.
        #[arg(long)]
        max_dq: Option<f64>,
        /// Fail (exit 1) if the greedy-action agreement is below this fraction.
        #[arg(long)]
        min_agreement: Option<f64>,
    },
}

/// Prints a line to stdout; a closed pipe (`export … | head`) ends the output quietly instead
/// of panicking like `println!`.
fn say(text: &str) -> anyhow::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}") {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => Ok(other?),
    }
}

fn read(path: &Path) -> anyhow::Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))
}

fn inspect(file: &Path) -> anyhow::Result<ExitCode> {
    let bytes = read(file)?;
    match Policy::from_bytes(&bytes) {
        Ok(policy) => {
            let s = policy.spec();
            let report = serde_json::json!({
                "file": file.display().to_string(),
                "bytes": bytes.len(),
                "numeric_kind": format!("{:?}", s.numeric_kind),
                "obs_dim": s.obs_dim,
                "n_actions": s.n_actions,
                "n_agents": s.n_agents,
                "d_h": s.d_h,
                "d_e": s.d_e,
                "last_action": s.features.last_action,
                "agent_id": s.features.agent_id,
                "intention_encoder": s.features.intention_encoder,
                "parameters": s.parameter_count(),
                "weight_bytes": policy.weight_bytes(),
                "macs_per_decision": policy.macs_per_decision(),
            });
            say(&serde_json::to_string_pretty(&report)?)?;
            Ok(ExitCode::SUCCESS)
        }
        Err(e) => {
            eprintln!("{}: {e}", file.display());
            Ok(ExitCode::from(2))
        }
    }
}

fn convert(args: &ConvertArgs) -> anyhow::Result<ExitCode> {
    let Some(to) = &args.to else {
        anyhow::bail!("give a source (--run DIR or --weights FILE) and --to FILE, or a subcommand (see --help)");
    };
    let (model, summary) = match (&args.run, &args.weights) {
        (Some(run), _) => {
            let (model, summary) = export::checkpoint::from_run(run, args.checkpoint)
                .with_context(|| format!("cannot export {}", run.display()))?;
            (model, Some(summary))
        }
        (None, Some(source)) => (
            DeployModel::from_weights_bin(&read(source)?)
                .with_context(|| format!("{} is not a valid weights file", source.display()))?,
            None,
        ),
        (None, None) => anyhow::bail!("give a source: --run DIR or --weights FILE"),
    };
    let bytes = match (args.format, args.quantize) {
        (Format::Bin, Quantize::F32) => model.to_weights_bin()?,
        (Format::Bin, Quantize::Int8) => {
            let options = QuantizeOptions {
                recurrent_bits: args.recurrent_bits.unwrap_or(16),
                compact_recurrent: false,
                row_quads: false,
            };
            export::quantize_int8(&model, &options)?
        }
        (Format::Bin, quantize @ (Quantize::Int8Compact | Quantize::Int8Interleaved)) => {
            let recurrent_bits = args.recurrent_bits.unwrap_or(8);
            if recurrent_bits > 8 {
                anyhow::bail!(
                    "--quantize {} stores W_hh in i8: --recurrent-bits must be 2 to 8 \
                     (got {recurrent_bits}; use --quantize int8 for more)",
                    quantize
                        .to_possible_value()
                        .map_or_else(String::new, |v| v.get_name().to_owned())
                );
            }
            let options = QuantizeOptions {
                recurrent_bits,
                compact_recurrent: true,
                row_quads: quantize == Quantize::Int8Interleaved,
            };
            export::quantize_int8(&model, &options)?
        }
        (Format::Onnx, Quantize::F32) => onnx::to_onnx_bytes(&model)?,
        (Format::Onnx, Quantize::Int8 | Quantize::Int8Compact | Quantize::Int8Interleaved) => {
            anyhow::bail!("ONNX export is f32 only: drop --quantize int8 or write --format bin")
        }
    };
    trainer::atomic_file::write(to, &bytes)
        .with_context(|| format!("cannot write {}", to.display()))?;
    let report = serde_json::json!({
        "wrote": to.display().to_string(),
        "format": format!("{:?}", args.format).to_lowercase(),
        "numeric_kind": format!("{:?}", args.quantize).to_lowercase(),
        "bytes": bytes.len(),
        "kept": "f_xi, f_phi (APS intention encoder, if present), fc1, GRU cell, fc2",
        "kept_parameters": model.parameter_count(),
        "dropped": "mixer, teacher attention, identity encoder, target networks",
        "summary": summary,
    });
    say(&serde_json::to_string_pretty(&report)?)?;
    Ok(ExitCode::SUCCESS)
}

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    match &cli.command {
        Some(Command::Inspect { file }) => inspect(file),
        Some(Command::Verify {
            weights,
            record,
            max_dq,
            min_agreement,
        }) => {
            let bytes = read(weights)?;
            let policy = Policy::from_bytes(&bytes)
                .map_err(|e| anyhow::anyhow!("{}: {e}", weights.display()))?;
            let lines = read_record(record)?;
            let report = verify(&policy, &lines).map_err(|e| anyhow::anyhow!("{e}"))?;
            say(&serde_json::to_string(&report)?)?;
            let dq_ok = max_dq.is_none_or(|tol| report.max_abs_dq <= tol);
            let agree_ok = min_agreement.is_none_or(|min| report.action_agreement >= min);
            if dq_ok && agree_ok {
                Ok(ExitCode::SUCCESS)
            } else {
                eprintln!("verify: the runtime disagrees with the recording beyond the limits");
                Ok(ExitCode::FAILURE)
            }
        }
        None => convert(&cli.convert),
    }
}

fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
