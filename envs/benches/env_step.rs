//! Env steps per second, single thread, as a trainer drives the env: random masked actions,
//! observations and state written every step, auto-reset at episode end.
//!
//! `cargo bench -p aps-envs --bench env_step`

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use envs::MultiAgentEnv;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

struct Driver {
    env: Box<dyn MultiAgentEnv>,
    obs: Vec<f32>,
    state: Vec<f32>,
    avail: Vec<bool>,
    actions: Vec<usize>,
    rng: ChaCha8Rng,
    episode: u64,
}

impl Driver {
    fn new(map: &str) -> Self {
        let env = envs::make(map).expect("known map");
        let info = env.info();
        Self {
            env,
            obs: vec![0.0; info.n_agents * info.obs_dim],
            state: vec![0.0; info.state_dim],
            avail: vec![false; info.n_agents * info.n_actions],
            actions: vec![0; info.n_agents],
            rng: ChaCha8Rng::seed_from_u64(0),
            episode: 0,
        }
    }

    fn step(&mut self) {
        let n_actions = self.env.info().n_actions;
        self.env.avail_actions_all(&mut self.avail).unwrap();
        for (agent, action) in self.actions.iter_mut().enumerate() {
            let mask = &self.avail[agent * n_actions..(agent + 1) * n_actions];
            loop {
                let a = self.rng.random_range(0..n_actions);
                if mask[a] {
                    *action = a;
                    break;
                }
            }
        }
        let step = self.env.step(&self.actions).unwrap();
        self.env.obs_all(&mut self.obs).unwrap();
        self.env.state(&mut self.state).unwrap();
        if step.done() {
            self.episode += 1;
            self.env.reset(self.episode);
        }
    }
}

fn env_steps(c: &mut Criterion) {
    let mut group = c.benchmark_group("env_step");
    group.throughput(Throughput::Elements(1));
    for map in [
        "3m",
        "2s3z",
        "5m_vs_6m",
        "3s_vs_5z",
        "MMM2",
        "corridor",
        "27m_vs_30m",
        "academy_3_vs_1_with_keeper",
        "academy_counterattack_hard",
    ] {
        let mut driver = Driver::new(map);
        driver.env.reset(0);
        group.bench_function(BenchmarkId::from_parameter(map), |b| {
            b.iter(|| driver.step())
        });
    }
    group.finish();
}

criterion_group!(benches, env_steps);
criterion_main!(benches);
