//! Kernel benchmarks: matmul GFLOP/s at square and model shapes, the cost of a chain of 1000
//! small dependent elementwise ops (µs per op), the model's convolutions, one imagination
//! attention step and MaskGIT refinement, and the fused losses.
//!
//! `cargo bench --bench kernels` — criterion's `thrpt` line reads as GFLOP/s for matmul and
//! conv (elements = floating-point operations) and as ops/s for the chain. The measured units
//! are `emerald_wgpu::bench`'s, the same `emerald-wgpu bench` runs: each iteration records
//! the work and waits for the device.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use emerald_wgpu::bench::{self, Per, Unit, data};
use emerald_wgpu::engine::ops;
use emerald_wgpu::model::WmConfig;
use emerald_wgpu::{Gpu, Result};
use std::time::Duration;

fn gpu() -> Gpu {
    match Gpu::from_arg(None) {
        Ok(g) => {
            eprintln!(
                "adapter: {} ({:?}); kernels {}",
                g.adapter_info().name,
                g.adapter_info().backend,
                g.kernel_choices().unwrap_or_default()
            );
            g
        }
        Err(e) => {
            eprintln!("no GPU adapter: {e}");
            std::process::exit(1);
        }
    }
}

/// Benchmarks one library unit under criterion, its work as the throughput.
fn bench_unit(
    group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    mut u: Unit,
) {
    group.throughput(Throughput::Elements(u.work as u64));
    let name = u.case.clone();
    group.bench_function(name, |b| b.iter(|| u.run().expect("bench unit")));
}

/// The model's matmul shapes (`bench::MATMUL_SHAPES`) with the device's variant under
/// criterion; then, per shape, one line with the same run's median of that variant, of `fast`
/// (the CPU adapters' kernel before issue 14) and of numpy, and the ratios.
fn matmul(c: &mut Criterion) {
    let g = gpu();
    let mut group = c.benchmark_group("matmul");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(4));
    let shapes = bench::MATMUL_SHAPES;
    for s in shapes {
        bench_unit(
            &mut group,
            bench::matmul_variant(&g, s, None).expect("matmul"),
        );
    }
    group.finish();
    let numpy = bench::blas::numpy_gflops(shapes);
    if let Err(why) = &numpy {
        eprintln!("matmul: no numpy baseline: {why}");
    }
    for (i, s) in shapes.iter().enumerate() {
        let class = ops::matmul_shape_class(s.batch, s.m, s.k, s.n);
        let chosen = g.variant("matmul", class).expect("variant");
        let fig = |v: &'static str| {
            let mut u = bench::matmul_variant(&g, s, Some(v)).expect("matmul");
            bench::measure(&g, &mut u, 1.0, 3, 20, |_| {})
                .expect("measure")
                .value
        };
        let now = fig(chosen);
        let old = fig("fast");
        let np = match &numpy {
            Ok(v) => format!(", numpy {:.2} (× {:.3})", v[i], now / v[i]),
            Err(_) => String::new(),
        };
        println!(
            "matmul {}: {chosen} {now:.2} GFLOP/s; fast {old:.2} (× {:.2}){np}",
            s.case(),
            now / old
        );
    }
}

fn op_chain(c: &mut Criterion) {
    let g = gpu();
    let mut group = c.benchmark_group("dispatch");
    group
        .sample_size(20)
        .measurement_time(Duration::from_secs(5));
    bench_unit(&mut group, bench::dispatch_chain(&g, 1000).expect("chain"));
    group.finish();
}

fn conv(c: &mut Criterion) {
    let g = gpu();
    let mut group = c.benchmark_group("conv");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(5));
    // (H, Cin, Cout, k, transposed) at 64 frames: the encoder's first and last layers, a
    // residual 3×3, the decoder's first and last (spec §3). 1024 frames of the first encoder
    // layer's output are 128 MiB, one binding's limit on lavapipe.
    for (h, cin, cout, k, t) in [
        (64, 3, 32, 4, false),
        (8, 128, 256, 4, false),
        (16, 64, 64, 3, false),
        (4, 256, 128, 4, true),
        (32, 32, 3, 4, true),
    ] {
        bench_unit(
            &mut group,
            bench::conv(&g, 64, h, cin, cout, k, t).expect("conv"),
        );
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
        // One query step over caches of 64 keys + the new one: 8 heads of 64 (split in
        // halves where one binding cannot hold 1024 caches).
        bench_unit(
            &mut group,
            bench::attention(&g, &WmConfig::paper(), n).expect("attention"),
        );
        // One MaskGIT refinement: confidences of 512 tokens × 32 classes, then the n lowest.
        let logits = g
            .upload("logits", &[n, 512, 32], &data(n * 512 * 32))
            .expect("logits");
        let stoch = ops::one_hot(&g.zeros(&[n, 512]).expect("z"), 32).expect("stoch");
        let prev = g.full(&[n, 512], 1.0).expect("prev");
        let g2 = g.clone();
        let refine = move || -> Result<()> {
            let conf = ops::maskgit_confidence(&logits, &stoch, Some(&prev), 1, 2)?;
            ops::maskgit_select(&conf, ops::Count::Fixed(443))?;
            g2.finish()
        };
        let u = Unit::new(
            "maskgit",
            format!("maskgit refinement, {n} samples"),
            n as f64,
            Per::Rate {
                scale: 1.0,
                unit: "samples/s",
            },
            refine,
        );
        bench_unit(&mut group, u);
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
