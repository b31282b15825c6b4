//! Tables that a Markdown document (`docs/results.md`) holds as `trainer report` writes them,
//! kept so by `trainer report --doc FILE`, which rewrites each marked block from the runs it
//! names:
//!
//! ```text
//! <!-- trainer report docs/results/comparison/skirmish_5m --auc -->
//! | map | algorithm | runs | median test-win AUC | … |      (what `trainer report … --auc` prints)
//! <!-- end trainer report -->
//! ```
//!
//! The marker's arguments are those of `trainer report`: a directory of runs (relative to the
//! directory the command runs in, the repository root for `docs/results.md`), then `--auc`,
//! `--at T`, `--paired` (with either: each arm against QMIX, seed by seed), `--against ARM`
//! (P(> ·) or the pairs against the arm labelled ARM instead of QMIX), or `--runs` (the
//! per-run table of `--out`'s `runs.md`). Text outside the blocks is
//! left as it is, so a document is unchanged exactly when its tables are current.

use std::path::{Path, PathBuf};

use super::{
    collect, markdown_against, paired_markdown, paired_rows, rows_against, runs_markdown,
    ReportError, Scoring, BOOTSTRAP_REPS,
};

/// A block's first line starts with this.
pub const OPEN: &str = "<!-- trainer report ";
/// A block's last line.
pub const CLOSE: &str = "<!-- end trainer report -->";

/// One marked table: which runs, and which of `trainer report`'s tables.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Block {
    /// The runs (a directory holding run directories, or one run).
    pub runs: PathBuf,
    /// Which table.
    pub table: Table,
    /// The arm the others are compared with (`--against ARM`); QMIX when `None`.
    pub against: Option<String>,
}

/// The tables a block can hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Table {
    /// Per (map, algorithm), scored so (`report.md`, `report_auc.md`, `--at`).
    Scored(Scoring),
    /// Each arm against QMIX, paired by seed (`--paired`), scored so.
    Paired(Scoring),
    /// Every finished run on its line (`runs.md`).
    Runs,
}

/// What is wrong with a document's blocks.
#[derive(Debug, thiserror::Error)]
pub enum DocError {
    /// A marker that does not parse.
    #[error("line {line}: `{marker}`: {reason}")]
    Marker {
        /// 1-based line.
        line: usize,
        /// The marker line.
        marker: String,
        /// Why.
        reason: String,
    },
    /// A block with no closing line.
    #[error("line {line}: the table opened here is never closed with `{CLOSE}`")]
    Unclosed {
        /// 1-based line of the opening marker.
        line: usize,
    },
    /// A closing line with no block open.
    #[error("line {line}: `{CLOSE}` closes no table")]
    Stray {
        /// 1-based line.
        line: usize,
    },
    /// The runs of a block could not be reported.
    #[error("line {line}: {runs}: {error}")]
    Report {
        /// 1-based line of the opening marker.
        line: usize,
        /// The block's runs.
        runs: String,
        /// Why (in the message, not chained: it is the whole reason).
        error: ReportError,
    },
}

impl Block {
    /// Parses a marker's arguments: `RUNS [--auc] [--at T] [--paired] [--against ARM] [--runs]`.
    pub fn parse(args: &str) -> Result<Self, String> {
        let mut words = args.split_whitespace();
        let runs = match words.next() {
            Some(w) if !w.starts_with("--") => PathBuf::from(w),
            _ => return Err("names no runs (`<!-- trainer report DIR [--auc] -->`)".into()),
        };
        let (mut auc, mut at, mut per_run, mut paired) = (false, None, false, false);
        let mut against = None;
        while let Some(word) = words.next() {
            match word {
                "--auc" => auc = true,
                "--runs" => per_run = true,
                "--paired" => paired = true,
                "--against" => {
                    let arm = words.next().ok_or("`--against` needs an arm's label")?;
                    against = Some(arm.to_string());
                }
                "--at" => {
                    let t = words.next().ok_or("`--at` needs a t_env")?;
                    at = Some(t.parse().map_err(|_| format!("`--at {t}`: not a t_env"))?);
                }
                other => return Err(format!("unknown argument `{other}`")),
            }
        }
        let scoring = match (auc, at) {
            (true, until) => Scoring::Auc { until },
            (false, Some(t)) => Scoring::At(t),
            (false, None) => Scoring::Final,
        };
        let table = match (per_run, paired || against.is_some(), auc || at.is_some()) {
            (true, false, false) => Table::Runs,
            (true, ..) => {
                return Err("`--runs` takes no `--auc`, `--at`, `--paired` or `--against`".into())
            }
            (false, _, _) if paired => Table::Paired(scoring),
            (false, _, _) => Table::Scored(scoring),
        };
        Ok(Self {
            runs,
            table,
            against,
        })
    }

    /// The table as `trainer report` writes it, the runs' path taken from `root`.
    pub fn render(&self, root: &Path) -> Result<String, ReportError> {
        let runs = [root.join(&self.runs)];
        Ok(match self.table {
            Table::Scored(scoring) => {
                let scores = collect(&runs, scoring)?.scores;
                let against = self.against.as_deref();
                markdown_against(
                    &rows_against(&scores, BOOTSTRAP_REPS, against),
                    &scoring.describe(),
                    against.unwrap_or("QMIX"),
                )
            }
            Table::Paired(scoring) => {
                let scores = collect(&runs, scoring)?.scores;
                paired_markdown(
                    &paired_rows(&scores, BOOTSTRAP_REPS, self.against.as_deref()),
                    &scoring.describe(),
                )
            }
            Table::Runs => runs_markdown(
                &collect(&runs, Scoring::Final)?.scores,
                &collect(&runs, Scoring::Auc { until: None })?.scores,
            ),
        })
    }
}

/// `text` with every block's table regenerated from its runs (paths from `root`); the number
/// of blocks.
pub fn sync(text: &str, root: &Path) -> Result<(String, usize), DocError> {
    let mut out = String::with_capacity(text.len());
    let mut open: Option<(usize, &str)> = None;
    let mut blocks = 0;
    for (k, line) in text.split_inclusive('\n').enumerate() {
        let trimmed = line.trim();
        if let Some((start, marker)) = open {
            if trimmed == CLOSE {
                let args = marker
                    .trim()
                    .strip_prefix(OPEN)
                    .and_then(|a| a.strip_suffix("-->"))
                    .unwrap_or("");
                let block = Block::parse(args).map_err(|reason| DocError::Marker {
                    line: start,
                    marker: marker.trim().into(),
                    reason,
                })?;
                let table = block.render(root).map_err(|error| DocError::Report {
                    line: start,
                    runs: block.runs.display().to_string(),
                    error,
                })?;
                out += marker;
                out += &table;
                out += line;
                blocks += 1;
                open = None;
            } else if trimmed.starts_with(OPEN) {
                return Err(DocError::Unclosed { line: start });
            }
            continue;
        }
        if trimmed.starts_with(OPEN) {
            if !trimmed.ends_with("-->") {
                return Err(DocError::Marker {
                    line: k + 1,
                    marker: trimmed.into(),
                    reason: "a marker is one line ending in `-->`".into(),
                });
            }
            open = Some((k + 1, line));
        } else if trimmed == CLOSE {
            return Err(DocError::Stray { line: k + 1 });
        } else {
            out += line;
        }
    }
    match open {
        Some((line, _)) => Err(DocError::Unclosed { line }),
        None => Ok((out, blocks)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Algo, Config};
    use crate::report::{markdown, rows};

    /// `root/fam/<map>__<algo>__base__seed<S>` runs: tests every 100 steps, a final evaluation.
    fn family(root: &Path, runs: &[(&str, u64, &[f64], f64)]) {
        for (algo, seed, tests, final_win) in runs {
            let dir = root.join(format!("fam/3m__{algo}__base__seed{seed}"));
            std::fs::create_dir_all(&dir).unwrap();
            let cfg = Config {
                algo: Algo::parse(algo).unwrap(),
                seed: *seed,
                ..Config::default()
            };
            std::fs::write(dir.join("config.toml"), cfg.to_toml()).unwrap();
            let mut lines: Vec<String> = tests
                .iter()
                .enumerate()
                .map(|(k, w)| format!(r#"{{"t_env": {}, "test_battle_won_mean": {w}}}"#, 100 * k))
                .collect();
            lines.push(format!(
                r#"{{"t_env": {}, "final_test_battle_won_mean": {final_win}}}"#,
                100 * tests.len()
            ));
            std::fs::write(dir.join("metrics.jsonl"), lines.join("\n")).unwrap();
        }
    }

    #[test]
    fn markers_parse_like_the_command_line() {
        let b = |s: &str| Block::parse(s);
        assert_eq!(
            b("docs/x").unwrap(),
            Block {
                runs: "docs/x".into(),
                table: Table::Scored(Scoring::Final),
                against: None,
            }
        );
        let vs = b("d --against qmix/default --auc").unwrap();
        assert_eq!(vs.table, Table::Scored(Scoring::Auc { until: None }));
        assert_eq!(vs.against.as_deref(), Some("qmix/default"));
        let vs_paired = b("d --paired --against aps/ctl").unwrap();
        assert_eq!(vs_paired.table, Table::Paired(Scoring::Final));
        assert_eq!(vs_paired.against.as_deref(), Some("aps/ctl"));
        assert!(b("d --against").unwrap_err().contains("needs an arm"));
        assert!(b("d --runs --against x").unwrap_err().contains("--against"));
        assert_eq!(
            b("d --auc --at 5").unwrap().table,
            Table::Scored(Scoring::Auc { until: Some(5) })
        );
        assert_eq!(b("d --at 7").unwrap().table, Table::Scored(Scoring::At(7)));
        assert_eq!(b("d --runs").unwrap().table, Table::Runs);
        assert_eq!(
            b("d --paired --auc").unwrap().table,
            Table::Paired(Scoring::Auc { until: None })
        );
        assert_eq!(
            b("d --paired").unwrap().table,
            Table::Paired(Scoring::Final)
        );
        assert!(b("d --runs --paired").unwrap_err().contains("--paired"));
        assert!(b("").unwrap_err().contains("names no runs"));
        assert!(b("--auc").unwrap_err().contains("names no runs"));
        assert!(b("d --at").unwrap_err().contains("needs a t_env"));
        assert!(b("d --at x").unwrap_err().contains("not a t_env"));
        assert!(b("d --runs --auc").unwrap_err().contains("--runs"));
        assert!(b("d --median").unwrap_err().contains("`--median`"));
    }

    /// Stale tables are rewritten to what `trainer report` prints, text around them is kept,
    /// and a current document comes back unchanged.
    #[test]
    fn sync_rewrites_stale_tables_and_keeps_the_rest() {
        let tmp = tempfile::tempdir().unwrap();
        family(
            tmp.path(),
            &[
                ("qmix", 0, &[0.0, 0.5], 0.5),
                ("qmix", 1, &[0.0, 0.25], 0.25),
                ("aps", 0, &[0.5, 1.0], 1.0),
            ],
        );
        let doc = "# Results\n\nbefore\n<!-- trainer report fam -->\n| stale |\n\
                   <!-- end trainer report -->\nbetween\n  <!-- trainer report fam --auc -->\n\
                   <!-- end trainer report -->\n<!-- trainer report fam --runs -->\n\
                   <!-- end trainer report -->\nafter\n";
        let (synced, n) = sync(doc, tmp.path()).unwrap();
        assert_eq!(n, 3);
        let runs = [tmp.path().join("fam")];
        let table = |s: Scoring| {
            markdown(
                &rows(&collect(&runs, s).unwrap().scores, BOOTSTRAP_REPS),
                &s.describe(),
            )
        };
        let final_table = table(Scoring::Final);
        assert!(
            final_table.contains("| 3m | aps | 1 | 1.000 |"),
            "{final_table}"
        );
        let want = format!(
            "# Results\n\nbefore\n<!-- trainer report fam -->\n{final_table}\
             <!-- end trainer report -->\nbetween\n  <!-- trainer report fam --auc -->\n{}\
             <!-- end trainer report -->\n<!-- trainer report fam --runs -->\n{}\
             <!-- end trainer report -->\nafter\n",
            table(Scoring::Auc { until: None }),
            runs_markdown(
                &collect(&runs, Scoring::Final).unwrap().scores,
                &collect(&runs, Scoring::Auc { until: None }).unwrap().scores
            )
        );
        assert_eq!(synced, want);
        assert_eq!(sync(&synced, tmp.path()).unwrap(), (want, 3));
        assert_eq!(
            sync("no tables\n", tmp.path()).unwrap(),
            ("no tables\n".into(), 0)
        );
    }

    /// `--against ARM` writes what `trainer report --against ARM` prints: P(> ARM), and the
    /// pairs against that arm.
    #[test]
    fn blocks_against_another_arm() {
        let tmp = tempfile::tempdir().unwrap();
        family(
            tmp.path(),
            &[
                ("qmix", 0, &[0.0, 0.5], 0.5),
                ("qmix", 1, &[0.0, 0.25], 0.25),
                ("aps", 0, &[0.5, 1.0], 1.0),
                ("aps", 1, &[0.25, 0.75], 0.75),
            ],
        );
        let doc = "<!-- trainer report fam --against aps -->\n<!-- end trainer report -->\n\
                   <!-- trainer report fam --paired --against aps -->\n<!-- end trainer report -->\n";
        let (synced, n) = sync(doc, tmp.path()).unwrap();
        assert_eq!(n, 2);
        let scores = collect(&[tmp.path().join("fam")], Scoring::Final)
            .unwrap()
            .scores;
        let unpaired = markdown_against(
            &rows_against(&scores, BOOTSTRAP_REPS, Some("aps")),
            "final win",
            "aps",
        );
        assert!(unpaired.contains("| P(> aps) ["), "{unpaired}");
        // QMIX's two runs both lose to APS's two: P(QMIX > APS) is 0.
        assert!(unpaired.contains("| 3m | qmix | 2 |"), "{unpaired}");
        assert!(unpaired.contains("| 0.00 [0.00, 0.00] |"), "{unpaired}");
        let pairs = paired_markdown(
            &paired_rows(&scores, BOOTSTRAP_REPS, Some("aps")),
            "final win",
        );
        assert!(pairs.contains("| 3m | qmix | aps | 2 |"), "{pairs}");
        let want = format!(
            "<!-- trainer report fam --against aps -->\n{unpaired}<!-- end trainer report -->\n\
             <!-- trainer report fam --paired --against aps -->\n{pairs}<!-- end trainer report -->\n"
        );
        assert_eq!(synced, want);
    }

    #[test]
    fn broken_blocks_are_refused_with_their_line() {
        let tmp = tempfile::tempdir().unwrap();
        let err = |doc: &str| sync(doc, tmp.path()).unwrap_err().to_string();
        let unclosed = err("a\n<!-- trainer report fam -->\n| x |\n");
        assert!(unclosed.starts_with("line 2:"), "{unclosed}");
        assert!(unclosed.contains("never closed"), "{unclosed}");
        let nested = err(
            "<!-- trainer report a -->\n<!-- trainer report b -->\n<!-- end trainer report -->\n",
        );
        assert!(nested.starts_with("line 1:"), "{nested}");
        let stray = err("a\n\n<!-- end trainer report -->\n");
        assert!(
            stray.starts_with("line 3:") && stray.contains("closes no table"),
            "{stray}"
        );
        let bad = err("<!-- trainer report fam --best -->\n<!-- end trainer report -->\n");
        assert!(bad.contains("unknown argument `--best`"), "{bad}");
        let split = err("<!-- trainer report fam\n-->\n");
        assert!(split.contains("one line"), "{split}");
        let missing = err("<!-- trainer report nowhere -->\n<!-- end trainer report -->\n");
        assert!(
            missing.contains("nowhere") && missing.contains("no scored run"),
            "{missing}"
        );
    }
}
