//! The actor as an ONNX model (`genepi export --onnx`), for runtimes other than genepi's.
//!
//! Input `observation`: float `[batch, 11]`, the features of the policy's layout in order
//! ([`genepi_sim::Layout::features`]; build them with `genepi_sim::observe`, or the Python package's
//! `genepi.observe`). Output `acceleration`: float `[batch, 1]` in m/s², `tanh(D2RL(observation)) ×
//! max_acceleration` — the same number the `Policy.Act` service answers before its safety envelope. The
//! graph: `h1 = act(obs·W1 + b1)`, `h_k = act(Concat(h_{k−1}, obs)·W_k + b_k)`, `out = h_L·W_o + b_o`;
//! weights are stored `[in, out]`, so no transpose is needed. `act` is `Relu`, or for a monotone actor the
//! mix of [`crate::ops::Activation::Mixed`]: `Relu(x)·m₀ + Min(x, 0)·m₁ + Clip(x, −1, 1)·m₂` with constant
//! 0/1 masks that pick each unit's group.
//!
//! The safety envelope needs the physical gap and speeds, which the observation does not carry, so the
//! graph leaves it out; a policy that drives with it says so in the metadata (`genepi.safety_envelope`)
//! and `genepi export` prints it.
//!
//! Only the messages and fields the model needs are written, with their field numbers from ONNX's
//! `onnx/onnx.proto` (IR version 8, default-domain operator set 17).

use crate::TrainingInfo;
use crate::error::{Error, Result};
use crate::ops::{Activation, unit_kind};
use crate::set::PolicySet;
use candle_core::Tensor;
use prost::Message;

/// The ONNX IR version written (ONNX 1.10 and later read it).
pub const IR_VERSION: i64 = 8;
/// The default-domain operator set imported.
pub const OPSET: i64 = 17;
/// Name of the graph's input.
pub const INPUT: &str = "observation";
/// Name of the graph's output.
pub const OUTPUT: &str = "acceleration";

/// `onnx.ModelProto`.
#[derive(Clone, PartialEq, Message)]
pub struct ModelProto {
    /// IR version.
    #[prost(int64, tag = "1")]
    pub ir_version: i64,
    /// Producer.
    #[prost(string, tag = "2")]
    pub producer_name: String,
    /// Producer version.
    #[prost(string, tag = "3")]
    pub producer_version: String,
    /// Documentation.
    #[prost(string, tag = "6")]
    pub doc_string: String,
    /// The graph.
    #[prost(message, optional, tag = "7")]
    pub graph: Option<GraphProto>,
    /// Operator sets.
    #[prost(message, repeated, tag = "8")]
    pub opset_import: Vec<OperatorSetIdProto>,
    /// Key–value metadata.
    #[prost(message, repeated, tag = "14")]
    pub metadata_props: Vec<StringStringEntryProto>,
}

/// `onnx.OperatorSetIdProto`.
#[derive(Clone, PartialEq, Message)]
pub struct OperatorSetIdProto {
    /// Empty: the default domain.
    #[prost(string, tag = "1")]
    pub domain: String,
    /// Version.
    #[prost(int64, tag = "2")]
    pub version: i64,
}

/// `onnx.StringStringEntryProto`.
#[derive(Clone, PartialEq, Message)]
pub struct StringStringEntryProto {
    /// Key.
    #[prost(string, tag = "1")]
    pub key: String,
    /// Value.
    #[prost(string, tag = "2")]
    pub value: String,
}

/// `onnx.GraphProto`.
#[derive(Clone, PartialEq, Message)]
pub struct GraphProto {
    /// Nodes, in topological order.
    #[prost(message, repeated, tag = "1")]
    pub node: Vec<NodeProto>,
    /// Name.
    #[prost(string, tag = "2")]
    pub name: String,
    /// Constant tensors (the weights).
    #[prost(message, repeated, tag = "5")]
    pub initializer: Vec<TensorProto>,
    /// Inputs.
    #[prost(message, repeated, tag = "11")]
    pub input: Vec<ValueInfoProto>,
    /// Outputs.
    #[prost(message, repeated, tag = "12")]
    pub output: Vec<ValueInfoProto>,
}

/// `onnx.NodeProto`.
#[derive(Clone, PartialEq, Message)]
pub struct NodeProto {
    /// Input value names.
    #[prost(string, repeated, tag = "1")]
    pub input: Vec<String>,
    /// Output value names.
    #[prost(string, repeated, tag = "2")]
    pub output: Vec<String>,
    /// Node name.
    #[prost(string, tag = "3")]
    pub name: String,
    /// Operator.
    #[prost(string, tag = "4")]
    pub op_type: String,
    /// Attributes.
    #[prost(message, repeated, tag = "5")]
    pub attribute: Vec<AttributeProto>,
}

/// `onnx.AttributeProto` (integer attributes only).
#[derive(Clone, PartialEq, Message)]
pub struct AttributeProto {
    /// Name.
    #[prost(string, tag = "1")]
    pub name: String,
    /// Integer value.
    #[prost(int64, tag = "3")]
    pub i: i64,
    /// `AttributeProto.AttributeType`: 2 is INT.
    #[prost(int32, tag = "20")]
    pub r#type: i32,
}

/// `onnx.TensorProto` (float tensors).
#[derive(Clone, PartialEq, Message)]
pub struct TensorProto {
    /// Shape.
    #[prost(int64, repeated, tag = "1")]
    pub dims: Vec<i64>,
    /// `TensorProto.DataType`: 1 is FLOAT.
    #[prost(int32, tag = "2")]
    pub data_type: i32,
    /// Values, row-major.
    #[prost(float, repeated, tag = "4")]
    pub float_data: Vec<f32>,
    /// Name.
    #[prost(string, tag = "8")]
    pub name: String,
}

/// `onnx.ValueInfoProto`.
#[derive(Clone, PartialEq, Message)]
pub struct ValueInfoProto {
    /// Name.
    #[prost(string, tag = "1")]
    pub name: String,
    /// Type.
    #[prost(message, optional, tag = "2")]
    pub r#type: Option<TypeProto>,
}

/// `onnx.TypeProto` (tensor types).
#[derive(Clone, PartialEq, Message)]
pub struct TypeProto {
    /// `TypeProto.tensor_type`.
    #[prost(message, optional, tag = "1")]
    pub tensor_type: Option<TensorTypeProto>,
}

/// `onnx.TypeProto.Tensor`.
#[derive(Clone, PartialEq, Message)]
pub struct TensorTypeProto {
    /// Element type (1: FLOAT).
    #[prost(int32, tag = "1")]
    pub elem_type: i32,
    /// Shape.
    #[prost(message, optional, tag = "2")]
    pub shape: Option<TensorShapeProto>,
}

/// `onnx.TensorShapeProto`.
#[derive(Clone, PartialEq, Message)]
pub struct TensorShapeProto {
    /// Dimensions.
    #[prost(message, repeated, tag = "1")]
    pub dim: Vec<Dimension>,
}

/// `onnx.TensorShapeProto.Dimension`: a fixed size or a named, free one.
#[derive(Clone, PartialEq, Message)]
pub struct Dimension {
    /// Fixed size.
    #[prost(int64, optional, tag = "1")]
    pub dim_value: Option<i64>,
    /// Name of a free size.
    #[prost(string, optional, tag = "2")]
    pub dim_param: Option<String>,
}

const FLOAT: i32 = 1;
const ATTRIBUTE_INT: i32 = 2;

fn tensor(name: &str, t: &Tensor) -> Result<TensorProto> {
    Ok(TensorProto {
        dims: t.dims().iter().map(|&d| d as i64).collect(),
        data_type: FLOAT,
        float_data: t.flatten_all()?.to_vec1::<f32>()?,
        name: name.to_owned(),
    })
}

fn value(name: &str, cols: i64) -> ValueInfoProto {
    let dim = vec![
        Dimension { dim_value: None, dim_param: Some("batch".into()) },
        Dimension { dim_value: Some(cols), dim_param: None },
    ];
    ValueInfoProto {
        name: name.to_owned(),
        r#type: Some(TypeProto {
            tensor_type: Some(TensorTypeProto { elem_type: FLOAT, shape: Some(TensorShapeProto { dim }) }),
        }),
    }
}

/// The masks of the three unit groups of a mixed activation.
const MASKS: [&str; 3] = ["mask_convex", "mask_concave", "mask_saturated"];

/// `out = Relu(x)·m₀ + Min(x, 0)·m₁ + Clip(x, −1, 1)·m₂`.
fn mixed_nodes(nodes: &mut Vec<NodeProto>, x: &str, out: &str) {
    let part = |p: &str| format!("{out}.{p}");
    nodes.push(node("Relu", &[x], &part("convex")));
    nodes.push(node("Min", &[x, "zero"], &part("concave")));
    nodes.push(node("Clip", &[x, "minus_one", "one"], &part("saturated")));
    for (p, m) in ["convex", "concave", "saturated"].iter().zip(MASKS) {
        nodes.push(node("Mul", &[&part(p), m], &part(&format!("{p}.masked"))));
    }
    nodes.push(node("Add", &[&part("convex.masked"), &part("concave.masked")], &part("sum")));
    nodes.push(node("Add", &[&part("sum"), &part("saturated.masked")], out));
}

fn node(op: &str, inputs: &[&str], output: &str) -> NodeProto {
    NodeProto {
        input: inputs.iter().map(|s| (*s).to_owned()).collect(),
        output: vec![output.to_owned()],
        name: output.to_owned(),
        op_type: op.to_owned(),
        attribute: Vec::new(),
    }
}

/// The actor that drives agent `agent` of `set` as an ONNX model; `training` gives the acceleration
/// scale (the set's own when it has one). `metadata` is added to the model's metadata properties.
pub fn export(set: &PolicySet, agent: usize, training: &TrainingInfo, metadata: &[(&str, String)]) -> Result<Vec<u8>> {
    if agent >= set.agents() {
        return Err(Error::Input(format!("agent {agent} is outside this set's {} agents", set.agents())));
    }
    let k = set.sharing().policy_of(agent);
    let cfg = set.config();
    let obs_dim = cfg.observation_dim as i64;
    let net = set.actor(k).dense();
    let mut init = Vec::new();
    let mut nodes = Vec::new();
    let mut h = String::new();
    for (i, l) in net.hidden().iter().enumerate() {
        let (w, b) = (format!("l{}.weight", i + 1), format!("l{}.bias", i + 1));
        init.push(tensor(&w, &l.weight)?);
        init.push(tensor(&b, &l.bias)?);
        let x = if i == 0 {
            INPUT.to_owned()
        } else {
            let cat = format!("l{}.input", i + 1);
            let mut c = node("Concat", &[&h, INPUT], &cat);
            c.attribute.push(AttributeProto { name: "axis".into(), i: 1, r#type: ATTRIBUTE_INT });
            nodes.push(c);
            cat
        };
        let (mm, add, out) = (format!("l{}.matmul", i + 1), format!("l{}.add", i + 1), format!("h{}", i + 1));
        nodes.push(node("MatMul", &[&x, &w], &mm));
        nodes.push(node("Add", &[&mm, &b], &add));
        match net.activation() {
            Activation::Mixed => mixed_nodes(&mut nodes, &add, &out),
            _ => nodes.push(node("Relu", &[&add], &out)),
        }
        h = out;
    }
    if net.activation() == Activation::Mixed {
        let width = cfg.hidden;
        for (kind, name) in MASKS.iter().enumerate() {
            let m: Vec<f32> = (0..width).map(|j| (unit_kind(j, width) == kind) as u8 as f32).collect();
            init.push(tensor(name, &Tensor::from_vec(m, width, set.device())?)?);
        }
        init.push(tensor("zero", &Tensor::new(0f32, set.device())?)?);
        init.push(tensor("minus_one", &Tensor::new(-1f32, set.device())?)?);
        init.push(tensor("one", &Tensor::new(1f32, set.device())?)?);
    }
    init.push(tensor("out.weight", &net.output().weight)?);
    init.push(tensor("out.bias", &net.output().bias)?);
    let scale = Tensor::new(&[training.max_acceleration], set.device())?;
    init.push(tensor("max_acceleration", &scale)?);
    nodes.push(node("MatMul", &[&h, "out.weight"], "out.matmul"));
    nodes.push(node("Add", &["out.matmul", "out.bias"], "out.pre_tanh"));
    nodes.push(node("Tanh", &["out.pre_tanh"], "action"));
    nodes.push(node("Mul", &["action", "max_acceleration"], OUTPUT));
    let features: Vec<String> = set.layout().features().iter().map(|(n, s)| format!("{n}: {s}")).collect();
    let envelope = match set.envelope() {
        Some(e) => format!(
            "not in this graph: the policy drives with the safety envelope (leader braking {} m/s^2, standstill \
             margin {} m); apply acceleration = min(acceleration, a_safe) as docs/DRIVING.md gives it",
            e.leader_deceleration, e.margin_m
        ),
        None => "off: the policy drives without the safety envelope".to_owned(),
    };
    let mut props = vec![
        ("genepi.policy_version", set.version.to_string()),
        ("genepi.learner_step", set.learner_step.to_string()),
        ("genepi.sharing", set.sharing().to_string()),
        ("genepi.agent", agent.to_string()),
        ("genepi.training_scenario", training.scenario.clone()),
        ("genepi.speed_limit", training.speed_limit.to_string()),
        ("genepi.max_acceleration", training.max_acceleration.to_string()),
        ("genepi.decision_interval_s", training.decision_interval_s.to_string()),
        ("genepi.observation_layout", set.layout().number().to_string()),
        ("genepi.observation", features.join("\n")),
        ("genepi.monotone_inputs", format!("{:?}", cfg.monotone_inputs)),
        ("genepi.safety_envelope", envelope),
    ];
    if let Some(b) = &set.build {
        props.push(("genepi.trained_by", format!("genepi {} (commit {})", b.genepi_version, b.git_commit)));
    }
    props.extend(metadata.iter().map(|(k, v)| (*k, v.clone())));
    let graph = GraphProto {
        node: nodes,
        name: "genepi_actor".into(),
        initializer: init,
        input: vec![value(INPUT, obs_dim)],
        output: vec![value(OUTPUT, cfg.action_dim as i64)],
    };
    let model = ModelProto {
        ir_version: IR_VERSION,
        producer_name: "genepi".into(),
        producer_version: crate::build::description().into(),
        doc_string: format!(
            "The genepi actor ({} sharing, policy {k} of agent {agent}): {INPUT} [batch, {obs_dim}] -> {OUTPUT} [batch, 1] in m/s^2",
            set.sharing()
        ),
        graph: Some(graph),
        opset_import: vec![OperatorSetIdProto { domain: String::new(), version: OPSET }],
        metadata_props: props
            .into_iter()
            .map(|(k, v)| StringStringEntryProto { key: k.to_owned(), value: v })
            .collect(),
    };
    Ok(model.encode_to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{NetworkConfig, Sharing};
    use candle_core::Device;
    use std::collections::HashMap;

    /// Runs the exported graph with a tiny interpreter of the five operators it uses (row-major
    /// matrices), so that the file is checked without an ONNX runtime (the Python tests check it with
    /// onnxruntime too).
    fn run(model: &ModelProto, obs: &[f32], n: usize) -> Vec<f32> {
        let g = model.graph.as_ref().unwrap();
        let mut v: HashMap<String, (Vec<f32>, usize, usize)> = HashMap::new();
        for t in &g.initializer {
            let (r, c) = match t.dims[..] {
                [] => (1, 1),
                [c] => (1, c as usize),
                [r, c] => (r as usize, c as usize),
                _ => panic!("{:?}", t.dims),
            };
            v.insert(t.name.clone(), (t.float_data.clone(), r, c));
        }
        v.insert(INPUT.into(), (obs.to_vec(), n, obs.len() / n));
        for nd in &g.node {
            let a = v[&nd.input[0]].clone();
            let out = match nd.op_type.as_str() {
                "MatMul" => {
                    let b = &v[&nd.input[1]];
                    assert_eq!(a.2, b.1);
                    let mut o = vec![0.0; a.1 * b.2];
                    for i in 0..a.1 {
                        for k in 0..a.2 {
                            for j in 0..b.2 {
                                o[i * b.2 + j] += a.0[i * a.2 + k] * b.0[k * b.2 + j];
                            }
                        }
                    }
                    (o, a.1, b.2)
                }
                "Add" | "Mul" => {
                    let b = &v[&nd.input[1]];
                    let f = |x: f32, y: f32| if nd.op_type == "Add" { x + y } else { x * y };
                    let same = b.0.len() == a.0.len();
                    let o = (0..a.0.len())
                        .map(|i| f(a.0[i], if same { b.0[i] } else { b.0[(i % a.2) % b.0.len()] }))
                        .collect();
                    (o, a.1, a.2)
                }
                "Relu" => (a.0.iter().map(|x| x.max(0.0)).collect(), a.1, a.2),
                "Min" => {
                    let b = v[&nd.input[1]].0[0];
                    (a.0.iter().map(|x| x.min(b)).collect(), a.1, a.2)
                }
                "Clip" => {
                    let (lo, hi) = (v[&nd.input[1]].0[0], v[&nd.input[2]].0[0]);
                    (a.0.iter().map(|x| x.clamp(lo, hi)).collect(), a.1, a.2)
                }
                "Tanh" => (a.0.iter().map(|x| x.tanh()).collect(), a.1, a.2),
                "Concat" => {
                    let b = &v[&nd.input[1]];
                    assert_eq!(nd.attribute[0].i, 1);
                    let mut o = Vec::new();
                    for i in 0..a.1 {
                        o.extend_from_slice(&a.0[i * a.2..(i + 1) * a.2]);
                        o.extend_from_slice(&b.0[i * b.2..(i + 1) * b.2]);
                    }
                    (o, a.1, a.2 + b.2)
                }
                op => panic!("unexpected operator {op}"),
            };
            v.insert(nd.output[0].clone(), out);
        }
        v.remove(&g.output[0].name).unwrap().0
    }

    #[test]
    fn the_exported_graph_computes_what_the_actor_computes() {
        let dev = Device::Cpu;
        let paper = NetworkConfig { monotone_inputs: vec![], ..Default::default() };
        // Larger output weights than at initialisation, so that every unit group shows in the answer.
        let loud = NetworkConfig { actor_output_init: 0.3, hidden: 12, ..Default::default() };
        for (sharing, cfg) in
            [(Sharing::Shared, NetworkConfig::default()), (Sharing::Individual, paper), (Sharing::Shared, loud)]
        {
            let set = PolicySet::init(&cfg, sharing, 3, 7, &dev).unwrap();
            let training = crate::service::default_training();
            let n = 5;
            let obs: Vec<f32> = (0..n * 11).map(|i| ((i * 37 % 23) as f32 / 11.0) - 1.0).collect();
            for agent in 0..3 {
                let bytes = export(&set, agent, &training, &[("genepi.source", "test".into())]).unwrap();
                let model = ModelProto::decode(&bytes[..]).unwrap();
                assert_eq!((model.ir_version, model.opset_import[0].version), (IR_VERSION, OPSET));
                let got = run(&model, &obs, n);
                let mut want = vec![0.0; n];
                set.act(&obs, &vec![agent as u32; n], &mut want).unwrap();
                for (g, w) in got.iter().zip(&want) {
                    assert!((g - w * training.max_acceleration).abs() < 1e-4, "{sharing}: {g} vs {w}");
                }
                let meta: HashMap<&str, &str> =
                    model.metadata_props.iter().map(|p| (p.key.as_str(), p.value.as_str())).collect();
                assert_eq!(meta["genepi.agent"], agent.to_string());
                assert_eq!(meta["genepi.source"], "test");
                assert!(meta["genepi.observation"].starts_with("speed: speed / speed_limit"));
                assert!(meta["genepi.safety_envelope"].starts_with("off"), "{}", meta["genepi.safety_envelope"]);
            }
            assert!(export(&set, 3, &training, &[]).unwrap_err().to_string().contains("outside"));
        }
    }
}
