//! What wgpu's back ends make of our kernels, checked without their devices.
//!
//! wgpu hands every WGSL module to naga, which translates it for the device's API: SPIR-V for
//! Vulkan, MSL for Metal, HLSL (compiled to DXIL) for DX12, GLSL for GL. Only the Vulkan path
//! runs here (lavapipe); this module runs the other translations as wgpu 30 does (the same
//! override processing, entry-point selection, binding maps and options, read from wgpu-hal's
//! source), so a kernel that one back end cannot express fails a test on this machine rather
//! than a user's Mac. It also reflects what each entry point needs from the adapter (bindings,
//! workgroup memory, invocations), which `variants` and `device` check against limits.

use super::variants::Needs;
use naga::back::{glsl, hlsl, msl, spv};
use naga::valid::{Capabilities, ModuleInfo, ValidationFlags, Validator};

/// One naga output language at one version.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// SPIR-V of this version: wgpu writes 1.0 for Vulkan 1.0 devices, 1.3 for 1.1, 1.5 for
    /// 1.2, 1.6 for 1.3 and later.
    Spirv { version: (u8, u8) },
    /// Metal Shading Language: wgpu picks the newest the OS has (2.3 on macOS 11, the first
    /// on Apple silicon; 3.2 on macOS 15; 4.0 on macOS 26).
    Msl { version: (u8, u8) },
    /// HLSL at a shader model: wgpu 30's DX12 back end requires DXIL, i.e. SM 6.0 or later.
    Hlsl { shader_model: hlsl::ShaderModel },
    /// GLSL ES (`version` 310 = ES 3.1, the first with compute shaders).
    GlslEs { version: u16 },
}

/// The targets the translation test covers: per back end, the oldest version wgpu 30 still
/// emits for a device that can run compute (what a kernel must survive), and for Vulkan and
/// Metal also a current one.
pub const TARGETS: &[Target] = &[
    Target::Spirv { version: (1, 0) },
    Target::Spirv { version: (1, 3) },
    Target::Msl { version: (2, 3) },
    Target::Msl { version: (3, 2) },
    Target::Hlsl {
        shader_model: hlsl::ShaderModel::V6_0,
    },
    // The first shader model with 16-bit types: wgpu offers SHADER_F16 on DX12 from here.
    Target::Hlsl {
        shader_model: hlsl::ShaderModel::V6_2,
    },
    Target::GlslEs { version: 310 },
];

impl Target {
    /// The wgpu back end that emits this target.
    pub fn backend(self) -> wgpu::Backend {
        match self {
            Target::Spirv { .. } => wgpu::Backend::Vulkan,
            Target::Msl { .. } => wgpu::Backend::Metal,
            Target::Hlsl { .. } => wgpu::Backend::Dx12,
            Target::GlslEs { .. } => wgpu::Backend::Gl,
        }
    }

    /// The features wgpu 30 can offer a device that is given this target: subgroups need
    /// Vulkan 1.1 (SPIR-V 1.3), DXIL wave operations (SM 6.0) or Metal's SIMD-group
    /// functions; f16 needs Vulkan's 16-bit storage and float16 extensions, SM 6.2 or Metal
    /// (half is core); wgpu's GL back end offers neither.
    pub fn possible_features(self) -> wgpu::Features {
        let (subgroups, f16) = match self {
            Target::Spirv { version } => (version >= (1, 3), true),
            Target::Msl { version } => (version >= (2, 1), true),
            Target::Hlsl { shader_model } => (true, shader_model >= hlsl::ShaderModel::V6_2),
            Target::GlslEs { .. } => (false, false),
        };
        let mut f = wgpu::Features::empty();
        if subgroups {
            f |= wgpu::Features::SUBGROUP;
        }
        if f16 {
            f |= wgpu::Features::SHADER_F16;
        }
        f
    }

    /// What naga may accept for this target: what wgpu-core validates a module against
    /// (the device's features, here the most this target's devices can have) and what
    /// naga's writer for it supports.
    pub fn capabilities(self) -> Capabilities {
        let mut caps = without_subgroups() - Capabilities::SHADER_FLOAT16;
        if self.possible_features().contains(wgpu::Features::SUBGROUP) {
            caps |= Capabilities::SUBGROUP | Capabilities::SUBGROUP_BARRIER;
        }
        if self
            .possible_features()
            .contains(wgpu::Features::SHADER_F16)
        {
            caps |= Capabilities::SHADER_FLOAT16;
        }
        caps & match self {
            Target::Spirv { .. } => spv::supported_capabilities(),
            Target::Msl { .. } => msl::supported_capabilities(),
            Target::Hlsl { .. } => hlsl::supported_capabilities(),
            Target::GlslEs { .. } => glsl::supported_capabilities(),
        }
    }
}

impl std::fmt::Display for Target {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Target::Spirv { version: (a, b) } => write!(f, "SPIR-V {a}.{b} (Vulkan)"),
            Target::Msl { version: (a, b) } => write!(f, "MSL {a}.{b} (Metal)"),
            Target::Hlsl { shader_model } => write!(
                f,
                "HLSL SM {} (DX12)",
                shader_model.to_str().replace('_', ".")
            ),
            Target::GlslEs { version } => {
                write!(f, "GLSL ES {}.{} (GL)", version / 100, (version % 100) / 10)
            }
        }
    }
}

/// What one translation produced.
#[derive(Debug, Clone)]
pub enum Output {
    Spirv(Vec<u32>),
    Text(String),
}

/// One pipeline the engine creates: a kernel file, an entry point and its override
/// constants. Its text form is the key `Gpu` caches pipelines by, `shader:entry:NAME=value…`.
#[derive(Debug, Clone, PartialEq)]
pub struct Pipeline {
    pub shader: String,
    pub entry: String,
    pub constants: Vec<(String, f64)>,
}

impl Pipeline {
    /// The key `Gpu` caches this pipeline by (and logs it with, see `gpu::PIPELINE_LOG_ENV`).
    pub fn key(shader: &str, entry: &str, constants: &[(&str, f64)]) -> String {
        if constants.is_empty() {
            format!("{shader}:{entry}")
        } else {
            format!("{shader}:{entry}:{}", constants_text(constants))
        }
    }

    /// Reads a key back.
    pub fn parse(key: &str) -> Result<Pipeline, String> {
        let mut parts = key.trim().split(':');
        let (Some(shader), Some(entry)) = (parts.next(), parts.next()) else {
            return Err(format!("`{key}` is not shader:entry[:NAME=value…]"));
        };
        let mut constants = Vec::new();
        for c in parts {
            let (k, v) = c
                .split_once('=')
                .ok_or_else(|| format!("`{key}`: `{c}` is not NAME=value"))?;
            let v: f64 = v
                .parse()
                .map_err(|_| format!("`{key}`: `{v}` is not a number"))?;
            constants.push((k.to_string(), v));
        }
        Ok(Pipeline {
            shader: shader.to_string(),
            entry: entry.to_string(),
            constants,
        })
    }

    /// The constants as wgpu takes them.
    pub fn constant_refs(&self) -> Vec<(&str, f64)> {
        self.constants
            .iter()
            .map(|(k, v)| (k.as_str(), *v))
            .collect()
    }

    pub fn to_key(&self) -> String {
        Pipeline::key(&self.shader, &self.entry, &self.constant_refs())
    }
}

fn without_subgroups() -> Capabilities {
    Capabilities::all()
        - Capabilities::SUBGROUP
        - Capabilities::SUBGROUP_BARRIER
        - Capabilities::SUBGROUP_VERTEX_STAGE
}

/// `NAME=value:NAME=value…`.
fn constants_text(constants: &[(&str, f64)]) -> String {
    constants
        .iter()
        .map(|(k, v)| format!("{k}={v}"))
        .collect::<Vec<_>>()
        .join(":")
}

/// A parsed and validated kernel file.
pub struct Module {
    name: String,
    src: String,
    module: naga::Module,
    info: ModuleInfo,
}

impl Module {
    /// Parses and validates `src` (kernel file `name`) as wgpu does at shader-module creation.
    pub fn new(name: &str, src: &str) -> Result<Module, String> {
        let module = naga::front::wgsl::parse_str(src)
            .map_err(|e| format!("{name}.wgsl: {}", e.emit_to_string(src)))?;
        let info = Validator::new(ValidationFlags::all(), Capabilities::all())
            .validate(&module)
            .map_err(|e| format!("{name}.wgsl: {}", e.emit_to_string(src)))?;
        Ok(Module {
            name: name.to_string(),
            src: src.to_string(),
            module,
            info,
        })
    }

    /// Validates the whole file for `target`, as wgpu-core does when a shader module is
    /// created: one entry point that a device cannot run makes every entry of its file
    /// unusable there.
    pub fn validate_for(&self, target: Target) -> Result<(), String> {
        Validator::new(ValidationFlags::all(), target.capabilities())
            .validate(&self.module)
            .map(|_| ())
            .map_err(|e| {
                format!(
                    "{}.wgsl for {target}: {}",
                    self.name,
                    e.emit_to_string(&self.src)
                )
            })
    }

    /// The compute entry points, in file order.
    pub fn entry_points(&self) -> Vec<String> {
        self.module
            .entry_points
            .iter()
            .filter(|e| e.stage == naga::ShaderStage::Compute)
            .map(|e| e.name.clone())
            .collect()
    }

    /// The module as one pipeline sees it: only `entry`, its overrides replaced by
    /// `constants` (naga's `process_overrides`, as every wgpu back end calls it).
    pub fn pipeline(
        &self,
        entry: &str,
        constants: &[(&str, f64)],
    ) -> Result<Specialised<'_>, String> {
        let map: naga::back::PipelineConstants =
            constants.iter().map(|(k, v)| (k.to_string(), *v)).collect();
        let (module, info) = naga::back::pipeline_constants::process_overrides(
            &self.module,
            &self.info,
            Some((naga::ShaderStage::Compute, entry)),
            &map,
        )
        .map_err(|e| {
            format!(
                "{}::{entry}: the override constants {} do not apply: {e}",
                self.name,
                constants_text(constants)
            )
        })?;
        let (module, info) = (module.into_owned(), info.into_owned());
        if module.entry_points.len() != 1 || module.entry_points[0].name != entry {
            return Err(format!(
                "{}.wgsl has no compute entry point `{entry}`",
                self.name
            ));
        }
        Ok(Specialised {
            of: self,
            label: if constants.is_empty() {
                format!("{}::{entry}", self.name)
            } else {
                format!("{}::{entry} with {}", self.name, constants_text(constants))
            },
            entry: entry.to_string(),
            module,
            info,
        })
    }
}

/// One pipeline's module: one entry point, constants in place of the overrides.
pub struct Specialised<'a> {
    of: &'a Module,
    /// `file::entry with NAME=value…`, for messages.
    label: String,
    entry: String,
    module: naga::Module,
    info: ModuleInfo,
}

impl Specialised<'_> {
    /// `file::entry with NAME=value…`.
    pub fn label(&self) -> &str {
        &self.label
    }

    /// What the pipeline needs from the adapter, as far as the shader shows it (not
    /// `subgroup_lanes`: a kernel's assumption about lanes is in its arithmetic).
    pub fn needs(&self) -> Result<Needs, String> {
        let m = &self.module;
        let fi = self.info.get_entry_point(0);
        let mut layouter = naga::proc::Layouter::default();
        layouter
            .update(m.to_ctx())
            .map_err(|e| format!("{}: layout: {e}", self.label))?;
        let mut n = Needs {
            invocations: m.entry_points[0].workgroup_size.iter().product(),
            ..Needs::default()
        };
        for (h, var) in m.global_variables.iter() {
            if fi[h].is_empty() {
                continue;
            }
            match var.space {
                naga::AddressSpace::Storage { .. } => n.storage_buffers += 1,
                naga::AddressSpace::Uniform => n.uniform_buffers += 1,
                naga::AddressSpace::WorkGroup => n.workgroup_bytes += layouter[var.ty].size,
                _ => {}
            }
        }
        // It needs subgroups (f16) exactly when it does not validate without them.
        n.subgroups = Validator::new(ValidationFlags::all(), without_subgroups())
            .validate(m)
            .is_err();
        n.shader_f16 = Validator::new(
            ValidationFlags::all(),
            Capabilities::all() - Capabilities::SHADER_FLOAT16,
        )
        .validate(m)
        .is_err();
        Ok(n)
    }

    /// Translates the pipeline for `target` with the options wgpu 30 passes. The runtime
    /// checks are the engine's: off (bounds, loop bounding and integer-division checks, as
    /// `ShaderRuntimeChecks::unchecked()`), or wgpu's defaults (`checked`, what
    /// `EMERALD_CHECKED_SHADERS=1` runs). An error names the file, entry point, constants
    /// and target.
    pub fn translate(&self, target: Target, checked: bool) -> Result<Output, String> {
        let what = |e: &dyn std::fmt::Display| format!("{} for {target}: {e}", self.label);
        let (m, info, entry) = (&self.module, &self.info, self.entry.as_str());
        Validator::new(ValidationFlags::all(), target.capabilities())
            .validate(m)
            .map_err(|e| what(&e.emit_to_string(&self.of.src)))?;
        let policy = if checked {
            naga::proc::BoundsCheckPolicy::Restrict
        } else {
            naga::proc::BoundsCheckPolicy::Unchecked
        };
        let policies = naga::proc::BoundsCheckPolicies {
            index: policy,
            buffer: policy,
            image_load: policy,
            binding_array: naga::proc::BoundsCheckPolicy::Unchecked,
        };
        let bindings = Bindings::of(m, info);
        match target {
            Target::Spirv { version } => {
                let mut capabilities: naga::FastHashSet<spv::Capability> = [
                    spv::Capability::Shader,
                    spv::Capability::Matrix,
                    spv::Capability::Sampled1D,
                    spv::Capability::Image1D,
                    spv::Capability::ImageQuery,
                    spv::Capability::DerivativeControl,
                    spv::Capability::StorageImageExtendedFormats,
                ]
                .into_iter()
                .collect();
                if target
                    .possible_features()
                    .contains(wgpu::Features::SUBGROUP)
                {
                    capabilities.extend([
                        spv::Capability::GroupNonUniform,
                        spv::Capability::GroupNonUniformVote,
                        spv::Capability::GroupNonUniformArithmetic,
                        spv::Capability::GroupNonUniformBallot,
                        spv::Capability::GroupNonUniformShuffle,
                        spv::Capability::GroupNonUniformShuffleRelative,
                        spv::Capability::GroupNonUniformQuad,
                    ]);
                }
                if target
                    .possible_features()
                    .contains(wgpu::Features::SHADER_F16)
                {
                    capabilities.insert(spv::Capability::Float16);
                }
                let options = spv::Options {
                    lang_version: version,
                    flags: spv::WriterFlags::LABEL_VARYINGS | spv::WriterFlags::FORCE_POINT_SIZE,
                    capabilities: Some(capabilities),
                    bounds_check_policies: policies,
                    zero_initialize_workgroup_memory: spv::ZeroInitializeWorkgroupMemoryMode::None,
                    force_loop_bounding: checked,
                    emit_int_div_checks: checked,
                    fake_missing_bindings: false,
                    binding_map: bindings.spirv(),
                    ..spv::Options::default()
                };
                let po = spv::PipelineOptions {
                    shader_stage: naga::ShaderStage::Compute,
                    entry_point: entry.to_string(),
                };
                spv::write_vec(m, info, &options, Some(&po))
                    .map(Output::Spirv)
                    .map_err(|e| what(&e))
            }
            Target::Msl { version } => {
                let resources = msl::EntryPointResources {
                    resources: bindings.msl(),
                    immediates_buffer: None,
                    sizes_buffer: Some(bindings.buffers()),
                };
                let options = msl::Options {
                    lang_version: version,
                    per_entry_point_map: [(entry.to_string(), resources)].into_iter().collect(),
                    fake_missing_bindings: false,
                    bounds_check_policies: policies,
                    zero_initialize_workgroup_memory: false,
                    force_loop_bounding: checked,
                    emit_int_div_checks: checked,
                    ..msl::Options::default()
                };
                let po = msl::PipelineOptions {
                    entry_point: Some((naga::ShaderStage::Compute, entry.to_string())),
                    allow_and_force_point_size: false,
                    vertex_pulling_transform: true,
                    vertex_buffer_mappings: Vec::new(),
                    binding_array_length_map: Default::default(),
                };
                let (text, tinfo) =
                    msl::write_string(m, info, &options, &po).map_err(|e| what(&e))?;
                // The writer reports an entry point it could not write here, not as an error.
                for name in &tinfo.entry_point_names {
                    name.as_ref().map_err(|e| what(e))?;
                }
                Ok(Output::Text(text))
            }
            Target::Hlsl { shader_model } => {
                let (binding_map, next_cbv) = bindings.hlsl();
                let options = hlsl::Options {
                    shader_model,
                    binding_map,
                    fake_missing_bindings: false,
                    // `num_workgroups` has no DXIL builtin; wgpu passes it in a constant buffer.
                    special_constants_binding: Some(hlsl::BindTarget {
                        space: 0,
                        register: next_cbv,
                        ..Default::default()
                    }),
                    zero_initialize_workgroup_memory: false,
                    restrict_indexing: checked,
                    force_loop_bounding: checked,
                    ..hlsl::Options::default()
                };
                let po = hlsl::PipelineOptions {
                    entry_point: Some((naga::ShaderStage::Compute, entry.to_string())),
                };
                let mut text = String::new();
                let rinfo = hlsl::Writer::new(&mut text, &options, &po)
                    .write(m, info, None)
                    .map_err(|e| what(&e))?;
                for name in &rinfo.entry_point_names {
                    name.as_ref().map_err(|e| what(e))?;
                }
                Ok(Output::Text(text))
            }
            Target::GlslEs { version } => {
                let options = glsl::Options {
                    version: glsl::Version::new_gles(version),
                    writer_flags: glsl::WriterFlags::ADJUST_COORDINATE_SPACE
                        | glsl::WriterFlags::FORCE_POINT_SIZE,
                    binding_map: bindings.glsl(),
                    zero_initialize_workgroup_memory: false,
                };
                let po = glsl::PipelineOptions {
                    shader_stage: naga::ShaderStage::Compute,
                    entry_point: entry.to_string(),
                    multiview: None,
                };
                let mut text = String::new();
                glsl::Writer::new(&mut text, m, info, &options, &po, policies)
                    .and_then(|mut w| w.write())
                    .map_err(|e| what(&e))?;
                Ok(Output::Text(text))
            }
        }
    }
}

/// The bindings an entry point uses, numbered per back end as wgpu numbers a pipeline
/// layout it derived itself (`layout: None`): in binding order, one counter per kind.
struct Bindings {
    /// (binding, uniform?, writable?) of group 0, in binding order.
    list: Vec<(naga::ResourceBinding, bool, bool)>,
}

impl Bindings {
    fn of(m: &naga::Module, info: &ModuleInfo) -> Bindings {
        let fi = info.get_entry_point(0);
        let mut list: Vec<(naga::ResourceBinding, bool, bool)> = m
            .global_variables
            .iter()
            .filter(|(h, _)| !fi[*h].is_empty())
            .filter_map(|(_, v)| {
                let rb = v.binding?;
                match v.space {
                    naga::AddressSpace::Uniform => Some((rb, true, false)),
                    naga::AddressSpace::Storage { access } => {
                        Some((rb, false, access.contains(naga::StorageAccess::STORE)))
                    }
                    _ => None,
                }
            })
            .collect();
        list.sort_by_key(|(rb, _, _)| (rb.group, rb.binding));
        Bindings { list }
    }

    /// Vulkan: descriptor bindings renumbered in order (wgpu-hal packs a layout's entries).
    fn spirv(&self) -> spv::BindingMap {
        self.list
            .iter()
            .enumerate()
            .map(|(i, (rb, _, _))| {
                (
                    *rb,
                    spv::BindingInfo {
                        descriptor_set: rb.group,
                        binding: i as u32,
                        binding_array_size: None,
                    },
                )
            })
            .collect()
    }

    /// Metal: one buffer slot per binding; the sizes buffer (runtime-sized arrays) after them.
    fn msl(&self) -> msl::BindingMap {
        self.list
            .iter()
            .enumerate()
            .map(|(i, (rb, _, writable))| {
                (
                    *rb,
                    msl::BindTarget {
                        buffer: Some(i as msl::Slot),
                        mutable: *writable,
                        ..Default::default()
                    },
                )
            })
            .collect()
    }

    fn buffers(&self) -> msl::Slot {
        self.list.len() as msl::Slot
    }

    /// DX12: uniform buffers are CBVs (b#), read-only storage SRVs (t#), writable storage
    /// UAVs (u#); also the next free CBV register.
    fn hlsl(&self) -> (hlsl::BindingMap, u32) {
        let (mut b, mut t, mut u) = (0u32, 0u32, 0u32);
        let mut map = hlsl::BindingMap::default();
        for (rb, uniform, writable) in &self.list {
            let counter = match (uniform, writable) {
                (true, _) => &mut b,
                (false, false) => &mut t,
                (false, true) => &mut u,
            };
            map.insert(
                *rb,
                hlsl::BindTarget {
                    space: 0,
                    register: *counter,
                    ..Default::default()
                },
            );
            *counter += 1;
        }
        (map, b)
    }

    /// GL: uniform blocks and storage blocks counted apart.
    fn glsl(&self) -> glsl::BindingMap {
        let (mut ub, mut sb) = (0u8, 0u8);
        let mut map = glsl::BindingMap::default();
        for (rb, uniform, _) in &self.list {
            let counter = if *uniform { &mut ub } else { &mut sb };
            map.insert(*rb, *counter);
            *counter += 1;
        }
        map
    }
}
