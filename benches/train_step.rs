//! One world-model training step (forward over (B, T), backward, Adam), seconds per step and
//! frames per second. `cargo bench --bench train_step`. The unit is
//! `emerald_wgpu::bench::wm_step`, the one `emerald-wgpu bench wm-step` runs.
//!
//! Presets: `small` (the `cpu` world model at B 4, T 16) always; `paper` (B 16, T 64) when
//! `EMERALD_BENCH_PAPER=1`, since on a CPU adapter one step of it takes about 8 minutes
//! (see BENCHMARKS.md).

use emerald_wgpu::Gpu;
use emerald_wgpu::trainer::TrainConfig;

fn run(g: &Gpu, preset: &str, iterations: usize) {
    let cfg = TrainConfig::preset(preset).expect("preset");
    let mut u = emerald_wgpu::bench::wm_step(g, &cfg).expect("wm-step unit");
    let f =
        emerald_wgpu::bench::measure(g, &mut u, 0.0, iterations, iterations, |s| eprintln!("{s}"))
            .expect("step");
    println!(
        "train_step/{preset} (B {}, T {}): median {:.3} s/step over {} steps (min {:.3}, max {:.3}), {:.1} frames/s",
        cfg.batch,
        cfg.seq,
        f.value,
        f.iterations,
        f.best,
        f.worst,
        (cfg.batch * cfg.seq) as f64 / f.value
    );
    // The same step on the kernels before issue 14, in the same run, while selectable.
    let old = emerald_wgpu::bench::with_old_path(g, || {
        emerald_wgpu::bench::measure(g, &mut u, 0.0, iterations, iterations, |_| {})
    })
    .expect("old-path step");
    if let Some(o) = old {
        println!(
            "train_step/{preset} with {}: median {:.3} s/step (min {:.3}, max {:.3}): the current kernels are {:.2}× faster",
            emerald_wgpu::bench::OLD_PATH,
            o.value,
            o.best,
            o.worst,
            o.value / f.value
        );
    }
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
    run(&g, "small", 5);
    if std::env::var("EMERALD_BENCH_PAPER").is_ok_and(|v| v == "1") {
        run(&g, "paper", 3);
    } else {
        println!(
            "train_step/paper: not run (set EMERALD_BENCH_PAPER=1; minutes per step on a CPU adapter)"
        );
    }
}
