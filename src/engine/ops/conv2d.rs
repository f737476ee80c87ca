//! 2-D convolution and transposed convolution in NHWC (`shaders/conv2d.wgsl`; spec
//! emerald.md §3). Layouts: x (B, H, W, Cin), weights (K, K, Cin, Cout), bias (Cout); NHWC
//! suits the 4×4×1024 latent read as tokens. A 1×1 convolution runs as a matmul.

use super::{LOOP_CHUNK, output, same_gpu};
use crate::engine::gpu::groups_1d;
use crate::engine::params::Params;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

/// Kernel size, stride and padding (top, bottom, left, right).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvSpec {
    pub k: usize,
    pub stride: usize,
    pub pad: [usize; 4],
}

impl ConvSpec {
    /// Symmetric padding `p` on every side (k4 s2 p1 halves the size).
    pub fn new(k: usize, stride: usize, p: usize) -> ConvSpec {
        ConvSpec {
            k,
            stride,
            pad: [p; 4],
        }
    }
    /// TensorFlow-style "same" padding: total k − s split with the extra row/column at the
    /// bottom/right (k4 s2: 1 top/left, 2 bottom/right, as TWISTER's encoder).
    pub fn same(k: usize, stride: usize) -> ConvSpec {
        let total = k.saturating_sub(stride);
        let lo = total / 2;
        ConvSpec {
            k,
            stride,
            pad: [lo, total - lo, lo, total - lo],
        }
    }
    fn out_size(&self, h: usize, w: usize) -> Option<(usize, usize)> {
        let hh = (h + self.pad[0] + self.pad[1]).checked_sub(self.k)? / self.stride + 1;
        let ww = (w + self.pad[2] + self.pad[3]).checked_sub(self.k)? / self.stride + 1;
        Some((hh, ww))
    }
}

/// One gather dispatch (see the shader). `src` (B, h_in, w_in, c_red) → out (B, h_out, w_out, c_out).
#[allow(clippy::too_many_arguments)]
fn gather(
    pattern: u32,
    src: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    dims: [usize; 7],
    spec: &ConvSpec,
    w_strides: [usize; 3],
    out: &Tensor,
) -> Result<()> {
    let [b, h_in, w_in, c_red, h_out, w_out, c_out] = dims;
    let bt = bias.cloned().unwrap_or_else(|| w.detach());
    let p = Params::new()
        .u(b)
        .u(h_in)
        .u(w_in)
        .u(c_red)
        .u(h_out)
        .u(w_out)
        .u(c_out)
        .u(spec.k)
        .u(spec.stride)
        .u(spec.pad[0])
        .u(spec.pad[2])
        .u(src.off())
        .u(w.off())
        .u(out.off())
        .u(w_strides[0])
        .u(w_strides[1])
        .u(w_strides[2])
        .u(bias.is_some() as usize)
        .u(bt.off())
        .u(0);
    src.gpu().dispatch(
        "conv2d",
        "conv2d_gather",
        &[("PATTERN", pattern as f64)],
        &[src.buf(), w.buf(), bt.buf(), out.buf()],
        &p,
        groups_1d(b * h_out * w_out * c_out),
    )
}

/// dW (K, K, Cin, Cout) = Σ over positions of the small grid of big·small (see the shader).
#[allow(clippy::too_many_arguments)]
fn weight_grad(
    big: &Tensor,
    small: &Tensor,
    swap: bool,
    b: usize,
    big_hw: (usize, usize),
    small_hw: (usize, usize),
    cin: usize,
    cout: usize,
    spec: &ConvSpec,
) -> Result<Tensor> {
    let gpu = big.gpu();
    let positions = b * small_hw.0 * small_hw.1;
    let chunks = positions.div_ceil(LOOP_CHUNK).max(1);
    let k = spec.k;
    let parts = gpu.empty("conv2d weight grad", &[chunks, k, k, cin, cout], false)?;
    let p = Params::new()
        .u(b)
        .u(big_hw.0)
        .u(big_hw.1)
        .u(cin)
        .u(small_hw.0)
        .u(small_hw.1)
        .u(cout)
        .u(k)
        .u(spec.stride)
        .u(spec.pad[0])
        .u(spec.pad[2])
        .u(big.off())
        .u(small.off())
        .u(LOOP_CHUNK);
    gpu.dispatch(
        "conv2d",
        "conv2d_weight_grad",
        &[("SWAP", if swap { 1.0 } else { 0.0 })],
        &[big.buf(), small.buf(), parts.buf()],
        &p,
        groups_1d(chunks * k * k * cin * cout),
    )?;
    parts.sum(0, false)
}

struct Shapes {
    b: usize,
    h: usize,
    w: usize,
    cin: usize,
    cout: usize,
}

fn check(
    op: &str,
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    spec: &ConvSpec,
) -> Result<Shapes> {
    same_gpu(op, x, w)?;
    let (xs, ws) = (x.shape(), w.shape());
    let ok = xs.len() == 4
        && ws.len() == 4
        && ws[0] == spec.k
        && ws[1] == spec.k
        && ws[2] == xs[3]
        && spec.k > 0
        && spec.stride > 0
        && bias.is_none_or(|b| b.shape() == [ws[3]]);
    if !ok {
        return Err(Error::Shape(format!(
            "{op}: x {xs:?} must be (B, H, W, Cin), weights {ws:?} ({}, {}, Cin, Cout), bias (Cout), got bias {:?}",
            spec.k,
            spec.k,
            bias.map(|b| b.shape().to_vec())
        )));
    }
    let (cin, cout) = (ws[2], ws[3]);
    // One invocation loops over K·K·channels, within lavapipe's loop limit.
    if spec.k * spec.k * (cin.max(cout) + 1) > LOOP_CHUNK {
        return Err(Error::Shape(format!(
            "{op}: K·K·channels = {}·{}·{} is above the kernel's {LOOP_CHUNK}",
            spec.k,
            spec.k,
            cin.max(cout)
        )));
    }
    Ok(Shapes {
        b: xs[0],
        h: xs[1],
        w: xs[2],
        cin,
        cout,
    })
}

/// Convolution: x (B, H, W, Cin), w (K, K, Cin, Cout), bias (Cout) → (B, Ho, Wo, Cout),
/// Ho = (H + pad_top + pad_bottom − K)/s + 1.
pub fn conv2d(x: &Tensor, w: &Tensor, bias: Option<&Tensor>, spec: ConvSpec) -> Result<Tensor> {
    let s = check("conv2d", x, w, bias, &spec)?;
    let (ho, wo) = spec.out_size(s.h, s.w).ok_or_else(|| {
        Error::Shape(format!(
            "conv2d: input {}×{} is smaller than the kernel {} with its padding",
            s.h, s.w, spec.k
        ))
    })?;
    if spec.k == 1 && spec.stride == 1 && spec.pad == [0; 4] {
        // 1×1: a matmul over pixels (the fast kernel), differentiable as such.
        let flat = x.reshape(&[s.b * s.h * s.w, s.cin])?;
        let y = flat.matmul(&w.reshape(&[s.cin, s.cout])?)?;
        let y = match bias {
            Some(b) => y.add(b)?,
            None => y,
        };
        return y.reshape(&[s.b, s.h, s.w, s.cout]);
    }
    let gpu = x.gpu();
    let mut inputs = vec![x, w];
    inputs.extend(bias);
    let y = output(gpu, "conv2d", &[s.b, ho, wo, s.cout], &inputs)?;
    let cc = s.cin * s.cout;
    gather(
        0,
        x,
        w,
        bias,
        [s.b, s.h, s.w, s.cin, ho, wo, s.cout],
        &spec,
        [cc, s.cout, 1],
        &y,
    )?;
    if y.requires_grad() {
        let (xd, wd) = (x.detach(), w.detach());
        let has_bias = bias.is_some();
        let mut ins = vec![x.clone(), w.clone()];
        ins.extend(bias.cloned());
        gpu.record(
            &y,
            ins,
            Box::new(move |g, needs| {
                let gpu = g.gpu();
                let mut r = vec![None, None];
                if needs[0] {
                    let dx = gpu.empty("conv2d dx", xd.shape(), false)?;
                    let dims = [s.b, ho, wo, s.cout, s.h, s.w, s.cin];
                    gather(1, g, &wd, None, dims, &spec, [cc, 1, s.cout], &dx)?;
                    r[0] = Some(dx);
                }
                if needs[1] {
                    r[1] = Some(weight_grad(
                        &xd,
                        g,
                        false,
                        s.b,
                        (s.h, s.w),
                        (ho, wo),
                        s.cin,
                        s.cout,
                        &spec,
                    )?);
                }
                if has_bias {
                    r.push(
                        needs[2]
                            .then(|| g.reshape(&[s.b * ho * wo, s.cout])?.sum(0, false))
                            .transpose()?,
                    );
                }
                Ok(r)
            }),
        );
    }
    Ok(y)
}

/// Transposed convolution with symmetric padding: x (B, H, W, Cin), w (K, K, Cin, Cout),
/// bias (Cout) → (B, (H − 1)·s − 2p + K, …, Cout). k4 s2 p1 doubles the size.
pub fn conv_transpose2d(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    k: usize,
    stride: usize,
    pad: usize,
) -> Result<Tensor> {
    let spec = ConvSpec::new(k, stride, pad);
    let s = check("conv_transpose2d", x, w, bias, &spec)?;
    let (ho, wo) = match (
        ((s.h - 1) * stride + k).checked_sub(2 * pad),
        ((s.w - 1) * stride + k).checked_sub(2 * pad),
    ) {
        (Some(a), Some(b)) if a > 0 && b > 0 && s.h > 0 && s.w > 0 => (a, b),
        _ => {
            return Err(Error::Shape(format!(
                "conv_transpose2d: padding {pad} leaves no output for {}×{}",
                s.h, s.w
            )));
        }
    };
    let gpu = x.gpu();
    let mut inputs = vec![x, w];
    inputs.extend(bias);
    let y = output(gpu, "conv_transpose2d", &[s.b, ho, wo, s.cout], &inputs)?;
    let cc = s.cin * s.cout;
    gather(
        1,
        x,
        w,
        bias,
        [s.b, s.h, s.w, s.cin, ho, wo, s.cout],
        &spec,
        [cc, s.cout, 1],
        &y,
    )?;
    if y.requires_grad() {
        let (xd, wd) = (x.detach(), w.detach());
        let has_bias = bias.is_some();
        let mut ins = vec![x.clone(), w.clone()];
        ins.extend(bias.cloned());
        gpu.record(
            &y,
            ins,
            Box::new(move |g, needs| {
                let gpu = g.gpu();
                let mut r = vec![None, None];
                if needs[0] {
                    let dx = gpu.empty("conv_transpose2d dx", xd.shape(), false)?;
                    let dims = [s.b, ho, wo, s.cout, s.h, s.w, s.cin];
                    gather(0, g, &wd, None, dims, &spec, [cc, 1, s.cout], &dx)?;
                    r[0] = Some(dx);
                }
                if needs[1] {
                    r[1] = Some(weight_grad(
                        g,
                        &xd,
                        true,
                        s.b,
                        (ho, wo),
                        (s.h, s.w),
                        s.cin,
                        s.cout,
                        &spec,
                    )?);
                }
                if has_bias {
                    r.push(
                        needs[2]
                            .then(|| g.reshape(&[s.b * ho * wo, s.cout])?.sum(0, false))
                            .transpose()?,
                    );
                }
                Ok(r)
            }),
        );
    }
    Ok(y)
}
