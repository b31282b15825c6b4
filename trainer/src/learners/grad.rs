//! Gradient bookkeeping over a module's parameters: merging two gradient sets and PyTorch's
//! global grad-norm clip (`clip_grad_norm_`).

use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::tensor::Tensor;

use crate::host_values::HostValues;

/// Moves every gradient of `from` into `into`, adding where both have one.
#[allow(missing_debug_implementations)] // burn's GradientsParams is not Debug
pub struct MergeGrads<'a> {
    /// Receives the sum.
    pub into: &'a mut GradientsParams,
    /// Emptied into `into`.
    pub from: GradientsParams,
}

impl ModuleVisitor for MergeGrads<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.from.remove::<D>(param.id) {
            let sum = match self.into.remove::<D>(param.id) {
                Some(a) => a + g,
                None => g,
            };
            self.into.register::<D>(param.id, sum);
        }
    }
}

/// Adds up the squares of every parameter's gradient on the host, in one fixed order
/// (parameters as the module visits them, each one's values row-major) and in f64. burn-flex's
/// own `square().sum()` splits its sum by the CPU's vector width, so an AVX2 and an AVX-512
/// machine gave ‖g‖ different last bits (everything else in `metrics.jsonl` was the same), and a
/// clipped update would have differed too; this sum is the same on every CPU.
struct GradNormVisitor<'a> {
    grads: &'a GradientsParams,
    /// Σ g² over the parameters visited so far.
    sum_squares: f64,
    /// Whether any parameter had a gradient.
    any: bool,
}

impl ModuleVisitor for GradNormVisitor<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            self.any = true;
            for v in g.without_autodiff().host_values() {
                self.sum_squares += f64::from(v) * f64::from(v);
            }
        }
    }
}

/// Collects parameter ids.
struct ParamIds(Vec<(ParamId, usize)>);

impl ModuleVisitor for ParamIds {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push((param.id, D));
    }
}

/// Scales every gradient by `min(1, max_norm / ‖g‖)` where ‖g‖ is the norm over all parameters
/// together (PyTorch `clip_grad_norm_`), and returns ‖g‖ before clipping.
pub fn clip_global_grad_norm<M: Module>(
    module: &M,
    grads: &mut GradientsParams,
    max_norm: f32,
) -> f32 {
    let mut norms = GradNormVisitor {
        grads,
        sum_squares: 0.0,
        any: false,
    };
    module.visit(&mut norms);
    if !norms.any {
        return 0.0;
    }
    let total = norms.sum_squares.sqrt() as f32;
    let coef = max_norm / (total + 1e-6);
    if coef < 1.0 {
        let mut ids = ParamIds(Vec::new());
        module.visit(&mut ids);
        for (id, rank) in ids.0 {
            match rank {
                1 => scale_grad::<1>(grads, id, coef),
                2 => scale_grad::<2>(grads, id, coef),
                3 => scale_grad::<3>(grads, id, coef),
                4 => scale_grad::<4>(grads, id, coef),
                _ => unreachable!("parameters here have rank ≤ 4"),
            }
        }
    }
    total
}

fn scale_grad<const D: usize>(grads: &mut GradientsParams, id: ParamId, coef: f32) {
    if let Some(g) = grads.remove::<D>(id) {
        grads.register::<D>(id, g * coef);
    }
}

/// Moves every gradient of `from` into `into` over `module`'s parameters, adding where both
/// have one.
pub fn merge_grads<M: Module>(module: &M, into: &mut GradientsParams, from: GradientsParams) {
    module.visit(&mut MergeGrads { into, from });
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    #[test]
    fn global_clip_scales_all_grads_together() {
        let device = Device::flex().autodiff();
        let mut rng = crate::components::rng_state::rng_for(0, 0);
        let lin = crate::init::linear(3, 2, &mut rng, &device);
        let x = Tensor::<2>::ones([4, 3], &device) * 100.0;
        let loss = lin.forward(x).sum();
        let mut grads = GradientsParams::from_grads(loss.backward(), &lin);
        let w_before = grads.get::<2>(lin.weight.id).unwrap().host_values();
        let norm = clip_global_grad_norm(&lin, &mut grads, 1.0);
        // dL/dW = 400 everywhere (6 entries), dL/db = 4 (2 entries).
        let expect = (6.0f32 * 400.0 * 400.0 + 2.0 * 16.0).sqrt();
        assert!((norm - expect).abs() / expect < 1e-4, "{norm} vs {expect}");
        let w = grads.get::<2>(lin.weight.id).unwrap().host_values();
        let bias_id = lin.bias.as_ref().unwrap().id;
        let bg = grads.get::<1>(bias_id).unwrap().host_values();
        let clipped: f32 = w.iter().chain(&bg).map(|v| v * v).sum::<f32>().sqrt();
        assert!((clipped - 1.0).abs() < 1e-3, "{clipped}");
        assert!((w[0] / w_before[0] - 1.0 / expect).abs() < 1e-6);
    }

    /// ‖g‖ is Σ g² taken in f64 in the module's parameter order, to the last bit, whatever the
    /// CPU's vector width; a norm under the limit leaves the gradients' bits alone.
    #[test]
    fn the_norm_is_a_fixed_order_f64_sum() {
        let device = Device::flex().autodiff();
        let mut rng = crate::components::rng_state::rng_for(3, 0);
        let lin = crate::init::linear(64, 33, &mut rng, &device);
        let x = Tensor::<2>::random(
            [17, 64],
            burn::tensor::Distribution::Normal(0.0, 1.0),
            &device,
        );
        let loss = lin.forward(x).powf_scalar(2.0).sum();
        let mut grads = GradientsParams::from_grads(loss.backward(), &lin);
        let w = grads.get::<2>(lin.weight.id).unwrap().host_values();
        let bias_id = lin.bias.as_ref().unwrap().id;
        let b = grads.get::<1>(bias_id).unwrap().host_values();
        let want = w
            .iter()
            .chain(&b)
            .fold(0.0f64, |s, v| s + f64::from(*v) * f64::from(*v))
            .sqrt() as f32;
        let norm = clip_global_grad_norm(&lin, &mut grads, want * 2.0);
        assert_eq!(norm.to_bits(), want.to_bits(), "{norm} vs {want}");
        let after = grads.get::<2>(lin.weight.id).unwrap().host_values();
        assert!(after
            .iter()
            .zip(&w)
            .all(|(a, b)| a.to_bits() == b.to_bits()));
        let mut none = GradientsParams::new();
        assert_eq!(clip_global_grad_norm(&lin, &mut none, 1.0), 0.0);
    }
}
