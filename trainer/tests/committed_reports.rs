//! The tables in `docs/results/comparison/*/report/report.md` (final evaluation) and
//! `report_auc.md` (test-win AUC), and the per-run `runs.md`, are what `trainer report` makes
//! of the committed runs beside them: regenerating each gives the same Markdown, byte for byte.

use std::path::Path;

use trainer::report::{collect, markdown, rows, runs_markdown, Scoring, BOOTSTRAP_REPS};

#[test]
fn committed_comparison_reports_regenerate_exactly() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/results/comparison");
    let mut checked = 0;
    for family in std::fs::read_dir(&root).expect("docs/results/comparison exists") {
        let family = family.unwrap().path();
        let committed = family.join("report/report.md");
        let Ok(want) = std::fs::read_to_string(&committed) else {
            continue;
        };
        let table = |scoring: Scoring| {
            let collected = collect(std::slice::from_ref(&family), scoring).unwrap();
            assert!(
                collected.skipped.is_empty(),
                "{}: unfinished runs committed: {:?}",
                family.display(),
                collected.skipped
            );
            markdown(
                &rows(&collected.scores, BOOTSTRAP_REPS),
                &scoring.describe(),
            )
        };
        let auc = family.join("report/report_auc.md");
        let mut pairs = vec![(committed, want, Scoring::Final)];
        if let Ok(want_auc) = std::fs::read_to_string(&auc) {
            pairs.push((auc, want_auc, Scoring::Auc { until: None }));
        }
        let per_run = family.join("report/runs.md");
        if let Ok(want_runs) = std::fs::read_to_string(&per_run) {
            let scored = |scoring| {
                collect(std::slice::from_ref(&family), scoring)
                    .unwrap()
                    .scores
            };
            assert_eq!(
                runs_markdown(
                    &scored(Scoring::Final),
                    &scored(Scoring::Auc { until: None })
                ),
                want_runs,
                "{} is stale: regenerate it with `trainer report {} --out {}`",
                per_run.display(),
                family.display(),
                family.join("report").display()
            );
        }
        for (path, want, scoring) in pairs {
            assert_eq!(
                table(scoring),
                want,
                "{} is stale: regenerate it with `trainer report {} --out {}`",
                path.display(),
                family.display(),
                family.join("report").display()
            );
        }
        checked += 1;
    }
    assert!(checked >= 1, "no committed report under {}", root.display());
}

/// `docs/results.md`'s generated tables (`<!-- trainer report … -->` blocks) are what
/// `trainer report --doc docs/results.md` writes from the committed runs.
#[test]
fn results_md_tables_are_current() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let doc = repo.join("docs/results.md");
    let text = std::fs::read_to_string(&doc).expect("docs/results.md exists");
    let (synced, blocks) = trainer::report::doc::sync(&text, &repo).unwrap();
    assert!(
        blocks >= 1,
        "docs/results.md marks no `trainer report` table"
    );
    assert!(
        synced == text,
        "docs/results.md has stale tables: run `trainer report --doc docs/results.md` from the repository root"
    );
}
