//! The agent input builder: `x_i = [o_i, onehot(a_i^{t-1}), onehot(i)]` (each part a flag).

use serde::{Deserialize, Serialize};

/// What goes into the agent network's input vector, and in which order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct AgentInputSpec {
    /// Observation length.
    pub obs_dim: usize,
    /// Agents (length of the id one-hot).
    pub n_agents: usize,
    /// Actions (length of the last-action one-hot).
    pub n_actions: usize,
    /// Append `onehot(a^{t-1})` (zeros at t = 0).
    pub last_action: bool,
    /// Append `onehot(agent id)`.
    pub agent_id: bool,
}

impl AgentInputSpec {
    /// Length of the input vector.
    pub fn dim(&self) -> usize {
        self.obs_dim
            + if self.last_action { self.n_actions } else { 0 }
            + if self.agent_id { self.n_agents } else { 0 }
    }

    /// Writes agent `agent`'s input into `out` (length [`dim`](Self::dim)).
    pub fn write(&self, obs: &[f32], last_action: Option<usize>, agent: usize, out: &mut [f32]) {
        debug_assert_eq!(obs.len(), self.obs_dim);
        debug_assert_eq!(out.len(), self.dim());
        out[..self.obs_dim].copy_from_slice(obs);
        out[self.obs_dim..].fill(0.0);
        let mut at = self.obs_dim;
        if self.last_action {
            if let Some(a) = last_action {
                out[at + a] = 1.0;
            }
            at += self.n_actions;
        }
        if self.agent_id {
            out[at + agent] = 1.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_and_flags() {
        let mut spec = AgentInputSpec {
            obs_dim: 2,
            n_agents: 3,
            n_actions: 4,
            last_action: true,
            agent_id: true,
        };
        let mut out = vec![9.0; spec.dim()];
        spec.write(&[0.5, -1.0], Some(2), 1, &mut out);
        assert_eq!(out, [0.5, -1.0, 0., 0., 1., 0., 0., 1., 0.]);
        spec.write(&[0.5, -1.0], None, 2, &mut out);
        assert_eq!(out, [0.5, -1.0, 0., 0., 0., 0., 0., 0., 1.]);
        spec.last_action = false;
        let mut out = vec![9.0; spec.dim()];
        spec.write(&[1.0, 2.0], Some(3), 0, &mut out);
        assert_eq!(out, [1.0, 2.0, 1., 0., 0.]);
    }
}
