//! Evaluation on Crafter (spec §8): episodes of the agent's policy (sampled, as when
//! training: EMERALD's evaluation mode is `[?]`; TWISTER takes the mode) or of a uniform
//! random policy; the score exp(mean_a ln(1 + s_a)) − 1 over the 22 achievements' success
//! rates s_a in percent, per-achievement rates, return and length statistics. On Atari:
//! the raw score and the human-normalised score against the paper's Random and Human.

use super::acting::{make_envs, mode_actions, observe, policy_actions};
use super::config::TrainConfig;
use super::video::{self, Gif};
use crate::agent::Agent;
use crate::engine::rng;
use crate::envs::atari::AtariGame;
use crate::envs::crafter::data;
use crate::envs::tasks::Task;
use crate::envs::{EnvMaker, EnvSpec};
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, PartialEq)]
pub struct EvalReport {
    pub episodes: usize,
    /// Crafter score in percent.
    pub score: f64,
    /// Success rate of each achievement in percent, in `ACHIEVEMENT_NAMES` order.
    pub success: [f64; data::NUM_ACHIEVEMENTS],
    pub return_mean: f64,
    pub return_sd: f64,
    /// Every episode's return, in the order the episodes ended.
    pub returns: Vec<f64>,
    pub length_mean: f64,
    pub length_sd: f64,
    /// Atari only: raw episode scores and their human-normalised mean.
    pub atari: Option<AtariScores>,
    /// The learning tasks: which one (its optimal and random returns come with it).
    pub task: Option<Task>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct AtariScores {
    pub game: &'static AtariGame,
    pub raw_mean: f64,
    pub raw_sd: f64,
    /// Human-normalised score of the mean raw score, in percent (paper's Random/Human).
    pub human_normalized: f64,
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (m, var.sqrt())
}

impl EvalReport {
    pub fn from_episodes(
        returns: &[f64],
        lengths: &[f64],
        unlocked: &[[bool; data::NUM_ACHIEVEMENTS]],
    ) -> EvalReport {
        let n = returns.len();
        let mut success = [0.0; data::NUM_ACHIEVEMENTS];
        for (a, s) in success.iter_mut().enumerate() {
            *s = 100.0 * unlocked.iter().filter(|u| u[a]).count() as f64 / n.max(1) as f64;
        }
        let score = (success.iter().map(|s| (1.0 + s).ln()).sum::<f64>() / success.len() as f64)
            .exp()
            - 1.0;
        let (return_mean, return_sd) = mean_sd(returns);
        let (length_mean, length_sd) = mean_sd(lengths);
        EvalReport {
            episodes: n,
            score,
            success,
            return_mean,
            return_sd,
            returns: returns.to_vec(),
            length_mean,
            length_sd,
            atari: None,
            task: None,
        }
    }

    /// Adds Atari's raw and human-normalised scores.
    pub fn with_atari(mut self, game: &'static AtariGame, raw: &[f64]) -> EvalReport {
        let (raw_mean, raw_sd) = mean_sd(raw);
        self.atari = Some(AtariScores {
            game,
            raw_mean,
            raw_sd,
            human_normalized: 100.0 * game.human_normalized(raw_mean),
        });
        self
    }

    /// The standard error of the mean return (sd / √episodes).
    pub fn return_se(&self) -> f64 {
        self.return_sd / (self.episodes.max(1) as f64).sqrt()
    }

    pub fn to_json(&self) -> serde_json::Value {
        if let Some(t) = self.task {
            return serde_json::json!({
                "episodes": self.episodes,
                "env": t.name(),
                "return_mean": self.return_mean,
                "return_sd": self.return_sd,
                "return_se": self.return_se(),
                "optimal": t.optimal_return(),
                "random_expected": t.random_return(),
                "fraction_of_optimal": self.return_mean / t.optimal_return(),
                "returns": self.returns,
                "length_mean": self.length_mean,
                "length_sd": self.length_sd,
            });
        }
        if let Some(a) = &self.atari {
            return serde_json::json!({
                "episodes": self.episodes,
                "game": a.game.name,
                "raw_score_mean": a.raw_mean,
                "raw_score_sd": a.raw_sd,
                "human_normalized_percent": a.human_normalized,
                "random_reference": a.game.random,
                "human_reference": a.game.human,
                "return_mean": self.return_mean,
                "return_sd": self.return_sd,
                "return_se": self.return_se(),
                "returns": self.returns,
                "length_mean": self.length_mean,
                "length_sd": self.length_sd,
            });
        }
        let per: serde_json::Map<String, serde_json::Value> = data::ACHIEVEMENT_NAMES
            .iter()
            .zip(self.success)
            .map(|(n, s)| (n.to_string(), serde_json::json!(s)))
            .collect();
        serde_json::json!({
            "episodes": self.episodes,
            "score": self.score,
            "return_mean": self.return_mean,
            "return_sd": self.return_sd,
            "return_se": self.return_se(),
            "returns": self.returns,
            "length_mean": self.length_mean,
            "length_sd": self.length_sd,
            "success": per,
        })
    }

    /// The terminal table.
    pub fn table(&self) -> String {
        if let Some(t) = self.task {
            return format!(
                "episodes {}\nenv      {}\nreturn   {:.3} ± {:.3} (sd; standard error {:.3})\noptimal  {} ({:.1} % of it); uniform random policy {}\nlength   {:.1} ± {:.1} (sd)\n",
                self.episodes,
                t.name(),
                self.return_mean,
                self.return_sd,
                self.return_se(),
                t.optimal_return(),
                100.0 * self.return_mean / t.optimal_return(),
                t.random_return(),
                self.length_mean,
                self.length_sd
            );
        }
        if let Some(a) = &self.atari {
            return format!(
                "episodes {}\ngame     {}\nscore    {:.1} ± {:.1} (sd, raw)\nhuman-normalised {:.1} % (paper's Random {} / Human {})\nlength   {:.1} ± {:.1} (sd, agent steps)\n",
                self.episodes,
                a.game.name,
                a.raw_mean,
                a.raw_sd,
                a.human_normalized,
                a.game.random,
                a.game.human,
                self.length_mean,
                self.length_sd
            );
        }
        let mut s = format!(
            "episodes {}\nscore    {:.2} %\nreturn   {:.2} ± {:.2} (sd; standard error {:.2})\nlength   {:.1} ± {:.1} (sd)\n\nachievement              success\n",
            self.episodes,
            self.score,
            self.return_mean,
            self.return_sd,
            self.return_se(),
            self.length_mean,
            self.length_sd
        );
        for (n, v) in data::ACHIEVEMENT_NAMES.iter().zip(self.success) {
            s.push_str(&format!("  {n:<22} {v:>6.2} %\n"));
        }
        s
    }
}

/// How an evaluated agent picks its action from the policy (spec §8: EMERALD's choice is
/// `[?]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EvalPolicy {
    /// A sample with the training unimix, as the agent acts when it collects data.
    Sample,
    /// The most likely action (TWISTER's evaluation).
    Mode,
}

/// Plays `episodes` episodes with the agent's policy on seeds `seed`, `seed + 1`, … of the
/// run's environment (up to 16 envs, each playing its share of the episodes in turn).
pub fn evaluate(
    agent: &Agent,
    cfg: &TrainConfig,
    maker: &EnvMaker,
    episodes: usize,
    seed: u64,
    policy: EvalPolicy,
) -> Result<EvalReport> {
    run_episodes(Some((agent, policy)), cfg, maker, episodes, seed, None)
}

/// Where and how many episodes `eval --video` writes as GIFs.
#[derive(Debug, Clone, Copy)]
pub struct Video<'a> {
    pub dir: &'a Path,
    /// Episodes written: the first ones of envs 0, 1, … in turn (episode id round·envs + env).
    pub episodes: usize,
}

/// `evaluate` (or, without an agent, `evaluate_random`) that also writes the first
/// `video.episodes` episodes as GIFs into `video.dir` (`episode-000.gif`, …); returns the
/// report and the files written.
pub fn evaluate_with_video(
    agent: Option<(&Agent, EvalPolicy)>,
    cfg: &TrainConfig,
    maker: &EnvMaker,
    episodes: usize,
    seed: u64,
    video: Video,
) -> Result<(EvalReport, Vec<PathBuf>)> {
    std::fs::create_dir_all(video.dir).map_err(|e| {
        Error::Invalid(format!(
            "--video {}: cannot create it: {e}",
            video.dir.display()
        ))
    })?;
    let mut written = Vec::new();
    let report = run_episodes(
        agent,
        cfg,
        maker,
        episodes,
        seed,
        Some((video, &mut written)),
    )?;
    Ok((report, written))
}

/// A uniform random policy's evaluation (the baseline of crafter.md §3.2).
pub fn evaluate_random(
    cfg: &TrainConfig,
    maker: &EnvMaker,
    episodes: usize,
    seed: u64,
) -> Result<EvalReport> {
    run_episodes(None, cfg, maker, episodes, seed, None)
}

fn run_episodes(
    agent: Option<(&Agent, EvalPolicy)>,
    cfg: &TrainConfig,
    maker: &EnvMaker,
    episodes: usize,
    seed: u64,
    mut video: Option<(Video, &mut Vec<PathBuf>)>,
) -> Result<EvalReport> {
    let n = episodes.clamp(1, 16);
    let mut quota: Vec<usize> = (0..n)
        .map(|i| episodes / n + usize::from(i < episodes % n))
        .collect();
    let mut envs = match agent {
        Some(_) => make_envs(maker, cfg, seed, n)?,
        // A random policy takes whatever actions the env has.
        None => maker.make(seed, n, cfg.episode_limit())?,
    };
    envs.reset()?;
    let a_n = envs.num_actions();
    let (mut returns, mut lengths, mut unlocked) = (Vec::new(), Vec::new(), Vec::new());
    let mut raw = Vec::new();
    let mut ret = vec![0.0f64; n];
    let mut len = vec![0u64; n];
    let mut prev_a = vec![0u8; n];
    let mut first = vec![true; n];
    let mut state = None;
    let mut step = 0u64;
    // The GIF being recorded per env (its episode id is round · n + env), and the
    // reward of the step that led to the current frame.
    let (fw, fh) = video::episode_frame_size();
    let mut round = vec![0usize; n];
    let mut gifs: Vec<Option<Gif>> = (0..n).map(|_| None).collect();
    let mut last_r = vec![0.0f64; n];
    let (video_dir, wanted) = match &video {
        Some((v, _)) => (v.dir, v.episodes.min(episodes)),
        None => (Path::new(""), 0),
    };
    while quota.iter().any(|&q| q > 0) {
        for i in 0..n {
            let id = round[i] * n + i;
            if id < wanted && quota[i] > 0 {
                let g = match &mut gifs[i] {
                    Some(g) => g,
                    slot => slot.insert(Gif::create(
                        &video::episode_path(video_dir, id),
                        fw,
                        fh,
                        10,
                    )?),
                };
                let obs = &envs.obs[i * video::FRAME_BYTES..(i + 1) * video::FRAME_BYTES];
                g.push(&video::episode_frame(obs, len[i], last_r[i], ret[i]))?;
            }
        }
        let actions: Vec<usize> = match agent {
            None => {
                let key = rng::stream_key(seed, 0xE7A1);
                (0..n)
                    .map(|i| (rng::bits(key, step * n as u64 + i as u64) % a_n as u32) as usize)
                    .collect()
            }
            Some((ag, policy)) => {
                let st = observe(
                    ag,
                    &envs.obs,
                    &prev_a,
                    &first,
                    state.as_ref(),
                    seed,
                    rng::stream_id(step, 0x3E01),
                )?;
                let a = match policy {
                    EvalPolicy::Sample => policy_actions(
                        ag,
                        &st,
                        cfg.agent.unimix,
                        seed,
                        rng::stream_id(step, 0x3E02),
                    )?,
                    EvalPolicy::Mode => mode_actions(ag, &st)?,
                };
                state = Some(st);
                a
            }
        };
        let steps = envs.step(&actions)?;
        for (i, s) in steps.iter().enumerate() {
            ret[i] += s.reward;
            len[i] += 1;
            last_r[i] = s.reward;
            prev_a[i] = actions[i] as u8;
            first[i] = false;
            if s.done {
                if quota[i] > 0 {
                    quota[i] -= 1;
                    returns.push(ret[i]);
                    lengths.push(len[i] as f64);
                    let mut u = [false; data::NUM_ACHIEVEMENTS];
                    for (k, &c) in s.info.achievements.iter().enumerate() {
                        u[k] = c > 0;
                    }
                    unlocked.push(u);
                    raw.push(s.info.raw_score.unwrap_or(ret[i]));
                }
                if let (Some(mut g), Some((_, written))) = (gifs[i].take(), video.as_mut()) {
                    // The episode's last frame, the one its final step led to (the env
                    // has reset to the next episode's first).
                    let last = &envs.last_obs[i * video::FRAME_BYTES..(i + 1) * video::FRAME_BYTES];
                    g.push(&video::episode_frame(last, len[i], s.reward, ret[i]))?;
                    written.push(g.finish()?);
                }
                round[i] += 1;
                ret[i] = 0.0;
                len[i] = 0;
                prev_a[i] = 0;
                last_r[i] = 0.0;
                first[i] = true;
            }
        }
        step += 1;
    }
    let report = EvalReport::from_episodes(&returns, &lengths, &unlocked);
    Ok(match maker.spec {
        EnvSpec::Atari(g) => report.with_atari(g, &raw),
        EnvSpec::Task(t) => EvalReport {
            task: Some(t),
            ..report
        },
        _ => report,
    })
}
