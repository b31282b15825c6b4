//! The QPLEX mixer (Wang et al., ICLR 2021): duplex dueling with multi-head attention weights,
//! as the authors' code that pymarl2 ships (`dmaq_general.py`, `dmaq_si_weight.py`) with
//! pymarl2's `qplex.yaml` settings (`weighted_head`, `is_minus_one`, `is_stop_gradient`,
//! `adv_hypernet_layers = 2`):
//!
//! ```text
//! w = |W(s)| + 1e-10,  v = V(s)                       [n] each (state → 64 → n)
//! Q'_i = w_i Q_i(u_i) + v_i,   A'_i = sg(Q'_i − (w_i max_a Q_i(a) + v_i))        [n]
//! λ_i(s, u) = Σ_k (|key_k(s)| + 1e-10) · σ(agents_k(s))_i · σ(action_k(s, onehot u))_i
//! Q_tot = Σ_i Q'_i + Σ_i (λ_i − 1) A'_i
//! ```
//!
//! `sg` stops the gradient: the advantage term trains only the λ weights, the value term
//! trains the agents and the transformation `w, v`. `A'_i ≤ 0` with equality at the greedy
//! action, and `λ_i > 0`, so the greedy joint action maximises Q_tot (IGM).

use burn::module::Module;
use burn::nn::Linear;
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::{Device, Tensor};
use rand::Rng;

use crate::init;

/// Sizes of a QPLEX mixer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QplexShape {
    /// Agents n.
    pub n_agents: usize,
    /// Actions per agent A.
    pub n_actions: usize,
    /// Global state size S.
    pub state_dim: usize,
    /// Hidden width of `W` and `V` (pymarl's `hypernet_embed`).
    pub hypernet_embed: usize,
    /// Hidden width of the attention extractors (`adv_hypernet_embed`).
    pub adv_hypernet_embed: usize,
    /// Attention heads (`num_kernel`).
    pub heads: usize,
}

/// A two-layer perceptron `Linear → ReLU → Linear` (pymarl's `nn.Sequential` of that shape).
#[derive(Module, Debug)]
pub struct Mlp2 {
    /// `[d_in, hidden]`
    pub l0: Linear,
    /// `[hidden, d_out]`
    pub l1: Linear,
}

impl Mlp2 {
    fn new<R: Rng>(d_in: usize, hidden: usize, d_out: usize, rng: &mut R, dev: &Device) -> Self {
        Self {
            l0: init::linear(d_in, hidden, rng, dev),
            l1: init::linear(hidden, d_out, rng, dev),
        }
    }

    /// `[R, d_in]` → `[R, d_out]`
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.l1.forward(relu(self.l0.forward(x)))
    }
}

/// One attention head of the λ weights.
#[derive(Module, Debug)]
pub struct QplexHead {
    /// `key_k`: `[S] → [1]`
    pub key: Mlp2,
    /// `agents_k`: `[S] → [n]`
    pub agents: Mlp2,
    /// `action_k`: `[S + n·A] → [n]`
    pub action: Mlp2,
}

/// The duplex dueling mixer.
#[derive(Module, Debug)]
pub struct QplexMixer {
    /// `W`: the positive per-agent scale, `[S] → [n]`.
    pub hyper_w: Mlp2,
    /// `V`: the per-agent offset, `[S] → [n]`.
    pub v: Mlp2,
    /// The attention heads (`num_kernel`).
    pub heads: Vec<QplexHead>,
    /// Agents n.
    pub n_agents: usize,
    /// Actions per agent A.
    pub n_actions: usize,
}

/// The per-agent quantities QPLEX mixes, beside the chosen `Q_i(u_i)`.
#[derive(Debug, Clone)]
pub struct Dueling {
    /// `max_a Q_i(a)` over the available actions (no gradient), `[R, n]`.
    pub max_q: Tensor<2>,
    /// The joint action, one-hot per agent, `[R, n·A]`.
    pub actions_onehot: Tensor<2>,
}

impl QplexMixer {
    /// A freshly initialised mixer (weights drawn from `rng`: `W`, `V`, then head by head
    /// key, agents, action).
    pub fn new<R: Rng>(shape: &QplexShape, rng: &mut R, device: &Device) -> Self {
        let QplexShape {
            n_agents: n,
            n_actions: a,
            state_dim: s,
            hypernet_embed: hyp,
            adv_hypernet_embed: adv,
            heads,
        } = *shape;
        let hyper_w = Mlp2::new(s, hyp, n, rng, device);
        let v = Mlp2::new(s, hyp, n, rng, device);
        let heads = (0..heads)
            .map(|_| QplexHead {
                key: Mlp2::new(s, adv, 1, rng, device),
                agents: Mlp2::new(s, adv, n, rng, device),
                action: Mlp2::new(s + n * a, adv, n, rng, device),
            })
            .collect();
        Self {
            hyper_w,
            v,
            heads,
            n_agents: n,
            n_actions: a,
        }
    }

    /// The attention weights `λ(s, u)`.
    ///
    /// # Shapes
    /// - `states`: `[R, S]`, `actions_onehot`: `[R, n·A]` → `[R, n]`
    pub fn lambda(&self, states: Tensor<2>, actions_onehot: Tensor<2>) -> Tensor<2> {
        let data = Tensor::cat(vec![states.clone(), actions_onehot], 1); // [R, S + n·A]
        let mut total: Option<Tensor<2>> = None;
        for head in &self.heads {
            let key = head.key.forward(states.clone()).abs().add_scalar(1e-10); // [R, 1]
            let agents = sigmoid(head.agents.forward(states.clone())); // [R, n]
            let action = sigmoid(head.action.forward(data.clone())); // [R, n]
            let w = key * agents * action; // [R, n]
            total = Some(match total {
                Some(t) => t + w,
                None => w,
            });
        }
        total.expect("QPLEX has at least one head (checked by the config)")
    }

    /// # Shapes
    /// - `agent_qs`: `[R, n]`, `states`: `[R, S]`, `dueling`: `[R, n]` and `[R, n·A]` → `[R]`
    pub fn forward(&self, agent_qs: Tensor<2>, states: Tensor<2>, dueling: Dueling) -> Tensor<1> {
        let [rows, _] = agent_qs.dims();
        let w = self.hyper_w.forward(states.clone()).abs().add_scalar(1e-10); // [R, n]
        let v = self.v.forward(states.clone()); // [R, n]
        let q = w.clone() * agent_qs + v.clone(); // [R, n]
        let max_q = w * dueling.max_q + v; // [R, n]
        let adv = (q.clone() - max_q).detach(); // [R, n], ≤ 0
        let lambda = self.lambda(states, dueling.actions_onehot); // [R, n]
        let v_tot = q.sum_dim(1); // [R, 1]
        let adv_tot = (adv * lambda.sub_scalar(1.0)).sum_dim(1); // [R, 1]
        (v_tot + adv_tot).reshape([rows])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::rng_state::rng_for;
    use crate::host_values::HostValues;
    use burn::tensor::{Distribution, TensorData};

    const SHAPE: QplexShape = QplexShape {
        n_agents: 3,
        n_actions: 4,
        state_dim: 5,
        hypernet_embed: 16,
        adv_hypernet_embed: 8,
        heads: 4,
    };

    /// Random Q-values `[R, n, A]`, the greedy and a random joint action.
    fn sample(rows: usize, seed: u64) -> (Vec<f32>, Vec<usize>, Vec<usize>) {
        let mut rng = rng_for(seed, 1);
        let (n, a) = (SHAPE.n_agents, SHAPE.n_actions);
        let q: Vec<f32> = (0..rows * n * a)
            .map(|_| rng.random_range(-3.0..3.0))
            .collect();
        let greedy = q
            .chunks(a)
            .map(|row| (0..a).max_by(|&i, &j| row[i].total_cmp(&row[j])).unwrap())
            .collect();
        let random = (0..rows * n).map(|_| rng.random_range(0..a)).collect();
        (q, greedy, random)
    }

    fn mix(m: &QplexMixer, q: &[f32], actions: &[usize], states: &Tensor<2>) -> Vec<f32> {
        let (n, a) = (SHAPE.n_agents, SHAPE.n_actions);
        let rows = q.len() / (n * a);
        let dev = Device::flex();
        let chosen: Vec<f32> = actions
            .iter()
            .enumerate()
            .map(|(k, &u)| q[k * a + u])
            .collect();
        let max_q: Vec<f32> = q
            .chunks(a)
            .map(|r| r.iter().copied().fold(f32::MIN, f32::max))
            .collect();
        let mut onehot = vec![0.0f32; rows * n * a];
        for (k, &u) in actions.iter().enumerate() {
            onehot[k * a + u] = 1.0;
        }
        let t = |v: Vec<f32>, w: usize| Tensor::<2>::from_data(TensorData::new(v, [rows, w]), &dev);
        m.forward(
            t(chosen, n),
            states.clone(),
            Dueling {
                max_q: t(max_q, n),
                actions_onehot: t(onehot, n * a),
            },
        )
        .host_values()
    }

    #[test]
    fn the_greedy_joint_action_maximises_q_tot() {
        let dev = Device::flex();
        let m = QplexMixer::new(&SHAPE, &mut rng_for(21, 0), &dev);
        let rows = 64;
        let states = Tensor::<2>::random([rows, 5], Distribution::Uniform(-2.0, 2.0), &dev);
        let (q, greedy, random) = sample(rows, 3);
        let best = mix(&m, &q, &greedy, &states);
        let other = mix(&m, &q, &random, &states);
        let mut strictly = 0;
        for (b, o) in best.iter().zip(&other) {
            assert!(b >= o, "greedy Q_tot {b} below another joint action's {o}");
            strictly += usize::from(b > o);
        }
        assert!(strictly > rows / 2, "only {strictly} of {rows} rows differ");
    }

    #[test]
    fn at_the_greedy_action_q_tot_is_the_transformed_sum() {
        // A' = 0 there, so Q_tot = Σ (w_i Q_i + v_i) whatever λ is.
        let dev = Device::flex();
        let m = QplexMixer::new(&SHAPE, &mut rng_for(22, 0), &dev);
        let rows = 16;
        let states = Tensor::<2>::random([rows, 5], Distribution::Uniform(-2.0, 2.0), &dev);
        let (q, greedy, _) = sample(rows, 4);
        let got = mix(&m, &q, &greedy, &states);
        let w = m.hyper_w.forward(states.clone()).abs().add_scalar(1e-10);
        let v = m.v.forward(states);
        let w = w.host_values();
        let v = v.host_values();
        let (n, a) = (SHAPE.n_agents, SHAPE.n_actions);
        for r in 0..rows {
            let want: f32 = (0..n)
                .map(|i| {
                    let k = r * n + i;
                    w[k] * q[k * a + greedy[k]] + v[k]
                })
                .sum();
            assert!(
                (got[r] - want).abs() < 1e-4,
                "row {r}: {} vs {want}",
                got[r]
            );
        }
    }

    #[test]
    fn the_advantage_term_trains_only_lambda() {
        // ∂Q_tot/∂Q_i = w_i (the advantage is stop-gradient); the heads get gradient only
        // through a non-greedy action.
        let dev = Device::flex().autodiff();
        let m = QplexMixer::new(&SHAPE, &mut rng_for(23, 0), &dev);
        let rows = 8;
        let (n, a) = (SHAPE.n_agents, SHAPE.n_actions);
        let states = Tensor::<2>::random([rows, 5], Distribution::Uniform(-2.0, 2.0), &dev);
        let (q, greedy, _) = sample(rows, 5);
        let chosen: Vec<f32> = greedy
            .iter()
            .enumerate()
            .map(|(k, &u)| q[k * a + u])
            .collect();
        let mut onehot = vec![0.0f32; rows * n * a];
        for (k, &u) in greedy.iter().enumerate() {
            onehot[k * a + u] = 1.0;
        }
        let t = |v: Vec<f32>, w: usize| Tensor::<2>::from_data(TensorData::new(v, [rows, w]), &dev);
        let qs = t(chosen.clone(), n).require_grad();
        let out = m.forward(
            qs.clone(),
            states.clone(),
            Dueling {
                max_q: t(chosen, n),
                actions_onehot: t(onehot, n * a),
            },
        );
        let grads = out.sum().backward();
        let dq = qs.grad(&grads).unwrap().host_values();
        let w = m
            .hyper_w
            .forward(states)
            .abs()
            .add_scalar(1e-10)
            .host_values();
        for (g, w) in dq.iter().zip(&w) {
            assert!((g - w).abs() < 1e-5, "∂Q_tot/∂Q_i = {g}, w_i = {w}");
        }
        let head_grad = m.heads[0].action.l1.weight.grad(&grads);
        let zero = head_grad.is_none_or(|g| g.host_values().iter().all(|&x| x == 0.0));
        assert!(zero, "λ got gradient at the greedy action (A' = 0)");
    }
}
