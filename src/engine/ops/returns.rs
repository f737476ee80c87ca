//! λ-returns, trajectory weights and return normalisation (`shaders/returns.wgsl`; spec
//! emerald.md §7.3). Both produce targets for the actor and critic, so they have no gradient.

use crate::engine::params::Params;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

/// Longest input `return_norm` takes: its bisections loop 4·32·(len/256 + 8) times per
/// invocation, within lavapipe's 65535 loop iterations.
pub const RETURN_NORM_MAX: usize = 256 * 480;

/// Discount and mixing of the λ-return.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReturnConfig {
    pub gamma: f32,
    pub lambda: f32,
}

/// rew, con_logits, val (N, H + 1) over the imagined states, cont0 (N) the starts' true
/// continues → (returns R_k, weights w_k), each (N, H) for k = 0..H − 1 (see the shader for the
/// recursions; continues are the mode [logit > 0] of the continue head from k = 1 on).
pub fn lambda_returns(
    rew: &Tensor,
    con_logits: &Tensor,
    cont0: &Tensor,
    val: &Tensor,
    cfg: ReturnConfig,
) -> Result<(Tensor, Tensor)> {
    let s = rew.shape();
    if s.len() != 2
        || s[1] < 2
        || con_logits.shape() != s
        || val.shape() != s
        || cont0.shape() != [s[0]]
    {
        return Err(Error::Shape(format!(
            "lambda_returns: rewards {s:?}, continue logits {:?} and values {:?} must be equal (N, H + 1) with H ≥ 1, start continues {:?} (N)",
            con_logits.shape(),
            val.shape(),
            cont0.shape()
        )));
    }
    let (n, h) = (s[0], s[1] - 1);
    let gpu = rew.gpu();
    let ret = gpu.empty("lambda returns", &[n, h], false)?;
    let weight = gpu.empty("return weights", &[n, h], false)?;
    let p = Params::new()
        .u(n)
        .u(h)
        .f(cfg.gamma)
        .f(cfg.lambda)
        .u(rew.off())
        .u(con_logits.off())
        .u(cont0.off())
        .u(val.off());
    // 64-wide workgroups (the shader's), one invocation per start.
    let groups = crate::engine::gpu::groups_split(n.div_ceil(64));
    gpu.dispatch(
        "returns",
        "lambda_returns",
        &[],
        &[
            rew.buf(),
            con_logits.buf(),
            cont0.buf(),
            val.buf(),
            ret.buf(),
            weight.buf(),
        ],
        &p,
        groups,
    )?;
    Ok((ret, weight))
}

/// Percentile return normalisation: quantiles `lo_q`, `hi_q` of all of `returns` (torch's
/// linear interpolation), folded into the EMA `state` (5) = [P_lo, P_hi, S, lo, hi] in place:
/// P ← (1 − rate)·P + rate·quantile, S = max(limit, P_hi − P_lo). Start `state` at zeros.
pub fn return_norm(
    returns: &Tensor,
    state: &Tensor,
    quantiles: (f32, f32),
    rate: f32,
    limit: f32,
) -> Result<()> {
    let len = returns.numel();
    if len == 0 || len > RETURN_NORM_MAX || state.shape() != [5] {
        return Err(Error::Shape(format!(
            "return_norm: {len} returns (1 to {RETURN_NORM_MAX}: fewer starts or a shorter horizon) and state {:?} (5)",
            state.shape()
        )));
    }
    let p = Params::new()
        .u(len)
        .u(returns.off())
        .f(quantiles.0)
        .f(quantiles.1)
        .f(rate)
        .f(limit);
    // The state is written at element 0: a view elsewhere would need an offset.
    if state.off() != 0 {
        return Err(Error::Invalid(
            "return_norm: the state must be its own tensor, not a view".into(),
        ));
    }
    returns.gpu().dispatch(
        "returns",
        "return_norm",
        &[],
        &[returns.buf(), state.buf()],
        &p,
        [1, 1, 1],
    )
}
