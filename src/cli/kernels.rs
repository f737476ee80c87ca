//! `emerald-wgpu kernels`: the kernel variants, what each needs, and which runs here.

use emerald_wgpu::engine::tune::{Cache, cache_file};
use emerald_wgpu::engine::variants::{FAMILIES, KERNELS_ENV, TUNE_ENV, TunePolicy};
use emerald_wgpu::{Error, Gpu, Result};

pub fn run(adapter: Option<&str>, tune: bool, clear_cache: bool) -> Result<()> {
    if clear_cache {
        let f = cache_file();
        match std::fs::remove_file(&f) {
            Ok(()) => println!("removed {}", f.display()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                println!("no autotune cache at {}", f.display())
            }
            Err(e) => {
                return Err(Error::Invalid(format!("removing {}: {e}", f.display())));
            }
        }
    }
    let gpu = Gpu::from_arg(adapter)?;
    let i = gpu.adapter_info();
    println!(
        "adapter: {} ({:?}, {:?}, driver {} {})",
        i.name, i.device_type, i.backend, i.driver, i.driver_info
    );
    let policy = TunePolicy::from_env()?;
    println!(
        "tuning: {TUNE_ENV}={} → {}; cache {}",
        std::env::var(TUNE_ENV).unwrap_or_else(|_| "auto".into()),
        if policy.tunes() {
            "tuned on first use"
        } else {
            "selected by rule"
        },
        cache_file().display()
    );
    if let Ok(v) = std::env::var(KERNELS_ENV) {
        println!("forced: {KERNELS_ENV}={v}");
    }
    if tune {
        let t0 = std::time::Instant::now();
        let timings = gpu.retune()?;
        println!("tuned in {:.1} s:", t0.elapsed().as_secs_f64());
        for t in &timings {
            println!(
                "  {:<10} {:<6} {:<11} {:>10.3} ms  {}",
                t.family,
                t.class,
                t.variant,
                t.seconds * 1e3,
                t.shape
            );
        }
    }
    let chosen = gpu.kernel_choices()?;
    let report = gpu.kernel_report();
    for f in FAMILIES {
        println!("{}:", f.name);
        for v in f.variants {
            let why = gpu.variant_unsupported(f.name, v.name);
            println!(
                "  {:<11} {}{}",
                v.name,
                v.about,
                why.map(|w| format!(" — cannot run here: {w}"))
                    .unwrap_or_default()
            );
        }
        for (c, src) in report.iter().filter(|(c, _)| c.family == f.name) {
            println!("  → {}.{} = {} ({src})", c.family, c.class, c.variant);
        }
    }
    let cache = Cache::load();
    let key = emerald_wgpu::engine::tune::AdapterKey::of(i);
    if let Some(e) = cache.entry(&key) {
        println!(
            "cached for this adapter and driver: {} (tuning took {})",
            e.choices,
            e.tuned_seconds
                .iter()
                .map(|(f, s)| format!("{f} {s:.1} s"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    println!("kernels = \"{chosen}\"");
    Ok(())
}
