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

criterion_group!(benches, matmul, op_chain);
criterion_main!(benches);
