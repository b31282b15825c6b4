//! APS against the independent PyTorch reference `tests/golden/aps_reference.json`
//! (made by `tests/golden/aps_reference.py`, f64): forward values, losses, gradient norms,
//! stop-gradient at the hidden state, and padding.

use burn::module::Param;
use burn::nn::Linear;
use burn::tensor::{Device, Gradients, Tensor, TensorData};
use serde_json::Value;

use super::*;
use crate::host_values::HostValues;

const GOLDEN: &str = include_str!("../../tests/golden/aps_reference.json");

fn golden() -> Value {
    serde_json::from_str(GOLDEN).expect("aps_reference.json parses")
}

/// Flattens a nested JSON array of numbers (row-major) into f32s and its shape.
fn flat(v: &Value) -> (Vec<f32>, Vec<usize>) {
    fn go(v: &Value, out: &mut Vec<f32>, shape: &mut Vec<usize>, depth: usize) {
        match v {
            Value::Array(items) => {
                if shape.len() == depth {
                    shape.push(items.len());
                }
                assert_eq!(shape[depth], items.len(), "ragged array");
                for item in items {
                    go(item, out, shape, depth + 1);
                }
            }
            Value::Number(x) => out.push(x.as_f64().expect("number") as f32),
            other => panic!("not a number: {other}"),
        }
    }
    let (mut out, mut shape) = (Vec::new(), Vec::new());
    go(v, &mut out, &mut shape, 0);
    (out, shape)
}

fn tensor<const D: usize>(v: &Value, device: &Device) -> Tensor<D> {
    let (data, shape) = flat(v);
    assert_eq!(shape.len(), D, "rank");
    Tensor::from_data(TensorData::new(data, shape), device)
}

/// A `Linear` from PyTorch's `[out, in]` weight and `[out]` bias (transposed to burn's layout).
fn linear(g: &Value, name: &str, device: &Device) -> Linear {
    let w: Tensor<2> = tensor(&g["params"][format!("{name}.weight")], device);
    let b: Tensor<1> = tensor(&g["params"][format!("{name}.bias")], device);
    Linear {
        weight: Param::from_tensor(w.transpose()),
        bias: Some(Param::from_tensor(b)),
    }
}

struct Nets {
    enc: IntentionEncoder,
    aps: ApsModules,
}

fn nets(g: &Value, detach_hidden: bool, device: &Device) -> Nets {
    let matrix = |name: &str| Param::from_tensor(tensor::<2>(&g["params"][name], device));
    Nets {
        enc: IntentionEncoder {
            input_encoder: linear(g, "input_encoder", device),
            intention: linear(g, "intention_encoder", device),
        },
        aps: ApsModules {
            teacher: Teacher {
                hidden_encoder: linear(g, "hidden_encoder", device),
                w_q: matrix("w_q"),
                w_k: matrix("w_k"),
                w_v: matrix("w_v"),
                detach_hidden,
            },
            identity: Some(IdentityEncoder {
                layer_1: linear(g, "identity_encoder_1", device),
                layer_2: linear(g, "identity_encoder_2", device),
            }),
        },
    }
}

/// The batch's inputs: obs `[B, T, n, d_o]`, hidden `[B, T, n, d_h]`, filled `[B, T]`.
struct Inputs {
    obs: Tensor<4>,
    hidden: Tensor<4>,
    filled: Tensor<2>,
}

fn inputs(g: &Value, device: &Device) -> Inputs {
    Inputs {
        obs: tensor(&g["inputs"]["obs"], device),
        hidden: tensor(&g["inputs"]["hidden"], device),
        filled: tensor(&g["inputs"]["filled"], device),
    }
}

/// Per-step outputs stacked back to `[B, T, …]`, and the losses.
struct Outputs {
    e: Tensor<4>,
    z: Tensor<4>,
    l: Tensor<4>,
    losses: ApsLosses,
}

/// The learner's loop: one teacher call per time step on `[B, n, …]` tensors.
fn unroll(nets: &Nets, x: &Inputs, cfg: &ApsConfig) -> Outputs {
    let [b, t, n, d_o] = x.obs.dims();
    let d_h = x.hidden.dims()[3];
    let filled_steps = x.filled.clone().sum().into_scalar::<f32>();
    let (mut es, mut zs, mut ls) = (vec![], vec![], vec![]);
    let mut acc = ApsLossAccumulator::new();
    for step in 0..t {
        let obs = x.obs.clone().narrow(1, step, 1).reshape([b, n, d_o]); // [B, n, d_o]
        let h = x.hidden.clone().narrow(1, step, 1).reshape([b, n, d_h]); // [B, n, d_h]
        let filled = x.filled.clone().narrow(1, step, 1).reshape([b]); // [B]
        let (o_emb, l) = nets.enc.forward(obs.clone()); // [B, n, d_e] × 2
        let (_, z) = nets.aps.teacher.forward(h.clone(), o_emb.clone(), None);
        let out = nets
            .aps
            .step(cfg, h, o_emb, l.clone(), filled, Some(dead_agents(obs)));
        acc.push(&out);
        es.push(out.e);
        zs.push(z);
        ls.push(l);
    }
    Outputs {
        e: Tensor::stack(es, 1),
        z: Tensor::stack(zs, 1),
        l: Tensor::stack(ls, 1),
        losses: acc.finish(cfg, filled_steps, n),
    }
}

fn max_abs_diff(got: Tensor<4>, expect: &Value) -> f32 {
    let (want, shape) = flat(expect);
    assert_eq!(got.dims().to_vec(), shape);
    let got = got.host_values();
    got.iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max)
}

fn close(got: f32, want: f64, rel: f64, abs: f64) -> bool {
    let err = (got as f64 - want).abs();
    err <= abs || err <= rel * want.abs()
}

fn scalar(t: &Option<Tensor<1>>) -> f32 {
    t.clone().expect("loss computed").into_scalar::<f32>()
}

#[test]
fn golden_forward_and_losses() {
    let g = golden();
    let device = Device::flex();
    let nets = nets(&g, true, &device);
    let x = inputs(&g, &device);
    let out = &g["outputs"];
    let cfg = ApsConfig {
        embed_dim: 4,
        ..ApsConfig::default()
    };
    let o = unroll(&nets, &x, &cfg);
    for (name, got) in [("e", o.e.clone()), ("z", o.z.clone()), ("l", o.l.clone())] {
        let d = max_abs_diff(got, &out[name]);
        eprintln!("golden {name}: max |Δ| = {d:.3e}");
        assert!(d < 1e-5, "{name} differs by {d}");
    }
    let checks = [
        ("loss_info", scalar(&o.losses.info)),
        ("loss_contra", scalar(&o.losses.contra)),
    ];
    let ts_cfg = ApsConfig {
        info_kl: InfoKl::TeacherStudent,
        ..cfg
    };
    let ts = scalar(&unroll(&nets, &x, &ts_cfg).losses.info);
    // The whole-batch functions agree with the per-step loop.
    let batch_info = info_loss(o.l, o.z, x.filled.clone(), InfoKl::StudentTeacher);
    let c = nets.aps.identity.as_ref().unwrap().forward(
        o.e.reshape([6, 3, 3]), // [B·T, n, n]
    );
    let batch_contra = contrastive_loss(c.reshape([2, 3, 3, 4]), x.filled.clone());
    for (name, got) in checks.into_iter().chain([
        ("loss_info_teacher_student", ts),
        ("loss_info", batch_info.into_scalar::<f32>()),
        ("loss_contra", batch_contra.into_scalar::<f32>()),
    ]) {
        let want = out[name].as_f64().unwrap();
        eprintln!(
            "golden {name}: {got} vs {want} (Δ {:.3e})",
            got as f64 - want
        );
        assert!(close(got, want, 1e-5, 1e-5), "{name}: {got} vs {want}");
    }
    let weighted = scalar(&o.losses.weighted) as f64;
    let want =
        0.1 * out["loss_info"].as_f64().unwrap() + 0.01 * out["loss_contra"].as_f64().unwrap();
    assert!((weighted - want).abs() < 1e-5, "{weighted} vs {want}");
}

/// L2 norm of a parameter's gradient, 0 when it has none.
fn grad_norm<const D: usize>(p: &Param<Tensor<D>>, grads: &Gradients) -> f64 {
    p.val().grad(grads).map_or(0.0, |g| {
        g.host_values()
            .iter()
            .map(|&x| (x as f64) * (x as f64))
            .sum::<f64>()
            .sqrt()
    })
}

#[test]
fn golden_info_gradient_norms() {
    let g = golden();
    let device = Device::flex().autodiff();
    let nets = nets(&g, true, &device);
    let x = inputs(&g, &device);
    let cfg = ApsConfig {
        embed_dim: 4,
        ..ApsConfig::default()
    };
    let o = unroll(&nets, &x, &cfg);
    let grads = o.losses.info.expect("info").backward();
    let t = &nets.aps.teacher;
    let id = nets.aps.identity.as_ref().unwrap();
    let bias = |l: &Linear| l.bias.clone().unwrap();
    let got = [
        (
            "input_encoder.weight",
            grad_norm(&nets.enc.input_encoder.weight, &grads),
        ),
        (
            "input_encoder.bias",
            grad_norm(&bias(&nets.enc.input_encoder), &grads),
        ),
        (
            "intention_encoder.weight",
            grad_norm(&nets.enc.intention.weight, &grads),
        ),
        (
            "intention_encoder.bias",
            grad_norm(&bias(&nets.enc.intention), &grads),
        ),
        (
            "hidden_encoder.weight",
            grad_norm(&t.hidden_encoder.weight, &grads),
        ),
        (
            "hidden_encoder.bias",
            grad_norm(&bias(&t.hidden_encoder), &grads),
        ),
        ("w_q", grad_norm(&t.w_q, &grads)),
        ("w_k", grad_norm(&t.w_k, &grads)),
        ("w_v", grad_norm(&t.w_v, &grads)),
        (
            "identity_encoder_1.weight",
            grad_norm(&id.layer_1.weight, &grads),
        ),
        (
            "identity_encoder_1.bias",
            grad_norm(&bias(&id.layer_1), &grads),
        ),
        (
            "identity_encoder_2.weight",
            grad_norm(&id.layer_2.weight, &grads),
        ),
        (
            "identity_encoder_2.bias",
            grad_norm(&bias(&id.layer_2), &grads),
        ),
    ];
    let want = &g["outputs"]["grad_norm_info"];
    for (name, got) in got {
        let want = want[name].as_f64().unwrap();
        let rel = (got - want).abs() / want.abs().max(1e-30);
        eprintln!("golden grad {name}: {got:.9e} vs {want:.9e} (rel {rel:.2e})");
        if want == 0.0 {
            assert_eq!(got, 0.0, "{name} must get no gradient from L_info");
        } else {
            assert!(got > 0.0, "{name} gets no gradient");
            assert!(rel < 1e-4, "{name}: {got} vs {want}");
        }
    }
}

/// `L_info` reaches a hidden-producing parameter only when `teacher_detach_hidden` is off.
#[test]
fn detached_hidden_stops_the_aux_gradient() {
    let g = golden();
    let device = Device::flex().autodiff();
    let x = inputs(&g, &device);
    let [b, t, n, d_h] = x.hidden.dims();
    for detach in [true, false] {
        let nets = nets(&g, detach, &device);
        // A stand-in for the GRU: h = tanh(W h_in + b), trained by TD only when detached.
        let producer = linear(&g, "hidden_encoder", &device); // [d_h, d_e] = [4, 4]
        let hidden = producer
            .forward(x.hidden.clone().reshape([b * t * n, d_h]))
            .tanh()
            .reshape([b, t, n, d_h]);
        let xi = Inputs {
            obs: x.obs.clone(),
            hidden,
            filled: x.filled.clone(),
        };
        let cfg = ApsConfig {
            embed_dim: 4,
            teacher_detach_hidden: detach,
            ..ApsConfig::default()
        };
        let o = unroll(&nets, &xi, &cfg);
        let loss = o.losses.weighted.expect("aux");
        let grads = loss.backward();
        let producer_grad = grad_norm(&producer.weight, &grads);
        let teacher_grad = grad_norm(&nets.aps.teacher.w_q, &grads);
        eprintln!(
            "detach {detach}: producer grad {producer_grad:.3e}, w_q grad {teacher_grad:.3e}"
        );
        assert!(teacher_grad > 0.0);
        if detach {
            assert_eq!(producer_grad, 0.0, "aux loss reached the hidden producer");
        } else {
            assert!(producer_grad > 0.0, "no gradient without detach");
        }
    }
}

/// Changing obs and hidden at the padded step (episode 1, t = 2) leaves every loss unchanged.
#[test]
fn padded_steps_contribute_nothing() {
    let g = golden();
    let device = Device::flex();
    let nets = nets(&g, true, &device);
    let x = inputs(&g, &device);
    let [_, _, n, d_o] = x.obs.dims();
    let d_h = x.hidden.dims()[3];
    let filled: Vec<f32> = x.filled.clone().into_data().try_into_vec().unwrap();
    assert_eq!(
        filled[5], 0.0,
        "the golden batch pads episode 1's last step"
    );
    let cfg = ApsConfig {
        embed_dim: 4,
        ..ApsConfig::default()
    };
    let changed = Inputs {
        obs: x.obs.clone().slice_assign(
            [1..2, 2..3, 0..n, 0..d_o],
            Tensor::full([1, 1, n, d_o], 7.5, &device),
        ),
        hidden: x.hidden.clone().slice_assign(
            [1..2, 2..3, 0..n, 0..d_h],
            Tensor::full([1, 1, n, d_h], -0.9, &device),
        ),
        filled: x.filled.clone(),
    };
    for kl in [InfoKl::StudentTeacher, InfoKl::TeacherStudent] {
        let cfg = ApsConfig { info_kl: kl, ..cfg };
        let a = unroll(&nets, &x, &cfg).losses;
        let b = unroll(&nets, &changed, &cfg).losses;
        assert_eq!(scalar(&a.info), scalar(&b.info));
        assert_eq!(scalar(&a.contra), scalar(&b.contra));
        assert_eq!(scalar(&a.weighted), scalar(&b.weighted));
        // The change is real: filling the padded step changes the losses.
        let filled_all = Inputs {
            obs: changed.obs.clone(),
            hidden: changed.hidden.clone(),
            filled: Tensor::ones([2, 3], &device),
        };
        let c = unroll(&nets, &filled_all, &cfg).losses;
        assert_ne!(scalar(&a.info), scalar(&c.info));
    }
}
