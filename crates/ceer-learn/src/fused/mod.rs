//! The fused CPU update engine (`ppo.engine = "fused"`): the PPO update of the ELU actor-critic
//! written out by hand — forward, analytic backward, clipping and Adam on flat host buffers, with
//! the matrix products in the `gemm` crate's AVX-512/AVX2 kernels.
//!
//! Why: at the batch sizes of legged-robot PPO (24 576-sample minibatches of a [512, 256, 128]
//! network) burn's ndarray backend spends most of an update outside the matrix products
//! (separate passes for every element-wise op of ELU, the log-probability and the losses, plus
//! autodiff bookkeeping), and reaches ~0.6× PyTorch's speed. Here each of those becomes one loop,
//! and the products run near the core's peak.
//!
//! It computes the same function as the burn path ([`crate::ppo::Ppo`]) from the same minibatch
//! order, and the burn model stays the model of record: every update imports its weights and
//! writes the result back, so rollouts, checkpoints and exports do not change. The tests compare
//! gradients and whole updates against burn's autodiff.

pub mod kernels;
pub mod mlp;
pub mod update;

use burn::module::Param;
use burn::nn::Linear;
use burn::tensor::{Tensor, TensorData};

use crate::error::{LearnError, Result};
use crate::policy::{ActorCritic, GaussianActor, Mlp, to_vec};
pub use mlp::DenseMlp;
pub use update::{Adam, AdamMoments, FusedPpo, HostActorCritic, InferenceBuffers, SHARD_ROWS};

/// Host copy of a burn MLP.
pub fn mlp_from_burn(mlp: &Mlp) -> DenseMlp {
    DenseMlp {
        dims: mlp.dims(),
        weights: mlp.layers.iter().map(|l| to_vec(l.weight.val())).collect(),
        biases: mlp
            .layers
            .iter()
            .map(|l| l.bias.as_ref().map(|b| to_vec(b.val())).unwrap_or_default())
            .collect(),
    }
}

/// Host copy of a burn actor-critic.
pub fn host_from_burn(model: &ActorCritic) -> HostActorCritic {
    HostActorCritic {
        actor: mlp_from_burn(&model.actor.mlp),
        log_std: to_vec(model.actor.log_std.val()),
        critic: mlp_from_burn(&model.critic),
    }
}

/// `model` with its parameters replaced by `host`'s (same parameter ids, devices and
/// gradient settings, so burn-side state keyed by parameter stays valid).
pub fn write_to_burn(host: &HostActorCritic, model: ActorCritic) -> ActorCritic {
    let ActorCritic { actor, critic } = model;
    let GaussianActor { mlp, log_std } = actor;
    ActorCritic {
        actor: GaussianActor {
            mlp: write_mlp(&host.actor, mlp),
            log_std: replace(log_std, &host.log_std),
        },
        critic: write_mlp(&host.critic, critic),
    }
}

/// `mlp` with its parameters replaced by `host`'s (same parameter ids, devices and gradient
/// settings).
pub fn write_mlp(host: &DenseMlp, mlp: Mlp) -> Mlp {
    let layers = mlp
        .layers
        .into_iter()
        .enumerate()
        .map(|(l, layer)| Linear {
            weight: replace(layer.weight, &host.weights[l]),
            bias: layer.bias.map(|b| replace(b, &host.biases[l])),
        })
        .collect();
    Mlp { layers }
}

fn replace<const D: usize>(param: Param<Tensor<D>>, data: &[f32]) -> Param<Tensor<D>> {
    param.map(|t| {
        let shape = t.dims();
        let device = t.device();
        let grad = t.is_require_grad();
        Tensor::from_data(TensorData::new(data.to_vec(), shape), &device).set_require_grad(grad)
    })
}

const ADAM_MAGIC: &[u8; 8] = b"CEERADM1";

/// Serialises Adam state: magic, ε, tensor count, then per tensor `time`, length, both moments
/// (little-endian).
pub fn adam_to_bytes(adam: &Adam) -> Vec<u8> {
    let mut out = ADAM_MAGIC.to_vec();
    out.extend_from_slice(&adam.epsilon.to_le_bytes());
    out.extend_from_slice(&(adam.moments.len() as u64).to_le_bytes());
    for m in &adam.moments {
        out.extend_from_slice(&m.time.to_le_bytes());
        out.extend_from_slice(&(m.moment_1.len() as u64).to_le_bytes());
        for x in m.moment_1.iter().chain(&m.moment_2) {
            out.extend_from_slice(&x.to_le_bytes());
        }
    }
    out
}

/// Parses [`adam_to_bytes`] output; the tensor lengths must equal `lengths`.
pub fn adam_from_bytes(bytes: &[u8], lengths: &[usize]) -> Result<Adam> {
    let bad = |m: &str| LearnError::Record(format!("fused Adam state: {m}"));
    let mut r = bytes
        .strip_prefix(ADAM_MAGIC.as_slice())
        .ok_or_else(|| bad("bad magic"))?;
    let mut take = |n: usize| -> Result<&[u8]> {
        if r.len() < n {
            return Err(bad("truncated"));
        }
        let (head, tail) = r.split_at(n);
        r = tail;
        Ok(head)
    };
    let epsilon = f32::from_le_bytes(take(4)?.try_into().expect("4 bytes"));
    let count = u64::from_le_bytes(take(8)?.try_into().expect("8 bytes")) as usize;
    if count != lengths.len() {
        return Err(bad(&format!(
            "{count} tensors, the network has {}",
            lengths.len()
        )));
    }
    let mut moments = Vec::with_capacity(count);
    for &want in lengths {
        let time = u64::from_le_bytes(take(8)?.try_into().expect("8 bytes"));
        let len = u64::from_le_bytes(take(8)?.try_into().expect("8 bytes")) as usize;
        if len != want {
            return Err(bad(&format!("tensor of {len} values, expected {want}")));
        }
        let raw = take(len.checked_mul(8).ok_or_else(|| bad("length overflow"))?)?;
        let floats: Vec<f32> = raw
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect();
        let (m1, m2) = floats.split_at(len);
        moments.push(AdamMoments {
            time,
            moment_1: m1.to_vec(),
            moment_2: m2.to_vec(),
        });
    }
    if !r.is_empty() {
        return Err(bad("trailing bytes"));
    }
    Ok(Adam { epsilon, moments })
}
