//! Errors of the environment API.

/// Everything that can go wrong when driving an environment. None of these leave the
/// environment in a corrupted state: the offending call changes nothing.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum EnvError {
    /// The registry has no scenario of that name.
    #[error("unknown map `{name}`; known maps: {}", known.join(", "))]
    UnknownMap {
        /// The name asked for.
        name: String,
        /// Every registered name.
        known: Vec<&'static str>,
    },
    /// `step` got the wrong number of actions.
    #[error("expected {expected} actions (one per agent), got {actual}")]
    WrongActionCount {
        /// Number of agents.
        expected: usize,
        /// Number of actions given.
        actual: usize,
    },
    /// An action index is outside `0..n_actions`.
    #[error("agent {agent}: action {action} is out of range (n_actions = {n_actions})")]
    ActionOutOfRange {
        /// The agent.
        agent: usize,
        /// The action given.
        action: usize,
        /// Number of actions.
        n_actions: usize,
    },
    /// An action the availability mask forbids.
    #[error("agent {agent}: action {action} is not available in this state")]
    UnavailableAction {
        /// The agent.
        agent: usize,
        /// The action given.
        action: usize,
    },
    /// `step` after the episode ended without a `reset`.
    #[error("the episode is over: call reset before stepping again")]
    EpisodeOver,
    /// An agent index outside `0..n_agents`.
    #[error("agent index {agent} out of range (n_agents = {n_agents})")]
    AgentOutOfRange {
        /// The agent asked for.
        agent: usize,
        /// Number of agents.
        n_agents: usize,
    },
    /// An environment implemented outside this crate (e.g. a Python environment driven
    /// through the `aps_rl` package) failed; `message` is its own error text.
    #[error("environment `{env}`: {message}")]
    External {
        /// The environment's name.
        env: String,
        /// What it reported.
        message: String,
    },
    /// A caller-owned output buffer has the wrong length.
    #[error("{what}: buffer has length {actual}, expected {expected}")]
    BufferSize {
        /// Which call.
        what: &'static str,
        /// Required length.
        expected: usize,
        /// Length given.
        actual: usize,
    },
}
