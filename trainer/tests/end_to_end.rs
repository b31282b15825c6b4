//! End-to-end tests: learning on the two-step game, a smoke run on a skirmish map (returns climb,
//! Q follows its targets, the final evaluation equals `trainer eval`), determinism,
//! resume equivalence, and greedy evaluation.

use std::path::Path;

use serde_json::Value;
use trainer::training::{self, LoopWarmup, Progress};
use trainer::{Algo, Config};

fn quiet(_: &Progress) {}

/// A tiny-budget config for the two-step game.
fn two_step_config(seed: u64) -> Config {
    let mut c = Config::default();
    for s in [
        "map=two_step",
        "t_max=4000",
        "batch_size=32",
        "buffer_size=500",
        "epsilon_anneal_time=2000",
        "test_interval=500",
        "log_interval=500",
        "target_update_interval=50",
        "test_nepisode=8",
        "save_model_interval=2000",
    ] {
        c.set(s).unwrap();
    }
    c.seed = seed;
    c
}

fn metrics(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// The `t_env` of every complete checkpoint, ascending.
fn checkpoints(root: &Path) -> Vec<u64> {
    let mut t: Vec<u64> = std::fs::read_dir(root.join("checkpoints"))
        .unwrap()
        .filter_map(|e| e.unwrap().file_name().to_str()?.parse().ok())
        .collect();
    t.sort_unstable();
    t
}

fn series(m: &[Value], key: &str) -> Vec<f64> {
    m.iter().filter_map(|r| r.get(key)?.as_f64()).collect()
}

/// A simulator that is not in the registry (a Python `ParallelEnv` in the `aps_rl` package)
/// trains through `EnvSource::Custom`, resumes, and its run exports without the env: the run
/// directory records the dimensions in `env_info.json`.
#[test]
fn a_custom_environment_trains_resumes_and_exports_without_the_registry() {
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::Arc;
    use trainer::setup::EnvSource;

    let built = Arc::new(AtomicUsize::new(0));
    let counter = built.clone();
    let source = EnvSource::Custom(Arc::new(move || {
        counter.fetch_add(1, Ordering::SeqCst);
        envs::make("two_step")
    }));
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = two_step_config(0);
    cfg.map = "my_game".into();
    cfg.algo = Algo::Aps;
    cfg.t_max = 2000;
    cfg.final_test_nepisode = 16;
    let first =
        training::train_with(cfg, tmp.path(), source.clone(), &mut quiet).expect("custom env");
    let root = first.run_dir.clone();
    assert!(root
        .file_name()
        .unwrap()
        .to_str()
        .unwrap()
        .starts_with("my_game__aps__seed0__"));
    assert!(
        built.load(Ordering::SeqCst) >= 2,
        "the factory built the envs"
    );
    let info = envs::make("two_step").unwrap().info();
    let recorded: envs::EnvInfo =
        serde_json::from_str(&std::fs::read_to_string(root.join("env_info.json")).unwrap())
            .unwrap();
    assert_eq!(recorded, info);

    // Resuming on an environment of other dimensions is refused, naming the change.
    let other = EnvSource::Custom(Arc::new(|| envs::make("3m")));
    let err = training::resume_with(&root, Some(4000), other, &mut quiet).unwrap_err();
    assert!(err.to_string().contains("has changed"), "{err}");

    // Resume on the same source continues the run to the new budget.
    let resumed = training::resume_with(&root, Some(4000), source, &mut quiet).unwrap();
    assert!(resumed.t_env >= 4000 && resumed.final_test_win.is_some());
    let m = metrics(&root);
    // The final evaluation and APS's attention recording played on the custom source (with
    // two agents a row has one partner, so no entropy is logged).
    assert!(m
        .iter()
        .any(|r| r.get("final_test_battle_won_mean").is_some()));

    // Loading, export and weights.bin need only the run directory.
    let run = trainer::load_run(&root, None).unwrap();
    assert_eq!(run.info, info);
    let weights = tmp.path().join("weights.bin");
    trainer::deploy::export_run(&root, &weights).unwrap();
    let bytes = std::fs::read(&weights).unwrap();
    let policy = runtime::Policy::from_bytes(&bytes).unwrap();
    assert_eq!(policy.spec().n_actions as usize, info.n_actions);
    assert!(
        policy.spec().features.intention_encoder,
        "APS keeps its intention encoder"
    );

    // Without the env, playing episodes is a clear error naming the unknown map.
    let err = training::evaluate(&root, None, 4).unwrap_err().to_string();
    assert!(err.contains("my_game"), "{err}");
}

#[test]
fn qmix_solves_the_two_step_game() {
    for seed in [0, 1] {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().join("run");
        let summary = training::train_at(two_step_config(seed), &root, &mut quiet).unwrap();
        assert!(summary.t_env >= 4000);
        let m = metrics(&root);
        let test_returns = series(&m, "test_return_mean");
        // The greedy joint policy must reach the optimum (8) and stay there at the end.
        assert_eq!(
            test_returns.last().copied(),
            Some(8.0),
            "seed {seed}: {test_returns:?}"
        );
        let report = training::evaluate(&root, None, 16).unwrap();
        assert_eq!(report.win_rate, 1.0, "seed {seed}: {report:?}");
        assert_eq!(report.return_mean, 8.0);
    }
}

/// The two-step game with a PPO learner: 16-episode rollouts (two iterations of 8 envs).
fn two_step_ppo(seed: u64, algo: Algo) -> Config {
    let mut c = two_step_config(seed);
    c.algo = algo;
    c.ppo_rollout_episodes = 16;
    c
}

/// MAPPO and IPPO learn the two-step game: from both seeds the greedy policy holds an
/// equilibrium (7, the safe matrix, or 8) in at least three quarters of the tests of the second
/// half; MAPPO reaches the optimum (8) from both seeds, IPPO from at least one. IPPO's agents
/// learn independently, so settling on the safe matrix is the two-step game's textbook outcome
/// for it, and which seed does so turns on rounding: on an AVX2 machine (AMD EPYC, session 17)
/// IPPO seed 0 holds 7 in every test, on the AVX-512 Xeons of sessions 13–16 it reached 8.
/// Masked actions are never sampled (the env would reject them).
///
/// Which equilibrium a seed ends in, and the very last test, are not asserted: they turn on
/// rounding. Once every return is equal, MAPPO's advantage standardisation (`std + 1e-5`, as in
/// the reference) scales noise to unit size, and 15 epochs on it can flip a near-deterministic
/// greedy choice. With gemm's AVX-512 kernels (session 13) MAPPO seed 1 holds 8 in every test
/// and its final update flips state 2B to (0, 0); IPPO seed 0 moves from 7 to 8 at the end. The
/// final evaluation must equal `trainer eval` of the last checkpoint (the checkpoint holds the
/// trained agent).
#[test]
fn mappo_and_ippo_learn_the_two_step_game() {
    for algo in [Algo::Mappo, Algo::Ippo] {
        let mut seeds_at_optimum = 0;
        for seed in [0, 1] {
            let tmp = tempfile::tempdir().unwrap();
            let root = tmp.path().join("run");
            training::train_at(two_step_ppo(seed, algo), &root, &mut quiet).unwrap();
            let m = metrics(&root);
            let tests = series(&m, "test_return_mean");
            assert!(tests.len() >= 8, "{algo:?} seed {seed}: {tests:?}");
            let reached_optimum = tests.contains(&8.0);
            assert!(
                reached_optimum || matches!(algo, Algo::Ippo),
                "{algo:?} seed {seed} never reached the optimum: {tests:?}"
            );
            seeds_at_optimum += usize::from(reached_optimum);
            let second_half = &tests[tests.len() / 2..];
            let held = second_half.iter().filter(|&&r| r >= 7.0).count();
            assert!(
                4 * held >= 3 * second_half.len(),
                "{algo:?} seed {seed} did not hold an equilibrium: {tests:?}"
            );
            assert!(!series(&m, "entropy").is_empty() && series(&m, "loss_td").is_empty());
            let final_eval = series(&m, "final_test_return_mean");
            let report = training::evaluate(&root, None, 16).unwrap();
            assert_eq!(
                Some(f64::from(report.return_mean)),
                final_eval.last().copied(),
                "{algo:?} seed {seed}"
            );
            let last = *checkpoints(&root).last().unwrap();
            let ckpt = root.join(format!("checkpoints/{last}"));
            assert!(ckpt.join("agent.bpk").is_file() && ckpt.join("critic.bpk").is_file());
            assert!(
                !ckpt.join("target_agent.bpk").exists(),
                "PPO has no target networks"
            );
        }
        assert!(
            seeds_at_optimum >= 1,
            "{algo:?} reached the optimum from no seed"
        );
    }
}

/// Chunked BPTT with one-step chunks (every step but the first starts from the rollout's
/// hidden state) still solves the two-step game with MAPPO.
#[test]
fn chunked_mappo_solves_the_two_step_game() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("run");
    let mut cfg = two_step_ppo(0, Algo::Mappo);
    cfg.ppo_chunk_length = 1;
    training::train_at(cfg, &root, &mut quiet).unwrap();
    let m = metrics(&root);
    let test_returns = series(&m, "test_return_mean");
    assert_eq!(test_returns.last().copied(), Some(8.0), "{test_returns:?}");
    // Every agent always has both actions: the entropy with a choice is the entropy.
    let (all, alive) = (series(&m, "entropy"), series(&m, "entropy_alive"));
    assert!(!alive.is_empty() && alive.len() == all.len());
    for (a, b) in all.iter().zip(&alive) {
        assert!((a - b).abs() < 1e-5, "{a} vs {b}");
    }
}

/// A run killed mid-rollout (the checkpoint holds no rollout) and resumed writes the same
/// metrics and checkpoint: collection is a function of the seed, parameters and episode
/// counter, so the dropped episodes are collected again exactly.
#[test]
fn ppo_resume_is_identical_to_an_uninterrupted_run() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = two_step_ppo(5, Algo::Mappo);
    cfg.t_max = 3000;
    cfg.save_model_interval = 1000;
    let full = tmp.path().join("full");
    training::train_at(cfg, &full, &mut quiet).unwrap();
    let ckpts = checkpoints(&full);
    assert!(ckpts.len() >= 3, "{ckpts:?}");
    assert!(
        ckpts.iter().any(|t| t % 32 != 0),
        "a checkpoint mid-rollout: {ckpts:?}"
    );
    let last = *ckpts.last().unwrap();
    let cut = tmp.path().join("cut");
    copy_dir(&full, &cut);
    std::fs::remove_dir_all(cut.join(format!("checkpoints/{last}"))).unwrap();
    training::resume(&cut, None, &mut quiet).unwrap();
    assert_eq!(
        std::fs::read_to_string(full.join("metrics.jsonl")).unwrap(),
        std::fs::read_to_string(cut.join("metrics.jsonl")).unwrap()
    );
    for f in ["agent.bpk", "critic.bpk", "state.json"] {
        assert_eq!(
            std::fs::read(full.join(format!("checkpoints/{last}/{f}"))).unwrap(),
            std::fs::read(cut.join(format!("checkpoints/{last}/{f}"))).unwrap(),
            "{f} differs after resume"
        );
    }
}

#[test]
fn qplex_solves_the_two_step_game_and_reloads_from_its_checkpoint() {
    for seed in [0, 1] {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().join("run");
        let mut cfg = two_step_config(seed);
        cfg.algo = Algo::Qplex;
        training::train_at(cfg, &root, &mut quiet).unwrap();
        let last = *checkpoints(&root).last().unwrap();
        let ckpt = root.join(format!("checkpoints/{last}"));
        assert!(ckpt.join("qplex.bpk").is_file() && ckpt.join("target_qplex.bpk").is_file());
        assert!(
            !ckpt.join("mixer.bpk").exists(),
            "QPLEX replaces QMIX's mixer"
        );
        let test_returns = series(&metrics(&root), "test_return_mean");
        assert_eq!(
            test_returns.last().copied(),
            Some(8.0),
            "seed {seed}: {test_returns:?}"
        );
        // The checkpoint (QPLEX mixer included) loads and plays the optimum.
        let report = training::evaluate(&root, None, 16).unwrap();
        assert_eq!(report.win_rate, 1.0, "seed {seed}: {report:?}");
        assert_eq!(report.return_mean, 8.0);
    }
}

#[test]
fn vdn_trains_and_writes_its_run_dir() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("run");
    let mut cfg = two_step_config(0);
    cfg.algo = Algo::Vdn;
    cfg.t_max = 1500;
    training::train_at(cfg, &root, &mut quiet).unwrap();
    let last = *checkpoints(&root).last().unwrap();
    assert!(last >= 1500);
    let ckpt = root.join(format!("checkpoints/{last}"));
    assert!(ckpt.join("agent.bpk").is_file());
    assert!(!ckpt.join("mixer.bpk").exists(), "VDN has no mixer");
    // VDN cannot represent the two-step payoff: it typically settles on 7, never above 8.
    let returns = series(&metrics(&root), "test_return_mean");
    assert!(returns.iter().all(|&r| r <= 8.0));
}

#[test]
fn smoke_on_a_skirmish_map_loss_falls_and_run_dir_is_complete() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = Config::default();
    for s in [
        "map=3m",
        "t_max=6000",
        "n_envs=4",
        "batch_size=16",
        "buffer_size=200",
        "epsilon_anneal_time=3000",
        "test_interval=3000",
        "log_interval=1000",
        "test_nepisode=4",
        "final_test_nepisode=24",
        "save_model_interval=3000",
        "target_update_interval=40",
    ] {
        cfg.set(s).unwrap();
    }
    let summary = training::train(cfg.clone(), tmp.path(), &mut quiet).unwrap();
    let root = summary.run_dir;
    let name = root.file_name().unwrap().to_str().unwrap();
    assert!(name.starts_with("3m__qmix__seed0__"), "{name}");
    for f in ["config.toml", "metrics.jsonl", "log.txt"] {
        assert!(root.join(f).is_file(), "missing {f}");
    }
    assert_eq!(Config::from_file(&root.join("config.toml")).unwrap(), cfg);
    let ckpts = checkpoints(&root);
    assert!(ckpts.len() >= 2, "{ckpts:?}");
    let last = root.join(format!("checkpoints/{}", ckpts.last().unwrap()));
    for f in [
        "agent.bpk",
        "mixer.bpk",
        "target_agent.bpk",
        "target_mixer.bpk",
        "optimizer.bpk",
        "state.json",
    ] {
        assert!(last.join(f).is_file(), "checkpoint lacks {f}");
    }
    let m = metrics(&root);
    for key in [
        "return_mean",
        "test_return_mean",
        "test_battle_won_mean",
        "ep_length_mean",
        "epsilon",
        "loss_td",
        "grad_norm",
        "q_taken_mean",
        "target_mean",
    ] {
        assert!(!series(&m, key).is_empty(), "no {key} in metrics");
    }
    assert!(m.iter().all(|r| r["t_env"].as_u64().is_some()));
    // It learns: the training return climbs well above the first (nearly random) episodes',
    // and the online Q tracks its growing targets (loss_td itself grows with them).
    let ret = series(&m, "return_mean");
    assert!(
        *ret.last().unwrap() > 2.0 * ret[0],
        "return_mean must climb: {ret:?}"
    );
    let (q, target) = (series(&m, "q_taken_mean"), series(&m, "target_mean"));
    let (q_end, t_end) = (*q.last().unwrap(), *target.last().unwrap());
    assert!(
        t_end > 0.05 && (q_end - t_end).abs() < 0.1 * t_end,
        "Q must follow its targets: q {q:?} targets {target:?}"
    );
    // The final evaluation is the last line and is what `trainer eval` gives on the last
    // checkpoint with as many episodes.
    let last_line = m.last().unwrap();
    assert_eq!(last_line["final_test_nepisode"], 24);
    assert_eq!(last_line["t_env"].as_u64(), Some(*ckpts.last().unwrap()));
    let report = training::evaluate(&root, None, 24).unwrap();
    assert_eq!(
        last_line["final_test_battle_won_mean"].as_f64(),
        Some(report.win_rate as f64)
    );
    assert_eq!(
        last_line["final_test_return_mean"].as_f64(),
        Some(report.return_mean as f64)
    );
    assert_eq!(summary.final_test_win, Some(report.win_rate));
}

#[test]
fn same_seed_same_metrics_with_overlap() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = two_step_config(3);
    cfg.t_max = 2000;
    assert!(cfg.overlap);
    training::train_at(cfg.clone(), &tmp.path().join("a"), &mut quiet).unwrap();
    training::train_at(cfg.clone(), &tmp.path().join("b"), &mut quiet).unwrap();
    let a = std::fs::read(tmp.path().join("a/metrics.jsonl")).unwrap();
    let b = std::fs::read(tmp.path().join("b/metrics.jsonl")).unwrap();
    assert_eq!(a, b);
    cfg.seed = 4;
    training::train_at(cfg, &tmp.path().join("c"), &mut quiet).unwrap();
    let c = std::fs::read(tmp.path().join("c/metrics.jsonl")).unwrap();
    assert_ne!(a, c, "another seed must give another run");
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let dest = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &dest);
        } else {
            std::fs::copy(entry.path(), dest).unwrap();
        }
    }
}

#[test]
fn resume_with_buffer_is_identical_to_an_uninterrupted_run() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = two_step_config(5);
    cfg.t_max = 3000;
    cfg.save_model_interval = 1000;
    cfg.checkpoint_buffer = true;
    let full = tmp.path().join("full");
    training::train_at(cfg, &full, &mut quiet).unwrap();
    let ckpts = checkpoints(&full);
    assert!(ckpts.len() >= 3, "{ckpts:?}");
    let last = *ckpts.last().unwrap();
    // Simulate a kill after the second-to-last checkpoint: drop the last one; metrics.jsonl
    // still holds lines written after it, which resume must discard and write again.
    let cut = tmp.path().join("cut");
    copy_dir(&full, &cut);
    std::fs::remove_dir_all(cut.join(format!("checkpoints/{last}"))).unwrap();
    std::fs::create_dir_all(cut.join(format!("checkpoints/.tmp-{last}"))).unwrap(); // a torn save
    training::resume(&cut, None, &mut quiet).unwrap();
    assert_eq!(
        std::fs::read_to_string(full.join("metrics.jsonl")).unwrap(),
        std::fs::read_to_string(cut.join("metrics.jsonl")).unwrap()
    );
    // (optimizer.bpk is not compared byte-wise: burn writes its per-parameter entries in hash
    // order; the identical metrics and next checkpoints show its state was restored.)
    for f in [
        "agent.bpk",
        "mixer.bpk",
        "target_agent.bpk",
        "target_mixer.bpk",
        "state.json",
    ] {
        assert_eq!(
            std::fs::read(full.join(format!("checkpoints/{last}/{f}"))).unwrap(),
            std::fs::read(cut.join(format!("checkpoints/{last}/{f}"))).unwrap(),
            "{f} differs after resume"
        );
    }
}

#[test]
fn resume_without_buffer_continues_deterministically() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = two_step_config(6);
    cfg.t_max = 2000;
    cfg.save_model_interval = 1000;
    let first = tmp.path().join("first");
    training::train_at(cfg, &first, &mut quiet).unwrap();
    let ckpts = checkpoints(&first);
    assert!(ckpts.len() >= 2, "{ckpts:?}");
    let last = *ckpts.last().unwrap();
    std::fs::remove_dir_all(first.join(format!("checkpoints/{last}"))).unwrap();
    let second = tmp.path().join("second");
    copy_dir(&first, &second);
    training::resume(&first, Some(2500), &mut quiet).unwrap();
    training::resume(&second, Some(2500), &mut quiet).unwrap();
    let a = std::fs::read_to_string(first.join("metrics.jsonl")).unwrap();
    let b = std::fs::read_to_string(second.join("metrics.jsonl")).unwrap();
    assert_eq!(a, b);
    let last: Value = serde_json::from_str(a.lines().last().unwrap()).unwrap();
    assert!(last["t_env"].as_u64().unwrap() >= 2500);
    // Lines up to the checkpoint are kept, in order.
    let t: Vec<u64> = a
        .lines()
        .map(|l| {
            serde_json::from_str::<Value>(l).unwrap()["t_env"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert!(t.windows(2).all(|w| w[0] <= w[1]), "{t:?}");
}

#[test]
fn eval_of_a_missing_checkpoint_is_an_error() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = two_step_config(0);
    cfg.t_max = 200;
    let root = tmp.path().join("run");
    training::train_at(cfg, &root, &mut quiet).unwrap();
    let err = training::evaluate(&root, Some(123_456), 4).unwrap_err();
    assert!(err.to_string().contains("no checkpoint"), "{err}");
}

#[test]
fn aps_smoke_three_losses_are_finite_and_logged() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = Config::default();
    for s in [
        "algo=aps",
        "map=3m",
        "t_max=3000",
        "n_envs=4",
        "batch_size=8",
        "buffer_size=100",
        "epsilon_anneal_time=2000",
        "test_interval=3000",
        "log_interval=1000",
        "test_nepisode=4",
        "save_model_interval=1500",
        "aps_embed_dim=16",
    ] {
        cfg.set(s).unwrap();
    }
    let summary = training::train(cfg, tmp.path(), &mut quiet).unwrap();
    let root = summary.run_dir;
    let name = root.file_name().unwrap().to_str().unwrap();
    assert!(name.starts_with("3m__aps__seed0__"), "{name}");
    let ckpts = checkpoints(&root);
    let last = root.join(format!("checkpoints/{}", ckpts.last().unwrap()));
    for f in ["agent.bpk", "mixer.bpk", "aps.bpk", "target_aps.bpk"] {
        assert!(last.join(f).is_file(), "checkpoint lacks {f}");
    }
    let m = metrics(&root);
    for key in ["loss_td", "loss_info", "loss_contra"] {
        let v = series(&m, key);
        assert!(!v.is_empty(), "{key} never logged");
        assert!(v.iter().all(|x| x.is_finite()), "{key}: {v:?}");
    }
    // The contrastive loss starts near log(n) = log 3 and the KL is non-negative.
    assert!(series(&m, "loss_info").iter().all(|&x| x >= 0.0));
    assert!(series(&m, "loss_contra")
        .iter()
        .all(|&x| x > 0.0 && x < 5.0));
    // Evaluation loads the APS agent (intention encoder included).
    let report = training::evaluate(&root, None, 2).unwrap();
    assert_eq!(report.episodes, 2);

    // The teacher's intention matrices are recorded, read back and drawn; curves too.
    let rec = trainer::deploy::record_run(&root, None, 1, true).unwrap();
    let path = tmp.path().join("attention.jsonl");
    trainer::recording::write_attention(&rec.steps, &path).unwrap();
    let steps = trainer::recording::read_attention(&path).unwrap();
    assert_eq!(steps, rec.steps);
    assert!(steps
        .iter()
        .all(|s| s.attention.len() == 3 && s.sprites.len() == 6));
    let picked = trainer::plot::attention::pick_steps(&steps, 0, &[]).unwrap();
    let svg = tmp.path().join("attention.svg");
    trainer::plot::attention::draw(&picked, "smoke", &svg).unwrap();
    assert!(std::fs::read_to_string(&svg)
        .unwrap()
        .contains("intention matrix e"));
    let curve = trainer::plot::curves::read_run(&root, "test_battle_won_mean").unwrap();
    let bands = trainer::plot::curves::bands(&[curve], 3000.0);
    assert_eq!((bands.len(), bands[0].label.as_str()), (1, "aps"));
}

#[test]
fn attention_of_a_run_without_teacher_is_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let summary = training::train(two_step_config(0), tmp.path(), &mut quiet).unwrap();
    let err = trainer::deploy::record_run(&summary.run_dir, None, 1, true).unwrap_err();
    assert!(err.to_string().contains("no teacher attention"), "{err}");
}

#[test]
fn aps_with_zero_lambdas_logs_no_aux_loss_and_matches_its_td_loss() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = Config::default();
    for s in [
        "algo=aps",
        "map=3m",
        "t_max=1200",
        "n_envs=2",
        "batch_size=4",
        "buffer_size=50",
        "log_interval=400",
        "test_interval=100000",
        "save_model_interval=100000",
        "lambda_info=0.0",
        "lambda_contra=0.0",
        "aps_embed_dim=8",
    ] {
        cfg.set(s).unwrap();
    }
    let summary = training::train(cfg, tmp.path(), &mut quiet).unwrap();
    let m = metrics(&summary.run_dir);
    // With both λ = 0 no aux term is computed: the losses are logged as exactly 0.
    let info = series(&m, "loss_info");
    assert!(
        !info.is_empty() && info.iter().all(|&x| x == 0.0),
        "{info:?}"
    );
    assert!(series(&m, "loss_contra").iter().all(|&x| x == 0.0));
}

/// A short 3m config small enough for a test (several agents, so the GRU has rows to split).
fn tiny_3m(algo: &str) -> Config {
    let mut c = Config::default();
    for s in [
        "map=3m".to_string(),
        format!("algo={algo}"),
        "t_max=1500".into(),
        "n_envs=2".into(),
        "batch_size=4".into(),
        "buffer_size=64".into(),
        "test_interval=500".into(),
        "test_nepisode=2".into(),
        "final_test_nepisode=2".into(),
        "log_interval=500".into(),
        "save_model_interval=0".into(),
        "rnn_hidden_dim=16".into(),
        "mixing_embed_dim=8".into(),
        "hypernet_embed=16".into(),
        "aps_embed_dim=8".into(),
    ] {
        c.set(&s).unwrap();
    }
    c
}

/// Every kept parameter value of a run's latest agent (what `export` writes), by tensor.
fn agent_values(root: &Path) -> Vec<(runtime::format::TensorId, Vec<f32>)> {
    let run = trainer::load_run(root, None).unwrap();
    trainer::deploy::DeployModel::from_agent(&run.acting_agent(), &run.spec)
        .unwrap()
        .tensors
}

/// `learner_threads` only changes who computes what: the same run, to the byte, with 1 and 3
/// threads (QMIX and APS; batch 32 on 3m and the trainer's GRU size 64, so the GRU's 96 rows
/// split into three parts of two 16-row tiles).
#[test]
fn learner_threads_do_not_change_a_run() {
    for algo in ["qmix", "aps"] {
        let tmp = tempfile::tempdir().unwrap();
        let mut files = vec![];
        for threads in [1, 3] {
            let mut cfg = tiny_3m(algo);
            cfg.batch_size = 32;
            cfg.rnn_hidden_dim = 64;
            cfg.learner_threads = threads;
            let root = tmp.path().join(format!("t{threads}"));
            training::train_at(cfg, &root, &mut quiet).unwrap();
            files.push((
                std::fs::read(root.join("metrics.jsonl")).unwrap(),
                agent_values(&root),
            ));
        }
        assert!(!files[0].0.is_empty());
        assert!(
            files[0].0 == files[1].0,
            "{algo}: metrics differ with 1 and 3 learner threads"
        );
        // (burn's record files carry each parameter's random id, so compare the values.)
        assert!(files[0].1 == files[1].1, "{algo}: final agents differ");
    }
}

/// `trainer bench --loop`: the real loop ran (episodes collected, updates made) and the wall
/// time shares are fractions.
#[test]
fn the_loop_bench_times_real_updates() {
    let report = training::bench_loop(tiny_3m("qmix"), 0.5, LoopWarmup::FirstUpdates).unwrap();
    assert!(
        report.warmup_env_steps > 0 && report.env_steps > 0,
        "{report:?}"
    );
    assert!(
        report.updates > 0 && report.learn_ms_per_update > 0.0,
        "{report:?}"
    );
    assert!(report.timed_s >= 0.5, "{report:?}");
    for share in [
        report.acting_share,
        report.learning_share,
        report.learner_waiting_share,
        report.actor_waiting_share,
    ] {
        assert!((0.0..=1.0 + 1e-9).contains(&share), "{report:?}");
    }
    assert!(report.overlap);
    let err = training::bench_loop(
        Config {
            map: "no_such_map".into(),
            ..tiny_3m("qmix")
        },
        0.1,
        LoopWarmup::FirstUpdates,
    )
    .unwrap_err();
    assert!(err.to_string().contains("no_such_map"), "{err}");
}

/// `trainer bench --loop --fill-buffer`: the timing starts with the replay buffer full.
#[test]
fn the_loop_bench_can_start_from_a_full_buffer() {
    let cfg = Config {
        buffer_size: 40,
        ..tiny_3m("qmix")
    };
    let early = training::bench_loop(cfg.clone(), 0.2, LoopWarmup::FirstUpdates).unwrap();
    let full = training::bench_loop(cfg, 0.2, LoopWarmup::FullBuffer).unwrap();
    assert!(early.warmup_buffer_episodes < 40, "{early:?}");
    assert_eq!(full.warmup_buffer_episodes, 40, "{full:?}");
    assert!(full.warmup_env_steps > early.warmup_env_steps, "{full:?}");
    assert!(full.updates > 0, "{full:?}");
}
