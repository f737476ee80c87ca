//! `emerald-wgpu`: the command line.
//! The argument structs and the dispatch live here; each command's body is in `cli/`.

use clap::{Parser, Subcommand};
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
    Info(InfoArgs),
    /// Train EMERALD on Crafter, Atari or a learning task: acting, replay, world-model and actor-critic
    /// updates, progress, metrics.jsonl, checkpoints (every `checkpoint_every` updates and on
    /// Ctrl-C).
    Train(TrainArgs),
    /// Evaluate a trained agent (or a uniform random policy): return and length; on Crafter
    /// the score and per-achievement success rates, on Atari the human-normalised score,
    /// on the learning tasks the fraction of the optimal return.
    Eval(EvalArgs),
    /// Picture of real frames, their reconstructions and the world model's imagined
    /// continuation under the same actions (decoded), as a PNG and/or a GIF.
    Dream(DreamArgs),
    /// A window: play an environment yourself (Crafter by default, with the keys of its
    /// Python package's GUI), watch a run's agent play it (--agent), or act inside a run's
    /// world model (--dream); --record writes what the window shows as a GIF.
    Play(PlayArgs),
    /// PNG curves of one run or several overlaid: episode and eval returns against frames;
    /// losses and the actor-critic's diagnostics (entropy / uniform, advantage, return
    /// scale, critic and reward-head errors) against updates.
    Plot(PlotArgs),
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
        /// elsewhere), paper, small, tiny or learn.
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
        /// After each model part's figure, one more iteration with every dispatch waited
        /// alone: the kernels by time, with dispatches and ms per dispatch.
        #[arg(long)]
        profile: bool,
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
    Crafter(CrafterArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            match e {
                emerald_wgpu::Error::InUse(_) => {
                    ExitCode::from(emerald_wgpu::error::IN_USE_EXIT_CODE)
                }
                _ => ExitCode::FAILURE,
            }
        }
    }
}

fn run(cli: Cli) -> emerald_wgpu::Result<()> {
    let adapter = cli.adapter.as_deref();
    match cli.command {
        Command::Info(a) => cli::info::run(adapter, a),
        Command::Train(a) => cli::train::run(adapter, a),
        Command::Eval(a) => cli::eval::run(adapter, a),
        Command::Plot(a) => cli::plot::run(a),
        Command::Play(a) => cli::play::run(adapter, a),
        Command::Dream(a) => cli::dream::run(adapter, a),
        Command::Selftest { only, json } => cli::selftest::run(adapter, &only, json.as_deref()),
        Command::Bench {
            parts,
            preset,
            starts,
            quick,
            json,
            crafter_assets,
            no_baselines,
            profile,
        } => cli::bench::run(
            adapter,
            cli::bench::Args {
                parts,
                preset: &preset,
                starts,
                json: json.as_deref(),
                quick,
                crafter_assets: crafter_assets.as_deref(),
                baselines: !no_baselines,
                profile,
            },
        ),
        Command::Kernels { tune, clear_cache } => cli::kernels::run(adapter, tune, clear_cache),
        Command::Crafter(a) => cli::crafter::run(a),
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
    /// Refuse to start when the run (its replay file at full size, checkpoints) will not
    /// fit on the disk; without it that is a warning.
    #[arg(long)]
    require_space: bool,
}

#[derive(clap::Args)]
struct PlayArgs {
    /// The environment you play (as in `train`: crafter, crafter-py, atari:GAME, identity,
    /// catch, memory); --agent and --dream use their run's.
    #[arg(long)]
    env: Option<String>,
    /// A run directory whose agent plays (sampled actions; --greedy for its mode). Space
    /// pauses, `.` steps once while paused.
    #[arg(long, value_name = "RUN_DIR")]
    agent: Option<std::path::PathBuf>,
    /// A run directory inside whose world model you act: from a real frame of a fresh
    /// episode, each key is an action the model imagines; enter goes back to a real frame.
    #[arg(long, value_name = "RUN_DIR")]
    dream: Option<std::path::PathBuf>,
    /// With --agent: the policy's most likely action instead of a sample.
    #[arg(long, requires = "agent")]
    greedy: bool,
    /// Steps a second at the fixed rate: Crafter's (its GUI's 5) and Atari's, with noop when
    /// no key is held, and the agent's.
    #[arg(long, default_value_t = 5.0)]
    fps: f64,
    /// One step per key press instead of the fixed rate (always so for the learning tasks
    /// and in a dream).
    #[arg(long)]
    step_per_key: bool,
    /// Write what the window shows, one frame a step, to this GIF.
    #[arg(long, value_name = "FILE.gif")]
    record: Option<std::path::PathBuf>,
    /// Press these keys in turn instead of reading the keyboard, then exit: key names
    /// separated by spaces (`w w d space`, `d*3` for three presses; `enter`, `esc`).
    #[arg(long, value_name = "FILE")]
    script: Option<std::path::PathBuf>,
    /// Read the window back from the screen after every step into DIR/shot-NNNN.png (X11;
    /// for tests and screenshots).
    #[arg(long, value_name = "DIR")]
    screenshots: Option<std::path::PathBuf>,
    /// Seed of the environment.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Episode step limit when you play (Crafter's 10 000); 0 for none.
    #[arg(long, default_value_t = 10_000)]
    length: u64,
    #[arg(long, value_name = "DIR")]
    crafter_assets: Option<std::path::PathBuf>,
}

#[derive(clap::Args)]
struct InfoArgs {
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
}

#[derive(clap::Args)]
struct EvalArgs {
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
    /// Also write the first episodes as GIFs into this folder (episode-000.gif, …), each
    /// step's reward marked.
    #[arg(long, value_name = "DIR")]
    video: Option<std::path::PathBuf>,
    /// With --video: how many episodes to write.
    #[arg(long, value_name = "N", default_value_t = 4, requires = "video")]
    video_episodes: usize,
    #[arg(long, value_name = "DIR")]
    crafter_assets: Option<std::path::PathBuf>,
}

#[derive(clap::Args)]
struct DreamArgs {
    /// A run directory (its checkpoint.safetensors).
    #[arg(long, value_name = "DIR", conflicts_with = "checkpoint")]
    run_dir: Option<std::path::PathBuf>,
    /// A checkpoint file.
    #[arg(long, value_name = "FILE")]
    checkpoint: Option<std::path::PathBuf>,
    /// The picture: real frames above the model's, 16 a row.
    #[arg(long, value_name = "FILE.png", required_unless_present = "gif")]
    out: Option<std::path::PathBuf>,
    /// The dream as an animation: real and model side by side.
    #[arg(long, value_name = "FILE.gif")]
    gif: Option<std::path::PathBuf>,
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
}

#[derive(clap::Args)]
struct PlotArgs {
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
}

#[derive(clap::Args)]
struct CrafterArgs {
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
}
