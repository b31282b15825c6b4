//! `trainer sweep` end to end: a sweep killed mid-way and restarted leaves finished runs
//! untouched and resumes the others from their checkpoints, ending where an uninterrupted run
//! ends; `sweep status` reports every run.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use trainer::sweep::{status, SweepSpec};
use trainer::training;

fn spec_text(out: &Path) -> String {
    format!(
        r#"
out = "{}"
maps = ["two_step"]
algos = ["qmix", "vdn"]
seeds = [0]
t_max = 16000

[base]
batch_size = 32
buffer_size = 500
epsilon_anneal_time = 2000
test_interval = 2000
log_interval = 2000
test_nepisode = 8
final_test_nepisode = 8
target_update_interval = 50
save_model_interval = 1000
checkpoint_buffer = true
"#,
        out.display()
    )
}

fn trainer() -> Command {
    Command::new(env!("CARGO_BIN_EXE_trainer"))
}

#[test]
fn a_killed_sweep_restarts_without_losing_finished_or_checkpointed_work() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("sweep");
    let spec_path = tmp.path().join("spec.toml");
    std::fs::write(&spec_path, spec_text(&out)).unwrap();
    let spec = SweepSpec::from_file(&spec_path).unwrap();
    let runs = spec.runs().unwrap();
    let (first, second) = (&runs[0], &runs[1]);

    // Kill the sweep once the first run is done and the second has a checkpoint.
    let mut child = trainer()
        .args(["sweep", spec_path.to_str().unwrap(), "--jobs", "1"])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let started = Instant::now();
    let interrupted = loop {
        let s = status(&spec).unwrap();
        if s[0].state == "done" && s[1].state == "started" && s[1].t_env > 0 {
            child.kill().unwrap();
            break true;
        }
        if let Some(code) = child.try_wait().unwrap() {
            assert!(code.success());
            break false; // finished before we could catch it: nothing to resume
        }
        assert!(
            started.elapsed() < Duration::from_secs(600),
            "sweep too slow"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    child.wait().unwrap();
    eprintln!("interrupted mid-run: {interrupted}");
    let done_before = std::fs::read(first.dir.join("done.json")).unwrap();
    let metrics_before = std::fs::read(first.dir.join("metrics.jsonl")).unwrap();
    if interrupted {
        let s = status(&spec).unwrap();
        assert_eq!((s[0].state, s[1].state), ("done", "started"), "{s:?}");
        assert!(s[1].t_env < s[1].t_max);
    }

    let code = trainer()
        .args(["sweep", spec_path.to_str().unwrap(), "--jobs", "2"])
        .stderr(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(code.success());
    let s = status(&spec).unwrap();
    assert!(
        s.iter().all(|r| r.state == "done" && r.t_env >= r.t_max),
        "{s:?}"
    );
    assert!(s.iter().all(|r| r.final_test_win.is_some()));
    // `--jobs 2` ran the unfinished run in its own process (`sweep task`), logging beside.
    assert!(
        !out.join(format!("logs/{}.log", first.name)).exists(),
        "done runs are skipped"
    );
    if interrupted {
        assert!(out.join(format!("logs/{}.log", second.name)).is_file());
    }
    // The finished run was not touched.
    assert_eq!(
        std::fs::read(first.dir.join("done.json")).unwrap(),
        done_before
    );
    assert_eq!(
        std::fs::read(first.dir.join("metrics.jsonl")).unwrap(),
        metrics_before
    );
    // The resumed run (buffer checkpointed) ends exactly as an uninterrupted one.
    let fresh = tmp.path().join("fresh");
    training::train_at(second.config.clone(), &fresh, &mut |_| {}).unwrap();
    assert_eq!(
        std::fs::read_to_string(second.dir.join("metrics.jsonl")).unwrap(),
        std::fs::read_to_string(fresh.join("metrics.jsonl")).unwrap()
    );
    // `sweep status` through the binary.
    let st = trainer()
        .args(["sweep", "status", spec_path.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(st.status.success());
    assert_eq!(String::from_utf8_lossy(&st.stdout).lines().count(), 2);
    assert!(String::from_utf8_lossy(&st.stderr).contains("2 runs: 2 done"));
}

#[test]
fn a_bad_spec_is_a_clear_error_from_the_binary() {
    let tmp = tempfile::tempdir().unwrap();
    let spec_path = tmp.path().join("spec.toml");
    std::fs::write(
        &spec_path,
        spec_text(tmp.path()).replace("batch_size = 32", "batch_sise = 32"),
    )
    .unwrap();
    let out = trainer()
        .args(["sweep", spec_path.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("batch_sise"), "{err}");
}
