//! `Gpu`: the device, the kernel cache, the buffer pool and the command recorder.
//!
//! Ops only *record* dispatches. Recorded dispatches are encoded into one command encoder,
//! consecutive dispatches sharing one compute pass, and submitted only at a sync point
//! (`sync`, a readback) or when the uniform arena of the batch is full.

use super::device::{self, AdapterChoice};
use super::kernels;
use super::params::{PARAMS_BYTES, Params};
use super::pool::{GpuBuffer, Pool, PoolStats};
use super::tape::TapeState;
use super::variants::{self, KERNELS_ENV, Selection, TunePolicy};
use crate::error::{Error, Result};
use std::cell::{Cell, RefCell};
use std::collections::HashMap;
use std::rc::Rc;
use std::sync::{Arc, Mutex};

/// Environment variable: `1` keeps naga's runtime bounds checks in every kernel.
pub const CHECKED_ENV: &str = "EMERALD_CHECKED_SHADERS";

/// Environment variable: a file to which every pipeline compiled is appended, one key a line
/// (`shader:entry:NAME=value…`); `tools/harvest-pipelines.sh` builds the translation test's
/// catalogue this way.
pub const PIPELINE_LOG_ENV: &str = "EMERALD_PIPELINE_LOG";

/// Environment variable: `1` makes a profile (`profile_start`) tell each kernel's dispatches
/// apart by their workgroup counts and first six parameter words (the shape), not only by
/// kernel.
pub const PROFILE_SHAPES_ENV: &str = "EMERALD_PROFILE_SHAPES";

/// Dispatches one batch can hold before it is submitted on its own.
const ARENA_SLOTS: usize = 8192;

struct Pipe {
    pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
}

enum Cmd {
    Dispatch {
        pipe: Rc<Pipe>,
        group: wgpu::BindGroup,
        groups: [u32; 3],
    },
    Copy {
        src: wgpu::Buffer,
        src_off: u64,
        dst: wgpu::Buffer,
        dst_off: u64,
        bytes: u64,
    },
}

/// A buffer bound to one binding of a dispatch: `size` bytes from `offset` (`None`: to the end).
pub(crate) struct Binding<'a> {
    pub buf: &'a GpuBuffer,
    pub offset: u64,
    pub size: Option<u64>,
}

#[derive(Default)]
struct Recorder {
    cmds: Vec<Cmd>,
    arena_words: Vec<u32>,
    slots: usize,
    dispatches_total: u64,
    submits_total: u64,
}

pub(crate) struct GpuInner {
    pub(crate) device: wgpu::Device,
    pub(crate) queue: wgpu::Queue,
    pub(crate) info: wgpu::AdapterInfo,
    pub(crate) limits: wgpu::Limits,
    pub(crate) features: wgpu::Features,
    checked: bool,
    pipeline_log: Option<std::path::PathBuf>,
    modules: RefCell<HashMap<&'static str, Rc<wgpu::ShaderModule>>>,
    pipes: RefCell<HashMap<String, Rc<Pipe>>>,
    pub(crate) pool: Pool,
    rec: RefCell<Recorder>,
    arena: wgpu::Buffer,
    /// Bumped at every submit; see `pool` for why uploads care.
    pub(crate) epoch: Cell<u64>,
    errors: Arc<Mutex<Vec<String>>>,
    pub(crate) tape: RefCell<TapeState>,
    /// Half-precision scopes and their parameters' f16 copies (`half`).
    pub(crate) half: RefCell<super::half::HalfState>,
    pub(crate) next_id: Cell<u64>,
    /// Per-kernel wall time while profiling (see `profile_start`).
    profile: RefCell<Option<HashMap<String, (u64, f64)>>>,
    /// `PROFILE_SHAPES_ENV`.
    profile_shapes: bool,
    /// The kernel variants decided on this device (`variants`, `tune`).
    pub(crate) selection: RefCell<Selection>,
}

/// Time spent in one kernel (shader file and entry point) while profiling.
#[derive(Debug, Clone, PartialEq)]
pub struct KernelTime {
    pub kernel: String,
    pub dispatches: u64,
    pub seconds: f64,
}

/// A handle to one device; cheap to clone, single-threaded.
#[derive(Clone)]
pub struct Gpu(pub(crate) Rc<GpuInner>);

/// Counters of recorded work (for benchmarks and the allocation tests).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExecStats {
    pub dispatches: u64,
    pub submits: u64,
}

impl Gpu {
    /// Opens the adapter chosen by `choice` (see [`AdapterChoice`]).
    pub fn new(choice: &AdapterChoice) -> Result<Gpu> {
        let instance = device::make_instance();
        let adapter = device::select_adapter(&instance, choice)?;
        let (device, queue) = device::open_device(&adapter)?;
        let errors: Arc<Mutex<Vec<String>>> = Arc::default();
        let sink = errors.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            if let Ok(mut v) = sink.lock() {
                v.push(e.to_string());
            }
        }));
        let limits = device.limits();
        let arena = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("params arena"),
            size: (ARENA_SLOTS * Self::slot_bytes(&limits)) as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let checked = std::env::var(CHECKED_ENV)
            .map(|v| v == "1")
            .unwrap_or(false);
        let info = adapter.get_info();
        let forced =
            variants::parse_choices(&std::env::var(KERNELS_ENV).unwrap_or_default(), KERNELS_ENV)?;
        let selection = Selection::new(
            info.device_type == wgpu::DeviceType::Cpu,
            TunePolicy::from_env()?,
            forced,
        );
        let gpu = Gpu(Rc::new(GpuInner {
            info,
            features: device.features(),
            limits,
            device,
            queue,
            checked,
            pipeline_log: std::env::var_os(PIPELINE_LOG_ENV)
                .filter(|v| !v.is_empty())
                .map(Into::into),
            modules: RefCell::default(),
            pipes: RefCell::default(),
            pool: Pool::new(),
            rec: RefCell::default(),
            arena,
            epoch: Cell::new(1),
            errors,
            tape: RefCell::default(),
            half: RefCell::default(),
            next_id: Cell::new(1),
            profile: RefCell::default(),
            profile_shapes: std::env::var(PROFILE_SHAPES_ENV).is_ok_and(|v| v == "1"),
            selection: RefCell::new(selection),
        }));
        // A forced variant this adapter cannot run is refused now, not at first use.
        gpu.check_forced()?;
        Ok(gpu)
    }

    /// `Gpu::new` with `--adapter`-style text (or `EMERALD_ADAPTER` when `None`).
    pub fn from_arg(arg: Option<&str>) -> Result<Gpu> {
        Gpu::new(&AdapterChoice::from_arg_or_env(arg))
    }

    fn slot_bytes(limits: &wgpu::Limits) -> usize {
        PARAMS_BYTES.max(limits.min_uniform_buffer_offset_alignment as usize)
    }

    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.0.info
    }
    pub fn limits(&self) -> &wgpu::Limits {
        &self.0.limits
    }
    pub fn features(&self) -> wgpu::Features {
        self.0.features
    }
    /// Whether kernels keep naga's bounds checks (`EMERALD_CHECKED_SHADERS=1`).
    pub fn checked_shaders(&self) -> bool {
        self.0.checked
    }
    pub fn pool_stats(&self) -> PoolStats {
        self.0.pool.stats()
    }
    pub fn exec_stats(&self) -> ExecStats {
        let r = self.0.rec.borrow();
        ExecStats {
            dispatches: r.dispatches_total,
            submits: r.submits_total,
        }
    }
    /// Returns every free pooled buffer to the driver.
    pub fn trim_pool(&self) {
        self.0.pool.trim();
    }

    /// Largest tensor size in bytes: one storage binding, and one buffer.
    pub fn max_tensor_bytes(&self) -> (u64, &'static str) {
        let l = &self.0.limits;
        if l.max_storage_buffer_binding_size <= l.max_buffer_size {
            (
                l.max_storage_buffer_binding_size,
                "max_storage_buffer_binding_size",
            )
        } else {
            (l.max_buffer_size, "max_buffer_size")
        }
    }

    pub(crate) fn fresh_id(&self) -> u64 {
        let id = self.0.next_id.get();
        self.0.next_id.set(id + 1);
        id
    }

    /// A pooled buffer for `numel` f32 values, refused with a clear error above the limits.
    pub(crate) fn alloc(&self, name: &str, numel: usize, for_upload: bool) -> Result<GpuBuffer> {
        let bytes = (numel as u64).max(1) * 4;
        let (limit, limit_name) = self.max_tensor_bytes();
        if bytes > limit {
            return Err(Error::TooLarge {
                tensor: name.to_string(),
                bytes,
                limit_name,
                limit,
                adapter: self.0.info.name.clone(),
            });
        }
        Ok(self
            .0
            .pool
            .take(&self.0.device, bytes, limit, self.0.epoch.get(), for_upload))
    }

    fn module(&self, name: &'static str) -> Result<Rc<wgpu::ShaderModule>> {
        if let Some(m) = self.0.modules.borrow().get(name) {
            return Ok(m.clone());
        }
        let src = kernels::expanded(name).ok_or_else(|| {
            Error::Gpu(format!(
                "no shader named `{name}` in shaders/ (or an unknown include)"
            ))
        })?;
        let desc = wgpu::ShaderModuleDescriptor {
            label: Some(name),
            source: wgpu::ShaderSource::Wgsl(src.into()),
        };
        let m = if self.0.checked {
            self.0.device.create_shader_module(desc)
        } else {
            // SAFETY: every kernel is tested against its CPU reference, and every op validates
            // shapes and index ranges on the host before it records a dispatch, so no kernel
            // indexes outside its bindings; every loop is bounded by uniform values.
            unsafe {
                self.0
                    .device
                    .create_shader_module_trusted(desc, wgpu::ShaderRuntimeChecks::unchecked())
            }
        };
        let m = Rc::new(m);
        self.0.modules.borrow_mut().insert(name, m.clone());
        Ok(m)
    }

    fn pipe(&self, shader: &'static str, entry: &str, consts: &[(&str, f64)]) -> Result<Rc<Pipe>> {
        let key = super::backends::Pipeline::key(shader, entry, consts);
        if let Some(p) = self.0.pipes.borrow().get(&key) {
            return Ok(p.clone());
        }
        let module = self.module(shader)?;
        let pipeline = self
            .0
            .device
            .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(&key),
                layout: None,
                module: &module,
                entry_point: Some(entry),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants: consts,
                    zero_initialize_workgroup_memory: false,
                },
                cache: None,
            });
        self.take_errors(&format!("compiling kernel {key}"))?;
        if let Some(log) = &self.0.pipeline_log {
            use std::io::Write;
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(log)
                // One write of the whole line: appends from test threads and processes
                // never interleave (`writeln!` wrote the key and the newline apart).
                .and_then(|mut f| f.write_all(format!("{key}\n").as_bytes()))
                .map_err(|e| {
                    Error::Invalid(format!(
                        "{PIPELINE_LOG_ENV}={}: cannot append to it: {e}",
                        log.display()
                    ))
                })?;
        }
        let layout = pipeline.get_bind_group_layout(0);
        let p = Rc::new(Pipe { pipeline, layout });
        self.0.pipes.borrow_mut().insert(key, p.clone());
        Ok(p)
    }

    /// Records one dispatch of `shader::entry`. Binding 0 is `params`; bindings 1.. are `bufs`.
    pub(crate) fn dispatch(
        &self,
        shader: &'static str,
        entry: &str,
        consts: &[(&str, f64)],
        bufs: &[&GpuBuffer],
        params: &Params,
        groups: [u32; 3],
    ) -> Result<()> {
        let whole: Vec<Binding> = bufs
            .iter()
            .map(|b| Binding {
                buf: b,
                offset: 0,
                size: None,
            })
            .collect();
        self.dispatch_bindings(shader, entry, consts, &whole, params, groups)
    }

    /// `dispatch` with byte ranges of buffers (a uniform binding takes at most 64 KiB).
    pub(crate) fn dispatch_bindings(
        &self,
        shader: &'static str,
        entry: &str,
        consts: &[(&str, f64)],
        bufs: &[Binding<'_>],
        params: &Params,
        groups: [u32; 3],
    ) -> Result<()> {
        if groups.contains(&0) {
            return Ok(());
        }
        let pipe = self.pipe(shader, entry, consts)?;
        if self.0.rec.borrow().slots >= ARENA_SLOTS {
            self.sync()?;
        }
        let slot_bytes = Self::slot_bytes(&self.0.limits);
        let epoch = self.0.epoch.get();
        let mut rec = self.0.rec.borrow_mut();
        let slot = rec.slots;
        rec.slots += 1;
        let base = slot * slot_bytes / 4;
        rec.arena_words.resize(base + slot_bytes / 4, 0);
        debug_assert!(params.words.len() * 4 <= PARAMS_BYTES);
        rec.arena_words[base..base + params.words.len()].copy_from_slice(&params.words);
        let mut entries = Vec::with_capacity(bufs.len() + 1);
        entries.push(wgpu::BindGroupEntry {
            binding: 0,
            resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer: &self.0.arena,
                offset: (slot * slot_bytes) as u64,
                size: wgpu::BufferSize::new(PARAMS_BYTES as u64),
            }),
        });
        for (i, b) in bufs.iter().enumerate() {
            b.buf.last_use.set(epoch);
            entries.push(wgpu::BindGroupEntry {
                binding: i as u32 + 1,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: b.buf.raw(),
                    offset: b.offset,
                    size: b.size.and_then(wgpu::BufferSize::new),
                }),
            });
        }
        let group = self.0.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &pipe.layout,
            entries: &entries,
        });
        rec.dispatches_total += 1;
        rec.cmds.push(Cmd::Dispatch {
            pipe,
            group,
            groups,
        });
        drop(rec);
        if self.0.profile.borrow().is_some() {
            // Everything before was waited for, so this wait is this dispatch alone.
            let t0 = std::time::Instant::now();
            self.finish()?;
            let dt = t0.elapsed().as_secs_f64();
            if let Some(m) = self.0.profile.borrow_mut().as_mut() {
                let key = if self.0.profile_shapes {
                    let w = &params.words[..params.words.len().min(6)];
                    format!("{shader}::{entry} {groups:?} {w:?}")
                } else {
                    format!("{shader}::{entry}")
                };
                let e = m.entry(key).or_insert((0, 0.0));
                e.0 += 1;
                e.1 += dt;
            }
        }
        Ok(())
    }

    /// Starts profiling: from now on every dispatch is submitted and waited for on its own
    /// and its wall time (submit + run + wait) added to its kernel's total. Slower than a
    /// normal run (no batching of submits), but on a CPU adapter, which runs dispatches one
    /// after another anyway, the split between kernels is the real one.
    pub fn profile_start(&self) -> Result<()> {
        self.finish()?;
        *self.0.profile.borrow_mut() = Some(HashMap::new());
        Ok(())
    }

    /// Stops profiling and returns the kernels by time spent, longest first.
    pub fn profile_take(&self) -> Vec<KernelTime> {
        let m = self.0.profile.borrow_mut().take().unwrap_or_default();
        let mut v: Vec<KernelTime> = m
            .into_iter()
            .map(|(kernel, (dispatches, seconds))| KernelTime {
                kernel,
                dispatches,
                seconds,
            })
            .collect();
        v.sort_by(|a, b| b.seconds.total_cmp(&a.seconds));
        v
    }

    /// Writes host data into a pooled buffer (applied before the next submit's commands).
    pub(crate) fn write(&self, buf: &GpuBuffer, byte_offset: u64, data: &[f32]) {
        buf.last_use.set(self.0.epoch.get());
        self.0
            .queue
            .write_buffer(buf.raw(), byte_offset, bytemuck::cast_slice(data));
    }

    /// Submits everything recorded so far (one encoder, as few passes as the copies allow).
    pub fn sync(&self) -> Result<()> {
        let mut rec = self.0.rec.borrow_mut();
        if rec.cmds.is_empty() {
            drop(rec);
            return self.take_errors("recording");
        }
        if !rec.arena_words.is_empty() {
            self.0
                .queue
                .write_buffer(&self.0.arena, 0, bytemuck::cast_slice(&rec.arena_words));
        }
        let cmds = std::mem::take(&mut rec.cmds);
        rec.arena_words.clear();
        rec.slots = 0;
        rec.submits_total += 1;
        drop(rec);
        let mut enc = self
            .0
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        let mut i = 0;
        while i < cmds.len() {
            match &cmds[i] {
                Cmd::Copy {
                    src,
                    src_off,
                    dst,
                    dst_off,
                    bytes,
                } => {
                    enc.copy_buffer_to_buffer(src, *src_off, dst, *dst_off, *bytes);
                    i += 1;
                }
                Cmd::Dispatch { .. } => {
                    let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                        label: None,
                        timestamp_writes: None,
                    });
                    while let Some(Cmd::Dispatch {
                        pipe,
                        group,
                        groups,
                    }) = cmds.get(i)
                    {
                        pass.set_pipeline(&pipe.pipeline);
                        pass.set_bind_group(0, group, &[]);
                        pass.dispatch_workgroups(groups[0], groups[1], groups[2]);
                        i += 1;
                    }
                }
            }
        }
        self.0.queue.submit([enc.finish()]);
        self.0.epoch.set(self.0.epoch.get() + 1);
        self.take_errors("submit")
    }

    /// Submits and waits until the device is idle.
    pub fn finish(&self) -> Result<()> {
        self.sync()?;
        self.0
            .device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::Gpu(format!("waiting for the device: {e}")))?;
        self.take_errors("execution")
    }

    /// Reads `count` f32 values from `buf` starting at element `offset` (a sync point).
    pub(crate) fn read(&self, buf: &GpuBuffer, offset: usize, count: usize) -> Result<Vec<f32>> {
        if count == 0 {
            return Ok(Vec::new());
        }
        let bytes = count as u64 * 4;
        let (staging, class) = self.0.pool.take_staging(&self.0.device, bytes);
        buf.last_use.set(self.0.epoch.get());
        self.0.rec.borrow_mut().cmds.push(Cmd::Copy {
            src: buf.raw().clone(),
            src_off: offset as u64 * 4,
            dst: staging.clone(),
            dst_off: 0,
            bytes,
        });
        self.sync()?;
        let slice = staging.slice(0..bytes);
        let done: Arc<Mutex<Option<std::result::Result<(), wgpu::BufferAsyncError>>>> =
            Arc::default();
        let d2 = done.clone();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            if let Ok(mut g) = d2.lock() {
                *g = Some(r);
            }
        });
        self.0
            .device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::Gpu(format!("waiting for a readback: {e}")))?;
        let status = done.lock().map(|g| g.clone()).unwrap_or(None);
        match status {
            Some(Ok(())) => {}
            Some(Err(e)) => return Err(Error::Gpu(format!("mapping a readback buffer: {e}"))),
            None => return Err(Error::Gpu("readback did not complete".into())),
        }
        let out = {
            let view = slice
                .get_mapped_range()
                .map_err(|e| Error::Gpu(format!("reading a mapped buffer: {e}")))?;
            bytemuck::cast_slice::<u8, f32>(&view).to_vec()
        };
        staging.unmap();
        self.0.pool.put_staging(staging, class);
        self.take_errors("readback")?;
        Ok(out)
    }

    fn take_errors(&self, during: &str) -> Result<()> {
        let mut errs = match self.0.errors.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        if errs.is_empty() {
            return Ok(());
        }
        let msg = errs.join("\n");
        errs.clear();
        Err(Error::Gpu(format!("during {during}: {msg}")))
    }
}

/// Invocations per workgroup of every 1-D kernel (`@workgroup_size(256)` in the shaders).
/// On lavapipe a tiny dispatch of one 256-wide workgroup costs about half of one of four
/// 64-wide ones (BENCHMARKS.md), and 256 is the most every adapter must allow.
pub(crate) const WG_1D: usize = 256;

/// Workgroup counts for `n` invocations in groups of `WG_1D`, split over x and y so that no
/// dimension exceeds 65535 (kernels rebuild the linear index from `num_workgroups`).
pub(crate) fn groups_1d(n: usize) -> [u32; 3] {
    groups_split(n.div_ceil(WG_1D))
}

/// `g` workgroups split over x and y so that no dimension exceeds 65535.
pub(crate) fn groups_split(g: usize) -> [u32; 3] {
    if g <= 65535 {
        [g as u32, 1, 1]
    } else {
        [65535, g.div_ceil(65535) as u32, 1]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gpu() -> Option<Gpu> {
        match Gpu::from_arg(None) {
            Ok(g) => Some(g),
            Err(e) if std::env::var("CI").is_ok_and(|v| v == "true") => panic!("CI=true: {e}"),
            Err(e) => {
                eprintln!("SKIPPED: no GPU adapter ({e})");
                None
            }
        }
    }

    #[test]
    fn a_validation_error_surfaces_at_the_next_sync_instead_of_stale_data() {
        let Some(g) = gpu() else { return };
        let x = g.upload("x", &[4], &[1.0, 2.0, 3.0, 4.0]).expect("x");
        // `unary` needs two storage bindings; giving one is a wgpu validation error.
        let p = Params::new().u(4).u(0).u(0).u(0).f(1.0).f(0.0);
        g.dispatch(
            "elementwise",
            "unary",
            &[("OP", 10.0)],
            &[x.buf()],
            &p,
            [1, 1, 1],
        )
        .expect("recording does not validate");
        let e = g.sync().expect_err("the error must surface");
        assert!(matches!(e, Error::Gpu(_)), "{e}");
        // The device keeps working.
        assert_eq!(
            x.add_scalar(1.0).and_then(|y| y.to_vec()).expect("op"),
            vec![2.0, 3.0, 4.0, 5.0]
        );
    }

    #[test]
    fn groups_split_over_x_and_y_above_65535() {
        assert_eq!(groups_1d(1), [1, 1, 1]);
        assert_eq!(groups_1d(256 * 65535), [65535, 1, 1]);
        assert_eq!(groups_1d(256 * 65535 + 1), [65535, 2, 1]);
    }
}
