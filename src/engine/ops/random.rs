//! Counter-based random tensors and dropout (`shaders/random.wgsl`, `engine::rng`).

use super::output;
use crate::engine::gpu::{Gpu, groups_1d};
use crate::engine::params::Params;
use crate::engine::rng;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

fn rng_params(n: usize, off_x: usize, off_y: usize, seed: u64, stream: u64, prob: f32) -> Params {
    let k = rng::stream_key(seed, stream);
    Params::new()
        .u(n)
        .u(off_x)
        .u(off_y)
        .u(0)
        .u(k[0] as usize)
        .u(k[1] as usize)
        .u(0)
        .u(0)
        .f(prob)
}

fn fill(gpu: &Gpu, shape: &[usize], seed: u64, stream: u64, dist: u32) -> Result<Tensor> {
    let y = gpu.empty("random", shape, false)?;
    let n = y.numel();
    if n > u32::MAX as usize {
        return Err(Error::Shape(format!(
            "random tensor of {n} elements: above 2^32"
        )));
    }
    let p = rng_params(n, 0, y.off(), seed, stream, 0.0);
    gpu.dispatch(
        "random",
        "random_fill",
        &[("DIST", dist as f64)],
        &[y.buf()],
        &p,
        groups_1d(n),
    )?;
    Ok(y)
}

/// Element i is `rng::uniform(rng::stream_key(seed, stream), i)`: in [0, 1), 24 bits.
pub fn uniform(gpu: &Gpu, shape: &[usize], seed: u64, stream: u64) -> Result<Tensor> {
    fill(gpu, shape, seed, stream, 0)
}

/// Element i is `rng::gumbel(rng::stream_key(seed, stream), i)`.
pub fn gumbel(gpu: &Gpu, shape: &[usize], seed: u64, stream: u64) -> Result<Tensor> {
    fill(gpu, shape, seed, stream, 1)
}

/// Zeroes each element with probability `prob` (mask from the (seed, stream) uniform
/// stream: dropped where u < prob), scaling the kept ones by 1/(1 − prob).
pub fn dropout(x: &Tensor, prob: f32, seed: u64, stream: u64) -> Result<Tensor> {
    if !(0.0..1.0).contains(&prob) {
        return Err(Error::Invalid(format!(
            "dropout probability {prob} must be in [0, 1)"
        )));
    }
    let gpu = x.gpu();
    let y = output(gpu, "dropout", x.shape(), &[x])?;
    let n = x.numel();
    let p = rng_params(n, x.off(), y.off(), seed, stream, prob);
    gpu.dispatch(
        "random",
        "dropout",
        &[],
        &[x.buf(), y.buf()],
        &p,
        groups_1d(n),
    )?;
    if y.requires_grad() {
        gpu.record(
            &y,
            vec![x.clone()],
            Box::new(move |g, _| {
                let gpu = g.gpu();
                let dx = gpu.empty("dropout grad", g.shape(), false)?;
                let p = rng_params(n, g.off(), 0, seed, stream, prob);
                gpu.dispatch(
                    "random",
                    "dropout",
                    &[],
                    &[g.buf(), dx.buf()],
                    &p,
                    groups_1d(n),
                )?;
                Ok(vec![Some(dx)])
            }),
        );
    }
    Ok(y)
}
