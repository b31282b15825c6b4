//! Gradient bookkeeping over a module's parameters: merging two gradient sets and PyTorch's
//! global grad-norm clip (`clip_grad_norm_`).

use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::tensor::Tensor;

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

/// Collects the squared norms of every parameter's gradient.
struct GradNormVisitor<'a> {
    grads: &'a GradientsParams,
    squares: Vec<Tensor<1>>,
}

impl ModuleVisitor for GradNormVisitor<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            self.squares.push(g.without_autodiff().square().sum());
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
        squares: Vec::new(),
    };
    module.visit(&mut norms);
    if norms.squares.is_empty() {
        return 0.0;
    }
    let total = Tensor::cat(norms.squares, 0)
        .sum()
        .into_scalar::<f32>()
        .sqrt();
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
    use crate::host_values::HostValues;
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
}
