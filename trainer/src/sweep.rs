//! `trainer sweep`: a grid of runs (maps × algorithms × named override sets × seeds) from one
//! TOML spec, run N at a time on this machine, resumable, with a status table.
//!
//! ```toml
//! out = "runs/sweeps/football"          # every run lives in out/<map>__<algo>__<set>__seed<S>/
//! maps = ["academy_3_vs_1_with_keeper"]
//! algos = ["qmix", "aps"]
//! seeds = [0, 1, 2]
//! t_max = 2000000
//!
//! [base]                                # overrides for every run (after the map's preset)
//! batch_size = 32
//!
//! [sets.partners_only]                  # named override sets; none given = one set "base"
//! contra_partners_only = true
//! ```
//!
//! A run is **done** when `done.json` (its summary) exists, written last; a run directory
//! without it is resumed from its latest checkpoint (or restarted when it has none), so a
//! killed sweep restarted loses nothing beyond each run's last checkpoint. `failed.txt` holds
//! the error of a run that failed; a restart retries it.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use serde::{Deserialize, Serialize};

use crate::config::{Algo, Config, ConfigError};
use crate::presets;
use crate::run_dir::RunDir;
use crate::training::{self, Progress, RunSummary, TrainError};

/// A sweep spec (see the module docs).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SweepSpec {
    /// Directory holding every run of the sweep.
    pub out: PathBuf,
    /// Maps (`envs::map_names`).
    pub maps: Vec<String>,
    /// Algorithms (`qmix`, `vdn`, `aps`, `aps-no-info`, `aps-no-contra`).
    pub algos: Vec<String>,
    /// Master seeds.
    pub seeds: Vec<u64>,
    /// Env steps per run.
    pub t_max: u64,
    /// Config overrides for every run.
    #[serde(default)]
    pub base: toml::Table,
    /// Named override sets, applied after `base`; empty means one set called `base`.
    #[serde(default)]
    pub sets: toml::Table,
    /// Resources and options of `--executor slurm`'s job array.
    #[serde(default)]
    pub slurm: SlurmSpec,
}

/// `[slurm]`: what each array task of `--executor slurm` asks for. One task trains one run with
/// the trainer's two threads (`learner_threads`), so two CPUs per task is the natural size.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlurmSpec {
    /// `--job-name`.
    pub job_name: String,
    /// `--partition` (none: the cluster's default).
    pub partition: Option<String>,
    /// `--cpus-per-task`.
    pub cpus_per_task: u32,
    /// `--mem` (SLURM's syntax: `4G`, `4000M`, …).
    pub mem: String,
    /// `--time` (SLURM's syntax: `MM`, `HH:MM:SS`, `D-HH:MM:SS`, …).
    pub time: String,
    /// At most this many tasks at once (the array's `%N` throttle).
    pub max_parallel: Option<u32>,
    /// Further `#SBATCH` options, verbatim (e.g. `"--account=myproject"`, `"--qos=low"`).
    pub extra: Vec<String>,
    /// Shell lines run before the trainer in each task (e.g. `"module load gcc"`).
    pub setup: Vec<String>,
    /// The trainer binary the tasks run (none: the one writing the script). It must be
    /// reachable from the compute nodes.
    pub trainer: Option<PathBuf>,
}

impl Default for SlurmSpec {
    fn default() -> Self {
        Self {
            job_name: "aps-sweep".into(),
            partition: None,
            cpus_per_task: 2,
            mem: "4G".into(),
            time: "24:00:00".into(),
            max_parallel: None,
            extra: Vec::new(),
            setup: Vec::new(),
            trainer: None,
        }
    }
}

impl SlurmSpec {
    /// The first field that SLURM would reject, with the reason.
    fn check(&self) -> Result<(), (&'static str, String)> {
        let plain = |v: &str| {
            !v.is_empty()
                && v.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
        };
        if !plain(&self.job_name) {
            return Err((
                "slurm.job_name",
                "letters, digits, `-`, `_`, `.` only".into(),
            ));
        }
        if let Some(p) = self.partition.as_deref().filter(|p| !plain(p)) {
            return Err(("slurm.partition", format!("`{p}` is not a partition name")));
        }
        if self.cpus_per_task == 0 {
            return Err(("slurm.cpus_per_task", "must be positive".into()));
        }
        let digits = self.mem.trim_end_matches(['K', 'M', 'G', 'T']);
        if digits.is_empty() || !digits.chars().all(|c| c.is_ascii_digit()) {
            return Err((
                "slurm.mem",
                format!("`{}` is not a size like 4G or 4000M", self.mem),
            ));
        }
        if self.time.is_empty()
            || !self
                .time
                .chars()
                .all(|c| c.is_ascii_digit() || c == ':' || c == '-')
        {
            return Err((
                "slurm.time",
                format!("`{}` is not a time like 24:00:00 or 2-00:00:00", self.time),
            ));
        }
        if self.max_parallel == Some(0) {
            return Err(("slurm.max_parallel", "must be positive".into()));
        }
        if let Some(e) = self
            .extra
            .iter()
            .find(|e| !e.starts_with('-') || e.contains('\n'))
        {
            return Err((
                "slurm.extra",
                format!("`{e}` is not one sbatch option (like --account=x)"),
            ));
        }
        if let Some(l) = self.setup.iter().find(|l| l.contains('\n')) {
            return Err(("slurm.setup", format!("one line per entry: `{l}`")));
        }
        Ok(())
    }
}

/// What can go wrong with a sweep.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// The spec file could not be read.
    #[error("cannot read sweep spec {path}: {source}")]
    Read {
        /// Spec path.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The spec is not valid TOML or has unknown / missing / mistyped fields.
    #[error("bad sweep spec {path}: {message}")]
    Parse {
        /// Spec path.
        path: String,
        /// Parser message (names the field).
        message: String,
    },
    /// A field of the spec has a bad value.
    #[error("bad sweep spec {path}: field `{field}`: {reason}")]
    Field {
        /// Spec path.
        path: String,
        /// The field.
        field: String,
        /// Why.
        reason: String,
    },
    /// A run's config is invalid (names the run).
    #[error("sweep run {run}: {source}")]
    Config {
        /// Run name.
        run: String,
        /// The config error.
        source: ConfigError,
    },
    /// Another live process is training this run.
    #[error("sweep run {run} is already being trained by {holder}")]
    Busy {
        /// Run name.
        run: String,
        /// Its `running.json`.
        holder: String,
    },
    /// Training the run failed.
    #[error("sweep run {run}: {source}")]
    Train {
        /// Run name.
        run: String,
        /// The training error.
        source: TrainError,
    },
    /// `--executor slurm`: `sbatch` could not be run or refused the script.
    #[error("sbatch {script}: {message}")]
    Submit {
        /// The job script.
        script: String,
        /// What went wrong.
        message: String,
    },
    /// `sweep task --index I` names no run of the grid.
    #[error("sweep task index {index} is out of range: the grid has {runs} runs")]
    Index {
        /// The index.
        index: usize,
        /// Runs in the grid.
        runs: usize,
    },
    /// Filesystem trouble in the sweep directory.
    #[error("sweep: {op} {path}: {source}")]
    Io {
        /// What was being done.
        op: &'static str,
        /// Path.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// One run of the grid with its resolved config.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepRun {
    /// `<map>__<algo>__<set>__seed<S>`.
    pub name: String,
    /// Its run directory.
    pub dir: PathBuf,
    /// Resolved config.
    pub config: Config,
}

/// Where a run stands.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunStatus {
    /// Run name.
    pub name: String,
    /// `done`, `running` (a live process holds it), `started` (unfinished, resumable),
    /// `pending` or `failed`.
    pub state: &'static str,
    /// Env steps of its latest checkpoint (done: of the run).
    pub t_env: u64,
    /// Target env steps.
    pub t_max: u64,
    /// Latest greedy test win rate in `metrics.jsonl`.
    pub last_test_win: Option<f64>,
    /// Final evaluation win rate (done runs).
    pub final_test_win: Option<f64>,
}

const DONE: &str = "done.json";
const FAILED: &str = "failed.txt";
/// Held while a process trains the run: `{"host", "pid", "slurm_job"}`.
const RUNNING: &str = "running.json";

fn io<'a>(op: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> SweepError + 'a {
    move |source| SweepError::Io {
        op,
        path: path.display().to_string(),
        source,
    }
}

impl SweepSpec {
    /// Reads and checks a spec file.
    pub fn from_file(path: &Path) -> Result<Self, SweepError> {
        let text = std::fs::read_to_string(path).map_err(|source| SweepError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses and checks a spec; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, SweepError> {
        let spec: Self = toml::from_str(text).map_err(|e| SweepError::Parse {
            path: origin.into(),
            message: e.to_string(),
        })?;
        let field = |field: &str, reason: String| SweepError::Field {
            path: origin.into(),
            field: field.into(),
            reason,
        };
        for (name, list_len) in [
            ("maps", spec.maps.len()),
            ("algos", spec.algos.len()),
            ("seeds", spec.seeds.len()),
        ] {
            if list_len == 0 {
                return Err(field(name, "must list at least one value".into()));
            }
        }
        let known = envs::map_names();
        if let Some(m) = spec.maps.iter().find(|m| !known.contains(&m.as_str())) {
            return Err(field(
                "maps",
                format!("unknown map `{m}` (known: {})", known.join(", ")),
            ));
        }
        if let Some(e) = spec.algos.iter().find_map(|a| Algo::parse(a).err()) {
            return Err(field("algos", e.to_string()));
        }
        if spec.t_max == 0 {
            return Err(field("t_max", "must be positive".into()));
        }
        if let Some((name, _)) = spec.sets.iter().find(|(_, v)| !v.is_table()) {
            return Err(field(
                &format!("sets.{name}"),
                "must be a table of config keys".into(),
            ));
        }
        spec.slurm
            .check()
            .map_err(|(name, reason)| field(name, reason))?;
        // Every run's config must resolve (unknown keys, bad values) before anything starts.
        spec.runs().map_err(|e| match e {
            SweepError::Config { run, source } => {
                field("base/sets", format!("run {run}: {source}"))
            }
            other => other,
        })?;
        Ok(spec)
    }

    /// The named override sets (`base` alone when none is given).
    fn set_list(&self) -> Vec<(String, toml::Table)> {
        if self.sets.is_empty() {
            return vec![("base".into(), toml::Table::new())];
        }
        self.sets
            .iter()
            .map(|(k, v)| (k.clone(), v.as_table().cloned().unwrap_or_default()))
            .collect()
    }

    /// Every run of the grid, in a fixed order: maps, sets, seeds, algorithms — so a sweep
    /// stopped part-way has the same seeds of every algorithm, the comparison it is for.
    pub fn runs(&self) -> Result<Vec<SweepRun>, SweepError> {
        let mut runs = Vec::new();
        for map in &self.maps {
            for (set, overrides) in self.set_list() {
                for &seed in &self.seeds {
                    for algo in &self.algos {
                        let name = format!("{map}__{algo}__{set}__seed{seed}");
                        let config =
                            self.resolve(map, algo, seed, &overrides)
                                .map_err(|source| SweepError::Config {
                                    run: name.clone(),
                                    source,
                                })?;
                        runs.push(SweepRun {
                            dir: self.out.join(&name),
                            name,
                            config,
                        });
                    }
                }
            }
        }
        Ok(runs)
    }

    /// pymarl2 defaults → the map's preset → `base` → the set → map, algorithm, seed, t_max.
    fn resolve(
        &self,
        map: &str,
        algo: &str,
        seed: u64,
        set: &toml::Table,
    ) -> Result<Config, ConfigError> {
        let mut cfg = Config::default();
        if let Some(p) = presets::for_map(map) {
            presets::apply(&mut cfg, &p)?;
        }
        presets::apply_table(&mut cfg, &self.base)?;
        presets::apply_table(&mut cfg, set)?;
        cfg.map = map.into();
        cfg.algo = Algo::parse(algo)?;
        cfg.seed = seed;
        cfg.t_max = self.t_max;
        cfg.validate()?;
        Ok(cfg)
    }
}

fn read_json(path: &Path) -> Option<serde_json::Value> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

/// The latest `test_battle_won_mean` and the final evaluation of a run's `metrics.jsonl`.
fn metrics_wins(dir: &Path) -> (Option<f64>, Option<f64>) {
    let text = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap_or_default();
    let (mut last, mut fin) = (None, None);
    for line in text.lines() {
        if let Ok(v) = serde_json::from_str::<serde_json::Value>(line) {
            last = v["test_battle_won_mean"].as_f64().or(last);
            fin = v["final_test_battle_won_mean"].as_f64().or(fin);
        }
    }
    (last, fin)
}

/// Where every run of `spec` stands.
pub fn status(spec: &SweepSpec) -> Result<Vec<RunStatus>, SweepError> {
    Ok(spec
        .runs()?
        .into_iter()
        .map(|run| {
            let t_env = if let Some(done) = read_json(&run.dir.join(DONE)) {
                done["t_env"].as_u64().unwrap_or(0)
            } else {
                RunDir::open(&run.dir)
                    .ok()
                    .and_then(|d| d.checkpoint(None).ok())
                    .map_or(0, |(t, _)| t)
            };
            let state = if run.dir.join(DONE).is_file() {
                "done"
            } else if holder(&run.dir).is_some() {
                "running"
            } else if run.dir.join(FAILED).is_file() {
                "failed"
            } else if run.dir.join("config.toml").is_file() {
                "started"
            } else {
                "pending"
            };
            let (last_test_win, final_test_win) = metrics_wins(&run.dir);
            RunStatus {
                name: run.name,
                state,
                t_env,
                t_max: run.config.t_max,
                last_test_win,
                final_test_win,
            }
        })
        .collect())
}

fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_string())
        .or_else(|_| std::env::var("HOSTNAME"))
        .unwrap_or_else(|_| "unknown".into())
}

/// The live holder of a run (`running.json`), if any: a marker of this host counts only while
/// its process exists (a killed run leaves a stale one) and is the process that wrote it — the
/// same boot and the same start time, so a pid the kernel has since given to another process
/// (after a reboot, or a long session later) does not hold the run forever. Another host's
/// marker is trusted.
fn holder(dir: &Path) -> Option<serde_json::Value> {
    let marker = read_json(&dir.join(RUNNING))?;
    if marker["host"].as_str() != Some(host_name().as_str()) {
        return Some(marker);
    }
    if let (Some(boot), Some(now)) = (marker["boot"].as_str(), boot_id()) {
        if boot != now {
            return None;
        }
    }
    let started = process_start(marker["pid"].as_u64()?)?;
    match marker["started"].as_u64() {
        Some(written) if written != started => None,
        _ => Some(marker),
    }
}

/// This boot's id (`/proc/sys/kernel/random/boot_id`), where the kernel has one.
fn boot_id() -> Option<String> {
    std::fs::read_to_string("/proc/sys/kernel/random/boot_id")
        .ok()
        .map(|id| id.trim().to_string())
}

/// When process `pid` of this host started (clock ticks since boot), if it is alive: it exists
/// and is not a zombie (a killed run whose parent has not reaped it yet).
fn process_start(pid: u64) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // `pid (comm) S ppid ...`: the fields follow the last `)`, since comm may contain one; the
    // state is field 3 and the start time field 22 (proc(5)).
    let fields: Vec<&str> = stat[stat.rfind(')')? + 1..].split_whitespace().collect();
    if matches!(fields.first(), Some(&("Z" | "X")) | None) {
        return None;
    }
    fields.get(22 - 3)?.parse().ok()
}

/// Marks a run as held by this process for as long as the guard lives.
struct RunningGuard(PathBuf);

impl RunningGuard {
    fn take(dir: &Path) -> Result<Self, SweepError> {
        std::fs::create_dir_all(dir).map_err(io("create", dir))?;
        let marker = serde_json::json!({
            "host": host_name(),
            "pid": std::process::id(),
            "started": process_start(u64::from(std::process::id())),
            "boot": boot_id(),
            "slurm_job": std::env::var("SLURM_JOB_ID").ok(),
        });
        let path = dir.join(RUNNING);
        crate::atomic_file::write(&path, marker.to_string()).map_err(io("write", &path))?;
        Ok(Self(path))
    }
}

impl Drop for RunningGuard {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Runs one grid cell to its end: fresh, resumed from its latest checkpoint, or skipped when
/// done; refused while another live process holds it.
fn run_one(run: &SweepRun) -> Result<Option<RunSummary>, SweepError> {
    if run.dir.join(DONE).is_file() {
        return Ok(None);
    }
    if let Some(other) = holder(&run.dir) {
        let me = other["pid"].as_u64() == Some(u64::from(std::process::id()))
            && other["host"].as_str() == Some(host_name().as_str());
        if !me {
            return Err(SweepError::Busy {
                run: run.name.clone(),
                holder: other.to_string(),
            });
        }
    }
    let _ = std::fs::remove_file(run.dir.join(FAILED));
    let mut quiet = |_: &Progress| {};
    let resumable = RunDir::open(&run.dir)
        .ok()
        .is_some_and(|d| d.checkpoint(None).is_ok());
    if !resumable && run.dir.exists() {
        std::fs::remove_dir_all(&run.dir).map_err(io("remove", &run.dir))?;
    }
    let _guard = RunningGuard::take(&run.dir)?;
    let trained = if resumable {
        training::resume(&run.dir, Some(run.config.t_max), &mut quiet)
    } else {
        training::train_at(run.config.clone(), &run.dir, &mut quiet)
    };
    let summary = trained.map_err(|source| SweepError::Train {
        run: run.name.clone(),
        source,
    })?;
    let text = serde_json::to_string_pretty(&summary).expect("a summary serialises");
    let done = run.dir.join(DONE);
    crate::atomic_file::write(&done, text).map_err(io("write", &done))?;
    Ok(Some(summary))
}

/// How one run of a sweep ended, when it did not fail.
#[derive(Debug, Clone)]
pub enum Finished {
    /// Trained to its end by this sweep: its summary.
    Trained(RunSummary),
    /// It was done already.
    AlreadyDone,
    /// Another live process is training it (its `running.json`): left to that one. Two sweeps
    /// over overlapping specs share the work this way.
    HeldElsewhere(String),
}

/// How one run of a sweep ended: [`Finished`], or the error.
pub type RunOutcome = Result<Finished, String>;

/// A run's result as a sweep reports it: a run another process holds has not failed.
fn outcome(result: Result<Option<RunSummary>, SweepError>) -> RunOutcome {
    match result {
        Ok(Some(summary)) => Ok(Finished::Trained(summary)),
        Ok(None) => Ok(Finished::AlreadyDone),
        Err(SweepError::Busy { holder, .. }) => Ok(Finished::HeldElsewhere(holder)),
        Err(e) => Err(e.to_string()),
    }
}

/// Runs every unfinished run of `spec`, `jobs` at a time, each in its own process: `exe sweep
/// task SPEC --index I` (what a SLURM array task runs), its output in `<out>/logs/<run>.log`.
/// One process per run keeps concurrent runs' autodiff graphs apart: burn 0.22's graph
/// bookkeeping is process-wide, and two backward passes on two threads can lose each other's
/// gradients (tracel-ai/burn#5573). Returns the runs that failed with their errors.
pub fn run_local_processes(
    spec: &SweepSpec,
    spec_path: &Path,
    exe: &Path,
    jobs: usize,
    on_finish: &(dyn Fn(&str, &RunOutcome) + Sync),
) -> Result<Vec<(String, String)>, SweepError> {
    let logs = spec.out.join("logs");
    std::fs::create_dir_all(&logs).map_err(io("create", &logs))?;
    let runs: Vec<(usize, SweepRun)> = spec.runs()?.into_iter().enumerate().collect();
    Ok(run_pool(runs, jobs, on_finish, |(index, run)| {
        if run.dir.join(DONE).is_file() {
            return Ok(Finished::AlreadyDone);
        }
        if let Some(other) = holder(&run.dir) {
            return Ok(Finished::HeldElsewhere(other.to_string()));
        }
        let log = logs.join(format!("{}.log", run.name));
        run_in_process(exe, spec_path, *index, &log)
            .and_then(|()| read_done(&run.dir).map(Finished::Trained))
    }))
}

/// Runs `work` on every item, `jobs` at a time (threads of this process), reporting each
/// outcome to `on_finish`; returns the failures.
fn run_pool<T: HasRunName + Send>(
    items: Vec<T>,
    jobs: usize,
    on_finish: &(dyn Fn(&str, &RunOutcome) + Sync),
    work: impl Fn(&T) -> RunOutcome + Sync,
) -> Vec<(String, String)> {
    let queue = Mutex::new(items.into_iter());
    let failures = Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..jobs.max(1) {
            scope.spawn(|| loop {
                let Some(item) = queue.lock().expect("queue lock").next() else {
                    break;
                };
                let result = work(&item);
                if let Err(message) = &result {
                    failures
                        .lock()
                        .expect("failures lock")
                        .push((item.run_name().to_string(), message.clone()));
                }
                on_finish(item.run_name(), &result);
            });
        }
    });
    failures.into_inner().expect("failures lock")
}

/// What [`run_pool`] names an item by.
trait HasRunName {
    fn run_name(&self) -> &str;
}

impl HasRunName for SweepRun {
    fn run_name(&self) -> &str {
        &self.name
    }
}

impl HasRunName for (usize, SweepRun) {
    fn run_name(&self) -> &str {
        &self.1.name
    }
}

/// `exe sweep task SPEC --index I`, output appended to `log`; an error names the exit status
/// and the run's `failed.txt` (or the log) when it did not succeed.
fn run_in_process(exe: &Path, spec_path: &Path, index: usize, log: &Path) -> Result<(), String> {
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .map_err(|e| format!("open {}: {e}", log.display()))?;
    let err_file = file
        .try_clone()
        .map_err(|e| format!("open {}: {e}", log.display()))?;
    let status = std::process::Command::new(exe)
        .arg("sweep")
        .arg("task")
        .arg(spec_path)
        .arg("--index")
        .arg(index.to_string())
        .stdout(file)
        .stderr(err_file)
        .status()
        .map_err(|e| format!("start {}: {e}", exe.display()))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("{status}; see {}", log.display()))
    }
}

/// The summary a finished run wrote to `done.json`.
fn read_done(dir: &Path) -> Result<RunSummary, String> {
    let path = dir.join(DONE);
    let text =
        std::fs::read_to_string(&path).map_err(|e| format!("read {}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("parse {}: {e}", path.display()))
}

/// Runs every unfinished run of `spec`, `jobs` at a time (threads of this process; their
/// learner updates take turns, see [`crate::training::UPDATE_LOCK`], so `jobs > 1` only
/// overlaps acting and tests: [`run_local_processes`] is the parallel executor); returns the
/// runs that failed with their errors (also written to their `failed.txt`).
pub fn run_local(
    spec: &SweepSpec,
    jobs: usize,
    on_finish: &(dyn Fn(&str, &RunOutcome) + Sync),
) -> Result<Vec<(String, String)>, SweepError> {
    std::fs::create_dir_all(&spec.out).map_err(io("create", &spec.out))?;
    Ok(run_pool(spec.runs()?, jobs, on_finish, |run| {
        outcome(run_recording_failure(run))
    }))
}

/// Trains run `index` of the grid (one SLURM array task): skips it when done, resumes it from
/// its checkpoint when started (a requeued task continues where it was killed), and writes
/// `failed.txt` when it fails.
pub fn run_task(spec: &SweepSpec, index: usize) -> Result<Option<RunSummary>, SweepError> {
    let runs = spec.runs()?;
    let total = runs.len();
    let run = runs
        .into_iter()
        .nth(index)
        .ok_or(SweepError::Index { index, runs: total })?;
    std::fs::create_dir_all(&spec.out).map_err(io("create", &spec.out))?;
    run_recording_failure(&run)
}

/// `run_one`, writing a failure's error to the run's `failed.txt` (not when another process
/// holds the run: that run has not failed).
fn run_recording_failure(run: &SweepRun) -> Result<Option<RunSummary>, SweepError> {
    let result = run_one(run);
    if let Err(e) = &result {
        if !matches!(e, SweepError::Busy { .. }) {
            let _ = std::fs::create_dir_all(&run.dir);
            let _ = std::fs::write(run.dir.join(FAILED), e.to_string());
        }
    }
    result
}

/// A SLURM job array for the unfinished runs of a sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct SlurmJob {
    /// The `sbatch` script.
    pub script: String,
    /// Grid indices of its array tasks (the runs not yet done).
    pub indices: Vec<usize>,
    /// Where it is written: `<out>/slurm/sweep.sbatch`.
    pub path: PathBuf,
}

fn absolute(path: &Path, cwd: &Path) -> PathBuf {
    if path.is_absolute() {
        path.to_path_buf()
    } else {
        cwd.join(path)
    }
}

/// Single-quotes a word for the shell.
fn sh_quote(word: &str) -> String {
    format!("'{}'", word.replace('\'', r"'\''"))
}

/// The job array of `spec`'s unfinished runs: one task per run (`--array` lists their grid
/// indices), `--requeue` so a preempted or failed node puts the task back in the queue, and
/// each task runs `trainer sweep task SPEC --index $SLURM_ARRAY_TASK_ID`, which resumes its run
/// from the latest checkpoint. Relative paths resolve from `cwd` (the task `cd`s there).
pub fn slurm_job(
    spec: &SweepSpec,
    spec_path: &Path,
    cwd: &Path,
    trainer: &Path,
) -> Result<SlurmJob, SweepError> {
    let runs = spec.runs()?;
    let indices: Vec<usize> = runs
        .iter()
        .enumerate()
        .filter(|(_, r)| !absolute(&r.dir, cwd).join(DONE).is_file())
        .map(|(i, _)| i)
        .collect();
    let out = absolute(&spec.out, cwd);
    let logs = out.join("slurm");
    let s = &spec.slurm;
    let trainer = absolute(s.trainer.as_deref().unwrap_or(trainer), cwd);
    let mut array = indices
        .iter()
        .map(usize::to_string)
        .collect::<Vec<_>>()
        .join(",");
    if let Some(n) = s.max_parallel {
        array.push_str(&format!("%{n}"));
    }
    let mut lines = vec![
        "#!/bin/bash".to_string(),
        format!(
            "# Written by `trainer sweep {} --executor slurm`: one array task per unfinished run.",
            spec_path.display()
        ),
        format!("#SBATCH --job-name={}", s.job_name),
        format!("#SBATCH --array={array}"),
        "#SBATCH --requeue".into(),
        "#SBATCH --open-mode=append".into(),
        "#SBATCH --nodes=1".into(),
        "#SBATCH --ntasks=1".into(),
        format!("#SBATCH --cpus-per-task={}", s.cpus_per_task),
        format!("#SBATCH --mem={}", s.mem),
        format!("#SBATCH --time={}", s.time),
        format!("#SBATCH --chdir={}", cwd.display()),
        format!("#SBATCH --output={}/%A_%a.out", logs.display()),
    ];
    if let Some(p) = &s.partition {
        lines.push(format!("#SBATCH --partition={p}"));
    }
    lines.extend(s.extra.iter().map(|e| format!("#SBATCH {e}")));
    lines.push("set -euo pipefail".into());
    lines.extend(s.setup.iter().cloned());
    lines.push(format!(
        "exec {} sweep task {} --index \"$SLURM_ARRAY_TASK_ID\"",
        sh_quote(&trainer.display().to_string()),
        sh_quote(&absolute(spec_path, cwd).display().to_string())
    ));
    Ok(SlurmJob {
        script: lines.join("\n") + "\n",
        indices,
        path: logs.join("sweep.sbatch"),
    })
}

/// Writes the job's script (creating `<out>/slurm/`).
pub fn write_slurm_job(job: &SlurmJob) -> Result<(), SweepError> {
    let dir = job.path.parent().expect("the script lives in <out>/slurm");
    std::fs::create_dir_all(dir).map_err(io("create", dir))?;
    std::fs::write(&job.path, &job.script).map_err(io("write", &job.path))
}

/// Submits a written job with `sbatch --parsable`; returns the job id.
pub fn submit_slurm_job(job: &SlurmJob) -> Result<String, SweepError> {
    let submit_err = |message: String| SweepError::Submit {
        script: job.path.display().to_string(),
        message,
    };
    let out = std::process::Command::new("sbatch")
        .arg("--parsable")
        .arg(&job.path)
        .output()
        .map_err(|e| submit_err(format!("cannot run sbatch (is SLURM installed?): {e}")))?;
    if !out.status.success() {
        return Err(submit_err(format!(
            "{}: {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    let id = String::from_utf8_lossy(&out.stdout).trim().to_string();
    // `--parsable` prints `id` or `id;cluster`.
    Ok(id.split(';').next().unwrap_or_default().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every spec committed under `sweeps/` parses and resolves into runs (known maps,
    /// algorithms and config keys), so a README command never starts on a broken file.
    #[test]
    fn every_committed_sweep_resolves() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../sweeps");
        let mut specs = 0;
        for entry in std::fs::read_dir(&dir).expect("sweeps/ exists") {
            let path = entry.expect("readable entry").path();
            if path.extension().is_some_and(|e| e == "toml") {
                let spec = SweepSpec::from_file(&path)
                    .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                let runs = spec
                    .runs()
                    .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                assert!(!runs.is_empty(), "{}: no runs", path.display());
                specs += 1;
            }
        }
        assert!(specs >= 10, "only {specs} specs found in {}", dir.display());
    }

    const SPEC: &str = r#"
out = "runs/x"
maps = ["3m", "2s3z"]
algos = ["qmix", "aps"]
seeds = [0, 1]
t_max = 1000
[base]
batch_size = 8
[sets.plain]
[sets.partners]
contra_partners_only = true
"#;

    #[test]
    fn the_grid_expands_in_order_with_resolved_configs() {
        let spec = SweepSpec::from_toml_str(SPEC, "spec").unwrap();
        let runs = spec.runs().unwrap();
        assert_eq!(runs.len(), 2 * 2 * 2 * 2);
        assert_eq!(runs[0].name, "3m__qmix__partners__seed0");
        // Seeds before algorithms: a partial sweep compares the same seeds.
        assert_eq!(runs[1].name, "3m__aps__partners__seed0");
        assert_eq!(runs[2].name, "3m__qmix__partners__seed1");
        assert_eq!(runs[0].dir, Path::new("runs/x/3m__qmix__partners__seed0"));
        let c = &runs[0].config;
        assert_eq!((c.batch_size, c.t_max, c.seed), (8, 1000, 0));
        assert!(c.contra_partners_only);
        assert!(runs.iter().any(|r| r.name == "2s3z__aps__plain__seed1"));
        assert!(runs.iter().all(|r| r.config.final_test_nepisode == 256));
    }

    #[test]
    fn shipped_specs_parse() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../sweeps");
        let mut n = 0;
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_none_or(|e| e != "toml") {
                continue; // a sweep's log beside its spec
            }
            let spec = SweepSpec::from_file(&path).unwrap();
            assert!(!spec.runs().unwrap().is_empty());
            n += 1;
        }
        assert!(n >= 3);
    }

    #[test]
    fn bad_specs_name_the_field() {
        let cases = [
            (SPEC.replace("maps", "mapz"), "mapz"),
            (
                SPEC.replace("\"2s3z\"", "\"4m_vs_nothing\""),
                "4m_vs_nothing",
            ),
            (SPEC.replace("\"aps\"]", "\"apz\"]"), "algos"),
            (SPEC.replace("seeds = [0, 1]", "seeds = []"), "seeds"),
            (SPEC.replace("t_max = 1000", "t_max = 0"), "t_max"),
            (
                SPEC.replace("batch_size = 8", "batch_sise = 8"),
                "batch_sise",
            ),
            (
                SPEC.replace("batch_size = 8", "batch_size = \"big\""),
                "batch_size",
            ),
            (SPEC.replace("t_max = 1000", "t_max = \"long\""), "t_max"),
        ];
        for (text, needle) in cases {
            let err = SweepSpec::from_toml_str(&text, "spec.toml")
                .unwrap_err()
                .to_string();
            assert!(err.contains(needle) && err.contains("spec.toml"), "{err}");
        }
    }

    #[test]
    fn slurm_fields_are_checked_by_name() {
        let cases = [
            ("[slurm]\nmem = \"lots\"", "slurm.mem"),
            ("[slurm]\ncpus = 2", "cpus"),
            ("[slurm]\ncpus_per_task = 0", "slurm.cpus_per_task"),
            ("[slurm]\ntime = \"forever\"", "slurm.time"),
            ("[slurm]\nextra = [\"account=x\"]", "slurm.extra"),
            ("[slurm]\npartition = \"a b\"", "slurm.partition"),
            ("[slurm]\nmax_parallel = 0", "slurm.max_parallel"),
        ];
        for (table, needle) in cases {
            let err = SweepSpec::from_toml_str(&format!("{SPEC}{table}\n"), "spec.toml")
                .unwrap_err()
                .to_string();
            assert!(err.contains(needle), "{table}: {err}");
        }
    }

    #[test]
    fn the_slurm_job_arrays_the_unfinished_runs_with_the_specs_resources() {
        let tmp = tempfile::tempdir().unwrap();
        let text = format!(
            "{SPEC}[slurm]\npartition = \"cpu\"\ncpus_per_task = 4\nmem = \"8G\"\n\
             time = \"2-00:00:00\"\nmax_parallel = 3\nextra = [\"--account=marl\"]\n\
             setup = [\"module load rust\"]\n"
        );
        let spec = SweepSpec::from_toml_str(&text, "spec.toml").unwrap();
        let runs = spec.runs().unwrap();
        // Run 1 is done: no array task for it.
        let done = tmp.path().join(&runs[1].dir);
        std::fs::create_dir_all(&done).unwrap();
        std::fs::write(done.join(DONE), "{}").unwrap();
        let job = slurm_job(
            &spec,
            Path::new("sweeps/x.toml"),
            tmp.path(),
            Path::new("/opt/aps/trainer"),
        )
        .unwrap();
        let expected: Vec<usize> = (0..runs.len()).filter(|&i| i != 1).collect();
        assert_eq!(job.indices, expected);
        let array = expected.iter().map(|i| i.to_string()).collect::<Vec<_>>();
        let lines: Vec<&str> = job.script.lines().collect();
        for want in [
            format!("#SBATCH --array={}%3", array.join(",")),
            "#SBATCH --requeue".into(),
            "#SBATCH --cpus-per-task=4".into(),
            "#SBATCH --mem=8G".into(),
            "#SBATCH --time=2-00:00:00".into(),
            "#SBATCH --partition=cpu".into(),
            "#SBATCH --account=marl".into(),
            format!("#SBATCH --chdir={}", tmp.path().display()),
            format!(
                "#SBATCH --output={}/runs/x/slurm/%A_%a.out",
                tmp.path().display()
            ),
            "module load rust".into(),
            format!(
                "exec '/opt/aps/trainer' sweep task '{}/sweeps/x.toml' --index \"$SLURM_ARRAY_TASK_ID\"",
                tmp.path().display()
            ),
        ] {
            assert!(lines.contains(&want.as_str()), "missing {want}:\n{}", job.script);
        }
        assert_eq!(lines[0], "#!/bin/bash");
        // #SBATCH lines must all come before the first command, or sbatch ignores them.
        let first_command = lines.iter().position(|l| !l.starts_with('#')).unwrap();
        assert!(lines[first_command..]
            .iter()
            .all(|l| !l.starts_with("#SBATCH")));
        assert_eq!(job.path, tmp.path().join("runs/x/slurm/sweep.sbatch"));
    }

    /// A sweep leaves a run that another live process trains to that process: reported as
    /// held, not failed, its directory untouched, by both local executors.
    #[test]
    fn sweeps_leave_a_held_run_to_its_holder_and_do_not_fail_it() {
        let tmp = tempfile::tempdir().unwrap();
        let text = SPEC.replace("runs/x", &tmp.path().join("x").display().to_string());
        let spec = SweepSpec::from_toml_str(&text, "spec.toml").unwrap();
        let runs = spec.runs().unwrap();
        // Every run but the first is done; the first is held by pid 1 (alive, this boot).
        for run in &runs[1..] {
            std::fs::create_dir_all(&run.dir).unwrap();
            std::fs::write(run.dir.join(DONE), "{}").unwrap();
        }
        std::fs::create_dir_all(&runs[0].dir).unwrap();
        let marker = serde_json::json!({
            "host": host_name(), "pid": 1, "started": process_start(1), "boot": boot_id(),
        });
        std::fs::write(runs[0].dir.join(RUNNING), marker.to_string()).unwrap();
        let seen = Mutex::new(Vec::new());
        let record = |name: &str, result: &RunOutcome| {
            let what = match result {
                Ok(Finished::Trained(_)) => "trained".to_string(),
                Ok(Finished::AlreadyDone) => "done".to_string(),
                Ok(Finished::HeldElsewhere(h)) => format!("held {h}"),
                Err(e) => format!("failed {e}"),
            };
            seen.lock().unwrap().push((name.to_string(), what));
        };
        let exe = Path::new("/nonexistent/trainer");
        let failed = run_local(&spec, 1, &record).unwrap();
        assert!(failed.is_empty(), "{failed:?}");
        let failed = run_local_processes(&spec, Path::new("spec.toml"), exe, 2, &record).unwrap();
        assert!(failed.is_empty(), "{failed:?}");
        let seen = seen.into_inner().unwrap();
        assert_eq!(seen.len(), 2 * runs.len());
        for (name, what) in &seen {
            if *name == runs[0].name {
                assert!(
                    what.starts_with("held ") && what.contains("\"pid\":1"),
                    "{what}"
                );
            } else {
                assert_eq!(what, "done", "{name}");
            }
        }
        assert!(!runs[0].dir.join(FAILED).exists());
        let left: Vec<_> = std::fs::read_dir(&runs[0].dir).unwrap().collect();
        assert_eq!(left.len(), 1, "the held run's directory changed");
    }

    #[test]
    fn a_run_held_by_a_live_process_is_running_and_refused_and_a_stale_marker_is_not() {
        let tmp = tempfile::tempdir().unwrap();
        let text = SPEC.replace("runs/x", &tmp.path().join("x").display().to_string());
        let spec = SweepSpec::from_toml_str(&text, "spec.toml").unwrap();
        let run = &spec.runs().unwrap()[0];
        std::fs::create_dir_all(&run.dir).unwrap();
        let mark = |pid: u64| {
            let m = serde_json::json!({"host": host_name(), "pid": pid, "slurm_job": null});
            std::fs::write(run.dir.join(RUNNING), m.to_string()).unwrap();
        };
        // pid 1 always exists: another live process holds the run.
        mark(1);
        assert_eq!(status(&spec).unwrap()[0].state, "running");
        let err = run_one(run).unwrap_err();
        assert!(matches!(err, SweepError::Busy { .. }), "{err}");
        assert!(!run.dir.join(FAILED).exists());
        // A pid that cannot exist: a killed run's stale marker.
        mark(u64::from(u32::MAX));
        assert_eq!(status(&spec).unwrap()[0].state, "pending");
        assert!(holder(&run.dir).is_none());
        // A killed process nobody has reaped yet (a zombie) is dead too.
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = u64::from(child.id());
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        while process_start(pid).is_some() && std::time::Instant::now() < deadline {
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        assert!(
            process_start(pid).is_none(),
            "an exited, unreaped child counts as alive"
        );
        child.wait().unwrap();
        assert!(process_start(u64::from(std::process::id())).is_some());
        // A live pid that is not the writer (the kernel reused it): a marker written by a
        // process that started at another time, or in another boot, is stale.
        let write = |m: serde_json::Value| {
            std::fs::write(run.dir.join(RUNNING), m.to_string()).unwrap();
        };
        let started = process_start(1).expect("pid 1 has a start time");
        let boot = boot_id();
        let host = host_name();
        write(serde_json::json!({"host": host, "pid": 1, "started": started, "boot": boot}));
        assert!(holder(&run.dir).is_some());
        write(serde_json::json!({"host": host, "pid": 1, "started": started + 1, "boot": boot}));
        assert!(holder(&run.dir).is_none(), "a reused pid holds the run");
        assert_eq!(status(&spec).unwrap()[0].state, "pending");
        if boot.is_some() {
            let other =
                serde_json::json!({"host": host, "pid": 1, "started": started, "boot": "x"});
            write(other);
            assert!(
                holder(&run.dir).is_none(),
                "a marker of another boot holds the run"
            );
        }
        // The marker this process writes is its own.
        drop(RunningGuard::take(&run.dir).unwrap());
        let guard = RunningGuard::take(&run.dir).unwrap();
        let mine = holder(&run.dir).expect("this process holds the run");
        assert_eq!(
            mine["started"].as_u64(),
            process_start(u64::from(std::process::id()))
        );
        drop(guard);
        assert!(holder(&run.dir).is_none());
    }
}
