//! The replay buffer (spec emerald.md §8): one FIFO stream per environment, every length-T
//! window of a stream a sample, windows crossing episode boundaries (the `is_first` flags
//! reset and mask them), uniform sampling.
//!
//! Storage: the frames (12 KiB each at 64×64×3) live in a file-backed memory map
//! (`replay.bin` in the run directory), so the paper's 1 M frames (12 GiB) sit in the page
//! cache rather than in the process's memory and survive a crash for `--resume`; the
//! per-step scalars (action, reward, continue, is_first) are a few bytes each and stay in
//! memory (they are saved with each checkpoint).
//!
//! TBTT (spec §4.4, `[?]`): each of the B batch slots follows one stream. When the window
//! after its last one is already written, the slot continues there and the world model's
//! memory for that slot is handed on; otherwise the slot draws a fresh uniform window and
//! its first step is flagged `is_first`, which hides the memory and resets the transformer's
//! input, as a window without context.

use crate::engine::rng;
use crate::error::{Error, Result};
use memmap2::MmapMut;
use std::path::Path;

/// One step of one environment: its observation (H·W·3 bytes), the action that led to it,
/// the reward and continue (1 − done) received with it, and whether an episode starts here.
pub struct Step<'a> {
    pub obs: &'a [u8],
    pub action: u8,
    pub reward: f32,
    pub cont: bool,
    pub first: bool,
}

/// A sampled (B, T) batch on the host: observations (B·T·frame bytes) and per-step scalars.
pub struct HostBatch {
    pub obs: Vec<u8>,
    pub actions: Vec<u8>,
    pub rewards: Vec<f32>,
    pub continues: Vec<f32>,
    pub is_first: Vec<f32>,
    /// Per slot: whether it continues the previous batch's window (its memory is valid).
    pub continued: Vec<bool>,
}

/// Frames a stream reserves disk blocks for at a time (3 MiB at 64×64×3).
pub const RESERVE_CHUNK: usize = 256;

pub struct Replay {
    envs: usize,
    /// Steps of a stream that can be sampled (capacity / envs).
    per_env: usize,
    /// Slots of a stream's ring: `per_env` plus the slack (see `create`).
    ring: usize,
    frame: usize,
    frames: MmapMut,
    /// The mapped file, and per stream the ring slots whose disk blocks are reserved: a
    /// write into a sparse map on a full disk is SIGBUS, so blocks are reserved (a chunk at a
    /// time) before a stream first writes into them, where a full disk is an error.
    file: std::fs::File,
    path: std::path::PathBuf,
    reserved: Vec<usize>,
    actions: Vec<u8>,
    rewards: Vec<f32>,
    conts: Vec<u8>,
    firsts: Vec<u8>,
    /// Steps ever written per stream (the ring holds the last `per_env`).
    written: Vec<u64>,
    /// Per batch slot: (stream, start) of its last window.
    slots: Vec<Option<(usize, u64)>>,
    seed: u64,
    /// Draws made so far (the counter of the sampling stream).
    draws: u64,
}

/// The scalars and counters a checkpoint stores (the frames are in the mapped file).
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayState {
    pub actions: Vec<u8>,
    pub rewards: Vec<f32>,
    pub conts: Vec<u8>,
    pub firsts: Vec<u8>,
    pub written: Vec<u64>,
    pub slots: Vec<Option<(usize, u64)>>,
    pub draws: u64,
}

impl Replay {
    /// A buffer of `capacity` steps split evenly over `envs` streams, frames of
    /// `frame_bytes`, backed by the file `path` (created or resized; its old contents are
    /// only meaningful with a matching `restore`). Each stream's ring has `slack` slots more
    /// than it samples from, so the frames written after a checkpoint (at most `slack` per
    /// stream before the next one) never overwrite frames that checkpoint can still sample:
    /// a run resumed after a crash reads exactly what the uninterrupted run read.
    pub fn create(
        path: &Path,
        capacity: usize,
        envs: usize,
        frame_bytes: usize,
        batch: usize,
        slack: usize,
        seed: u64,
    ) -> Result<Replay> {
        if envs == 0 || capacity < envs || frame_bytes == 0 {
            return Err(Error::Invalid(format!(
                "replay: capacity {capacity} must hold at least one step per environment ({envs})"
            )));
        }
        let per_env = capacity / envs;
        let ring = per_env + slack;
        let bytes = (ring * envs * frame_bytes) as u64;
        let io = |what: &str, e: std::io::Error| {
            Error::Invalid(format!("replay file {}: {what}: {e}", path.display()))
        };
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)
            .map_err(|e| io("opening", e))?;
        file.set_len(bytes).map_err(|e| io("sizing", e))?;
        // SAFETY: the file is ours (in the run directory) and nothing else maps it; the map
        // lives as long as the buffer.
        let frames = unsafe { MmapMut::map_mut(&file) }.map_err(|e| io("mapping", e))?;
        let n = ring * envs;
        Ok(Replay {
            envs,
            per_env,
            ring,
            frame: frame_bytes,
            frames,
            file,
            path: path.to_path_buf(),
            reserved: vec![0; envs],
            actions: vec![0; n],
            rewards: vec![0.0; n],
            conts: vec![1; n],
            firsts: vec![0; n],
            written: vec![0; envs],
            slots: vec![None; batch],
            seed,
            draws: 0,
        })
    }

    pub fn envs(&self) -> usize {
        self.envs
    }

    /// Steps held now (over all streams).
    pub fn len(&self) -> usize {
        self.written
            .iter()
            .map(|&w| (w as usize).min(self.per_env))
            .sum()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The rewards and continues of every held step, stream by stream.
    pub fn held_scalars(&self) -> (Vec<f32>, Vec<f32>) {
        let (mut rewards, mut conts) = (Vec::new(), Vec::new());
        for e in 0..self.envs {
            let w = self.written[e];
            for s in w - w.min(self.per_env as u64)..w {
                let i = e * self.ring + (s as usize % self.ring);
                rewards.push(self.rewards[i]);
                conts.push(self.conts[i] as f32);
            }
        }
        (rewards, conts)
    }

    /// Bytes of the replay file when every ring slot is written.
    pub fn file_bytes(&self) -> u64 {
        (self.ring * self.envs * self.frame) as u64
    }

    /// Bytes of the replay file whose blocks are not reserved yet (what it still grows by).
    pub fn bytes_to_grow(&self) -> u64 {
        let done: usize = self.reserved.iter().sum();
        ((self.ring * self.envs - done) * self.frame) as u64
    }

    /// Reserves the disk blocks every stream's next step writes into (a chunk of
    /// `RESERVE_CHUNK` frames when a stream reaches unreserved slots): call before a step's
    /// pushes, so a full disk stops the step before any stream holds part of it.
    pub fn reserve_step(&mut self) -> Result<()> {
        for env in 0..self.envs {
            let need = (self.written[env] as usize + 1).min(self.ring);
            if self.reserved[env] >= need {
                continue;
            }
            let from = self.reserved[env];
            let to = (from + RESERVE_CHUNK).min(self.ring).max(need);
            let off = ((env * self.ring + from) * self.frame) as u64;
            let len = ((to - from) * self.frame) as u64;
            crate::files::reserve(&self.file, off, len).map_err(|e| {
                crate::files::write_error(
                    "the replay cannot grow: reserving room in",
                    &self.path,
                    len,
                    &e,
                )
            })?;
            self.reserved[env] = to;
        }
        Ok(())
    }

    /// Appends one step to stream `env`.
    pub fn push(&mut self, env: usize, step: &Step<'_>) -> Result<()> {
        if env >= self.envs || step.obs.len() != self.frame {
            return Err(Error::Invalid(format!(
                "replay push: env {env} of {}, frame of {} bytes (expected {})",
                self.envs,
                step.obs.len(),
                self.frame
            )));
        }
        if self.reserved[env] < (self.written[env] as usize + 1).min(self.ring) {
            self.reserve_step()?;
        }
        let i = env * self.ring + (self.written[env] as usize % self.ring);
        self.frames[i * self.frame..(i + 1) * self.frame].copy_from_slice(step.obs);
        self.actions[i] = step.action;
        self.rewards[i] = step.reward;
        self.conts[i] = step.cont as u8;
        self.firsts[i] = step.first as u8;
        self.written[env] += 1;
        Ok(())
    }

    /// Whether window [start, start + t) of stream `env` is held.
    fn holds(&self, env: usize, start: u64, t: usize) -> bool {
        let w = self.written[env];
        start + t as u64 <= w && start + (self.per_env as u64) >= w
    }

    /// A uniform draw in [0, n) from the sampling stream.
    fn draw(&mut self, n: u64) -> u64 {
        let key = rng::stream_key(self.seed, 0x5EED_5A11);
        let hi = rng::bits(key, 2 * self.draws) as u64;
        let lo = rng::bits(key, 2 * self.draws + 1) as u64;
        self.draws += 1;
        ((hi << 32) | lo) % n.max(1)
    }

    /// A uniform window of length t over all held windows of all streams.
    fn fresh(&mut self, t: usize) -> Option<(usize, u64)> {
        let counts: Vec<u64> = (0..self.envs)
            .map(|e| {
                let w = self.written[e];
                let held = w.min(self.per_env as u64);
                held.saturating_sub(t as u64 - 1)
            })
            .collect();
        let total: u64 = counts.iter().sum();
        if total == 0 {
            return None;
        }
        let mut k = self.draw(total);
        for (e, &c) in counts.iter().enumerate() {
            if k < c {
                let first = self.written[e] - self.written[e].min(self.per_env as u64);
                return Some((e, first + k));
            }
            k -= c;
        }
        None
    }

    /// Whether a (·, t) batch can be drawn.
    pub fn ready(&self, t: usize) -> bool {
        (0..self.envs).any(|e| self.written[e].min(self.per_env as u64) >= t as u64)
    }

    /// Samples one window of length t per slot (see the module docs for TBTT).
    pub fn sample(&mut self, t: usize) -> Result<HostBatch> {
        let b = self.slots.len();
        let mut out = HostBatch {
            obs: Vec::with_capacity(b * t * self.frame),
            actions: Vec::with_capacity(b * t),
            rewards: Vec::with_capacity(b * t),
            continues: Vec::with_capacity(b * t),
            is_first: Vec::with_capacity(b * t),
            continued: Vec::with_capacity(b),
        };
        for s in 0..b {
            let next = self.slots[s].map(|(e, start)| (e, start + t as u64));
            let (pick, continued) = match next {
                Some((e, start)) if self.holds(e, start, t) => ((e, start), true),
                _ => (
                    self.fresh(t).ok_or_else(|| {
                        Error::Invalid(format!("replay: no stream holds a window of {t} steps yet"))
                    })?,
                    false,
                ),
            };
            self.slots[s] = Some(pick);
            let (e, start) = pick;
            for k in 0..t {
                let i = e * self.ring + ((start + k as u64) as usize % self.ring);
                out.obs
                    .extend_from_slice(&self.frames[i * self.frame..(i + 1) * self.frame]);
                out.actions.push(self.actions[i]);
                out.rewards.push(self.rewards[i]);
                out.continues.push(self.conts[i] as f32);
                let first = self.firsts[i] != 0 || (k == 0 && !continued);
                out.is_first.push(first as u8 as f32);
            }
            out.continued.push(continued);
        }
        Ok(out)
    }

    /// Flushes the mapped frames to the file (before a checkpoint names them).
    pub fn flush(&self) -> Result<()> {
        self.frames
            .flush()
            .map_err(|e| Error::Invalid(format!("flushing the replay file: {e}")))
    }

    pub fn state(&self) -> ReplayState {
        ReplayState {
            actions: self.actions.clone(),
            rewards: self.rewards.clone(),
            conts: self.conts.clone(),
            firsts: self.firsts.clone(),
            written: self.written.clone(),
            slots: self.slots.clone(),
            draws: self.draws,
        }
    }

    /// Restores the scalars and counters saved by `state` (the frames are in the file).
    pub fn restore(&mut self, st: ReplayState) -> Result<()> {
        let n = self.ring * self.envs;
        if st.actions.len() != n
            || st.written.len() != self.envs
            || st.slots.len() != self.slots.len()
        {
            return Err(Error::Invalid(
                "replay state does not match this buffer's capacity, environments or batch".into(),
            ));
        }
        self.actions = st.actions;
        self.rewards = st.rewards;
        self.conts = st.conts;
        self.firsts = st.firsts;
        self.written = st.written;
        // Slots written before the checkpoint have their blocks; the rest are reserved as
        // the streams reach them.
        self.reserved = self
            .written
            .iter()
            .map(|&w| (w as usize).min(self.ring))
            .collect();
        self.slots = st.slots;
        self.draws = st.draws;
        Ok(())
    }
}
