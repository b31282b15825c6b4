//! Replaying a decision recording (`trainer eval --record FILE.jsonl`, format in
//! [`trainer::recording`]) through the runtime (`export verify`): the check to run before
//! flashing a robot. Works on f32 and int8 weights files alike: the runtime's f32 entry point
//! quantises the observation at its boundary for an int8 policy and reports its Q.12 values
//! as f32.

use std::path::Path;

use runtime::{AgentState, Policy};
use serde::Serialize;
pub use trainer::recording::RecordLine;

use crate::error::ExportError;

/// Reads a recording.
pub fn read_record(path: &Path) -> Result<Vec<RecordLine>, ExportError> {
    Ok(trainer::recording::read_decisions(path)?)
}

/// What `export verify` prints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VerifyReport {
    /// Decisions replayed.
    pub decisions: usize,
    /// Episodes replayed.
    pub episodes: usize,
    /// Fraction of decisions where the runtime's greedy action equals the recorded one.
    pub action_agreement: f64,
    /// Largest |Q_runtime − Q_recorded| over all decisions and actions.
    pub max_abs_dq: f64,
    /// Mean |Q_runtime − Q_recorded|.
    pub mean_abs_dq: f64,
}

/// Hidden-state capacity used by the verifier (covers every model the trainer builds).
pub const VERIFY_STATE_CAPACITY: usize = 256;

/// Replays `lines` through `policy`, one recurrent state per agent, reset at `t = 0`.
pub fn verify(policy: &Policy<'_>, lines: &[RecordLine]) -> Result<VerifyReport, String> {
    let spec = policy.spec();
    let n_agents = spec.n_agents as usize;
    let n_actions = spec.n_actions as usize;
    let mut states = Vec::with_capacity(n_agents);
    for _ in 0..n_agents {
        states.push(AgentState::<VERIFY_STATE_CAPACITY>::new(policy).map_err(|e| e.to_string())?);
    }
    let mut q = vec![0.0f32; n_actions];
    let (mut agree, mut max_dq, mut sum_dq, mut count_dq) = (0usize, 0.0f64, 0.0f64, 0usize);
    let mut episodes = std::collections::BTreeSet::new();
    for (k, line) in lines.iter().enumerate() {
        let state = states
            .get_mut(line.agent)
            .ok_or_else(|| format!("line {}: agent {} out of range", k + 1, line.agent))?;
        if line.t == 0 {
            state.reset();
        }
        episodes.insert(line.episode);
        let decision = policy
            .act_with_q_values(
                state,
                line.agent,
                &line.obs,
                &line.avail,
                line.last_action,
                &mut q,
            )
            .map_err(|e| format!("line {}: {e}", k + 1))?;
        agree += (decision.action == line.action) as usize;
        if line.q.len() != n_actions {
            return Err(format!(
                "line {}: {} recorded Q-values, the model has {n_actions} actions",
                k + 1,
                line.q.len()
            ));
        }
        for (a, b) in q.iter().zip(&line.q) {
            let d = f64::from((a - b).abs());
            max_dq = max_dq.max(d);
            sum_dq += d;
            count_dq += 1;
        }
    }
    let n = lines.len().max(1) as f64;
    Ok(VerifyReport {
        decisions: lines.len(),
        episodes: episodes.len(),
        action_agreement: agree as f64 / n,
        max_abs_dq: max_dq,
        mean_abs_dq: sum_dq / count_dq.max(1) as f64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use runtime::testing::SplitMix64;

    /// A recording made by the runtime itself on random inputs.
    pub(crate) fn self_recording(bytes: &[u8], episodes: u64, steps: u64) -> Vec<RecordLine> {
        let policy = Policy::from_bytes(bytes).unwrap();
        let s = *policy.spec();
        let (n, a, o) = (
            s.n_agents as usize,
            s.n_actions as usize,
            s.obs_dim as usize,
        );
        let mut rng = SplitMix64::new(9);
        let mut lines = vec![];
        for episode in 0..episodes {
            let mut states: Vec<AgentState<64>> =
                (0..n).map(|_| AgentState::new(&policy).unwrap()).collect();
            let mut last = vec![None; n];
            for t in 0..steps {
                for agent in 0..n {
                    let obs: Vec<f32> = (0..o).map(|_| rng.next_signed_unit()).collect();
                    let mut avail: Vec<bool> =
                        (0..a).map(|_| !rng.next_u64().is_multiple_of(3)).collect();
                    avail[0] = true;
                    let mut q = vec![0.0; a];
                    let d = policy
                        .act_with_q_values(
                            &mut states[agent],
                            agent,
                            &obs,
                            &avail,
                            last[agent],
                            &mut q,
                        )
                        .unwrap();
                    lines.push(RecordLine {
                        episode,
                        t,
                        agent,
                        obs,
                        avail,
                        last_action: last[agent],
                        q,
                        action: d.action,
                        attention: None,
                    });
                    last[agent] = Some(d.action);
                }
            }
        }
        lines
    }

    #[test]
    fn a_self_recording_verifies_exactly() {
        let s = crate::tests::spec(true);
        let bytes = runtime::testing::random_model(&s, 5).unwrap();
        let lines = self_recording(&bytes, 2, 6);
        let policy = Policy::from_bytes(&bytes).unwrap();
        let report = verify(&policy, &lines).unwrap();
        assert_eq!(report.decisions, 2 * 6 * 3);
        assert_eq!(report.episodes, 2);
        assert_eq!(report.action_agreement, 1.0);
        assert_eq!(report.max_abs_dq, 0.0);
        // Another model disagrees.
        let other = runtime::testing::random_model(&s, 6).unwrap();
        let report = verify(&Policy::from_bytes(&other).unwrap(), &lines).unwrap();
        assert!(report.max_abs_dq > 1e-3);
    }

    #[test]
    fn a_wrong_observation_length_is_reported_with_its_line() {
        let s = crate::tests::spec(false);
        let bytes = runtime::testing::random_model(&s, 5).unwrap();
        let mut lines = self_recording(&bytes, 1, 2);
        lines[3].obs.pop();
        let err = verify(&Policy::from_bytes(&bytes).unwrap(), &lines).unwrap_err();
        assert!(err.starts_with("line 4:"), "{err}");
    }
}
