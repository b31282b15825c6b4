//! N environments stepped in lock step with one batched forward per step.
//!
//! Every environment plays exactly one episode per [`ParallelRunner::run`] call (pymarl's
//! `ParallelRunner` with `batch_size_run = N`); environments that finish early wait. The runner
//! owns the action-selection RNG, and env `k` of episode batch `j` is reset with a seed derived
//! from `(run seed, mode, episode index)` only, so collection is a pure function of the seed, the
//! parameters and the episode counter — whatever thread it runs on.

use envs::{EnvError, EnvInfo, MultiAgentEnv};
use rand_chacha::ChaCha8Rng;

use crate::agents::{ActingNet, AgentInputSpec, RnnAgent};
use crate::components::{sample_actions, select_actions, Episode, SelectError};

/// Training (ε-greedy over Q-values, or sampling from policy logits) or testing (greedy).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RunMode {
    /// ε-greedy with this ε.
    Train {
        /// Exploration rate.
        epsilon: f32,
    },
    /// Training for policy-gradient learners: the agent's outputs are logits and each action
    /// is sampled from their softmax over the available actions.
    Sample,
    /// Greedy (the argmax of Q-values or logits).
    Test,
}

/// Collection failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RunnerError {
    /// An environment call failed.
    #[error("environment {env} ({map}) failed at step {step}: {source}")]
    Env {
        /// Map name.
        map: String,
        /// Env index.
        env: usize,
        /// Step in the episode.
        step: usize,
        /// The env error.
        source: EnvError,
    },
    /// Action selection failed (an agent had no available action).
    #[error("action selection at step {step}: {source}")]
    Select {
        /// Step in the episode.
        step: usize,
        /// Cause.
        source: SelectError,
    },
    /// An episode exceeded the env's declared `episode_limit`.
    #[error("environment {env} ran past its episode_limit {limit}")]
    NoEnd {
        /// Env index.
        env: usize,
        /// Declared limit.
        limit: usize,
    },
}

/// The seed env reset with for episode `episode` (SplitMix64 of the run seed, mode and index).
pub fn env_seed(run_seed: u64, test: bool, episode: u64) -> u64 {
    let mut z = run_seed
        ^ (episode.wrapping_mul(0x9E37_79B9_7F4A_7C15))
        ^ if test { 0xD1B5_4A32_D192_ED03 } else { 0 };
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// N environments and the scratch buffers to step them.
pub struct ParallelRunner {
    envs: Vec<Box<dyn MultiAgentEnv>>,
    info: EnvInfo,
    spec: AgentInputSpec,
    run_seed: u64,
    /// Action-selection RNG (part of the checkpoint).
    pub rng: ChaCha8Rng,
    inputs: Vec<f32>,
    avail: Vec<bool>,
    actions: Vec<usize>,
    obs: Vec<f32>,
}

impl std::fmt::Debug for ParallelRunner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ParallelRunner")
            .field("n_envs", &self.envs.len())
            .field("info", &self.info)
            .finish_non_exhaustive()
    }
}

impl ParallelRunner {
    /// Wraps `envs` (all of the same map).
    pub fn new(
        envs: Vec<Box<dyn MultiAgentEnv>>,
        spec: AgentInputSpec,
        run_seed: u64,
        rng: ChaCha8Rng,
    ) -> Self {
        let info = envs[0].info();
        let rows = envs.len() * info.n_agents;
        Self {
            inputs: vec![0.0; rows * spec.dim()],
            avail: vec![true; rows * info.n_actions],
            actions: vec![0; rows],
            obs: vec![0.0; info.n_agents * info.obs_dim],
            envs,
            info,
            spec,
            run_seed,
            rng,
        }
    }

    /// Number of environments.
    pub fn n_envs(&self) -> usize {
        self.envs.len()
    }

    /// Static env dimensions.
    pub fn info(&self) -> EnvInfo {
        self.info
    }

    fn env_err(&self, env: usize, step: usize) -> impl Fn(EnvError) -> RunnerError + '_ {
        move |source| RunnerError::Env {
            map: self.envs[env].name().to_string(),
            env,
            step,
            source,
        }
    }

    /// Appends env `k`'s observation, state and mask to `ep`.
    fn record(&mut self, k: usize, ep: &mut Episode, step: usize) -> Result<(), RunnerError> {
        let info = self.info;
        let env = &self.envs[k];
        env.obs_all(&mut self.obs).map_err(self.env_err(k, step))?;
        ep.obs.extend_from_slice(&self.obs);
        let at = ep.state.len();
        ep.state.resize(at + info.state_dim, 0.0);
        env.state(&mut ep.state[at..])
            .map_err(self.env_err(k, step))?;
        let at = ep.avail.len();
        ep.avail.resize(at + info.n_agents * info.n_actions, false);
        env.avail_actions_all(&mut ep.avail[at..])
            .map_err(self.env_err(k, step))?;
        Ok(())
    }

    /// Plays one episode in every environment with `agent`; `first_episode` is the index of the
    /// first of them (env seeds derive from it).
    pub fn run(
        &mut self,
        agent: &RnnAgent,
        mode: RunMode,
        first_episode: u64,
    ) -> Result<Vec<Episode>, RunnerError> {
        let info = self.info;
        let (n, a, d) = (info.n_agents, info.n_actions, self.spec.dim());
        let n_envs = self.envs.len();
        let rows = n_envs * n;
        let test = matches!(mode, RunMode::Test);
        let epsilon = match mode {
            RunMode::Train { epsilon } => epsilon,
            RunMode::Sample | RunMode::Test => 0.0,
        };
        let mut episodes: Vec<Episode> = (0..n_envs).map(|_| Episode::new()).collect();
        let mut active = vec![true; n_envs];
        for (k, ep) in episodes.iter_mut().enumerate() {
            let seed = env_seed(self.run_seed, test, first_episode + k as u64);
            self.envs[k].reset(seed);
            self.record(k, ep, 0)?;
        }
        let net = ActingNet::of(agent);
        let mut state = net.init_state(rows); // h: [E·n, H]
        let mut q = vec![0.0f32; rows * a]; // [E·n, A]
        let mut last: Vec<Option<usize>> = vec![None; rows];
        for step in 0.. {
            if !active.iter().any(|&x| x) {
                break;
            }
            if step > info.episode_limit {
                let env = active.iter().position(|&x| x).unwrap_or(0);
                return Err(RunnerError::NoEnd {
                    env,
                    limit: info.episode_limit,
                });
            }
            // Inputs and masks of the current step, [E·n, d] and [E·n, A].
            for (k, ep) in episodes.iter().enumerate() {
                let obs_at = step * n * info.obs_dim;
                let av_at = step * n * a;
                for i in 0..n {
                    let row = k * n + i;
                    let out = &mut self.inputs[row * d..(row + 1) * d];
                    if active[k] {
                        let o = &ep.obs[obs_at + i * info.obs_dim..obs_at + (i + 1) * info.obs_dim];
                        self.spec.write(o, last[row], i, out);
                        self.avail[row * a..(row + 1) * a]
                            .copy_from_slice(&ep.avail[av_at + i * a..av_at + (i + 1) * a]);
                    } else {
                        out.fill(0.0);
                        self.avail[row * a..(row + 1) * a].fill(true);
                    }
                }
            }
            net.step(&self.inputs, &mut state, &mut q); // [E·n, A], h advanced
            match mode {
                RunMode::Sample => {
                    sample_actions(&q, &self.avail, a, &mut self.rng, &mut self.actions)
                }
                RunMode::Train { .. } | RunMode::Test => select_actions(
                    &q,
                    &self.avail,
                    a,
                    epsilon,
                    &mut self.rng,
                    &mut self.actions,
                ),
            }
            .map_err(|source| RunnerError::Select { step, source })?;
            for k in 0..n_envs {
                if !active[k] {
                    continue;
                }
                let acts = &self.actions[k * n..(k + 1) * n];
                let result = self.envs[k].step(acts).map_err(self.env_err(k, step))?;
                let ep = &mut episodes[k];
                ep.actions.extend(acts.iter().map(|&x| x as u32));
                ep.reward.push(result.reward);
                ep.terminated.push(result.terminated);
                ep.episode_return += result.reward;
                ep.len += 1;
                for i in 0..n {
                    last[k * n + i] = Some(acts[i]);
                }
                let mut ep = std::mem::take(&mut episodes[k]);
                self.record(k, &mut ep, step + 1)?;
                if result.done() {
                    ep.battle_won = result.info.battle_won;
                    active[k] = false;
                }
                episodes[k] = ep;
            }
        }
        Ok(episodes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::rng_state::rng_for;
    use burn::tensor::Device;

    fn runner(n_envs: usize, seed: u64) -> (ParallelRunner, RnnAgent) {
        let envs: Vec<_> = (0..n_envs)
            .map(|_| envs::make("two_step").unwrap())
            .collect();
        // The default config's layout: obs + last action + agent id.
        let info = envs[0].info();
        let spec = crate::setup::input_spec(&crate::Config::default(), &info);
        let device = Device::flex();
        let agent = RnnAgent::new(
            spec.dim(),
            8,
            info.n_actions,
            &mut rng_for(seed, 9),
            &device,
        );
        (
            ParallelRunner::new(envs, spec, seed, rng_for(seed, 1)),
            agent,
        )
    }

    #[test]
    fn episodes_are_complete_and_consistent() {
        let (mut r, agent) = runner(4, 0);
        let eps = r.run(&agent, RunMode::Train { epsilon: 1.0 }, 0).unwrap();
        assert_eq!(eps.len(), 4);
        let shape = crate::components::EpisodeShape {
            n_agents: 2,
            n_actions: 2,
            obs_dim: 3,
            state_dim: 3,
        };
        for e in &eps {
            assert_eq!(e.len, 2);
            assert!(e.is_consistent(&shape));
            assert_eq!(e.terminated, vec![false, true]);
            assert_eq!(e.episode_return, e.reward.iter().sum::<f32>());
        }
    }

    #[test]
    fn collection_is_deterministic() {
        let (mut r1, a1) = runner(3, 5);
        let (mut r2, a2) = runner(3, 5);
        for j in 0..3 {
            let e1 = r1.run(&a1, RunMode::Train { epsilon: 0.5 }, j * 3).unwrap();
            let e2 = r2.run(&a2, RunMode::Train { epsilon: 0.5 }, j * 3).unwrap();
            assert_eq!(e1, e2);
        }
    }
}
