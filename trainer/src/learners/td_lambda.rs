//! TD(λ) targets (pymarl2's `build_td_lambda_targets`), with time-limit endings bootstrapped.

use crate::components::EpisodeBatch;

/// TD(λ) targets for a batch-major `[B, T]` batch.
///
/// `next_q[b, t]` is the target network's value of the state after step t. With `G_L = Q_L` at
/// an episode's last observation,
/// `G_t = r_t + γ (1 − term_t) ((1 − λ) Q_{t+1} + λ G_{t+1})`: a time-limit ending (not
/// terminated) bootstraps from the final state, a terminal ending does not. Padded steps get 0.
pub fn td_lambda_targets(
    batch: &EpisodeBatch,
    next_q: &[f32],
    gamma: f32,
    lambda: f32,
) -> Vec<f32> {
    let (b, t) = (batch.b, batch.t);
    assert_eq!(next_q.len(), b * t, "next_q must be [B, T]");
    let mut out = vec![0.0; b * t];
    for e in 0..b {
        let len = batch.lens[e];
        let at = |s: usize| e * t + s;
        let mut g_next = if len > 0 { next_q[at(len - 1)] } else { 0.0 };
        for s in (0..len).rev() {
            let q_next = next_q[at(s)];
            let not_done = if batch.terminated[at(s)] { 0.0 } else { 1.0 };
            let g = batch.reward[at(s)]
                + gamma * not_done * ((1.0 - lambda) * q_next + lambda * g_next);
            out[at(s)] = g;
            g_next = g;
        }
    }
    out
}

/// [`td_lambda_targets`] on time-major `[T, B]` values (the learner's tensor layout):
/// `next_q[t·B + b]` in, the targets in the same layout out.
pub fn td_lambda_targets_time_major(
    batch: &EpisodeBatch,
    next_q: &[f32],
    gamma: f32,
    lambda: f32,
) -> Vec<f32> {
    let (b, t) = (batch.b, batch.t);
    let mut next_bm = vec![0.0f32; b * t]; // [B, T]
    for step in 0..t {
        for e in 0..b {
            next_bm[e * t + step] = next_q[step * b + e];
        }
    }
    let targets_bm = td_lambda_targets(batch, &next_bm, gamma, lambda);
    let mut targets_tm = vec![0.0f32; t * b]; // [T, B]
    for step in 0..t {
        for e in 0..b {
            targets_tm[step * b + e] = targets_bm[e * t + step];
        }
    }
    targets_tm
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_support::{reward_episode as ep, REWARD_EPISODE_SHAPE as SHAPE};

    #[test]
    fn td_lambda_hand_computed() {
        // Episode 0: 3 steps, terminal. Episode 1: 2 steps, time limit (bootstraps), padded.
        let e0 = ep(&[1.0, 2.0, 3.0], true);
        let e1 = ep(&[1.0, 1.0], false);
        let batch = EpisodeBatch::from_episodes(SHAPE, &[&e0, &e1]);
        assert_eq!(batch.t, 3);
        // next_q[b, t] = value of the state after step t.
        let next_q = [10.0, 20.0, 30.0, /* e1 */ 5.0, 6.0, 99.0];
        let (g, l) = (0.5f32, 0.6f32);
        let out = td_lambda_targets(&batch, &next_q, g, l);
        // e0: terminal at t=2 → G2 = 3.
        let g2 = 3.0;
        let g1 = 2.0 + g * ((1.0 - l) * 20.0 + l * g2);
        let g0 = 1.0 + g * ((1.0 - l) * 10.0 + l * g1);
        // e1: time limit at t=1 → G1 = r + γ Q(s_2) (full bootstrap), padded t=2 → 0.
        let h1 = 1.0 + g * 6.0;
        let h0 = 1.0 + g * ((1.0 - l) * 5.0 + l * h1);
        let expect = [g0, g1, g2, h0, h1, 0.0];
        for (o, e) in out.iter().zip(expect) {
            assert!((o - e).abs() < 1e-5, "{out:?} vs {expect:?}");
        }
    }

    #[test]
    fn td_lambda_zero_is_one_step_and_one_is_monte_carlo() {
        let e = ep(&[1.0, 2.0, 3.0], true);
        let batch = EpisodeBatch::from_episodes(SHAPE, &[&e]);
        let next_q = [4.0, 5.0, 6.0];
        let one_step = td_lambda_targets(&batch, &next_q, 0.9, 0.0);
        assert_eq!(one_step, vec![1.0 + 0.9 * 4.0, 2.0 + 0.9 * 5.0, 3.0]);
        let mc = td_lambda_targets(&batch, &next_q, 0.9, 1.0);
        let expect = [1.0 + 0.9 * (2.0 + 0.9 * 3.0), 2.0 + 0.9 * 3.0, 3.0];
        for (o, e) in mc.iter().zip(expect) {
            assert!((o - e).abs() < 1e-5);
        }
    }

    #[test]
    fn time_major_targets_are_the_batch_major_ones_transposed() {
        let e0 = ep(&[1.0, 2.0, 3.0], true);
        let e1 = ep(&[1.0, 1.0], false);
        let batch = EpisodeBatch::from_episodes(SHAPE, &[&e0, &e1]);
        let next_bm = [10.0, 20.0, 30.0, 5.0, 6.0, 99.0]; // [B=2, T=3]
        let next_tm = [10.0, 5.0, 20.0, 6.0, 30.0, 99.0]; // [T=3, B=2]
        let bm = td_lambda_targets(&batch, &next_bm, 0.5, 0.6);
        let tm = td_lambda_targets_time_major(&batch, &next_tm, 0.5, 0.6);
        for step in 0..3 {
            for e in 0..2 {
                assert_eq!(tm[step * 2 + e], bm[e * 3 + step]);
            }
        }
    }
}
