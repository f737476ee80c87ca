//! One world-model training step (forward over (B, T), backward, Adam), seconds per step and
//! frames per second. `cargo bench --bench train_step`.
//!
//! Presets: `cpu` (B 4, T 16, the paper's layout at about a quarter of the widths) always;
//! `paper` (B 16, T 64) when `EMERALD_BENCH_PAPER=1`, since on a CPU adapter one step of it
//! takes about 8 minutes (see BENCHMARKS.md).

use emerald_wgpu::Gpu;
use emerald_wgpu::engine::ops;
use emerald_wgpu::engine::optim::AdamConfig;
use emerald_wgpu::model::{Batch, WmConfig, WorldModel};
use std::time::Instant;

fn batch(g: &Gpu, cfg: &WmConfig, b: usize, t: usize) -> Batch {
    let side = cfg.image;
    let n = b * t;
    let obs: Vec<f32> = (0..n * side * side * 3)
        .map(|i| ((i * 7919 % 255) as f32) / 255.0 - 0.5)
        .collect();
    let a: Vec<f32> = (0..n).map(|i| (i * 7 % cfg.actions) as f32).collect();
    let first: Vec<f32> = (0..n).map(|i| if i % t == 0 { 1.0 } else { 0.0 }).collect();
    Batch {
        obs: g.upload("obs", &[b, t, side, side, 3], &obs).expect("obs"),
        actions: ops::one_hot(&g.upload("a", &[b, t], &a).expect("a"), cfg.actions)
            .expect("actions"),
        rewards: g.upload("r", &[b, t], &vec![0.0; n]).expect("r"),
        continues: g.upload("c", &[b, t], &vec![1.0; n]).expect("c"),
        is_first: g.upload("f", &[b, t], &first).expect("f"),
    }
}

fn run(g: &Gpu, name: &str, cfg: WmConfig, b: usize, t: usize, steps: u64) {
    let mut wm = WorldModel::new(g, cfg.clone(), 0).expect("world model");
    let data = batch(g, &cfg, b, t);
    let adam = AdamConfig {
        lr: 1e-4,
        eps: 1e-8,
        clip: Some(1000.0),
        ..AdamConfig::default()
    };
    // Warm-up: pipeline compilation and buffer pool fill.
    wm.train_step(&data, None, &adam, 0, 0)
        .expect("warm-up step");
    let mut times = Vec::new();
    for step in 1..=steps {
        let t0 = Instant::now();
        let (losses, _) = wm.train_step(&data, None, &adam, 0, step).expect("step");
        assert!(losses.total.is_finite());
        times.push(t0.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    println!(
        "train_step/{name} (B {b}, T {t}): median {median:.3} s/step over {steps} steps (min {:.3}, max {:.3}), {:.1} frames/s",
        times[0],
        times[times.len() - 1],
        (b * t) as f64 / median
    );
}

fn main() {
    let g = match Gpu::from_arg(None) {
        Ok(g) => g,
        Err(e) => {
            eprintln!("no GPU adapter: {e}");
            std::process::exit(1);
        }
    };
    println!(
        "adapter: {} ({:?})",
        g.adapter_info().name,
        g.adapter_info().backend
    );
    run(&g, "cpu", WmConfig::cpu(), 4, 16, 5);
    if std::env::var("EMERALD_BENCH_PAPER").is_ok_and(|v| v == "1") {
        run(&g, "paper", WmConfig::paper(), 16, 64, 3);
    } else {
        println!(
            "train_step/paper: not run (set EMERALD_BENCH_PAPER=1; minutes per step on a CPU adapter)"
        );
    }
}
