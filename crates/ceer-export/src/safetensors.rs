//! The safetensors file format, written and read by hand: an 8-byte little-endian header length,
//! a JSON header (`{name: {dtype, shape, data_offsets}, "__metadata__": {…}}`, padded with spaces
//! to a multiple of 8 bytes), then the raw little-endian tensor data.
//!
//! A network's file holds its layers (`layers.{l}.weight` `[in, out]` so that `y = x·W + b`,
//! `layers.{l}.bias` `[out]`, F32) and, when it has one, the exact state of its observation
//! normaliser (`obs_norm.count`, `obs_norm.mean`, `obs_norm.m2`, `obs_norm.eps`, and `obs_norm.gain` where a feature is scaled or hidden, F64):
//! [`network_tensors`] and [`policy_from_tensors`] convert both ways, bit for bit.

use std::collections::BTreeMap;
use std::path::Path;

use ceer_learn::DeterministicPolicy;
use ceer_learn::fused::DenseMlp;
use ceer_learn::normalizer::RunningNorm;
use serde_json::{Map, Value};

use crate::error::{ExportError, Result};

/// Element type of a tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dtype {
    /// 32-bit float.
    F32,
    /// 64-bit float.
    F64,
}

impl Dtype {
    fn name(self) -> &'static str {
        match self {
            Dtype::F32 => "F32",
            Dtype::F64 => "F64",
        }
    }
    fn size(self) -> usize {
        match self {
            Dtype::F32 => 4,
            Dtype::F64 => 8,
        }
    }
}

/// One tensor: its shape and little-endian bytes.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// Element type.
    pub dtype: Dtype,
    /// Shape (row-major).
    pub shape: Vec<usize>,
    /// Little-endian element bytes.
    pub data: Vec<u8>,
}

impl Tensor {
    /// An F32 tensor.
    pub fn f32(shape: Vec<usize>, values: &[f32]) -> Self {
        Self {
            dtype: Dtype::F32,
            shape,
            data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        }
    }
    /// An F64 tensor.
    pub fn f64(shape: Vec<usize>, values: &[f64]) -> Self {
        Self {
            dtype: Dtype::F64,
            shape,
            data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        }
    }
    /// The values of an F32 tensor (`None` for another type).
    pub fn to_f32(&self) -> Option<Vec<f32>> {
        (self.dtype == Dtype::F32).then(|| {
            self.data
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                .collect()
        })
    }
    /// The values of an F64 tensor (`None` for another type).
    pub fn to_f64(&self) -> Option<Vec<f64>> {
        (self.dtype == Dtype::F64).then(|| {
            self.data
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect()
        })
    }
    fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

/// Named tensors and string metadata of one file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SafeTensors {
    /// Tensors by name (written in name order).
    pub tensors: BTreeMap<String, Tensor>,
    /// `__metadata__`.
    pub metadata: BTreeMap<String, String>,
}

impl SafeTensors {
    /// The file's bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut header = Map::new();
        if !self.metadata.is_empty() {
            let meta = self
                .metadata
                .iter()
                .map(|(k, v)| (k.clone(), Value::String(v.clone())))
                .collect();
            header.insert("__metadata__".into(), Value::Object(meta));
        }
        let mut offset = 0;
        for (name, t) in &self.tensors {
            let end = offset + t.data.len();
            header.insert(
                name.clone(),
                serde_json::json!({"dtype": t.dtype.name(), "shape": t.shape, "data_offsets": [offset, end]}),
            );
            offset = end;
        }
        let mut json = Value::Object(header).to_string().into_bytes();
        while !json.len().is_multiple_of(8) {
            json.push(b' ');
        }
        let mut out = (json.len() as u64).to_le_bytes().to_vec();
        out.extend_from_slice(&json);
        for t in self.tensors.values() {
            out.extend_from_slice(&t.data);
        }
        out
    }

    /// Parses a file's bytes; `path` names the file in errors.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self> {
        let bad = |m: String| ExportError::invalid(path, m);
        if bytes.len() < 8 {
            return Err(bad(format!(
                "{} bytes is too short for a safetensors file",
                bytes.len()
            )));
        }
        let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
        let end = 8usize
            .checked_add(n)
            .filter(|&e| e <= bytes.len())
            .ok_or_else(|| bad(format!("header length {n} runs past the end of the file")))?;
        let data = &bytes[end..];
        let header: Map<String, Value> = serde_json::from_slice(&bytes[8..end])
            .map_err(|e| bad(format!("header is not a JSON object: {e}")))?;
        let mut out = SafeTensors::default();
        for (name, entry) in header {
            if name == "__metadata__" {
                out.metadata =
                    serde_json::from_value(entry).map_err(|e| bad(format!("__metadata__: {e}")))?;
                continue;
            }
            let t =
                parse_entry(&name, &entry, data).map_err(|m| bad(format!("tensor {name}: {m}")))?;
            out.tensors.insert(name, t);
        }
        Ok(out)
    }

    /// Reads and parses a file.
    pub fn read(path: &Path) -> Result<Self> {
        Self::from_bytes(&crate::error::read(path)?, path)
    }

    /// The tensor `name`, or an error naming the file and the tensor.
    pub fn get(&self, name: &str, path: &Path) -> Result<&Tensor> {
        self.tensors
            .get(name)
            .ok_or_else(|| ExportError::invalid(path, format!("no tensor {name}")))
    }
}

fn parse_entry(name: &str, entry: &Value, data: &[u8]) -> std::result::Result<Tensor, String> {
    let dtype = match entry["dtype"].as_str() {
        Some("F32") => Dtype::F32,
        Some("F64") => Dtype::F64,
        other => return Err(format!("unsupported dtype {other:?}")),
    };
    let shape: Vec<usize> =
        serde_json::from_value(entry["shape"].clone()).map_err(|e| format!("shape: {e}"))?;
    let [start, end]: [usize; 2] = serde_json::from_value(entry["data_offsets"].clone())
        .map_err(|e| format!("data_offsets: {e}"))?;
    let bytes = data
        .get(start..end)
        .filter(|_| start <= end)
        .ok_or_else(|| {
            format!(
                "data_offsets [{start}, {end}] outside the {} data bytes",
                data.len()
            )
        })?;
    let t = Tensor {
        dtype,
        shape,
        data: bytes.to_vec(),
    };
    if t.numel() * dtype.size() != t.data.len() {
        return Err(format!(
            "{name}: shape {:?} needs {} bytes, the offsets give {}",
            t.shape,
            t.numel() * dtype.size(),
            t.data.len()
        ));
    }
    Ok(t)
}

/// The tensors of a deterministic policy (layers and, if any, the normaliser's exact state).
pub fn network_tensors(policy: &DeterministicPolicy) -> SafeTensors {
    let mlp = &policy.mean;
    let mut st = SafeTensors::default();
    for l in 0..mlp.num_layers() {
        let (d_in, d_out) = (mlp.dims[l], mlp.dims[l + 1]);
        st.tensors.insert(
            format!("layers.{l}.weight"),
            Tensor::f32(vec![d_in, d_out], &mlp.weights[l]),
        );
        st.tensors.insert(
            format!("layers.{l}.bias"),
            Tensor::f32(vec![d_out], &mlp.biases[l]),
        );
    }
    if let Some(n) = &policy.obs_norm {
        st.tensors
            .insert("obs_norm.count".into(), Tensor::f64(vec![1], &[n.count]));
        st.tensors
            .insert("obs_norm.eps".into(), Tensor::f64(vec![1], &[n.eps]));
        st.tensors
            .insert("obs_norm.mean".into(), Tensor::f64(vec![n.dim()], &n.mean));
        st.tensors
            .insert("obs_norm.m2".into(), Tensor::f64(vec![n.dim()], &n.m2));
        if !n.gain.is_empty() {
            st.tensors
                .insert("obs_norm.gain".into(), Tensor::f64(vec![n.dim()], &n.gain));
        }
    }
    let meta = [
        ("format", "ceer-network/1"),
        ("layout", "y = x @ W + b; W is [in, out] (row-major)"),
        ("activation", "elu(alpha=1) after every layer but the last"),
        (
            "normalizer",
            "x_n = obs_norm.gain * (x - obs_norm.mean) / (sqrt(obs_norm.m2 / max(obs_norm.count, 1)) + obs_norm.eps), \
             obs_norm.gain 1 where absent; identity when obs_norm.* are absent or count = 0",
        ),
    ];
    st.metadata = meta
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    st.metadata.insert(
        "dims".into(),
        serde_json::to_string(&mlp.dims).expect("dims serialise"),
    );
    st
}

/// The deterministic policy stored by [`network_tensors`]; an error names the file and the
/// tensor that is missing or of the wrong shape.
pub fn policy_from_tensors(st: &SafeTensors, path: &Path) -> Result<DeterministicPolicy> {
    let mlp = mlp_from_tensors(st, path)?;
    let norm = norm_from_tensors(st, path, mlp.input_dim())?;
    DeterministicPolicy::from_mlp(mlp, norm).map_err(|e| ExportError::invalid(path, e.to_string()))
}

fn f32_of(st: &SafeTensors, name: &str, path: &Path) -> Result<(Vec<usize>, Vec<f32>)> {
    let t = st.get(name, path)?;
    let v = t
        .to_f32()
        .ok_or_else(|| ExportError::invalid(path, format!("{name} is not F32")))?;
    Ok((t.shape.clone(), v))
}

fn f64_of(st: &SafeTensors, name: &str, path: &Path, len: usize) -> Result<Vec<f64>> {
    let t = st.get(name, path)?;
    let v = t
        .to_f64()
        .ok_or_else(|| ExportError::invalid(path, format!("{name} is not F64")))?;
    if t.shape != [len] {
        return Err(ExportError::invalid(
            path,
            format!("{name} has shape {:?}, expected [{len}]", t.shape),
        ));
    }
    Ok(v)
}

fn mlp_from_tensors(st: &SafeTensors, path: &Path) -> Result<DenseMlp> {
    let layers = (0..)
        .take_while(|l| st.tensors.contains_key(&format!("layers.{l}.weight")))
        .count();
    if layers == 0 {
        return Err(ExportError::invalid(path, "no tensor layers.0.weight"));
    }
    let mut mlp = DenseMlp {
        dims: Vec::new(),
        weights: Vec::new(),
        biases: Vec::new(),
    };
    for l in 0..layers {
        let (ws, w) = f32_of(st, &format!("layers.{l}.weight"), path)?;
        let (bs, b) = f32_of(st, &format!("layers.{l}.bias"), path)?;
        let chained = mlp.dims.last().is_none_or(|&d| ws.first() == Some(&d));
        if ws.len() != 2 || bs != [ws[1]] || !chained {
            return Err(ExportError::invalid(
                path,
                format!(
                    "layers.{l}: weight {ws:?} and bias {bs:?} do not chain after widths {:?}",
                    mlp.dims
                ),
            ));
        }
        if l == 0 {
            mlp.dims.push(ws[0]);
        }
        mlp.dims.push(ws[1]);
        mlp.weights.push(w);
        mlp.biases.push(b);
    }
    Ok(mlp)
}

fn norm_from_tensors(st: &SafeTensors, path: &Path, dim: usize) -> Result<Option<RunningNorm>> {
    if !st.tensors.contains_key("obs_norm.mean") {
        return Ok(None);
    }
    Ok(Some(RunningNorm {
        count: f64_of(st, "obs_norm.count", path, 1)?[0],
        eps: f64_of(st, "obs_norm.eps", path, 1)?[0],
        mean: f64_of(st, "obs_norm.mean", path, dim)?,
        m2: f64_of(st, "obs_norm.m2", path, dim)?,
        gain: if st.tensors.contains_key("obs_norm.gain") {
            f64_of(st, "obs_norm.gain", path, dim)?
        } else {
            Vec::new()
        },
    }))
}
