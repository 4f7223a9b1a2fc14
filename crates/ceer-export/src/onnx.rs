//! ONNX export of a deterministic policy, written with `prost` from the few `onnx.proto3`
//! messages it needs (field numbers as in the ONNX repository's `onnx/onnx.proto3`).
//!
//! The graph: one input `obs` `[N, D]` f32 → `Gemm` (+ `Elu`) per layer → one output `action`
//! `[N, A]` f32. The observation normaliser `x_n = (x − μ) ⊙ s`, `s = 1 / (σ + eps)` (no
//! clipping: see `RunningNorm::normalize`) is folded into the first layer:
//! `W' = diag(s)·W` (W is `[in, out]`), `b' = b − μᵀ·W'`, computed in f64 and rounded once.
//!
//! [`evaluate`] reads such a file back and runs it with a small interpreter of exactly these
//! operators (`Gemm`, `Elu`, `Clip`, `Identity`): a check that the file says what was meant, not
//! an independent runtime (the tract test and `scripts/check_bundle_onnxruntime.py` are those).

use std::collections::HashMap;
use std::path::Path;

use ceer_learn::DeterministicPolicy;
use ceer_learn::fused::DenseMlp;
use ceer_learn::normalizer::RunningNorm;
use prost::Message;

use crate::error::{ExportError, Result};

/// The opset the graph is written against.
pub const OPSET: i64 = 17;
/// The IR version of opset 17 (ONNX 1.12).
pub const IR_VERSION: i64 = 8;
/// `TensorProto.DataType.FLOAT`.
const FLOAT: i32 = 1;
/// `AttributeProto.AttributeType.FLOAT`.
const ATTR_FLOAT: i32 = 1;
/// `AttributeProto.AttributeType.INT`.
const ATTR_INT: i32 = 2;

/// `ModelProto`.
#[derive(Clone, PartialEq, Message)]
pub struct ModelProto {
    /// IR version.
    #[prost(int64, tag = "1")]
    pub ir_version: i64,
    /// Producer name.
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

/// `OperatorSetIdProto`.
#[derive(Clone, PartialEq, Message)]
pub struct OperatorSetIdProto {
    /// Domain ("" = ai.onnx).
    #[prost(string, tag = "1")]
    pub domain: String,
    /// Opset version.
    #[prost(int64, tag = "2")]
    pub version: i64,
}

/// `StringStringEntryProto`.
#[derive(Clone, PartialEq, Message)]
pub struct StringStringEntryProto {
    /// Key.
    #[prost(string, tag = "1")]
    pub key: String,
    /// Value.
    #[prost(string, tag = "2")]
    pub value: String,
}

/// `GraphProto`.
#[derive(Clone, PartialEq, Message)]
pub struct GraphProto {
    /// Nodes in topological order.
    #[prost(message, repeated, tag = "1")]
    pub node: Vec<NodeProto>,
    /// Graph name.
    #[prost(string, tag = "2")]
    pub name: String,
    /// Constant tensors.
    #[prost(message, repeated, tag = "5")]
    pub initializer: Vec<TensorProto>,
    /// Documentation.
    #[prost(string, tag = "10")]
    pub doc_string: String,
    /// Inputs.
    #[prost(message, repeated, tag = "11")]
    pub input: Vec<ValueInfoProto>,
    /// Outputs.
    #[prost(message, repeated, tag = "12")]
    pub output: Vec<ValueInfoProto>,
}

/// `NodeProto`.
#[derive(Clone, PartialEq, Message)]
pub struct NodeProto {
    /// Input names.
    #[prost(string, repeated, tag = "1")]
    pub input: Vec<String>,
    /// Output names.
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

/// `AttributeProto` (float and int attributes only).
#[derive(Clone, PartialEq, Message)]
pub struct AttributeProto {
    /// Name.
    #[prost(string, tag = "1")]
    pub name: String,
    /// Float value.
    #[prost(float, tag = "2")]
    pub f: f32,
    /// Int value.
    #[prost(int64, tag = "3")]
    pub i: i64,
    /// `AttributeType`.
    #[prost(int32, tag = "20")]
    pub r#type: i32,
}

/// `TensorProto` (raw little-endian data).
#[derive(Clone, PartialEq, Message)]
pub struct TensorProto {
    /// Shape.
    #[prost(int64, repeated, tag = "1")]
    pub dims: Vec<i64>,
    /// `DataType`.
    #[prost(int32, tag = "2")]
    pub data_type: i32,
    /// Values as `float_data` (readers of other producers' files).
    #[prost(float, repeated, tag = "4")]
    pub float_data: Vec<f32>,
    /// Name.
    #[prost(string, tag = "8")]
    pub name: String,
    /// Little-endian bytes.
    #[prost(bytes = "vec", tag = "9")]
    pub raw_data: Vec<u8>,
}

/// `ValueInfoProto`.
#[derive(Clone, PartialEq, Message)]
pub struct ValueInfoProto {
    /// Name.
    #[prost(string, tag = "1")]
    pub name: String,
    /// Type.
    #[prost(message, optional, tag = "2")]
    pub r#type: Option<TypeProto>,
}

/// `TypeProto` (its `oneof value` holds only `tensor_type`, which is wire-identical to an
/// optional field).
#[derive(Clone, PartialEq, Message)]
pub struct TypeProto {
    /// A tensor type.
    #[prost(message, optional, tag = "1")]
    pub tensor_type: Option<TensorTypeProto>,
}

/// `TypeProto.Tensor`.
#[derive(Clone, PartialEq, Message)]
pub struct TensorTypeProto {
    /// Element type.
    #[prost(int32, tag = "1")]
    pub elem_type: i32,
    /// Shape.
    #[prost(message, optional, tag = "2")]
    pub shape: Option<TensorShapeProto>,
}

/// `TensorShapeProto`.
#[derive(Clone, PartialEq, Message)]
pub struct TensorShapeProto {
    /// Dimensions.
    #[prost(message, repeated, tag = "1")]
    pub dim: Vec<Dimension>,
}

/// `TensorShapeProto.Dimension` (`oneof value` as two optional fields).
#[derive(Clone, PartialEq, Message)]
pub struct Dimension {
    /// A fixed size.
    #[prost(int64, optional, tag = "1")]
    pub dim_value: Option<i64>,
    /// A symbolic size.
    #[prost(string, optional, tag = "2")]
    pub dim_param: Option<String>,
}

/// The first layer with the normaliser folded in (`W' = diag(s)·W`, s = gain / (σ + ε), `b' = b − μᵀ·W'`); the
/// network unchanged without a normaliser or before it has seen data.
pub fn fold_normalizer(mlp: &DenseMlp, norm: Option<&RunningNorm>) -> DenseMlp {
    let mut out = mlp.clone();
    let Some(norm) = norm.filter(|n| n.count > 0.0) else {
        return out;
    };
    let d_out = mlp.dims[1];
    let scale = norm.scales().into_iter();
    let mut bias: Vec<f64> = mlp.biases[0].iter().map(|&b| b as f64).collect();
    let rows = out.weights[0]
        .chunks_mut(d_out)
        .zip(mlp.weights[0].chunks(d_out));
    for ((row_out, row), (s, mu)) in rows.zip(scale.zip(&norm.mean)) {
        for ((w_out, &w), b) in row_out.iter_mut().zip(row).zip(bias.iter_mut()) {
            let folded = w as f64 * s;
            *w_out = folded as f32;
            *b -= folded * mu;
        }
    }
    out.biases[0] = bias.iter().map(|&b| b as f32).collect();
    out
}

fn attr_f(name: &str, f: f32) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        f,
        i: 0,
        r#type: ATTR_FLOAT,
    }
}

fn attr_i(name: &str, i: i64) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        f: 0.0,
        i,
        r#type: ATTR_INT,
    }
}

fn initializer(name: &str, dims: &[usize], values: &[f32]) -> TensorProto {
    TensorProto {
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: FLOAT,
        float_data: Vec::new(),
        name: name.into(),
        raw_data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
    }
}

fn value_info(name: &str, width: usize) -> ValueInfoProto {
    let dim = vec![
        Dimension {
            dim_value: None,
            dim_param: Some("N".into()),
        },
        Dimension {
            dim_value: Some(width as i64),
            dim_param: None,
        },
    ];
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            tensor_type: Some(TensorTypeProto {
                elem_type: FLOAT,
                shape: Some(TensorShapeProto { dim }),
            }),
        }),
    }
}

fn node(
    op: &str,
    name: String,
    input: Vec<String>,
    output: String,
    attrs: Vec<AttributeProto>,
) -> NodeProto {
    NodeProto {
        input,
        output: vec![output],
        name,
        op_type: op.into(),
        attribute: attrs,
    }
}

/// The graph of an MLP (already folded): `obs` → (Gemm, Elu)… → Gemm → `action`.
fn graph(mlp: &DenseMlp, name: &str) -> GraphProto {
    let mut g = GraphProto {
        name: name.into(),
        input: vec![value_info("obs", mlp.input_dim())],
        output: vec![value_info("action", mlp.output_dim())],
        ..Default::default()
    };
    let last = mlp.num_layers() - 1;
    let mut x = "obs".to_string();
    for l in 0..mlp.num_layers() {
        let (w, b) = (format!("layers.{l}.weight"), format!("layers.{l}.bias"));
        g.initializer.push(initializer(
            &w,
            &[mlp.dims[l], mlp.dims[l + 1]],
            &mlp.weights[l],
        ));
        g.initializer
            .push(initializer(&b, &[mlp.dims[l + 1]], &mlp.biases[l]));
        let y = if l == last {
            "action".into()
        } else {
            format!("gemm{l}")
        };
        g.node.push(node(
            "Gemm",
            format!("gemm{l}"),
            vec![x, w, b],
            y.clone(),
            vec![
                attr_f("alpha", 1.0),
                attr_f("beta", 1.0),
                attr_i("transB", 0),
            ],
        ));
        x = y;
        if l < last {
            let y = format!("elu{l}");
            g.node.push(node(
                "Elu",
                y.clone(),
                vec![x],
                y.clone(),
                vec![attr_f("alpha", 1.0)],
            ));
            x = y;
        }
    }
    g
}

/// The ONNX file of a deterministic policy (normaliser folded in), with `metadata` as
/// `metadata_props`.
pub fn policy_to_onnx(
    policy: &DeterministicPolicy,
    name: &str,
    metadata: &[(String, String)],
) -> Vec<u8> {
    let mlp = fold_normalizer(&policy.mean, policy.obs_norm.as_ref());
    let model = ModelProto {
        ir_version: IR_VERSION,
        producer_name: "ceer".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        doc_string: format!(
            "{name}: mean action of the trained actor; obs [N, {}] raw (un-normalised) observation, \
             action [N, {}]; the observation normaliser is folded into the first Gemm",
            mlp.input_dim(),
            mlp.output_dim()
        ),
        graph: Some(graph(&mlp, name)),
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
        }],
        metadata_props: metadata
            .iter()
            .map(|(k, v)| StringStringEntryProto {
                key: k.clone(),
                value: v.clone(),
            })
            .collect(),
    };
    model.encode_to_vec()
}

/// A decoded ONNX model of this module's operator subset, ready to run.
#[derive(Debug, Clone)]
pub struct OnnxNet {
    model: ModelProto,
    consts: HashMap<String, (Vec<usize>, Vec<f32>)>,
    /// Input width `D` of `obs`.
    pub input_dim: usize,
    /// Output width `A` of `action`.
    pub output_dim: usize,
}

fn tensor_values(t: &TensorProto) -> std::result::Result<(Vec<usize>, Vec<f32>), String> {
    if t.data_type != FLOAT {
        return Err(format!("initializer {} is not float", t.name));
    }
    let dims: Vec<usize> = t.dims.iter().map(|&d| d as usize).collect();
    let values: Vec<f32> = if t.raw_data.is_empty() {
        t.float_data.clone()
    } else {
        t.raw_data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect()
    };
    if values.len() != dims.iter().product::<usize>() {
        return Err(format!(
            "initializer {} has {} values for shape {dims:?}",
            t.name,
            values.len()
        ));
    }
    Ok((dims, values))
}

fn io_width(v: &[ValueInfoProto], name: &str) -> std::result::Result<usize, String> {
    let info = match v {
        [one] if one.name == name => one,
        _ => return Err(format!("the graph must have exactly one {name}")),
    };
    let dims = info
        .r#type
        .as_ref()
        .and_then(|t| t.tensor_type.as_ref())
        .and_then(|t| t.shape.as_ref())
        .map(|s| s.dim.clone())
        .unwrap_or_default();
    match dims.as_slice() {
        [_, d] => d
            .dim_value
            .map(|w| w as usize)
            .ok_or_else(|| format!("{name} has no fixed width")),
        _ => Err(format!("{name} is not a [N, D] tensor")),
    }
}

impl OnnxNet {
    /// Decodes an ONNX file; `path` names it in errors.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self> {
        let bad = |m: String| ExportError::invalid(path, m);
        let model =
            ModelProto::decode(bytes).map_err(|e| bad(format!("not an ONNX model: {e}")))?;
        let g = model.graph.as_ref().ok_or_else(|| bad("no graph".into()))?;
        let input_dim = io_width(&g.input, "obs").map_err(bad)?;
        let output_dim = io_width(&g.output, "action").map_err(bad)?;
        let consts = g
            .initializer
            .iter()
            .map(|t| tensor_values(t).map(|v| (t.name.clone(), v)))
            .collect::<std::result::Result<_, _>>()
            .map_err(bad)?;
        Ok(Self {
            model,
            consts,
            input_dim,
            output_dim,
        })
    }

    /// Reads and decodes an ONNX file.
    pub fn read(path: &Path) -> Result<Self> {
        Self::from_bytes(&crate::error::read(path)?, path)
    }

    /// Runs the graph on `obs` (`[n, input_dim]` row-major); `path` names the file in errors.
    pub fn run(&self, obs: &[f32], path: &Path) -> Result<Vec<f32>> {
        let bad = |m: String| ExportError::invalid(path, m);
        let n = obs.len() / self.input_dim.max(1);
        if obs.len() != n * self.input_dim {
            return Err(bad(format!(
                "{} values are not rows of width {}",
                obs.len(),
                self.input_dim
            )));
        }
        let mut vals: HashMap<String, (usize, Vec<f32>)> = HashMap::new();
        vals.insert("obs".into(), (self.input_dim, obs.to_vec()));
        let g = self.model.graph.as_ref().expect("decoded with a graph");
        for nd in &g.node {
            let out = self
                .run_node(nd, &vals)
                .map_err(|m| bad(format!("node {}: {m}", nd.name)))?;
            vals.insert(nd.output[0].clone(), out);
        }
        let (w, y) = vals
            .remove("action")
            .ok_or_else(|| bad("no node writes action".into()))?;
        if w != self.output_dim {
            return Err(bad(format!(
                "action has width {w}, declared {}",
                self.output_dim
            )));
        }
        Ok(y)
    }

    fn run_node(
        &self,
        nd: &NodeProto,
        vals: &HashMap<String, (usize, Vec<f32>)>,
    ) -> std::result::Result<(usize, Vec<f32>), String> {
        let input = |k: usize| -> std::result::Result<(usize, &[f32]), String> {
            let name = nd.input.get(k).ok_or("missing input")?;
            vals.get(name)
                .map(|(w, v)| (*w, v.as_slice()))
                .ok_or_else(|| format!("unknown value {name}"))
        };
        let attr_f = |name: &str, default: f32| {
            nd.attribute
                .iter()
                .find(|a| a.name == name)
                .map_or(default, |a| a.f)
        };
        let attr_i = |name: &str| {
            nd.attribute
                .iter()
                .find(|a| a.name == name)
                .map_or(0, |a| a.i)
        };
        match nd.op_type.as_str() {
            "Gemm" => {
                if attr_i("transA") != 0 || attr_i("transB") != 0 {
                    return Err("only transA = transB = 0 is supported".into());
                }
                let (k, x) = input(0)?;
                let w = self.constant(&nd.input[1])?;
                let b = self.constant(&nd.input[2])?;
                if w.0 != [k, b.1.len()] {
                    return Err(format!("weight {:?} does not fit input width {k}", w.0));
                }
                let (alpha, beta) = (attr_f("alpha", 1.0), attr_f("beta", 1.0));
                Ok((b.1.len(), gemm(x, k, &w.1, &b.1, alpha, beta)))
            }
            "Elu" => {
                let alpha = attr_f("alpha", 1.0);
                let (w, x) = input(0)?;
                let y = x
                    .iter()
                    .map(|&v| if v > 0.0 { v } else { alpha * v.exp_m1() })
                    .collect();
                Ok((w, y))
            }
            "Clip" => {
                let (w, x) = input(0)?;
                let lo = nd
                    .input
                    .get(1)
                    .filter(|s| !s.is_empty())
                    .map(|s| self.constant(s))
                    .transpose()?;
                let hi = nd
                    .input
                    .get(2)
                    .filter(|s| !s.is_empty())
                    .map(|s| self.constant(s))
                    .transpose()?;
                let lo = lo.map_or(f32::NEG_INFINITY, |t| t.1[0]);
                let hi = hi.map_or(f32::INFINITY, |t| t.1[0]);
                Ok((w, x.iter().map(|v| v.clamp(lo, hi)).collect()))
            }
            "Identity" => input(0).map(|(w, x)| (w, x.to_vec())),
            op => Err(format!("unsupported operator {op}")),
        }
    }

    fn constant(&self, name: &str) -> std::result::Result<&(Vec<usize>, Vec<f32>), String> {
        self.consts
            .get(name)
            .ok_or_else(|| format!("{name} is not an initializer"))
    }
}

/// `alpha · x·W + beta · b` for `x` `[n, k]`, `W` `[k, m]`, `b` `[m]` (f32 accumulation in
/// input order).
fn gemm(x: &[f32], k: usize, w: &[f32], b: &[f32], alpha: f32, beta: f32) -> Vec<f32> {
    let m = b.len();
    let mut y = Vec::with_capacity(x.len() / k * m);
    for row in x.chunks_exact(k) {
        let mut acc = vec![0.0f32; m];
        for (i, &xi) in row.iter().enumerate() {
            let wr = &w[i * m..(i + 1) * m];
            acc.iter_mut().zip(wr).for_each(|(a, &wv)| *a += xi * wv);
        }
        y.extend(acc.iter().zip(b).map(|(a, bv)| alpha * a + beta * bv));
    }
    y
}
