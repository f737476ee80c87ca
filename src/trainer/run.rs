//! The training loop: N environments acting through the world model's cached transformer
//! step and the actor, a replay of every frame, one agent update every `frames_per_update`
//! frames after the prefill, progress on the terminal, `metrics.jsonl` and `episodes.jsonl`
//! in the run directory, checkpoints every `checkpoint_every` updates and on Ctrl-C.

use super::acting::{FRAME, frames_tensor, observe, one_hot_host, policy_actions};
use super::checkpoint;
use super::config::TrainConfig;
use super::eta::{RATE_WINDOW_S, RecentRate, format_eta};
use super::state::{Counters, EnvTrack, Trainer};
use crate::agent::Agent;
use crate::engine::{Gpu, rng};
use crate::envs::crafter::data;
use crate::envs::{EnvMaker, EnvSpec};
use crate::error::{Error, Result};
use crate::model::Batch;
use crate::replay::{HostBatch, Replay, Step};
use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// Updates in a row with a non-finite loss or gradient after which the run stops.
const MAX_BAD_UPDATES: u32 = 3;

/// What `run` reports when it ends.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainSummary {
    pub env_frames: u64,
    pub updates: u64,
    pub episodes: u64,
    pub interrupted: bool,
}

/// A host batch as the world model's tensors (B, T, …): the frames scaled to [−0.5, 0.5],
/// the actions one-hot. The training loop's (and the learning tests') one way from a replay
/// sample to `WorldModel::train_step`.
pub fn batch_tensors(g: &Gpu, hb: &HostBatch, b: usize, t: usize, actions: usize) -> Result<Batch> {
    Ok(Batch {
        obs: frames_tensor(g, &hb.obs, &[b, t])?,
        actions: g.upload(
            "actions",
            &[b, t, actions],
            &one_hot_host(&hb.actions, actions),
        )?,
        rewards: g.upload("rewards", &[b, t], &hb.rewards)?,
        continues: g.upload("continues", &[b, t], &hb.continues)?,
        is_first: g.upload("is_first", &[b, t], &hb.is_first)?,
    })
}

/// Ctrl-C asks the loop to checkpoint and stop.
static STOP: AtomicBool = AtomicBool::new(false);

fn install_ctrlc() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = ctrlc::set_handler(|| STOP.store(true, Ordering::SeqCst));
    });
}

impl Trainer {
    /// A fresh run in `run_dir` (created; it must not hold a run already) on `cfg.env`
    /// (`crafter_assets`: the native Crafter's textures, else found in the venv).
    pub fn create(
        cfg: TrainConfig,
        gpu: Gpu,
        run_dir: &Path,
        crafter_assets: Option<&Path>,
    ) -> Result<Trainer> {
        cfg.validate()?;
        let maker = EnvMaker::new(EnvSpec::parse(&cfg.env)?, crafter_assets)?;
        std::fs::create_dir_all(run_dir).map_err(|e| {
            Error::Invalid(format!(
                "cannot create the run directory {}: {e}",
                run_dir.display()
            ))
        })?;
        // One trainer per run directory, before anything in it is written.
        let lock = crate::files::lock_dir(run_dir)?;
        if checkpoint::path(run_dir).exists() {
            return Err(Error::Invalid(format!(
                "{} already holds a run; pass --resume to continue it or choose another --run-dir",
                run_dir.display()
            )));
        }
        let config_file = run_dir.join("config.toml");
        let write_config = |text: String| {
            crate::files::write_atomic(&config_file, text.as_bytes()).map_err(|e| {
                crate::files::write_error("writing", &config_file, text.len() as u64, &e)
            })
        };
        write_config(cfg.to_toml())?;
        let mut t = Self::build(cfg, gpu, run_dir, maker, lock)?;
        // Again, now with the env's action count.
        write_config(t.cfg.to_toml())?;
        t.envs.reset()?;
        Ok(t)
    }

    fn build(
        mut cfg: TrainConfig,
        gpu: Gpu,
        run_dir: &Path,
        maker: EnvMaker,
        lock: crate::files::DirLock,
    ) -> Result<Trainer> {
        // The kernel variants: the run's recorded ones (resume, or `--set kernels=…`), the
        // rest decided now (tuned or by rule) and recorded with the run.
        for note in gpu.apply_recorded_kernels(&cfg.kernels)? {
            eprintln!(
                "kernels: {note}; this run may not reproduce its earlier updates bit for bit"
            );
        }
        cfg.kernels = gpu.kernel_choices()?;
        // The action count is the env's (Atari's minimal sets differ per game).
        let envs = maker.make(cfg.seed, cfg.envs, cfg.episode_limit())?;
        cfg.wm.actions = envs.num_actions();
        let agent = Agent::new(&gpu, cfg.wm.clone(), cfg.agent, cfg.seed)?;
        // Between two checkpoints a stream gets at most two frames per env step (a terminal
        // frame and the next episode's first).
        let per_env_steps =
            (cfg.checkpoint_every as usize * cfg.frames_per_update).div_ceil(cfg.envs);
        let slack = 2 * per_env_steps + 2 * cfg.envs + 4;
        let replay = Replay::create(
            &run_dir.join("replay.bin"),
            cfg.replay,
            cfg.envs,
            FRAME,
            cfg.batch,
            slack,
            cfg.seed,
        )?;
        let tracks = (0..cfg.envs)
            .map(|_| EnvTrack {
                episode: 1,
                actions: Vec::new(),
                action: 0,
                reward: 0.0,
                cont: true,
                first: true,
                ret: 0.0,
                len: 0,
            })
            .collect();
        Ok(Trainer {
            cfg,
            gpu,
            agent,
            replay,
            envs,
            maker,
            tracks,
            act: None,
            memory: None,
            counters: Counters {
                env_frames: 0,
                updates: 0,
                episodes: 0,
                frames_since_update: 0,
                bad_streak: 0,
                recent_returns: Vec::new(),
            },
            run_dir: run_dir.to_path_buf(),
            last: None,
            log_warned: std::cell::RefCell::new(Vec::new()),
            _lock: lock,
        })
    }

    /// Continues the run in `run_dir` from its checkpoint (configuration from its
    /// `config.toml`; `overrides` may only change `steps` and the logging intervals).
    pub fn resume(
        gpu: Gpu,
        run_dir: &Path,
        crafter_assets: Option<&Path>,
        overrides: &[(String, String)],
    ) -> Result<Trainer> {
        let text = std::fs::read_to_string(run_dir.join("config.toml")).map_err(|e| {
            Error::Invalid(format!(
                "--resume: no readable config.toml in {} ({e}); is it a run directory?",
                run_dir.display()
            ))
        })?;
        let mut cfg = TrainConfig::from_toml(&text, "small")?;
        for (k, v) in overrides {
            if ![
                "steps",
                "checkpoint_every",
                "eval_every",
                "eval_episodes",
                "log_every",
            ]
            .contains(&k.as_str())
            {
                return Err(Error::Invalid(format!(
                    "--resume keeps the run's configuration; `{k}` cannot change (steps, checkpoint_every, eval_every, eval_episodes and log_every can)"
                )));
            }
            cfg.set(k, v)?;
        }
        cfg.validate()?;
        let maker = EnvMaker::new(EnvSpec::parse(&cfg.env)?, crafter_assets)?;
        // One trainer per run directory: a second `--resume` is refused before it builds
        // anything or touches the replay file.
        let lock = crate::files::lock_dir(run_dir)?;
        let mut t = Self::build(cfg, gpu, run_dir, maker, lock)?;
        checkpoint::load(&mut t)?;
        if t.maker.spec.is_python() {
            // Python envs cannot be rebuilt mid-episode (stock Crafter is not even
            // replayable): the run goes on with new episodes, flagged as starts.
            eprintln!(
                "{}: the episodes in progress at the checkpoint are cut; new ones start",
                t.cfg.env
            );
            t.envs.reset()?;
            for tr in &mut t.tracks {
                tr.actions.clear();
                (tr.action, tr.reward, tr.cont, tr.first) = (0, 0.0, true, true);
                (tr.ret, tr.len) = (0.0, 0);
            }
            t.act = None;
            return Ok(t);
        }
        let states: Vec<(u64, Vec<usize>)> = t
            .tracks
            .iter()
            .map(|tr| (tr.episode, tr.actions.iter().map(|&a| a as usize).collect()))
            .collect();
        t.envs.restore(&states)?;
        Ok(t)
    }

    /// Bytes one checkpoint of this run takes: the one on disk where there is one, else
    /// every parameter with its two Adam moments and the replay's scalars, plus 1 MiB.
    pub fn checkpoint_bytes(&self) -> u64 {
        if let Ok(m) = std::fs::metadata(checkpoint::path(&self.run_dir)) {
            return m.len();
        }
        let ag = &self.agent;
        let params: usize = [
            &ag.wm.params.group,
            &ag.ac.actor_params.group,
            &ag.ac.critic_params.group,
            &ag.ac.slow_params.group,
        ]
        .iter()
        .flat_map(|g| g.params().iter().map(|p| p.numel()))
        .sum();
        let slots = self.replay.file_bytes() / FRAME as u64;
        params as u64 * 12 + slots * 7 + (1 << 20)
    }

    /// Compares what the run still needs on disk — the replay's growth to its full size,
    /// two checkpoints and the one being written — with what the file system has: a
    /// warning with the figures when it will not fit, an error when not even one checkpoint
    /// fits or, with `strict` (`train --require-space`), when the run will not fit.
    pub fn check_disk(&self, strict: bool) -> Result<()> {
        use crate::error::human_bytes;
        let Some(free) = crate::files::free_space(&self.run_dir) else {
            return Ok(());
        };
        let ck = self.checkpoint_bytes();
        let existing: u64 = [
            checkpoint::path(&self.run_dir),
            self.run_dir.join("checkpoint.prev.safetensors"),
        ]
        .iter()
        .filter_map(|p| std::fs::metadata(p).ok())
        .map(|m| m.len())
        .sum();
        let grow = self.replay.bytes_to_grow();
        let needed = (grow + 3 * ck).saturating_sub(existing);
        let what = format!(
            "{} needs up to {} more on disk (the replay file growing to {}: {} more; checkpoints of {}: two kept, one being written) and its file system has {} free",
            self.run_dir.display(),
            human_bytes(needed),
            human_bytes(self.replay.file_bytes()),
            human_bytes(grow),
            human_bytes(ck),
            human_bytes(free)
        );
        // A checkpoint is written whole beside the last one before it replaces it.
        if free < ck {
            return Err(Error::Disk(format!(
                "{what}: not even one checkpoint fits. Free space or choose another --run-dir"
            )));
        }
        if free < needed {
            if strict {
                return Err(Error::Disk(format!(
                    "{what} (--require-space). Free space, lower --set replay=…, or drop --require-space to start anyway"
                )));
            }
            eprintln!(
                "warning: {what}; the run will stop with its last checkpoint intact when the disk fills (--require-space makes this an error)"
            );
        }
        Ok(())
    }

    /// The random stream of acting step `frame` (action draws, latent samples).
    fn act_stream(&self, tag: u32) -> u64 {
        rng::stream_id(self.counters.env_frames, 0x4000 | tag) ^ (1 << 60)
    }

    /// One step of every environment: record the frames on show, act, step.
    fn env_step(&mut self) -> Result<()> {
        let n = self.cfg.envs;
        // Room for every stream's frame first: a full disk stops the step before any of it.
        self.replay.reserve_step()?;
        for i in 0..n {
            let t = &self.tracks[i];
            self.replay.push(
                i,
                &Step {
                    obs: &self.envs.obs[i * FRAME..(i + 1) * FRAME],
                    action: t.action,
                    reward: t.reward,
                    cont: t.cont,
                    first: t.first,
                },
            )?;
        }
        let a_n = self.cfg.wm.actions;
        let prev_a: Vec<u8> = self.tracks.iter().map(|t| t.action).collect();
        let first: Vec<bool> = self.tracks.iter().map(|t| t.first).collect();
        let seed = self.cfg.seed;
        let state = observe(
            &self.agent,
            &self.envs.obs,
            &prev_a,
            &first,
            self.act.as_ref(),
            seed,
            self.act_stream(1),
        )?;
        let actions: Vec<usize> = if self.counters.env_frames < self.cfg.prefill as u64 {
            let key = rng::stream_key(seed, self.act_stream(2));
            (0..n)
                .map(|i| (rng::bits(key, i as u64) % a_n as u32) as usize)
                .collect()
        } else {
            policy_actions(
                &self.agent,
                &state,
                self.cfg.agent.unimix,
                seed,
                self.act_stream(3),
            )?
        };
        self.act = Some(state);
        let steps = self.envs.step(&actions)?;
        for (i, s) in steps.iter().enumerate() {
            let a = actions[i] as u8;
            let t = &mut self.tracks[i];
            t.actions.push(a);
            t.ret += s.reward;
            t.len += 1;
            if s.done {
                let cont = s.info.discount > 0.0;
                self.replay.push(
                    i,
                    &Step {
                        obs: &self.envs.last_obs[i * FRAME..(i + 1) * FRAME],
                        action: a,
                        reward: s.reward as f32,
                        cont,
                        first: false,
                    },
                )?;
                self.counters.episodes += 1;
                self.counters.recent_returns.push(t.ret);
                if self.counters.recent_returns.len() > 20 {
                    self.counters.recent_returns.remove(0);
                }
                let mut rec = serde_json::json!({
                    "env_frames": self.counters.env_frames,
                    "updates": self.counters.updates,
                    "env": i,
                    "return": t.ret,
                    "length": t.len,
                });
                if self.maker.spec.is_crafter() {
                    let unlocked: Vec<&str> = s
                        .info
                        .achievements
                        .iter()
                        .enumerate()
                        .filter(|(_, c)| **c > 0)
                        .map(|(k, _)| data::ACHIEVEMENT_NAMES[k])
                        .collect();
                    rec["achievements"] = serde_json::json!(unlocked);
                }
                if let Some(score) = s.info.raw_score {
                    rec["score"] = serde_json::json!(score);
                }
                log_line(
                    &self.run_dir,
                    &self.log_warned,
                    "episodes.jsonl",
                    &rec.to_string(),
                );
                t.episode += 1;
                t.actions.clear();
                t.ret = 0.0;
                t.len = 0;
                (t.action, t.reward, t.cont, t.first) = (0, 0.0, true, true);
            } else {
                (t.action, t.reward, t.cont, t.first) = (a, s.reward as f32, true, false);
            }
        }
        self.counters.env_frames += n as u64;
        self.counters.frames_since_update += n as u64;
        Ok(())
    }

    /// One agent update from a replay batch; returns false when the losses were not finite.
    fn update(&mut self) -> Result<bool> {
        let (b, t) = (self.cfg.batch, self.cfg.seq);
        if self.counters.updates == 0 && self.cfg.head_init == "prefill" {
            let (rewards, conts) = self.replay.held_scalars();
            self.agent.wm.init_head_biases(&rewards, &conts)?;
        }
        let hb = self.replay.sample(t)?;
        let batch = batch_tensors(&self.gpu, &hb, b, t, self.cfg.wm.actions)?;
        let (report, memory) = self.agent.train_step(
            &batch,
            self.memory.as_ref(),
            self.cfg.seed,
            self.counters.updates,
        )?;
        self.counters.updates += 1;
        self.counters.frames_since_update = 0;
        let w = &report.wm;
        let named = [
            ("world model total loss", w.total),
            ("reconstruction loss", w.rec),
            ("reward loss", w.rew),
            ("continue loss", w.con),
            ("dynamics KL loss", w.dyn_),
            ("representation KL loss", w.rep),
            ("MaskGIT KL loss", w.mask),
            ("world-model gradient", report.grad_norms[0]),
            ("actor loss", report.actor),
            ("critic loss", report.critic),
            ("actor gradient", report.grad_norms[1]),
            ("critic gradient", report.grad_norms[2]),
        ];
        // While the actor waits (`agent.actor_wait`) its figures (the last four) are NaN by
        // design.
        let checked = if report.actor_trained { 12 } else { 8 };
        let bad: Vec<&str> = named
            .iter()
            .take(checked)
            .filter(|(_, v)| !v.is_finite())
            .map(|(n, _)| *n)
            .collect();
        self.last = Some(report);
        if bad.is_empty() {
            self.memory = Some(memory);
            self.counters.bad_streak = 0;
            return Ok(true);
        }
        self.counters.bad_streak += 1;
        eprintln!(
            "\nupdate {}: non-finite {}; the optimizers skipped it ({} in a row)",
            self.counters.updates,
            bad.join(", "),
            self.counters.bad_streak
        );
        Ok(false)
    }

    fn log_metrics(&self, fps: f64, ups: f64) -> Result<()> {
        let Some(r) = &self.last else { return Ok(()) };
        let rr = &self.counters.recent_returns;
        let mean_ret = (!rr.is_empty()).then(|| rr.iter().sum::<f64>() / rr.len() as f64);
        let pool = self.gpu.pool_stats();
        let rec = serde_json::json!({
            "updates": self.counters.updates,
            "env_frames": self.counters.env_frames,
            "episodes": self.counters.episodes,
            "fps": fps,
            "updates_per_s": ups,
            "loss_wm": r.wm.total,
            "loss_rec": r.wm.rec,
            "loss_rew": r.wm.rew,
            "loss_con": r.wm.con,
            "loss_dyn": r.wm.dyn_,
            "loss_rep": r.wm.rep,
            "loss_mask": r.wm.mask,
            "loss_actor": r.actor,
            "loss_critic": r.critic,
            "entropy": r.entropy,
            // The policy's entropy as a fraction of the uniform policy's (DreamerV3's
            // `rand/`): a run whose policy does not move stays at 1.
            "entropy_fraction": r.entropy / (self.cfg.wm.actions as f32).ln(),
            "advantage_mean": r.adv_mean,
            "advantage_sd": r.adv_sd,
            "critic_error": r.critic_error,
            "reward_error": r.wm.rew_err,
            "imagined_return": r.ret,
            "imagined_reward": r.reward,
            "return_scale": r.scale,
            "grad_norm_wm": r.grad_norms[0],
            "grad_norm_actor": r.grad_norms[1],
            "grad_norm_critic": r.grad_norms[2],
            "episode_return_recent": mean_ret,
            // Memory, to see a leak in a long run (tools/soak.sh reads these).
            "pool_live_bytes": pool.live_bytes,
            "pool_total_bytes": pool.total_bytes,
            "pool_buffers_created": pool.created + pool.staging_created,
            "rss_bytes": resident_bytes(),
        });
        self.log_line("metrics.jsonl", &rec.to_string());
        Ok(())
    }

    fn log_line(&self, name: &str, line: &str) {
        log_line(&self.run_dir, &self.log_warned, name, line);
    }

    /// Runs until `cfg.steps` environment frames (or Ctrl-C), checkpointing as configured.
    pub fn run(&mut self, quiet: bool) -> Result<TrainSummary> {
        install_ctrlc();
        STOP.store(false, Ordering::SeqCst);
        let t0 = Instant::now();
        let (f0, u0) = (self.counters.env_frames, self.counters.updates);
        let mut next_print = 0.0;
        let mut interrupted = false;
        // The progress line's rates: frames and updates over the last minutes of training,
        // measured from the first update (the prefill's random acting is not training speed).
        let mut recent_frames = RecentRate::new(RATE_WINDOW_S);
        let mut recent_updates = RecentRate::new(RATE_WINDOW_S);
        while self.counters.env_frames < self.cfg.steps {
            if STOP.load(Ordering::SeqCst) {
                interrupted = true;
                break;
            }
            if let Err(e) = self.env_step() {
                // The replay could not grow (a full disk): nothing of this step was
                // written, and the last checkpoint is what a resume continues from.
                if let Error::Disk(d) = &e {
                    return Err(Error::Disk(format!(
                        "{d}\ntraining stopped at {} frames; the checkpoint in {} ({} frames ago at most) is intact: free space, then `train --resume --run-dir {}` continues from it",
                        self.counters.env_frames,
                        self.run_dir.display(),
                        self.cfg.checkpoint_every as usize * self.cfg.frames_per_update,
                        self.run_dir.display()
                    )));
                }
                // An env that failed beyond its restart (a Python worker): keep what the
                // run has learned, then stop with the reason.
                checkpoint::save(self)?;
                return Err(Error::Invalid(format!(
                    "training stopped: {e}\nThe checkpoint in {} holds the run up to here; `--resume` continues it.",
                    self.run_dir.display()
                )));
            }
            let ready = self.counters.env_frames >= self.cfg.prefill as u64
                && self.replay.ready(self.cfg.seq)
                && self.counters.frames_since_update >= self.cfg.frames_per_update as u64;
            if !ready {
                let prefill = self.cfg.prefill as u64;
                let el = t0.elapsed().as_secs_f64();
                if !quiet && self.counters.env_frames < prefill && el >= next_print {
                    next_print = el + 1.0;
                    eprint!(
                        "\rprefill {}/{} frames (random actions, {:.0} fps) | ETA after the prefill   ",
                        self.counters.env_frames,
                        prefill,
                        (self.counters.env_frames - f0) as f64 / el.max(1e-9)
                    );
                    let _ = std::io::stderr().flush();
                }
                continue;
            }
            self.update()?;
            let el = t0.elapsed().as_secs_f64().max(1e-9);
            recent_frames.push(el, self.counters.env_frames);
            recent_updates.push(el, self.counters.updates);
            let fps = (self.counters.env_frames - f0) as f64 / el;
            let ups = (self.counters.updates - u0) as f64 / el;
            if self.counters.updates.is_multiple_of(self.cfg.log_every) {
                self.log_metrics(fps, ups)?;
            }
            if self.counters.bad_streak >= MAX_BAD_UPDATES {
                checkpoint::save(self)?;
                return Err(Error::Invalid(format!(
                    "training stopped: {MAX_BAD_UPDATES} updates in a row had non-finite losses or gradients (see above); the checkpoint in {} holds the parameters from before them. Lower the learning rates (--set agent.wm_lr=…) or check the data.",
                    self.run_dir.display()
                )));
            }
            if self
                .counters
                .updates
                .is_multiple_of(self.cfg.checkpoint_every)
            {
                checkpoint::save(self)?;
            }
            if self.cfg.eval_every > 0 && self.counters.updates.is_multiple_of(self.cfg.eval_every)
            {
                let rep = super::eval::evaluate(
                    &self.agent,
                    &self.cfg,
                    &self.maker,
                    self.cfg.eval_episodes,
                    self.cfg.seed + 1_000_000,
                    super::eval::EvalPolicy::Sample,
                )?;
                let mut j = rep.to_json();
                j["updates"] = serde_json::json!(self.counters.updates);
                j["env_frames"] = serde_json::json!(self.counters.env_frames);
                self.log_line("evals.jsonl", &j.to_string());
                // And a picture of what the world model sees and imagines at this point.
                let dreams = self.run_dir.join("dreams");
                std::fs::create_dir_all(&dreams).map_err(|e| {
                    Error::Invalid(format!("cannot create {}: {e}", dreams.display()))
                })?;
                // 16 frames observed, 32 imagined; half an episode each on the short tasks.
                let (context, horizon) = match self.maker.spec.task() {
                    Some(t) => {
                        let l = t.episode_length();
                        (l / 2, l - l / 2)
                    }
                    None => (16, 32),
                };
                // A picture that cannot be made (an episode shorter than its context) is
                // reported, never the end of the run.
                if let Err(e) = super::dream::dream(
                    &self.agent,
                    &self.cfg,
                    self.cfg.seed + 2_000_000,
                    context,
                    horizon,
                    &dreams.join(format!("dream-{:07}.png", self.counters.updates)),
                    &self.maker,
                ) {
                    eprintln!(
                        "\nupdate {}: no dream picture this time: {e}",
                        self.counters.updates
                    );
                }
                if !quiet {
                    eprintln!(
                        "\neval at {} updates: score {:.2} %, return {:.2}",
                        self.counters.updates, rep.score, rep.return_mean
                    );
                }
            }
            if !quiet && el >= next_print {
                next_print = el + 1.0;
                let r = self.last.as_ref();
                let rr = &self.counters.recent_returns;
                let left = self.cfg.steps.saturating_sub(self.counters.env_frames);
                let eta = match recent_frames.eta(left) {
                    Some(s) => format_eta(s),
                    None => "measuring".into(),
                };
                let rate = |r: &RecentRate| r.rate().map_or("…".into(), |v| format!("{v:.2}"));
                let ac = match r {
                    Some(r) if !r.actor_trained => {
                        format!("actor waits until update {}", self.cfg.agent.actor_wait)
                    }
                    _ => format!(
                        "actor {:.3} critic {:.2}",
                        r.map_or(f32::NAN, |r| r.actor),
                        r.map_or(f32::NAN, |r| r.critic)
                    ),
                };
                eprint!(
                    "\rframes {}/{} | {} fps | {} upd/s | wm {:.2} {} | return {} | ETA {}   ",
                    self.counters.env_frames,
                    self.cfg.steps,
                    rate(&recent_frames),
                    rate(&recent_updates),
                    r.map_or(f32::NAN, |r| r.wm.total),
                    ac,
                    if rr.is_empty() {
                        "–".to_string()
                    } else {
                        format!("{:.2}", rr.iter().sum::<f64>() / rr.len() as f64)
                    },
                    eta
                );
                let _ = std::io::stderr().flush();
            }
        }
        checkpoint::save(self)?;
        if !quiet {
            eprintln!();
        }
        Ok(TrainSummary {
            env_frames: self.counters.env_frames,
            updates: self.counters.updates,
            episodes: self.counters.episodes,
            interrupted,
        })
    }
}

/// The process's resident memory in bytes (`VmRSS` of `/proc/self/status`; None where
/// there is none).
fn resident_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: u64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    Some(kb * 1024)
}

/// Appends one line to a log file of the run directory.
pub(crate) fn append_line(path: &Path, line: &str) -> Result<()> {
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| Error::Invalid(format!("cannot write {}: {e}", path.display())))?;
    writeln!(f, "{line}")
        .map_err(|e| Error::Invalid(format!("cannot write {}: {e}", path.display())))
}

/// Appends a line to one of the run's logs; a write that fails (a full disk) is said once
/// per log and training goes on — the logs are not what a resume needs.
fn log_line(dir: &Path, warned: &std::cell::RefCell<Vec<String>>, name: &str, line: &str) {
    let path = dir.join(name);
    if let Err(e) = append_line(&path, line) {
        let mut warned = warned.borrow_mut();
        if !warned.iter().any(|w| w == name) {
            warned.push(name.to_string());
            eprintln!(
                "\nwarning: {e}; {name} misses lines from here while it cannot be written (training goes on, checkpoints are unaffected)"
            );
        }
    }
}
