//! How close a step comes to the machine: the multiply-adds of its matrix products,
//! counted from the networks' shapes, against the rate of a large f32 matrix product on
//! the same torch threads, measured in the same run. A step at a fraction `f` of that rate
//! can be made at most `1 / f` times faster without doing fewer products, which bounds
//! any speedup over a peer that runs the same products.

use std::time::Instant;

use serde::Serialize;
use tch::{Kind, Tensor};

/// Multiply-adds of one row's forward pass through an MLP of `widths`
/// (`[in, hidden.., out]`); biases and activations are not counted.
pub fn forward_macs(widths: &[usize]) -> f64 {
    widths.windows(2).map(|w| (w[0] * w[1]) as f64).sum()
}

/// Multiply-adds of one row's backward pass through an MLP of `widths`: the weights'
/// gradients (as many as the forward pass) when `weights`, and the gradient to each layer's
/// input, the first layer's only when `input` (an observation needs none; an action that
/// a critic is differentiated by does).
pub fn backward_macs(widths: &[usize], weights: bool, input: bool) -> f64 {
    let forward = forward_macs(widths);
    let first = widths.get(..2).map_or(0.0, forward_macs);
    let to_inputs = if input { forward } else { forward - first };
    if weights {
        forward + to_inputs
    } else {
        to_inputs
    }
}

/// The product rate of this machine against a step's.
#[derive(Debug, Clone, Serialize)]
pub struct Roofline {
    /// An `N x N` by `N x N` f32 matrix product on torch's threads (N = [`PEAK_N`]), in
    /// GFLOP/s (two per multiply-add): the best of [`PEAK_ROUNDS`] rounds before the timed
    /// steps and as many after (a shared machine's load moves between the two).
    pub peak_gflops: f64,
    /// The step's matrix products, GFLOP (two per multiply-add).
    pub step_gflop: f64,
    /// What the step achieved: `step_gflop` over its measured time, GFLOP/s.
    pub step_gflops: f64,
    /// `step_gflops / peak_gflops`.
    pub fraction: f64,
    /// The step's products at the peak rate, ms: no step that runs them is faster.
    pub floor_ms: f64,
}

/// The peak product's size.
pub const PEAK_N: i64 = 1024;
/// Rounds of the peak product (each 10 to 35 ms).
pub const PEAK_ROUNDS: usize = 30;

/// The rate of [`PEAK_N`]-square f32 products on torch's threads, GFLOP/s.
pub fn peak_gflops() -> f64 {
    let a = Tensor::ones(&[PEAK_N, PEAK_N], (Kind::Float, tch::Device::Cpu));
    let b = &a * 0.5;
    let _ = a.matmul(&b);
    let best = (0..PEAK_ROUNDS)
        .map(|_| {
            let start = Instant::now();
            let c = a.matmul(&b);
            let s = start.elapsed().as_secs_f64();
            drop(c);
            s
        })
        .fold(f64::INFINITY, f64::min);
    2.0 * (PEAK_N as f64).powi(3) / best / 1e9
}

impl Roofline {
    /// A step of `macs` multiply-adds that took `ms` milliseconds, against `peak_gflops`.
    pub fn new(peak_gflops: f64, macs: f64, ms: f64) -> Roofline {
        let step_gflop = 2.0 * macs / 1e9;
        let step_gflops = step_gflop / (ms / 1e3);
        Roofline {
            peak_gflops,
            step_gflop,
            step_gflops,
            fraction: step_gflops / peak_gflops,
            floor_ms: 1e3 * step_gflop / peak_gflops,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_backward_pass_counts_the_weight_and_input_gradients_it_needs() {
        // 3 -> 4 -> 2: 12 + 8 multiply-adds forward.
        let w = [3, 4, 2];
        assert_eq!(forward_macs(&w), 20.0);
        assert_eq!(backward_macs(&w, true, false), 20.0 + 8.0);
        assert_eq!(backward_macs(&w, true, true), 40.0);
        assert_eq!(backward_macs(&w, false, true), 20.0);
        // Half-cheetah's 2x256 policy: 17*256 + 256*256 + 256*6 forward; back to the
        // weights as many, and to the inputs of the two upper layers 256*256 + 256*6.
        let pi = [17, 256, 256, 6];
        assert_eq!(forward_macs(&pi), 71_424.0);
        assert_eq!(backward_macs(&pi, true, false), 71_424.0 + 67_072.0);
        let r = Roofline::new(100.0, 5e8, 20.0);
        assert!((r.step_gflops - 50.0).abs() < 1e-9 && (r.fraction - 0.5).abs() < 1e-12);
        assert!((r.floor_ms - 10.0).abs() < 1e-9);
    }

    #[test]
    fn the_peak_rate_is_that_of_a_product_that_ran() {
        let peak = peak_gflops();
        assert!(peak.is_finite() && peak > 0.1, "{peak}");
    }
}
