//! Imagined frames per second at the paper configuration (spec §7.2): starts × H / seconds of
//! one rollout (`imagine`: actor sample, mixer, one transformer query over the 64-entry cache,
//! MaskGIT decoding with S passes) and of the rollout with the heads, λ-returns and the
//! return normalisation (`imagined_losses`, no backward). `cargo bench --bench imagination`.
//!
//! Starts are synthetic (random one-hot latents, states and full caches): the cost does not
//! depend on the values, and building them from a 1024-frame observe pass would take minutes
//! on a CPU adapter. Cases: starts 64, 256, 1024 × S 0, 1, 3, 8 × with/without heads; on a CPU
//! adapter only 64 and 256 starts by default (1024 takes minutes per sample there).
//! Environment: `EMERALD_BENCH_STARTS=64,256,1024` and `EMERALD_BENCH_STEPS=0,1,3,8` choose the
//! cases, `EMERALD_BENCH_HEADS=0|1` one variant only; `EMERALD_BENCH_PROFILE=1` prints, for
//! each case, the wall time per kernel of one profiled rollout instead of timing.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use emerald_wgpu::agent::{Agent, AgentConfig, Starts, imagine_with};
use emerald_wgpu::engine::ops;
use emerald_wgpu::model::{Memory, WmConfig};
use emerald_wgpu::nn::BlockKv;
use emerald_wgpu::{Gpu, Result};
use std::time::Duration;

fn list(var: &str, default: &[usize]) -> Vec<usize> {
    match std::env::var(var) {
        Ok(v) => v.split(',').filter_map(|x| x.trim().parse().ok()).collect(),
        Err(_) => default.to_vec(),
    }
}

fn synthetic_starts(g: &Gpu, cfg: &WmConfig, n: usize) -> Result<Starts> {
    let g2 = cfg.grid * cfg.grid;
    let logits = ops::uniform(g, &[n, g2, cfg.groups, cfg.classes], 1, 1)?;
    let z = ops::categorical_sample(&logits, 0.01, 1, 2)?;
    let h = ops::uniform(g, &[n, cfg.width], 1, 3)?;
    let blocks = (0..cfg.blocks)
        .map(|i| {
            Ok(BlockKv {
                k: ops::uniform(g, &[n, cfg.context, cfg.width], 1, 10 + 2 * i as u64)?,
                v: ops::uniform(g, &[n, cfg.context, cfg.width], 1, 11 + 2 * i as u64)?,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(Starts {
        z,
        h,
        cont0: g.full(&[n], 1.0)?,
        memory: Memory {
            blocks,
            flags: g.zeros(&[n, cfg.context])?,
            last_z: None,
        },
    })
}

/// One measured unit: a rollout, or a rollout with heads and returns; waits for the device.
fn run(agent: &Agent, st: &Starts, heads: bool, step: u64) -> Result<()> {
    let g = st.z.gpu();
    if heads {
        let l = agent.imagined_losses(st, 0, step)?;
        l.actor.item()?;
    } else {
        g.no_grad(|| imagine_with(&agent.wm, &agent.ac, st, &agent.cfg, 0, step, 0, |_| Ok(())))?;
        g.finish()?;
    }
    Ok(())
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
        "adapter: {} ({:?})",
        g.adapter_info().name,
        g.adapter_info().device_type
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
    let cfg = WmConfig::paper();
    let mut group = c.benchmark_group("imagination");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_millis(1))
        .measurement_time(Duration::from_secs(1));
    for &n in &starts {
        let st = synthetic_starts(&g, &cfg, n).expect("starts");
        for &s in &steps {
            let mut ac = AgentConfig::paper();
            ac.mask_steps = s;
            let agent = Agent::new(&g, cfg.clone(), ac, 0).expect("agent");
            for &with_heads in &heads {
                let name = format!(
                    "{n} starts, S {s}{}",
                    if with_heads { ", heads + returns" } else { "" }
                );
                // Warm-up: pipelines and the buffer pool.
                run(&agent, &st, with_heads, 0).expect("warm-up");
                if profile {
                    g.profile_start().expect("profile");
                    let t0 = std::time::Instant::now();
                    run(&agent, &st, with_heads, 1).expect("profiled run");
                    let wall = t0.elapsed().as_secs_f64();
                    let prof = g.profile_take();
                    let total: f64 = prof.iter().map(|k| k.seconds).sum();
                    println!("profile {name}: {wall:.2} s wall, {total:.2} s in dispatches");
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
                group.throughput(Throughput::Elements((n * agent.cfg.horizon) as u64));
                let mut step = 1;
                group.bench_function(&name, |b| {
                    b.iter(|| {
                        step += 1;
                        run(&agent, &st, with_heads, step).expect("imagine")
                    })
                });
            }
        }
    }
    group.finish();
}

criterion_group!(benches, imagination);
criterion_main!(benches);
