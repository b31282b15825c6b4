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

#[cfg(feature = "columns")]
use crate::columns;
use crate::error::{ActError, BatchError, BatchPart, LoadError};
use crate::fixed::{self, QLinear, QNet};
use crate::float::{F32Kernels, F32Net, LinearLe};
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

/// The inputs of `N` agents' decisions ([`Policy::act_batch`]), in caller-owned row-major
/// arrays; row `i` belongs to agent slot `i` (`states[i]`).
#[derive(Debug, Clone, Copy)]
pub struct Batch<'b> {
    /// Each slot's agent id, `[N]`.
    pub agent_ids: &'b [usize],
    /// Observations, `[N][d_o]` row-major.
    pub obs: &'b [f32],
    /// Action masks, `[N][n_actions]` row-major.
    pub avail: &'b [bool],
    /// Each slot's previous action (`None` at the first step), `[N]`.
    pub last_actions: &'b [Option<usize>],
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

/// Most actions whose Q-values `act` computes in one pass on the stack (more: one at a time).
const Q_BLOCK: usize = 32;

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

/// One slot of a [`Batch`]: `((obs, avail), (agent_id, last_action))`.
type SlotRow<'b> = ((&'b [f32], &'b [bool]), (&'b usize, &'b Option<usize>));

/// Where the f32 entry points write Q-values.
enum QOut<'b> {
    None,
    F32(&'b mut [f32]),
}

impl<'q> QOut<'q> {
    /// Slot `slot`'s `n_actions` Q-values of a batch's output array (`None`: not asked for).
    fn slot(q_values: Option<&'q mut [f32]>, slot: usize, n_actions: usize) -> Self {
        match q_values {
            Some(q) => QOut::F32(
                q.get_mut(slot * n_actions..(slot + 1) * n_actions)
                    .unwrap_or(&mut []),
            ),
            None => QOut::None,
        }
    }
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
        let kind = spec.numeric_kind;
        let net = match kind {
            NumericKind::Int8 | NumericKind::Int8Compact | NumericKind::Int8Interleaved => {
                let q = |(w, b, rows, cols): (TensorId, TensorId, usize, usize)| {
                    let elem = kind.element_bytes(w);
                    // (`parse` refused the kinds this build does not load: the constant
                    // features leave the other layout's constructor out.)
                    let quads = kind == NumericKind::Int8Interleaved;
                    let layer = if (quads && cfg!(feature = "int8-quads"))
                        || !cfg!(feature = "int8-rows")
                    {
                        QLinear::in_quads(bytes_of(w), bytes_of(b), rows, cols)
                    } else {
                        QLinear::new(bytes_of(w), bytes_of(b), rows, cols, elem)
                    };
                    layer.ok_or(internal)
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
                    kernels: F32Kernels::DEFAULT,
                    #[cfg(feature = "columns")]
                    columns: None,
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

    /// This policy running the f32 kernels `kernels` (a no-op for an int8 policy).
    /// [`Policy::from_bytes`] picks [`F32Kernels::DEFAULT`]: the lane-parallel (SIMD) order on
    /// hosts, the sequential reference on Cortex-M. Use [`F32Kernels::Reference`] on a host to
    /// reproduce a microcontroller's Q-value bits exactly.
    /// [`F32Kernels::Columns`] needs the storage of
    /// [`with_column_storage`](Self::with_column_storage): without it, asking for them keeps
    /// the current kernels (read [`f32_kernels`](Self::f32_kernels) back to see which run).
    #[must_use]
    pub fn with_f32_kernels(mut self, kernels: F32Kernels) -> Self {
        if let Net::F32(net) = &mut self.net {
            if kernels != F32Kernels::Columns || net.has_columns() {
                net.kernels = kernels;
            }
        }
        self
    }

    #[cfg(feature = "columns")]
    /// f32 elements of the storage [`with_column_storage`](Self::with_column_storage) needs:
    /// the weights and biases once more, each column padded to whole 64-byte lines, and 16
    /// elements of header and slack (44 704 for the 3m agent's 44 168 parameters), 0 for an
    /// int8 policy.
    pub fn column_storage_len(&self) -> usize {
        match &self.net {
            Net::F32(net) => columns::storage_len(net),
            Net::Int8(_) => 0,
        }
    }

    #[cfg(feature = "columns")]
    /// Writes the storage [`with_filled_column_storage`](Self::with_filled_column_storage)
    /// takes, for owners that can lend it only shared (a struct that keeps the file and the
    /// storage together); nothing for an int8 policy.
    ///
    /// # Errors
    /// [`LoadError::ColumnStorageTooShort`] (nothing written).
    pub fn fill_column_storage(&self, storage: &mut [f32]) -> Result<(), LoadError> {
        match &self.net {
            Net::F32(net) if !columns::fill(net, storage) => {
                Err(LoadError::ColumnStorageTooShort {
                    needed: columns::storage_len(net),
                    actual: storage.len(),
                })
            }
            _ => Ok(()),
        }
    }

    #[cfg(feature = "columns")]
    /// [`with_column_storage`](Self::with_column_storage) on storage that
    /// [`fill_column_storage`](Self::fill_column_storage) already wrote. It is checked element
    /// by element (one pass over the weights), so storage of another policy, or changed since,
    /// is refused rather than run.
    ///
    /// # Errors
    /// [`LoadError::ColumnStorageTooShort`], or [`LoadError::ColumnStorageMismatch`] with the
    /// first differing element.
    pub fn with_filled_column_storage<'s>(self, storage: &'s [f32]) -> Result<Policy<'s>, LoadError>
    where
        'a: 's,
    {
        if let Net::F32(net) = &self.net {
            let needed = columns::storage_len(net);
            if storage.len() < needed {
                return Err(LoadError::ColumnStorageTooShort {
                    needed,
                    actual: storage.len(),
                });
            }
            if let Some(index) = columns::first_difference(net, storage) {
                return Err(LoadError::ColumnStorageMismatch { index });
            }
        }
        Ok(self.running_columns(storage))
    }

    /// This policy on column storage already checked or written (int8: unchanged).
    #[cfg(feature = "columns")]
    fn running_columns<'s>(self, storage: &'s [f32]) -> Policy<'s>
    where
        'a: 's,
    {
        let Policy {
            spec,
            weight_bytes,
            net,
        } = self;
        let net = match net {
            Net::F32(net) => {
                let mut net: F32Net<'s> = net;
                net.columns =
                    columns::ColumnNet::view(&net, storage, columns::VectorUnit::detected());
                if net.columns.is_some() {
                    net.kernels = F32Kernels::Columns;
                }
                Net::F32(net)
            }
            Net::Int8(q) => Net::Int8(q),
        };
        Policy {
            spec,
            weight_bytes,
            net,
        }
    }

    #[cfg(feature = "columns")]
    /// This policy running [`F32Kernels::Columns`] on a transposed copy of its weights, written
    /// into `storage` (caller-owned, at least [`column_storage_len`](Self::column_storage_len)
    /// elements; nothing is allocated). The fastest f32 path on hosts; see [`crate::columns`]
    /// for its numerics. An int8 policy is returned unchanged (it ignores f32 kernels).
    ///
    /// # Errors
    /// [`LoadError::ColumnStorageTooShort`] when `storage` is too short (nothing written).
    pub fn with_column_storage<'s>(self, storage: &'s mut [f32]) -> Result<Policy<'s>, LoadError>
    where
        'a: 's,
    {
        self.fill_column_storage(storage)?;
        Ok(self.running_columns(storage))
    }

    #[cfg(feature = "columns")]
    /// This policy with [`F32Kernels::Columns`] on `unit` instead of the widest one the
    /// processor has (which [`with_column_storage`](Self::with_column_storage) picks); a unit
    /// the processor lacks gives the baseline. The bits are the same on every unit, so this
    /// is for measuring them; int8 policies are unchanged.
    #[must_use]
    pub fn with_vector_unit(mut self, unit: columns::VectorUnit) -> Self {
        if let Net::F32(F32Net {
            columns: Some(net), ..
        }) = &mut self.net
        {
            net.unit = unit.available();
        }
        self
    }

    #[cfg(feature = "columns")]
    /// The vector unit of the column kernels, when they run (`None` otherwise).
    pub fn vector_unit(&self) -> Option<columns::VectorUnit> {
        match &self.net {
            Net::F32(net) => net.column_net().map(|c| c.unit),
            _ => None,
        }
    }

    /// The f32 kernels this policy runs (`None` for an int8 policy).
    pub fn f32_kernels(&self) -> Option<F32Kernels> {
        match &self.net {
            Net::F32(net) => Some(net.kernels),
            Net::Int8(_) => None,
        }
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

    /// The decisions of `N = states.len()` agents in one call, each equal (action, Q-values and
    /// new state, bit for bit) to [`act`](Self::act) /
    /// [`act_with_q_values`](Self::act_with_q_values) on slot `i`'s row: `states[i]`,
    /// `batch.agent_ids[i]`, `batch.obs[i·d_o..][..d_o]`, `batch.avail[i·n_actions..][..n_actions]`,
    /// `batch.last_actions[i]`. Writes `actions[i]` and, when given, `q_values[i·n_actions..]`
    /// (`[N][n_actions]`). No allocation; the storage is the caller's (a simulator keeps the
    /// arrays across steps). Works for both numeric kinds (an int8 policy converts each
    /// observation at the boundary, as `act` does).
    ///
    /// # Errors
    /// As [`check_batch`](Self::check_batch), which runs first: on an argument error **no**
    /// state has changed and no output is written. Only [`ActError::NonFiniteQ`], found after
    /// slot `i`'s step, leaves slots `..=i` advanced (and their outputs written) and the rest
    /// untouched.
    pub fn act_batch<S, const H: usize>(
        &self,
        states: &mut [S],
        batch: &Batch<'_>,
        actions: &mut [usize],
        mut q_values: Option<&mut [f32]>,
    ) -> Result<(), BatchError>
    where
        S: AsMut<AgentState<H>>,
    {
        self.check_batch(
            states,
            batch,
            actions.len(),
            q_values.as_deref().map(<[f32]>::len),
        )?;
        let n_actions = self.n_actions();
        let grouped = self.act_batch_grouped(states, batch, actions, q_values.as_deref_mut())?;
        for (i, (state, ((obs, avail), (&id, &last)))) in states
            .iter_mut()
            .zip(self.batch_rows(batch))
            .enumerate()
            .skip(grouped)
        {
            let q = QOut::slot(q_values.as_deref_mut(), i, n_actions);
            let d = self
                .decide(state.as_mut(), id, obs, avail, last, q)
                .map_err(|error| BatchError {
                    agent: Some(i),
                    error,
                })?;
            if let Some(slot) = actions.get_mut(i) {
                *slot = d.action;
            }
        }
        Ok(())
    }

    /// The leading slots of a checked batch in groups of [`columns::GROUP`] on the column
    /// kernels with AVX2 or AVX-512F ([`ColumnNet::step_group4`](columns::ColumnNet::step_group4));
    /// returns how many slots it decided (0 on other kernels and units). Each group's new hidden states are computed
    /// first and then committed slot by slot with its decision, so an error leaves the states
    /// exactly as single calls would.
    #[cfg(feature = "columns")]
    fn act_batch_grouped<S, const H: usize>(
        &self,
        states: &mut [S],
        batch: &Batch<'_>,
        actions: &mut [usize],
        mut q_values: Option<&mut [f32]>,
    ) -> Result<usize, BatchError>
    where
        S: AsMut<AgentState<H>>,
    {
        use columns::{StepInput, GROUP};
        let Net::F32(net) = &self.net else {
            return Ok(0);
        };
        // On the baseline unit (SSE2) a group costs as much as its single steps: not grouped.
        let Some(column_net) = net
            .column_net()
            .filter(|c| c.unit != columns::VectorUnit::Baseline)
        else {
            return Ok(0);
        };
        let (d_h, n_actions) = (self.d_h(), self.n_actions());
        let mut done = 0;
        let mut slots = self.batch_rows(batch);
        for group in states.chunks_exact_mut(GROUP) {
            let mut inputs = [StepInput {
                obs: &[],
                agent_id: 0,
                last_action: None,
            }; GROUP];
            let mut masks: [&[bool]; GROUP] = [&[]; GROUP];
            for (k, ((obs, avail), (&agent_id, &last_action))) in
                slots.by_ref().take(GROUP).enumerate()
            {
                inputs[k] = StepInput {
                    obs,
                    agent_id,
                    last_action,
                };
                masks[k] = avail;
            }
            let mut hs = [[0.0f32; H]; GROUP];
            for (h, state) in hs.iter_mut().zip(group.iter_mut()) {
                for (v, &old) in h.iter_mut().zip(state.as_mut().hidden()) {
                    *v = old;
                }
            }
            column_net.step_group4::<H>(inputs, hs.each_mut().map(|h| &mut h[..d_h.min(H)]));
            for (k, (state, h)) in group.iter_mut().zip(&hs).enumerate() {
                let slot = done + k;
                let hidden = state.as_mut().hidden_mut();
                for (v, &new) in hidden.iter_mut().zip(h) {
                    *v = new;
                }
                let q = QOut::slot(q_values.as_deref_mut(), slot, n_actions);
                let d = self
                    .greedy(net, state.as_mut().hidden(), masks[k], q)
                    .map_err(|error| BatchError {
                        agent: Some(slot),
                        error,
                    })?;
                if let Some(a) = actions.get_mut(slot) {
                    *a = d.action;
                }
            }
            done += GROUP;
        }
        Ok(done)
    }

    /// Without the column kernels no slot is grouped.
    #[cfg(not(feature = "columns"))]
    fn act_batch_grouped<S, const H: usize>(
        &self,
        _: &mut [S],
        _: &Batch<'_>,
        _: &mut [usize],
        _: Option<&mut [f32]>,
    ) -> Result<usize, BatchError>
    where
        S: AsMut<AgentState<H>>,
    {
        Ok(0)
    }

    /// The checks of [`act_batch`](Self::act_batch) without deciding: nothing changes (the
    /// states are borrowed mutably only for `AsMut`). `actions_len` and `q_values_len` are the
    /// lengths of the output arrays (`None`: no Q-values). A caller that splits one batch into
    /// several `act_batch` calls (the C interface converting its arrays in chunks) checks every
    /// part first, so that a bad slot anywhere changes no state.
    ///
    /// # Errors
    /// [`ActError::BatchLength`] (with `agent: None`) when an array's length does not match
    /// `N = states.len()`; otherwise the first bad slot's index and its [`ActError`], as
    /// [`act`](Self::act) would give it.
    pub fn check_batch<S, const H: usize>(
        &self,
        states: &mut [S],
        batch: &Batch<'_>,
        actions_len: usize,
        q_values_len: Option<usize>,
    ) -> Result<(), BatchError>
    where
        S: AsMut<AgentState<H>>,
    {
        let n = states.len();
        let (obs_dim, n_actions) = (self.obs_dim(), self.n_actions());
        let shape = |part, expected: Option<usize>, actual: usize| match expected {
            Some(e) if e == actual => Ok(()),
            _ => Err(BatchError {
                agent: None,
                error: ActError::BatchLength {
                    part,
                    expected: expected.unwrap_or(usize::MAX),
                    actual,
                },
            }),
        };
        shape(BatchPart::AgentIds, Some(n), batch.agent_ids.len())?;
        shape(
            BatchPart::Observations,
            n.checked_mul(obs_dim),
            batch.obs.len(),
        )?;
        shape(
            BatchPart::Masks,
            n.checked_mul(n_actions),
            batch.avail.len(),
        )?;
        shape(BatchPart::LastActions, Some(n), batch.last_actions.len())?;
        shape(BatchPart::Actions, Some(n), actions_len)?;
        if let Some(q_len) = q_values_len {
            shape(BatchPart::QValues, n.checked_mul(n_actions), q_len)?;
        }
        for (i, (state, ((obs, avail), (&id, &last)))) in
            states.iter_mut().zip(self.batch_rows(batch)).enumerate()
        {
            let refused = |error| BatchError {
                agent: Some(i),
                error,
            };
            if let Some(index) = obs.iter().position(|v| !v.is_finite()) {
                return Err(refused(ActError::NonFiniteObservation { index }));
            }
            self.check(state.as_mut(), id, obs.len(), avail, last, None)
                .map_err(refused)?;
        }
        Ok(())
    }

    /// Slot `i`'s `((obs, avail), (agent_id, last_action))`, one chunk per slot (`obs_dim` and
    /// `n_actions` are ≥ 1, checked on load; `max(1)` only keeps `chunks_exact` panic-free).
    fn batch_rows<'b>(&self, batch: &Batch<'b>) -> impl Iterator<Item = SlotRow<'b>> {
        batch
            .obs
            .chunks_exact(self.obs_dim().max(1))
            .zip(batch.avail.chunks_exact(self.n_actions().max(1)))
            .zip(batch.agent_ids.iter().zip(batch.last_actions))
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
        // Q-values a chunk of actions at a time (one pass of the M4's layer loop per chunk).
        // h is packed once (`H` words hold the packing of d_h ≤ H values).
        const Q_CHUNK: usize = 24;
        let mut chunk = [0i32; Q_CHUNK];
        let mut words = [0u32; H];
        let h = net.operand(h, &mut words);
        let q = (0..self.n_actions()).map(|a| {
            if a % Q_CHUNK == 0 {
                net.q_values_of(a, &h, &mut chunk);
            }
            let v = chunk[a % Q_CHUNK];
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
        self.greedy(net, state.hidden(), avail, q_values)
    }

    /// Q = fc2(h'), greedy over the available actions (the end of an f32 decision).
    fn greedy(
        &self,
        net: &F32Net<'_>,
        h: &[f32],
        avail: &[bool],
        q_values: QOut<'_>,
    ) -> Result<Decision, ActError> {
        let best = match q_values {
            QOut::F32(out) => {
                let out = out.get_mut(..self.n_actions()).unwrap_or(&mut []);
                net.q_values(h, out);
                kernels::argmax_masked(out.iter().copied(), avail)
            }
            // Up to Q_BLOCK actions: all Q-values in one pass (each equal in bits to
            // `q_value`), else one row at a time.
            QOut::None if self.n_actions() <= Q_BLOCK => {
                let mut q = [0.0f32; Q_BLOCK];
                let q = q.get_mut(..self.n_actions()).unwrap_or(&mut []);
                net.q_values(h, q);
                kernels::argmax_masked(q.iter().copied(), avail)
            }
            QOut::None => {
                let q = (0..self.n_actions()).map(|a| net.q_value(a, h));
                kernels::argmax_masked(q, avail)
            }
        };
        best.map(|(action, q_value)| Decision { action, q_value })
            .ok_or(ActError::NonFiniteQ)
    }
}
