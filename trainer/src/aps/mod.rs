//! APS (Autonomous Partner Selection): the intention encoder, the teacher, the identity encoder
//! and the auxiliary losses (`shared/specs/aps-method.md`).
//!
//! Per learner time step t (all agents of each episode together):
//!
//! ```text
//! o^t [B·n, d_o] ─ IntentionEncoder ─→ ō [B·n, d_e], l [B·n, d_e]
//!                  (agent side, exported; l is appended to the agent input x)
//! h^t = GRU(x, h^{t-1})                [B·n, d_h]
//! ApsModules::step(h^t, ō, l, filled_t) (training only)
//!    Teacher:         e [B, n, n], z [B, n, d_e]     (h^t detached by default)
//!    info:            Σ_filled KL(softmax(l) ‖ softmax(z))           (if λ_i > 0)
//!    IdentityEncoder: c [B, n, d_e];  Σ_filled −log_softmax(c cᵀ)_ii (if λ_c > 0)
//! ApsLossAccumulator::push(step)  …  finish(filled_steps) → λ_i L_info + λ_c L_contra
//! ```
//!
//! - [`intention`]: `f_φ ∘ ReLU ∘ f_ξ`, the only APS part that runs on the robot.
//! - [`teacher`]: attention over agents → `e`, `z`.
//! - [`identity`]: `f_ψ`, rows of `e` → identity embeddings `c`.
//! - [`losses`]: per-step masked sums of `L_info` and `L_contra`, and whole-batch versions.

pub mod fused;
pub mod identity;
pub mod intention;
pub mod losses;
pub mod teacher;

#[cfg(test)]
mod golden_tests;

pub use identity::IdentityEncoder;
pub use intention::IntentionEncoder;
pub use losses::{
    contrastive_loss, contrastive_loss_step_sum, info_loss, info_loss_step_sum, mean_over_filled,
    InfoKl,
};
pub use teacher::{dead_agents, Teacher};

use burn::module::Module;
use burn::tensor::{Bool, Device, Int, Tensor, TensorData};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// The APS variants selectable by name (the paper's ablations).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ApsVariant {
    /// `aps`: everything.
    #[serde(rename = "aps")]
    Aps,
    /// `aps-no-info` (APS-w/o-infor): λ_i = 0; the intention encoder stays in the agent input
    /// and is trained only through TD.
    #[serde(rename = "aps-no-info")]
    NoInfo,
    /// `aps-no-contra` (APS-w/o-contra): λ_c = 0 and no identity encoder.
    #[serde(rename = "aps-no-contra")]
    NoContra,
}

impl ApsVariant {
    /// All variants.
    pub const ALL: [ApsVariant; 3] = [ApsVariant::Aps, ApsVariant::NoInfo, ApsVariant::NoContra];

    /// The name used in configs and run directories.
    pub fn name(self) -> &'static str {
        match self {
            ApsVariant::Aps => "aps",
            ApsVariant::NoInfo => "aps-no-info",
            ApsVariant::NoContra => "aps-no-contra",
        }
    }

    /// The variant called `name`, if any.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|v| v.name() == name)
    }
}

/// APS hyper-parameters (every open choice of the paper is a key here).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ApsConfig {
    /// Weight λ_i of the information-distillation loss `L_info`.
    pub lambda_info: f32,
    /// Weight λ_c of the contrastive (tendency differentiation) loss `L_contra`.
    pub lambda_contra: f32,
    /// Embedding size d_e of ō, l, h̄, Q, K, V, z and c.
    pub embed_dim: usize,
    /// KL direction of `L_info`.
    pub info_kl: InfoKl,
    /// Stop the aux losses' gradient at the GRU hidden state (the paper's losses name no θ).
    pub teacher_detach_hidden: bool,
    /// Also mask the keys of dead agents (all-zero observation) in the teacher's attention.
    pub teacher_mask_dead: bool,
    /// Not in the paper (off by default): feed the identity encoder only the off-diagonal
    /// entries of each row of e (its n − 1 partners). With the masked zero on the diagonal a
    /// row tells its agent apart even when the attention is uniform, so `L_contra` can be
    /// satisfied without any partner preference (seen on 5m_vs_6m); without it, it cannot.
    pub contra_partners_only: bool,
}

impl Default for ApsConfig {
    fn default() -> Self {
        Self {
            lambda_info: 0.1,
            lambda_contra: 0.01,
            embed_dim: 64,
            info_kl: InfoKl::StudentTeacher,
            teacher_detach_hidden: true,
            teacher_mask_dead: false,
            contra_partners_only: false,
        }
    }
}

impl ApsConfig {
    /// The defaults with the variant's λs applied.
    pub fn for_variant(variant: ApsVariant) -> Self {
        Self::default().with_variant(variant)
    }

    /// `self` with the variant's λs applied (`aps` keeps them as they are).
    pub fn with_variant(mut self, variant: ApsVariant) -> Self {
        match variant {
            ApsVariant::Aps => {}
            ApsVariant::NoInfo => self.lambda_info = 0.0,
            ApsVariant::NoContra => self.lambda_contra = 0.0,
        }
        self
    }

    /// Whether `L_info` is computed (λ_i > 0).
    pub fn uses_info(&self) -> bool {
        self.lambda_info > 0.0
    }

    /// Whether `L_contra` and the identity encoder exist (λ_c > 0).
    pub fn uses_contra(&self) -> bool {
        self.lambda_contra > 0.0
    }

    /// Whether the teacher has to run at all.
    pub fn uses_teacher(&self) -> bool {
        self.uses_info() || self.uses_contra()
    }
}

/// The training-only APS networks (stripped by export): teacher and identity encoder.
#[derive(Module, Debug)]
pub struct ApsModules {
    /// Attention over agents (`f_ζ`, `W_q`, `W_k`, `W_v`).
    pub teacher: Teacher,
    /// `f_ψ`; `None` when λ_c = 0 (`aps-no-contra`).
    pub identity: Option<IdentityEncoder>,
}

/// One step's teacher outputs and masked loss sums (see [`ApsModules::step`]).
#[derive(Debug, Clone)]
pub struct ApsStep {
    /// Intention matrix `[B, n, n]` (with gradient; detach it for logging / heat maps).
    pub e: Tensor<3>,
    /// `Σ` of the KL over this step's filled `(b, i)`, `[1]`; `None` when λ_i = 0.
    pub info_sum: Option<Tensor<1>>,
    /// `Σ` of the contrastive cross-entropy over this step's filled `(b, i)`, `[1]`; `None`
    /// when λ_c = 0.
    pub contra_sum: Option<Tensor<1>>,
}

impl ApsModules {
    /// Freshly initialised training-only networks (drawn from `rng` in the order teacher,
    /// identity encoder).
    pub fn new<R: Rng>(
        cfg: &ApsConfig,
        n_agents: usize,
        hidden_dim: usize,
        rng: &mut R,
        device: &Device,
    ) -> Self {
        let teacher = Teacher::new(
            hidden_dim,
            cfg.embed_dim,
            cfg.teacher_detach_hidden,
            rng,
            device,
        );
        let identity_inputs = if cfg.contra_partners_only {
            n_agents - 1
        } else {
            n_agents
        };
        let identity = cfg
            .uses_contra()
            .then(|| IdentityEncoder::new(identity_inputs, cfg.embed_dim, rng, device));
        Self { teacher, identity }
    }

    /// The teacher and the per-step loss sums of one time step.
    ///
    /// `dead` is only used with `cfg.teacher_mask_dead` (pass [`dead_agents`] of the step's
    /// observations, or `None`). Detaching `hidden` is the teacher's job (`teacher_detach_hidden`).
    ///
    /// # Shapes
    /// - `hidden`: `[B, n, d_h]` (h^t, the GRU output of this step)
    /// - `obs_embedding`: `[B, n, d_e]`, `intention`: `[B, n, d_e]` (ō, l of this step)
    /// - `filled`: `[B]` (1.0 filled, 0.0 padding), `dead`: `[B, n]`
    pub fn step(
        &self,
        cfg: &ApsConfig,
        hidden: Tensor<3>,
        obs_embedding: Tensor<3>,
        intention: Tensor<3>,
        filled: Tensor<1>,
        dead: Option<Tensor<2, Bool>>,
    ) -> ApsStep {
        let dead = dead.filter(|_| cfg.teacher_mask_dead);
        let (e, z) = self.teacher.forward(hidden, obs_embedding, dead); // [B, n, n], [B, n, d_e]
        let info_sum = cfg
            .uses_info()
            .then(|| info_loss_step_sum(intention, z, filled.clone(), cfg.info_kl));
        let contra_sum = match (&self.identity, cfg.uses_contra()) {
            (Some(identity), true) => {
                let rows = if cfg.contra_partners_only {
                    off_diagonal(e.clone()) // [B, n, n − 1]
                } else {
                    e.clone() // [B, n, n]
                };
                Some(contrastive_loss_step_sum(
                    identity.forward(rows), // [B, n, d_e]
                    filled,
                ))
            }
            _ => None,
        };
        ApsStep {
            e,
            info_sum,
            contra_sum,
        }
    }
}

/// Each row of `e` without its diagonal entry: agent i's attention over its n − 1 partners,
/// in index order.
///
/// # Shapes
/// - `e`: `[B, n, n]` → `[B, n, n − 1]`
pub fn off_diagonal(e: Tensor<3>) -> Tensor<3> {
    let [b, n, _] = e.dims();
    let idx: Vec<i64> = (0..n)
        .flat_map(|i| (0..n).filter(move |&j| j != i).map(|j| j as i64))
        .collect();
    let idx = Tensor::<2, Int>::from_data(TensorData::new(idx, [n, n - 1]), &e.device())
        .unsqueeze::<3>()
        .expand([b, n, n - 1]); // [B, n, n − 1]
    e.gather(2, idx)
}

/// Adds up the per-step sums of a whole unroll.
#[derive(Debug, Clone, Default)]
pub struct ApsLossAccumulator {
    info_sum: Option<Tensor<1>>,
    contra_sum: Option<Tensor<1>>,
}

/// The aux losses of one update.
#[derive(Debug, Clone)]
pub struct ApsLosses {
    /// `L_info` (mean over filled `(b, t, i)`), `[1]`; `None` when not computed.
    pub info: Option<Tensor<1>>,
    /// `L_contra` (mean over filled `(b, t)` and i), `[1]`; `None` when not computed.
    pub contra: Option<Tensor<1>>,
    /// `λ_i L_info + λ_c L_contra`, `[1]`; `None` when both λ are 0 (then the update is QMIX's).
    pub weighted: Option<Tensor<1>>,
}

fn add(acc: Option<Tensor<1>>, x: Option<Tensor<1>>) -> Option<Tensor<1>> {
    match (acc, x) {
        (Some(a), Some(x)) => Some(a + x),
        (a, x) => a.or(x),
    }
}

impl ApsLossAccumulator {
    /// An empty accumulator.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one step's sums.
    pub fn push(&mut self, step: &ApsStep) {
        self.info_sum = add(self.info_sum.take(), step.info_sum.clone());
        self.contra_sum = add(self.contra_sum.take(), step.contra_sum.clone());
    }

    /// The means and their λ-weighted sum. `filled_steps`: the number of filled `(b, t)` (the
    /// TD loss's `mask_sum`).
    pub fn finish(self, cfg: &ApsConfig, filled_steps: f32, n_agents: usize) -> ApsLosses {
        let info = self
            .info_sum
            .map(|s| mean_over_filled(s, filled_steps, n_agents));
        let contra = self
            .contra_sum
            .map(|s| mean_over_filled(s, filled_steps, n_agents));
        let weighted = add(
            info.clone()
                .filter(|_| cfg.uses_info())
                .map(|l| l * cfg.lambda_info),
            contra
                .clone()
                .filter(|_| cfg.uses_contra())
                .map(|l| l * cfg.lambda_contra),
        );
        ApsLosses {
            info,
            contra,
            weighted,
        }
    }
}

impl ApsLosses {
    /// The weighted aux term, or an exact `0` on `device` when there is none.
    pub fn weighted_or_zero(&self, device: &Device) -> Tensor<1> {
        self.weighted
            .clone()
            .unwrap_or_else(|| Tensor::zeros([1], device))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::rng_state::rng_for;
    use crate::host_values::HostValues;
    use burn::tensor::Distribution;

    #[test]
    fn variants_by_name() {
        for v in ApsVariant::ALL {
            assert_eq!(ApsVariant::from_name(v.name()), Some(v));
        }
        assert_eq!(ApsVariant::from_name("qmix"), None);
        let c = ApsConfig::for_variant(ApsVariant::NoInfo);
        assert_eq!((c.lambda_info, c.lambda_contra), (0.0, 0.01));
        let c = ApsConfig::for_variant(ApsVariant::NoContra);
        assert_eq!((c.lambda_info, c.lambda_contra), (0.1, 0.0));
        let device = Device::flex();
        let m = ApsModules::new(&c, 3, 8, &mut rng_for(0, 0), &device);
        assert!(m.identity.is_none());
        let m = ApsModules::new(&ApsConfig::default(), 3, 8, &mut rng_for(0, 0), &device);
        assert!(m.identity.is_some());
    }

    #[test]
    fn off_diagonal_keeps_partners_in_index_order() {
        let device = Device::flex();
        let e: Vec<f32> = (0..9).map(|k| k as f32).collect();
        let e = Tensor::<3>::from_data(TensorData::new(e, [1, 3, 3]), &device);
        let rows = off_diagonal(e).host_values();
        assert_eq!(rows, vec![1.0, 2.0, 3.0, 5.0, 6.0, 7.0]);
    }

    /// The degenerate solution `contra_partners_only` removes: uniform attention (zero on the
    /// masked diagonal) is separable by agent when the diagonal is kept, and gives every agent
    /// the same identity (L_contra = log n, chance level) when only partners are seen.
    #[test]
    fn uniform_attention_only_satisfies_contra_through_the_diagonal() {
        let device = Device::flex();
        let (b, n) = (2, 4);
        let uniform: Vec<f32> = (0..b * n * n)
            .map(|k| {
                if (k / n) % n == k % n {
                    0.0
                } else {
                    1.0 / (n - 1) as f32
                }
            })
            .collect();
        let e = Tensor::<3>::from_data(TensorData::new(uniform, [b, n, n]), &device);
        let filled = Tensor::<1>::ones([b], &device);
        let chance = (b * n) as f32 * (n as f32).ln();
        let loss = |partners_only: bool| {
            let cfg = ApsConfig {
                contra_partners_only: partners_only,
                ..ApsConfig::default()
            };
            let m = ApsModules::new(&cfg, n, 8, &mut rng_for(5, 0), &device);
            let rows = if partners_only {
                off_diagonal(e.clone())
            } else {
                e.clone()
            };
            let c = m.identity.unwrap().forward(rows);
            contrastive_loss_step_sum(c, filled.clone()).into_scalar::<f32>()
        };
        assert!(
            (loss(true) - chance).abs() < 1e-4 * chance,
            "{} vs {chance}",
            loss(true)
        );
        assert!(
            (loss(false) - chance).abs() > 1e-3,
            "rows with the diagonal are separable"
        );
    }

    #[test]
    fn config_serde_defaults() {
        let c: ApsConfig = serde_json::from_str(r#"{"info_kl":"teacher_student"}"#).unwrap();
        assert_eq!(c.info_kl, InfoKl::TeacherStudent);
        assert_eq!(c.lambda_info, 0.1);
        assert!(c.teacher_detach_hidden && !c.teacher_mask_dead);
    }

    /// One unroll of random steps through `ApsModules::step` and the accumulator.
    fn run(cfg: &ApsConfig, device: &Device) -> ApsLosses {
        let (b, n, d_o, d_h) = (2, 3, 5, 6);
        let mut rng = rng_for(4, 1);
        let enc = IntentionEncoder::new(d_o, cfg.embed_dim, &mut rng, device);
        let aps = ApsModules::new(cfg, n, d_h, &mut rng, device);
        let mut acc = ApsLossAccumulator::new();
        for _ in 0..3 {
            let obs = Tensor::<3>::random([b, n, d_o], Distribution::Uniform(-1.0, 1.0), device);
            let h = Tensor::<3>::random([b, n, d_h], Distribution::Uniform(-1.0, 1.0), device);
            let (o_emb, l) = enc.forward(obs.clone());
            let step = aps.step(
                cfg,
                h,
                o_emb,
                l,
                Tensor::ones([b], device),
                Some(dead_agents(obs)),
            );
            acc.push(&step);
        }
        acc.finish(cfg, (b * 3) as f32, n)
    }

    #[test]
    fn zero_lambdas_give_exactly_zero_aux_loss() {
        let device = Device::flex();
        let cfg = ApsConfig {
            lambda_info: 0.0,
            lambda_contra: 0.0,
            embed_dim: 4,
            ..ApsConfig::default()
        };
        let losses = run(&cfg, &device);
        assert!(losses.weighted.is_none() && losses.info.is_none() && losses.contra.is_none());
        assert_eq!(losses.weighted_or_zero(&device).into_scalar::<f32>(), 0.0);

        let cfg = ApsConfig {
            embed_dim: 4,
            ..ApsConfig::default()
        };
        let losses = run(&cfg, &device);
        let info = losses.info.clone().unwrap().into_scalar::<f32>();
        let contra = losses.contra.clone().unwrap().into_scalar::<f32>();
        let total = losses.weighted.unwrap().into_scalar::<f32>();
        assert!(info > 0.0 && contra > 0.0);
        assert!((total - (0.1 * info + 0.01 * contra)).abs() < 1e-6);
    }
}
