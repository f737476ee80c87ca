//! Run checkpoints: one safetensors file (`checkpoint.safetensors` in the run directory)
//! holding every parameter group, the Adam moments, the return normaliser, the acting and
//! TBTT states and the replay's per-step scalars as tensors, and the counters, per-env
//! episode records and configuration as JSON/TOML in its metadata. The replay's frames stay
//! in `replay.bin` (flushed first). Written atomically: a temporary file, fsync, the current
//! checkpoint renamed to `checkpoint.prev.safetensors`, the temporary renamed into place.
//! Its contents are checked on load: a CRC-32 of every tensor (name, dtype, shape and bytes)
//! and of the state and configuration records sits in the metadata (`checksums`), so bytes
//! that flip on disk are refused, as a truncation is, not loaded.

use super::state::{Counters, EnvTrack, Trainer};
use crate::engine::Tensor;
use crate::error::{Error, Result};
use crate::model::{ActState, Memory};
use crate::nn::{BlockKv, Params};
use crate::replay::ReplayState;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};

const FORMAT: &str = "emerald-wgpu run checkpoint 2";
/// Checkpoints written before the checksums: still read, with a note that nothing checks them.
const FORMAT_UNCHECKED: &str = "emerald-wgpu run checkpoint 1";

/// The `checksums` metadata record: CRC-32 of each tensor and of the two text records.
#[derive(Serialize, Deserialize)]
struct Checksums {
    tensors: BTreeMap<String, u32>,
    state: u32,
    config: u32,
}

/// CRC-32 of one tensor as the file stores it: its name, dtype and shape as well as its bytes,
/// so a flip in any of them shows.
fn tensor_crc(name: &str, dtype: Dtype, shape: &[usize], data: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(name.as_bytes());
    h.update(&[0]);
    h.update(format!("{dtype:?}").as_bytes());
    h.update(&[0]);
    for &d in shape {
        h.update(&(d as u64).to_le_bytes());
    }
    h.update(data);
    h.finalize()
}

pub fn path(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoint.safetensors")
}

fn prev_path(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoint.prev.safetensors")
}

#[derive(Serialize, Deserialize)]
struct State {
    counters: Counters,
    tracks: Vec<EnvTrack>,
    adam_steps: Vec<u64>,
    written: Vec<u64>,
    slots: Vec<Option<(usize, u64)>>,
    draws: u64,
    has_act: bool,
    has_memory: bool,
}

enum Data {
    F32(Vec<f32>),
    U8(Vec<u8>),
}

struct Writer {
    items: Vec<(String, Vec<usize>, Data)>,
}

impl Writer {
    fn tensor(&mut self, name: &str, t: &Tensor) -> Result<()> {
        self.items
            .push((name.to_string(), t.shape().to_vec(), Data::F32(t.to_vec()?)));
        Ok(())
    }
    fn params(&mut self, prefix: &str, p: &Params) -> Result<()> {
        for t in p.group.params() {
            self.tensor(&format!("{prefix}/{}", t.name()), t)?;
        }
        for (i, (m, v)) in p.group.moments().into_iter().enumerate() {
            self.tensor(&format!("opt/{prefix}/m{i}"), m)?;
            self.tensor(&format!("opt/{prefix}/v{i}"), v)?;
        }
        Ok(())
    }
    fn memory(&mut self, prefix: &str, m: &Memory) -> Result<()> {
        for (i, b) in m.blocks.iter().enumerate() {
            self.tensor(&format!("{prefix}/k{i}"), &b.k)?;
            self.tensor(&format!("{prefix}/v{i}"), &b.v)?;
        }
        self.tensor(&format!("{prefix}/flags"), &m.flags)?;
        if let Some(z) = &m.last_z {
            self.tensor(&format!("{prefix}/last_z"), z)?;
        }
        Ok(())
    }
}

/// Writes the trainer's checkpoint (see the module docs).
pub fn save(t: &Trainer) -> Result<()> {
    t.replay.flush()?;
    let mut w = Writer { items: Vec::new() };
    let ag = &t.agent;
    w.params("wm", &ag.wm.params)?;
    w.params("actor", &ag.ac.actor_params)?;
    w.params("critic", &ag.ac.critic_params)?;
    w.params("slow", &ag.ac.slow_params)?;
    w.tensor("retnorm", &ag.ac.retnorm)?;
    if let Some(a) = &t.act {
        w.tensor("act/z", &a.z)?;
        w.tensor("act/h", &a.h)?;
        w.memory("act/mem", &a.memory)?;
    }
    if let Some(m) = &t.memory {
        w.memory("tbtt", m)?;
    }
    let rs = t.replay.state();
    let n = rs.actions.len();
    w.items
        .push(("replay/actions".into(), vec![n], Data::U8(rs.actions)));
    w.items
        .push(("replay/rewards".into(), vec![n], Data::F32(rs.rewards)));
    w.items
        .push(("replay/conts".into(), vec![n], Data::U8(rs.conts)));
    w.items
        .push(("replay/firsts".into(), vec![n], Data::U8(rs.firsts)));
    let state = State {
        counters: t.counters.clone(),
        tracks: t.tracks.clone(),
        adam_steps: vec![
            ag.wm.params.group.steps(),
            ag.ac.actor_params.group.steps(),
            ag.ac.critic_params.group.steps(),
        ],
        written: rs.written,
        slots: rs.slots,
        draws: rs.draws,
        has_act: t.act.is_some(),
        has_memory: t.memory.is_some(),
    };
    let mut meta = HashMap::new();
    meta.insert("format".to_string(), FORMAT.to_string());
    meta.insert(
        "state".to_string(),
        serde_json::to_string(&state)
            .map_err(|e| Error::Invalid(format!("checkpoint state: {e}")))?,
    );
    meta.insert("config".to_string(), t.cfg.to_toml());
    let mut sums = Checksums {
        tensors: BTreeMap::new(),
        state: crc32fast::hash(meta["state"].as_bytes()),
        config: crc32fast::hash(meta["config"].as_bytes()),
    };
    let views: Vec<(String, TensorView<'_>)> = w
        .items
        .iter()
        .map(|(name, shape, d)| {
            let (dt, bytes): (Dtype, &[u8]) = match d {
                Data::F32(v) => (Dtype::F32, bytemuck::cast_slice(v)),
                Data::U8(v) => (Dtype::U8, v),
            };
            sums.tensors
                .insert(name.clone(), tensor_crc(name, dt, shape, bytes));
            TensorView::new(dt, shape.clone(), bytes)
                .map(|v| (name.clone(), v))
                .map_err(|e| Error::Invalid(format!("checkpoint tensor `{name}`: {e}")))
        })
        .collect::<Result<_>>()?;
    meta.insert(
        "checksums".to_string(),
        serde_json::to_string(&sums)
            .map_err(|e| Error::Invalid(format!("checkpoint checksums: {e}")))?,
    );
    let bytes = safetensors::tensor::serialize(views, &Some(meta))
        .map_err(|e| Error::Invalid(format!("serialising the checkpoint: {e}")))?;
    let dir = &t.run_dir;
    let cur = path(dir);
    // What is still good when this write fails: the checkpoint in place, untouched.
    let kept = if cur.exists() {
        format!(
            "; the last checkpoint {} is intact, and `train --resume` continues from it once there is room",
            cur.display()
        )
    } else {
        String::new()
    };
    let io = |what: &str, e: std::io::Error| {
        Error::Invalid(format!(
            "checkpoint in {}: {what}: {e}{kept}",
            dir.display()
        ))
    };
    let tmp = dir.join("checkpoint.safetensors.tmp");
    let written = (|| -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        // The whole file's blocks first: a full disk fails here, before a byte is written.
        crate::files::reserve(&f, 0, bytes.len() as u64)?;
        f.write_all(&bytes)?;
        f.sync_all()
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        let why =
            crate::files::write_failure("writing the checkpoint", &tmp, bytes.len() as u64, &e);
        return Err(Error::Disk(format!("{why}{kept}")));
    }
    if cur.exists() {
        std::fs::rename(&cur, prev_path(dir))
            .map_err(|e| io("keeping the previous checkpoint", e))?;
    }
    std::fs::rename(&tmp, &cur).map_err(|e| io("renaming into place", e))?;
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// The tensors and metadata of a run checkpoint, or why it is not one: it must parse as
/// safetensors, name our format and match every checksum.
fn parse(bytes: &[u8]) -> std::result::Result<(SafeTensors<'_>, HashMap<String, String>), String> {
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| e.to_string())?;
    let st = SafeTensors::deserialize(bytes).map_err(|e| e.to_string())?;
    let meta = header.metadata().clone().unwrap_or_default();
    match meta.get("format").map(String::as_str) {
        Some(FORMAT) => {}
        Some(FORMAT_UNCHECKED) => {
            eprintln!(
                "note: this checkpoint predates checksums (format 1); its contents are not verified"
            );
            return Ok((st, meta));
        }
        _ => return Err("it is not an emerald-wgpu run checkpoint".into()),
    }
    let sums: Checksums = meta
        .get("checksums")
        .and_then(|s| serde_json::from_str(s).ok())
        .ok_or("its checksum record is missing or does not parse")?;
    for (key, want) in [("state", sums.state), ("config", sums.config)] {
        let text = meta.get(key).map(String::as_str).unwrap_or("");
        if crc32fast::hash(text.as_bytes()) != want {
            return Err(format!(
                "its {key} record does not match its checksum (the file changed after it was written)"
            ));
        }
    }
    let mut names = st.names();
    names.sort();
    if names.len() != sums.tensors.len() {
        return Err(format!(
            "it holds {} tensors, its checksum record {}",
            names.len(),
            sums.tensors.len()
        ));
    }
    for name in names {
        let v = st.tensor(name).map_err(|e| e.to_string())?;
        let got = tensor_crc(name, v.dtype(), v.shape(), v.data());
        if sums.tensors.get(name.as_str()) != Some(&got) {
            return Err(format!(
                "tensor `{name}` does not match its checksum (the file changed after it was written)"
            ));
        }
    }
    Ok((st, meta))
}

/// Checks a checkpoint's bytes (structure, format and every checksum) without loading them.
pub fn verify(bytes: &[u8]) -> Result<()> {
    parse(bytes)
        .map(|_| ())
        .map_err(|why| Error::Invalid(format!("checkpoint is corrupt or truncated: {why}")))
}

struct Reader<'a> {
    st: SafeTensors<'a>,
    file: PathBuf,
}

impl Reader<'_> {
    fn f32s(&self, name: &str, shape: Option<&[usize]>) -> Result<Vec<f32>> {
        let v = self.st.tensor(name).map_err(|_| {
            Error::Invalid(format!(
                "checkpoint {} lacks `{name}` (written by a different configuration or version?)",
                self.file.display()
            ))
        })?;
        if v.dtype() != Dtype::F32 || shape.is_some_and(|s| v.shape() != s) {
            return Err(Error::Invalid(format!(
                "checkpoint {}: `{name}` is {:?} {:?}, expected F32 {:?}",
                self.file.display(),
                v.dtype(),
                v.shape(),
                shape
            )));
        }
        Ok(v.data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect())
    }
    fn u8s(&self, name: &str) -> Result<Vec<u8>> {
        let v = self.st.tensor(name).map_err(|_| {
            Error::Invalid(format!("checkpoint {} lacks `{name}`", self.file.display()))
        })?;
        Ok(v.data().to_vec())
    }
    fn fill(&self, name: &str, t: &Tensor) -> Result<()> {
        t.overwrite(&self.f32s(name, Some(t.shape()))?)
    }
    fn params(&self, prefix: &str, p: &mut Params, steps: u64) -> Result<()> {
        for t in p.group.params() {
            self.fill(&format!("{prefix}/{}", t.name()), t)?;
        }
        for (i, (m, v)) in p.group.moments().into_iter().enumerate() {
            self.fill(&format!("opt/{prefix}/m{i}"), m)?;
            self.fill(&format!("opt/{prefix}/v{i}"), v)?;
        }
        p.group.set_steps(steps);
        Ok(())
    }
    fn new_tensor(&self, g: &crate::Gpu, name: &str) -> Result<Tensor> {
        let v = self.st.tensor(name).map_err(|_| {
            Error::Invalid(format!("checkpoint {} lacks `{name}`", self.file.display()))
        })?;
        let shape = v.shape().to_vec();
        g.upload(name, &shape, &self.f32s(name, None)?)
    }
    fn memory(&self, g: &crate::Gpu, prefix: &str, blocks: usize) -> Result<Memory> {
        let blocks = (0..blocks)
            .map(|i| {
                Ok(BlockKv {
                    k: self.new_tensor(g, &format!("{prefix}/k{i}"))?,
                    v: self.new_tensor(g, &format!("{prefix}/v{i}"))?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let last = format!("{prefix}/last_z");
        let last_z = if self.st.names().iter().any(|n| **n == last) {
            Some(self.new_tensor(g, &last)?)
        } else {
            None
        };
        Ok(Memory {
            blocks,
            flags: self.new_tensor(g, &format!("{prefix}/flags"))?,
            last_z,
        })
    }
}

/// Restores a freshly built trainer from its run directory's checkpoint. A checkpoint that
/// does not parse is refused, naming the previous one, which is left in place.
pub fn load(t: &mut Trainer) -> Result<()> {
    let dir = t.run_dir.clone();
    let file = path(&dir);
    let prev = prev_path(&dir);
    let hint = if prev.exists() {
        format!(
            " The previous checkpoint {} is kept; rename it to {} to resume from it.",
            prev.display(),
            file.display()
        )
    } else {
        String::new()
    };
    let bytes = std::fs::read(&file).map_err(|e| {
        Error::Invalid(format!(
            "--resume: cannot read {} ({e}).{hint}",
            file.display()
        ))
    })?;
    let refuse = |why: String| {
        Error::Invalid(format!(
            "checkpoint {} is corrupt or truncated: {why}.{hint}",
            file.display()
        ))
    };
    let (st, meta) = parse(&bytes).map_err(refuse)?;
    let state: State = serde_json::from_str(meta.get("state").map(String::as_str).unwrap_or(""))
        .map_err(|e| refuse(format!("its state record does not parse ({e})")))?;
    if state.tracks.len() != t.cfg.envs || state.adam_steps.len() != 3 {
        return Err(refuse(
            "its environment count does not match config.toml".into(),
        ));
    }
    let r = Reader {
        st,
        file: file.clone(),
    };
    let g = t.gpu.clone();
    let ag = &mut t.agent;
    r.params("wm", &mut ag.wm.params, state.adam_steps[0])?;
    r.params("actor", &mut ag.ac.actor_params, state.adam_steps[1])?;
    r.params("critic", &mut ag.ac.critic_params, state.adam_steps[2])?;
    r.params("slow", &mut ag.ac.slow_params, 0)?;
    r.fill("retnorm", &ag.ac.retnorm)?;
    let blocks = t.cfg.wm.blocks;
    t.act = if state.has_act {
        Some(ActState {
            z: r.new_tensor(&g, "act/z")?,
            h: r.new_tensor(&g, "act/h")?,
            memory: r.memory(&g, "act/mem", blocks)?,
        })
    } else {
        None
    };
    t.memory = if state.has_memory {
        Some(r.memory(&g, "tbtt", blocks)?)
    } else {
        None
    };
    t.replay.restore(ReplayState {
        actions: r.u8s("replay/actions")?,
        rewards: r.f32s("replay/rewards", None)?,
        conts: r.u8s("replay/conts")?,
        firsts: r.u8s("replay/firsts")?,
        written: state.written,
        slots: state.slots,
        draws: state.draws,
    })?;
    t.counters = state.counters;
    t.tracks = state.tracks;
    Ok(())
}

/// The configuration and agent (weights only) of a checkpoint file, for `eval`.
pub fn load_agent(
    gpu: &crate::Gpu,
    file: &Path,
) -> Result<(super::TrainConfig, crate::agent::Agent)> {
    let bytes = std::fs::read(file)
        .map_err(|e| Error::Invalid(format!("cannot read checkpoint {}: {e}", file.display())))?;
    // A run directory's checkpoint: name the one before it, as `load` does.
    let dir = file.parent().unwrap_or(Path::new("."));
    let prev = prev_path(dir);
    let hint = if file == path(dir) && prev.exists() {
        format!(
            " The previous checkpoint {} may still be whole.",
            prev.display()
        )
    } else {
        String::new()
    };
    let refuse = |why: String| {
        Error::Invalid(format!(
            "checkpoint {} is corrupt or truncated: {why}.{hint}",
            file.display()
        ))
    };
    let (st, meta) = parse(&bytes).map_err(refuse)?;
    let cfg = super::TrainConfig::from_toml(
        meta.get("config").map(String::as_str).unwrap_or(""),
        "small",
    )?;
    for note in gpu.apply_recorded_kernels(&cfg.kernels)? {
        eprintln!("kernels: {note}");
    }
    let mut agent = crate::agent::Agent::new(gpu, cfg.wm.clone(), cfg.agent, cfg.seed)?;
    let r = Reader {
        st,
        file: file.to_path_buf(),
    };
    for (prefix, p) in [
        ("wm", &mut agent.wm.params),
        ("actor", &mut agent.ac.actor_params),
        ("critic", &mut agent.ac.critic_params),
        ("slow", &mut agent.ac.slow_params),
    ] {
        for t in p.group.params() {
            r.fill(&format!("{prefix}/{}", t.name()), t)?;
        }
    }
    Ok((cfg, agent))
}
