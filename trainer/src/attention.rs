//! Recorded intention matrices (`trainer eval --record-attention`): one JSONL line per step
//! with APS's `e` and the units' positions, read back by `trainer plot attention`.
//!
//! ```text
//! {"episode": 0, "t": 4, "attention": [[0.0, 0.7, 0.3], ...], "actions": [6, 2, 1],
//!  "sprites": [{"x": 12.1, "y": 15.9, "radius": 0.375, "team": 0, "health": 1.0, "label": "m"}, ...],
//!  "arena": {"width": 32.0, "height": 32.0, "blocked": []}}   // arena: first step only
//! ```

use std::path::{Path, PathBuf};

use envs::replay::{Arena, Sprite};
use serde::{Deserialize, Serialize};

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

/// Reading or writing an attention recording failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AttentionError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A line is not an attention step.
    #[error("{path}:{line}: not an attention step: {source}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// The cause.
        source: serde_json::Error,
    },
    /// A matrix is not square with one row per agent.
    #[error("{path}:{line}: attention matrix is not n×n")]
    NotSquare {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
    },
}

/// Writes `steps` as JSONL.
pub fn write_attention(steps: &[AttentionStep], path: &Path) -> Result<(), AttentionError> {
    let mut text = String::new();
    for step in steps {
        text.push_str(&serde_json::to_string(step).unwrap_or_default());
        text.push('\n');
    }
    std::fs::write(path, text).map_err(|source| AttentionError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads a recording written by [`write_attention`], checking every matrix is square.
pub fn read_attention(path: &Path) -> Result<Vec<AttentionStep>, AttentionError> {
    let text = std::fs::read_to_string(path).map_err(|source| AttentionError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut steps = Vec::new();
    for (k, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let step: AttentionStep =
            serde_json::from_str(line).map_err(|source| AttentionError::Parse {
                path: path.to_path_buf(),
                line: k + 1,
                source,
            })?;
        let n = step.attention.len();
        if n == 0 || step.attention.iter().any(|row| row.len() != n) {
            return Err(AttentionError::NotSquare {
                path: path.to_path_buf(),
                line: k + 1,
            });
        }
        steps.push(step);
    }
    Ok(steps)
}

#[cfg(test)]
mod tests {
    use super::*;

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
            matches!(err, AttentionError::NotSquare { line: 1, .. }),
            "{err}"
        );
    }
}
