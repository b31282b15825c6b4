//! The agent network of the APS execution path, evaluated from a weights file in place.
//!
//! Per agent `i` and step `t` (parameters shared across agents):
//!
//! ```text
//! l  = f_φ(ReLU(f_ξ(o)))                    (intention encoder, when present)
//! x  = [o, onehot(a_prev), onehot(i), l]    (parts chosen by the header's flags)
//! y  = ReLU(fc1(x))
//! h' = GRUCell(y, h)                        (PyTorch semantics)
//! Q  = fc2(h');  action = argmax over available actions
//! ```
//!
//! `x` is never materialised: `fc1` runs as a dot product over `o`, a column gather for each
//! one-hot and a dot product over `l`.

use crate::error::{ActError, LoadError};
use crate::format::{self, ModelSpec, TensorId};
use crate::kernels::{self, F32Le, GruParams, MatrixLe};
use crate::state::AgentState;

/// A greedy decision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    /// The chosen action: the available one with the largest Q-value (lowest index on ties).
    pub action: usize,
    /// Its Q-value.
    pub q_value: f32,
}

/// A loaded policy borrowing its weights file (`'a`: flash or a buffer); copies no weights.
#[derive(Debug, Clone, Copy)]
pub struct Policy<'a> {
    spec: ModelSpec,
    obs_dim: usize,
    n_actions: usize,
    n_agents: usize,
    d_h: usize,
    d_e: usize,
    encoder: Option<(Linear<'a>, Linear<'a>)>,
    fc1: Linear<'a>,
    gru: GruParams<'a>,
    fc2: Linear<'a>,
}

#[derive(Debug, Clone, Copy)]
struct Linear<'a> {
    w: MatrixLe<'a>,
    b: F32Le<'a>,
}

impl<'a> Policy<'a> {
    /// Validates a weights file (see [`LoadError`] for the checks) and borrows its tensors.
    ///
    /// # Errors
    /// The first failed check; nothing is used before every check passed.
    pub fn from_bytes(bytes: &'a [u8]) -> Result<Self, LoadError> {
        let parsed = format::parse(bytes)?;
        let spec = parsed.spec;
        let dim = |v: u32| v as usize; // <= MAX_DIM, checked by `parse`
        let (obs_dim, n_actions, n_agents, d_h, d_e) = (
            dim(spec.obs_dim),
            dim(spec.n_actions),
            dim(spec.n_agents),
            dim(spec.d_h),
            dim(spec.d_e),
        );
        let d_x = usize::try_from(spec.input_dim()).map_err(|_| LoadError::MalformedHeader)?;
        // `parse` checked every shape, so these views always build; map a failure to an error
        // anyway rather than trusting that.
        let bytes_of = |id: TensorId| parsed.tensors.get(id as usize).copied().unwrap_or(&[]);
        let linear = |w: TensorId, b: TensorId, rows: usize, cols: usize| {
            Some(Linear {
                w: MatrixLe::new(bytes_of(w), rows, cols)?,
                b: F32Le::new(bytes_of(b)).filter(|b| b.len() == rows)?,
            })
        };
        let internal = LoadError::MalformedHeader;
        let encoder = if spec.features.intention_encoder {
            Some((
                linear(
                    TensorId::InputEncoderWeight,
                    TensorId::InputEncoderBias,
                    d_e,
                    obs_dim,
                )
                .ok_or(internal)?,
                linear(TensorId::IntentionWeight, TensorId::IntentionBias, d_e, d_e)
                    .ok_or(internal)?,
            ))
        } else {
            None
        };
        let fc1 = linear(TensorId::Fc1Weight, TensorId::Fc1Bias, d_h, d_x).ok_or(internal)?;
        let ih =
            linear(TensorId::GruWeightIh, TensorId::GruBiasIh, 3 * d_h, d_h).ok_or(internal)?;
        let hh =
            linear(TensorId::GruWeightHh, TensorId::GruBiasHh, 3 * d_h, d_h).ok_or(internal)?;
        let fc2 = linear(TensorId::Fc2Weight, TensorId::Fc2Bias, n_actions, d_h).ok_or(internal)?;
        Ok(Policy {
            spec,
            obs_dim,
            n_actions,
            n_agents,
            d_h,
            d_e,
            encoder,
            fc1,
            gru: GruParams {
                w_ih: ih.w,
                b_ih: ih.b,
                w_hh: hh.w,
                b_hh: hh.b,
            },
            fc2,
        })
    }

    /// Dimensions and input features from the header.
    pub fn spec(&self) -> &ModelSpec {
        &self.spec
    }

    /// Multiply-accumulates per agent decision ([`ModelSpec::macs_per_decision`]).
    pub fn macs_per_decision(&self) -> u64 {
        self.spec.macs_per_decision()
    }

    /// Bytes of the tensor section (parameters × 4 for f32).
    pub fn weight_bytes(&self) -> u64 {
        self.spec.parameter_count().saturating_mul(4)
    }

    /// One greedy decision for agent `agent_id`; advances `state` to `h'`.
    ///
    /// `obs` has `d_o` finite entries, `avail` one entry per action (at least one `true`),
    /// `last_action` is the previous action or `None` at the first step (then its one-hot is
    /// all zeros, as in pymarl). `last_action` is checked even when the model does not use it.
    ///
    /// # Errors
    /// [`ActError`] for a wrong length, an out-of-range id or action, an empty mask or a state
    /// made for another model; the state is unchanged then (except after
    /// [`ActError::NonFiniteQ`], which is found once `h'` is computed).
    pub fn act<const H: usize>(
        &self,
        state: &mut AgentState<H>,
        agent_id: usize,
        obs: &[f32],
        avail: &[bool],
        last_action: Option<usize>,
    ) -> Result<Decision, ActError> {
        self.decide(state, agent_id, obs, avail, last_action, None)
    }

    /// [`act`](Self::act), also writing every action's Q-value (available or not) to
    /// `q_values[..n_actions]`.
    ///
    /// # Errors
    /// As [`act`](Self::act), and [`ActError::QBufferTooShort`].
    pub fn act_with_q_values<const H: usize>(
        &self,
        state: &mut AgentState<H>,
        agent_id: usize,
        obs: &[f32],
        avail: &[bool],
        last_action: Option<usize>,
        q_values: &mut [f32],
    ) -> Result<Decision, ActError> {
        self.decide(state, agent_id, obs, avail, last_action, Some(q_values))
    }

    fn check<const H: usize>(
        &self,
        state: &AgentState<H>,
        agent_id: usize,
        obs: &[f32],
        avail: &[bool],
        last_action: Option<usize>,
    ) -> Result<(), ActError> {
        if obs.len() != self.obs_dim {
            return Err(ActError::ObservationLength {
                expected: self.obs_dim,
                actual: obs.len(),
            });
        }
        if let Some(index) = obs.iter().position(|v| !v.is_finite()) {
            return Err(ActError::NonFiniteObservation { index });
        }
        if avail.len() != self.n_actions {
            return Err(ActError::MaskLength {
                expected: self.n_actions,
                actual: avail.len(),
            });
        }
        if !avail.iter().any(|&a| a) {
            return Err(ActError::NoAvailableAction);
        }
        if agent_id >= self.n_agents {
            return Err(ActError::AgentIdOutOfRange {
                agent_id,
                n_agents: self.n_agents,
            });
        }
        if let Some(action) = last_action.filter(|&a| a >= self.n_actions) {
            return Err(ActError::LastActionOutOfRange {
                action,
                n_actions: self.n_actions,
            });
        }
        if state.width() != self.d_h {
            return Err(ActError::StateMismatch {
                expected: self.d_h,
                actual: state.width(),
            });
        }
        if self.encoder.is_some() && self.d_e > H {
            return Err(ActError::StateCapacity {
                dim: crate::error::Dim::Embed,
                needed: self.d_e,
                capacity: H,
            });
        }
        Ok(())
    }

    fn decide<const H: usize>(
        &self,
        state: &mut AgentState<H>,
        agent_id: usize,
        obs: &[f32],
        avail: &[bool],
        last_action: Option<usize>,
        q_values: Option<&mut [f32]>,
    ) -> Result<Decision, ActError> {
        self.check(state, agent_id, obs, avail, last_action)?;
        if let Some(q) = &q_values {
            if q.len() < self.n_actions {
                return Err(ActError::QBufferTooShort {
                    needed: self.n_actions,
                    actual: q.len(),
                });
            }
        }
        let features = self.spec.features;

        // Intention encoder: l = f_φ(ReLU(f_ξ(o))).
        let mut embed = [0.0f32; H]; // [d_e]
        let mut intention = [0.0f32; H]; // [d_e]
        let intention = match &self.encoder {
            Some((f_xi, f_phi)) => {
                let embed = embed.get_mut(..self.d_e).unwrap_or(&mut []);
                kernels::linear(f_xi.w, f_xi.b, obs, embed);
                kernels::relu_in_place(embed);
                let l = intention.get_mut(..self.d_e).unwrap_or(&mut []);
                kernels::linear(f_phi.w, f_phi.b, embed, l);
                &*l
            }
            None => &[][..],
        };

        // y = ReLU(fc1([o, onehot(a_prev), onehot(i), l])) without building x.
        let action_col = self.obs_dim;
        let agent_col = action_col
            + if features.last_action {
                self.n_actions
            } else {
                0
            };
        let intention_col = agent_col + if features.agent_id { self.n_agents } else { 0 };
        let mut y = [0.0f32; H]; // [d_h]
        let y = y.get_mut(..self.d_h).unwrap_or(&mut []);
        let d_x = self.fc1.w.cols();
        let segment = |r: usize, start: usize, end: usize| self.fc1.w.row(r).slice(start, end);
        // Adds the one-hot columns and the bias to row r's sums, in a fixed order.
        let finish = |r: usize, obs_sum: f32, intention_sum: Option<f32>| -> f32 {
            let row = self.fc1.w.row(r);
            let mut acc = obs_sum;
            if features.last_action {
                if let Some(a) = last_action {
                    acc += row.get(action_col + a).unwrap_or(0.0);
                }
            }
            if features.agent_id {
                acc += row.get(agent_col + agent_id).unwrap_or(0.0);
            }
            if let Some(s) = intention_sum {
                acc += s;
            }
            kernels::relu(acc + self.fc1.b.get(r).unwrap_or(0.0))
        };
        let has_intention = !intention.is_empty();
        let mut blocks = y.chunks_exact_mut(4);
        let mut r = 0;
        for block in &mut blocks {
            let rows = [r, r + 1, r + 2, r + 3];
            let obs_sums = kernels::dot4(rows.map(|r| segment(r, 0, self.obs_dim)), obs);
            let intention_sums = if has_intention {
                kernels::dot4(rows.map(|r| segment(r, intention_col, d_x)), intention).map(Some)
            } else {
                [None; 4]
            };
            let sums = obs_sums.into_iter().zip(intention_sums);
            for (k, (y_k, (o, l))) in block.iter_mut().zip(sums).enumerate() {
                *y_k = finish(r + k, o, l);
            }
            r += 4;
        }
        for (k, y_k) in blocks.into_remainder().iter_mut().enumerate() {
            let row = r + k;
            let l =
                has_intention.then(|| kernels::dot(segment(row, intention_col, d_x), intention));
            *y_k = finish(row, kernels::dot(segment(row, 0, self.obs_dim), obs), l);
        }

        // h' = GRUCell(y, h).
        let mut h_new = [0.0f32; H]; // [d_h]
        let h_new = h_new.get_mut(..self.d_h).unwrap_or(&mut []);
        kernels::gru_cell(&self.gru, y, state.hidden(), h_new);
        for (h, &v) in state.hidden_mut().iter_mut().zip(h_new.iter()) {
            *h = v;
        }

        // Q = fc2(h'), greedy over the available actions.
        let h = state.hidden();
        let q = (0..self.n_actions)
            .zip(self.fc2.b.iter())
            .map(|(a, b)| kernels::dot(self.fc2.w.row(a), h) + b);
        let best = match q_values {
            Some(out) => {
                for (slot, v) in out.iter_mut().zip(q) {
                    *slot = v;
                }
                kernels::argmax_masked(out.iter().copied(), avail)
            }
            None => kernels::argmax_masked(q, avail),
        };
        best.map(|(action, q_value)| Decision { action, q_value })
            .ok_or(ActError::NonFiniteQ)
    }
}
