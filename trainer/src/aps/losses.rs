//! APS's auxiliary losses, in per-step form for the learner's time loop.
//!
//! The learner unrolls the GRU one step at a time, so every function here takes one step's
//! `[B, n, …]` tensors and the step's `filled` mask `[B]` (1.0 filled, 0.0 padding) and returns
//! the **sum** over that step's filled `(b, i)`. The learner adds the step sums up and divides
//! once by `filled_steps · n` ([`mean_over_filled`]) to get the means of the paper:
//!
//! ```text
//! L_info   = Σ_{filled (b,t)} Σ_i KL(softmax(l_i) ‖ softmax(z_i))      / (filled_steps · n)
//! L_contra = Σ_{filled (b,t)} Σ_i −log_softmax_j(c cᵀ)[i, i]           / (filled_steps · n)
//! ```
//!
//! Both are computed from `log_softmax` (never `log(softmax)` or `exp` of raw logits). Padding is
//! removed by multiplying with the mask, so padded steps must hold finite values (the episode
//! buffer's zeros do). [`info_loss`] and [`contrastive_loss`] are whole-batch `[B, T, …]`
//! versions built on the same step functions.

use burn::tensor::activation::log_softmax;
use burn::tensor::{Bool, Tensor};
use serde::{Deserialize, Serialize};

/// Direction of the information-distillation KL (`info_kl`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InfoKl {
    /// `KL(P_l ‖ P_z)`: the paper's literal order, student first.
    #[default]
    StudentTeacher,
    /// `KL(P_z ‖ P_l)`.
    TeacherStudent,
}

impl InfoKl {
    /// The name used in configs.
    pub fn name(self) -> &'static str {
        match self {
            InfoKl::StudentTeacher => "student_teacher",
            InfoKl::TeacherStudent => "teacher_student",
        }
    }
}

/// `KL(softmax(p) ‖ softmax(q))` over the last axis.
///
/// # Shapes
/// - `p`, `q`: `[B, n, d]` → `[B, n, 1]`
fn kl_of_logits(p: Tensor<3>, q: Tensor<3>) -> Tensor<3> {
    let log_p = log_softmax(p, 2); // [B, n, d]
    let log_q = log_softmax(q, 2); // [B, n, d]
    (log_p.clone().exp() * (log_p - log_q)).sum_dim(2) // [B, n, 1]
}

/// Per-step information-distillation sum: `Σ_{b filled} Σ_i KL` in direction `kl`.
///
/// # Shapes
/// - `intention` (l, student): `[B, n, d_e]`, `coordination` (z, teacher): `[B, n, d_e]`
/// - `filled`: `[B]` → `[1]`
pub fn info_loss_step_sum(
    intention: Tensor<3>,
    coordination: Tensor<3>,
    filled: Tensor<1>,
    kl: InfoKl,
) -> Tensor<1> {
    let [b, _, _] = intention.dims();
    let per_agent = match kl {
        InfoKl::StudentTeacher => kl_of_logits(intention, coordination), // [B, n, 1]
        InfoKl::TeacherStudent => kl_of_logits(coordination, intention), // [B, n, 1]
    };
    (per_agent * filled.reshape([b, 1, 1])).sum() // [1]
}

/// Per-step contrastive sum: `Σ_{b filled} Σ_i −log_softmax_j(c cᵀ)[i, i]` (cross-entropy with
/// labels `0..n`: agent i is its own positive, the other agents its negatives).
///
/// # Shapes
/// - `identity` (c): `[B, n, d_e]`, `filled`: `[B]` → `[1]`
pub fn contrastive_loss_step_sum(identity: Tensor<3>, filled: Tensor<1>) -> Tensor<1> {
    let [b, n, _] = identity.dims();
    let device = identity.device();
    let sim = identity.clone().matmul(identity.swap_dims(1, 2)); // [B, n, n]
    let log_p = log_softmax(sim, 2); // [B, n, n]
    let eye = Tensor::<2, Bool>::diag_mask([n, n], 0, &device)
        .bool_not()
        .float()
        .unsqueeze::<3>(); // [1, n, n]
    let own = (log_p * eye).sum_dim(2); // [B, n, 1] = log_softmax_j(S_i·)[i]
    -(own * filled.reshape([b, 1, 1])).sum() // [1]
}

/// Turns a sum over filled `(b, t, i)` into their mean. `filled_steps` is the number of filled
/// `(b, t)` (clamped to ≥ 1, like the TD loss's `mask_sum`).
///
/// # Shapes
/// - `sum`: `[1]` → `[1]`
pub fn mean_over_filled(sum: Tensor<1>, filled_steps: f32, n_agents: usize) -> Tensor<1> {
    sum / (filled_steps.max(1.0) * n_agents as f32)
}

/// Whole-batch `L_info`: masked mean over filled `(b, t, i)`.
///
/// # Shapes
/// - `intention`, `coordination`: `[B, T, n, d_e]`, `filled`: `[B, T]` → `[1]`
pub fn info_loss(
    intention: Tensor<4>,
    coordination: Tensor<4>,
    filled: Tensor<2>,
    kl: InfoKl,
) -> Tensor<1> {
    let [b, t, n, d] = intention.dims();
    let filled_steps = filled.clone().sum().into_scalar::<f32>();
    let sum = info_loss_step_sum(
        intention.reshape([b * t, n, d]),
        coordination.reshape([b * t, n, d]),
        filled.reshape([b * t]),
        kl,
    ); // [1]
    mean_over_filled(sum, filled_steps, n)
}

/// Whole-batch `L_contra`: masked mean over filled `(b, t)` and all i.
///
/// # Shapes
/// - `identity`: `[B, T, n, d_e]`, `filled`: `[B, T]` → `[1]`
pub fn contrastive_loss(identity: Tensor<4>, filled: Tensor<2>) -> Tensor<1> {
    let [b, t, n, d] = identity.dims();
    let filled_steps = filled.clone().sum().into_scalar::<f32>();
    let sum = contrastive_loss_step_sum(identity.reshape([b * t, n, d]), filled.reshape([b * t]));
    mean_over_filled(sum, filled_steps, n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, Distribution, TensorData};

    fn scalar(t: Tensor<1>) -> f32 {
        t.into_scalar::<f32>()
    }

    #[test]
    fn kl_is_zero_for_equal_logits_and_positive_otherwise() {
        let device = Device::flex();
        let l = Tensor::<3>::random([2, 3, 5], Distribution::Uniform(-2.0, 2.0), &device);
        let ones = Tensor::<1>::ones([2], &device);
        let same = info_loss_step_sum(l.clone(), l.clone(), ones.clone(), InfoKl::StudentTeacher);
        assert!(scalar(same).abs() < 1e-6);
        // A constant shift does not change the distribution.
        let shifted =
            info_loss_step_sum(l.clone(), l.clone() + 3.0, ones.clone(), InfoKl::default());
        assert!(scalar(shifted).abs() < 1e-5);
        let z = Tensor::<3>::random([2, 3, 5], Distribution::Uniform(-2.0, 2.0), &device);
        for kl in [InfoKl::StudentTeacher, InfoKl::TeacherStudent] {
            assert!(scalar(info_loss_step_sum(l.clone(), z.clone(), ones.clone(), kl)) > 0.0);
        }
    }

    #[test]
    fn contrastive_matches_scalar_cross_entropy() {
        let device = Device::flex();
        let (n, d) = (3, 2);
        let c = [0.5f32, -1.0, 2.0, 0.3, -0.7, 1.1];
        let t = Tensor::<3>::from_data(TensorData::new(c.to_vec(), [1, n, d]), &device);
        let got = scalar(contrastive_loss_step_sum(t, Tensor::ones([1], &device)));
        let mut expect = 0.0f32;
        for i in 0..n {
            let s: Vec<f32> = (0..n)
                .map(|j| (0..d).map(|k| c[i * d + k] * c[j * d + k]).sum())
                .collect();
            let lse = s.iter().map(|x| x.exp()).sum::<f32>().ln();
            expect += lse - s[i];
        }
        assert!((got - expect).abs() < 1e-5, "{got} vs {expect}");
    }

    #[test]
    fn padded_rows_contribute_nothing() {
        let device = Device::flex();
        let l = Tensor::<3>::random([3, 2, 4], Distribution::Uniform(-1.0, 1.0), &device);
        let z = Tensor::<3>::random([3, 2, 4], Distribution::Uniform(-1.0, 1.0), &device);
        let mask = Tensor::<1>::from_data(TensorData::new(vec![1.0f32, 0.0, 1.0], [3]), &device);
        let base = scalar(info_loss_step_sum(
            l.clone(),
            z.clone(),
            mask.clone(),
            InfoKl::default(),
        ));
        let c_base = scalar(contrastive_loss_step_sum(l.clone(), mask.clone()));
        // Overwrite the padded episode 1 with different values.
        let noise = Tensor::<3>::random([1, 2, 4], Distribution::Uniform(5.0, 9.0), &device);
        let l2 = l.slice_assign([1..2, 0..2, 0..4], noise.clone());
        let z2 = z.slice_assign([1..2, 0..2, 0..4], noise * -1.0);
        let changed = scalar(info_loss_step_sum(
            l2.clone(),
            z2,
            mask.clone(),
            InfoKl::default(),
        ));
        let c_changed = scalar(contrastive_loss_step_sum(l2, mask));
        assert_eq!(base, changed);
        assert_eq!(c_base, c_changed);
    }
}
