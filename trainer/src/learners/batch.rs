//! A sampled [`EpisodeBatch`] (batch-major, plain Rust) as the learner's time-major tensors.

use burn::tensor::{Bool, Device, Int, Tensor, TensorData};

use crate::agents::{AgentInputSpec, StepRows};
use crate::components::{EpisodeBatch, StateNorm};

/// Which layouts of the agent inputs [`BatchTensors::new`] builds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum InputLayout {
    /// The live rows only (`inputs_live`): what the learner's fast path reads.
    Live,
    /// The live rows and the padded `[(T+1)·B·n, d_in]` layout (`inputs_all`) for the paths
    /// that compute every row (the per-op autodiff unroll, the PPO learners, the teacher's
    /// dead-agent mask).
    LiveAndPadded,
}

/// A sampled batch as time-major tensors.
pub(crate) struct BatchTensors {
    /// `[(T+1)·B·n, d_in]` plain; built only for [`InputLayout::LiveAndPadded`].
    inputs_all: Option<Tensor<2>>,
    /// The live rows of every unroll step ([`StepRows`]: the episodes come longest first from
    /// the replay buffer).
    pub(crate) live: StepRows,
    /// The live rows of `inputs_all`, packed: `[L, d_in]` plain (L = `live.total_live()`).
    pub(crate) inputs_live: Tensor<2>,
    /// The autodiff device, where [`input_step`](Self::input_step) puts a step's inputs.
    ad: Device,
    /// T + 1.
    pub(crate) steps: usize,
    /// `[T, B, n, 1]`
    pub(crate) actions: Tensor<4, Int>,
    /// `[T+1, B, n, A]` true where unavailable.
    pub(crate) unavail: Tensor<4, Bool>,
    /// `[T+1, B, S]`
    pub(crate) states: Tensor<3>,
    /// `[T·B]` time-major filled mask.
    pub(crate) mask: Tensor<1>,
    pub(crate) mask_sum: f32,
    /// The same values on the host, for the plain-buffer head.
    pub(crate) host: HostBatch,
}

/// A batch's actions, availability, states and mask as host buffers (time-major, as the
/// tensors of [`BatchTensors`]).
pub(crate) struct HostBatch {
    /// `[T·B·n]`
    pub(crate) actions: Vec<usize>,
    /// `[(T+1)·B·n·A]`, true where unavailable.
    pub(crate) unavail: Vec<bool>,
    /// `[(T+1)·B·S]`
    pub(crate) states: Vec<f32>,
    /// `[T·B]`
    pub(crate) mask: Vec<f32>,
}

impl BatchTensors {
    /// The inputs of one step, `[B·n, d_in]` on the autodiff device (a constant; only the
    /// per-op autodiff unroll asks, so the fast path never copies the inputs twice).
    pub(crate) fn input_step(&self, step: usize) -> Tensor<2> {
        let inputs_all = self.inputs_all();
        let rows = inputs_all.dims()[0] / self.steps;
        let x = inputs_all.narrow(0, step * rows, rows);
        Tensor::from_data(x.into_data(), &self.ad)
    }

    /// The inputs of every row, padded: `[(T+1)·B·n, d_in]` plain.
    ///
    /// # Panics
    /// If the batch was built with [`InputLayout::Live`].
    pub(crate) fn inputs_all(&self) -> Tensor<2> {
        self.inputs_all
            .clone()
            .expect("the padded inputs are built with InputLayout::LiveAndPadded")
    }

    pub(crate) fn new(
        batch: &EpisodeBatch,
        spec: &AgentInputSpec,
        norm: Option<&StateNorm>,
        layout: InputLayout,
        plain: &Device,
        ad: &Device,
    ) -> Self {
        let (b, t) = (batch.b, batch.t);
        let s = batch.shape;
        let (n, a, sd) = (s.n_agents, s.n_actions, s.state_dim);
        let d = spec.dim();
        let rows = b * n;
        let live = StepRows::of_episodes(&batch.lens, n, t + 1);
        // [L, d_in]: each step's live rows (its first episodes), step after step.
        let mut packed = vec![0.0f32; live.total_live() * d];
        let mut at = 0;
        for step in 0..=t {
            let rows_live = live.live(step);
            write_inputs(
                batch,
                spec,
                step,
                rows_live,
                &mut packed[at..at + rows_live * d],
            );
            at += rows_live * d;
        }
        let inputs_live = Tensor::from_data(TensorData::new(packed, [live.total_live(), d]), plain);
        let inputs_all = (layout == InputLayout::LiveAndPadded).then(|| {
            let mut inputs = vec![0.0f32; (t + 1) * rows * d]; // [T+1, B, n, d_in]
            for (step, step_inputs) in inputs.chunks_exact_mut(rows * d).enumerate() {
                write_inputs(batch, spec, step, rows, step_inputs);
            }
            Tensor::from_data(TensorData::new(inputs, [(t + 1) * rows, d]), plain)
        });
        let mut actions = vec![0i64; t * b * n]; // [T, B, n]
        let mut mask = vec![0.0f32; t * b]; // [T, B]
        for step in 0..t {
            for e in 0..b {
                mask[step * b + e] = batch.filled[e * t + step] as u8 as f32;
                for i in 0..n {
                    actions[(step * b + e) * n + i] = batch.actions[(e * t + step) * n + i] as i64;
                }
            }
        }
        let mut unavail = vec![false; (t + 1) * b * n * a]; // [T+1, B, n, A]
        let mut states = vec![0.0f32; (t + 1) * b * sd]; // [T+1, B, S]
        for step in 0..=t {
            for e in 0..b {
                let src = (e * (t + 1) + step) * n * a;
                let dst = (step * b + e) * n * a;
                for k in 0..n * a {
                    unavail[dst + k] = !batch.avail[src + k];
                }
                let src = (e * (t + 1) + step) * sd;
                let dst = (step * b + e) * sd;
                states[dst..dst + sd].copy_from_slice(&batch.state[src..src + sd]);
                if let Some(norm) = norm {
                    norm.apply(&mut states[dst..dst + sd]);
                }
            }
        }
        let mask_sum = mask.iter().sum::<f32>().max(1.0);
        let host = HostBatch {
            actions: actions.iter().map(|&u| u as usize).collect(),
            unavail: unavail.clone(),
            states: states.clone(),
            mask: mask.clone(),
        };
        Self {
            inputs_all,
            live,
            inputs_live,
            ad: ad.clone(),
            steps: t + 1,
            actions: Tensor::from_data(TensorData::new(actions, [t, b, n, 1]), plain),
            unavail: Tensor::from_data(TensorData::new(unavail, [t + 1, b, n, a]), plain),
            states: Tensor::from_data(TensorData::new(states, [t + 1, b, sd]), plain),
            mask: Tensor::from_data(TensorData::new(mask, [t * b]), plain),
            mask_sum,
            host,
        }
    }
}

/// Writes the agent inputs of the first `rows` rows (episode-major, `rows / n` episodes) of
/// `step` into `out` (`[rows, d_in]`).
fn write_inputs(
    batch: &EpisodeBatch,
    spec: &AgentInputSpec,
    step: usize,
    rows: usize,
    out: &mut [f32],
) {
    let (t, n, o) = (batch.t, batch.shape.n_agents, batch.shape.obs_dim);
    let d = spec.dim();
    debug_assert_eq!(out.len(), rows * d);
    for (row, x) in out.chunks_exact_mut(d).enumerate() {
        let (e, i) = (row / n, row % n);
        let obs_at = ((e * (t + 1) + step) * n + i) * o;
        let last = (step > 0).then(|| batch.actions[(e * t + step - 1) * n + i] as usize);
        spec.write(&batch.obs[obs_at..obs_at + o], last, i, x);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::{Episode, EpisodeShape};
    use crate::host_values::HostValues;

    #[test]
    fn batch_tensors_index_the_right_actions_and_masks() {
        // i64 action indices must survive the backend's int dtype (i32 on flex).
        let shape = EpisodeShape {
            n_agents: 2,
            n_actions: 3,
            obs_dim: 1,
            state_dim: 1,
        };
        let mut e = Episode {
            len: 2,
            obs: vec![0.0; 6],
            state: vec![0.0, 1.0, 2.0],
            avail: vec![true; 18],
            actions: vec![2, 1, 0, 2],
            reward: vec![0.0; 2],
            terminated: vec![false, true],
            episode_return: 0.0,
            battle_won: false,
        };
        e.avail[6 + 1] = false; // step 1, agent 0, action 1
        let batch = EpisodeBatch::from_episodes(shape, &[&e]);
        let spec = AgentInputSpec {
            obs_dim: 1,
            n_agents: 2,
            n_actions: 3,
            last_action: true,
            agent_id: true,
        };
        let device = Device::flex();
        let bt = BatchTensors::new(
            &batch,
            &spec,
            None,
            InputLayout::LiveAndPadded,
            &device,
            &device.clone().autodiff(),
        );
        // Q[t, b, i, a] = 10 t + 3 i + a, so the gathered value names its index.
        let q: Vec<f32> = (0..3 * 2 * 3)
            .map(|k| (10 * (k / 6) + (k % 6)) as f32)
            .collect();
        let q = Tensor::<4>::from_data(TensorData::new(q, [3, 1, 2, 3]), &device);
        let chosen = q.narrow(0, 0, 2).gather(3, bt.actions.clone());
        let chosen = chosen.host_values();
        assert_eq!(chosen, vec![2.0, 4.0, 10.0, 15.0]);
        let unavail = bt
            .unavail
            .clone()
            .into_data()
            .iter::<bool>()
            .collect::<Vec<_>>();
        assert!(unavail[6 + 1] && unavail.iter().filter(|&&u| u).count() == 1);
        // Inputs: step 1 of agent 1 carries last action 1 and id 1: [obs, 0,1,0, 0,1].
        let x1 = bt.input_step(1).host_values();
        assert_eq!(&x1[6..12], &[0.0, 0.0, 1.0, 0.0, 0.0, 1.0]);
        assert_eq!(bt.mask.host_values(), vec![1.0, 1.0]);
    }

    #[test]
    fn live_inputs_are_the_padded_inputs_live_rows() {
        use crate::test_support::{synthetic_batch_of_lengths, BenchConfig};
        let c = BenchConfig {
            batch: 4,
            steps: 6,
            n_agents: 3,
            obs_dim: 5,
            n_actions: 4,
            state_dim: 7,
            ..BenchConfig::default()
        };
        let batch = synthetic_batch_of_lengths(&c, 3, &[6, 6, 4, 1]);
        let spec = AgentInputSpec {
            obs_dim: 5,
            n_agents: 3,
            n_actions: 4,
            last_action: true,
            agent_id: true,
        };
        let device = Device::flex();
        let layout = InputLayout::LiveAndPadded;
        let bt = BatchTensors::new(&batch, &spec, None, layout, &device, &device);
        let padded = bt.inputs_all().host_values();
        let live = bt.inputs_live.clone().into_data().try_into_vec::<f32>();
        assert!(
            bt.live.total_live() < 7 * 4 * 3,
            "the batch has padding to skip"
        );
        assert_eq!(live.unwrap(), bt.live.pack(&padded, spec.dim()));
        let only_live = BatchTensors::new(&batch, &spec, None, InputLayout::Live, &device, &device);
        assert!(only_live.inputs_all.is_none());
        assert_eq!(
            only_live.inputs_live.host_values(),
            bt.live.pack(&padded, spec.dim())
        );
    }
}
