//! `emerald-wgpu`: the command line.

use clap::{Parser, Subcommand};
use emerald_wgpu::Gpu;
use emerald_wgpu::engine::device::{ADAPTER_ENV, list_adapters};
use emerald_wgpu::error::human_bytes;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "emerald-wgpu",
    version,
    about = "EMERALD world-model agent on wgpu"
)]
struct Cli {
    /// Adapter: discrete, integrated, virtual, cpu, auto, or part of its name
    /// (default: $EMERALD_ADAPTER, else the best available).
    #[arg(long, global = true)]
    adapter: Option<String>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the chosen adapter, its driver, the limits that matter and the enabled features.
    Info {
        /// Also list every adapter wgpu can see.
        #[arg(long)]
        all: bool,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> emerald_wgpu::Result<()> {
    match cli.command {
        Command::Info { all } => info(cli.adapter.as_deref(), all),
    }
}

fn info(adapter: Option<&str>, all: bool) -> emerald_wgpu::Result<()> {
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
    println!("limits:");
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
