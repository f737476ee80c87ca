//! `emerald-wgpu selftest`: the engine's GPU-vs-CPU comparisons on this adapter.

use emerald_wgpu::engine::selftest::{self, FamilyResult};
use emerald_wgpu::{Error, Gpu, Result};
use std::path::Path;

pub fn run(adapter: Option<&str>, only: &[String], json: Option<&Path>) -> Result<()> {
    let gpu = Gpu::from_arg(adapter)?;
    let i = gpu.adapter_info();
    println!(
        "selftest on {} ({:?}, {:?}, driver {} {})",
        i.name, i.device_type, i.backend, i.driver, i.driver_info
    );
    println!(
        "{:<22} {:>6} {:>11} {:>11} {:>7}  worst case",
        "family", "checks", "worst err", "tolerance", "time"
    );
    let t0 = std::time::Instant::now();
    let results = selftest::run(&gpu, only, |r: &FamilyResult| {
        println!(
            "{:<22} {:>6} {:>11.3e} {:>11.3e} {:>6.1}s  {}{}",
            r.family,
            r.comparisons,
            r.worst_error,
            r.worst_tolerance,
            r.seconds,
            if r.ok() { "ok   " } else { "FAIL " },
            r.worst_what
        );
        if let Some(f) = &r.failure {
            println!("    {f}");
        }
    })?;
    let failed: Vec<&str> = results
        .iter()
        .filter(|r| !r.ok())
        .map(|r| r.family.as_str())
        .collect();
    println!(
        "{} families, {} comparisons in {:.1} s: {}",
        results.len(),
        results.iter().map(|r| r.comparisons).sum::<usize>(),
        t0.elapsed().as_secs_f64(),
        if failed.is_empty() {
            "all within tolerance".to_string()
        } else {
            format!("FAILED: {}", failed.join(", "))
        }
    );
    if let Some(f) = json {
        let v = serde_json::json!({
            "adapter": i.name,
            "backend": format!("{:?}", i.backend),
            "driver": format!("{} {}", i.driver, i.driver_info),
            "families": results.iter().map(|r| serde_json::json!({
                "family": r.family,
                "comparisons": r.comparisons,
                "worst_error": r.worst_error,
                "worst_tolerance": r.worst_tolerance,
                "worst_case": r.worst_what,
                "failure": r.failure,
                "seconds": r.seconds,
            })).collect::<Vec<_>>(),
        });
        std::fs::write(f, format!("{v:#}\n"))
            .map_err(|e| Error::Invalid(format!("--json {}: {e}", f.display())))?;
    }
    if failed.is_empty() {
        Ok(())
    } else {
        Err(Error::Gpu(format!(
            "selftest: {} of {} families differ from the CPU reference on {}: {}. \
             Report it with this output; `EMERALD_KERNELS=family=variant` can force another \
             variant of a variant family (`emerald-wgpu kernels` lists them)",
            failed.len(),
            results.len(),
            i.name,
            failed.join(", ")
        )))
    }
}
