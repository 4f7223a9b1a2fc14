//! A dense ELU multilayer perceptron on flat host buffers, with a hand-written backward pass.
//!
//! Same function and parameter layout as [`crate::policy::Mlp`]: layer `l` maps `dims[l]` to
//! `dims[l + 1]` as `y = x W + b` with `W` row-major `[dims[l], dims[l + 1]]` (burn's `Linear`),
//! ELU(α = 1) after every layer but the last.

use super::kernels::{
    Operand, column_sums, elu_backward_in_place, elu_in_place, fill_rows, for_row_blocks,
    matmul_serial, matmul_tn_over_rows,
};

/// Weights and biases (or their gradients) of an MLP.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseMlp {
    /// Widths `[input, hidden…, output]`.
    pub dims: Vec<usize>,
    /// Per layer, row-major `[dims[l], dims[l + 1]]`.
    pub weights: Vec<Vec<f32>>,
    /// Per layer, `[dims[l + 1]]`.
    pub biases: Vec<Vec<f32>>,
}

/// Layer outputs of one forward pass, kept for the backward pass.
#[derive(Debug, Default, Clone)]
pub struct Activations {
    /// Per layer, `[batch, dims[l + 1]]`: ELU outputs for hidden layers, the linear output last.
    pub outputs: Vec<Vec<f32>>,
    /// Rows of the pass.
    pub batch: usize,
}

impl Activations {
    /// The network output `[batch, dims.last()]`.
    pub fn output(&self) -> &[f32] {
        self.outputs.last().map(Vec::as_slice).unwrap_or(&[])
    }
}

/// Scratch of the backward pass (two ping-pong buffers of `[batch, max hidden width]`).
#[derive(Debug, Default, Clone)]
pub struct BackwardScratch {
    a: Vec<f32>,
    b: Vec<f32>,
    /// Per row block, a partial weight gradient ([`matmul_tn_over_rows`]).
    partials: Vec<Vec<f32>>,
}

impl DenseMlp {
    /// All-zero parameters of the given widths.
    pub fn zeros(dims: &[usize]) -> Self {
        Self {
            dims: dims.to_vec(),
            weights: dims.windows(2).map(|w| vec![0.0; w[0] * w[1]]).collect(),
            biases: dims.windows(2).map(|w| vec![0.0; w[1]]).collect(),
        }
    }

    /// Number of layers.
    pub fn num_layers(&self) -> usize {
        self.dims.len() - 1
    }

    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.dims[0]
    }

    /// Output width.
    pub fn output_dim(&self) -> usize {
        *self
            .dims
            .last()
            .expect("an MLP has at least input and output")
    }

    /// Parameter tensors in burn's visiting order (`w0, b0, w1, b1, …`).
    pub fn tensors(&self) -> Vec<&[f32]> {
        self.weights
            .iter()
            .zip(&self.biases)
            .flat_map(|(w, b)| [w.as_slice(), b.as_slice()])
            .collect()
    }

    /// Mutable parameter tensors in the order of [`DenseMlp::tensors`].
    pub fn tensors_mut(&mut self) -> Vec<&mut [f32]> {
        self.weights
            .iter_mut()
            .zip(self.biases.iter_mut())
            .flat_map(|(w, b)| [w.as_mut_slice(), b.as_mut_slice()])
            .collect()
    }

    /// Forward pass of `x` (`[batch, input]`), keeping every layer's output in `acts`.
    pub fn forward(&self, x: &[f32], batch: usize, acts: &mut Activations) {
        assert_eq!(
            x.len(),
            batch * self.input_dim(),
            "mlp forward: input shape"
        );
        acts.outputs.resize_with(self.num_layers(), Vec::new);
        acts.batch = batch;
        let last = self.num_layers() - 1;
        for l in 0..self.num_layers() {
            let (d_in, d_out) = (self.dims[l], self.dims[l + 1]);
            let (done, rest) = acts.outputs.split_at_mut(l);
            let input: &[f32] = if l == 0 { x } else { &done[l - 1] };
            let out = &mut rest[0];
            out.resize(batch * d_out, 0.0);
            let (w, bias) = (&self.weights[l], &self.biases[l]);
            for_row_blocks(out, d_out, |r0, rows, out| {
                fill_rows(out, bias);
                let x = &input[r0 * d_in..(r0 + rows) * d_in];
                matmul_serial(
                    out,
                    Operand::plain(x, rows, d_in),
                    Operand::plain(w, d_in, d_out),
                    true,
                );
                if l < last {
                    elu_in_place(out);
                }
            });
        }
    }

    /// Gradients of all parameters into `grads` (overwritten) given `d_out`, the gradient of the
    /// loss with respect to the output of the forward pass that filled `acts` from input `x`.
    /// `d_out` is used as scratch.
    pub fn backward(
        &self,
        x: &[f32],
        acts: &Activations,
        d_out: &mut [f32],
        scratch: &mut BackwardScratch,
        grads: &mut DenseMlp,
    ) {
        let batch = acts.batch;
        assert_eq!(
            d_out.len(),
            batch * self.output_dim(),
            "mlp backward: shape"
        );
        let widest = self.dims[1..].iter().copied().max().unwrap_or(0);
        scratch.a.resize(batch * widest, 0.0);
        scratch.b.resize(batch * widest, 0.0);
        let BackwardScratch { a, b, partials } = scratch;
        // `dz` holds the gradient with respect to the current layer's pre-activation.
        let mut dz: &mut [f32] = d_out;
        let mut spare: &mut Vec<f32> = a;
        let mut other: &mut Vec<f32> = b;
        for l in (0..self.num_layers()).rev() {
            let (d_in, d_out_w) = (self.dims[l], self.dims[l + 1]);
            let input: &[f32] = if l == 0 { x } else { &acts.outputs[l - 1] };
            matmul_tn_over_rows(
                &mut grads.weights[l],
                input,
                dz,
                batch,
                d_in,
                d_out_w,
                partials,
            );
            column_sums(dz, d_out_w, &mut grads.biases[l]);
            if l == 0 {
                break;
            }
            let dh = &mut spare[..batch * d_in];
            let (w, h, dz_all) = (&self.weights[l], &acts.outputs[l - 1], &*dz);
            for_row_blocks(dh, d_in, |r0, rows, dh| {
                matmul_serial(
                    dh,
                    Operand::plain(&dz_all[r0 * d_out_w..(r0 + rows) * d_out_w], rows, d_out_w),
                    Operand::transpose(w, d_in, d_out_w),
                    false,
                );
                elu_backward_in_place(dh, &h[r0 * d_in..(r0 + rows) * d_in]);
            });
            std::mem::swap(&mut spare, &mut other);
            dz = &mut other[..batch * d_in];
        }
    }
}
