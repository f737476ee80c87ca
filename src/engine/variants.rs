//! Kernel variants: the one place that knows which variants of a kernel family exist, what
//! each needs from the adapter, and which one runs here.
//!
//! A family (`matmul`, `attention`) has shape classes (a matmul of 4 096 × 256 · 256 × 768
//! and one of 16 × 16 · 16 × 16 want different kernels) and variants. For each (family,
//! class) the choice comes from, in order:
//! 1. `EMERALD_KERNELS=family=variant,family.class=variant,…` (forced; `family=` sets every
//!    class of the family);
//! 2. a run's recorded choices (`kernels` in its config.toml and checkpoint), so that a
//!    resumed run computes with exactly the kernels it started with;
//! 3. the autotune cache (`tune`), when tuning is on for this adapter (`EMERALD_TUNE`:
//!    `auto`, the default, tunes on GPUs and selects by rule on CPU adapters; `on` tunes
//!    everywhere; `off` never tunes);
//! 4. the rule: what is best on the adapter's kind as measured so far (CPU adapters: the
//!    register-blocked kernels written for llvmpipe; GPUs: workgroup-memory tiles and
//!    narrower workgroups).
//!
//! A variant an adapter cannot run (too little workgroup memory, too few invocations per
//! workgroup, a missing feature) is never selected there, whatever asks for it: forcing one
//! is an error that says what the adapter lacks.

use crate::error::{Error, Result};

/// Environment variable forcing variants: `matmul=tiled,attention=wg64,matmul.small=general`.
pub const KERNELS_ENV: &str = "EMERALD_KERNELS";
/// Environment variable of the tuning policy: `auto` (default), `on`, `off`.
pub const TUNE_ENV: &str = "EMERALD_TUNE";

/// What a variant needs from the adapter beyond WebGPU's baseline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Needs {
    /// Bytes of `var<workgroup>` memory.
    pub workgroup_bytes: u32,
    /// Invocations per workgroup.
    pub invocations: u32,
    /// `wgpu::Features::SUBGROUP` (shuffles, broadcasts).
    pub subgroups: bool,
    /// Subgroups of exactly this many lanes, made of consecutive `local_invocation_id.x`
    /// (0: any size). llvmpipe's are 8; a GPU's 32 or 64.
    pub subgroup_lanes: u32,
    /// Uniform buffers per shader stage (the params block included), each bound with up
    /// to 64 KiB.
    pub uniform_buffers: u32,
}

impl Needs {
    const fn basic(invocations: u32) -> Needs {
        Needs {
            workgroup_bytes: 0,
            invocations,
            subgroups: false,
            subgroup_lanes: 0,
            uniform_buffers: 1,
        }
    }
}

/// Bytes of one uniform tile of `matmul_packed`.
pub const UNIFORM_TILE_BYTES: u32 = 65536;

/// One variant of a family.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Variant {
    pub name: &'static str,
    pub needs: Needs,
    /// One line for `emerald-wgpu kernels`.
    pub about: &'static str,
}

/// A kernel family: its shape classes and its variants.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Family {
    pub name: &'static str,
    pub classes: &'static [&'static str],
    pub variants: &'static [Variant],
}

/// Every family with variants. Adding a variant: its entry here, its dispatch in the op,
/// its rule below if it should ever be the default, and it is tuned and tested by name.
pub const FAMILIES: &[Family] = &[
    Family {
        name: "matmul",
        // small: < 2^18 multiply-adds or a side under 16; thin: a side under 64 (im2col of
        // 3-channel convolutions, per-head products); large: the rest.
        classes: &["small", "thin", "large"],
        variants: &[
            Variant {
                name: "general",
                needs: Needs::basic(64),
                about: "any strides, 4×4 outputs per invocation in 32×32 tiles, scalar loads",
            },
            Variant {
                name: "fast",
                needs: Needs::basic(64),
                about: "llvmpipe-shaped: 8×8 outputs per invocation, vec4 loads, no workgroup memory \
                        (K % 4 == 0; falls back to general otherwise)",
            },
            Variant {
                name: "tiled",
                needs: Needs {
                    workgroup_bytes: 16384,
                    invocations: 256,
                    subgroups: false,
                    subgroup_lanes: 0,
                    uniform_buffers: 1,
                },
                about: "GPU-shaped: 64×64 tiles in workgroup memory, K tiles of 16 double-buffered, \
                        4×4 per invocation, any strides",
            },
            Variant {
                name: "tiled_vec4",
                needs: Needs {
                    workgroup_bytes: 16384,
                    invocations: 256,
                    subgroups: false,
                    subgroup_lanes: 0,
                    uniform_buffers: 1,
                },
                about: "tiled with vec4 loads (fast's preconditions; falls back to tiled otherwise)",
            },
            Variant {
                name: "shuffle",
                needs: Needs {
                    workgroup_bytes: 0,
                    invocations: 32,
                    subgroups: true,
                    subgroup_lanes: 8,
                    uniform_buffers: 1,
                },
                about: "llvmpipe-shaped: A loaded once per 8 k by 8 lanes and shared by constant-index \
                        subgroupShuffle, 32 rows × 4 columns per lane, any strides, one dispatch",
            },
            Variant {
                name: "packed",
                needs: Needs {
                    workgroup_bytes: 0,
                    invocations: 32,
                    subgroups: true,
                    subgroup_lanes: 8,
                    uniform_buffers: 9,
                },
                about: "llvmpipe-shaped: both operands packed on the device into 64 KiB uniform tiles \
                        (branch-free loads) + shuffle; a dispatch per block of C (up to 128×128) and 4 K tiles",
            },
        ],
    },
    Family {
        name: "attention",
        classes: &["all"],
        variants: &[
            Variant {
                name: "wg256",
                needs: Needs::basic(256),
                about: "one invocation per (batch, query, head), 256 per workgroup",
            },
            Variant {
                name: "wg64",
                needs: Needs::basic(64),
                about: "the same in workgroups of 64: 4× the workgroups, for GPUs with many cores",
            },
        ],
    },
];

/// The family named `name`.
pub fn family(name: &str) -> Option<&'static Family> {
    FAMILIES.iter().find(|f| f.name == name)
}

/// Why `v` cannot run on an adapter with these limits, features and subgroup sizes
/// (`(min, max)` lanes, as `wgpu::AdapterInfo` gives them), or `None` if it can.
pub fn unsupported(
    v: &Variant,
    limits: &wgpu::Limits,
    features: wgpu::Features,
    subgroup_sizes: (u32, u32),
) -> Option<String> {
    let n = v.needs;
    if n.workgroup_bytes > limits.max_compute_workgroup_storage_size {
        return Some(format!(
            "needs {} bytes of workgroup memory, the adapter offers {}",
            n.workgroup_bytes, limits.max_compute_workgroup_storage_size
        ));
    }
    if n.invocations > limits.max_compute_invocations_per_workgroup {
        return Some(format!(
            "needs {} invocations per workgroup, the adapter offers {}",
            n.invocations, limits.max_compute_invocations_per_workgroup
        ));
    }
    if n.subgroups && !features.contains(wgpu::Features::SUBGROUP) {
        return Some("needs subgroup operations, which the adapter lacks".into());
    }
    if n.subgroup_lanes != 0 && subgroup_sizes != (n.subgroup_lanes, n.subgroup_lanes) {
        return Some(format!(
            "needs subgroups of exactly {} lanes, the adapter's are {}–{}",
            n.subgroup_lanes, subgroup_sizes.0, subgroup_sizes.1
        ));
    }
    if n.uniform_buffers > limits.max_uniform_buffers_per_shader_stage {
        return Some(format!(
            "needs {} uniform buffers per shader stage, the adapter offers {}",
            n.uniform_buffers, limits.max_uniform_buffers_per_shader_stage
        ));
    }
    if n.uniform_buffers > 1 && limits.max_uniform_buffer_binding_size < UNIFORM_TILE_BYTES as u64 {
        return Some(format!(
            "needs uniform bindings of {UNIFORM_TILE_BYTES} bytes, the adapter offers {}",
            limits.max_uniform_buffer_binding_size
        ));
    }
    None
}

/// The rule: the variant of (family, class) on an adapter of this kind, among those it can
/// run (`ok`). Tests and CI select by this rule, never by timing.
pub fn rule(family: &str, class: &str, cpu: bool, ok: impl Fn(&str) -> bool) -> &'static str {
    let prefs: &[&'static str] = match (family, class, cpu) {
        // CPU adapters: measured on lavapipe 2026-12-16 (BENCHMARKS.md, issue 14): shuffle
        // 1.6–5× fast on the model's shapes; packed gains ~5 % on big squares only and loses
        // on the model's (a dispatch per block: a small world-model update 2.22 s with
        // packed, 1.99 s with shuffle), so it is left to tuning and forcing.
        ("matmul", "small", true) => &["shuffle", "general"],
        ("matmul", _, true) => &["shuffle", "fast", "general"],
        ("matmul", "small", false) => &["general"],
        ("matmul", _, false) => &["tiled_vec4", "tiled", "general"],
        ("attention", _, true) => &["wg256"],
        ("attention", _, false) => &["wg64", "wg256"],
        _ => &[],
    };
    let fallback = family_first(family);
    prefs.iter().copied().find(|v| ok(v)).unwrap_or(fallback)
}

fn family_first(family: &str) -> &'static str {
    self::family(family)
        .and_then(|f| f.variants.first())
        .map(|v| v.name)
        .unwrap_or("")
}

/// One (family, class) → variant entry.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Choice {
    pub family: &'static str,
    pub class: &'static str,
    pub variant: &'static str,
}

/// Parses `family=variant` / `family.class=variant` lists (comma-separated) into choices,
/// checking every name; `what` names the source in errors.
pub fn parse_choices(text: &str, what: &str) -> Result<Vec<Choice>> {
    let mut out = Vec::new();
    for item in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let (key, var) = item.split_once('=').ok_or_else(|| {
            Error::Invalid(format!(
                "{what}: `{item}` is not family=variant or family.class=variant, e.g. matmul=tiled"
            ))
        })?;
        let (fam, class) = match key.trim().split_once('.') {
            Some((f, c)) => (f.trim(), Some(c.trim())),
            None => (key.trim(), None),
        };
        let f = family(fam).ok_or_else(|| {
            Error::Invalid(format!(
                "{what}: no kernel family `{fam}`; families: {}",
                FAMILIES
                    .iter()
                    .map(|f| f.name)
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })?;
        let v = f
            .variants
            .iter()
            .find(|v| v.name == var.trim())
            .ok_or_else(|| {
                Error::Invalid(format!(
                    "{what}: `{fam}` has no variant `{}`; variants: {}",
                    var.trim(),
                    f.variants
                        .iter()
                        .map(|v| v.name)
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            })?;
        let classes: Vec<&'static str> = match class {
            None => f.classes.to_vec(),
            Some(c) => vec![*f.classes.iter().find(|x| **x == c).ok_or_else(|| {
                Error::Invalid(format!(
                    "{what}: `{fam}` has no shape class `{c}`; classes: {}",
                    f.classes.join(", ")
                ))
            })?],
        };
        for class in classes {
            out.retain(|c: &Choice| !(c.family == f.name && c.class == class));
            out.push(Choice {
                family: f.name,
                class,
                variant: v.name,
            });
        }
    }
    Ok(out)
}

/// `family.class=variant,…` (every class spelled out), the form runs record.
pub fn format_choices(choices: &[Choice]) -> String {
    choices
        .iter()
        .map(|c| format!("{}.{}={}", c.family, c.class, c.variant))
        .collect::<Vec<_>>()
        .join(",")
}

/// The tuning policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TunePolicy {
    /// Tune on GPUs, rule on CPU adapters.
    Auto,
    On,
    Off,
}

impl TunePolicy {
    pub fn from_env() -> Result<TunePolicy> {
        match std::env::var(TUNE_ENV)
            .unwrap_or_default()
            .trim()
            .to_ascii_lowercase()
            .as_str()
        {
            "" | "auto" => Ok(TunePolicy::Auto),
            "1" | "on" | "yes" => Ok(TunePolicy::On),
            "0" | "off" | "no" => Ok(TunePolicy::Off),
            v => Err(Error::Invalid(format!(
                "{TUNE_ENV}={v}: choose auto (tune on GPUs), on or off"
            ))),
        }
    }
    pub fn tunes(self, cpu: bool) -> bool {
        match self {
            TunePolicy::Auto => !cpu,
            TunePolicy::On => true,
            TunePolicy::Off => false,
        }
    }
}

/// Where a choice came from (for `emerald-wgpu kernels` and logs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    Forced,
    Recorded,
    Tuned,
    Rule,
}

impl std::fmt::Display for Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Source::Forced => "forced",
            Source::Recorded => "recorded with the run",
            Source::Tuned => "tuned",
            Source::Rule => "rule",
        })
    }
}

/// The live selection of one device: what has been decided so far, and how.
#[derive(Debug, Clone)]
pub struct Selection {
    pub cpu: bool,
    pub policy: TunePolicy,
    forced: Vec<Choice>,
    pub(crate) decided: Vec<(Choice, Source)>,
}

impl Selection {
    pub(crate) fn new(cpu: bool, policy: TunePolicy, forced: Vec<Choice>) -> Selection {
        Selection {
            cpu,
            policy,
            forced,
            decided: Vec::new(),
        }
    }

    pub(crate) fn get(&self, family: &str, class: &str) -> Option<(&'static str, Source)> {
        self.decided
            .iter()
            .find(|(c, _)| c.family == family && c.class == class)
            .map(|(c, s)| (c.variant, *s))
    }

    pub(crate) fn forced(&self, family: &str, class: &str) -> Option<&'static str> {
        self.forced
            .iter()
            .find(|c| c.family == family && c.class == class)
            .map(|c| c.variant)
    }

    pub(crate) fn set(&mut self, c: Choice, s: Source) {
        self.decided
            .retain(|(d, _)| !(d.family == c.family && d.class == c.class));
        self.decided.push((c, s));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn choices_parse_and_round_trip() {
        let c = parse_choices("matmul=tiled, attention=wg64,matmul.small=general", "test")
            .expect("parse");
        let s = format_choices(&c);
        assert_eq!(
            s,
            "matmul.thin=tiled,matmul.large=tiled,attention.all=wg64,matmul.small=general"
        );
        assert_eq!(parse_choices(&s, "again").expect("again"), c);
    }

    #[test]
    fn bad_choices_name_the_valid_ones() {
        let e = parse_choices("matmull=tiled", "X").expect_err("family");
        assert!(e.to_string().contains("families: matmul, attention"), "{e}");
        let e = parse_choices("matmul=fastest", "X").expect_err("variant");
        assert!(e.to_string().contains("general, fast, tiled"), "{e}");
        let e = parse_choices("matmul.huge=tiled", "X").expect_err("class");
        assert!(e.to_string().contains("small, thin, large"), "{e}");
        let e = parse_choices("matmul", "X").expect_err("no =");
        assert!(e.to_string().contains("family=variant"), "{e}");
    }

    #[test]
    fn variants_an_adapter_cannot_run_are_refused_by_the_rule() {
        // WebGPU's downlevel limits give 16 352 bytes of workgroup memory: not the tiles' 16 KiB.
        let low = wgpu::Limits::downlevel_defaults();
        let tiled = family("matmul").expect("matmul").variants[2];
        let why = unsupported(&tiled, &low, wgpu::Features::empty(), (8, 8)).expect("refused");
        assert!(why.contains("16384 bytes of workgroup memory"), "{why}");
        let ok = |v: &str| {
            let f = family("matmul").expect("matmul");
            let v = f.variants.iter().find(|x| x.name == v).expect("variant");
            unsupported(v, &low, wgpu::Features::empty(), (8, 8)).is_none()
        };
        assert_eq!(rule("matmul", "large", false, ok), "general");
        assert_eq!(rule("matmul", "large", false, |_| true), "tiled_vec4");
        assert_eq!(rule("matmul", "large", true, |_| true), "shuffle");
        assert_eq!(rule("matmul", "small", true, |_| true), "shuffle");
        // Without subgroups of 8 lanes (a GPU, or an adapter lacking the feature) the CPU
        // rule falls back to the kernels that need none.
        let gpu_like = |v: &str| {
            let f = family("matmul").expect("matmul");
            let v = f.variants.iter().find(|x| x.name == v).expect("variant");
            unsupported(
                v,
                &wgpu::Limits::default(),
                wgpu::Features::SUBGROUP,
                (32, 64),
            )
            .is_none()
        };
        assert_eq!(rule("matmul", "large", true, gpu_like), "fast");
        assert_eq!(rule("matmul", "thin", true, gpu_like), "fast");
        assert_eq!(rule("matmul", "small", true, gpu_like), "general");
        let shuffle = family("matmul").expect("matmul").variants[4];
        let why = unsupported(
            &shuffle,
            &wgpu::Limits::default(),
            wgpu::Features::SUBGROUP,
            (32, 64),
        )
        .expect("refused");
        assert!(why.contains("exactly 8 lanes"), "{why}");
        let why = unsupported(
            &shuffle,
            &wgpu::Limits::default(),
            wgpu::Features::empty(),
            (8, 8),
        )
        .expect("refused");
        assert!(why.contains("subgroup operations"), "{why}");
        let packed = family("matmul").expect("matmul").variants[5];
        let few = wgpu::Limits {
            max_uniform_buffers_per_shader_stage: 8,
            ..Default::default()
        };
        let why = unsupported(&packed, &few, wgpu::Features::SUBGROUP, (8, 8)).expect("refused");
        assert!(why.contains("9 uniform buffers"), "{why}");
        assert_eq!(rule("attention", "all", false, |_| true), "wg64");
        assert!(
            unsupported(
                &tiled,
                &wgpu::Limits::default(),
                wgpu::Features::empty(),
                (32, 32)
            )
            .is_none()
        );
    }
}
