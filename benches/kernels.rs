//! Kernel benchmarks: matmul GFLOP/s at square and model shapes, and the cost of a chain of
//! 1000 small dependent elementwise ops recorded in one phase (µs per op).
//!
//! `cargo bench --bench kernels` — criterion's `thrpt` line reads as GFLOP/s for matmul
//! (elements = floating-point operations) and as ops/s for the chain. Each iteration records
//! the work and waits for the device, so submit and wait are included once per iteration.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use emerald_wgpu::Gpu;
use emerald_wgpu::engine::ops;
use std::time::Duration;

fn gpu() -> Gpu {
    match Gpu::from_arg(None) {
        Ok(g) => {
            eprintln!(
                "adapter: {} ({:?})",
                g.adapter_info().name,
                g.adapter_info().backend
            );
            g
        }
        Err(e) => {
            eprintln!("no GPU adapter: {e}");
            std::process::exit(1);
        }
    }
}

fn data(n: usize) -> Vec<f32> {
    (0..n)
        .map(|i| ((i * 7919) % 1000) as f32 / 1000.0 - 0.5)
        .collect()
}

fn matmul(c: &mut Criterion) {
    let g = gpu();
    let mut group = c.benchmark_group("matmul");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(6));
    // (label, m, k, n, b transposed)
    let cases = [
        ("512x512x512", 512, 512, 512, false),
        ("1024x1024x1024", 1024, 1024, 1024, false),
        ("1024x512 * (512x512)^T", 1024, 512, 512, true),
        ("16384x1024 * 1024x128", 16384, 1024, 128, false),
    ];
    for (label, m, k, n, tb) in cases {
        let a = g.upload("a", &[m, k], &data(m * k)).expect("a");
        let b = if tb {
            g.upload("b", &[n, k], &data(n * k)).expect("b")
        } else {
            g.upload("b", &[k, n], &data(k * n)).expect("b")
        };
        g.finish().expect("upload");
        group.throughput(Throughput::Elements((2 * m * k * n) as u64));
        group.bench_function(label, |bch| {
            bch.iter(|| {
                let c = ops::matmul(&a, &b, false, tb).expect("matmul");
                g.finish().expect("finish");
                c
            })
        });
    }
    group.finish();
}

fn op_chain(c: &mut Criterion) {
    let g = gpu();
    let mut group = c.benchmark_group("dispatch");
    group
        .sample_size(20)
        .measurement_time(Duration::from_secs(5));
    let x = g.upload("x", &[256], &data(256)).expect("x");
    group.throughput(Throughput::Elements(1000));
    group.bench_function("chain of 1000 dependent elementwise ops", |bch| {
        bch.iter(|| {
            let mut h = x.clone();
            for i in 0..1000 {
                h = if i % 2 == 0 {
                    h.tanh()
                } else {
                    h.affine(1.5, 0.1)
                }
                .expect("op");
            }
            g.finish().expect("finish");
            h
        })
    });
    group.finish();
}

fn conv(c: &mut Criterion) {
    let g = gpu();
    let mut group = c.benchmark_group("conv");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(5));
    // (label, frames, H, Cin, Cout, k, transposed). The encoder/decoder of spec §3 at 64
    // frames: 1024 frames of the first encoder layer's output are 128 MiB, one binding's limit
    // on lavapipe.
    let cases = [
        (
            "encoder 64x64x3 -> 32x32x32 (k4 s2), 64 frames",
            64,
            64,
            3,
            32,
            4,
            false,
        ),
        (
            "encoder 8x8x128 -> 4x4x256 (k4 s2), 64 frames",
            64,
            8,
            128,
            256,
            4,
            false,
        ),
        (
            "resnet 16x16x64 (k3 s1), 64 frames",
            64,
            16,
            64,
            64,
            3,
            false,
        ),
        (
            "decoder 4x4x256 -> 8x8x128 (convT k4 s2), 64 frames",
            64,
            4,
            256,
            128,
            4,
            true,
        ),
        (
            "decoder 32x32x32 -> 64x64x3 (convT k4 s2), 64 frames",
            64,
            32,
            32,
            3,
            4,
            true,
        ),
    ];
    for (label, b, h, cin, cout, k, transposed) in cases {
        let x = g
            .upload("x", &[b, h, h, cin], &data(b * h * h * cin))
            .expect("x");
        let w = g
            .upload("w", &[k, k, cin, cout], &data(k * k * cin * cout))
            .expect("w");
        g.finish().expect("upload");
        let (stride, pad) = if k == 3 { (1, 1) } else { (2, 1) };
        let ho = if transposed {
            (h - 1) * stride + k - 2 * pad
        } else {
            (h + 2 * pad - k) / stride + 1
        };
        // Multiply-adds: every output of the transposed conv gathers K²/s² inputs on average.
        let macs = if transposed {
            b * h * h * cin * cout * k * k
        } else {
            b * ho * ho * cout * k * k * cin
        };
        group.throughput(Throughput::Elements(2 * macs as u64));
        group.bench_function(label, |bch| {
            bch.iter(|| {
                let y = if transposed {
                    ops::conv_transpose2d(&x, &w, None, k, stride, pad)
                } else {
                    ops::conv2d(&x, &w, None, ops::ConvSpec::new(k, stride, pad))
                }
                .expect("conv");
                g.finish().expect("finish");
                y
            })
        });
    }
    group.finish();
}

fn imagination_kernels(c: &mut Criterion) {
    let g = gpu();
    let mut group = c.benchmark_group("imagination");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(4));
    for n in [256usize, 1024] {
        // One query step over caches of 64 keys + the new one: 8 heads of 64. 1024 caches of
        // 65 × 512 f32 are 136 MB, over one 128 MiB binding on lavapipe: they run as two
        // halves of 512 (as imagination must split them).
        let (s, hd) = (65, 512);
        let parts = if n * s * hd * 4 > g.max_tensor_bytes().0 as usize {
            2
        } else {
            1
        };
        let m = n / parts;
        let q = g.upload("q", &[m, 1, hd], &data(m * hd)).expect("q");
        let ks: Vec<_> = (0..parts)
            .map(|_| g.upload("k", &[m, s, hd], &data(m * s * hd)).expect("k"))
            .collect();
        let pos = g.upload("pos", &[s, hd], &data(s * hd)).expect("pos");
        let u = g.upload("u", &[hd], &data(hd)).expect("u");
        let flags = g.zeros(&[m, s]).expect("flags");
        let cfg = ops::RelAttention {
            heads: 8,
            context: 64,
            shifted: true,
            dropout: 0.0,
            seed: 0,
            stream: 0,
        };
        g.finish().expect("upload");
        group.throughput(Throughput::Elements(n as u64));
        group.bench_function(format!("attention step, {n} caches"), |bch| {
            bch.iter(|| {
                let ys: Vec<_> = ks
                    .iter()
                    .map(|k| {
                        ops::rel_pos_attention(&q, k, k, &pos, &u, &u, &flags, &cfg).expect("attn")
                    })
                    .collect();
                g.finish().expect("finish");
                ys
            })
        });
        // One MaskGIT refinement: confidences of 512 tokens × 32 classes, then the n lowest.
        let logits = g
            .upload("logits", &[n, 512, 32], &data(n * 512 * 32))
            .expect("logits");
        let stoch = ops::one_hot(&g.zeros(&[n, 512]).expect("z"), 32).expect("stoch");
        let prev = g.full(&[n, 512], 1.0).expect("prev");
        g.finish().expect("upload");
        group.bench_function(format!("maskgit refinement, {n} samples"), |bch| {
            bch.iter(|| {
                let conf =
                    ops::maskgit_confidence(&logits, &stoch, Some(&prev), 1, 2).expect("conf");
                let m = ops::maskgit_select(&conf, ops::Count::Fixed(443)).expect("select");
                g.finish().expect("finish");
                m
            })
        });
    }
    group.finish();
}

fn losses(c: &mut Criterion) {
    let g = gpu();
    let mut group = c.benchmark_group("losses");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(5));
    // KL over the latent logits of B·T = 1024 frames: 1024 × 16 positions × 32 groups × 32.
    let shape = [1024, 16, 32, 32];
    let n: usize = shape.iter().product();
    let a = g.upload("a", &shape, &data(n)).expect("a");
    let b = g.upload("b", &shape, &data(n)).expect("b");
    g.finish().expect("upload");
    group.throughput(Throughput::Bytes((2 * n * 4) as u64));
    group.bench_function("categorical_kl 1024x16x32x32 (bytes read)", |bch| {
        bch.iter(|| {
            let kl = ops::categorical_kl(&a, &b, None, 0.01, ops::KlGrad::B).expect("kl");
            g.finish().expect("finish");
            kl
        })
    });
    // Twohot over 1024 × 16 rows of 255 bins (reads logits and targets, writes loss and grad).
    let rows = 1024 * 16;
    let l = g.upload("l", &[rows, 255], &data(rows * 255)).expect("l");
    let t = g.upload("t", &[rows], &data(rows)).expect("t");
    g.finish().expect("upload");
    group.throughput(Throughput::Bytes((rows * 255 * 4 + rows * 4) as u64));
    group.bench_function("symlog_twohot 16384x255 (bytes read)", |bch| {
        bch.iter(|| {
            let loss = ops::symlog_twohot_loss(&l, &t).expect("twohot");
            g.finish().expect("finish");
            loss
        })
    });
    group.finish();
}

criterion_group!(benches, matmul, op_chain, conv, imagination_kernels, losses);
criterion_main!(benches);
