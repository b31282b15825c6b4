//! The learner's fast path through the agent's input side — everything before the recurrence:
//! APS's intention encoder, `fc1` of `[x, l]`, its ReLU and the GRU's input gates — on plain
//! buffers, with a hand-written backward (checked against autodiff).
//!
//! ```text
//! x [R, d_in] ─┬──────────────────────────── x W_x ─┐
//!              └ obs = x[:, ..d_o] ─ W_ξ ─ ō ─ ReLU ─ r ─ W_φ ─ l ─ l W_l ─┴─ + b₁ = y
//! a = ReLU(y) [R, H];  gi = a W_ih + b_ih [R, 3H]  (the recurrence's input)
//! ```
//!
//! Burn's autodiff did this backward on one thread; here the rows are cut into two
//! fixed pieces whose products run on their own threads where `threads` allows, and the
//! weight gradients (sums over rows) are added in piece order, so the result is the same bits
//! for any thread count.

use burn::nn::Linear;
use burn::optim::GradientsParams;
use burn::tensor::activation::relu;
use burn::tensor::module::linear;
use burn::tensor::{Tensor, TensorData};

use super::RnnAgent;
use crate::host_values::HostValues;
use crate::row_pieces::{on_pieces, row_pieces};

/// Pieces start on multiples of this (gemm's 16-row f32 tiles), as the GRU's row split does.
const ROW_BLOCK: usize = 16;

/// A plain copy of a parameter's value.
fn plain<const D: usize>(t: Tensor<D>) -> Tensor<D> {
    t.detach().without_autodiff()
}

/// `(W, b)` of a linear layer, plain: `[d_in, d_out]`, `[d_out]`.
fn weights(l: &Linear) -> (Tensor<2>, Option<Tensor<1>>) {
    (
        plain(l.weight.val()),
        l.bias.as_ref().map(|b| plain(b.val())),
    )
}

/// The intention encoder's part of the forward pass.
#[derive(Debug)]
struct EncoderPass {
    /// `W_φ` `[d_e, d_e]`.
    w_phi: Tensor<2>,
    /// `fc1`'s rows for `l`: `[d_e, H]`.
    w_l: Tensor<2>,
    /// ō `[R, d_e]` (before the ReLU), r = ReLU(ō) and l `[R, d_e]`.
    obs_embedding: Tensor<2>,
    hidden: Tensor<2>,
    intention: Tensor<2>,
}

/// The input side's forward pass, kept for [`backward`](Self::backward).
#[derive(Debug)]
pub struct InputSide {
    /// The agent's inputs `[R, d_in]`.
    x: Tensor<2>,
    /// `W_ih` `[H, 3H]`.
    w_ih: Tensor<2>,
    /// a = ReLU(y) `[R, H]`.
    activation: Tensor<2>,
    obs_dim: usize,
    encoder: Option<EncoderPass>,
}

/// The gradients of the input side's parameters, plain.
#[derive(Debug)]
pub struct InputGrads {
    /// `fc1`: `[d_in (+ d_e), H]`, `[H]`.
    fc1: (Tensor<2>, Tensor<1>),
    /// `W_ih`, `b_ih`: `[H, 3H]`, `[3H]`.
    ih: (Tensor<2>, Tensor<1>),
    /// `f_ξ` and `f_φ`, with APS.
    encoder: Option<[(Tensor<2>, Tensor<1>); 2]>,
}

/// The gradients one row piece contributes (sums over its rows).
struct PieceGrads {
    w_x: Tensor<2>,
    b1: Tensor<2>,
    w_ih: Tensor<2>,
    b_ih: Tensor<2>,
    /// `W_l`, `W_ξ`, `b_ξ`, `W_φ`, `b_φ`.
    encoder: Option<[Tensor<2>; 5]>,
}

impl PieceGrads {
    fn add(self, o: PieceGrads) -> PieceGrads {
        PieceGrads {
            w_x: self.w_x + o.w_x,
            b1: self.b1 + o.b1,
            w_ih: self.w_ih + o.w_ih,
            b_ih: self.b_ih + o.b_ih,
            encoder: self
                .encoder
                .zip(o.encoder)
                .map(|(a, b)| a.into_iter().zip(b).map(|(a, b)| a + b).collect::<Vec<_>>())
                .map(|v| v.try_into().expect("five encoder gradients")),
        }
    }
}

/// `dL/dō` and `dL/dl` of the APS aux losses for the first rows (`[R', d_e]` flattened, R' ≤ R;
/// the rows after them get none).
#[derive(Debug, Clone, Copy)]
pub struct AuxInputGrads<'a> {
    /// `dL/dō`, `[R', d_e]`.
    pub d_obs_embedding: &'a [f32],
    /// `dL/dl`, `[R', d_e]`.
    pub d_intention: &'a [f32],
}

/// `v` where `mask_source > 0`, else 0 (ReLU's backward at its output `mask_source`). On the
/// host: flex's `lower_equal_elem` + `mask_fill` cost ≈ 4 % of a QMIX update.
fn relu_backward(v: Tensor<2>, mask_source: Tensor<2>) -> Tensor<2> {
    let (dims, device) = (v.dims(), v.device());
    let mut v = v.host_values();
    let source = mask_source.into_data();
    let source = source.as_slice::<f32>().expect("f32 tensor");
    for (x, s) in v.iter_mut().zip(source) {
        // A select, not a branch: the signs are random, a branch would mispredict half the time.
        *x = if *s > 0.0 { *x } else { 0.0 };
    }
    Tensor::from_data(TensorData::new(v, dims), &device)
}

impl InputSide {
    /// The forward pass of `agent`'s input side on `x` `[R, d_in]` (plain device): the GRU's
    /// input gates `[R, 3H]`. The same values as `agent.rnn.ih(relu(agent.fc1_of_input(x)))`.
    pub fn forward(agent: &RnnAgent, x: Tensor<2>) -> (Self, Tensor<2>) {
        let d_in = x.dims()[1];
        let (w1, b1) = weights(&agent.fc1); // [d_in (+ d_e), H], [H]
        let (w_ih, b_ih) = weights(&agent.rnn.ih); // [H, 3H], [3H]
        let w_x = w1.clone().narrow(0, 0, d_in); // [d_in, H]
        let mut y = linear(x.clone(), w_x, b1); // [R, H]
        let encoder = agent.intention.as_ref().map(|enc| {
            let (w_xi, b_xi) = weights(&enc.input_encoder); // [d_o, d_e]
            let (w_phi, b_phi) = weights(&enc.intention); // [d_e, d_e]
            let d_e = w_phi.dims()[1];
            let w_l = w1.clone().narrow(0, d_in, d_e); // [d_e, H]
            let obs = x.clone().narrow(1, 0, agent.obs_dim); // [R, d_o]
            let obs_embedding = linear(obs, w_xi, b_xi); // [R, d_e]
            let hidden = relu(obs_embedding.clone()); // [R, d_e]
            let intention = linear(hidden.clone(), w_phi.clone(), b_phi); // [R, d_e]
            y = y.clone() + intention.clone().matmul(w_l.clone()); // [R, H]
            EncoderPass {
                w_phi,
                w_l,
                obs_embedding,
                hidden,
                intention,
            }
        });
        let activation = relu(y); // [R, H]
        let gi = linear(activation.clone(), w_ih.clone(), b_ih); // [R, 3H]
        let side = Self {
            x,
            w_ih,
            activation,
            obs_dim: agent.obs_dim,
            encoder,
        };
        (side, gi)
    }

    /// `(ō, l)` `[R, d_e]` each, with APS.
    pub fn intention(&self) -> Option<(Tensor<2>, Tensor<2>)> {
        self.encoder
            .as_ref()
            .map(|e| (e.obs_embedding.clone(), e.intention.clone()))
    }

    /// The gradients of the input side's parameters from `dL/dgi` (`[R, 3H]` flattened) and,
    /// with APS, the aux losses' gradients at ō and l; the row pieces on up to `threads`
    /// threads.
    pub fn backward(
        self,
        d_gates: Vec<f32>,
        aux: Option<AuxInputGrads<'_>>,
        threads: usize,
    ) -> InputGrads {
        let [rows, hidden] = self.activation.dims();
        let device = self.activation.device();
        let d_gates = Tensor::<2>::from_data(TensorData::new(d_gates, [rows, 3 * hidden]), &device);
        let d_e = self.encoder.as_ref().map_or(0, |e| e.w_phi.dims()[1]);
        // The aux gradients padded with zero rows to R rows: `[R, d_e]` each.
        let aux = aux.filter(|_| self.encoder.is_some()).map(|g| {
            let pad = |v: &[f32]| {
                let mut full = v.to_vec();
                full.resize(rows * d_e, 0.0);
                Tensor::<2>::from_data(TensorData::new(full, [rows, d_e]), &device)
            };
            (pad(g.d_obs_embedding), pad(g.d_intention))
        });
        let parts = row_pieces(rows, ROW_BLOCK);
        let grads = on_pieces(&parts, threads, |r| {
            self.piece_grads(&d_gates, aux.as_ref(), r)
        });
        let total = grads
            .into_iter()
            .reduce(PieceGrads::add)
            .expect("at least one row piece");
        let vector = |t: Tensor<2>| t.squeeze_dim::<1>(0);
        let (w_fc1, encoder) = match total.encoder {
            Some([w_l, w_xi, b_xi, w_phi, b_phi]) => (
                Tensor::cat(vec![total.w_x, w_l], 0), // [d_in + d_e, H]
                Some([(w_xi, vector(b_xi)), (w_phi, vector(b_phi))]),
            ),
            None => (total.w_x, None),
        };
        InputGrads {
            fc1: (w_fc1, vector(total.b1)),
            ih: (total.w_ih, vector(total.b_ih)),
            encoder,
        }
    }

    /// The sums over the rows `r` of every input-side gradient.
    ///
    /// # Shapes
    /// - `d_gates`: `[R, 3H]`; `aux`: (`[R, d_e]`, `[R, d_e]`)
    fn piece_grads(
        &self,
        d_gates: &Tensor<2>,
        aux: Option<&(Tensor<2>, Tensor<2>)>,
        r: std::ops::Range<usize>,
    ) -> PieceGrads {
        let rows = |t: &Tensor<2>| t.clone().narrow(0, r.start, r.len());
        let dgi = rows(d_gates); // [r, 3H]
        let a = rows(&self.activation); // [r, H]
        let d_a = dgi.clone().matmul(self.w_ih.clone().transpose()); // [r, H]
        let d_y = relu_backward(d_a, a.clone()); // [r, H]
        let x = rows(&self.x); // [r, d_in]
        let encoder = self.encoder.as_ref().map(|e| {
            let l = rows(&e.intention); // [r, d_e]
            let w_l = l.transpose().matmul(d_y.clone()); // [d_e, H]
            let mut d_l = d_y.clone().matmul(e.w_l.clone().transpose()); // [r, d_e]
            if let Some((_, g_l)) = aux {
                d_l = d_l + rows(g_l);
            }
            let hidden = rows(&e.hidden); // [r, d_e]
            let w_phi = hidden.clone().transpose().matmul(d_l.clone()); // [d_e, d_e]
            let b_phi = d_l.clone().sum_dim(0); // [1, d_e]
            let d_hidden = d_l.matmul(e.w_phi.clone().transpose()); // [r, d_e]
            let mut d_obs_embedding = relu_backward(d_hidden, hidden); // [r, d_e]
            if let Some((g_o, _)) = aux {
                d_obs_embedding = d_obs_embedding + rows(g_o);
            }
            let obs = x.clone().narrow(1, 0, self.obs_dim); // [r, d_o]
            let w_xi = obs.transpose().matmul(d_obs_embedding.clone()); // [d_o, d_e]
            let b_xi = d_obs_embedding.sum_dim(0); // [1, d_e]
            [w_l, w_xi, b_xi, w_phi, b_phi]
        });
        PieceGrads {
            w_x: x.transpose().matmul(d_y.clone()),  // [d_in, H]
            b1: d_y.sum_dim(0),                      // [1, H]
            w_ih: a.transpose().matmul(dgi.clone()), // [H, 3H]
            b_ih: dgi.sum_dim(0),                    // [1, 3H]
            encoder,
        }
    }
}

impl InputGrads {
    /// Adds these gradients to `grads` under `agent`'s parameter ids (`agent`: the module whose
    /// values [`InputSide::forward`] read).
    pub fn register(self, agent: &RnnAgent, grads: &mut GradientsParams) {
        fn put(l: &Linear, (w, b): (Tensor<2>, Tensor<1>), grads: &mut GradientsParams) {
            grads.register(l.weight.id, w);
            if let Some(bias) = &l.bias {
                grads.register(bias.id, b);
            }
        }
        put(&agent.fc1, self.fc1, grads);
        put(&agent.rnn.ih, self.ih, grads);
        if let (Some(enc), Some([xi, phi])) = (&agent.intention, self.encoder) {
            put(&enc.input_encoder, xi, grads);
            put(&enc.intention, phi, grads);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::rng_state::rng_for;
    use burn::module::Module;
    use burn::tensor::{Device, Distribution};
    use rand::Rng;

    use crate::test_support::max_abs_diff;

    /// How many parameters the input side's gradients cover.
    fn parameter_count(agent: &RnnAgent) -> usize {
        let mut n = agent.fc1.num_params() + agent.rnn.ih.num_params();
        if let Some(enc) = &agent.intention {
            n += enc.num_params();
        }
        n
    }

    /// An agent (with or without the intention encoder) on the autodiff device.
    fn agent(aps: bool, seed: u64) -> RnnAgent {
        let (d_in, d_o, d_e, h, a) = (14, 9, 6, 8, 5);
        let device = Device::flex().autodiff();
        let mut rng = rng_for(seed, 0);
        if aps {
            RnnAgent::with_intention(d_in, d_o, d_e, h, a, &mut rng, &device)
        } else {
            RnnAgent::new(d_in, h, a, &mut rng, &device)
        }
    }

    /// Every input-side parameter's gradient, autodiff against hand-written, on `rows` rows
    /// with a random `dL/dgi` and (APS) random aux gradients on the first rows.
    fn check(aps: bool, rows: usize, threads: usize) {
        let agent = agent(aps, 3);
        let ad = Device::flex().autodiff();
        let plain_dev = Device::flex();
        let mut rng = rng_for(9, 1);
        let mut values = |n: usize| {
            (0..n)
                .map(|_| rng.random_range(-1.0f32..1.0))
                .collect::<Vec<_>>()
        };
        let x = values(rows * 14);
        let d_gates = values(rows * 3 * agent.hidden_dim);
        let aux_rows = rows - rows / 5;
        let (g_o, g_l) = (values(aux_rows * 6), values(aux_rows * 6));

        // Autodiff: Σ gi ⊙ dgi + Σ ō ⊙ g_ō + Σ l ⊙ g_l over the same rows.
        let x_ad = Tensor::<2>::from_data(TensorData::new(x.clone(), [rows, 14]), &ad);
        let (y, intention) = agent.fc1_of_input(x_ad);
        let gi = agent.rnn.ih.forward(relu(y));
        let mat =
            |v: &[f32], d: [usize; 2]| Tensor::<2>::from_data(TensorData::new(v.to_vec(), d), &ad);
        let mut loss = (gi.clone() * mat(&d_gates, [rows, 3 * agent.hidden_dim])).sum();
        if let Some((o, l)) = intention {
            loss = loss
                + (o.narrow(0, 0, aux_rows) * mat(&g_o, [aux_rows, 6])).sum()
                + (l.narrow(0, 0, aux_rows) * mat(&g_l, [aux_rows, 6])).sum();
        }
        let expected = GradientsParams::from_grads(loss.backward(), &agent);

        let x_plain = Tensor::<2>::from_data(TensorData::new(x, [rows, 14]), &plain_dev);
        let (side, gi_plain) = InputSide::forward(&agent, x_plain);
        assert_eq!(
            gi_plain.host_values(),
            plain(gi).host_values(),
            "forward values"
        );
        let aux = AuxInputGrads {
            d_obs_embedding: &g_o,
            d_intention: &g_l,
        };
        let mut got = GradientsParams::new();
        side.backward(d_gates, aps.then_some(aux), threads)
            .register(&agent, &mut got);

        let mut linears = vec![&agent.fc1, &agent.rnn.ih];
        if let Some(enc) = &agent.intention {
            linears.extend([&enc.input_encoder, &enc.intention]);
        }
        let mut covered = 0;
        for l in linears {
            let w = |g: &GradientsParams| {
                g.get::<2>(l.weight.id)
                    .expect("weight gradient")
                    .host_values()
            };
            let b = |g: &GradientsParams| {
                g.get::<1>(l.bias.as_ref().unwrap().id)
                    .expect("bias gradient")
                    .host_values()
            };
            let (we, wg) = (w(&expected), w(&got));
            assert!(
                max_abs_diff(&we, &wg) < 1e-5,
                "weight {:?}",
                l.weight.dims()
            );
            assert!(
                max_abs_diff(&b(&expected), &b(&got)) < 1e-5,
                "bias {:?}",
                l.weight.dims()
            );
            assert!(
                we.iter().any(|v| *v != 0.0),
                "a gradient that checks something"
            );
            covered += we.len() + b(&got).len();
        }
        assert_eq!(covered, parameter_count(&agent));
    }

    #[test]
    fn qmix_input_side_gradients_equal_autodiff() {
        check(false, 80, 1);
        check(false, 80, 2);
    }

    #[test]
    fn aps_input_side_gradients_equal_autodiff() {
        check(true, 80, 1);
        check(true, 83, 2);
        check(true, 7, 2); // one piece
    }

    #[test]
    fn the_thread_count_does_not_change_a_bit() {
        for aps in [false, true] {
            let agent = agent(aps, 5);
            let dev = Device::flex();
            let x = Tensor::<2>::random([96, 14], Distribution::Uniform(-1.0, 1.0), &dev);
            let d_gates = (Tensor::<2>::random([96, 24], Distribution::Uniform(-1.0, 1.0), &dev))
                .host_values();
            let g = vec![0.25f32; 90 * 6];
            let aux = AuxInputGrads {
                d_obs_embedding: &g,
                d_intention: &g,
            };
            let grads = |threads| {
                let (side, _) = InputSide::forward(&agent, x.clone());
                let mut out = GradientsParams::new();
                side.backward(d_gates.clone(), aps.then_some(aux), threads)
                    .register(&agent, &mut out);
                let mut linears = vec![&agent.fc1, &agent.rnn.ih];
                if let Some(enc) = &agent.intention {
                    linears.extend([&enc.input_encoder, &enc.intention]);
                }
                linears
                    .into_iter()
                    .flat_map(|l| {
                        let w = out.get::<2>(l.weight.id).unwrap().host_values();
                        let b = out
                            .get::<1>(l.bias.as_ref().unwrap().id)
                            .unwrap()
                            .host_values();
                        w.into_iter().chain(b)
                    })
                    .collect::<Vec<f32>>()
            };
            assert_eq!(grads(1), grads(2));
        }
    }
}
