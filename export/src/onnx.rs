//! ONNX export of the execution path, built with `onnx-protobuf` (opset 14).
//!
//! Graph (batch `N` = agents decided together; every input has a symbolic `N`):
//!
//! ```text
//! inputs:  obs [N, d_o] f32, last_action [N] i64 (−1 = none), agent_id [N] i64, h [N, d_h] f32
//! l       = Gemm(Relu(Gemm(obs, f_ξ)), f_φ)                 (only with the intention encoder)
//! x       = Concat(obs, onehot(last_action), onehot(agent_id), l)
//! y       = Relu(Gemm(x, fc1))
//! h_new   = GRU(y, h)   ONNX GRU, linear_before_reset = 1, gates z, r, h (= PyTorch GRUCell)
//! q       = Gemm(h_new, fc2)
//! outputs: q [N, n_actions] f32, h_new [N, d_h] f32
//! ```
//!
//! One-hots are `Cast(Equal(Unsqueeze(index), Range(0, k)))`, so an index of −1 (the first
//! step) gives a zero row, as in training. Gemm uses `transB = 1` with weights in the runtime's
//! `[out][in]` layout; the GRU weights are reordered from PyTorch's (r, z, n) to ONNX's (z, r, h).

use onnx_protobuf::{
    attribute_proto::AttributeType, tensor_proto::DataType, AttributeProto, GraphProto, Message,
    ModelProto, NodeProto, OperatorSetIdProto, TensorProto, TensorShapeProto, TypeProto,
    ValueInfoProto,
};
use runtime::format::TensorId;

use crate::error::ExportError;
use trainer::deploy::DeployModel;

/// The opset the graph is written against.
pub const OPSET: i64 = 14;
/// ONNX IR version matching [`OPSET`].
pub const IR_VERSION: i64 = 7;

/// Names of the graph's inputs and outputs, in order.
pub const INPUTS: [&str; 4] = ["obs", "last_action", "agent_id", "h"];
/// Output names.
pub const OUTPUTS: [&str; 2] = ["q", "h_new"];

fn float_tensor(name: &str, dims: &[i64], data: Vec<f32>) -> TensorProto {
    let mut t = TensorProto::new();
    t.name = name.to_string();
    t.dims = dims.to_vec();
    t.data_type = DataType::FLOAT as i32;
    t.float_data = data;
    t
}

fn int_tensor(name: &str, dims: &[i64], data: Vec<i64>) -> TensorProto {
    let mut t = TensorProto::new();
    t.name = name.to_string();
    t.dims = dims.to_vec();
    t.data_type = DataType::INT64 as i32;
    t.int64_data = data;
    t
}

fn node(op: &str, inputs: &[&str], outputs: &[&str], attributes: Vec<AttributeProto>) -> NodeProto {
    let mut n = NodeProto::new();
    n.op_type = op.to_string();
    n.name = format!("{}_{}", op, outputs[0]);
    n.input = inputs.iter().map(|s| s.to_string()).collect();
    n.output = outputs.iter().map(|s| s.to_string()).collect();
    n.attribute = attributes;
    n
}

fn int_attr(name: &str, value: i64) -> AttributeProto {
    let mut a = AttributeProto::new();
    a.name = name.to_string();
    a.type_ = AttributeType::INT.into();
    a.i = value;
    a
}

fn value_info(name: &str, elem: DataType, dims: &[Option<i64>]) -> ValueInfoProto {
    let mut shape = TensorShapeProto::new();
    for d in dims {
        let mut dim = onnx_protobuf::tensor_shape_proto::Dimension::new();
        match d {
            Some(v) => dim.set_dim_value(*v),
            None => dim.set_dim_param("N".to_string()),
        }
        shape.dim.push(dim);
    }
    let mut tensor = onnx_protobuf::type_proto::Tensor::new();
    tensor.elem_type = elem as i32;
    tensor.shape = Some(shape).into();
    let mut ty = TypeProto::new();
    ty.set_tensor_type(tensor);
    let mut v = ValueInfoProto::new();
    v.name = name.to_string();
    v.type_ = Some(ty).into();
    v
}

/// Reorders PyTorch's gate blocks (r, z, n) of a `[3H, …]` tensor into ONNX's (z, r, h).
fn pytorch_to_onnx_gates(data: &[f32], hidden: usize) -> Vec<f32> {
    let block = data.len() / 3;
    debug_assert_eq!(block % hidden, 0);
    let (r, rest) = data.split_at(block);
    let (z, n) = rest.split_at(block);
    [z, r, n].concat()
}

/// Builds the ONNX model of `model`'s execution path.
pub fn to_onnx(model: &DeployModel) -> ModelProto {
    let s = model.spec;
    let (d_o, a, n_agents, h, d_e) = (
        s.obs_dim as i64,
        s.n_actions as i64,
        s.n_agents as i64,
        s.d_h as i64,
        s.d_e as i64,
    );
    let f = s.features;
    let mut g = GraphProto::new();
    g.name = "aps_agent".to_string();
    let init = |g: &mut GraphProto, name: &str, dims: &[i64], id: TensorId| {
        g.initializer
            .push(float_tensor(name, dims, model.tensor(id).to_vec()));
    };
    let gemm = |g: &mut GraphProto, x: &str, w: &str, b: &str, out: &str| {
        g.node.push(node(
            "Gemm",
            &[x, w, b],
            &[out],
            vec![int_attr("transB", 1)],
        ));
    };
    let mut concat_inputs: Vec<&str> = vec!["obs"];
    if f.last_action || f.agent_id {
        g.initializer.push(int_tensor("axis1", &[1], vec![1]));
    }
    for (enabled, index, k, range, eq, out) in [
        (
            f.last_action,
            "last_action",
            a,
            "range_actions",
            "eq_last_action",
            "onehot_last_action",
        ),
        (
            f.agent_id,
            "agent_id",
            n_agents,
            "range_agents",
            "eq_agent_id",
            "onehot_agent_id",
        ),
    ] {
        if !enabled {
            continue;
        }
        g.initializer
            .push(int_tensor(range, &[1, k], (0..k).collect()));
        let unsq = format!("{index}_col");
        g.node.push(node(
            "Unsqueeze",
            &[index, "axis1"],
            &[unsq.as_str()],
            vec![],
        ));
        g.node
            .push(node("Equal", &[unsq.as_str(), range], &[eq], vec![]));
        g.node.push(node(
            "Cast",
            &[eq],
            &[out],
            vec![int_attr("to", DataType::FLOAT as i64)],
        ));
        concat_inputs.push(out);
    }
    if f.intention_encoder {
        init(
            &mut g,
            "f_xi.weight",
            &[d_e, d_o],
            TensorId::InputEncoderWeight,
        );
        init(&mut g, "f_xi.bias", &[d_e], TensorId::InputEncoderBias);
        init(
            &mut g,
            "f_phi.weight",
            &[d_e, d_e],
            TensorId::IntentionWeight,
        );
        init(&mut g, "f_phi.bias", &[d_e], TensorId::IntentionBias);
        gemm(&mut g, "obs", "f_xi.weight", "f_xi.bias", "obs_embedding");
        g.node.push(node(
            "Relu",
            &["obs_embedding"],
            &["obs_embedding_relu"],
            vec![],
        ));
        gemm(
            &mut g,
            "obs_embedding_relu",
            "f_phi.weight",
            "f_phi.bias",
            "intention",
        );
        concat_inputs.push("intention");
    }
    g.node.push(node(
        "Concat",
        &concat_inputs,
        &["x"],
        vec![int_attr("axis", 1)],
    ));
    let d_x = model.tensor(TensorId::Fc1Weight).len() as i64 / h.max(1);
    init(&mut g, "fc1.weight", &[h, d_x], TensorId::Fc1Weight);
    init(&mut g, "fc1.bias", &[h], TensorId::Fc1Bias);
    gemm(&mut g, "x", "fc1.weight", "fc1.bias", "fc1_out");
    g.node.push(node("Relu", &["fc1_out"], &["y"], vec![]));

    // GRU over a sequence of length 1: X [1, N, d_h], initial_h [1, N, d_h].
    let hu = h as usize;
    g.initializer.push(int_tensor("axis0", &[1], vec![0]));
    g.initializer.push(float_tensor(
        "gru.W",
        &[1, 3 * h, h],
        pytorch_to_onnx_gates(model.tensor(TensorId::GruWeightIh), hu),
    ));
    g.initializer.push(float_tensor(
        "gru.R",
        &[1, 3 * h, h],
        pytorch_to_onnx_gates(model.tensor(TensorId::GruWeightHh), hu),
    ));
    let bias = [
        pytorch_to_onnx_gates(model.tensor(TensorId::GruBiasIh), hu),
        pytorch_to_onnx_gates(model.tensor(TensorId::GruBiasHh), hu),
    ]
    .concat();
    g.initializer.push(float_tensor("gru.B", &[1, 6 * h], bias));
    g.node
        .push(node("Unsqueeze", &["y", "axis0"], &["gru_x"], vec![]));
    g.node
        .push(node("Unsqueeze", &["h", "axis0"], &["gru_h0"], vec![]));
    g.node.push(node(
        "GRU",
        &["gru_x", "gru.W", "gru.R", "gru.B", "", "gru_h0"],
        &["gru_y", "gru_h1"],
        vec![
            int_attr("hidden_size", h),
            int_attr("linear_before_reset", 1),
        ],
    ));
    g.node
        .push(node("Squeeze", &["gru_h1", "axis0"], &["h_new"], vec![]));
    init(&mut g, "fc2.weight", &[a, h], TensorId::Fc2Weight);
    init(&mut g, "fc2.bias", &[a], TensorId::Fc2Bias);
    gemm(&mut g, "h_new", "fc2.weight", "fc2.bias", "q");

    g.input = vec![
        value_info("obs", DataType::FLOAT, &[None, Some(d_o)]),
        value_info("last_action", DataType::INT64, &[None]),
        value_info("agent_id", DataType::INT64, &[None]),
        value_info("h", DataType::FLOAT, &[None, Some(h)]),
    ];
    // Inputs a graph does not use are still declared so callers can feed all four always.
    g.output = vec![
        value_info("q", DataType::FLOAT, &[None, Some(a)]),
        value_info("h_new", DataType::FLOAT, &[None, Some(h)]),
    ];
    let mut m = ModelProto::new();
    m.ir_version = IR_VERSION;
    m.producer_name = "aps-export".to_string();
    m.producer_version = env!("CARGO_PKG_VERSION").to_string();
    m.doc_string = format!(
        "APS agent: obs {d_o}, actions {a}, agents {n_agents}, d_h {h}, d_e {d_e}, last_action {}, agent_id {}, intention_encoder {}",
        f.last_action, f.agent_id, f.intention_encoder
    );
    let mut opset = OperatorSetIdProto::new();
    opset.version = OPSET;
    m.opset_import = vec![opset];
    m.graph = Some(g).into();
    m
}

/// Serialises [`to_onnx`] to bytes.
pub fn to_onnx_bytes(model: &DeployModel) -> Result<Vec<u8>, ExportError> {
    Ok(to_onnx(model).write_to_bytes()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gates_are_reordered_z_r_h() {
        // Blocks r = [1, 1], z = [2, 2], n = [3, 3] (H = 2).
        let v = pytorch_to_onnx_gates(&[1., 1., 2., 2., 3., 3.], 2);
        assert_eq!(v, vec![2., 2., 1., 1., 3., 3.]);
    }

    #[test]
    fn the_graph_declares_gru_with_linear_before_reset() {
        for encoder in [false, true] {
            let s = crate::tests::spec(encoder);
            let model = DeployModel {
                spec: s,
                tensors: runtime::testing::random_tensors(&s, 1),
            };
            let m = to_onnx(&model);
            let g = m.graph.as_ref().unwrap();
            let gru = g.node.iter().find(|n| n.op_type == "GRU").unwrap();
            let lbr = gru
                .attribute
                .iter()
                .find(|a| a.name == "linear_before_reset");
            assert_eq!(lbr.map(|a| a.i), Some(1));
            assert_eq!(g.node.iter().any(|n| n.output[0] == "intention"), encoder);
            let bytes = to_onnx_bytes(&model).unwrap();
            let back = ModelProto::parse_from_bytes(&bytes).unwrap();
            assert_eq!(back.graph.node.len(), g.node.len());
        }
    }
}
