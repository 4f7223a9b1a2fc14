//! The PPO loss terms, KL, adaptive lr and gradient clipping against hand-computed numbers.

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use ceer_learn::PpoConfig;
use ceer_learn::policy::{Mlp, to_vec};
use ceer_learn::ppo::{
    adapt_learning_rate, clip_grad_norm, gaussian_entropy, gaussian_kl, gaussian_log_prob,
    surrogate_loss, value_loss,
};
use ceer_learn::random::rng_from_seed;

#[allow(deprecated)]
fn dev() -> Device {
    Device::ndarray()
}

fn t1(v: &[f32]) -> Tensor<1> {
    Tensor::from_data(TensorData::new(v.to_vec(), [v.len()]), &dev())
}

fn t2(v: &[f32], rows: usize) -> Tensor<2> {
    Tensor::from_data(TensorData::new(v.to_vec(), [rows, v.len() / rows]), &dev())
}

fn scalar(t: Tensor<1>) -> f32 {
    to_vec(t)[0]
}

/// a = [1, 0.5], μ = [0, 0.5], log σ = [0, ln 2]:
/// dim 0: z = 1 → −0.5 − 0 − 0.9189385 = −1.4189385; dim 1: z = 0 → −ln 2 − 0.9189385 = −1.6120857.
#[test]
fn gaussian_log_prob_matches_hand_computation() {
    let lp = gaussian_log_prob(
        t2(&[1.0, 0.5], 1),
        t2(&[0.0, 0.5], 1),
        t2(&[0.0, 2f32.ln()], 1),
    );
    assert!((scalar(lp) - (-3.031_024_2)).abs() < 1e-5);
}

/// ρ = [1.5, 0.5, 1, 1.5], A = [1, 1, −2, −1], ε = 0.2; per sample max(−Aρ, −A·clip(ρ)):
/// max(−1.5, −1.2) = −1.2; max(−0.5, −0.8) = −0.5; max(2, 2) = 2; max(1.5, 1.2) = 1.5 → mean 0.45.
#[test]
fn surrogate_loss_clips_pessimistically() {
    let logp = t1(&[1.5f32.ln(), 0.5f32.ln(), 0.0, 1.5f32.ln()]);
    let l = surrogate_loss(logp, t1(&[0.0; 4]), t1(&[1.0, 1.0, -2.0, -1.0]), 0.2);
    assert!((scalar(l) - 0.45).abs() < 1e-6);
}

/// V = [1, 2], V_old = [0.5, 2], R = [2, 3], ε = 0.2. Plain: ((1−2)² + (2−3)²)/2 = 1.
/// Clipped: V_clip = [0.7, 2] → (0.7−2)² = 1.69 > 1, so mean(1.69, 1) = 1.345.
#[test]
fn value_loss_plain_and_clipped() {
    let (v, old, r) = (t1(&[1.0, 2.0]), t1(&[0.5, 2.0]), t1(&[2.0, 3.0]));
    let plain = value_loss(v.clone(), old.clone(), r.clone(), 0.2, false);
    let clipped = value_loss(v, old, r, 0.2, true);
    assert!((scalar(plain) - 1.0).abs() < 1e-6);
    assert!((scalar(clipped) - 1.345).abs() < 1e-6);
}

/// Per-action log σ = [0, ln 2]: 2·(0.5 + 0.9189385) + ln 2 = 3.5310242.
/// Scalar log σ = ln 2 over 3 actions: 3·(ln 2 + 1.4189385) = 6.3362566.
#[test]
fn entropy_per_action_and_scalar() {
    let e = gaussian_entropy(t1(&[0.0, 2f32.ln()]), 2);
    assert!((scalar(e) - 3.531_024_2).abs() < 1e-5);
    let e = gaussian_entropy(t1(&[2f32.ln()]), 3);
    assert!((scalar(e) - 6.336_256_6).abs() < 1e-5);
}

/// KL(N(0, 1) ‖ N(1, 2²)) = ln 2 + (1 + 1)/(2·4) − 0.5 = 0.4431472.
#[test]
fn kl_of_two_gaussians() {
    let kl = gaussian_kl(
        t2(&[0.0], 1),
        t2(&[0.0], 1),
        t2(&[1.0], 1),
        t2(&[2f32.ln()], 1),
    );
    assert!((scalar(kl) - 0.443_147_2).abs() < 1e-6);
}

/// desired 0.01: KL 0.03 > 0.02 → ÷1.5; 0.004 < 0.005 → ×1.5 (capped at 1e-2); 0.01 or 0 → same.
#[test]
fn adaptive_lr_rule() {
    let c = PpoConfig::default();
    assert!((adapt_learning_rate(1.5e-3, 0.03, &c) - 1e-3).abs() < 1e-15);
    assert!((adapt_learning_rate(1e-3, 0.004, &c) - 1.5e-3).abs() < 1e-15);
    assert_eq!(adapt_learning_rate(9e-3, 0.004, &c), 1e-2);
    assert_eq!(adapt_learning_rate(1.2e-5, 0.5, &c), 1e-5);
    assert_eq!(adapt_learning_rate(1e-3, 0.01, &c), 1e-3);
    assert_eq!(adapt_learning_rate(1e-3, 0.0, &c), 1e-3);
}

/// One linear layer 2 → 1, loss = x·W + b with x = [3, 4]: ∂W = [3, 4], ∂b = 1, global norm √26.
/// Clipping to 1 scales every gradient by 1/√26 (one norm over all tensors, not per tensor).
#[test]
fn gradient_clipping_uses_the_global_norm() {
    let device = dev().autodiff();
    let mlp = Mlp::new(2, &[], 1, &mut rng_from_seed(0, 0), &device);
    let x = Tensor::from_data(TensorData::new(vec![3.0f32, 4.0], [1, 2]), &device);
    let loss = mlp.forward(x).sum();
    let mut grads = GradientsParams::from_grads(loss.backward(), &mlp);
    let norm = clip_grad_norm(&mut grads, &mlp, 1.0);
    assert!((norm - 26f32.sqrt()).abs() < 1e-5);
    let l = &mlp.layers[0];
    let gw = to_vec(grads.get::<2>(l.weight.id).unwrap());
    let gb = to_vec(grads.get::<1>(l.bias.as_ref().unwrap().id).unwrap());
    let s = 1.0 / (26f32.sqrt() + 1e-6);
    assert!((gw[0] - 3.0 * s).abs() < 1e-6 && (gw[1] - 4.0 * s).abs() < 1e-6);
    assert!((gb[0] - s).abs() < 1e-6);
    assert_eq!(mlp.num_params(), 3);
}
