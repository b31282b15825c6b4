//! The run directory: `runs/{map}__{algo}__seed{S}__{timestamp}/` with `config.toml`,
//! `metrics.jsonl`, `log.txt`, `env_info.json` (the environment's dimensions) and
//! `checkpoints/{t_env}/`.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::config::{Config, ConfigError};

/// Run-directory I/O failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RunDirError {
    /// A file operation failed.
    #[error("{op} {path}: {source}")]
    Io {
        /// What was being done.
        op: &'static str,
        /// The path.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// `config.toml` is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The directory has no checkpoint.
    #[error("run directory {0} has no checkpoint")]
    NoCheckpoint(String),
}

pub(crate) fn io_err(op: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> RunDirError {
    let path = path.display().to_string();
    move |source| RunDirError::Io { op, path, source }
}

/// An open run directory.
#[derive(Debug)]
pub struct RunDir {
    root: PathBuf,
}

/// `YYYYMMDD-HHMMSS` (UTC) of the current time.
pub fn timestamp() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Civil-from-days (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}{month:02}{day:02}-{:02}{:02}{:02}",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

impl RunDir {
    /// Creates `base/{map}__{algo}__seed{S}__{timestamp}` and writes `config.toml`.
    pub fn create(base: &Path, cfg: &Config) -> Result<Self, RunDirError> {
        let stem = format!(
            "{}__{}__seed{}__{}",
            cfg.map,
            cfg.algo.name(),
            cfg.seed,
            timestamp()
        );
        let mut root = base.join(&stem);
        let mut k = 1;
        while root.exists() {
            root = base.join(format!("{stem}-{k}"));
            k += 1;
        }
        Self::create_at(&root, cfg)
    }

    /// Creates a run directory at exactly `root` (which must not exist yet).
    pub fn create_at(root: &Path, cfg: &Config) -> Result<Self, RunDirError> {
        std::fs::create_dir_all(root.join("checkpoints")).map_err(io_err("create", root))?;
        let dir = Self {
            root: root.to_path_buf(),
        };
        let path = dir.config_path();
        crate::atomic_file::write(&path, cfg.to_toml()).map_err(io_err("write", &path))?;
        Ok(dir)
    }

    /// Opens an existing run directory.
    pub fn open(root: &Path) -> Result<Self, RunDirError> {
        let dir = Self {
            root: root.to_path_buf(),
        };
        if !dir.config_path().is_file() {
            return Err(RunDirError::Io {
                op: "open",
                path: dir.config_path().display().to_string(),
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "no config.toml"),
            });
        }
        Ok(dir)
    }

    /// The directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `config.toml`.
    pub fn config_path(&self) -> PathBuf {
        self.root.join("config.toml")
    }

    /// `metrics.jsonl`.
    pub fn metrics_path(&self) -> PathBuf {
        self.root.join("metrics.jsonl")
    }

    /// `log.txt`.
    pub fn log_path(&self) -> PathBuf {
        self.root.join("log.txt")
    }

    /// `checkpoints/`.
    pub fn checkpoints_dir(&self) -> PathBuf {
        self.root.join("checkpoints")
    }

    /// `env_info.json`: the environment's dimensions, written when the run starts.
    pub fn env_info_path(&self) -> PathBuf {
        self.root.join("env_info.json")
    }

    /// Writes `env_info.json`.
    pub fn write_env_info(&self, info: &envs::EnvInfo) -> Result<(), RunDirError> {
        let path = self.env_info_path();
        let text = serde_json::to_string_pretty(info).expect("EnvInfo serialises");
        crate::atomic_file::write(&path, text + "\n").map_err(io_err("write", &path))
    }

    /// The dimensions in `env_info.json`.
    pub fn env_info(&self) -> Result<envs::EnvInfo, RunDirError> {
        let path = self.env_info_path();
        let text = std::fs::read_to_string(&path).map_err(io_err("read", &path))?;
        serde_json::from_str(&text).map_err(|e| RunDirError::Io {
            op: "parse",
            path: path.display().to_string(),
            source: std::io::Error::new(std::io::ErrorKind::InvalidData, e.to_string()),
        })
    }

    /// The saved configuration.
    pub fn config(&self) -> Result<Config, RunDirError> {
        Ok(Config::from_file(&self.config_path())?)
    }

    /// All complete checkpoints, ascending by `t_env` (temp dirs of interrupted saves skipped).
    pub fn checkpoints(&self) -> Result<Vec<(u64, PathBuf)>, RunDirError> {
        let dir = self.checkpoints_dir();
        let mut out = Vec::new();
        for entry in std::fs::read_dir(&dir).map_err(io_err("list", &dir))? {
            let entry = entry.map_err(io_err("list", &dir))?;
            if let Some(t) = entry
                .file_name()
                .to_str()
                .and_then(|s| s.parse::<u64>().ok())
            {
                out.push((t, entry.path()));
            }
        }
        out.sort();
        Ok(out)
    }

    /// The newest checkpoint, or the one at `t_env` if given.
    pub fn checkpoint(&self, t_env: Option<u64>) -> Result<(u64, PathBuf), RunDirError> {
        let all = self.checkpoints()?;
        let found = match t_env {
            Some(t) => all.into_iter().find(|(s, _)| *s == t),
            None => all.into_iter().last(),
        };
        found.ok_or_else(|| RunDirError::NoCheckpoint(self.root.display().to_string()))
    }

    /// Appends one line to `log.txt` and emits it through `tracing`.
    pub fn log(&self, line: &str) {
        tracing::info!("{line}");
        let path = self.log_path();
        if let Ok(mut f) = OpenOptions::new().create(true).append(true).open(&path) {
            // A failing log write must not stop training; metrics and checkpoints are the record.
            let _ = writeln!(f, "[{}] {line}", timestamp());
        }
    }
}

/// Appends JSON lines to `metrics.jsonl`.
#[derive(Debug)]
pub struct MetricsWriter {
    file: File,
    path: PathBuf,
    bytes: u64,
}

impl MetricsWriter {
    /// Opens `metrics.jsonl`, truncated to `keep_bytes` (what the checkpoint being resumed had
    /// written; lines written after it are dropped and will be written again).
    pub fn open(dir: &RunDir, keep_bytes: u64) -> Result<Self, RunDirError> {
        let path = dir.metrics_path();
        let file = OpenOptions::new()
            .create(true)
            .truncate(false)
            .append(true)
            .open(&path)
            .map_err(io_err("open", &path))?;
        let len = file.metadata().map_err(io_err("stat", &path))?.len();
        if len > keep_bytes {
            file.set_len(keep_bytes)
                .map_err(io_err("truncate", &path))?;
        }
        Ok(Self {
            file,
            path,
            bytes: keep_bytes.min(len),
        })
    }

    /// Writes one record, flushed.
    pub fn write(&mut self, record: &serde_json::Value) -> Result<(), RunDirError> {
        let mut line = serde_json::to_string(record).expect("JSON values serialise");
        line.push('\n');
        self.file
            .write_all(line.as_bytes())
            .and_then(|()| self.file.flush())
            .map_err(io_err("append", &self.path))?;
        self.bytes += line.len() as u64;
        Ok(())
    }

    /// Bytes in the file (stored in checkpoints).
    pub fn bytes(&self) -> u64 {
        self.bytes
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_layout() {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = Config {
            map: "two_step".into(),
            seed: 4,
            ..Config::default()
        };
        let dir = RunDir::create(tmp.path(), &cfg).unwrap();
        let name = dir
            .root()
            .file_name()
            .unwrap()
            .to_str()
            .unwrap()
            .to_string();
        assert!(name.starts_with("two_step__qmix__seed4__"), "{name}");
        assert_eq!(name.len(), "two_step__qmix__seed4__".len() + 15, "{name}");
        assert!(dir.checkpoints_dir().is_dir());
        assert_eq!(dir.config().unwrap(), cfg);
        let second = RunDir::create(tmp.path(), &cfg).unwrap();
        assert_ne!(second.root(), dir.root());
    }

    #[test]
    fn metrics_truncate_on_reopen() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = RunDir::create_at(&tmp.path().join("r"), &Config::default()).unwrap();
        let mut w = MetricsWriter::open(&dir, 0).unwrap();
        w.write(&serde_json::json!({"t_env": 1})).unwrap();
        let keep = w.bytes();
        w.write(&serde_json::json!({"t_env": 2})).unwrap();
        drop(w);
        let w = MetricsWriter::open(&dir, keep).unwrap();
        assert_eq!(w.bytes(), keep);
        let text = std::fs::read_to_string(dir.metrics_path()).unwrap();
        assert_eq!(text, "{\"t_env\":1}\n");
    }
}
