//! Train a tiny policy, export it, replay recorded episodes through the no_std runtime and
//! compare with the trainer's own forward pass: the deployment path end to end.

use std::path::PathBuf;

use burn::module::Module;

use export::record::verify;
use runtime::Policy;
use trainer::config::Config;
use trainer::deploy::record_episodes;
use trainer::setup::{build_any_learner, build_learner, input_spec, make_envs};
use trainer::training;

fn tiny_config(map: &str, algo: &str) -> Config {
    let mut cfg = Config::default();
    for kv in [
        format!("map={map}"),
        format!("algo={algo}"),
        "t_max=1500".to_string(),
        "n_envs=2".to_string(),
        "batch_size=4".to_string(),
        "buffer_size=64".to_string(),
        "test_interval=100000".to_string(),
        "save_model_interval=1000".to_string(),
        "rnn_hidden_dim=16".to_string(),
        "mixing_embed_dim=8".to_string(),
        "hypernet_embed=16".to_string(),
    ] {
        cfg.set(&kv).unwrap_or_else(|e| panic!("{kv}: {e}"));
    }
    cfg
}

fn train(cfg: Config) -> PathBuf {
    let base = tempfile::tempdir().unwrap().keep();
    let summary = training::train(cfg, &base, &mut |_| {}).unwrap();
    summary.run_dir
}

#[test]
fn an_exported_qmix_policy_acts_like_the_trainer() {
    check_parity("qmix");
}

#[test]
fn an_exported_aps_policy_acts_like_the_trainer() {
    check_parity("aps");
}

#[test]
fn an_exported_qplex_policy_acts_like_the_trainer() {
    check_parity("qplex");
}

#[test]
fn an_exported_mappo_actor_acts_like_the_trainer() {
    check_parity("mappo");
}

#[test]
fn an_exported_ippo_actor_acts_like_the_trainer() {
    check_parity("ippo");
}

fn check_parity(algo: &str) {
    let mut cfg = tiny_config("3m", algo);
    cfg.set("aps_embed_dim=8").unwrap();
    let run = train(cfg);
    let (model, summary) = export::checkpoint::from_run(&run, None).unwrap();
    assert!(
        summary.dropped_parameters > 0,
        "the mixer (PPO: the critic) must be dropped"
    );
    if algo == "qplex" {
        let dir = trainer::run_dir::RunDir::open(&run).unwrap();
        let cfg = dir.config().unwrap();
        let info = make_envs(&cfg, 1).unwrap()[0].info();
        let device = cfg.backend.device().unwrap();
        let learner = build_learner(&cfg, &info, &device);
        let qplex = learner.online().qplex.as_ref().map(|m| m.num_params());
        assert_eq!(
            Some(summary.dropped_parameters),
            qplex,
            "QPLEX's mixer is what is dropped"
        );
    }
    let bytes = model.to_weights_bin().unwrap();
    let policy = Policy::from_bytes(&bytes).unwrap();
    // APS keeps its intention encoder and drops the teacher; QMIX has no encoder.
    assert_eq!(policy.spec().features.intention_encoder, algo == "aps");

    // Record greedy episodes with the trainer's own forward, from the same checkpoint.
    let dir = trainer::run_dir::RunDir::open(&run).unwrap();
    let cfg = dir.config().unwrap();
    let (_, ckpt) = dir.checkpoint(None).unwrap();
    let mut env = make_envs(&cfg, 1).unwrap().pop().unwrap();
    let spec = input_spec(&cfg, &env.info());
    let device = cfg.backend.device().unwrap();
    let mut learner = build_any_learner(&cfg, &env.info(), &device);
    trainer::checkpoint::load_into(&ckpt, learner.as_mut()).unwrap();
    let agent = learner.acting_agent();
    let lines = record_episodes(&agent, &spec, env.as_mut(), 4, 123, &device).unwrap();
    assert!(lines.len() >= 4 * 3);

    let report = verify(&policy, &lines).unwrap();
    assert_eq!(report.action_agreement, 1.0, "{report:?}");
    assert!(report.max_abs_dq < 1e-5, "{report:?}");

    // The int8 file of the same checkpoint replays the same recording through the integer
    // path: close Q-values, and the exporter refuses to read it back as f32.
    let int8 = export::quantize_int8(&model, &Default::default()).unwrap();
    let policy8 = Policy::from_bytes(&int8).unwrap();
    assert_eq!(policy8.numeric_kind(), runtime::format::NumericKind::Int8);
    let report8 = verify(&policy8, &lines).unwrap();
    assert_eq!(report8.decisions, report.decisions);
    assert!(
        report8.max_abs_dq > 0.0 && report8.max_abs_dq < 0.05,
        "{report8:?}"
    );
    assert!(report8.action_agreement >= 0.9, "{report8:?}");
    let err = export::DeployModel::from_weights_bin(&int8).unwrap_err();
    assert!(err.to_string().contains("not f32"), "{err}");
}
