//! Agent networks (pymarl's `modules/agents` + the input half of `controllers/basic_controller`).
//!
//! - [`input`]: builds the per-agent input vector `[obs, onehot(last action), onehot(id)]`;
//!   separate from the network so that APS can add its intention encoder in front of it.
//! - [`rnn_agent`]: the shared Q network fc1 → ReLU → GRU cell → fc2, a burn `Module` saved in
//!   its own file in every checkpoint.
//! - [`gru_sequence`]: the learner's fast path through the recurrence — the GRU over a whole
//!   sequence on plain buffers with a hand-written BPTT (checked against autodiff), using the
//!   vectorisable gate functions of [`fast_math`].
//! - [`input_side`]: the same for everything before the recurrence (the intention encoder,
//!   `fc1`, the GRU's input gates), its backward on both cores.
//! - [`acting_net`]: the runner's acting step (the agent's forward for N environments) on host
//!   buffers with the learner's GRU gates: [`RnnAgent::forward`] up to the gates' rounding.
//! - [`step_rows`]: which rows of each step are live (not padding after an episode's end), so
//!   that the fast path computes only those.

pub mod acting_net;
pub mod fast_math;
pub mod gru_sequence;
pub mod input;
pub mod input_side;
pub mod rnn_agent;
pub mod step_rows;

pub use acting_net::{ActingNet, ActingState};
pub use input::AgentInputSpec;
pub use rnn_agent::{GruCell, RnnAgent};
pub use step_rows::StepRows;
