//! `emerald-wgpu eval`: an agent's (or a random policy's) return, length and score.

use crate::EvalArgs;
use emerald_wgpu::envs::{EnvMaker, EnvSpec};
use emerald_wgpu::trainer::{
    EvalPolicy, TrainConfig, Video, checkpoint as ck, evaluate, evaluate_random,
    evaluate_with_video,
};
use emerald_wgpu::{Error, Gpu, Result};

pub fn run(adapter: Option<&str>, a: EvalArgs) -> Result<()> {
    let EvalArgs {
        run_dir,
        checkpoint,
        random,
        greedy,
        env,
        episodes,
        seed,
        json,
        video,
        video_episodes,
        crafter_assets: assets,
    } = a;
    if video.is_some() && video_episodes == 0 {
        return Err(Error::Invalid("--video-episodes must be at least 1".into()));
    }
    let video = video.as_deref().map(|dir| Video {
        dir,
        episodes: video_episodes,
    });
    let mut gifs = Vec::new();
    if episodes == 0 {
        return Err(Error::Invalid("--episodes must be at least 1".into()));
    }
    let mut policy = "uniform random".to_string();
    let report = if random {
        let spec = EnvSpec::parse(env.as_deref().unwrap_or("crafter"))?;
        let maker = EnvMaker::new(spec, assets.as_deref())?;
        let mut cfg = TrainConfig::preset("small")?;
        cfg.env = spec.name();
        match video {
            Some(v) => {
                let (r, g) = evaluate_with_video(None, &cfg, &maker, episodes, seed, v)?;
                gifs = g;
                r
            }
            None => evaluate_random(&cfg, &maker, episodes, seed)?,
        }
    } else {
        let file = super::checkpoint_file(
            checkpoint,
            run_dir,
            "eval needs --run-dir DIR, --checkpoint FILE or --random",
        )?;
        let gpu = Gpu::from_arg(adapter)?;
        let (cfg, agent) = ck::load_agent(&gpu, &file)?;
        let maker = EnvMaker::new(EnvSpec::parse(&cfg.env)?, assets.as_deref())?;
        let (act, how) = if greedy {
            (EvalPolicy::Mode, "the policy's mode")
        } else {
            (EvalPolicy::Sample, "sampled actions")
        };
        policy = format!("{} ({how})", file.display());
        eprintln!(
            "evaluating {} on {} over {episodes} episodes with {how} …",
            file.display(),
            cfg.env
        );
        match video {
            Some(v) => {
                let (r, g) =
                    evaluate_with_video(Some((&agent, act)), &cfg, &maker, episodes, seed, v)?;
                gifs = g;
                r
            }
            None => evaluate(&agent, &cfg, &maker, episodes, seed, act)?,
        }
    };
    for g in &gifs {
        eprintln!("wrote {}", g.display());
    }
    print!("{}", report.table());
    if let Some(f) = json {
        let mut j = report.to_json();
        j["policy"] = serde_json::json!(policy);
        j["seed"] = serde_json::json!(seed);
        std::fs::write(&f, j.to_string())
            .map_err(|e| Error::Invalid(format!("--json {}: {e}", f.display())))?;
    }
    Ok(())
}
