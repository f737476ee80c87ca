//! `emerald-wgpu dream`: real frames, their reconstructions and the world model's imagined
//! continuation under the same actions.

use crate::DreamArgs;
use emerald_wgpu::envs::{EnvMaker, EnvSpec};
use emerald_wgpu::trainer::checkpoint as ck;
use emerald_wgpu::{Gpu, Result};

pub fn run(adapter: Option<&str>, a: DreamArgs) -> Result<()> {
    let file = super::checkpoint_file(
        a.checkpoint,
        a.run_dir,
        "dream needs --checkpoint FILE or --run-dir DIR",
    )?;
    let gpu = Gpu::from_arg(adapter)?;
    let (cfg, agent) = ck::load_agent(&gpu, &file)?;
    let maker = EnvMaker::new(EnvSpec::parse(&cfg.env)?, a.crafter_assets.as_deref())?;
    let d =
        emerald_wgpu::trainer::dream_frames(&agent, &cfg, a.seed, a.context, a.horizon, &maker)?;
    let what = format!(
        "{} real frames, {} reconstructed and {} imagined",
        d.frames,
        d.context,
        d.frames - d.context
    );
    if let Some(out) = &a.out {
        emerald_wgpu::trainer::dream::write_grid(out, &d.real, &d.model, d.frames, d.context)?;
        println!("{}: {what} (real on top, the model below)", out.display());
    }
    if let Some(gif) = &a.gif {
        d.save_gif(gif)?;
        println!("{}: {what} (real left, the model right)", gif.display());
    }
    Ok(())
}
