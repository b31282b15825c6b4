//! The tables in `docs/results/comparison/*/report/report.md` are what `trainer report` makes
//! of the committed runs beside them: regenerating each gives the same Markdown, byte for byte.

use std::path::Path;

use trainer::report::{collect, markdown, rows, BOOTSTRAP_REPS};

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
        let collected = collect(std::slice::from_ref(&family), None).unwrap();
        assert!(
            collected.skipped.is_empty(),
            "{}: unfinished runs committed: {:?}",
            family.display(),
            collected.skipped
        );
        let got = markdown(&rows(&collected.scores, BOOTSTRAP_REPS), "final win");
        assert_eq!(
            got,
            want,
            "{} is stale: regenerate it with `trainer report {} --out {}`",
            committed.display(),
            family.display(),
            family.join("report").display()
        );
        checked += 1;
    }
    assert!(checked >= 1, "no committed report under {}", root.display());
}
