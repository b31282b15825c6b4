//! `trainer`: train, resume, evaluate, plot and benchmark QMIX / VDN / APS and its ablations.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use trainer::training::{self, Progress};
use trainer::{Algo, Config};

/// mimalloc keeps freed pages for reuse; glibc's malloc returns the learner's large per-update
/// buffers to the kernel and faults them in again every update (measured 135 → 84 ms per QMIX
/// update, `trainer bench`).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// mimalloc's `mi_option_purge_delay` (its index in `mimalloc.h`'s `mi_option_e`, v2 and v3 alike;
/// libmimalloc-sys does not name it).
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// mimalloc's `purge_delay` for the trainer: never return freed memory to the kernel.
const PURGE_DELAY_NEVER: std::ffi::c_long = -1;

/// Keeps freed memory mapped for reuse instead of returning it to the kernel after mimalloc's
/// default delay (1 s in mimalloc v3, which the `mimalloc` crate builds; 10 ms in v2).
///
/// A learner update frees and re-allocates the same few hundred MB of tensors every ≈ 40 ms.
/// With the default, part of those pages still went back to the kernel, and updates faulted
/// them in again as zeroed 2 MiB huge pages: `clear_page_erms` was 20–27 % of the training
/// loop's samples. Never purging halves that share, makes the whole loop faster and raises the
/// peak RSS of a 5m_vs_6m run by 25–150 MB (`docs/results.md`, session 13).
/// `MIMALLOC_PURGE_DELAY` in the environment still wins.
fn keep_freed_pages_between_updates() {
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_some() {
        return;
    }
    #[allow(unsafe_code)]
    // SAFETY: `mi_option_set` stores an integer in mimalloc's option table; it takes no pointers,
    // may be called at any time from any thread, and every value is valid for `purge_delay`.
    unsafe {
        libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, PURGE_DELAY_NEVER)
    };
}

/// QMIX / VDN / APS trainer (pymarl2 defaults) on burn.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Train a new run, or continue one with --resume.
    Run(RunArgs),
    /// Greedy evaluation of a checkpoint; prints JSON.
    Eval {
        /// Run directory.
        #[arg(long)]
        run: PathBuf,
        /// Checkpoint t_env (default: the latest).
        #[arg(long)]
        checkpoint: Option<u64>,
        /// Episodes to play (256, like the final evaluation of `trainer run`: a win-rate
        /// standard error ≤ 0.03).
        #[arg(long, default_value_t = 256)]
        episodes: usize,
        /// Also record every decision of `episodes` greedy episodes (obs, mask, last action,
        /// Q-values, action) as JSONL, for `export verify`.
        #[arg(long)]
        record: Option<PathBuf>,
        /// APS runs: also record the teacher's intention matrix e and the unit positions of
        /// every step as JSONL, for `trainer plot attention`.
        #[arg(long)]
        record_attention: Option<PathBuf>,
    },
    /// Run a grid of runs from a sweep spec (TOML), N at a time, resumable; or `sweep status`.
    #[command(args_conflicts_with_subcommands = true)]
    Sweep {
        /// `status SPEC.toml`: done / started / pending / failed with steps and wins.
        #[command(subcommand)]
        action: Option<SweepAction>,
        /// The sweep spec.
        spec: Option<PathBuf>,
        /// Where the runs execute: `local` (this machine, --jobs at a time) or `slurm` (writes a
        /// job array script to <out>/slurm/sweep.sbatch; --submit hands it to sbatch).
        #[arg(long, default_value = "local")]
        executor: String,
        /// Runs at a time (each uses two threads: size it to half the cores).
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// `--executor slurm`: submit the job array with sbatch.
        #[arg(long)]
        submit: bool,
    },
    /// Per (map, algorithm): median, IQM with a 95 % stratified-bootstrap CI, P(> QMIX) of the
    /// final evaluations (or of the test win at --at), as Markdown.
    Report {
        /// Run directories, or directories holding them.
        #[arg(required_unless_present = "doc")]
        runs: Vec<PathBuf>,
        /// Score each run by its last test win at or before this t_env instead (with --auc:
        /// integrate its tests up to this t_env).
        #[arg(long)]
        at: Option<u64>,
        /// Score each run by the area under its test-win curve (the mean of its test win
        /// rates, 0–1): how fast it learns, not only where it ends.
        #[arg(long)]
        auc: bool,
        /// Instead of the per-arm table, compare each arm with QMIX run by run, paired by seed:
        /// mean difference with a 95 % interval, how many seeds it is higher / level / lower,
        /// and the exact two-sided Wilcoxon signed-rank p-value.
        #[arg(long, conflicts_with = "out")]
        paired: bool,
        /// Compare each arm with the arm of this label (e.g. `aps/no_losses`) on the same map
        /// instead of QMIX, in the P(> ·) column or, with --paired, seed by seed.
        #[arg(long, conflicts_with = "out")]
        against: Option<String>,
        /// Also write report.md, report.json, report_auc.md (the test-win AUC of the finished
        /// runs), runs.md (every finished run: final win, AUC, attention entropy) and the
        /// figures (curves_/bars_/sensitivity_<map>.svg).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Instead, rewrite the tables a Markdown file marks (`<!-- trainer report DIR
        /// [--auc|--at T|--runs|--paired] -->` … `<!-- end trainer report -->`, DIR relative to
        /// the current directory) from their runs, as `trainer report` prints them.
        #[arg(long, conflicts_with_all = ["runs", "at", "auc", "out", "paired", "against"])]
        doc: Option<PathBuf>,
    },
    /// Draw figures (SVG).
    #[command(subcommand)]
    Plot(PlotCommand),
    /// Time one learner update (B=32, T=60, n=5, obs 80, 12 actions) and one acting step; or,
    /// with --loop, the whole training loop on a map; JSON.
    Bench {
        /// Time the real training loop (acting, buffer, updates, target sync; tests off) on
        /// --map with --algo for --seconds after a warm-up that fills the buffer.
        #[arg(long = "loop")]
        whole_loop: bool,
        /// --loop: the map.
        #[arg(long, default_value = "5m_vs_6m", requires = "whole_loop")]
        map: String,
        /// --loop: seconds to time.
        #[arg(long, default_value_t = 30.0, requires = "whole_loop")]
        seconds: f64,
        /// --loop: warm up until the replay buffer is full (`buffer_size` episodes), so the
        /// timing is the steady state of a long run; without it the timing starts after the
        /// first updates, while the buffer still grows.
        #[arg(long, requires = "whole_loop")]
        fill_buffer: bool,
        /// --loop: config overrides on top of `trainer run`'s defaults (repeatable); with
        /// --dump-update --algo mappo|ippo, `ppo_chunk_length` is read from them.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Backend: flex or ndarray.
        #[arg(long, default_value = "flex")]
        backend: String,
        /// Timed updates.
        #[arg(long, default_value_t = 20)]
        iters: usize,
        /// Learner: qmix, qplex, or an APS variant (aps, aps-no-info, aps-no-contra).
        #[arg(long, default_value = "qmix")]
        algo: String,
        /// Time the per-op autodiff GRU unroll instead of the hand-written BPTT (the default).
        #[arg(long)]
        autodiff_unroll: bool,
        /// Threads of one learner update (the trainer's `learner_threads`).
        #[arg(long, default_value_t = 2)]
        learner_threads: usize,
        /// Instead: write three QMIX (`--algo qplex`: QPLEX) updates on a small batch, with the
        /// networks before and after, as JSON for `bench/torch_update_parity.py`; with
        /// `--algo mappo|ippo` two PPO updates for `bench/torch_ppo_parity.py`.
        #[arg(long)]
        dump_update: Option<PathBuf>,
    },
}

#[derive(Subcommand, Debug)]
enum PlotCommand {
    /// Partner-selection heat maps (rows: agents, columns: attended partners) beside the unit
    /// positions, for chosen steps of an episode recorded with `eval --record-attention`.
    Attention {
        /// The recording.
        #[arg(long)]
        record: PathBuf,
        /// Episode to draw.
        #[arg(long, default_value_t = 0)]
        episode: u64,
        /// Steps to draw, comma-separated (default: four spread over the episode).
        #[arg(long, value_delimiter = ',')]
        steps: Vec<u64>,
        /// Output SVG.
        #[arg(long, default_value = "attention.svg")]
        out: PathBuf,
    },
    /// Learning curves: median across runs with a 25–75% band, one line per algorithm.
    Curves {
        /// Run directories.
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// Metric from metrics.jsonl.
        #[arg(long, default_value = "test_battle_won_mean")]
        metric: String,
        /// Grid spacing in env steps (default: the first run's test_interval, else 10000).
        #[arg(long)]
        step: Option<u64>,
        /// Output SVG.
        #[arg(long, default_value = "curves.svg")]
        out: PathBuf,
    },
}

#[derive(Subcommand, Debug)]
enum SweepAction {
    /// Where every run of a sweep stands (JSON lines, then a one-line summary).
    Status {
        /// The sweep spec.
        spec: PathBuf,
    },
    /// Train one run of the grid (what each SLURM array task runs): skip it when done, resume
    /// it from its latest checkpoint when started.
    Task {
        /// The sweep spec.
        spec: PathBuf,
        /// Index of the run in the grid (`$SLURM_ARRAY_TASK_ID`).
        #[arg(long)]
        index: usize,
    },
}

#[derive(clap::Args, Debug)]
struct RunArgs {
    /// TOML preset (keys of the Config struct; missing keys keep pymarl2 defaults). Without a
    /// preset: APS on 3m, 1M steps, batch 32 (`Config::quickstart`), plus the map's preset
    /// from `trainer/presets/maps/` where one ships (the resolved config's `preset` names it).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override a config key, e.g. --set lr=0.0005 (repeatable; applied after the preset).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Algorithm: aps (default), aps-no-info, aps-no-contra, qmix, vdn or qplex.
    #[arg(long)]
    algo: Option<String>,
    /// Map name (see envs::map_names).
    #[arg(long)]
    map: Option<String>,
    /// Master seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Total env steps.
    #[arg(long)]
    t_max: Option<u64>,
    /// Backend: flex (default) or ndarray.
    #[arg(long)]
    backend: Option<String>,
    /// Parent directory of run directories.
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// Continue this run directory from its latest checkpoint (--t-max may extend it).
    #[arg(long)]
    resume: Option<PathBuf>,
    /// No progress bar (log lines only).
    #[arg(long)]
    no_progress: bool,
}

/// Writes log lines above the progress bar.
#[derive(Clone)]
struct BarWriter(ProgressBar);

impl Write for BarWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.suspend(|| std::io::stderr().write_all(buf))?;
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        std::io::stderr().flush()
    }
}

fn init_tracing(bar: &ProgressBar) {
    let bar = bar.clone();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_target(false)
        .with_writer(move || BarWriter(bar.clone()))
        .init();
}

fn resolve_config(args: &RunArgs) -> anyhow::Result<Config> {
    let base = match &args.config {
        Some(path) => Config::from_file(path)?,
        None => Config::quickstart(),
    };
    let apply_cli = |cfg: &mut Config| -> anyhow::Result<()> {
        for s in &args.set {
            cfg.set(s)?;
        }
        if let Some(a) = &args.algo {
            cfg.algo = Algo::parse(a)?;
        }
        if let Some(m) = &args.map {
            cfg.map = m.clone();
        }
        if let Some(s) = args.seed {
            cfg.seed = s;
        }
        if let Some(t) = args.t_max {
            cfg.t_max = t;
        }
        if let Some(b) = &args.backend {
            cfg.set(&format!("backend={b}"))?;
        }
        Ok(())
    };
    let mut cfg = base.clone();
    apply_cli(&mut cfg)?;
    // Without --config: base, then the map's preset, then the command line.
    if let (None, Some(preset)) = (&args.config, trainer::presets::for_map(&cfg.map)) {
        cfg = base;
        trainer::presets::apply(&mut cfg, &preset)?;
        apply_cli(&mut cfg)?;
    }
    cfg.validate()?;
    Ok(cfg)
}

fn run_plot(plot: PlotCommand) -> anyhow::Result<()> {
    use trainer::plot::{attention, curves};
    match plot {
        PlotCommand::Attention {
            record,
            episode,
            steps,
            out,
        } => {
            let recorded = trainer::recording::read_attention(&record)?;
            let picked = attention::pick_steps(&recorded, episode, &steps)?;
            let title = format!("{} — episode {episode}", record.display());
            attention::draw(&picked, &title, &out)?;
            let ts: Vec<u64> = picked.iter().map(|s| s.t).collect();
            eprintln!("wrote {} (steps {ts:?})", out.display());
        }
        PlotCommand::Curves {
            runs,
            metric,
            step,
            out,
        } => {
            let curves = runs
                .iter()
                .map(|dir| curves::read_run(dir, &metric))
                .collect::<Result<Vec<_>, _>>()?;
            let step = match step {
                Some(s) => s,
                None => trainer::run_dir::RunDir::open(&runs[0])
                    .and_then(|d| d.config())
                    .map_or(10_000, |c| c.test_interval),
            };
            let bands = curves::bands(&curves, step.max(1) as f64);
            let maps: std::collections::BTreeSet<&str> =
                curves.iter().map(|c| c.map.as_str()).collect();
            let title = maps.into_iter().collect::<Vec<_>>().join(", ");
            curves::draw(&bands, &metric, &title, &out)?;
            println!("{}", serde_json::to_string_pretty(&bands)?);
            eprintln!("wrote {}", out.display());
        }
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    keep_freed_pages_between_updates();
    let cli = Cli::parse();
    trainer::helper_threads::pin_global_pool();
    match cli.command {
        Command::Run(args) => {
            let bar = if args.no_progress {
                ProgressBar::hidden()
            } else {
                ProgressBar::new(1)
            };
            bar.set_style(
                ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} env steps  {msg}  [{elapsed_precise} < {eta_precise}]",
                )
                .context("progress template")?,
            );
            bar.enable_steady_tick(Duration::from_millis(500));
            init_tracing(&bar);
            let mut on_progress = |p: &Progress| {
                bar.set_length(p.t_max);
                bar.set_position(p.t_env);
                bar.set_message(format!(
                    "{:.0} steps/s  ε {:.3}  test win {}",
                    p.steps_per_s,
                    p.epsilon,
                    p.last_test_win
                        .map_or("-".into(), |w| format!("{:.1}%", 100.0 * w))
                ));
            };
            let summary = match &args.resume {
                Some(dir) => training::resume(dir, args.t_max, &mut on_progress)
                    .with_context(|| format!("resuming {}", dir.display()))?,
                None => {
                    let cfg = resolve_config(&args)?;
                    training::train(cfg, &args.runs_dir, &mut on_progress)?
                }
            };
            bar.finish_and_clear();
            // The deployable policy: the latest checkpoint's execution path as weights.bin.
            let weights = summary.run_dir.join("weights.bin");
            let exported = trainer::deploy::export_run(&summary.run_dir, &weights)
                .with_context(|| format!("exporting {}", weights.display()))?;
            tracing::info!(
                "exported {} ({} bytes, {} parameters); run directory: {}",
                weights.display(),
                exported.bytes,
                exported.parameters,
                summary.run_dir.display()
            );
            println!("{}", serde_json::to_string_pretty(&summary)?);
        }
        Command::Eval {
            run,
            checkpoint,
            episodes,
            record,
            record_attention,
        } => {
            let report = training::evaluate(&run, checkpoint, episodes)
                .with_context(|| format!("evaluating {}", run.display()))?;
            println!("{}", serde_json::to_string_pretty(&report)?);
            if record.is_some() || record_attention.is_some() {
                let recording = trainer::deploy::record_run(
                    &run,
                    checkpoint,
                    episodes,
                    record_attention.is_some(),
                )
                .with_context(|| format!("recording {}", run.display()))?;
                if let Some(path) = record {
                    trainer::recording::write_decisions(&recording.decisions, &path)?;
                    eprintln!(
                        "recorded {} decisions to {}",
                        recording.decisions.len(),
                        path.display()
                    );
                }
                if let Some(path) = record_attention {
                    trainer::recording::write_attention(&recording.steps, &path)?;
                    eprintln!(
                        "recorded the intention matrix of {} steps to {}",
                        recording.steps.len(),
                        path.display()
                    );
                }
            }
        }
        Command::Plot(plot) => run_plot(plot)?,
        Command::Report { doc: Some(doc), .. } => {
            let text = std::fs::read_to_string(&doc)
                .with_context(|| format!("reading {}", doc.display()))?;
            let (synced, blocks) = trainer::report::doc::sync(&text, Path::new("."))
                .with_context(|| format!("{}", doc.display()))?;
            if synced == text {
                eprintln!("{}: {blocks} tables, all current", doc.display());
            } else {
                trainer::atomic_file::write(&doc, &synced)
                    .with_context(|| format!("replacing {}", doc.display()))?;
                eprintln!("{}: {blocks} tables, rewritten", doc.display());
            }
        }
        Command::Report {
            runs,
            at,
            auc,
            paired,
            against,
            out,
            ..
        } => {
            use trainer::report::Scoring;
            let scoring = match (auc, at) {
                (true, until) => Scoring::Auc { until },
                (false, Some(t)) => Scoring::At(t),
                (false, None) => Scoring::Final,
            };
            let trainer::report::Collected { scores, skipped } =
                trainer::report::collect(&runs, scoring)?;
            for (dir, reason) in &skipped {
                eprintln!("skipped {}: {reason}", dir.display());
            }
            if paired {
                let pairs = trainer::report::paired_rows(
                    &scores,
                    trainer::report::BOOTSTRAP_REPS,
                    against.as_deref(),
                );
                print!(
                    "{}",
                    trainer::report::paired_markdown(&pairs, &scoring.describe())
                );
                return Ok(());
            }
            let rows = trainer::report::rows_against(
                &scores,
                trainer::report::BOOTSTRAP_REPS,
                against.as_deref(),
            );
            let what = scoring.describe();
            let table = trainer::report::markdown_against(
                &rows,
                &what,
                against.as_deref().unwrap_or("QMIX"),
            );
            print!("{table}");
            if let Some(dir) = out {
                std::fs::create_dir_all(&dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
                std::fs::write(dir.join("report.md"), &table)?;
                // The same runs by how fast they learned (finished runs, whole curves).
                let auc = Scoring::Auc { until: None };
                let aucs = trainer::report::collect(&runs, auc).ok();
                if !matches!(scoring, Scoring::Auc { .. }) {
                    if let Some(c) = &aucs {
                        let auc_rows =
                            trainer::report::rows(&c.scores, trainer::report::BOOTSTRAP_REPS);
                        let auc_table = trainer::report::markdown(&auc_rows, &auc.describe());
                        std::fs::write(dir.join("report_auc.md"), auc_table)?;
                    }
                }
                // Every finished run on its own line (final win, AUC, attention entropy).
                if let Ok(finals) = trainer::report::collect(&runs, Scoring::Final) {
                    let aucs = aucs.map(|c| c.scores).unwrap_or_default();
                    let per_run = trainer::report::runs_markdown(&finals.scores, &aucs);
                    std::fs::write(dir.join("runs.md"), per_run)?;
                }
                std::fs::write(
                    dir.join("report.json"),
                    serde_json::to_string_pretty(&rows)?,
                )?;
                for path in
                    trainer::report::figures(&scores, &rows, &dir, trainer::report::BOOTSTRAP_REPS)?
                {
                    eprintln!("wrote {}", path.display());
                }
            }
        }
        Command::Sweep {
            action: Some(SweepAction::Status { spec }),
            ..
        } => {
            let spec = trainer::sweep::SweepSpec::from_file(&spec)?;
            let all = trainer::sweep::status(&spec)?;
            print_lines(
                all.iter()
                    .map(|s| serde_json::to_string(s).expect("a status serialises")),
            )?;
            let count = |state: &str| all.iter().filter(|s| s.state == state).count();
            eprintln!(
                "{} runs: {} done, {} running, {} started, {} pending, {} failed",
                all.len(),
                count("done"),
                count("running"),
                count("started"),
                count("pending"),
                count("failed")
            );
        }
        Command::Sweep {
            action: Some(SweepAction::Task { spec, index }),
            ..
        } => {
            let spec = trainer::sweep::SweepSpec::from_file(&spec)?;
            match trainer::sweep::run_task(&spec, index)? {
                Some(s) => eprintln!(
                    "done task {index}: t_env {}, final test win {}",
                    s.t_env,
                    s.final_test_win.map_or("-".into(), |w| format!("{w:.3}"))
                ),
                None => eprintln!("skip task {index}: already done"),
            }
        }
        Command::Sweep {
            action: None,
            spec,
            executor,
            submit,
            ..
        } if executor == "slurm" => {
            let spec_path =
                spec.context("trainer sweep needs a SPEC.toml (or `sweep status SPEC.toml`)")?;
            let spec = trainer::sweep::SweepSpec::from_file(&spec_path)?;
            let cwd = std::env::current_dir()?;
            let exe = std::env::current_exe()?;
            let job = trainer::sweep::slurm_job(&spec, &spec_path, &cwd, &exe)?;
            if job.indices.is_empty() {
                eprintln!(
                    "sweep {}: every run is done; nothing to submit",
                    spec_path.display()
                );
                return Ok(());
            }
            trainer::sweep::write_slurm_job(&job)?;
            eprintln!(
                "sweep {}: {} array tasks in {}",
                spec_path.display(),
                job.indices.len(),
                job.path.display()
            );
            if submit {
                let id = trainer::sweep::submit_slurm_job(&job)?;
                println!("{id}");
                eprintln!(
                    "submitted job array {id}; watch it with `trainer sweep status {}`",
                    spec_path.display()
                );
            } else {
                eprintln!(
                    "submit it with `sbatch {}` (or rerun with --submit)",
                    job.path.display()
                );
            }
        }
        Command::Sweep {
            action: None,
            spec,
            executor,
            jobs,
            ..
        } => {
            let spec_path =
                spec.context("trainer sweep needs a SPEC.toml (or `sweep status SPEC.toml`)")?;
            let spec = trainer::sweep::SweepSpec::from_file(&spec_path)?;
            anyhow::ensure!(
                executor == "local",
                "unknown executor `{executor}` (known: local, slurm)"
            );
            let total = spec.runs()?.len();
            eprintln!(
                "sweep {}: {total} runs, {jobs} at a time, in {}",
                spec_path.display(),
                spec.out.display()
            );
            use trainer::sweep::Finished;
            let held = std::sync::atomic::AtomicUsize::new(0);
            let on_finish = |name: &str, result: &trainer::sweep::RunOutcome| match result {
                Ok(Finished::Trained(s)) => eprintln!(
                    "done {name}: t_env {}, final test win {}",
                    s.t_env,
                    s.final_test_win.map_or("-".into(), |w| format!("{w:.3}"))
                ),
                Ok(Finished::AlreadyDone) => eprintln!("skip {name}: already done"),
                Ok(Finished::HeldElsewhere(holder)) => {
                    held.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    eprintln!("skip {name}: another process is training it ({holder})");
                }
                Err(e) => eprintln!("FAILED {name}: {e}"),
            };
            // One run: in this process. More: one process per run (`sweep task`), so that
            // concurrent runs' autodiff graphs never share burn's process-wide bookkeeping.
            let failed = if jobs > 1 {
                let exe = std::env::current_exe()?;
                trainer::sweep::run_local_processes(&spec, &spec_path, &exe, jobs, &on_finish)?
            } else {
                trainer::sweep::run_local(&spec, jobs, &on_finish)?
            };
            let held = held.into_inner();
            if held > 0 {
                eprintln!(
                    "{held} of {total} runs were left to the processes training them; \
                     `trainer sweep status {}` shows when they are done",
                    spec_path.display()
                );
            }
            anyhow::ensure!(failed.is_empty(), "{} of {total} runs failed", failed.len());
        }
        Command::Bench {
            whole_loop: true,
            map,
            seconds,
            fill_buffer,
            set,
            backend,
            algo,
            ..
        } => {
            let mut cfg = Config::quickstart();
            cfg.map = map;
            cfg.algo = Algo::parse(&algo)?;
            cfg.set(&format!("backend={backend}"))?;
            for s in &set {
                cfg.set(s)?;
            }
            let warmup = if fill_buffer {
                training::LoopWarmup::FullBuffer
            } else {
                training::LoopWarmup::FirstUpdates
            };
            let report = training::bench_loop(cfg, seconds, warmup)?;
            println!("{}", serde_json::to_string_pretty(&report)?);
        }
        Command::Bench {
            backend,
            iters,
            algo,
            autodiff_unroll,
            learner_threads,
            dump_update,
            set,
            ..
        } => {
            let mut cfg = Config::default();
            cfg.set(&format!("backend={backend}"))?;
            // The PPO dump reads `ppo_chunk_length` from the overrides.
            let chunk_length = {
                let mut c = Config::default();
                for s in &set {
                    c.set(s)?;
                }
                c.ppo_chunk_length
            };
            let device = cfg.backend.device()?;
            let algo = Algo::parse(&algo)?;
            if let Some(path) = dump_update {
                use trainer::learners::CriticInput;
                let dump = match algo {
                    Algo::Qmix => trainer::bench::update_parity_dump(&device, false),
                    Algo::Qplex => trainer::bench::update_parity_dump(&device, true),
                    Algo::Mappo => trainer::bench::ppo_parity_dump(
                        &device,
                        CriticInput::GlobalState,
                        chunk_length,
                    ),
                    Algo::Ippo => {
                        trainer::bench::ppo_parity_dump(&device, CriticInput::Local, chunk_length)
                    }
                    other => anyhow::bail!(
                        "--dump-update writes qmix, qplex, mappo or ippo updates, not {}",
                        other.name()
                    ),
                };
                std::fs::write(&path, serde_json::to_string(&dump)?)
                    .with_context(|| format!("writing {}", path.display()))?;
                eprintln!("wrote {}", path.display());
                return Ok(());
            }
            let aps = match algo {
                Algo::Qmix | Algo::Qplex => None,
                Algo::Vdn | Algo::Mappo | Algo::Ippo => anyhow::bail!(
                    "the update bench times qmix, qplex or an APS variant, not {} (time it with `bench --loop`)",
                    algo.name()
                ),
                aps => aps.aps_variant(),
            };
            let bench = trainer::bench::BenchConfig {
                iters,
                aps,
                qplex: algo == Algo::Qplex,
                autodiff_unroll,
                threads: learner_threads.max(1),
                ..Default::default()
            };
            let report = trainer::bench::run(bench, &device, &backend);
            println!("{}", serde_json::to_string_pretty(&report)?);
        }
    }
    Ok(())
}

/// Prints lines to stdout; a reader that closes the pipe early (`| head -1`) ends the output
/// quietly instead of panicking.
fn print_lines(lines: impl IntoIterator<Item = String>) -> anyhow::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    for line in lines {
        match writeln!(out, "{line}") {
            Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => return Ok(()),
            other => other?,
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(unsafe_code)]
    fn purge_delay_is_the_option_the_trainer_sets() {
        // SAFETY: `mi_option_get` / `mi_option_set` read and write integers in mimalloc's
        // option table; no pointers are involved.
        let get = || unsafe { libmimalloc_sys::mi_option_get(MI_OPTION_PURGE_DELAY) };
        if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
            // The default purge delay: 1000 ms in mimalloc v3's options.c, 10 ms in v2's. A wrong
            // index would read another option's default (0, 1, 8, 16, 100, ...).
            let before = get();
            assert!(
                [10, 1000, PURGE_DELAY_NEVER].contains(&before),
                "read {before}"
            );
            keep_freed_pages_between_updates();
            assert_eq!(get(), PURGE_DELAY_NEVER);
        }
    }
}
