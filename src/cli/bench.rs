//! `emerald-wgpu bench`: the figures users ask first, on their own adapter.

use emerald_wgpu::bench::{self, Baseline, Figure, MatmulShape, Unit};
use emerald_wgpu::trainer::{TrainConfig, auto_preset};
use emerald_wgpu::{Error, Gpu, Result};
use std::path::Path;

/// What `bench` takes as its first argument.
pub const PARTS: &[&str] = &[
    "matmul",
    "dispatch",
    "conv",
    "attention",
    "imagination",
    "wm-step",
    "agent-step",
    "crafter",
    "all",
];

pub struct Args<'a> {
    pub parts: Vec<String>,
    pub preset: &'a str,
    pub starts: Option<usize>,
    pub json: Option<&'a Path>,
    pub quick: bool,
    pub crafter_assets: Option<&'a Path>,
    /// Measure numpy and the old matmul path beside the figures.
    pub baselines: bool,
    /// Profile each model part after its figure (`profile`).
    pub profile: bool,
}

/// The parts `--profile` profiles: those made of many kernels.
const PROFILED: &[&str] = &["conv", "attention", "imagination", "wm-step", "agent-step"];

/// Kernels `--profile` lists per part, longest first; all of them when the profile tells
/// shapes apart (`EMERALD_PROFILE_SHAPES=1`), which is for reading every dispatch.
const PROFILE_TOP: usize = 15;

pub fn run(adapter: Option<&str>, a: Args<'_>) -> Result<()> {
    let mut parts: Vec<&str> = Vec::new();
    for p in &a.parts {
        let p = p.as_str();
        if !PARTS.contains(&p) {
            return Err(Error::Invalid(format!(
                "bench {p}: choose one or more of {}",
                PARTS.join(", ")
            )));
        }
        if p == "all" {
            parts.extend(PARTS.iter().filter(|x| **x != "all"));
        } else if !parts.contains(&p) {
            parts.push(p);
        }
    }
    if parts.is_empty() {
        parts.extend(PARTS.iter().filter(|x| **x != "all"));
    }
    let gpu = Gpu::from_arg(adapter)?;
    let info = gpu.adapter_info().clone();
    let cpu = info.device_type == wgpu::DeviceType::Cpu;
    let preset_name = match (a.preset, a.quick) {
        ("auto", true) => "tiny",
        ("auto", false) => auto_preset(info.device_type),
        (p, _) => p,
    };
    let preset = TrainConfig::preset(preset_name)?;
    let starts = a.starts.unwrap_or(if a.quick {
        16
    } else if cpu {
        64
    } else {
        1024
    });
    if starts == 0 {
        return Err(Error::Invalid("--starts must be at least 1".into()));
    }
    println!(
        "bench on {} ({:?}, {:?}, driver {} {}); preset {preset_name}, {starts} imagination starts{}",
        info.name,
        info.device_type,
        info.backend,
        info.driver,
        info.driver_info,
        if a.quick { ", quick sizes" } else { "" }
    );
    if let Some(note) = emerald_wgpu::engine::device::old_lavapipe_note(&info) {
        println!("{note}");
    }
    if cpu && preset_name == "paper" && parts.iter().any(|p| p.ends_with("step")) {
        println!(
            "note: on a CPU adapter one `paper` world-model update takes minutes (8 min on a \
             2-core Xeon, BENCHMARKS.md) and an agent update longer; `--preset small` measures \
             the CPU-sized model"
        );
    }
    let kernels = gpu.kernel_choices()?;
    println!("kernels: {kernels}");
    let budget = if a.quick { 0.2 } else { 2.0 };
    let mut figures: Vec<Figure> = Vec::new();
    let mut skipped: Vec<(String, String)> = Vec::new();
    let t_all = std::time::Instant::now();
    // What a waited dispatch costs with nothing in it: every profiled figure includes it.
    let floor = if a.profile {
        Some(profile_floor(&gpu)?)
    } else {
        None
    };
    for part in parts {
        if part == "matmul" {
            matmul_part(&gpu, a.quick, budget, a.baselines, &mut figures)?;
            continue;
        }
        let units: Result<Vec<Unit>> = build(&gpu, part, &preset, starts, &a);
        let units = match units {
            Ok(u) => u,
            Err(e) if part == "crafter" => {
                println!("{part:<12} skipped: {e}");
                skipped.push((part.to_string(), e.to_string()));
                continue;
            }
            Err(e) => return Err(e),
        };
        for mut u in units {
            // At least 3 timed steps: the median of 2 is the slower of them.
            let (min, max) = if part.ends_with("step") {
                (3, 7)
            } else {
                (3, 50)
            };
            let mut f = bench::measure(&gpu, &mut u, budget, min, max, |s| eprintln!("{s}"))?;
            if a.baselines
                && let Some(b) = old_path(&gpu, part, &mut u, (budget, min, max), f.value)?
            {
                f.baselines.push(b);
            }
            let cmp: String = f
                .baselines
                .iter()
                .map(|b| format!("; {} {:.3} → {:.2}×", b.name, b.value, b.ratio))
                .collect();
            if part == "imagination" {
                f.dispatches_per_step = Some(f.dispatches as f64 / preset.agent.horizon as f64);
            }
            let per_step = f
                .dispatches_per_step
                .map(|d| format!(", {d:.0} per imagined step"))
                .unwrap_or_default();
            println!(
                "{:<12} {:<62} {:>10.3} {} (best {:.3}, worst {:.3}, {} runs; {} dispatches{per_step}){cmp}",
                f.bench, f.case, f.value, f.unit, f.best, f.worst, f.iterations, f.dispatches
            );
            if let (Some(floor), true) = (floor, PROFILED.contains(&part)) {
                profile(&gpu, &mut u, f.median_seconds, floor)?;
            }
            figures.push(f);
            // Each unit's tensors go back to the pool; the next unit starts from the same.
            drop(u);
            gpu.trim_pool();
        }
    }
    println!("bench done in {:.1} s", t_all.elapsed().as_secs_f64());
    if let Some(f) = a.json {
        let v = serde_json::json!({
            "adapter": info.name,
            "device_type": format!("{:?}", info.device_type),
            "backend": format!("{:?}", info.backend),
            "driver": info.driver,
            "driver_info": info.driver_info,
            "preset": preset_name,
            "starts": starts,
            "quick": a.quick,
            "kernels": kernels,
            "unix_time": std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0),
            "figures": figures,
            "skipped": skipped,
        });
        std::fs::write(f, format!("{v:#}\n"))
            .map_err(|e| Error::Invalid(format!("--json {}: {e}", f.display())))?;
    }
    Ok(())
}

/// Seconds of one waited dispatch of a one-element op: the floor under every line of a
/// profile (submit, the driver's thread wake-up, the wait), the median of 50.
fn profile_floor(gpu: &Gpu) -> Result<f64> {
    let x = gpu.upload("x", &[1], &[0.5])?;
    let mut times = Vec::with_capacity(50);
    x.affine(1.0, 0.0)?;
    gpu.finish()?;
    for _ in 0..50 {
        gpu.profile_start()?;
        x.affine(1.0, 0.0)?;
        let p = gpu.profile_take();
        times.push(p.iter().map(|k| k.seconds).sum::<f64>());
    }
    times.sort_by(f64::total_cmp);
    let floor = times[times.len() / 2];
    println!(
        "profile      a waited one-element dispatch takes {:.3} ms (median of 50): the floor under \
         every ms/dispatch below",
        floor * 1e3
    );
    Ok(floor)
}

/// One more (warm) iteration of `u` with every dispatch waited alone: the kernels by time.
fn profile(gpu: &Gpu, u: &mut Unit, unprofiled_s: f64, floor: f64) -> Result<()> {
    gpu.profile_start()?;
    let t0 = std::time::Instant::now();
    let run = u.run();
    let wall = t0.elapsed().as_secs_f64();
    let prof = gpu.profile_take();
    run?;
    let total: f64 = prof.iter().map(|k| k.seconds).sum();
    let n: u64 = prof.iter().map(|k| k.dispatches).sum();
    println!(
        "  profile: {wall:.3} s with every dispatch waited ({total:.3} s in {n} dispatches, \
         {:.3} s of it the floor), {unprofiled_s:.3} s unprofiled",
        n as f64 * floor
    );
    println!(
        "    {:<44} {:>6} {:>9} {:>8} {:>6}",
        "kernel", "disp.", "ms", "ms/disp", "%"
    );
    let top = if std::env::var(emerald_wgpu::engine::gpu::PROFILE_SHAPES_ENV).as_deref() == Ok("1")
    {
        prof.len()
    } else {
        PROFILE_TOP
    };
    for k in prof.iter().take(top) {
        println!(
            "    {:<44} {:>6} {:>9.2} {:>8.3} {:>5.1}%",
            k.kernel,
            k.dispatches,
            k.seconds * 1e3,
            k.seconds * 1e3 / k.dispatches.max(1) as f64,
            100.0 * k.seconds / total.max(1e-12)
        );
    }
    if prof.len() > top {
        let rest = &prof[top..];
        println!(
            "    {:<44} {:>6} {:>9.2}",
            format!("{} other kernels", rest.len()),
            rest.iter().map(|k| k.dispatches).sum::<u64>(),
            rest.iter().map(|k| k.seconds).sum::<f64>() * 1e3
        );
    }
    Ok(())
}

/// The figure of `u` again on [`bench::OLD_PATH`] as a same-run baseline, for the parts
/// made of many matmuls.
fn old_path(
    gpu: &Gpu,
    part: &str,
    u: &mut Unit,
    (budget, min, max): (f64, usize, usize),
    now: f64,
) -> Result<Option<Baseline>> {
    if !["conv", "imagination", "wm-step", "agent-step"].contains(&part) {
        return Ok(None);
    }
    let Some(o) = bench::with_old_path(gpu, || {
        bench::measure(gpu, u, budget, min, max, |s| eprintln!("{s}"))
    })?
    else {
        return Ok(None);
    };
    let ratio = match u.per {
        // For a time per unit of work, > 1 still means the current path is faster.
        bench::Per::Time { .. } => o.value / now,
        bench::Per::Rate { .. } => now / o.value,
    };
    Ok(Some(Baseline {
        name: format!("{} (same run)", bench::OLD_PATH),
        value: o.value,
        ratio,
    }))
}

/// The matmul shapes with the device's choice of variant, each beside the same run's `fast`
/// (the CPU adapters' kernel before issue 14, when another variant is chosen) and numpy.
fn matmul_part(
    gpu: &Gpu,
    quick: bool,
    budget: f64,
    baselines: bool,
    figures: &mut Vec<Figure>,
) -> Result<()> {
    let mut shapes: Vec<MatmulShape> = bench::MATMUL_SHAPES.to_vec();
    if gpu.adapter_info().device_type != wgpu::DeviceType::Cpu {
        shapes.push(MatmulShape::plain(4096, 4096, 4096, false));
    }
    if quick {
        shapes = vec![
            MatmulShape::plain(128, 128, 128, false),
            MatmulShape::plain(256, 64, 48, true),
        ];
    }
    let numpy = if baselines {
        bench::blas::numpy_gflops(&shapes)
    } else {
        Err("--no-baselines".into())
    };
    if let (true, Err(why)) = (baselines, &numpy) {
        println!("matmul       no numpy baseline: {why}");
    }
    for (i, s) in shapes.iter().enumerate() {
        let class = emerald_wgpu::engine::ops::matmul_shape_class(s.batch, s.m, s.k, s.n);
        let chosen = gpu.variant("matmul", class)?;
        let mut u = bench::matmul_variant(gpu, s, Some(chosen))?;
        let mut f = bench::measure(gpu, &mut u, budget, 3, 50, |t| eprintln!("{t}"))?;
        drop(u);
        let old = "fast";
        if baselines && chosen != old && gpu.variant_unsupported("matmul", old).is_none() {
            let mut u = bench::matmul_variant(gpu, s, Some(old))?;
            let o = bench::measure(gpu, &mut u, budget, 3, 50, |t| eprintln!("{t}"))?;
            f.baselines.push(Baseline {
                name: format!("{old} (same run)"),
                value: o.value,
                ratio: f.value / o.value,
            });
        }
        if let Ok(np) = &numpy {
            f.baselines.push(Baseline {
                name: "numpy (same run)".into(),
                value: np[i],
                ratio: f.value / np[i],
            });
        }
        let cmp: Vec<String> = f
            .baselines
            .iter()
            .map(|b| format!("{} {:.2} → {:.2}×", b.name, b.value, b.ratio))
            .collect();
        println!(
            "{:<12} {:<62} {:>10.3} {} (best {:.3}, worst {:.3}, {} runs){}{}",
            f.bench,
            f.case,
            f.value,
            f.unit,
            f.best,
            f.worst,
            f.iterations,
            if cmp.is_empty() { "" } else { "; " },
            cmp.join("; ")
        );
        figures.push(f);
        gpu.trim_pool();
    }
    Ok(())
}

fn build(
    gpu: &Gpu,
    part: &str,
    preset: &TrainConfig,
    starts: usize,
    a: &Args<'_>,
) -> Result<Vec<Unit>> {
    let q = a.quick;
    Ok(match part {
        "dispatch" => vec![bench::dispatch_chain(gpu, if q { 100 } else { 1000 })?],
        "conv" => {
            // (frames, H, Cin, Cout, k, transposed): the encoder's first and last layers, a
            // residual 3×3, and the decoder's first and last (spec §3); then the `learn`
            // decoder's last (8 → 3 channels: the transposed convolution's gather form).
            let frames = if q { 2 } else { 64 };
            let cases: &[(usize, usize, usize, usize, bool)] = if q {
                &[(16, 3, 8, 4, false), (8, 8, 3, 4, true)]
            } else {
                &[
                    (64, 3, 32, 4, false),
                    (8, 128, 256, 4, false),
                    (16, 64, 64, 3, false),
                    (4, 256, 128, 4, true),
                    (32, 32, 3, 4, true),
                    (32, 8, 3, 4, true),
                ]
            };
            cases
                .iter()
                .map(|&(h, cin, cout, k, t)| bench::conv(gpu, frames, h, cin, cout, k, t))
                .collect::<Result<_>>()?
        }
        "attention" => vec![bench::attention(gpu, &preset.wm, starts)?],
        "imagination" => vec![
            bench::imagination(gpu, preset, starts, preset.agent.mask_steps, false)?,
            bench::imagination(gpu, preset, starts, preset.agent.mask_steps, true)?,
        ],
        "wm-step" => vec![bench::wm_step(gpu, preset)?],
        "agent-step" => vec![bench::agent_step(gpu, preset)?],
        "crafter" => {
            let threads = std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1);
            let (envs, steps) = if q { (2, 64) } else { (16, 4096) };
            vec![bench::crafter(a.crafter_assets, envs, threads, steps)?]
        }
        _ => Vec::new(),
    })
}
