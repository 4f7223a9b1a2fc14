//! Actor-critic MLPs (ELU) with a Gaussian policy of state-independent log-std.

use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::tensor::activation::elu;
use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::config::{PolicyConfig, StdKind};

/// A multilayer perceptron with ELU(α = 1) between layers and a linear output.
#[derive(Module, Debug)]
pub struct Mlp {
    /// Layers, input first.
    pub layers: Vec<Linear>,
}

impl Mlp {
    /// `input → hidden… → output`, weights and biases ~ U(±1/√fan_in) (PyTorch's default) from `rng`.
    pub fn new(
        input: usize,
        hidden: &[usize],
        output: usize,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let mut dims = vec![input];
        dims.extend_from_slice(hidden);
        dims.push(output);
        let layers = dims
            .windows(2)
            .map(|w| linear(w[0], w[1], rng, device))
            .collect();
        Self { layers }
    }

    /// Forward pass `[B, input] → [B, output]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        self.layers.iter().enumerate().fold(x, |x, (i, l)| {
            let y = l.forward(x);
            if i < last { elu(y, 1.0) } else { y }
        })
    }

    /// Widths `[input, hidden…, output]`.
    pub fn dims(&self) -> Vec<usize> {
        let mut d: Vec<usize> = self
            .layers
            .iter()
            .map(|l| l.weight.val().dims()[0])
            .collect();
        if let Some(l) = self.layers.last() {
            d.push(l.weight.val().dims()[1]);
        }
        d
    }
}

fn linear(d_in: usize, d_out: usize, rng: &mut ChaCha8Rng, device: &Device) -> Linear {
    let k = 1.0 / (d_in as f32).sqrt();
    let mut uniform = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-k..k)).collect() };
    let w = uniform(d_in * d_out);
    let b = uniform(d_out);
    Linear {
        weight: Param::from_tensor(Tensor::from_data(TensorData::new(w, [d_in, d_out]), device)),
        bias: Some(Param::from_tensor(Tensor::from_data(
            TensorData::new(b, [d_out]),
            device,
        ))),
    }
}

/// The Gaussian actor: mean from an MLP, log-std a free parameter (`[1]` scalar or `[A]`).
#[derive(Module, Debug)]
pub struct GaussianActor {
    /// Mean network.
    pub mlp: Mlp,
    /// Log standard deviation, `[1]` (scalar) or `[action_dim]`.
    pub log_std: Param<Tensor<1>>,
}

impl GaussianActor {
    /// Mean actions `[B, A]`.
    pub fn mean(&self, obs: Tensor<2>) -> Tensor<2> {
        self.mlp.forward(obs)
    }

    /// Log-std broadcastable to `[B, A]`, shape `[1, A]` or `[1, 1]`.
    pub fn log_std_row(&self) -> Tensor<2> {
        self.log_std.val().unsqueeze_dim::<2>(0)
    }

    /// Action width.
    pub fn action_dim(&self) -> usize {
        *self.mlp.dims().last().expect("non-empty mlp")
    }

    /// Projects every action dimension's std to at most `max_std` (> 0).
    pub fn cap_std(&mut self, max_std: f32) {
        let max_log = max_std.ln();
        // A fresh leaf: the projection is not part of any gradient (the burn engine's
        // autodiff graph would otherwise hold the clamp as a consumed node).
        self.log_std = self
            .log_std
            .clone()
            .map(|t| t.clamp_max(max_log).detach().require_grad());
    }

    /// Log-std expanded to one value per action dimension (host copy).
    pub fn log_std_vec(&self) -> Vec<f32> {
        let v = to_vec(self.log_std.val());
        let a = self.action_dim();
        if v.len() == a { v } else { vec![v[0]; a] }
    }
}

/// Actor and critic with separate (possibly privileged) critic observations.
#[derive(Module, Debug)]
pub struct ActorCritic {
    /// Policy.
    pub actor: GaussianActor,
    /// Value function on critic observations.
    pub critic: Mlp,
}

/// Network widths, stored in checkpoints to detect shape mismatches.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct NetShape {
    /// Actor `[obs, hidden…, actions]`.
    pub actor: Vec<usize>,
    /// Critic `[critic_obs, hidden…, 1]`.
    pub critic: Vec<usize>,
    /// Length of the log-std parameter.
    pub log_std_len: usize,
}

impl ActorCritic {
    /// Builds networks for the given widths, initialised from `rng`.
    pub fn new(
        cfg: &PolicyConfig,
        obs_dim: usize,
        critic_obs_dim: usize,
        action_dim: usize,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let mlp = Mlp::new(obs_dim, &cfg.actor_hidden, action_dim, rng, device);
        let critic = Mlp::new(critic_obs_dim, &cfg.critic_hidden, 1, rng, device);
        let n = match cfg.std_kind {
            StdKind::Scalar => 1,
            StdKind::PerAction => action_dim,
        };
        let log_std = Tensor::from_data(
            TensorData::new(vec![cfg.init_noise_std.ln(); n], [n]),
            device,
        );
        Self {
            actor: GaussianActor {
                mlp,
                log_std: Param::from_tensor(log_std),
            },
            critic,
        }
    }

    /// Values `[B]` of critic observations `[B, C]`.
    pub fn value(&self, critic_obs: Tensor<2>) -> Tensor<1> {
        self.critic.forward(critic_obs).squeeze_dim::<1>(1)
    }

    /// The widths of this model.
    pub fn shape(&self) -> NetShape {
        NetShape {
            actor: self.actor.mlp.dims(),
            critic: self.critic.dims(),
            log_std_len: self.actor.log_std.val().dims()[0],
        }
    }
}

/// Copies a tensor to the host as `f32`.
pub fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 tensor")
}

/// Uploads host rows `[rows, cols]` to `device`.
pub fn to_tensor(data: &[f32], rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(data.to_vec(), [rows, cols]), device)
}

/// Uploads a host vector to `device`.
pub fn to_tensor1(data: &[f32], device: &Device) -> Tensor<1> {
    Tensor::from_data(TensorData::new(data.to_vec(), [data.len()]), device)
}

/// `½·ln(2π)` in `f64`.
pub const HALF_LN_2PI_F64: f64 = 0.918_938_533_204_672_8;
