//! The recordings `trainer eval` writes, and their one reader: JSON Lines of
//!
//! - **decisions** (`--record FILE`): one [`RecordLine`] per step and agent — what the policy
//!   saw and did — replayed through the runtime by `export verify` (f32 or int8) before a
//!   policy goes onto a robot:
//!   ```text
//!   {"episode": 0, "t": 0, "agent": 1, "obs": [...], "avail": [true, ...],
//!    "last_action": null, "q": [...], "action": 3, "attention": [...]}
//!   ```
//!   `last_action` is `null` at `t = 0`; `q` are the recorder's Q-values for every action;
//!   `attention` (APS only, optional) is the agent's row of the intention matrix. Lines of one
//!   episode come in step order; unknown keys are ignored.
//! - **attention steps** (`--record-attention FILE`): one [`AttentionStep`] per step with APS's
//!   intention matrix `e` and the units' positions, drawn by `trainer plot attention`:
//!   ```text
//!   {"episode": 0, "t": 4, "attention": [[0.0, 0.7, 0.3], ...], "actions": [6, 2, 1],
//!    "sprites": [{"x": 12.1, "y": 15.9, "radius": 0.375, "team": 0, "health": 1.0, "label": "m"}, ...],
//!    "arena": {"width": 32.0, "height": 32.0, "blocked": []}}   // arena: first step only
//!   ```

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

use envs::replay::{Arena, Sprite};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

/// One recorded decision: a line of `trainer eval --record FILE.jsonl`, replayed by
/// `export verify` through the runtime.
///
/// ```text
/// {"episode": 0, "t": 0, "agent": 1, "obs": [...], "avail": [true, ...],
///  "last_action": null, "q": [...], "action": 3, "attention": [...]}
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordLine {
    /// Episode index within the recording.
    pub episode: u64,
    /// Step within the episode.
    pub t: u64,
    /// Agent id.
    pub agent: usize,
    /// The agent's observation.
    pub obs: Vec<f32>,
    /// The agent's action mask.
    pub avail: Vec<bool>,
    /// The agent's previous action (`None` at the first step).
    pub last_action: Option<usize>,
    /// The trainer's Q-values for every action.
    pub q: Vec<f32>,
    /// The greedy available action.
    pub action: usize,
    /// The agent's row of the intention matrix (APS), if recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub attention: Option<Vec<f32>>,
}

/// One step of one recorded episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AttentionStep {
    /// Episode index within the recording.
    pub episode: u64,
    /// Step within the episode.
    pub t: u64,
    /// The intention matrix `e`, `[n][n]`: row `i` is how agent `i` attends to partners `j`
    /// (`e_ii = 0`, rows sum to 1).
    pub attention: Vec<Vec<f32>>,
    /// The greedy actions taken at this step.
    pub actions: Vec<usize>,
    /// Every unit (allies first, in agent order) before the actions; empty for environments
    /// without a picture.
    pub sprites: Vec<Sprite>,
    /// The playing field (first step of each episode only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arena: Option<Arena>,
}

/// Reading or writing a recording failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordingError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A line is not a record of the expected kind.
    #[error("{path}:{line}: not a {kind}: {source}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What the line should have been.
        kind: &'static str,
        /// The cause.
        source: serde_json::Error,
    },
    /// An attention matrix is not square with one row per agent.
    #[error("{path}:{line}: attention matrix is not n×n")]
    NotSquare {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
    },
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> RecordingError + '_ {
    move |source| RecordingError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `records` as JSON Lines (buffered, flushed).
fn write_jsonl<T: Serialize>(records: &[T], path: &Path) -> Result<(), RecordingError> {
    let file = std::fs::File::create(path).map_err(io_error(path))?;
    let mut w = std::io::BufWriter::new(file);
    for record in records {
        let line = serde_json::to_string(record).map_err(std::io::Error::other);
        line.and_then(|l| writeln!(w, "{l}"))
            .map_err(io_error(path))?;
    }
    w.flush().map_err(io_error(path))
}

/// Reads JSON Lines of `T` (blank lines skipped), naming the line of the first bad one.
fn read_jsonl<T: DeserializeOwned>(
    path: &Path,
    kind: &'static str,
) -> Result<Vec<(usize, T)>, RecordingError> {
    let file = std::fs::File::open(path).map_err(io_error(path))?;
    let mut out = Vec::new();
    for (i, line) in std::io::BufReader::new(file).lines().enumerate() {
        let line = line.map_err(io_error(path))?;
        if line.trim().is_empty() {
            continue;
        }
        let record = serde_json::from_str(&line).map_err(|source| RecordingError::Parse {
            path: path.to_path_buf(),
            line: i + 1,
            kind,
            source,
        })?;
        out.push((i + 1, record));
    }
    Ok(out)
}

/// Writes a decision recording.
pub fn write_decisions(lines: &[RecordLine], path: &Path) -> Result<(), RecordingError> {
    write_jsonl(lines, path)
}

/// Reads a decision recording.
pub fn read_decisions(path: &Path) -> Result<Vec<RecordLine>, RecordingError> {
    Ok(read_jsonl(path, "recorded decision")?
        .into_iter()
        .map(|(_, line)| line)
        .collect())
}

/// Writes an attention recording.
pub fn write_attention(steps: &[AttentionStep], path: &Path) -> Result<(), RecordingError> {
    write_jsonl(steps, path)
}

/// Reads an attention recording, checking every matrix is square.
pub fn read_attention(path: &Path) -> Result<Vec<AttentionStep>, RecordingError> {
    read_jsonl::<AttentionStep>(path, "attention step")?
        .into_iter()
        .map(|(line, step)| {
            let n = step.attention.len();
            if n == 0 || step.attention.iter().any(|row| row.len() != n) {
                return Err(RecordingError::NotSquare {
                    path: path.to_path_buf(),
                    line,
                });
            }
            Ok(step)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decision(t: u64) -> RecordLine {
        RecordLine {
            episode: 0,
            t,
            agent: 1,
            obs: vec![0.5, -1.0],
            avail: vec![true, false],
            last_action: t.checked_sub(1).map(|_| 0),
            q: vec![0.25, -3.0],
            action: 0,
            attention: None,
        }
    }

    #[test]
    fn decisions_round_trip_and_bad_lines_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.jsonl");
        let lines = vec![decision(0), decision(1)];
        write_decisions(&lines, &path).unwrap();
        assert_eq!(read_decisions(&path).unwrap(), lines);
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::write(&path, format!("{text}\n{{\"t\": 2}}\n")).unwrap();
        let err = read_decisions(&path).unwrap_err().to_string();
        assert!(
            err.contains(":4:") && err.contains("recorded decision"),
            "{err}"
        );
        let err = read_decisions(&dir.path().join("missing.jsonl")).unwrap_err();
        assert!(matches!(err, RecordingError::Io { .. }), "{err}");
    }

    fn step(t: u64) -> AttentionStep {
        AttentionStep {
            episode: 0,
            t,
            attention: vec![vec![0.0, 1.0], vec![1.0, 0.0]],
            actions: vec![1, 2],
            sprites: vec![],
            arena: (t == 0).then(|| Arena {
                width: 32.0,
                height: 32.0,
                blocked: vec![],
            }),
        }
    }

    #[test]
    fn recordings_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.jsonl");
        let steps = vec![step(0), step(1)];
        write_attention(&steps, &path).unwrap();
        assert_eq!(read_attention(&path).unwrap(), steps);
    }

    #[test]
    fn bad_lines_name_their_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.jsonl");
        let good = serde_json::to_string(&step(0)).unwrap();
        std::fs::write(&path, format!("{good}\n{{\"episode\": 0}}\n")).unwrap();
        let err = read_attention(&path).unwrap_err().to_string();
        assert!(err.contains(":2:"), "{err}");
        let mut ragged = step(1);
        ragged.attention[1].push(0.5);
        std::fs::write(&path, serde_json::to_string(&ragged).unwrap()).unwrap();
        let err = read_attention(&path).unwrap_err();
        assert!(
            matches!(err, RecordingError::NotSquare { line: 1, .. }),
            "{err}"
        );
    }
}
