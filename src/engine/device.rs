//! Adapter choice and device creation. Headless: no surface is ever asked for.

use crate::error::{Error, Result};
use wgpu::{Adapter, DeviceType};

/// Environment variable read when no `--adapter` is given.
pub const ADAPTER_ENV: &str = "EMERALD_ADAPTER";

/// Which adapter to open.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AdapterChoice {
    /// Best available: discrete > integrated > virtual > CPU > other; Vulkan/Metal/DX12 before GL.
    Auto,
    /// First adapter of this type (in the order above among equals).
    Type(DeviceType),
    /// First adapter whose name contains this text (case-insensitive).
    Name(String),
}

impl AdapterChoice {
    /// `discrete`, `integrated`, `virtual`, `cpu`, `auto`, or any other text as a name filter.
    pub fn parse(s: &str) -> AdapterChoice {
        match s.trim().to_ascii_lowercase().as_str() {
            "" | "auto" => AdapterChoice::Auto,
            "discrete" | "discrete-gpu" => AdapterChoice::Type(DeviceType::DiscreteGpu),
            "integrated" | "integrated-gpu" => AdapterChoice::Type(DeviceType::IntegratedGpu),
            "virtual" | "virtual-gpu" => AdapterChoice::Type(DeviceType::VirtualGpu),
            "cpu" => AdapterChoice::Type(DeviceType::Cpu),
            _ => AdapterChoice::Name(s.trim().to_string()),
        }
    }

    /// `--adapter` wins; else `EMERALD_ADAPTER`; else automatic.
    pub fn from_arg_or_env(arg: Option<&str>) -> AdapterChoice {
        match arg {
            Some(a) => AdapterChoice::parse(a),
            None => match std::env::var(ADAPTER_ENV) {
                Ok(v) => AdapterChoice::parse(&v),
                Err(_) => AdapterChoice::Auto,
            },
        }
    }
}

impl std::fmt::Display for AdapterChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            AdapterChoice::Auto => write!(f, "auto"),
            AdapterChoice::Type(t) => write!(f, "type {t:?}"),
            AdapterChoice::Name(n) => write!(f, "name containing `{n}`"),
        }
    }
}

fn type_rank(t: DeviceType) -> u32 {
    match t {
        DeviceType::DiscreteGpu => 0,
        DeviceType::IntegratedGpu => 1,
        DeviceType::VirtualGpu => 2,
        DeviceType::Cpu => 3,
        DeviceType::Other => 4,
    }
}

fn backend_rank(b: wgpu::Backend) -> u32 {
    match b {
        wgpu::Backend::Vulkan | wgpu::Backend::Metal | wgpu::Backend::Dx12 => 0,
        _ => 1,
    }
}

pub(crate) const NO_ADAPTER_HELP: &str = "wgpu found no Vulkan, Metal, DX12 or GL adapter. \
On Debian/Ubuntu without a GPU install the CPU Vulkan driver lavapipe: \
`sudo apt-get install mesa-vulkan-drivers libvulkan1` (or run `tools/install-lavapipe.sh`); \
with a GPU, install its vendor's Vulkan driver. `WGPU_BACKEND` (vulkan, metal, dx12, gl) \
restricts which APIs are searched.";

/// All adapters of the instance, best first.
pub(crate) fn ranked_adapters(instance: &wgpu::Instance) -> Vec<Adapter> {
    let mut all = pollster::block_on(instance.enumerate_adapters(instance_backends()));
    // Adapters that offer less than the kernels need go last: chosen only when named or
    // alone, and then refused by `check_limits` with the limit named.
    all.sort_by_key(|a| {
        let i = a.get_info();
        (
            !check_limits(&a.limits()).is_empty(),
            type_rank(i.device_type),
            backend_rank(i.backend),
        )
    });
    all
}

fn instance_backends() -> wgpu::Backends {
    wgpu::Backends::from_env().unwrap_or(wgpu::Backends::all())
}

/// The switch in the manifest of Mesa's implicit Vulkan layer `VK_LAYER_MESA_device_select`
/// (its `disable_environment`) that keeps the loader from loading it.
pub const DEVICE_SELECT_SWITCH: &str = "NODEVICE_SELECT";

/// Keeps Mesa's device-selection layer out of every process that links this crate (the
/// binary, the tests, a program of the user's), before `main`. A value the user gave its
/// switch is left as it is (the loader drops the layer for any value).
///
/// The layer comes with lavapipe and Mesa's GPU drivers and is loaded into every Vulkan
/// instance. It only reorders the physical devices, which `ranked_adapters` ranks itself
/// (by the adapter's type and backend; ties keep the loader's order). But to look for a
/// Wayland compositor it opens libwayland-client on every enumeration, and without
/// `XDG_RUNTIME_DIR` (a headless box, a container, ssh without a login session) that prints
/// `error: XDG_RUNTIME_DIR is invalid or not set in the environment.` twice on a healthy
/// run. Of the ways to drop it, the switch its manifest offers is the narrowest: the
/// loader's layer filter (`VK_LOADER_LAYERS_DISABLE`) is an environment variable too, and
/// setting `XDG_RUNTIME_DIR` ourselves would only hide the message by sending libwayland to
/// a directory that is not a session's.
///
/// Why before `main`: the variable must be set before the first Vulkan instance, and
/// `std::env::set_var` is sound only while no other thread may read the environment. In
/// `main` that holds for the binary but not for the test harness, which makes GPUs on many
/// threads; before `main` it holds for both.
// SAFETY (of `unsafe`): it runs before `main`, with one thread, and touches only the
// environment, which the C runtime has set up by then (this crate is linked as an rlib, so
// never `dlopen`ed into a running, threaded process).
#[ctor::ctor(unsafe)]
fn disable_device_select_layer() {
    if std::env::var_os(DEVICE_SELECT_SWITCH).is_none() {
        // SAFETY: single-threaded, before main (above).
        unsafe { std::env::set_var(DEVICE_SELECT_SWITCH, "1") };
    }
}

pub(crate) fn make_instance() -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
    desc.backends = instance_backends();
    wgpu::Instance::new(desc)
}

pub(crate) fn describe(a: &Adapter) -> String {
    let i = a.get_info();
    format!("{} ({:?}, {:?})", i.name, i.device_type, i.backend)
}

/// Picks the adapter for `choice`, or says which exist and how to get one.
pub(crate) fn select_adapter(instance: &wgpu::Instance, choice: &AdapterChoice) -> Result<Adapter> {
    let all = ranked_adapters(instance);
    if all.is_empty() {
        return Err(Error::NoAdapter(NO_ADAPTER_HELP.to_string()));
    }
    let listing = || all.iter().map(describe).collect::<Vec<_>>().join("; ");
    let found = match choice {
        AdapterChoice::Auto => all.first().cloned(),
        AdapterChoice::Type(t) => all.iter().find(|a| a.get_info().device_type == *t).cloned(),
        AdapterChoice::Name(n) => {
            let n = n.to_lowercase();
            all.iter()
                .find(|a| a.get_info().name.to_lowercase().contains(&n))
                .cloned()
        }
    };
    found.ok_or_else(|| {
        Error::NoAdapter(format!(
            "no adapter of {choice} (from --adapter or {ADAPTER_ENV}); available: {}. \
             Pass a part of one of these names, or one of discrete, integrated, virtual, cpu, auto",
            listing()
        ))
    })
}

/// The limits of `limits` below what the kernels need (`variants::limits_short`), one line
/// each; empty when the adapter can run the engine.
pub fn check_limits(limits: &wgpu::Limits) -> Vec<String> {
    super::variants::limits_short(limits)
}

/// The limits a device is opened with: WebGPU's defaults (or the adapter's, where it offers
/// less), raised to what the kernels need where that is more (`variants::engine_needs`), and
/// the adapter's own buffer sizes, since a tensor is one buffer and one binding. Nothing
/// above that: wgpu then validates every pipeline against what the engine declares it
/// uses, so a kernel that outgrows its declaration fails on every adapter alike, not only
/// on the ones that offer less.
pub fn requested_limits(adapter: &wgpu::Limits) -> wgpu::Limits {
    let need = super::variants::engine_needs();
    let base = wgpu::Limits::default().or_worse_values_from(adapter);
    wgpu::Limits {
        max_storage_buffers_per_shader_stage: base
            .max_storage_buffers_per_shader_stage
            .max(need.storage_buffers),
        max_uniform_buffers_per_shader_stage: base
            .max_uniform_buffers_per_shader_stage
            .max(need.uniform_buffers),
        max_compute_workgroup_storage_size: base
            .max_compute_workgroup_storage_size
            .max(need.workgroup_bytes),
        max_compute_invocations_per_workgroup: base
            .max_compute_invocations_per_workgroup
            .max(need.invocations),
        max_buffer_size: adapter.max_buffer_size,
        max_storage_buffer_binding_size: adapter.max_storage_buffer_binding_size,
        ..base
    }
    .or_worse_values_from(adapter)
}

/// Opens the device with `requested_limits`, refusing an adapter that offers less than the
/// kernels need.
pub(crate) fn open_device(adapter: &Adapter) -> Result<(wgpu::Device, wgpu::Queue)> {
    let short = check_limits(&adapter.limits());
    if !short.is_empty() {
        return Err(Error::Device(format!(
            "adapter {} offers less than emerald-wgpu's kernels need: {}. Choose another \
             adapter with --adapter or {ADAPTER_ENV} (`emerald-wgpu info --all` lists them)",
            describe(adapter),
            short.join("; ")
        )));
    }
    // SUBGROUP: the `shuffle` and `packed` matmul variants (engine/variants.rs).
    let wanted =
        wgpu::Features::TIMESTAMP_QUERY | wgpu::Features::SHADER_F16 | wgpu::Features::SUBGROUP;
    let desc = wgpu::DeviceDescriptor {
        label: Some("emerald-wgpu"),
        required_features: adapter.features() & wanted,
        required_limits: requested_limits(&adapter.limits()),
        experimental_features: wgpu::ExperimentalFeatures::disabled(),
        memory_hints: wgpu::MemoryHints::Performance,
        trace: wgpu::Trace::Off,
    };
    pollster::block_on(adapter.request_device(&desc))
        .map_err(|e| Error::Device(format!("{e} (adapter {})", describe(adapter))))
}

/// Oldest Mesa whose lavapipe the project is tuned for: Mesa 22.3.6 (Debian 12's own) ran
/// the `learn` agent update 1.4-2x slower than 25.0.7 (README, "The CPU driver").
pub const LAVAPIPE_MIN_MESA: u32 = 24;

/// The Mesa release a driver names in its description, `(major, minor, patch)`:
/// lavapipe's `driver_info` reads `Mesa 25.0.7-2~bpo12+1 (LLVM 15.0.6)`, Mesa's GL drivers'
/// `4.5 (Core Profile) Mesa 22.3.6`. `None` for drivers that are not Mesa's.
pub fn mesa_version(info: &wgpu::AdapterInfo) -> Option<(u32, u32, u32)> {
    let text = format!("{} {}", info.driver, info.driver_info);
    let at = text.find("Mesa ")? + "Mesa ".len();
    let mut parts = text[at..]
        .split(|c: char| !c.is_ascii_digit())
        .take(3)
        .map(|p| p.parse::<u32>().ok());
    let major = parts.next()??;
    let minor = parts.next().flatten().unwrap_or(0);
    let patch = parts.next().flatten().unwrap_or(0);
    Some((major, minor, patch))
}

/// Whether `info` is lavapipe, Mesa's CPU Vulkan driver.
pub fn is_lavapipe(info: &wgpu::AdapterInfo) -> bool {
    info.backend == wgpu::Backend::Vulkan
        && info.device_type == wgpu::DeviceType::Cpu
        && (info.name.contains("llvmpipe") || info.driver.contains("llvmpipe"))
}

/// For lavapipe older than [`LAVAPIPE_MIN_MESA`]: what it costs and the command that
/// upgrades it, for `info`, `bench` and `train` to print. `None` on any other driver.
pub fn old_lavapipe_note(info: &wgpu::AdapterInfo) -> Option<String> {
    let (major, minor, patch) = mesa_version(info)?;
    if !is_lavapipe(info) || major >= LAVAPIPE_MIN_MESA {
        return None;
    }
    Some(format!(
        "note: this lavapipe is Mesa {major}.{minor}.{patch}; Mesa {LAVAPIPE_MIN_MESA} or newer \
         runs this project's updates ~2x faster (the `learn` agent update 0.60 s on 22.3.6, \
         0.29-0.36 s on 25.0.7). Upgrade it with `tools/install-lavapipe.sh` (as root; on \
         Debian 12 it takes Mesa from bookworm-backports)."
    ))
}

/// One line per adapter wgpu can see, best first (for `emerald-wgpu info --all`).
pub fn list_adapters() -> Vec<String> {
    ranked_adapters(&make_instance())
        .iter()
        .map(|a| {
            let short = check_limits(&a.limits());
            if short.is_empty() {
                describe(a)
            } else {
                format!(
                    "{} — too small for the kernels: {}",
                    describe(a),
                    short.join("; ")
                )
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn adapter(driver: &str, driver_info: &str) -> wgpu::AdapterInfo {
        wgpu::AdapterInfo {
            name: "llvmpipe (LLVM 15.0.6, 256 bits)".into(),
            driver: driver.into(),
            driver_info: driver_info.into(),
            ..wgpu::AdapterInfo::new(wgpu::DeviceType::Cpu, wgpu::Backend::Vulkan)
        }
    }

    #[test]
    fn mesa_versions_are_read_from_lavapipe_and_gl_descriptions() {
        let new = adapter("llvmpipe", "Mesa 25.0.7-2~bpo12+1 (LLVM 15.0.6)");
        assert_eq!(mesa_version(&new), Some((25, 0, 7)));
        assert!(old_lavapipe_note(&new).is_none());
        let old = adapter("llvmpipe", "Mesa 22.3.6 (LLVM 15.0.6)");
        assert_eq!(mesa_version(&old), Some((22, 3, 6)));
        let note = old_lavapipe_note(&old).expect("22.3.6 is older than 24");
        assert!(note.contains("22.3.6") && note.contains("tools/install-lavapipe.sh"));
        let mut gl = adapter("", "4.5 (Core Profile) Mesa 22.3.6");
        gl.backend = wgpu::Backend::Gl;
        assert_eq!(mesa_version(&gl), Some((22, 3, 6)));
        assert!(
            old_lavapipe_note(&gl).is_none(),
            "only lavapipe is upgraded by the script"
        );
        let mut gpu = adapter("NVIDIA", "580.95.05");
        gpu.device_type = wgpu::DeviceType::DiscreteGpu;
        assert_eq!(mesa_version(&gpu), None);
        assert!(old_lavapipe_note(&gpu).is_none());
        assert_eq!(
            mesa_version(&adapter("llvmpipe", "Mesa 24")),
            Some((24, 0, 0))
        );
    }

    #[test]
    fn requested_limits_are_webgpus_defaults_but_the_buffer_sizes() {
        // A large adapter: everything but the buffer sizes comes back to WebGPU's defaults,
        // which hold every kernel (kernels-tests/backends.rs).
        let big = wgpu::Limits {
            max_storage_buffers_per_shader_stage: 64,
            max_compute_workgroup_storage_size: 65536,
            max_compute_invocations_per_workgroup: 1024,
            max_buffer_size: 1 << 40,
            max_storage_buffer_binding_size: 1 << 32,
            ..wgpu::Limits::default()
        };
        let r = requested_limits(&big);
        let d = wgpu::Limits::default();
        assert_eq!(r.max_storage_buffers_per_shader_stage, 8);
        assert_eq!(
            r.max_compute_workgroup_storage_size,
            d.max_compute_workgroup_storage_size
        );
        assert_eq!(r.max_compute_invocations_per_workgroup, 256);
        assert_eq!(r.max_buffer_size, 1 << 40);
        assert_eq!(r.max_storage_buffer_binding_size, 1 << 32);
        assert!(r.check_limits(&big), "requested within the adapter");
        assert!(check_limits(&r).is_empty(), "and enough for every kernel");
        // A small adapter: never more than it offers (it is then refused by `check_limits`
        // with the limit named, not by wgpu's request).
        let low = wgpu::Limits::downlevel_defaults();
        let r = requested_limits(&low);
        assert!(r.check_limits(&low));
        assert_eq!(r.max_storage_buffers_per_shader_stage, 4);
    }
}
