//! Crafter benchmarks: steps per second on one thread with rendering (resets excluded),
//! reset (world generation) time, and 16 environments on 2 worker threads (resets
//! included). The Python package's figures are measured in the same run when the project's
//! `.venv` has it (`tools/setup-python.sh`).
//!
//! `cargo bench --bench crafter`

use criterion::{Criterion, Throughput};
use emerald_wgpu::envs::crafter::rng::Mt19937;
use emerald_wgpu::envs::crafter::{Crafter, CrafterConfig, assets::Textures};
use emerald_wgpu::envs::{Env, VecEnv};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn python_figures() {
    let py = concat!(env!("CARGO_MANIFEST_DIR"), "/.venv/bin/python");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tools/crafter_python_speed.py");
    match std::process::Command::new(py)
        .args([script, "3000"])
        .output()
    {
        Ok(o) if o.status.success() => {
            for line in String::from_utf8_lossy(&o.stdout).lines() {
                println!("python crafter 1.8.3: {line}");
            }
        }
        _ => println!(
            "python crafter: not measured ({py} with crafter not found; run tools/setup-python.sh)"
        ),
    }
}

fn main() {
    let tex = match Textures::find(None) {
        Ok(t) => Arc::new(t),
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    python_figures();
    let mut c = Criterion::default().configure_from_args();
    let mut g = c.benchmark_group("crafter");
    g.sample_size(20).measurement_time(Duration::from_secs(5));

    let mut env = Crafter::new(CrafterConfig::default(), tex.clone());
    env.reset(Some(0));
    let mut policy = Mt19937::new(0);
    g.throughput(Throughput::Elements(1));
    g.bench_function("step with rendering, 1 thread (resets excluded)", |b| {
        b.iter_custom(|iters| {
            let mut spent = Duration::ZERO;
            for _ in 0..iters {
                let a = policy.randint(17) as usize;
                let t0 = Instant::now();
                let done = env.step(a).done;
                spent += t0.elapsed();
                if done {
                    env.reset(None);
                }
            }
            spent
        })
    });
    g.bench_function("reset (world generation + first render)", |b| {
        b.iter(|| env.reset(None).len())
    });

    let envs: Vec<Box<dyn Env>> = (0..16)
        .map(|i| {
            Box::new(Crafter::new(
                CrafterConfig {
                    seed: i,
                    ..CrafterConfig::default()
                },
                tex.clone(),
            )) as Box<dyn Env>
        })
        .collect();
    let mut vec = VecEnv::new(envs, 2).expect("vec env");
    vec.reset().expect("reset");
    let mut policy = Mt19937::new(1);
    g.throughput(Throughput::Elements(16));
    g.bench_function("16 envs on 2 threads (resets included)", |b| {
        b.iter(|| {
            let actions: Vec<usize> = (0..16).map(|_| policy.randint(17) as usize).collect();
            vec.step(&actions).expect("step").len()
        })
    });
    g.finish();
    c.final_summary();
}
