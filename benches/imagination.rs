//! Imagined frames per second at the paper configuration (spec §7.2): starts × H / seconds of
//! one rollout (`imagine`: actor sample, mixer, one transformer query over the 64-entry cache,
//! MaskGIT decoding with S passes) and of the rollout with the heads, λ-returns and the
//! return normalisation (`imagined_losses`, no backward). `cargo bench --bench imagination`.
//! The unit is `emerald_wgpu::bench::imagination`, the one `emerald-wgpu bench imagination`
//! runs (synthetic starts: the cost does not depend on the values).
//!
//! Cases: starts 64, 256, 1024 × S 0, 1, 3, 8 × with/without heads; on a CPU adapter only 64
//! and 256 starts by default (1024 takes minutes per sample there). Environment:
//! `EMERALD_BENCH_STARTS=64,256,1024` and `EMERALD_BENCH_STEPS=0,1,3,8` choose the cases,
//! `EMERALD_BENCH_HEADS=0|1` one variant only; `EMERALD_BENCH_PROFILE=1` prints, for each
//! case, the wall time per kernel of one profiled rollout instead of timing.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use emerald_wgpu::Gpu;
use emerald_wgpu::trainer::TrainConfig;
use std::time::Duration;

fn list(var: &str, default: &[usize]) -> Vec<usize> {
    match std::env::var(var) {
        Ok(v) => v.split(',').filter_map(|x| x.trim().parse().ok()).collect(),
        Err(_) => default.to_vec(),
    }
}

fn imagination(c: &mut Criterion) {
    let g = match Gpu::from_arg(None) {
        Ok(g) => g,
        Err(e) => {
            eprintln!("no GPU adapter: {e}");
            std::process::exit(1);
        }
    };
    let cpu = g.adapter_info().device_type == wgpu::DeviceType::Cpu;
    eprintln!(
        "adapter: {} ({:?}); kernels {}",
        g.adapter_info().name,
        g.adapter_info().device_type,
        g.kernel_choices().unwrap_or_default()
    );
    let starts = list(
        "EMERALD_BENCH_STARTS",
        if cpu { &[64, 256] } else { &[64, 256, 1024] },
    );
    let steps = list("EMERALD_BENCH_STEPS", &[0, 1, 3, 8]);
    let heads: Vec<bool> = match std::env::var("EMERALD_BENCH_HEADS").as_deref() {
        Ok("0") => vec![false],
        Ok("1") => vec![true],
        _ => vec![false, true],
    };
    let profile = std::env::var("EMERALD_BENCH_PROFILE").is_ok_and(|v| v == "1");
    let preset = TrainConfig::preset("paper").expect("paper preset");
    let mut group = c.benchmark_group("imagination");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_millis(1))
        .measurement_time(Duration::from_secs(1));
    for &n in &starts {
        for &s in &steps {
            for &with_heads in &heads {
                let mut u = emerald_wgpu::bench::imagination(&g, &preset, n, s, with_heads)
                    .expect("imagination unit");
                // Warm-up: pipelines and the buffer pool.
                u.run().expect("warm-up");
                if profile {
                    g.profile_start().expect("profile");
                    let t0 = std::time::Instant::now();
                    u.run().expect("profiled run");
                    let wall = t0.elapsed().as_secs_f64();
                    let prof = g.profile_take();
                    let total: f64 = prof.iter().map(|k| k.seconds).sum();
                    println!(
                        "profile {}: {wall:.2} s wall, {total:.2} s in dispatches",
                        u.case
                    );
                    for k in &prof {
                        println!(
                            "  {:<40} {:>7} dispatches {:>8.3} s {:>5.1} %",
                            k.kernel,
                            k.dispatches,
                            k.seconds,
                            100.0 * k.seconds / total
                        );
                    }
                    continue;
                }
                group.throughput(Throughput::Elements(u.work as u64));
                let name = u.case.clone();
                group.bench_function(&name, |b| b.iter(|| u.run().expect("imagine")));
                // One rollout each on the current kernels and on those before issue 14.
                let time = |u: &mut emerald_wgpu::bench::Unit| {
                    let t0 = std::time::Instant::now();
                    u.run().expect("imagine");
                    t0.elapsed().as_secs_f64()
                };
                let now = time(&mut u);
                let old =
                    emerald_wgpu::bench::with_old_path(&g, || Ok(time(&mut u))).expect("old path");
                if let Some(old) = old {
                    println!(
                        "{name}: one rollout {now:.2} s ({:.1} frames/s); with {} {old:.2} s ({:.1} frames/s): {:.2}× faster",
                        u.work / now,
                        emerald_wgpu::bench::OLD_PATH,
                        u.work / old,
                        old / now
                    );
                }
            }
        }
    }
    group.finish();
}

criterion_group!(benches, imagination);
criterion_main!(benches);
