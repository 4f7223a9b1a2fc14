//! CPU kernels of the fused update: matrix products (the `gemm` crate, which picks AVX-512 or
//! AVX2 kernels at run time), a vectorisable `exp`, ELU and column sums.
//!
//! Every kernel is deterministic for a given thread count: products split the output, never the
//! reduction axis, and column sums add fixed row blocks in a fixed order.

use rayon::prelude::*;

/// Rows per block of the parallel element-wise passes and column sums.
const ROW_BLOCK: usize = 512;

/// `gemm`'s parallelism for the current rayon pool (none on one thread).
fn parallelism() -> gemm::Parallelism {
    match rayon::current_num_threads() {
        0 | 1 => gemm::Parallelism::None,
        n => gemm::Parallelism::Rayon(n),
    }
}

/// A row-major matrix operand, optionally read transposed.
#[derive(Clone, Copy)]
pub struct Operand<'a> {
    /// Elements, row-major `[rows, cols]` as stored.
    pub data: &'a [f32],
    /// Stored rows.
    pub rows: usize,
    /// Stored columns.
    pub cols: usize,
    /// Use the transpose `[cols, rows]`.
    pub transposed: bool,
}

impl<'a> Operand<'a> {
    /// The stored matrix as it is.
    pub fn plain(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self {
            data,
            rows,
            cols,
            transposed: false,
        }
    }

    /// The transpose of the stored matrix.
    pub fn transpose(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self {
            data,
            rows,
            cols,
            transposed: true,
        }
    }

    /// Logical `(rows, cols)` after the optional transpose.
    fn shape(&self) -> (usize, usize) {
        if self.transposed {
            (self.cols, self.rows)
        } else {
            (self.rows, self.cols)
        }
    }

    /// `(column stride, row stride)` of the logical matrix in elements.
    fn strides(&self) -> (isize, isize) {
        if self.transposed {
            (self.cols as isize, 1)
        } else {
            (1, self.cols as isize)
        }
    }
}

/// `dst ← lhs · rhs` (or `dst ← dst + lhs · rhs` with `accumulate`); `dst` row-major `[m, n]`,
/// on all threads of the rayon pool.
///
/// # Panics
/// If the shapes do not chain or a buffer is too short (checked before the unsafe call).
pub fn matmul(dst: &mut [f32], lhs: Operand<'_>, rhs: Operand<'_>, accumulate: bool) {
    matmul_on(dst, lhs, rhs, accumulate, parallelism());
}

/// [`matmul`] on the calling thread only (inside a parallel loop).
pub fn matmul_serial(dst: &mut [f32], lhs: Operand<'_>, rhs: Operand<'_>, accumulate: bool) {
    matmul_on(dst, lhs, rhs, accumulate, gemm::Parallelism::None);
}

fn matmul_on(
    dst: &mut [f32],
    lhs: Operand<'_>,
    rhs: Operand<'_>,
    accumulate: bool,
    parallelism: gemm::Parallelism,
) {
    let (m, k) = lhs.shape();
    let (k2, n) = rhs.shape();
    assert_eq!(k, k2, "matmul: inner dimensions differ ({k} vs {k2})");
    assert!(dst.len() >= m * n, "matmul: destination too short");
    assert!(
        lhs.data.len() >= lhs.rows * lhs.cols,
        "matmul: lhs too short"
    );
    assert!(
        rhs.data.len() >= rhs.rows * rhs.cols,
        "matmul: rhs too short"
    );
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            dst[..m * n].fill(0.0);
        }
        return;
    }
    let (lcs, lrs) = lhs.strides();
    let (rcs, rrs) = rhs.strides();
    // SAFETY: the asserts above guarantee that every element addressed through the strides of
    // the three logical matrices lies inside its slice; `dst` is uniquely borrowed.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            lhs.data.as_ptr(),
            lcs,
            lrs,
            rhs.data.as_ptr(),
            rcs,
            rrs,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// `dst ← xᵀ · dz` for row-major `x` (`[rows, d_in]`) and `dz` (`[rows, d_out]`): a layer's
/// weight gradient, whose inner dimension is the batch. `gemm` parallelises over the output's
/// blocks, which this shape (a small `[d_in, d_out]`, a long batch) has few of, so the threads
/// of [`matmul`] mostly wait. Here the batch is cut into fixed blocks of 512 rows,
/// each block's product runs on one thread into its own partial (`partials`, reused), and the
/// partials are summed in block order: parallel over the batch, and the same numbers on any
/// thread count (one thread runs the same blocks in turn).
pub fn matmul_tn_over_rows(
    dst: &mut [f32],
    x: &[f32],
    dz: &[f32],
    rows: usize,
    d_in: usize,
    d_out: usize,
    partials: &mut Vec<Vec<f32>>,
) {
    let blocks = rows.div_ceil(ROW_BLOCK);
    if blocks <= 1 {
        matmul(
            dst,
            Operand::transpose(x, rows, d_in),
            Operand::plain(dz, rows, d_out),
            false,
        );
        return;
    }
    partials.resize_with(blocks, Vec::new);
    let block = |(i, part): (usize, &mut Vec<f32>)| {
        let (r0, r1) = (i * ROW_BLOCK, ((i + 1) * ROW_BLOCK).min(rows));
        part.resize(d_in * d_out, 0.0);
        matmul_serial(
            part,
            Operand::transpose(&x[r0 * d_in..r1 * d_in], r1 - r0, d_in),
            Operand::plain(&dz[r0 * d_out..r1 * d_out], r1 - r0, d_out),
            false,
        );
    };
    if rayon::current_num_threads() > 1 {
        partials[..blocks]
            .par_iter_mut()
            .enumerate()
            .for_each(block);
    } else {
        partials[..blocks].iter_mut().enumerate().for_each(block);
    }
    let out = &mut dst[..d_in * d_out];
    out.copy_from_slice(&partials[0]);
    for part in &partials[1..blocks] {
        for (o, p) in out.iter_mut().zip(part) {
            *o += p;
        }
    }
}

/// `eˣ` to about 2 ulp, written so that LLVM vectorises loops over it (Cephes `expf`: range
/// reduction by `ln 2`, degree-6 polynomial, exponent by bit construction). Rounding and the
/// exponent use the `1.5·2²³` magic-number trick instead of `floor` and a float→int cast, which
/// would not vectorise. NaN propagates; results below `e^-87.3` flush to that value, above
/// `e^88.3` saturate there.
#[inline(always)]
pub fn fast_exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const C1: f32 = 0.693_359_4;
    const C2: f32 = -2.121_944_4e-4;
    const MAGIC: f32 = 12_582_912.0; // 1.5 · 2²³: adding it rounds to an integer in the mantissa
    // Comparisons, not `min`/`max`, so that a NaN passes through.
    let x = if x < -87.3 { -87.3 } else { x };
    let x = if x > 88.3 { 88.3 } else { x };
    let t = x * LOG2E + MAGIC;
    let n = t - MAGIC; // round(x · log₂e) as a float
    let r = x - n * C1 - n * C2;
    let mut y = 1.987_569_1e-4f32;
    y = y * r + 1.398_199_9e-3;
    y = y * r + 8.333_452e-3;
    y = y * r + 4.166_579_6e-2;
    y = y * r + 1.666_666_5e-1;
    y = y * r + 0.5;
    y = y * r * r + r + 1.0;
    // The low mantissa bits of `t` hold `n` (offset by MAGIC's bits): 2ⁿ has exponent n + 127.
    let exponent = t.to_bits().wrapping_sub(MAGIC.to_bits()).wrapping_add(127);
    y * f32::from_bits(exponent << 23)
}

/// ELU(α = 1) in place: `x` if `x > 0`, else `eˣ − 1`.
pub fn elu_in_place(values: &mut [f32]) {
    for v in values {
        let x = *v;
        let e = fast_exp(if x > 0.0 { 0.0 } else { x });
        *v = if x > 0.0 { x } else { e - 1.0 };
    }
}

/// `grad ← grad · ELU'(z)`, with ELU' taken from the activation `h = ELU(z)`: `1` where `h > 0`,
/// `h + 1 = eᶻ` elsewhere (so the pre-activations need not be stored).
pub fn elu_backward_in_place(grad: &mut [f32], activation: &[f32]) {
    assert_eq!(grad.len(), activation.len(), "elu backward: lengths");
    for (g, &h) in grad.iter_mut().zip(activation) {
        *g *= if h > 0.0 { 1.0 } else { h + 1.0 };
    }
}

/// Runs `block(first_row, rows, dst_rows)` over consecutive blocks of [`ROW_BLOCK`] rows of the
/// row-major `dst` (`[rows, width]`), in parallel when the pool has several threads. Used to
/// fuse a product with its element-wise epilogue while the block is still in cache.
pub fn for_row_blocks(
    dst: &mut [f32],
    width: usize,
    block: impl Fn(usize, usize, &mut [f32]) + Sync + Send,
) {
    let chunk = ROW_BLOCK * width;
    let run = |(i, d): (usize, &mut [f32])| block(i * ROW_BLOCK, d.len() / width, d);
    if rayon::current_num_threads() > 1 {
        dst.par_chunks_mut(chunk).enumerate().for_each(run);
    } else {
        dst.chunks_mut(chunk).enumerate().for_each(run);
    }
}

/// Sets every row of `dst` (`[rows, bias.len()]`) to `bias`.
pub fn fill_rows(dst: &mut [f32], bias: &[f32]) {
    for row in dst.chunks_exact_mut(bias.len()) {
        row.copy_from_slice(bias);
    }
}

/// Column sums of a row-major `[rows, cols]` matrix into `out` (`[cols]`): fixed row blocks,
/// summed block by block in order, so the result does not depend on the thread count.
pub fn column_sums(matrix: &[f32], cols: usize, out: &mut [f32]) {
    assert_eq!(out.len(), cols, "column sums: output width");
    let block_sum = |block: &[f32]| -> Vec<f32> {
        let mut acc = vec![0.0f32; cols];
        for row in block.chunks_exact(cols) {
            for (a, &x) in acc.iter_mut().zip(row) {
                *a += x;
            }
        }
        acc
    };
    let partials: Vec<Vec<f32>> = if rayon::current_num_threads() > 1 {
        matrix.par_chunks(ROW_BLOCK * cols).map(block_sum).collect()
    } else {
        matrix.chunks(ROW_BLOCK * cols).map(block_sum).collect()
    };
    out.fill(0.0);
    for p in partials {
        for (o, x) in out.iter_mut().zip(p) {
            *o += x;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: &[f32], b: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
        let mut c = vec![0.0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|p| a[i * k + p] * b[p * n + j]).sum();
            }
        }
        c
    }

    fn transpose(a: &[f32], rows: usize, cols: usize) -> Vec<f32> {
        let mut t = vec![0.0f32; rows * cols];
        for i in 0..rows {
            for j in 0..cols {
                t[j * rows + i] = a[i * cols + j];
            }
        }
        t
    }

    #[test]
    fn matmul_matches_naive_products_in_all_layouts() {
        let (m, k, n) = (37, 19, 23);
        let a: Vec<f32> = (0..m * k)
            .map(|i| ((i * 7 % 13) as f32 - 6.0) / 5.0)
            .collect();
        let b: Vec<f32> = (0..k * n)
            .map(|i| ((i * 5 % 11) as f32 - 5.0) / 3.0)
            .collect();
        let want = naive(&a, &b, m, k, n);
        let at = transpose(&a, m, k);
        let bt = transpose(&b, k, n);
        let cases = [
            (Operand::plain(&a, m, k), Operand::plain(&b, k, n)),
            (Operand::transpose(&at, k, m), Operand::plain(&b, k, n)),
            (Operand::plain(&a, m, k), Operand::transpose(&bt, n, k)),
            (Operand::transpose(&at, k, m), Operand::transpose(&bt, n, k)),
        ];
        for (lhs, rhs) in cases {
            let mut c = vec![1.0f32; m * n];
            matmul(&mut c, lhs, rhs, false);
            for (x, y) in c.iter().zip(&want) {
                assert!((x - y).abs() <= 1e-4 * (1.0 + y.abs()), "{x} vs {y}");
            }
            matmul(&mut c, lhs, rhs, true);
            for (x, y) in c.iter().zip(&want) {
                assert!((x - 2.0 * y).abs() <= 2e-4 * (1.0 + y.abs()));
            }
        }
    }

    #[test]
    fn fast_exp_is_within_a_few_ulp_of_libm() {
        let mut worst = 0.0f64;
        let mut x = -87.0f32;
        while x < 88.0 {
            let want = (x as f64).exp();
            let got = fast_exp(x) as f64;
            worst = worst.max(((got - want) / want).abs());
            x += 0.0137;
        }
        assert!(worst < 4e-7, "worst relative error {worst}");
        assert!(fast_exp(f32::NAN).is_nan());
        assert_eq!(fast_exp(0.0), 1.0);
    }

    #[test]
    fn elu_and_its_derivative_match_the_definition() {
        let mut v: Vec<f32> = (-300..300).map(|i| i as f32 / 37.0).collect();
        let z = v.clone();
        elu_in_place(&mut v);
        for (h, &z) in v.iter().zip(&z) {
            let want = if z > 0.0 { z } else { z.exp_m1() };
            assert!((h - want).abs() < 1e-6, "elu({z}) = {h}, want {want}");
        }
        let mut g = vec![2.0f32; z.len()];
        elu_backward_in_place(&mut g, &v);
        for (g, &z) in g.iter().zip(&z) {
            let want = 2.0 * if z > 0.0 { 1.0 } else { z.exp() };
            assert!((g - want).abs() < 1e-6);
        }
    }

    #[test]
    fn column_sums_add_every_row() {
        let (rows, cols) = (1500, 7);
        let m: Vec<f32> = (0..rows * cols).map(|i| (i % cols) as f32 + 0.5).collect();
        let mut out = vec![0.0; cols];
        column_sums(&m, cols, &mut out);
        for (j, s) in out.iter().enumerate() {
            assert_eq!(*s, rows as f32 * (j as f32 + 0.5));
        }
    }
}
