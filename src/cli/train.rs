//! `emerald-wgpu train`: a new run from a preset or a config file, or `--resume`.

use crate::TrainArgs;
use emerald_wgpu::envs::EnvSpec;
use emerald_wgpu::trainer::{PRESETS, TrainConfig, Trainer, auto_preset};
use emerald_wgpu::{Error, Gpu, Result};

pub fn run(adapter: Option<&str>, a: TrainArgs) -> Result<()> {
    let env = EnvSpec::parse(a.env.as_deref().unwrap_or("crafter"))?;
    if a.preset != "auto" && !PRESETS.contains(&a.preset.as_str()) {
        return Err(Error::Invalid(format!(
            "--preset {}: choose auto, {}",
            a.preset,
            PRESETS.join(", ")
        )));
    }
    let mut sets = parse_sets(&a.set)?;
    if let Some(s) = a.steps {
        sets.push(("steps".into(), s.to_string()));
    }
    if a.resume {
        let dir = a.run_dir.ok_or_else(|| {
            Error::Invalid("--resume needs --run-dir DIR (the run to continue)".into())
        })?;
        if a.seed.is_some() || a.config.is_some() || a.preset != "auto" || a.env.is_some() {
            return Err(Error::Invalid(
                "--resume continues a run with its own configuration: drop --seed, --config, --preset and --env".into(),
            ));
        }
        let gpu = Gpu::from_arg(adapter)?;
        let mut t = Trainer::resume(gpu, &dir, a.crafter_assets.as_deref(), &sets)?;
        eprintln!(
            "resuming {} at {} frames, {} updates",
            dir.display(),
            t.counters.env_frames,
            t.counters.updates
        );
        t.check_disk(a.require_space)?;
        let s = t.run(a.quiet)?;
        eprintln!("{s:?}");
        return Ok(());
    }
    let gpu = Gpu::from_arg(adapter)?;
    let preset = if a.preset == "auto" {
        if env.task().is_some() {
            "learn".to_string()
        } else {
            auto_preset(gpu.adapter_info().device_type).to_string()
        }
    } else {
        a.preset.clone()
    };
    let mut cfg = match &a.config {
        Some(f) => {
            let text = std::fs::read_to_string(f)
                .map_err(|e| Error::Invalid(format!("--config {}: {e}", f.display())))?;
            TrainConfig::from_toml(&text, &preset)?
        }
        None => TrainConfig::preset(&preset)?,
    };
    if let Some(s) = a.seed {
        cfg.seed = s;
    }
    // The preset's or the file's environment unless --env names one.
    if a.env.is_some() {
        cfg.env = env.name();
    }
    for (k, v) in &sets {
        cfg.set(k, v)?;
    }
    cfg.validate()?;
    let dir = a.run_dir.unwrap_or_else(|| {
        let env = cfg.env.replace(':', "-").to_lowercase();
        std::path::PathBuf::from(format!("runs/{env}-{}-seed{}", cfg.preset, cfg.seed))
    });
    eprintln!(
        "training `{}` on {} on {} ({:?}) into {}: {} envs, batch {}×{}, {} frames",
        cfg.preset,
        cfg.env,
        gpu.adapter_info().name,
        gpu.adapter_info().device_type,
        dir.display(),
        cfg.envs,
        cfg.batch,
        cfg.seq,
        cfg.steps
    );
    if let Some(note) = emerald_wgpu::engine::device::old_lavapipe_note(gpu.adapter_info()) {
        eprintln!("{note}");
    }
    let mut t = Trainer::create(cfg, gpu, &dir, a.crafter_assets.as_deref())?;
    t.check_disk(a.require_space)?;
    let s = t.run(a.quiet)?;
    eprintln!(
        "{} frames, {} updates, {} episodes{}; checkpoint in {}",
        s.env_frames,
        s.updates,
        s.episodes,
        if s.interrupted { " (interrupted)" } else { "" },
        dir.display()
    );
    Ok(())
}

fn parse_sets(set: &[String]) -> Result<Vec<(String, String)>> {
    set.iter()
        .map(|kv| {
            kv.split_once('=')
                .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
                .ok_or_else(|| {
                    Error::Invalid(format!(
                        "--set {kv}: expected KEY=VALUE, e.g. --set agent.horizon=15"
                    ))
                })
        })
        .collect()
}
