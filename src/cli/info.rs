//! `emerald-wgpu info`: the adapter, its limits and features; a preset's parameter counts
//! and, with `--measure-step`, one training step's time and memory.

use crate::InfoArgs;
use emerald_wgpu::engine::device::{ADAPTER_ENV, list_adapters};
use emerald_wgpu::error::human_bytes;
use emerald_wgpu::{Error, Gpu, Result};

pub fn run(adapter: Option<&str>, a: InfoArgs) -> Result<()> {
    if let Some(name) = &a.preset {
        print_preset(name)?;
    }
    adapter_report(adapter, a.all)?;
    match a.preset {
        Some(name) if a.measure_step => measure(adapter, &name, a.profile),
        _ => Ok(()),
    }
}

fn adapter_report(adapter: Option<&str>, all: bool) -> Result<()> {
    if all {
        println!("adapters (best first):");
        for a in list_adapters() {
            println!("  {a}");
        }
    }
    let gpu = Gpu::from_arg(adapter)?;
    let i = gpu.adapter_info();
    let l = gpu.limits();
    println!("adapter:  {}", i.name);
    println!("type:     {:?}", i.device_type);
    println!("backend:  {:?}", i.backend);
    println!("driver:   {} {}", i.driver, i.driver_info);
    if let Some(note) = emerald_wgpu::engine::device::old_lavapipe_note(i) {
        println!("{note}");
    }
    println!(
        "chosen by: {}",
        adapter
            .map(|a| format!("--adapter {a}"))
            .unwrap_or_else(|| {
                std::env::var(ADAPTER_ENV)
                    .map(|v| format!("{ADAPTER_ENV}={v}"))
                    .unwrap_or_else(|_| "automatic (discrete > integrated > virtual > cpu)".into())
            })
    );
    println!("limits (the device's: WebGPU's defaults, the adapter's buffer sizes):");
    println!(
        "  max_storage_buffer_binding_size   {}",
        human_bytes(l.max_storage_buffer_binding_size)
    );
    println!(
        "  max_buffer_size                   {}",
        human_bytes(l.max_buffer_size)
    );
    println!(
        "  max_storage_buffers_per_stage     {}",
        l.max_storage_buffers_per_shader_stage
    );
    println!(
        "  max_compute_workgroup_storage     {}",
        human_bytes(l.max_compute_workgroup_storage_size as u64)
    );
    println!(
        "  max_compute_invocations_per_group {}",
        l.max_compute_invocations_per_workgroup
    );
    println!(
        "  max_compute_workgroups_per_dim    {}",
        l.max_compute_workgroups_per_dimension
    );
    println!(
        "  min_uniform_buffer_offset_align   {}",
        l.min_uniform_buffer_offset_alignment
    );
    println!(
        "  max_immediate_size                {}",
        l.max_immediate_size
    );
    let (max_t, name) = gpu.max_tensor_bytes();
    println!(
        "  largest tensor                    {} ({name})",
        human_bytes(max_t)
    );
    println!("features: {:?}", gpu.features());
    let auto = emerald_wgpu::trainer::auto_preset(i.device_type);
    let wm = emerald_wgpu::trainer::TrainConfig::preset(auto)?.wm;
    let (_, wm_total) = emerald_wgpu::model::WorldModel::component_counts(
        &emerald_wgpu::model::WorldModel::listing(&wm)?,
    );
    let (_, agent_total) = emerald_wgpu::model::WorldModel::component_counts(
        &emerald_wgpu::model::WorldModel::agent_listing(&wm)?,
    );
    println!(
        "train --preset auto picks: {auto} ({wm_total} world-model parameters, {agent_total} with actor and critic; `info --preset paper|cpu|tiny` for the split)"
    );
    println!(
        "shaders:  {}",
        if gpu.checked_shaders() {
            "bounds-checked (EMERALD_CHECKED_SHADERS=1)"
        } else {
            "trusted, no runtime bounds checks (EMERALD_CHECKED_SHADERS=1 keeps them)"
        }
    );
    Ok(())
}

fn print_preset(name: &str) -> Result<()> {
    use emerald_wgpu::model::WorldModel;
    let cfg = preset_config(name)?;
    let listing = WorldModel::listing(&cfg)?;
    let (components, total) = WorldModel::component_counts(&listing);
    println!("world model `{name}`: {} parameter tensors", listing.len());
    for (c, n) in &components {
        println!("  {c:<20} {n:>12}");
    }
    println!("  {:<20} {total:>12}", "total");
    let agent = WorldModel::agent_listing(&cfg)?;
    let (acomp, atotal) = WorldModel::component_counts(&agent);
    for (c, n) in acomp.iter().filter(|(c, _)| c == "actor" || c == "critic") {
        println!("  {c:<20} {n:>12}  (agent)");
    }
    println!(
        "  {:<20} {atotal:>12}  (world model + actor + critic)",
        "agent total"
    );
    // Parameters, gradients and Adam's two moments, f32.
    println!(
        "parameters + gradients + Adam moments: {}",
        human_bytes(total as u64 * 16)
    );
    println!("(the memory of a whole training step: `--measure-step`)");
    Ok(())
}

fn preset_config(name: &str) -> Result<emerald_wgpu::model::WmConfig> {
    use emerald_wgpu::model::WmConfig;
    match name {
        "paper" => Ok(WmConfig::paper()),
        "tiny" => Ok(WmConfig::tiny()),
        "cpu" => Ok(WmConfig::cpu()),
        other => Err(Error::Invalid(format!(
            "unknown preset `{other}`; use paper, cpu or tiny"
        ))),
    }
}

/// One world-model step at B 16, T 64 on the adapter: time and the pool's peak bytes.
fn measure(adapter: Option<&str>, name: &str, profile: bool) -> Result<()> {
    use emerald_wgpu::engine::ops;
    use emerald_wgpu::engine::optim::AdamConfig;
    use emerald_wgpu::model::{Batch, WorldModel};
    let cfg = preset_config(name)?;
    let gpu = Gpu::from_arg(adapter)?;
    let (b, t) = (16, 64);
    let n = b * t;
    let side = cfg.image;
    eprintln!("building the `{name}` world model and a {b}×{t} batch …");
    let mut wm = WorldModel::new(&gpu, cfg.clone(), 0)?;
    let obs: Vec<f32> = (0..n * side * side * 3)
        .map(|i| ((i * 7919 % 255) as f32) / 255.0 - 0.5)
        .collect();
    let first: Vec<f32> = (0..n).map(|i| if i % t == 0 { 1.0 } else { 0.0 }).collect();
    let batch = Batch {
        obs: gpu.upload("obs", &[b, t, side, side, 3], &obs)?,
        actions: ops::one_hot(&gpu.zeros(&[b, t])?, cfg.actions)?,
        rewards: gpu.zeros(&[b, t])?,
        continues: gpu.full(&[b, t], 1.0)?,
        is_first: gpu.upload("is_first", &[b, t], &first)?,
    };
    let before = gpu.pool_stats().peak_live_bytes;
    eprintln!("running one training step …");
    if profile {
        gpu.profile_start()?;
    }
    let dispatches = gpu.exec_stats().dispatches;
    let t0 = std::time::Instant::now();
    let adam = AdamConfig {
        lr: 1e-4,
        eps: 1e-8,
        clip: Some(1000.0),
        ..AdamConfig::default()
    };
    let (losses, _) = wm.train_step(&batch, None, &adam, 0, 0)?;
    let secs = t0.elapsed().as_secs_f64();
    let peak = gpu.pool_stats().peak_live_bytes;
    if profile {
        let prof = gpu.profile_take();
        let total: f64 = prof.iter().map(|k| k.seconds).sum();
        println!("profile: {total:.1} s in dispatches");
        for k in &prof {
            println!(
                "  {:<40} {:>7} dispatches {:>9.3} s {:>5.1} %",
                k.kernel,
                k.dispatches,
                k.seconds,
                100.0 * k.seconds / total.max(1e-12)
            );
        }
    }
    println!(
        "one step of `{name}` at B {b}, T {t}: {secs:.1} s ({:.1} frames/s, {} dispatches), \
         total loss {:.3}",
        n as f64 / secs,
        gpu.exec_stats().dispatches - dispatches,
        losses.total
    );
    println!(
        "peak memory held by tensors: {} (before the step: {})",
        human_bytes(peak),
        human_bytes(before)
    );
    Ok(())
}
