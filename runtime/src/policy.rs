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
//! one-hot and a dot product over `l`, at the columns of the [`Fc1Layout`] computed on load.
//!
//! The two numeric kinds are two networks with the same shape of API, a `step` to `h'` and a
//! `q_value` per action: [`F32Net`] and [`QNet`]. A [`Policy`] checks the arguments,
//! dispatches to the network of its kind and takes the masked argmax
//! ([`kernels::argmax_masked_generic`], one rule for both).

use crate::error::{ActError, LoadError};
use crate::fixed::{self, QLinear, QNet};
use crate::float::{F32Net, LinearLe};
use crate::format::{self, Fc1Layout, ModelSpec, NumericKind, TensorId};
use crate::kernels::{self, GruParams};
use crate::state::AgentState;

/// A greedy decision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    /// The chosen action: the available one with the largest Q-value (lowest index on ties).
    pub action: usize,
    /// Its Q-value.
    pub q_value: f32,
}

/// A greedy decision of the integer path ([`Policy::act_fixed`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DecisionFixed {
    /// The chosen action: the available one with the largest Q-value (lowest index on ties).
    pub action: usize,
    /// Its Q-value in Q.12 (`4096` = 1.0).
    pub q_value: i32,
}

/// Largest observation length of an int8 policy (its `fc1` has at most
/// [`fixed::MAX_INT8_COLS`] columns); sizes the Q3.12 buffer of the f32 entry points.
pub const MAX_INT8_OBS: usize = fixed::MAX_INT8_COLS;

/// Converts an observation entry to Q3.12 at the input boundary: `round(v · 4096)`, half away
/// from zero, saturated to `i16` (so to ±8); NaN gives 0.
pub fn observation_to_q12(v: f32) -> i16 {
    let scaled = libm::roundf(v * fixed::ACT_ONE as f32);
    // `as` saturates and maps NaN to 0.
    scaled as i16
}

/// A Q.12 value (a Q-value of the integer path) as f32, exact for `|q| < 2^24`.
pub fn q12_to_f32(q: i32) -> f32 {
    q as f32 / fixed::ACT_ONE as f32
}

/// A header dimension as `usize` (`parse` bounded it by [`format::MAX_DIM`]).
fn dim(v: u32) -> usize {
    v as usize
}

/// A loaded policy borrowing its weights file (`'a`: flash or a buffer); copies no weights.
#[derive(Debug, Clone, Copy)]
pub struct Policy<'a> {
    // Dimensions are read from `spec` (no copies: the FFI stores a `Policy` in 512 bytes).
    spec: ModelSpec,
    weight_bytes: u64,
    net: Net<'a>,
}

#[derive(Debug, Clone, Copy)]
enum Net<'a> {
    F32(F32Net<'a>),
    Int8(QNet<'a>),
}

/// Where the f32 entry points write Q-values.
enum QOut<'b> {
    None,
    F32(&'b mut [f32]),
}

impl<'a> Policy<'a> {
    /// Validates a weights file of either numeric kind (see [`LoadError`] for the checks) and
    /// borrows its tensors.
    ///
    /// # Errors
    /// The first failed check; nothing is used before every check passed.
    pub fn from_bytes(bytes: &'a [u8]) -> Result<Self, LoadError> {
        let parsed = format::parse(bytes)?;
        let spec = parsed.spec;
        let (obs_dim, n_actions, d_h, d_e) = (
            dim(spec.obs_dim),
            dim(spec.n_actions),
            dim(spec.d_h),
            dim(spec.d_e),
        );
        let d_x = usize::try_from(spec.input_dim()).map_err(|_| LoadError::MalformedHeader)?;
        let bytes_of = |id: TensorId| parsed.tensors.get(id as usize).copied().unwrap_or(&[]);
        let weight_bytes = spec
            .tensor_table()
            .iter()
            .map(|&(id, s)| spec.numeric_kind.tensor_bytes(id, s))
            .sum();
        // `parse` checked every shape, so these views always build; map a failure to an error
        // anyway rather than trusting that.
        let internal = LoadError::MalformedHeader;
        let encoder_ids = [
            (
                TensorId::InputEncoderWeight,
                TensorId::InputEncoderBias,
                d_e,
                obs_dim,
            ),
            (TensorId::IntentionWeight, TensorId::IntentionBias, d_e, d_e),
        ];
        let layers = [
            (TensorId::Fc1Weight, TensorId::Fc1Bias, d_h, d_x),
            (TensorId::GruWeightIh, TensorId::GruBiasIh, 3 * d_h, d_h),
            (TensorId::GruWeightHh, TensorId::GruBiasHh, 3 * d_h, d_h),
            (TensorId::Fc2Weight, TensorId::Fc2Bias, n_actions, d_h),
        ];
        let fc1_layout = Fc1Layout::new(&spec);
        let net = match spec.numeric_kind {
            NumericKind::Int8 => {
                let q = |(w, b, rows, cols): (TensorId, TensorId, usize, usize)| {
                    let elem = NumericKind::Int8.element_bytes(w);
                    QLinear::new(bytes_of(w), bytes_of(b), rows, cols, elem).ok_or(internal)
                };
                let encoder = if spec.features.intention_encoder {
                    Some((q(encoder_ids[0])?, q(encoder_ids[1])?))
                } else {
                    None
                };
                let [fc1, gru_ih, gru_hh, fc2] = layers;
                Net::Int8(QNet {
                    encoder,
                    fc1: q(fc1)?,
                    fc1_layout,
                    gru_ih: q(gru_ih)?,
                    gru_hh: q(gru_hh)?,
                    fc2: q(fc2)?,
                })
            }
            _ => {
                let linear = |(w, b, rows, cols): (TensorId, TensorId, usize, usize)| {
                    LinearLe::new(bytes_of(w), bytes_of(b), rows, cols).ok_or(internal)
                };
                let encoder = if spec.features.intention_encoder {
                    Some((linear(encoder_ids[0])?, linear(encoder_ids[1])?))
                } else {
                    None
                };
                let [fc1, ih, hh, fc2] = layers;
                let (ih, hh) = (linear(ih)?, linear(hh)?);
                Net::F32(F32Net {
                    encoder,
                    fc1: linear(fc1)?,
                    fc1_layout,
                    gru: GruParams {
                        w_ih: ih.w,
                        b_ih: ih.b,
                        w_hh: hh.w,
                        b_hh: hh.b,
                    },
                    fc2: linear(fc2)?,
                })
            }
        };
        Ok(Policy {
            spec,
            weight_bytes,
            net,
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

    /// Bytes of the tensor section (parameters × 4 for f32; see
    /// [`NumericKind::tensor_bytes`] for int8).
    pub fn weight_bytes(&self) -> u64 {
        self.weight_bytes
    }

    /// The numeric kind of the weights (which path `act` runs).
    pub fn numeric_kind(&self) -> NumericKind {
        self.spec.numeric_kind
    }

    /// One greedy decision for agent `agent_id`; advances `state` to `h'`. Runs either kind:
    /// for an int8 policy the observation is converted to Q3.12 at this boundary
    /// ([`observation_to_q12`]) and the Q-value back ([`q12_to_f32`]); the network itself runs
    /// in integers ([`act_fixed`](Self::act_fixed) skips both conversions).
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
        self.decide(state, agent_id, obs, avail, last_action, QOut::None)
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
        self.decide(
            state,
            agent_id,
            obs,
            avail,
            last_action,
            QOut::F32(q_values),
        )
    }

    /// The integer path's decision on an already-quantised Q3.12 observation (`4096` = 1.0);
    /// no floating point runs. Only for int8 policies.
    ///
    /// # Errors
    /// As [`act`](Self::act) (no finiteness check: every `i16` is valid), and
    /// [`ActError::NumericKindMismatch`] for an f32 policy.
    pub fn act_fixed<const H: usize>(
        &self,
        state: &mut AgentState<H>,
        agent_id: usize,
        obs_q12: &[i16],
        avail: &[bool],
        last_action: Option<usize>,
    ) -> Result<DecisionFixed, ActError> {
        self.decide_fixed(
            state,
            agent_id,
            obs_q12,
            avail,
            last_action,
            None,
            |_, _| {},
        )
    }

    /// [`act_fixed`](Self::act_fixed), also writing every action's Q.12 Q-value to
    /// `q_values[..n_actions]`.
    ///
    /// # Errors
    /// As [`act_fixed`](Self::act_fixed), and [`ActError::QBufferTooShort`].
    pub fn act_fixed_with_q_values<const H: usize>(
        &self,
        state: &mut AgentState<H>,
        agent_id: usize,
        obs_q12: &[i16],
        avail: &[bool],
        last_action: Option<usize>,
        q_values: &mut [i32],
    ) -> Result<DecisionFixed, ActError> {
        let q_len = Some(q_values.len());
        let sink = |a: usize, v: i32| {
            if let Some(slot) = q_values.get_mut(a) {
                *slot = v;
            }
        };
        self.decide_fixed(state, agent_id, obs_q12, avail, last_action, q_len, sink)
    }

    fn obs_dim(&self) -> usize {
        dim(self.spec.obs_dim)
    }

    fn n_actions(&self) -> usize {
        dim(self.spec.n_actions)
    }

    fn d_h(&self) -> usize {
        dim(self.spec.d_h)
    }

    fn check<const H: usize>(
        &self,
        state: &AgentState<H>,
        agent_id: usize,
        obs_len: usize,
        avail: &[bool],
        last_action: Option<usize>,
        q_len: Option<usize>,
    ) -> Result<(), ActError> {
        let (obs_dim, n_actions, d_h) = (self.obs_dim(), self.n_actions(), self.d_h());
        let (n_agents, d_e) = (dim(self.spec.n_agents), dim(self.spec.d_e));
        if obs_len != obs_dim {
            return Err(ActError::ObservationLength {
                expected: obs_dim,
                actual: obs_len,
            });
        }
        if avail.len() != n_actions {
            return Err(ActError::MaskLength {
                expected: n_actions,
                actual: avail.len(),
            });
        }
        if !avail.iter().any(|&a| a) {
            return Err(ActError::NoAvailableAction);
        }
        if agent_id >= n_agents {
            return Err(ActError::AgentIdOutOfRange { agent_id, n_agents });
        }
        if let Some(action) = last_action.filter(|&a| a >= n_actions) {
            return Err(ActError::LastActionOutOfRange { action, n_actions });
        }
        if state.width() != d_h {
            return Err(ActError::StateMismatch {
                expected: d_h,
                actual: state.width(),
            });
        }
        if state.numeric_kind() != self.spec.numeric_kind {
            return Err(ActError::NumericKindMismatch {
                policy: self.spec.numeric_kind,
                requested: state.numeric_kind(),
            });
        }
        if self.spec.features.intention_encoder && d_e > H {
            return Err(ActError::StateCapacity {
                dim: crate::error::Dim::Embed,
                needed: d_e,
                capacity: H,
            });
        }
        if d_h > H {
            return Err(ActError::StateCapacity {
                dim: crate::error::Dim::Hidden,
                needed: d_h,
                capacity: H,
            });
        }
        if let Some(actual) = q_len.filter(|&n| n < n_actions) {
            return Err(ActError::QBufferTooShort {
                needed: n_actions,
                actual,
            });
        }
        Ok(())
    }

    /// The f32 entry points on an int8 policy: the Q3.12 conversion at the input boundary, then
    /// the integer network. Not inlined, so its observation buffer stays out of the f32 path's
    /// stack frame.
    #[inline(never)]
    fn decide_int8_from_f32<const H: usize>(
        &self,
        state: &mut AgentState<H>,
        agent_id: usize,
        obs: &[f32],
        avail: &[bool],
        last_action: Option<usize>,
        q_values: QOut<'_>,
    ) -> Result<Decision, ActError> {
        if obs.len() > MAX_INT8_OBS {
            return Err(ActError::ObservationLength {
                expected: self.obs_dim(),
                actual: obs.len(),
            });
        }
        let mut obs_q = [0i16; MAX_INT8_OBS];
        for (q, &v) in obs_q.iter_mut().zip(obs) {
            *q = observation_to_q12(v);
        }
        let obs_q = obs_q.get(..obs.len()).unwrap_or(&[]);
        let d = match q_values {
            QOut::F32(out) => {
                let q_len = Some(out.len());
                let sink = |a: usize, v: i32| {
                    if let Some(slot) = out.get_mut(a) {
                        *slot = q12_to_f32(v);
                    }
                };
                self.decide_fixed(state, agent_id, obs_q, avail, last_action, q_len, sink)?
            }
            QOut::None => {
                self.decide_fixed(state, agent_id, obs_q, avail, last_action, None, |_, _| {})?
            }
        };
        Ok(Decision {
            action: d.action,
            q_value: q12_to_f32(d.q_value),
        })
    }

    /// The integer path; `sink(a, q)` receives every Q.12 value (monomorphised per caller,
    /// so the integer entry points contain no floating point at all).
    #[allow(clippy::too_many_arguments)]
    fn decide_fixed<const H: usize>(
        &self,
        state: &mut AgentState<H>,
        agent_id: usize,
        obs_q12: &[i16],
        avail: &[bool],
        last_action: Option<usize>,
        q_len: Option<usize>,
        mut sink: impl FnMut(usize, i32),
    ) -> Result<DecisionFixed, ActError> {
        let Net::Int8(net) = &self.net else {
            return Err(ActError::NumericKindMismatch {
                policy: self.spec.numeric_kind,
                requested: NumericKind::Int8,
            });
        };
        let obs_len = obs_q12.len();
        self.check(state, agent_id, obs_len, avail, last_action, q_len)?;
        net.step::<H>(obs_q12, agent_id, last_action, state.hidden_q15_mut());
        let h = state.hidden_q15();
        let q = (0..self.n_actions()).map(|a| {
            let v = net.q_value(a, h);
            sink(a, v);
            v
        });
        // `check` guaranteed an available action (and `avail` one entry per action, so `sink`
        // sees every Q-value), and every i32 compares.
        kernels::argmax_masked_generic(q, avail)
            .map(|(action, q_value)| DecisionFixed { action, q_value })
            .ok_or(ActError::NoAvailableAction)
    }

    fn decide<const H: usize>(
        &self,
        state: &mut AgentState<H>,
        agent_id: usize,
        obs: &[f32],
        avail: &[bool],
        last_action: Option<usize>,
        q_values: QOut<'_>,
    ) -> Result<Decision, ActError> {
        if let Some(index) = obs.iter().position(|v| !v.is_finite()) {
            if obs.len() == self.obs_dim() {
                return Err(ActError::NonFiniteObservation { index });
            }
        }
        let net = match &self.net {
            Net::F32(net) => net,
            Net::Int8(_) => {
                return self.decide_int8_from_f32(
                    state,
                    agent_id,
                    obs,
                    avail,
                    last_action,
                    q_values,
                )
            }
        };
        let q_len = match &q_values {
            QOut::None => None,
            QOut::F32(q) => Some(q.len()),
        };
        self.check(state, agent_id, obs.len(), avail, last_action, q_len)?;
        net.step::<H>(obs, agent_id, last_action, state.hidden_mut());

        // Q = fc2(h'), greedy over the available actions.
        let h = state.hidden();
        let q = (0..self.n_actions()).map(|a| net.q_value(a, h));
        let best = match q_values {
            QOut::F32(out) => {
                for (slot, v) in out.iter_mut().zip(q) {
                    *slot = v;
                }
                kernels::argmax_masked(out.iter().copied(), avail)
            }
            QOut::None => kernels::argmax_masked(q, avail),
        };
        best.map(|(action, q_value)| Decision { action, q_value })
            .ok_or(ActError::NonFiniteQ)
    }
}
