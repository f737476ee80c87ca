//! `emerald-wgpu`: the command line.

use clap::{Parser, Subcommand};
use emerald_wgpu::Gpu;
use emerald_wgpu::engine::device::{ADAPTER_ENV, list_adapters};
use emerald_wgpu::envs::{EnvMaker, EnvSpec};
use emerald_wgpu::error::human_bytes;
use std::process::ExitCode;

mod cli;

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
        /// Also print the parameter counts of a world-model preset: paper, cpu or tiny.
        #[arg(long, value_name = "PRESET")]
        preset: Option<String>,
        /// With --preset: run one training step (B 16, T 64) on the adapter and report its
        /// time and peak memory (minutes for `paper` on a CPU adapter).
        #[arg(long, requires = "preset")]
        measure_step: bool,
        /// With --measure-step: also print the wall time and dispatches of each kernel
        /// (the device waits after every dispatch: slower, but each time is its own).
        #[arg(long, requires = "measure_step")]
        profile: bool,
    },
    /// Train EMERALD on Crafter, Atari or a learning task: acting, replay, world-model and actor-critic
    /// updates, progress, metrics.jsonl, checkpoints (every `checkpoint_every` updates and on
    /// Ctrl-C).
    Train(TrainArgs),
    /// Evaluate a trained agent (or a uniform random policy): return and length; on Crafter
    /// the score and per-achievement success rates, on Atari the human-normalised score,
    /// on the learning tasks the fraction of the optimal return.
    Eval {
        /// A run directory (its checkpoint.safetensors).
        #[arg(long, value_name = "DIR", conflicts_with = "checkpoint")]
        run_dir: Option<std::path::PathBuf>,
        /// A checkpoint file.
        #[arg(long, value_name = "FILE")]
        checkpoint: Option<std::path::PathBuf>,
        /// A uniform random policy instead of an agent (the baseline).
        #[arg(long, conflicts_with_all = ["run_dir", "checkpoint"])]
        random: bool,
        /// Act with the policy's most likely action instead of a sample of it (TWISTER's
        /// evaluation; the default samples, as the agent acts in training).
        #[arg(long, conflicts_with = "random")]
        greedy: bool,
        /// With --random: the environment (crafter, crafter-py, atari:GAME, identity, catch,
        /// memory); an agent is evaluated on the environment it was trained on.
        #[arg(long, requires = "random")]
        env: Option<String>,
        #[arg(long, default_value_t = 256)]
        episodes: usize,
        /// Seed of the evaluation environments.
        #[arg(long, default_value_t = 1_000_000)]
        seed: u64,
        /// Also write the report as JSON to this file.
        #[arg(long, value_name = "FILE")]
        json: Option<std::path::PathBuf>,
        #[arg(long, value_name = "DIR")]
        crafter_assets: Option<std::path::PathBuf>,
    },
    /// Picture of real frames, their reconstructions and the world model's imagined
    /// continuation under the same actions (decoded), as a PNG.
    Dream {
        /// A run directory (its checkpoint.safetensors).
        #[arg(long, value_name = "DIR", conflicts_with = "checkpoint")]
        run_dir: Option<std::path::PathBuf>,
        /// A checkpoint file.
        #[arg(long, value_name = "FILE")]
        checkpoint: Option<std::path::PathBuf>,
        #[arg(long, value_name = "FILE.png")]
        out: std::path::PathBuf,
        /// Real frames observed before imagining.
        #[arg(long, default_value_t = 16)]
        context: usize,
        /// Frames imagined.
        #[arg(long, default_value_t = 32)]
        horizon: usize,
        /// Seed of the episode.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, value_name = "DIR")]
        crafter_assets: Option<std::path::PathBuf>,
    },
    /// PNG curves of one run or several overlaid: episode and eval returns against frames;
    /// losses and the actor-critic's diagnostics (entropy / uniform, advantage, return
    /// scale, critic and reward-head errors) against updates.
    Plot {
        /// A run directory; repeat it to overlay several runs, one colour each.
        #[arg(long, value_name = "DIR", required = true)]
        run_dir: Vec<std::path::PathBuf>,
        /// Output file (default, for one run: DIR/curves.png; several runs need it).
        #[arg(long, value_name = "FILE.png")]
        out: Option<std::path::PathBuf>,
        /// One panel per run instead: its training-episode return against updates, with
        /// the optimal and random returns of a learning task as lines.
        #[arg(long)]
        learning: bool,
    },
    /// Compare every op family's GPU kernels (forward and backward, every variant this
    /// adapter can run) with the CPU reference on seeded inputs; non-zero exit on a mismatch.
    Selftest {
        /// Only these families (repeatable): elementwise, reduce, softmax, layer_norm,
        /// matmul, conv2d, attention, categorical_kl, symlog_twohot, maskgit, embedding,
        /// random.
        #[arg(long, value_name = "FAMILY")]
        only: Vec<String>,
        /// Also write the results as JSON to this file.
        #[arg(long, value_name = "FILE")]
        json: Option<std::path::PathBuf>,
    },
    /// Measure this adapter: matmul GFLOP/s, µs per dispatch, convolutions, attention,
    /// imagined frames/s, seconds per world-model and agent update, Crafter steps/s.
    Bench {
        /// matmul, dispatch, conv, attention, imagination, wm-step, agent-step, crafter or
        /// all (default; several may be given).
        #[arg(value_name = "PART")]
        parts: Vec<String>,
        /// Model for imagination and the updates: auto (paper on a discrete GPU, small
        /// elsewhere), paper, small or tiny.
        #[arg(long, default_value = "auto")]
        preset: String,
        /// Imagination starts (default: 1024 on a GPU, 64 on a CPU adapter).
        #[arg(long)]
        starts: Option<usize>,
        /// Tiny sizes (seconds on any adapter; for testing the command itself).
        #[arg(long)]
        quick: bool,
        /// Also write every figure as JSON to this file.
        #[arg(long, value_name = "FILE")]
        json: Option<std::path::PathBuf>,
        #[arg(long, value_name = "DIR")]
        crafter_assets: Option<std::path::PathBuf>,
        /// Skip the same-run baselines (numpy, and every matmul on `fast`, the CPU
        /// adapters' kernel before issue 14), which double the time of the model parts.
        #[arg(long)]
        no_baselines: bool,
    },
    /// The kernel variants, what each needs, which one runs on this adapter and why
    /// (forced by EMERALD_KERNELS, recorded with a run, tuned, or by rule).
    Kernels {
        /// Time every variant now (ignoring the autotune cache) and cache the choice.
        #[arg(long)]
        tune: bool,
        /// Delete the autotune cache first.
        #[arg(long)]
        clear_cache: bool,
    },
    /// Play the native Crafter with a uniform random policy: speed and episode statistics.
    Crafter {
        /// Env seed (env i of --envs gets seed + i).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Total environment steps.
        #[arg(long, default_value_t = 10_000)]
        steps: u64,
        /// Environments stepped in parallel.
        #[arg(long, default_value_t = 1)]
        envs: usize,
        /// Worker threads for the environments (default: available cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Episode step limit; 0 for none.
        #[arg(long, default_value_t = 10_000)]
        length: u64,
        /// The `assets` folder of the crafter 1.8.3 Python package (default: $CRAFTER_ASSETS,
        /// an installed crafter package, or a one-time pip download).
        #[arg(long, value_name = "DIR")]
        crafter_assets: Option<std::path::PathBuf>,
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
        Command::Info {
            all,
            preset,
            measure_step,
            profile,
        } => {
            if let Some(name) = &preset {
                print_preset(name)?;
            }
            info(cli.adapter.as_deref(), all)?;
            match preset {
                Some(name) if measure_step => measure(cli.adapter.as_deref(), &name, profile),
                _ => Ok(()),
            }
        }
        Command::Train(args) => train(cli.adapter.as_deref(), args),
        Command::Eval {
            run_dir,
            checkpoint,
            random,
            greedy,
            env,
            episodes,
            seed,
            json,
            crafter_assets,
        } => eval(
            cli.adapter.as_deref(),
            run_dir,
            checkpoint,
            random,
            greedy,
            env,
            episodes,
            seed,
            json,
            crafter_assets,
        ),
        Command::Plot {
            run_dir,
            out,
            learning,
        } => {
            let out = match (out, &run_dir[..]) {
                (Some(o), _) => o,
                (None, [one]) => one.join("curves.png"),
                (None, _) => {
                    return Err(emerald_wgpu::Error::Invalid(
                        "plot: give --out FILE.png to overlay several runs".into(),
                    ));
                }
            };
            if learning {
                emerald_wgpu::trainer::plot_learning(&run_dir, &out)?;
            } else {
                emerald_wgpu::trainer::plot(&run_dir, &out)?;
            }
            println!("{}", out.display());
            Ok(())
        }
        Command::Dream {
            run_dir,
            checkpoint,
            out,
            context,
            horizon,
            seed,
            crafter_assets,
        } => {
            use emerald_wgpu::trainer::checkpoint as ck;
            let file = checkpoint_file(
                checkpoint,
                run_dir,
                "dream needs --checkpoint FILE or --run-dir DIR",
            )?;
            let gpu = Gpu::from_arg(cli.adapter.as_deref())?;
            let (cfg, agent) = ck::load_agent(&gpu, &file)?;
            let maker = EnvMaker::new(EnvSpec::parse(&cfg.env)?, crafter_assets.as_deref())?;
            let (n, d) =
                emerald_wgpu::trainer::dream(&agent, &cfg, seed, context, horizon, &out, &maker)?;
            println!(
                "{}: {n} real frames (top), {context} reconstructed and {d} imagined (bottom)",
                out.display()
            );
            Ok(())
        }
        Command::Selftest { only, json } => {
            cli::selftest::run(cli.adapter.as_deref(), &only, json.as_deref())
        }
        Command::Bench {
            parts,
            preset,
            starts,
            quick,
            json,
            crafter_assets,
            no_baselines,
        } => cli::bench::run(
            cli.adapter.as_deref(),
            cli::bench::Args {
                parts,
                preset: &preset,
                starts,
                json: json.as_deref(),
                quick,
                crafter_assets: crafter_assets.as_deref(),
                baselines: !no_baselines,
            },
        ),
        Command::Kernels { tune, clear_cache } => {
            cli::kernels::run(cli.adapter.as_deref(), tune, clear_cache)
        }
        Command::Crafter {
            seed,
            steps,
            envs,
            threads,
            length,
            crafter_assets,
        } => crafter(
            seed,
            steps,
            envs,
            threads,
            length,
            crafter_assets.as_deref(),
        ),
    }
}

/// `--checkpoint FILE`, else the checkpoint of `--run-dir DIR`, else the error `missing`.
fn checkpoint_file(
    checkpoint: Option<std::path::PathBuf>,
    run_dir: Option<std::path::PathBuf>,
    missing: &str,
) -> emerald_wgpu::Result<std::path::PathBuf> {
    match (checkpoint, run_dir) {
        (Some(f), _) => Ok(f),
        (None, Some(d)) => Ok(emerald_wgpu::trainer::checkpoint::path(&d)),
        (None, None) => Err(emerald_wgpu::Error::Invalid(missing.into())),
    }
}

#[derive(clap::Args)]
struct TrainArgs {
    /// Environment: crafter (the native Rust port, default), crafter-py (stock crafter
    /// 1.8.3 in Python workers), atari:GAME (one of the 26 Atari 100k games, e.g.
    /// atari:Breakout, through ALE) or a learning task with a known optimum: identity,
    /// catch, memory (use --preset learn). Python envs set up their venv on first use
    /// ($EMERALD_VENV, default ~/.cache/emerald-wgpu/venv).
    #[arg(long)]
    env: Option<String>,
    /// auto (learn for the learning tasks, else paper on a discrete GPU and small
    /// elsewhere), paper, small, tiny or learn.
    #[arg(long, default_value = "auto")]
    preset: String,
    /// Environment frames in total (overrides the preset's).
    #[arg(long)]
    steps: Option<u64>,
    /// Seed of the environments, initialisation and every random draw.
    #[arg(long)]
    seed: Option<u64>,
    /// Run directory: config.toml, checkpoints, replay.bin, metrics.jsonl, episodes.jsonl
    /// (default: runs/<env>-<preset>-seed<seed>).
    #[arg(long, value_name = "DIR")]
    run_dir: Option<std::path::PathBuf>,
    /// Continue the run in --run-dir from its checkpoint.
    #[arg(long)]
    resume: bool,
    /// A configuration file (the format of a run's config.toml).
    #[arg(long, value_name = "FILE.toml")]
    config: Option<std::path::PathBuf>,
    /// Override one value, e.g. --set agent.horizon=15 --set envs=8 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// The `assets` folder of the crafter 1.8.3 Python package (see `crafter --help`).
    #[arg(long, value_name = "DIR")]
    crafter_assets: Option<std::path::PathBuf>,
    /// No progress line.
    #[arg(long)]
    quiet: bool,
}

fn parse_sets(set: &[String]) -> emerald_wgpu::Result<Vec<(String, String)>> {
    set.iter()
        .map(|kv| {
            kv.split_once('=')
                .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
                .ok_or_else(|| {
                    emerald_wgpu::Error::Invalid(format!(
                        "--set {kv}: expected KEY=VALUE, e.g. --set agent.horizon=15"
                    ))
                })
        })
        .collect()
}

fn train(adapter: Option<&str>, a: TrainArgs) -> emerald_wgpu::Result<()> {
    use emerald_wgpu::Error;
    use emerald_wgpu::trainer::{PRESETS, TrainConfig, Trainer, auto_preset};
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
    let mut t = Trainer::create(cfg, gpu, &dir, a.crafter_assets.as_deref())?;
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

#[allow(clippy::too_many_arguments)]
fn eval(
    adapter: Option<&str>,
    run_dir: Option<std::path::PathBuf>,
    checkpoint: Option<std::path::PathBuf>,
    random: bool,
    greedy: bool,
    env: Option<String>,
    episodes: usize,
    seed: u64,
    json: Option<std::path::PathBuf>,
    assets: Option<std::path::PathBuf>,
) -> emerald_wgpu::Result<()> {
    use emerald_wgpu::Error;
    use emerald_wgpu::trainer::{
        EvalPolicy, TrainConfig, checkpoint as ck, evaluate, evaluate_random,
    };
    if episodes == 0 {
        return Err(Error::Invalid("--episodes must be at least 1".into()));
    }
    let mut policy = "uniform random".to_string();
    let report = if random {
        let spec = EnvSpec::parse(env.as_deref().unwrap_or("crafter"))?;
        let maker = EnvMaker::new(spec, assets.as_deref())?;
        let mut cfg = TrainConfig::preset("small")?;
        cfg.env = spec.name();
        evaluate_random(&cfg, &maker, episodes, seed)?
    } else {
        let file = checkpoint_file(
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
        evaluate(&agent, &cfg, &maker, episodes, seed, act)?
    };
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

fn crafter(
    seed: u64,
    steps: u64,
    envs: usize,
    threads: Option<usize>,
    length: u64,
    assets: Option<&std::path::Path>,
) -> emerald_wgpu::Result<()> {
    use emerald_wgpu::envs::VecEnv;
    use emerald_wgpu::envs::crafter::{assets::Textures, data, rng::Mt19937};
    use std::sync::Arc;
    if envs == 0 {
        return Err(emerald_wgpu::Error::Invalid(
            "--envs must be at least 1".into(),
        ));
    }
    let tex = Arc::new(Textures::find(assets).map_err(emerald_wgpu::Error::Invalid)?);
    let threads = threads.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let length = (length > 0).then_some(length);
    let list = emerald_wgpu::envs::make::native_crafters(&tex, seed, envs, length);
    let mut vec = VecEnv::new(list, threads)?;
    println!("textures: {}", tex.dir.display());
    println!(
        "{envs} env(s) on {} thread(s), seed {seed}, {steps} steps",
        threads.min(envs)
    );
    vec.reset()?;
    let mut policy = Mt19937::new(seed as u32);
    let mut unlocked_eps = [0u64; data::NUM_ACHIEVEMENTS];
    let (mut episodes, mut ep_len_sum, mut ret_sum) = (0u64, 0u64, 0.0f64);
    let mut cur_len = vec![0u64; envs];
    let mut cur_ret = vec![0.0f64; envs];
    let t0 = std::time::Instant::now();
    let mut done_steps = 0u64;
    let mut next_report = 1.0;
    while done_steps < steps {
        let actions: Vec<usize> = (0..envs).map(|_| policy.randint(17) as usize).collect();
        for (i, s) in vec.step(&actions)?.into_iter().enumerate() {
            cur_len[i] += 1;
            cur_ret[i] += s.reward;
            if s.done {
                episodes += 1;
                ep_len_sum += cur_len[i];
                ret_sum += cur_ret[i];
                for (a, &c) in s.info.achievements.iter().enumerate() {
                    unlocked_eps[a] += (c > 0) as u64;
                }
                cur_len[i] = 0;
                cur_ret[i] = 0.0;
            }
        }
        done_steps += envs as u64;
        let secs = t0.elapsed().as_secs_f64();
        if secs >= next_report {
            eprintln!(
                "  {done_steps} steps, {episodes} episodes, {:.0} steps/s",
                done_steps as f64 / secs
            );
            next_report += 1.0;
        }
    }
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "{done_steps} steps in {secs:.2} s: {:.0} steps/s (resets included)",
        done_steps as f64 / secs
    );
    if episodes > 0 {
        let rates: Vec<f64> = unlocked_eps
            .iter()
            .map(|&u| 100.0 * u as f64 / episodes as f64)
            .collect();
        let score =
            (rates.iter().map(|r| (1.0 + r).ln()).sum::<f64>() / rates.len() as f64).exp() - 1.0;
        println!(
            "{episodes} episodes: mean length {:.1}, mean return {:.2}, Crafter score {score:.2} %",
            ep_len_sum as f64 / episodes as f64,
            ret_sum / episodes as f64
        );
        for (name, r) in data::ACHIEVEMENT_NAMES.iter().zip(&rates) {
            if *r > 0.0 {
                println!("  {name:<20} {r:6.2} %");
            }
        }
    }
    Ok(())
}

fn print_preset(name: &str) -> emerald_wgpu::Result<()> {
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

fn preset_config(name: &str) -> emerald_wgpu::Result<emerald_wgpu::model::WmConfig> {
    use emerald_wgpu::model::WmConfig;
    match name {
        "paper" => Ok(WmConfig::paper()),
        "tiny" => Ok(WmConfig::tiny()),
        "cpu" => Ok(WmConfig::cpu()),
        other => Err(emerald_wgpu::Error::Invalid(format!(
            "unknown preset `{other}`; use paper, cpu or tiny"
        ))),
    }
}

/// One world-model step at B 16, T 64 on the adapter: time and the pool's peak bytes.
fn measure(adapter: Option<&str>, name: &str, profile: bool) -> emerald_wgpu::Result<()> {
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
