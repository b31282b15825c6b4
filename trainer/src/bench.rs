//! `trainer bench`: times one learner update at fixed shapes and one batched acting step.
//!
//! Shapes (the same as `bench/torch_qmix_update.py`): B = 32 episodes, T = 60 steps, n = 5
//! agents, obs 80, 12 actions, state 120, GRU 64, mixer embed 32, hypernet 64; inputs are
//! obs + last-action one-hot + agent-id one-hot (97). Acting: 8 envs × 5 agents in one forward.
//! With an APS variant the learner also runs the intention encoder, teacher and aux losses
//! (d_e = 64), which prices APS per update against plain QMIX.

use std::time::Instant;

use burn::tensor::Device;
use rand::Rng;
use serde::Serialize;

use crate::agents::ActingNet;
use crate::aps::ApsConfig;
use crate::components::rng_state::rng_for;
use crate::components::select_actions;
use crate::host_values::HostValues;
pub use crate::test_support::{
    bench_learner, qplex_shape, synthetic_batch, BenchConfig, PARITY_NETS, PARITY_QPLEX,
    PARITY_SHAPES,
};

/// Bench results.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// Shapes used.
    pub config: BenchConfig,
    /// Backend name.
    pub backend: String,
    /// Median milliseconds per learner update (sample → targets → loss → backward → clip → Adam).
    pub update_ms_median: f64,
    /// Fastest update.
    pub update_ms_min: f64,
    /// Median microseconds per batched acting step (inputs → forward → ε-greedy selection).
    pub act_us_median: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Runs the bench on `device`.
pub fn run(c: BenchConfig, device: &Device, backend: &str) -> BenchReport {
    let mut learner = bench_learner(&c, (64, 32, 64), device);
    if c.qplex {
        learner = learner.with_qplex(&qplex_shape(&c, 64, 4, 64), &mut rng_for(0, 2));
    }
    let spec = learner.spec;
    if let Some(variant) = c.aps {
        learner = learner.with_aps(ApsConfig::for_variant(variant), &mut rng_for(0, 1));
    }
    learner.bptt = !c.autodiff_unroll;
    learner.threads = c.threads;
    let batch = synthetic_batch(&c, 1);
    let mut times = Vec::with_capacity(c.iters);
    for i in 0..c.warmup + c.iters {
        let start = Instant::now();
        let stats = learner.train(&batch, i as u64);
        let ms = start.elapsed().as_secs_f64() * 1e3;
        assert!(stats.loss.is_finite());
        if i >= c.warmup {
            times.push(ms);
        }
    }
    let update_ms_min = times.iter().copied().fold(f64::INFINITY, f64::min);
    let update_ms_median = median(times);

    // Acting: one batched step for n_envs environments.
    let agent = learner.acting_agent();
    let rows = c.n_envs * c.n_agents;
    let d = spec.dim();
    let mut rng = rng_for(2, 0);
    let inputs: Vec<f32> = (0..rows * d).map(|_| rng.random()).collect();
    let avail = vec![true; rows * c.n_actions];
    let mut actions = vec![0usize; rows];
    // The runner's acting step: the agent's forward on host buffers.
    let net = ActingNet::of(&agent);
    let mut state = net.init_state(rows);
    let mut q = vec![0.0f32; rows * c.n_actions];
    let mut act_times = Vec::with_capacity(500);
    for i in 0..550 {
        let start = Instant::now();
        net.step(&inputs, &mut state, &mut q);
        select_actions(&q, &avail, c.n_actions, 0.05, &mut rng, &mut actions).expect("valid mask");
        if i >= 50 {
            act_times.push(start.elapsed().as_secs_f64() * 1e6);
        }
    }
    BenchReport {
        config: c,
        backend: backend.into(),
        update_ms_median,
        update_ms_min,
        act_us_median: median(act_times),
    }
}

/// A `Linear` as PyTorch stores it: `weight [out][in]` row-major, `bias [out]`.
fn linear_json(l: &burn::nn::Linear) -> serde_json::Value {
    serde_json::json!({
        "weight": l.weight.val().transpose().host_values(),
        "bias": l.bias.as_ref().map(|b| b.val().host_values()),
    })
}

fn networks_json(nets: &crate::learners::QNetworks) -> serde_json::Value {
    let a = &nets.agent;
    let mut out = serde_json::json!({
        "fc1": linear_json(&a.fc1),
        "rnn_ih": linear_json(&a.rnn.ih),
        "rnn_hh": linear_json(&a.rnn.hh),
        "fc2": linear_json(&a.fc2),
    });
    if let Some(m) = &nets.qplex {
        let mlp = |m: &crate::mixers::qplex::Mlp2| serde_json::json!({"l0": linear_json(&m.l0), "l1": linear_json(&m.l1)});
        let heads: Vec<_> = m
            .heads
            .iter()
            .map(|h| {
                serde_json::json!({
                    "key": mlp(&h.key), "agents": mlp(&h.agents), "action": mlp(&h.action),
                })
            })
            .collect();
        out["qplex"] = serde_json::json!({
            "hyper_w": mlp(&m.hyper_w), "v": mlp(&m.v), "heads": heads,
        });
    }
    if let Some(m) = &nets.mixer {
        for (name, l) in [
            ("hyper_w1_0", &m.hyper_w1_0),
            ("hyper_w1_1", &m.hyper_w1_1),
            ("hyper_b1", &m.hyper_b1),
            ("hyper_wf_0", &m.hyper_wf_0),
            ("hyper_wf_1", &m.hyper_wf_1),
            ("v_0", &m.v_0),
            ("v_1", &m.v_1),
        ] {
            out[name] = linear_json(l);
        }
    }
    out
}

/// `trainer bench --dump-update`: the initial QMIX (or, with `qplex`, QPLEX) networks, a
/// synthetic batch and the statistics and networks after each of [`PARITY_SHAPES`]`.iters`
/// updates, as JSON, so that `bench/torch_update_parity.py` can redo the same updates in
/// PyTorch on identical inputs. Two of the batch's episodes end early (terminated), longest
/// first as the replay buffer samples them: the trainer skips their padding, PyTorch computes
/// it and masks it out.
pub fn update_parity_dump(device: &Device, qplex: bool) -> serde_json::Value {
    let c = PARITY_SHAPES;
    let (hidden, embed, hypernet) = PARITY_NETS;
    let mut learner = bench_learner(&c, (hidden, embed, hypernet), device);
    let (heads, adv) = PARITY_QPLEX;
    if qplex {
        learner = learner.with_qplex(&qplex_shape(&c, hypernet, heads, adv), &mut rng_for(0, 2));
    }
    let lens = [c.steps, c.steps, c.steps - 2, c.steps / 2];
    let batch = crate::test_support::synthetic_batch_of_lengths(&c, 1, &lens);
    let initial = networks_json(learner.online());
    let updates: Vec<serde_json::Value> = (0..c.iters)
        .map(|i| {
            let stats = learner.train(&batch, i as u64);
            serde_json::json!({
                "loss_td": stats.loss_td,
                "grad_norm": stats.grad_norm,
                "q_taken_mean": stats.q_taken_mean,
                "target_mean": stats.target_mean,
                "networks": networks_json(learner.online()),
            })
        })
        .collect();
    serde_json::json!({
        "shapes": c,
        "hidden": hidden, "embed": embed, "hypernet": hypernet,
        "mixer": if qplex { "qplex" } else { "qmix" },
        "qplex": {"heads": heads, "adv_hypernet_embed": adv},
        "learner": {"gamma": 0.99, "td_lambda": 0.6, "lr": 1e-3, "eps": 1e-8, "grad_norm_clip": 10.0},
        "batch": {
            "b": batch.b, "t": batch.t,
            "obs": batch.obs, "state": batch.state,
            "avail": batch.avail, "actions": batch.actions, "reward": batch.reward,
            "terminated": batch.terminated, "filled": batch.filled,
        },
        "initial": initial,
        "updates": updates,
    })
}

/// An [`RnnAgent`](crate::agents::RnnAgent) as the PyTorch twin loads it.
fn rnn_json(a: &crate::agents::RnnAgent) -> serde_json::Value {
    serde_json::json!({
        "fc1": linear_json(&a.fc1),
        "rnn_ih": linear_json(&a.rnn.ih),
        "rnn_hh": linear_json(&a.rnn.hh),
        "fc2": linear_json(&a.fc2),
    })
}

/// `trainer bench --dump-update --algo mappo|ippo`: the initial actor and critic, a synthetic
/// rollout with a time-limited and an early-terminated episode, each update's minibatch plan,
/// statistics and networks after it (two updates of 3 epochs × 2 minibatches), as JSON for
/// `bench/torch_ppo_parity.py`; with `chunk_length > 0` the update runs chunked BPTT and the
/// dump lists the chunks (`(episode, first step)`) its plans index.
pub fn ppo_parity_dump(
    device: &Device,
    critic: crate::learners::CriticInput,
    chunk_length: usize,
) -> serde_json::Value {
    let c = PARITY_SHAPES;
    let hidden = PARITY_NETS.0;
    let mut learner = crate::test_support::bench_ppo_learner(&c, hidden, critic, (3, 2), device);
    learner.cfg.chunk_length = chunk_length;
    let batch = crate::test_support::synthetic_rollout(&c, 1);
    let chunks = crate::learners::ppo_chunks(&batch, chunk_length);
    let units = if chunk_length > 0 {
        chunks.len()
    } else {
        batch.b
    };
    let nets_json = |l: &crate::learners::PpoLearner| {
        let n = l.networks();
        serde_json::json!({"actor": rnn_json(&n.actor), "critic": rnn_json(&n.critic)})
    };
    let initial = nets_json(&learner);
    let updates: Vec<serde_json::Value> = (0..2)
        .map(|_| {
            let plan = learner.minibatch_plan(units);
            let s = learner.train(&batch);
            serde_json::json!({
                "plan": plan,
                "pg_loss": s.pg_loss, "critic_loss": s.critic_loss, "entropy": s.entropy,
                "approx_kl": s.approx_kl, "clip_fraction": s.clip_fraction,
                "actor_grad_norm": s.grad_norm, "critic_grad_norm": s.critic_grad_norm,
                "advantage_mean": s.advantage_mean, "value_mean": s.q_taken_mean,
                "return_mean": s.target_mean,
                "networks": nets_json(&learner),
            })
        })
        .collect();
    serde_json::json!({
        "shapes": c,
        "hidden": hidden,
        "critic_input": critic,
        "ppo": learner.cfg,
        "batch": {
            "b": batch.b, "t": batch.t, "lens": batch.lens,
            "obs": batch.obs, "state": batch.state,
            "avail": batch.avail, "actions": batch.actions, "reward": batch.reward,
            "terminated": batch.terminated, "filled": batch.filled,
        },
        "chunks": chunks,
        "initial": initial,
        "updates": updates,
    })
}
