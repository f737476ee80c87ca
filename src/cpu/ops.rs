//! Forward and backward of every op, in f64.

use super::{CpuTensor, broadcast_index, broadcast_shape, ravel, unravel};
use crate::engine::ops::{BinaryOp, ReduceOp, UnaryOp};
use crate::engine::rng;

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

pub fn unary(x: &CpuTensor, op: UnaryOp) -> CpuTensor {
    let f = |v: f64| -> f64 {
        match op {
            UnaryOp::Exp => v.exp(),
            UnaryOp::Log => v.ln(),
            UnaryOp::Tanh => v.tanh(),
            UnaryOp::Sigmoid => sigmoid(v),
            UnaryOp::Relu => v.max(0.0),
            UnaryOp::Silu => v * sigmoid(v),
            UnaryOp::Square => v * v,
            UnaryOp::Sqrt => v.sqrt(),
            UnaryOp::Abs => v.abs(),
            UnaryOp::Sign => {
                if v > 0.0 {
                    1.0
                } else if v < 0.0 {
                    -1.0
                } else {
                    0.0
                }
            }
            UnaryOp::Affine(a, b) => a as f64 * v + b as f64,
            UnaryOp::Clamp(a, b) => v.max(a as f64).min(b as f64),
            UnaryOp::Powf(a) => v.powf(a as f64),
            UnaryOp::Recip => 1.0 / v,
            UnaryOp::Softplus => (1.0 + v.exp()).ln(),
            UnaryOp::Symlog => symlog(v),
            UnaryOp::Symexp => {
                if v == 0.0 {
                    0.0
                } else {
                    v.signum() * (v.abs().exp() - 1.0)
                }
            }
        }
    };
    CpuTensor::new(&x.shape, x.data.iter().map(|&v| f(v)).collect())
}

pub fn unary_backward(x: &CpuTensor, g: &CpuTensor, op: UnaryOp) -> CpuTensor {
    let df = |v: f64| -> f64 {
        match op {
            UnaryOp::Exp => v.exp(),
            UnaryOp::Log => 1.0 / v,
            UnaryOp::Tanh => 1.0 - v.tanh().powi(2),
            UnaryOp::Sigmoid => sigmoid(v) * (1.0 - sigmoid(v)),
            UnaryOp::Relu => {
                if v > 0.0 {
                    1.0
                } else {
                    0.0
                }
            }
            UnaryOp::Silu => sigmoid(v) + v * sigmoid(v) * (1.0 - sigmoid(v)),
            UnaryOp::Square => 2.0 * v,
            UnaryOp::Sqrt => 0.5 / v.sqrt(),
            UnaryOp::Abs => v.signum() * if v == 0.0 { 0.0 } else { 1.0 },
            UnaryOp::Sign => 0.0,
            UnaryOp::Affine(a, _) => a as f64,
            UnaryOp::Clamp(a, b) => {
                if v >= a as f64 && v <= b as f64 {
                    1.0
                } else {
                    0.0
                }
            }
            UnaryOp::Powf(a) => a as f64 * v.powf(a as f64 - 1.0),
            UnaryOp::Recip => -1.0 / (v * v),
            UnaryOp::Softplus => sigmoid(v),
            UnaryOp::Symlog => 1.0 / (1.0 + v.abs()),
            UnaryOp::Symexp => v.abs().exp(),
        }
    };
    CpuTensor::new(
        &x.shape,
        x.data
            .iter()
            .zip(&g.data)
            .map(|(&v, &gv)| gv * df(v))
            .collect(),
    )
}

fn bin(a: f64, b: f64, op: BinaryOp) -> f64 {
    match op {
        BinaryOp::Add => a + b,
        BinaryOp::Sub => a - b,
        BinaryOp::Mul => a * b,
        BinaryOp::Div => a / b,
        BinaryOp::Maximum => a.max(b),
        BinaryOp::Minimum => a.min(b),
    }
}

pub fn binary(a: &CpuTensor, b: &CpuTensor, op: BinaryOp) -> CpuTensor {
    let out = broadcast_shape(&a.shape, &b.shape);
    let n: usize = out.iter().product();
    let data = (0..n)
        .map(|i| {
            let idx = unravel(i, &out);
            bin(
                a.data[broadcast_index(&idx, &a.shape)],
                b.data[broadcast_index(&idx, &b.shape)],
                op,
            )
        })
        .collect();
    CpuTensor::new(&out, data)
}

/// (d a, d b), each summed over its broadcast dimensions.
pub fn binary_backward(
    a: &CpuTensor,
    b: &CpuTensor,
    g: &CpuTensor,
    op: BinaryOp,
) -> (CpuTensor, CpuTensor) {
    let out = &g.shape;
    let mut da = CpuTensor::zeros(&a.shape);
    let mut db = CpuTensor::zeros(&b.shape);
    for i in 0..g.numel() {
        let idx = unravel(i, out);
        let (ia, ib) = (
            broadcast_index(&idx, &a.shape),
            broadcast_index(&idx, &b.shape),
        );
        let (x, y, gv) = (a.data[ia], b.data[ib], g.data[i]);
        let (ga, gb) = match op {
            BinaryOp::Add => (1.0, 1.0),
            BinaryOp::Sub => (1.0, -1.0),
            BinaryOp::Mul => (y, x),
            BinaryOp::Div => (1.0 / y, -x / (y * y)),
            BinaryOp::Maximum => {
                if x >= y {
                    (1.0, 0.0)
                } else {
                    (0.0, 1.0)
                }
            }
            BinaryOp::Minimum => {
                if x <= y {
                    (1.0, 0.0)
                } else {
                    (0.0, 1.0)
                }
            }
        };
        da.data[ia] += gv * ga;
        db.data[ib] += gv * gb;
    }
    (da, db)
}

pub fn where_select(c: &CpuTensor, a: &CpuTensor, b: &CpuTensor) -> CpuTensor {
    let out = broadcast_shape(&c.shape, &broadcast_shape(&a.shape, &b.shape));
    let n: usize = out.iter().product();
    let data = (0..n)
        .map(|i| {
            let idx = unravel(i, &out);
            if c.data[broadcast_index(&idx, &c.shape)] != 0.0 {
                a.data[broadcast_index(&idx, &a.shape)]
            } else {
                b.data[broadcast_index(&idx, &b.shape)]
            }
        })
        .collect();
    CpuTensor::new(&out, data)
}

pub fn where_backward(
    c: &CpuTensor,
    a_shape: &[usize],
    b_shape: &[usize],
    g: &CpuTensor,
) -> (CpuTensor, CpuTensor) {
    let mut da = CpuTensor::zeros(a_shape);
    let mut db = CpuTensor::zeros(b_shape);
    for i in 0..g.numel() {
        let idx = unravel(i, &g.shape);
        if c.data[broadcast_index(&idx, &c.shape)] != 0.0 {
            da.data[broadcast_index(&idx, a_shape)] += g.data[i];
        } else {
            db.data[broadcast_index(&idx, b_shape)] += g.data[i];
        }
    }
    (da, db)
}

/// Element (bi, r, c) of the logical matrix op(x), where x is (batch…, R, C) or unbatched.
fn mat_at(x: &CpuTensor, t: bool, bi: usize, r: usize, c: usize) -> f64 {
    let n = x.shape.len();
    let (rows, cols) = (x.shape[n - 2], x.shape[n - 1]);
    let batched = n > 2;
    let base = if batched { bi * rows * cols } else { 0 };
    let (i, j) = if t { (c, r) } else { (r, c) };
    x.data[base + i * cols + j]
}

fn mm_dims(a: &CpuTensor, b: &CpuTensor, ta: bool, tb: bool) -> (Vec<usize>, usize, usize, usize) {
    let (na, nb) = (a.shape.len(), b.shape.len());
    let (m, k) = if ta {
        (a.shape[na - 1], a.shape[na - 2])
    } else {
        (a.shape[na - 2], a.shape[na - 1])
    };
    let n = if tb { b.shape[nb - 2] } else { b.shape[nb - 1] };
    let batch = if na > 2 {
        a.shape[..na - 2].to_vec()
    } else {
        b.shape[..nb - 2].to_vec()
    };
    (batch, m, k, n)
}

pub fn matmul(a: &CpuTensor, b: &CpuTensor, ta: bool, tb: bool) -> CpuTensor {
    let (batch, m, k, n) = mm_dims(a, b, ta, tb);
    let nb: usize = batch.iter().product();
    let mut out = batch.clone();
    out.extend([m, n]);
    let mut c = CpuTensor::zeros(&out);
    for bi in 0..nb {
        for i in 0..m {
            for j in 0..n {
                let mut s = 0.0;
                for kk in 0..k {
                    s += mat_at(a, ta, bi, i, kk) * mat_at(b, tb, bi, kk, j);
                }
                c.data[(bi * m + i) * n + j] = s;
            }
        }
    }
    c
}

/// The `tiled_f16` matmul's reference: `matmul` of the operands rounded to f16 (each value
/// as the f32 the device holds, clamped to ±65504, rounded to nearest even), the exact
/// products summed in f64. A device may round f32 → f16 either way (Vulkan leaves the mode
/// to the implementation), which the tests' tolerance allows for.
pub fn matmul_f16(a: &CpuTensor, b: &CpuTensor, ta: bool, tb: bool) -> CpuTensor {
    let round = |t: &CpuTensor| CpuTensor {
        shape: t.shape.clone(),
        data: t
            .data
            .iter()
            .map(|&x| f64::from(half::f16::from_f32((x as f32).clamp(-65504.0, 65504.0))))
            .collect(),
    };
    matmul(&round(a), &round(b), ta, tb)
}

/// (d a, d b) of C = op(a)·op(b), in the stored layouts of a and b.
pub fn matmul_backward(
    a: &CpuTensor,
    b: &CpuTensor,
    ta: bool,
    tb: bool,
    g: &CpuTensor,
) -> (CpuTensor, CpuTensor) {
    let (batch, m, k, n) = mm_dims(a, b, ta, tb);
    let nb: usize = batch.iter().product();
    let mut da = CpuTensor::zeros(&a.shape);
    let mut db = CpuTensor::zeros(&b.shape);
    let (ra, rb) = (a.shape.len(), b.shape.len());
    let (a_cols, b_cols) = (a.shape[ra - 1], b.shape[rb - 1]);
    for bi in 0..nb {
        let abase = if ra > 2 {
            bi * a.shape[ra - 2] * a_cols
        } else {
            0
        };
        let bbase = if rb > 2 {
            bi * b.shape[rb - 2] * b_cols
        } else {
            0
        };
        for i in 0..m {
            for j in 0..n {
                let gv = g.data[(bi * m + i) * n + j];
                for kk in 0..k {
                    // d/d op(a)[i,kk] += g·op(b)[kk,j]; map back to a's stored position.
                    let (ai, aj) = if ta { (kk, i) } else { (i, kk) };
                    da.data[abase + ai * a_cols + aj] += gv * mat_at(b, tb, bi, kk, j);
                    let (bi_, bj) = if tb { (j, kk) } else { (kk, j) };
                    db.data[bbase + bi_ * b_cols + bj] += gv * mat_at(a, ta, bi, i, kk);
                }
            }
        }
    }
    (da, db)
}

pub fn reduce(x: &CpuTensor, axis: usize, op: ReduceOp, keepdim: bool) -> CpuTensor {
    let mut out = x.shape.clone();
    out[axis] = 1;
    let mut y = CpuTensor::new(&out, vec![f64::NAN; out.iter().product()]);
    for o in 0..y.numel() {
        let mut idx = unravel(o, &out);
        let mut acc = if op == ReduceOp::Max {
            f64::NEG_INFINITY
        } else {
            0.0
        };
        for k in 0..x.shape[axis] {
            idx[axis] = k;
            let v = x.data[ravel(&idx, &x.shape)];
            acc = if op == ReduceOp::Max {
                acc.max(v)
            } else {
                acc + v
            };
        }
        if op == ReduceOp::Mean {
            acc /= x.shape[axis] as f64;
        }
        y.data[o] = acc;
    }
    if !keepdim {
        y.shape.remove(axis);
    }
    y
}

pub fn reduce_backward(x: &CpuTensor, axis: usize, op: ReduceOp, g: &CpuTensor) -> CpuTensor {
    let mut kept = x.shape.clone();
    kept[axis] = 1;
    let mut dx = CpuTensor::zeros(&x.shape);
    let len = x.shape[axis];
    for o in 0..g.numel() {
        let mut idx = unravel(o, &kept);
        match op {
            ReduceOp::Sum | ReduceOp::Mean => {
                let s = if op == ReduceOp::Mean {
                    1.0 / len as f64
                } else {
                    1.0
                };
                for k in 0..len {
                    idx[axis] = k;
                    dx.data[ravel(&idx, &x.shape)] = g.data[o] * s;
                }
            }
            ReduceOp::Max => {
                let mut best = 0;
                for k in 0..len {
                    idx[axis] = k;
                    let v = x.data[ravel(&idx, &x.shape)];
                    idx[axis] = best;
                    if v > x.data[ravel(&idx, &x.shape)] {
                        best = k;
                    }
                }
                idx[axis] = best;
                dx.data[ravel(&idx, &x.shape)] = g.data[o];
            }
        }
    }
    dx
}

fn rows(x: &CpuTensor) -> (usize, usize) {
    let c = *x.shape.last().expect("rank ≥ 1");
    (x.numel() / c, c)
}

pub fn softmax(x: &CpuTensor, log: bool) -> CpuTensor {
    let (r, c) = rows(x);
    let mut y = x.clone();
    for i in 0..r {
        let row = &x.data[i * c..(i + 1) * c];
        let m = row.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let s: f64 = row.iter().map(|v| (v - m).exp()).sum();
        for j in 0..c {
            y.data[i * c + j] = if log {
                row[j] - m - s.ln()
            } else {
                (row[j] - m).exp() / s
            };
        }
    }
    y
}

pub fn softmax_backward(x: &CpuTensor, g: &CpuTensor, log: bool) -> CpuTensor {
    let (r, c) = rows(x);
    let p = softmax(x, false);
    let mut dx = x.clone();
    for i in 0..r {
        for j in 0..c {
            // Jacobian row by row: d y_k / d x_j.
            let mut s = 0.0;
            for k in 0..c {
                let pk = p.data[i * c + k];
                let pj = p.data[i * c + j];
                let d = if log {
                    (if j == k { 1.0 } else { 0.0 }) - pj
                } else {
                    pk * ((if j == k { 1.0 } else { 0.0 }) - pj)
                };
                s += g.data[i * c + k] * d;
            }
            dx.data[i * c + j] = s;
        }
    }
    dx
}

pub fn layer_norm(x: &CpuTensor, gamma: &CpuTensor, beta: &CpuTensor, eps: f64) -> CpuTensor {
    let (r, c) = rows(x);
    let mut y = x.clone();
    for i in 0..r {
        let row = &x.data[i * c..(i + 1) * c];
        let mean = row.iter().sum::<f64>() / c as f64;
        let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / c as f64;
        for j in 0..c {
            y.data[i * c + j] = (row[j] - mean) / (var + eps).sqrt() * gamma.data[j] + beta.data[j];
        }
    }
    y
}

/// (dx, dgamma, dbeta), dx through the full Jacobian of each row.
pub fn layer_norm_backward(
    x: &CpuTensor,
    gamma: &CpuTensor,
    g: &CpuTensor,
    eps: f64,
) -> (CpuTensor, CpuTensor, CpuTensor) {
    let (r, c) = rows(x);
    let mut dx = CpuTensor::zeros(&x.shape);
    let mut dgamma = CpuTensor::zeros(&[c]);
    let mut dbeta = CpuTensor::zeros(&[c]);
    let n = c as f64;
    for i in 0..r {
        let row = &x.data[i * c..(i + 1) * c];
        let mean = row.iter().sum::<f64>() / n;
        let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        let sd = (var + eps).sqrt();
        for k in 0..c {
            let gk = g.data[i * c + k];
            dgamma.data[k] += gk * (row[k] - mean) / sd;
            dbeta.data[k] += gk;
            // d xhat_k / d x_j = (δ_kj − 1/n)/sd − (x_k − μ)(x_j − μ)/(n·sd³)
            for j in 0..c {
                let delta = if j == k { 1.0 } else { 0.0 };
                let d =
                    (delta - 1.0 / n) / sd - (row[k] - mean) * (row[j] - mean) / (n * sd.powi(3));
                dx.data[i * c + j] += gk * gamma.data[k] * d;
            }
        }
    }
    (dx, dgamma, dbeta)
}

fn index_of(v: f64, n: usize) -> Option<usize> {
    (v >= 0.0 && v < n as f64 && v.fract() == 0.0).then_some(v as usize)
}

pub fn embedding(table: &CpuTensor, idx: &CpuTensor) -> CpuTensor {
    let (v, d) = (table.shape[0], table.shape[1]);
    let mut out = idx.shape.clone();
    out.push(d);
    let mut data = Vec::with_capacity(idx.numel() * d);
    for &i in &idx.data {
        match index_of(i, v) {
            Some(row) => data.extend_from_slice(&table.data[row * d..(row + 1) * d]),
            None => data.extend(std::iter::repeat_n(f64::NAN, d)),
        }
    }
    CpuTensor::new(&out, data)
}

/// base (…, D) + Σ_g tables[g, idx[…, g], :], tables (G, V, D), idx (…, G); NaN where an
/// index is out of range.
pub fn embedding_sum(tables: &CpuTensor, idx: &CpuTensor, base: &CpuTensor) -> CpuTensor {
    let (g, v, d) = (tables.shape[0], tables.shape[1], tables.shape[2]);
    let mut out = base.clone();
    for r in 0..idx.numel() / g {
        for gi in 0..g {
            let row = index_of(idx.data[r * g + gi], v);
            for c in 0..d {
                out.data[r * d + c] += match row {
                    Some(row) => tables.data[(gi * v + row) * d + c],
                    None => f64::NAN,
                };
            }
        }
    }
    out
}

pub fn embedding_backward(table_shape: &[usize], idx: &CpuTensor, g: &CpuTensor) -> CpuTensor {
    let (v, d) = (table_shape[0], table_shape[1]);
    let mut dt = CpuTensor::zeros(table_shape);
    for (n, &i) in idx.data.iter().enumerate() {
        if let Some(row) = index_of(i, v) {
            for c in 0..d {
                dt.data[row * d + c] += g.data[n * d + c];
            }
        }
    }
    dt
}

pub fn one_hot(idx: &CpuTensor, classes: usize) -> CpuTensor {
    let mut out = idx.shape.clone();
    out.push(classes);
    let mut y = CpuTensor::zeros(&out);
    for (n, &i) in idx.data.iter().enumerate() {
        if let Some(k) = index_of(i, classes) {
            y.data[n * classes + k] = 1.0;
        }
    }
    y
}

pub fn argmax(x: &CpuTensor) -> CpuTensor {
    let (r, c) = rows(x);
    let data = (0..r)
        .map(|i| {
            let row = &x.data[i * c..(i + 1) * c];
            let mut best = 0;
            for j in 1..c {
                if row[j] > row[best] {
                    best = j;
                }
            }
            best as f64
        })
        .collect();
    CpuTensor::new(&x.shape[..x.shape.len() - 1], data)
}

pub fn permute(x: &CpuTensor, perm: &[usize]) -> CpuTensor {
    let out: Vec<usize> = perm.iter().map(|&p| x.shape[p]).collect();
    let mut y = CpuTensor::zeros(&out);
    for i in 0..x.numel() {
        let idx = unravel(i, &x.shape);
        let oidx: Vec<usize> = perm.iter().map(|&p| idx[p]).collect();
        y.data[ravel(&oidx, &out)] = x.data[i];
    }
    y
}

pub fn slice(x: &CpuTensor, axis: usize, start: usize, len: usize) -> CpuTensor {
    let mut out = x.shape.clone();
    out[axis] = len;
    let mut y = CpuTensor::zeros(&out);
    for o in 0..y.numel() {
        let mut idx = unravel(o, &out);
        idx[axis] += start;
        y.data[o] = x.data[ravel(&idx, &x.shape)];
    }
    y
}

pub fn slice_backward(x_shape: &[usize], axis: usize, start: usize, g: &CpuTensor) -> CpuTensor {
    let mut dx = CpuTensor::zeros(x_shape);
    for o in 0..g.numel() {
        let mut idx = unravel(o, &g.shape);
        idx[axis] += start;
        dx.data[ravel(&idx, x_shape)] += g.data[o];
    }
    dx
}

pub fn concat(xs: &[&CpuTensor], axis: usize) -> CpuTensor {
    let mut out = xs[0].shape.clone();
    out[axis] = xs.iter().map(|t| t.shape[axis]).sum();
    let mut y = CpuTensor::zeros(&out);
    let mut start = 0;
    for t in xs {
        for i in 0..t.numel() {
            let mut idx = unravel(i, &t.shape);
            idx[axis] += start;
            y.data[ravel(&idx, &out)] = t.data[i];
        }
        start += t.shape[axis];
    }
    y
}

pub fn uniform(shape: &[usize], seed: u64, stream: u64) -> CpuTensor {
    let k = rng::stream_key(seed, stream);
    let n: usize = shape.iter().product();
    CpuTensor::new(
        shape,
        (0..n).map(|i| rng::uniform(k, i as u64) as f64).collect(),
    )
}

pub fn gumbel(shape: &[usize], seed: u64, stream: u64) -> CpuTensor {
    let k = rng::stream_key(seed, stream);
    let n: usize = shape.iter().product();
    CpuTensor::new(
        shape,
        (0..n).map(|i| rng::gumbel(k, i as u64) as f64).collect(),
    )
}

/// Dropout mask from the same stream as the GPU: dropped where u < prob.
pub fn dropout(x: &CpuTensor, prob: f64, seed: u64, stream: u64) -> CpuTensor {
    let u = uniform(&x.shape, seed, stream);
    CpuTensor::new(
        &x.shape,
        x.data
            .iter()
            .zip(&u.data)
            .map(|(&v, &r)| if r >= prob { v / (1.0 - prob) } else { 0.0 })
            .collect(),
    )
}

/// Adam state of one flat parameter vector.
#[derive(Debug, Clone)]
pub struct CpuAdam {
    pub m: Vec<f64>,
    pub v: Vec<f64>,
    pub t: i32,
}

impl CpuAdam {
    pub fn new(n: usize) -> CpuAdam {
        CpuAdam {
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
        }
    }

    /// One torch-style Adam step after clipping `grads` (all of a group) to `clip` global norm.
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        &mut self,
        params: &mut [f64],
        grads: &[f64],
        lr: f64,
        beta1: f64,
        beta2: f64,
        eps: f64,
        clip: Option<f64>,
    ) -> f64 {
        let norm = grads.iter().map(|g| g * g).sum::<f64>().sqrt();
        let scale = match clip {
            Some(c) if c > 0.0 => (c / (norm + 1e-6)).min(1.0),
            _ => 1.0,
        };
        self.t += 1;
        let bc1 = 1.0 - beta1.powi(self.t);
        let bc2 = 1.0 - beta2.powi(self.t);
        for i in 0..params.len() {
            let g = grads[i] * scale;
            self.m[i] = beta1 * self.m[i] + (1.0 - beta1) * g;
            self.v[i] = beta2 * self.v[i] + (1.0 - beta2) * g * g;
            params[i] -= lr * (self.m[i] / bc1) / ((self.v[i] / bc2).sqrt() + eps);
        }
        norm
    }
}

/// symlog(x) = sign(x)·ln(1 + |x|).
pub fn symlog(x: f64) -> f64 {
    // f64::signum(0.0) is 1, numpy's sign(0) is 0; ln(1) is 0 either way.
    if x == 0.0 {
        0.0
    } else {
        x.signum() * (1.0 + x.abs()).ln()
    }
}

/// The twohot encoding of symlog(x) over linspace(−20, 20, 255) (spec emerald.md §6.1).
pub fn twohot(x: f64) -> Vec<f64> {
    let n = 255;
    let bins: Vec<f64> = (0..n)
        .map(|i| {
            if i == n - 1 {
                20.0
            } else {
                -20.0 + i as f64 * (40.0 / 254.0)
            }
        })
        .collect();
    let y = symlog(x);
    let below = (bins.iter().filter(|&&b| b <= y).count() as i64 - 1).clamp(0, 254) as usize;
    let above = (n as i64 - bins.iter().filter(|&&b| b > y).count() as i64).clamp(0, 254) as usize;
    let mut t = vec![0.0; n];
    if below == above {
        t[below] = 1.0;
    } else {
        let (db, da) = ((bins[below] - y).abs(), (bins[above] - y).abs());
        t[below] = da / (db + da);
        t[above] = 1.0 - t[below];
    }
    t
}

/// Per-row −Σ twohot(target)·log_softmax(logits); logits (…, 255), target (…).
pub fn symlog_twohot_loss(logits: &CpuTensor, target: &CpuTensor) -> CpuTensor {
    let lp = softmax(logits, true);
    let data = target
        .data
        .iter()
        .enumerate()
        .map(|(r, &x)| {
            let t = twohot(x);
            -(0..255).map(|k| t[k] * lp.data[r * 255 + k]).sum::<f64>()
        })
        .collect();
    CpuTensor::new(&target.shape, data)
}

/// d loss / d logits for upstream gradient g (…): g·(softmax − twohot).
pub fn symlog_twohot_backward(logits: &CpuTensor, target: &CpuTensor, g: &CpuTensor) -> CpuTensor {
    let p = softmax(logits, false);
    let mut d = p.clone();
    for (r, &x) in target.data.iter().enumerate() {
        let t = twohot(x);
        for k in 0..255 {
            d.data[r * 255 + k] = g.data[r] * (p.data[r * 255 + k] - t[k]);
        }
    }
    d
}

/// scale · Σ (a − b)² over every element (the reconstruction loss).
pub fn squared_error(a: &CpuTensor, b: &CpuTensor, scale: f64) -> f64 {
    let mut sum = 0.0;
    for i in 0..a.data.len() {
        let d = a.data[i] - b.data[i];
        sum += d * d;
    }
    scale * sum
}

/// d squared_error / d a for upstream gradient g: 2·scale·g·(a − b) (d/db is its negative).
pub fn squared_error_backward(a: &CpuTensor, b: &CpuTensor, scale: f64, g: f64) -> CpuTensor {
    let mut d = a.clone();
    for i in 0..a.data.len() {
        d.data[i] = 2.0 * scale * g * (a.data[i] - b.data[i]);
    }
    d
}

/// Unimixed probabilities of one row: (1 − mix)·softmax + mix/K.
fn unimix_row(l: &[f64], mix: f64) -> Vec<f64> {
    let m = l.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let s: f64 = l.iter().map(|v| (v - m).exp()).sum();
    l.iter()
        .map(|v| (1.0 - mix) * (v - m).exp() / s + mix / l.len() as f64)
        .collect()
}

/// Per-token mask · KL(unimix(la) ‖ unimix(lb)); la, lb (…, K), mask (…).
pub fn categorical_kl(
    la: &CpuTensor,
    lb: &CpuTensor,
    mask: Option<&CpuTensor>,
    mix: f64,
) -> CpuTensor {
    let k = *la.shape.last().expect("rank ≥ 1");
    let n = la.numel() / k;
    let data = (0..n)
        .map(|t| {
            let a = unimix_row(&la.data[t * k..(t + 1) * k], mix);
            let b = unimix_row(&lb.data[t * k..(t + 1) * k], mix);
            let kl: f64 = (0..k).map(|j| a[j] * (a[j].ln() - b[j].ln())).sum();
            kl * mask.map_or(1.0, |m| m.data[t])
        })
        .collect();
    CpuTensor::new(&la.shape[..la.shape.len() - 1], data)
}

/// Gradient of Σ_t g_t · KL_t with respect to la (`to_a`) or lb, by the chain rule through
/// the unimix and softmax Jacobians written out in full.
pub fn categorical_kl_backward(
    la: &CpuTensor,
    lb: &CpuTensor,
    mask: Option<&CpuTensor>,
    mix: f64,
    g: &CpuTensor,
    to_a: bool,
) -> CpuTensor {
    let k = *la.shape.last().expect("rank ≥ 1");
    let n = la.numel() / k;
    let mut d = CpuTensor::zeros(&la.shape);
    for t in 0..n {
        let w = g.data[t] * mask.map_or(1.0, |m| m.data[t]);
        let (ra, rb) = (&la.data[t * k..(t + 1) * k], &lb.data[t * k..(t + 1) * k]);
        let a = unimix_row(ra, mix);
        let b = unimix_row(rb, mix);
        let side = if to_a { ra } else { rb };
        let m = side.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let z: f64 = side.iter().map(|v| (v - m).exp()).sum();
        let s: Vec<f64> = side.iter().map(|v| (v - m).exp() / z).collect();
        for j in 0..k {
            let mut acc = 0.0;
            for i in 0..k {
                // d p_i / d l_j of the unimixed softmax.
                let dp = (1.0 - mix) * s[i] * (if i == j { 1.0 } else { 0.0 } - s[j]);
                let dkl = if to_a {
                    a[i].ln() - b[i].ln() + 1.0
                } else {
                    -a[i] / b[i]
                };
                acc += dkl * dp;
            }
            d.data[t * k + j] = w * acc;
        }
    }
    d
}

/// One-hot inverse-CDF samples of the unimixed rows, with row r's uniform
/// `rng::uniform(rng::stream_key(seed, stream), r)` (f32 CDF, as the kernel sums it).
pub fn categorical_sample(l: &CpuTensor, mix: f64, seed: u64, stream: u64) -> CpuTensor {
    let k = *l.shape.last().expect("rank ≥ 1");
    let key = rng::stream_key(seed, stream);
    let mut out = CpuTensor::zeros(&l.shape);
    for r in 0..l.numel() / k {
        let p = unimix_row(&l.data[r * k..(r + 1) * k], mix);
        let u = rng::uniform(key, r as u64) as f64;
        let mut cdf = 0.0;
        let mut idx = 0;
        for pk in &p[..k - 1] {
            cdf += pk;
            idx += (u > cdf) as usize;
        }
        out.data[r * k + idx] = 1.0;
    }
    out
}

/// Entropy of each unimixed row.
pub fn categorical_entropy(l: &CpuTensor, mix: f64) -> CpuTensor {
    let k = *l.shape.last().expect("rank ≥ 1");
    let data = (0..l.numel() / k)
        .map(|r| {
            -unimix_row(&l.data[r * k..(r + 1) * k], mix)
                .iter()
                .map(|p| p * p.ln())
                .sum::<f64>()
        })
        .collect();
    CpuTensor::new(&l.shape[..l.shape.len() - 1], data)
}

/// Σ_k a_k ln p_k per row.
pub fn categorical_log_prob(l: &CpuTensor, a: &CpuTensor, mix: f64) -> CpuTensor {
    let k = *l.shape.last().expect("rank ≥ 1");
    let data = (0..l.numel() / k)
        .map(|r| {
            let p = unimix_row(&l.data[r * k..(r + 1) * k], mix);
            (0..k).map(|j| a.data[r * k + j] * p[j].ln()).sum::<f64>()
        })
        .collect();
    CpuTensor::new(&l.shape[..l.shape.len() - 1], data)
}

/// Gradient through the unimixed probabilities: for each row, Σ_i dL/dp_i · dp_i/dl_j with
/// `dl_dp(row, p)` giving dL/dp (the full Jacobian, written out).
pub fn through_unimix(
    l: &CpuTensor,
    mix: f64,
    dl_dp: impl Fn(usize, &[f64]) -> Vec<f64>,
) -> CpuTensor {
    let k = *l.shape.last().expect("rank ≥ 1");
    let mut d = CpuTensor::zeros(&l.shape);
    for r in 0..l.numel() / k {
        let row = &l.data[r * k..(r + 1) * k];
        let p = unimix_row(row, mix);
        let s = softmax(&CpuTensor::new(&[k], row.to_vec()), false).data;
        let gp = dl_dp(r, &p);
        for j in 0..k {
            d.data[r * k + j] = (0..k)
                .map(|i| gp[i] * (1.0 - mix) * s[i] * (if i == j { 1.0 } else { 0.0 } - s[j]))
                .sum();
        }
    }
    d
}

/// Convolution NHWC, weights (K, K, Cin, Cout), padding (top, bottom, left, right).
pub fn conv2d(
    x: &CpuTensor,
    w: &CpuTensor,
    bias: Option<&CpuTensor>,
    k: usize,
    s: usize,
    pad: [usize; 4],
) -> CpuTensor {
    let (b, h, wd, cin) = (x.shape[0], x.shape[1], x.shape[2], x.shape[3]);
    let cout = w.shape[3];
    let ho = (h + pad[0] + pad[1] - k) / s + 1;
    let wo = (wd + pad[2] + pad[3] - k) / s + 1;
    let mut y = CpuTensor::zeros(&[b, ho, wo, cout]);
    for bi in 0..b {
        for i in 0..ho {
            for j in 0..wo {
                for o in 0..cout {
                    let mut acc = bias.map_or(0.0, |bb| bb.data[o]);
                    for kh in 0..k {
                        for kw in 0..k {
                            let (yy, xx) = (
                                (i * s + kh) as i64 - pad[0] as i64,
                                (j * s + kw) as i64 - pad[2] as i64,
                            );
                            if yy < 0 || xx < 0 || yy >= h as i64 || xx >= wd as i64 {
                                continue;
                            }
                            for c in 0..cin {
                                acc += x.data[ravel(&[bi, yy as usize, xx as usize, c], &x.shape)]
                                    * w.data[ravel(&[kh, kw, c, o], &w.shape)];
                            }
                        }
                    }
                    y.data[ravel(&[bi, i, j, o], &y.shape)] = acc;
                }
            }
        }
    }
    y
}

/// (dx, dw, dbias) of `conv2d` for upstream g, by scattering each output's gradient.
pub fn conv2d_backward(
    x: &CpuTensor,
    w: &CpuTensor,
    g: &CpuTensor,
    k: usize,
    s: usize,
    pad: [usize; 4],
) -> (CpuTensor, CpuTensor, CpuTensor) {
    let (b, h, wd, cin) = (x.shape[0], x.shape[1], x.shape[2], x.shape[3]);
    let (ho, wo, cout) = (g.shape[1], g.shape[2], g.shape[3]);
    let mut dx = CpuTensor::zeros(&x.shape);
    let mut dw = CpuTensor::zeros(&w.shape);
    let mut db = CpuTensor::zeros(&[cout]);
    for bi in 0..b {
        for i in 0..ho {
            for j in 0..wo {
                for o in 0..cout {
                    let gv = g.data[ravel(&[bi, i, j, o], &g.shape)];
                    db.data[o] += gv;
                    for kh in 0..k {
                        for kw in 0..k {
                            let (yy, xx) = (
                                (i * s + kh) as i64 - pad[0] as i64,
                                (j * s + kw) as i64 - pad[2] as i64,
                            );
                            if yy < 0 || xx < 0 || yy >= h as i64 || xx >= wd as i64 {
                                continue;
                            }
                            for c in 0..cin {
                                let xi = ravel(&[bi, yy as usize, xx as usize, c], &x.shape);
                                let wi = ravel(&[kh, kw, c, o], &w.shape);
                                dx.data[xi] += gv * w.data[wi];
                                dw.data[wi] += gv * x.data[xi];
                            }
                        }
                    }
                }
            }
        }
    }
    (dx, dw, db)
}

/// Transposed convolution: every input pixel scatters x·W into the output at i·s − p + kh.
pub fn conv_transpose2d(
    x: &CpuTensor,
    w: &CpuTensor,
    bias: Option<&CpuTensor>,
    k: usize,
    s: usize,
    p: usize,
) -> CpuTensor {
    let (b, h, wd, cin) = (x.shape[0], x.shape[1], x.shape[2], x.shape[3]);
    let cout = w.shape[3];
    let (ho, wo) = ((h - 1) * s + k - 2 * p, (wd - 1) * s + k - 2 * p);
    let mut y = CpuTensor::zeros(&[b, ho, wo, cout]);
    for bi in 0..b {
        for i in 0..ho {
            for j in 0..wo {
                for o in 0..cout {
                    y.data[ravel(&[bi, i, j, o], &y.shape)] = bias.map_or(0.0, |bb| bb.data[o]);
                }
            }
        }
        for i in 0..h {
            for j in 0..wd {
                for kh in 0..k {
                    for kw in 0..k {
                        let (yy, xx) = (
                            (i * s + kh) as i64 - p as i64,
                            (j * s + kw) as i64 - p as i64,
                        );
                        if yy < 0 || xx < 0 || yy >= ho as i64 || xx >= wo as i64 {
                            continue;
                        }
                        for c in 0..cin {
                            let xv = x.data[ravel(&[bi, i, j, c], &x.shape)];
                            for o in 0..cout {
                                y.data[ravel(&[bi, yy as usize, xx as usize, o], &y.shape)] +=
                                    xv * w.data[ravel(&[kh, kw, c, o], &w.shape)];
                            }
                        }
                    }
                }
            }
        }
    }
    y
}

/// (dx, dw, dbias) of `conv_transpose2d`.
pub fn conv_transpose2d_backward(
    x: &CpuTensor,
    w: &CpuTensor,
    g: &CpuTensor,
    k: usize,
    s: usize,
    p: usize,
) -> (CpuTensor, CpuTensor, CpuTensor) {
    let (b, h, wd, cin) = (x.shape[0], x.shape[1], x.shape[2], x.shape[3]);
    let (ho, wo, cout) = (g.shape[1], g.shape[2], g.shape[3]);
    let mut dx = CpuTensor::zeros(&x.shape);
    let mut dw = CpuTensor::zeros(&w.shape);
    let mut db = CpuTensor::zeros(&[cout]);
    for v in g.data.chunks(cout) {
        for o in 0..cout {
            db.data[o] += v[o];
        }
    }
    for bi in 0..b {
        for i in 0..h {
            for j in 0..wd {
                for kh in 0..k {
                    for kw in 0..k {
                        let (yy, xx) = (
                            (i * s + kh) as i64 - p as i64,
                            (j * s + kw) as i64 - p as i64,
                        );
                        if yy < 0 || xx < 0 || yy >= ho as i64 || xx >= wo as i64 {
                            continue;
                        }
                        for c in 0..cin {
                            let xi = ravel(&[bi, i, j, c], &x.shape);
                            for o in 0..cout {
                                let gv =
                                    g.data[ravel(&[bi, yy as usize, xx as usize, o], &g.shape)];
                                let wi = ravel(&[kh, kw, c, o], &w.shape);
                                dx.data[xi] += gv * w.data[wi];
                                dw.data[wi] += gv * x.data[xi];
                            }
                        }
                    }
                }
            }
        }
    }
    (dx, dw, db)
}

/// Visibility of key j from query i of batch row `flags` (S flags), spec §4.3: window
/// [a − C, a] (a = S − T + i) and the latest flagged key f in it hiding keys < f (shifted:
/// keys ≤ f except the query itself).
pub fn attention_visible(
    flags: &[f64],
    t: usize,
    i: usize,
    j: usize,
    ctx: usize,
    shifted: bool,
) -> bool {
    let s = flags.len();
    let a = s - t + i;
    if j > a || j + ctx < a {
        return false;
    }
    let start = a.saturating_sub(ctx);
    match (start..=a).rev().find(|&f| flags[f] != 0.0) {
        None => true,
        Some(f) if shifted => j > f || j == a,
        Some(f) => j >= f,
    }
}

/// Dropout keep factor of attention element ((b·H + h)·T + i)·S + j.
fn attention_keep(key: [u32; 2], drop: f64, idx: usize) -> f64 {
    if drop <= 0.0 {
        return 1.0;
    }
    if rng::uniform(key, idx as u64) as f64 >= drop {
        1.0 / (1.0 - drop)
    } else {
        0.0
    }
}

/// Relative-position attention, spec §4.2: q (B, T, H·D), k, v (B, S, H·D), pos (S, H·D),
/// u, vb (H·D), flags (B, S). Returns (out, probabilities after dropout (B, H, T, S)).
#[allow(clippy::too_many_arguments)]
pub fn rel_pos_attention(
    q: &CpuTensor,
    k: &CpuTensor,
    v: &CpuTensor,
    pos: &CpuTensor,
    u: &CpuTensor,
    vb: &CpuTensor,
    flags: &CpuTensor,
    heads: usize,
    ctx: usize,
    shifted: bool,
    drop: f64,
    key: [u32; 2],
) -> (CpuTensor, CpuTensor) {
    let (b, t, hd) = (q.shape[0], q.shape[1], q.shape[2]);
    let s = k.shape[1];
    let d = hd / heads;
    let scale = 1.0 / (d as f64).sqrt();
    let mut out = CpuTensor::zeros(&q.shape);
    let mut probs = CpuTensor::zeros(&[b, heads, t, s]);
    for bi in 0..b {
        let fl = &flags.data[bi * s..(bi + 1) * s];
        for h in 0..heads {
            for i in 0..t {
                let a = s - t + i;
                let mut sc = vec![f64::NEG_INFINITY; s];
                for (j, scj) in sc.iter_mut().enumerate() {
                    if !attention_visible(fl, t, i, j, ctx, shifted) {
                        continue;
                    }
                    let mut acc = 0.0;
                    for e in 0..d {
                        let c = h * d + e;
                        let qe = q.data[(bi * t + i) * hd + c];
                        acc += (qe + u.data[c]) * k.data[(bi * s + j) * hd + c]
                            + (qe + vb.data[c]) * pos.data[(a - j) * hd + c];
                    }
                    *scj = acc * scale;
                }
                let m = sc.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                let z: f64 = sc.iter().map(|x| (x - m).exp()).sum();
                for j in 0..s {
                    let p = (sc[j] - m).exp() / z
                        * attention_keep(key, drop, ((bi * heads + h) * t + i) * s + j);
                    probs.data[((bi * heads + h) * t + i) * s + j] = p;
                    for e in 0..d {
                        out.data[(bi * t + i) * hd + h * d + e] +=
                            p * v.data[(bi * s + j) * hd + h * d + e];
                    }
                }
            }
        }
    }
    (out, probs)
}

/// Gradients (dq, dk, dv, dpos, du, dvb) of Σ g·out for `rel_pos_attention`.
#[allow(clippy::too_many_arguments)]
pub fn rel_pos_attention_backward(
    q: &CpuTensor,
    k: &CpuTensor,
    v: &CpuTensor,
    pos: &CpuTensor,
    u: &CpuTensor,
    vb: &CpuTensor,
    flags: &CpuTensor,
    heads: usize,
    ctx: usize,
    shifted: bool,
    drop: f64,
    key: [u32; 2],
    g: &CpuTensor,
) -> [CpuTensor; 6] {
    let (b, t, hd) = (q.shape[0], q.shape[1], q.shape[2]);
    let s = k.shape[1];
    let d = hd / heads;
    let scale = 1.0 / (d as f64).sqrt();
    let (_, probs) = rel_pos_attention(q, k, v, pos, u, vb, flags, heads, ctx, shifted, 0.0, key);
    let mut dq = CpuTensor::zeros(&q.shape);
    let mut dk = CpuTensor::zeros(&k.shape);
    let mut dv = CpuTensor::zeros(&v.shape);
    let mut dpos = CpuTensor::zeros(&pos.shape);
    let mut du = CpuTensor::zeros(&u.shape);
    let mut dvb = CpuTensor::zeros(&vb.shape);
    for bi in 0..b {
        for h in 0..heads {
            for i in 0..t {
                let a = s - t + i;
                let row = ((bi * heads + h) * t + i) * s;
                let gi = |e: usize| g.data[(bi * t + i) * hd + h * d + e];
                // dA (before dropout) and the softmax backward.
                let mut da = vec![0.0; s];
                for (j, daj) in da.iter_mut().enumerate() {
                    let keep = attention_keep(key, drop, row + j);
                    let dot: f64 = (0..d)
                        .map(|e| gi(e) * v.data[(bi * s + j) * hd + h * d + e])
                        .sum();
                    *daj = dot * keep;
                    let p_after = probs.data[row + j] * keep;
                    for e in 0..d {
                        dv.data[(bi * s + j) * hd + h * d + e] += p_after * gi(e);
                    }
                }
                let mean: f64 = (0..s).map(|j| probs.data[row + j] * da[j]).sum();
                for j in 0..s {
                    let p = probs.data[row + j];
                    if p == 0.0 {
                        continue;
                    }
                    let dsr = p * (da[j] - mean) * scale;
                    for e in 0..d {
                        let c = h * d + e;
                        let qe = q.data[(bi * t + i) * hd + c];
                        let kj = k.data[(bi * s + j) * hd + c];
                        let pj = pos.data[(a - j) * hd + c];
                        dq.data[(bi * t + i) * hd + c] += dsr * (kj + pj);
                        du.data[c] += dsr * kj;
                        dvb.data[c] += dsr * pj;
                        dk.data[(bi * s + j) * hd + c] += dsr * (qe + u.data[c]);
                        dpos.data[(a - j) * hd + c] += dsr * (qe + vb.data[c]);
                    }
                }
            }
        }
    }
    [dq, dk, dv, dpos, du, dvb]
}

/// Mask of the n_i lowest confidences of each row of conf (N, L), ties to the lower index.
pub fn maskgit_select(conf: &CpuTensor, counts: &[usize]) -> CpuTensor {
    let (n, l) = (conf.shape[0], conf.shape[1]);
    let mut mask = CpuTensor::zeros(&[n, l]);
    for r in 0..n {
        let row = &conf.data[r * l..(r + 1) * l];
        let mut order: Vec<usize> = (0..l).collect();
        order.sort_by(|&a, &b| row[a].total_cmp(&row[b]).then(a.cmp(&b)));
        for &t in &order[..counts[r].min(l)] {
            mask.data[r * l + t] = 1.0;
        }
    }
    mask
}

/// ln(Σ softmax(logits)·stoch) + Gumbel per token, 3e38 where `prev` is 0.
pub fn maskgit_confidence(
    logits: &CpuTensor,
    stoch: &CpuTensor,
    prev: Option<&CpuTensor>,
    seed: u64,
    stream: u64,
) -> CpuTensor {
    let k = logits.shape[2];
    let tokens = logits.numel() / k;
    let key = rng::stream_key(seed, stream);
    let data = (0..tokens)
        .map(|t| {
            if prev.is_some_and(|p| p.data[t] == 0.0) {
                return 3.0e38;
            }
            let p = softmax(
                &CpuTensor::new(&[k], logits.data[t * k..(t + 1) * k].to_vec()),
                false,
            )
            .data;
            let sel: f64 = (0..k).map(|j| p[j] * stoch.data[t * k + j]).sum();
            sel.ln() - (-(rng::uniform_open(key, t as u64) as f64).ln()).ln()
        })
        .collect();
    CpuTensor::new(&logits.shape[..2], data)
}

/// Bidirectional multi-head attention without dropout: q (B, T, H·D), k, v (B, S, H·D).
pub fn multi_head_attention(
    q: &CpuTensor,
    k: &CpuTensor,
    v: &CpuTensor,
    heads: usize,
) -> CpuTensor {
    let (b, t, hd) = (q.shape[0], q.shape[1], q.shape[2]);
    let s = k.shape[1];
    let d = hd / heads;
    let mut out = CpuTensor::zeros(&q.shape);
    for bi in 0..b {
        for h in 0..heads {
            for i in 0..t {
                let sc: Vec<f64> = (0..s)
                    .map(|j| {
                        (0..d)
                            .map(|e| {
                                q.data[(bi * t + i) * hd + h * d + e]
                                    * k.data[(bi * s + j) * hd + h * d + e]
                            })
                            .sum::<f64>()
                            / (d as f64).sqrt()
                    })
                    .collect();
                let p = softmax(&CpuTensor::new(&[s], sc), false).data;
                for e in 0..d {
                    out.data[(bi * t + i) * hd + h * d + e] = (0..s)
                        .map(|j| p[j] * v.data[(bi * s + j) * hd + h * d + e])
                        .sum();
                }
            }
        }
    }
    out
}

/// λ-returns and weights of spec §7.3, written from the formulas: rew, con_logits, val
/// (N, H + 1), cont0 (N) → (R, w) each (N, H).
pub fn lambda_returns(
    rew: &CpuTensor,
    con_logits: &CpuTensor,
    cont0: &CpuTensor,
    val: &CpuTensor,
    gamma: f64,
    lambda: f64,
) -> (CpuTensor, CpuTensor) {
    let (n, h1) = (rew.shape[0], rew.shape[1]);
    let h = h1 - 1;
    let mut ret = CpuTensor::zeros(&[n, h]);
    let mut w = CpuTensor::zeros(&[n, h]);
    for i in 0..n {
        let c = |k: usize| {
            if k == 0 {
                cont0.data[i]
            } else if con_logits.data[i * h1 + k] > 0.0 {
                1.0
            } else {
                0.0
            }
        };
        for k in 0..h {
            // Π_{j ≤ k} γ c_j / γ
            w.data[i * h + k] = (0..=k).map(|j| gamma * c(j)).product::<f64>() / gamma;
        }
        let mut next = val.data[i * h1 + h]; // R_H = v_H
        for k in (0..h).rev() {
            let r = rew.data[i * h1 + k + 1];
            let v = val.data[i * h1 + k + 1];
            next = r + gamma * c(k + 1) * ((1.0 - lambda) * v + lambda * next);
            ret.data[i * h + k] = next;
        }
    }
    (ret, w)
}

/// torch.quantile(x, q) (linear interpolation) over all elements.
pub fn quantile(x: &CpuTensor, q: f64) -> f64 {
    let mut v = x.data.clone();
    v.sort_by(|a, b| a.total_cmp(b));
    let pos = q * (v.len() - 1) as f64;
    let i = pos.floor() as usize;
    let j = (i + 1).min(v.len() - 1);
    v[i] + (pos - i as f64) * (v[j] - v[i])
}

/// One return-normalisation update: state [P_lo, P_hi, S, lo, hi] → the next state.
pub fn return_norm(
    returns: &CpuTensor,
    state: [f64; 5],
    q: (f64, f64),
    rate: f64,
    limit: f64,
) -> [f64; 5] {
    let (lo, hi) = (quantile(returns, q.0), quantile(returns, q.1));
    let p_lo = (1.0 - rate) * state[0] + rate * lo;
    let p_hi = (1.0 - rate) * state[1] + rate * hi;
    [p_lo, p_hi, limit.max(p_hi - p_lo), lo, hi]
}

/// A linear layer's (weight (in, out), bias (out)), or a layer norm's (γ, β).
pub type CpuPair = (CpuTensor, CpuTensor);

/// One post-norm bidirectional block's parameters, in `ops::PassBlock`'s order.
pub struct CpuPassBlock {
    pub q: CpuPair,
    pub k: CpuPair,
    pub v: CpuPair,
    pub o: CpuPair,
    pub norm1: CpuPair,
    pub ffn1: CpuPair,
    pub ffn2: CpuPair,
    pub norm2: CpuPair,
}

/// `ops::maskgit_predict`'s reference, from the references of its parts: x =
/// embedding_sum(tables, tokens, base) (N, P, W); per block x ← LN(x + MHA(x)·Wo + bo),
/// x ← LN(x + ReLU(x·W1 + b1)·W2 + b2); logits (N, P, O) = x·Wout + bout.
pub fn maskgit_predict(
    tables: &CpuTensor,
    tokens: &CpuTensor,
    base: &CpuTensor,
    blocks: &[CpuPassBlock],
    out: &CpuPair,
    heads: usize,
    eps: f64,
) -> CpuTensor {
    let (n, p) = (base.shape[0], base.shape[1]);
    let linear = |x: &CpuTensor, (w, b): &CpuPair| {
        let y = matmul(x, w, false, false);
        binary(&y, b, BinaryOp::Add)
    };
    let mut x = embedding_sum(tables, tokens, base);
    for b in blocks {
        let (q, k, v) = (linear(&x, &b.q), linear(&x, &b.k), linear(&x, &b.v));
        let a = linear(&multi_head_attention(&q, &k, &v, heads), &b.o);
        x = layer_norm(&binary(&x, &a, BinaryOp::Add), &b.norm1.0, &b.norm1.1, eps);
        let h = unary(&linear(&x, &b.ffn1), UnaryOp::Relu);
        let f = linear(&h, &b.ffn2);
        x = layer_norm(&binary(&x, &f, BinaryOp::Add), &b.norm2.0, &b.norm2.1, eps);
    }
    let y = linear(&x, out);
    CpuTensor::new(&[n, p, out.0.shape[1]], y.data)
}

/// One input part of `ops::fused_mlp`, for its reference.
pub enum CpuMlpPart {
    /// z (N, …) of P·C values a row, and its projection: the 1×1 convolution (weight
    /// (C, Q) or (1, 1, C, Q), bias), the norm (γ, β, eps; SiLU after) and the linear
    /// layer (P·Q, E) with its bias.
    Latent(Box<CpuLatent>),
    /// A row (N, E) as it is.
    Row(CpuTensor),
}

/// A latent part of `CpuMlpPart`.
pub struct CpuLatent {
    pub z: CpuTensor,
    pub conv: CpuPair,
    pub norm: CpuPair,
    pub eps: f64,
    pub linear: CpuPair,
}

/// One layer of `ops::fused_mlp`: x·W (+ b), then LN (γ, β, eps) and SiLU where given.
pub struct CpuMlpLayer {
    pub weight: CpuTensor,
    pub bias: Option<CpuTensor>,
    pub norm: Option<(CpuPair, f64)>,
    pub silu: bool,
}

/// `ops::fused_mlp`'s reference, in plain loops over f64: per row, each part (a latent part
/// projected position by position, SiLU(LN(z_p·Wc + bc)), flattened and taken through its
/// linear layer), concatenated, then the layers in order → (N, O).
pub fn fused_mlp(parts: &[CpuMlpPart], layers: &[CpuMlpLayer]) -> CpuTensor {
    // y = x·W + b over one row: W (K, N) row-major.
    fn dense(x: &[f64], w: &CpuTensor, b: Option<&CpuTensor>) -> Vec<f64> {
        let n = w.shape[w.shape.len() - 1];
        (0..n)
            .map(|j| {
                let s: f64 = x
                    .iter()
                    .enumerate()
                    .map(|(k, v)| v * w.data[k * n + j])
                    .sum();
                s + b.map_or(0.0, |b| b.data[j])
            })
            .collect()
    }
    fn norm(x: &mut [f64], (g, b): &CpuPair, eps: f64, silu: bool) {
        let c = x.len() as f64;
        let mean = x.iter().sum::<f64>() / c;
        let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / c;
        for (j, v) in x.iter_mut().enumerate() {
            let y = (*v - mean) / (var + eps).sqrt() * g.data[j] + b.data[j];
            *v = if silu { y * sigmoid(y) } else { y };
        }
    }
    let n = match &parts[0] {
        CpuMlpPart::Latent(l) => l.z.shape[0],
        CpuMlpPart::Row(z) => z.shape[0],
    };
    let mut out = Vec::new();
    let mut width = 0;
    for r in 0..n {
        let mut x: Vec<f64> = Vec::new();
        for part in parts {
            match part {
                CpuMlpPart::Row(t) => {
                    let e = t.data.len() / n;
                    x.extend_from_slice(&t.data[r * e..(r + 1) * e]);
                }
                CpuMlpPart::Latent(l) => {
                    let CpuLatent {
                        z,
                        conv,
                        norm: nm,
                        eps,
                        linear,
                    } = &**l;
                    let c = conv.0.shape[conv.0.shape.len() - 2];
                    let per_row = z.data.len() / n;
                    let mut flat = Vec::new();
                    for pos in 0..per_row / c {
                        let zp = &z.data[r * per_row + pos * c..r * per_row + (pos + 1) * c];
                        let mut u = dense(zp, &conv.0, Some(&conv.1));
                        norm(&mut u, nm, *eps, true);
                        flat.extend(u);
                    }
                    x.extend(dense(&flat, &linear.0, Some(&linear.1)));
                }
            }
        }
        for l in layers {
            x = dense(&x, &l.weight, l.bias.as_ref());
            if let Some((gb, eps)) = &l.norm {
                norm(&mut x, gb, *eps, l.silu);
            }
        }
        width = x.len();
        out.extend(x);
    }
    CpuTensor::new(&[n, width], out)
}
