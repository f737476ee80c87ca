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
//! 3. the autotune cache (`tune`), when tuning is on (`EMERALD_TUNE`: `auto`, the default,
//!    and `on` tune once per adapter and driver — every variant on GPUs, the rule's
//!    candidates per class on CPU adapters; `off` never tunes, and tests and CI set it);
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

/// What a kernel needs from the adapter: what `backends::Specialised::needs` reflects from a
/// shader, and what each variant below declares (the test `kernels-tests/backends.rs` holds
/// the two equal).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Needs {
    /// Storage buffers per shader stage.
    pub storage_buffers: u32,
    /// Uniform buffers per shader stage (the params block included), each bound with up
    /// to 64 KiB.
    pub uniform_buffers: u32,
    /// Bytes of `var<workgroup>` memory.
    pub workgroup_bytes: u32,
    /// Invocations per workgroup.
    pub invocations: u32,
    /// `wgpu::Features::SUBGROUP` (shuffles, broadcasts).
    pub subgroups: bool,
    /// Subgroups of exactly this many lanes, made of consecutive `local_invocation_id.x`
    /// (0: any size). llvmpipe's are 8; a GPU's 32 or 64. Not visible in a shader: declared.
    pub subgroup_lanes: u32,
    /// `wgpu::Features::SHADER_F16` (`enable f16;`).
    pub shader_f16: bool,
}

impl Needs {
    const fn basic(storage_buffers: u32, invocations: u32) -> Needs {
        Needs {
            storage_buffers,
            uniform_buffers: 1,
            workgroup_bytes: 0,
            invocations,
            subgroups: false,
            subgroup_lanes: 0,
            shader_f16: false,
        }
    }

    /// The larger of each need.
    pub fn max(self, o: Needs) -> Needs {
        Needs {
            storage_buffers: self.storage_buffers.max(o.storage_buffers),
            uniform_buffers: self.uniform_buffers.max(o.uniform_buffers),
            workgroup_bytes: self.workgroup_bytes.max(o.workgroup_bytes),
            invocations: self.invocations.max(o.invocations),
            subgroups: self.subgroups || o.subgroups,
            subgroup_lanes: self.subgroup_lanes.max(o.subgroup_lanes),
            shader_f16: self.shader_f16 || o.shader_f16,
        }
    }

    /// Each need above what `limits` offers, as `limit: needs N, the adapter offers M`.
    pub fn over(&self, limits: &wgpu::Limits) -> Vec<String> {
        [
            (
                "max_storage_buffers_per_shader_stage",
                self.storage_buffers,
                limits.max_storage_buffers_per_shader_stage,
            ),
            (
                "max_uniform_buffers_per_shader_stage",
                self.uniform_buffers,
                limits.max_uniform_buffers_per_shader_stage,
            ),
            (
                "max_compute_workgroup_storage_size",
                self.workgroup_bytes,
                limits.max_compute_workgroup_storage_size,
            ),
            (
                "max_compute_invocations_per_workgroup",
                self.invocations,
                limits.max_compute_invocations_per_workgroup,
            ),
        ]
        .into_iter()
        .filter(|(_, need, offer)| need > offer)
        .map(|(name, need, offer)| format!("{name}: needs {need}, the adapter offers {offer}"))
        .collect()
    }
}

/// What every kernel outside the variants below needs at most: checked against the adapter
/// when a device is opened (`device::check_limits`), so an adapter that offers less is
/// refused with the limit named, not failed at its first dispatch. The backends test holds
/// this equal to the maximum it reflects from the shaders.
pub const BASELINE: Needs = Needs {
    // MaskGIT's bitonic sort (8 KiB) is a variant of its own since issue 33.
    workgroup_bytes: 1024,
    // layer_norm's backward with its residual and SiLU inputs (shaders/layer_norm.wgsl).
    ..Needs::basic(7, 256)
};

/// Bytes of one uniform tile of `matmul_packed`.
pub const UNIFORM_TILE_BYTES: u32 = 65536;

/// A kernel that only one variant dispatches: its file, entry point, and the override
/// constant that tells variants sharing a file apart (attention's workgroup size `WG`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KernelRef {
    pub shader: &'static str,
    pub entry: &'static str,
    pub constant: Option<(&'static str, f64)>,
}

const fn k(shader: &'static str, entry: &'static str) -> KernelRef {
    KernelRef {
        shader,
        entry,
        constant: None,
    }
}

const fn kc(shader: &'static str, entry: &'static str, name: &'static str, v: f64) -> KernelRef {
    KernelRef {
        shader,
        entry,
        constant: Some((name, v)),
    }
}

const ATTENTION_ENTRIES: [&str; 5] = [
    "attn_bounds",
    "attn_forward",
    "attn_backward_q",
    "attn_backward_kv",
    "attn_backward_pos",
];

const fn attention(wg: f64) -> [KernelRef; 5] {
    let e = ATTENTION_ENTRIES;
    [
        kc("rel_pos_attention", e[0], "WG", wg),
        kc("rel_pos_attention", e[1], "WG", wg),
        kc("rel_pos_attention", e[2], "WG", wg),
        kc("rel_pos_attention", e[3], "WG", wg),
        kc("rel_pos_attention", e[4], "WG", wg),
    ]
}

const ATTENTION_WG256: [KernelRef; 5] = attention(256.0);
const ATTENTION_WG64: [KernelRef; 5] = attention(64.0);

/// One variant of a family.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Variant {
    pub name: &'static str,
    /// The most any of its kernels needs.
    pub needs: Needs,
    /// The kernels it dispatches that no other variant does (the ones it falls back to are
    /// their own variant's).
    pub kernels: &'static [KernelRef],
    /// One line for `emerald-wgpu kernels`.
    pub about: &'static str,
}

/// A kernel family: its shape classes and its variants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Family {
    pub name: &'static str,
    pub classes: &'static [&'static str],
    pub variants: &'static [Variant],
}

const TILES: Needs = Needs {
    storage_buffers: 3,
    uniform_buffers: 1,
    workgroup_bytes: 16384,
    invocations: 256,
    subgroups: false,
    subgroup_lanes: 0,
    shader_f16: false,
};

/// `matmul_shuffle.wgsl`'s kernels: 8 lanes × up to 4 SIMD groups, shuffles of 8 lanes.
const SHUFFLE: Needs = Needs {
    storage_buffers: 4,
    uniform_buffers: 1,
    workgroup_bytes: 0,
    invocations: 32,
    subgroups: true,
    subgroup_lanes: 8,
    shader_f16: false,
};

/// `matmul_pack.wgsl` + `matmul_packed`: 8 tiles and the parameters in uniform bindings.
const PACKED: Needs = Needs {
    storage_buffers: 2,
    uniform_buffers: 9,
    workgroup_bytes: 0,
    invocations: 64,
    subgroups: true,
    subgroup_lanes: 8,
    shader_f16: false,
};

/// Every family with variants. Adding a variant: its entry here, its dispatch in the op,
/// its rule below if it should ever be the default, and it is tuned and tested by name.
/// This table is the one place that says which variant needs which adapter feature and
/// limit; `unsupported` reads it, and nothing selects a variant `unsupported` refuses.
pub const FAMILIES: &[Family] = &[
    Family {
        name: "matmul",
        // small: < 2^18 multiply-adds or a side under 16; thin: a side under 64 (im2col of
        // 3-channel convolutions, per-head products); big: M, N ≥ 128, K ≥ 32 and 2^23
        // multiply-adds (ops::matmul::shape_class); large: the rest. `big` was split
        // out of `large` (issue 25): a run recorded before takes large's choice for it.
        classes: &["small", "thin", "large", "big"],
        variants: &[
            Variant {
                name: "general",
                needs: Needs::basic(3, 64),
                kernels: &[k("matmul", "matmul_general")],
                about: "any strides, 4×4 outputs per invocation in 32×32 tiles, scalar loads",
            },
            Variant {
                name: "fast",
                needs: Needs::basic(3, 64),
                kernels: &[k("matmul", "matmul_fast")],
                about: "llvmpipe-shaped: 8×8 outputs per invocation, vec4 loads, no workgroup memory \
                        (K % 4 == 0; falls back to general otherwise)",
            },
            Variant {
                name: "tiled",
                needs: TILES,
                kernels: &[k("matmul", "matmul_tiled")],
                about: "GPU-shaped: 64×64 tiles in workgroup memory, K tiles of 16 double-buffered, \
                        4×4 per invocation, any strides",
            },
            Variant {
                name: "tiled_vec4",
                needs: TILES,
                kernels: &[k("matmul", "matmul_tiled_vec4")],
                about: "tiled with vec4 loads (fast's preconditions; falls back to tiled otherwise)",
            },
            Variant {
                name: "shuffle",
                // fused_mlp binds the parameters, four inputs and its output.
                needs: Needs {
                    storage_buffers: 6,
                    ..SHUFFLE
                },
                kernels: &[
                    k("matmul_shuffle", "matmul_shuffle"),
                    k("matmul_shuffle", "matmul_shuffle_b4"),
                    k("matmul_shuffle", "matmul_shuffle_bt4"),
                    k("matmul_shuffle", "matmul_shuffle_n1"),
                    k("fused_mlp", "fused_mlp"),
                ],
                about: "llvmpipe-shaped: A loaded once per 8 k by 8 lanes and shared by constant-index \
                        subgroupShuffle, 32 rows × 4 columns per lane (1 for products ≤ 8 wide), \
                        any strides, one dispatch; and, off the tape, a narrow MLP (latent \
                        projections, concat, Linear → LN → SiLU layers up to 256 wide) in one \
                        dispatch, a row per lane",
            },
            Variant {
                name: "packed",
                needs: PACKED,
                kernels: &[
                    k("matmul_pack", "matmul_pack"),
                    k("matmul_shuffle", "matmul_packed"),
                ],
                about: "llvmpipe-shaped: both operands packed on the device into 64 KiB uniform tiles \
                        (branch-free loads) + shuffle; a dispatch per block of C (up to 128×128) and 4 K tiles",
            },
            Variant {
                name: "tiled_f16",
                needs: Needs {
                    storage_buffers: 3,
                    uniform_buffers: 1,
                    workgroup_bytes: 8192,
                    invocations: 256,
                    subgroups: false,
                    subgroup_lanes: 0,
                    shader_f16: true,
                },
                kernels: &[
                    k("matmul_f16", "to_f16"),
                    k("matmul_f16", "matmul_tiled_f16"),
                ],
                about: "GPU-shaped, for imagination: tiled with f16 operands (A rounded into f16 tiles, \
                        B read from an f16 copy, a parameter's made once per half-precision scope) \
                        and f32 accumulation, in products no gradient flows through inside \
                        Gpu::half_precision; tiled_vec4's kernels (or general's) everywhere else",
            },
        ],
    },
    Family {
        name: "conv",
        classes: &["all"],
        variants: &[
            Variant {
                name: "im2col",
                needs: Needs::basic(2, 256),
                kernels: &[k("conv2d", "im2col")],
                about: "the patch matrix written by im2col, then the selected matmul (chunks of \
                        frames within 32 MiB of patches)",
            },
            Variant {
                name: "implicit",
                needs: SHUFFLE,
                kernels: &[
                    k("matmul_shuffle", "conv_implicit"),
                    k("matmul_shuffle", "conv_implicit_b4"),
                    k("matmul_shuffle", "conv_implicit_n1"),
                    k("conv_transpose", "conv_transpose_gather"),
                    k("conv_transpose", "conv_transpose_block"),
                ],
                about: "llvmpipe-shaped: shuffle's GEMM with A's loads addressed into the image \
                        (forward, weight gradients, the transposed convolution's input gradient): \
                        no patch matrix, bias in the store; at ≤ 16 channels the transposed \
                        convolution's forward pass and a strided one's input gradient in the \
                        gather form (conv_transpose_gather; by 2×2 blocks at stride 2, \
                        conv_transpose_block), no patch matrix either",
            },
            Variant {
                name: "packed",
                needs: PACKED,
                kernels: &[
                    k("matmul_pack", "conv_pack"),
                    k("matmul_pack", "matmul_pack"),
                    k("matmul_shuffle", "matmul_packed"),
                    k("conv_transpose", "conv_transpose_gather"),
                    k("conv_transpose", "conv_transpose_block"),
                ],
                about: "llvmpipe-shaped: implicit's products on packed's core: each chunk's patches \
                        packed straight from the image into 64 KiB uniform tiles (no patch matrix \
                        written), then matmul_packed; implicit for products of at most 32 columns \
                        and where the tiles would not fit",
            },
        ],
    },
    Family {
        name: "maskgit",
        // short: rows of at most 128 tokens (ops::maskgit::select_class); long: the rest
        // (the paper's 512).
        classes: &["short", "long"],
        variants: &[
            Variant {
                name: "bitonic",
                needs: Needs {
                    workgroup_bytes: 8192,
                    ..Needs::basic(3, 256)
                },
                kernels: &[k("maskgit", "maskgit_select")],
                about: "one 256-wide workgroup per sample: a bitonic sort of (conf, index) in \
                        workgroup memory, O(log² L) barriered stages",
            },
            Variant {
                name: "count",
                needs: Needs {
                    workgroup_bytes: 4096,
                    ..Needs::basic(7, 64)
                },
                kernels: &[
                    k("maskgit", "maskgit_select_count"),
                    k("categorical", "maskgit_step"),
                ],
                about: "one invocation per token: its rank counted over the sample's L tokens, \
                        no workgroup memory and no barrier (O(L) loads per token); off the tape, \
                        between two decoding passes, the merge, the next confidences, this \
                        selection and the tokens in one workgroup per sample (the confidences \
                        in workgroup memory, one barrier)",
            },
        ],
    },
    Family {
        name: "mha",
        classes: &["all"],
        variants: &[
            Variant {
                name: "matmul",
                // No kernels of its own: what it runs is the matmul family's and softmax's.
                needs: Needs {
                    storage_buffers: 0,
                    uniform_buffers: 0,
                    workgroup_bytes: 0,
                    invocations: 0,
                    subgroups: false,
                    subgroup_lanes: 0,
                    shader_f16: false,
                },
                kernels: &[],
                about: "bidirectional attention off the tape as the matmul family's two per-head \
                        products around a scale and a softmax (read in place on shuffle)",
            },
            Variant {
                name: "fused",
                needs: Needs {
                    storage_buffers: 5,
                    uniform_buffers: 1,
                    workgroup_bytes: 4096,
                    invocations: 32,
                    subgroups: true,
                    subgroup_lanes: 8,
                    shader_f16: false,
                },
                kernels: &[
                    k("multi_head_attention", "mha_fused"),
                    k("maskgit_predict", "maskgit_predict"),
                ],
                about: "llvmpipe-shaped: one dispatch, 8 queries per SIMD group sharing each key and \
                        value row by shuffles, online softmax (heads up to 32 wide; matmul's \
                        otherwise, and for dropout); and, for predictors up to 16 wide, a whole \
                        MaskGIT pass after its input tables in one dispatch",
            },
        ],
    },
    Family {
        name: "attention",
        classes: &["all"],
        variants: &[
            Variant {
                name: "wg256",
                // attn_backward_q binds 8 storage buffers (the biases and bounds share one).
                needs: Needs::basic(8, 256),
                kernels: &ATTENTION_WG256,
                about: "one invocation per (batch, query, head), 256 per workgroup",
            },
            Variant {
                name: "wg64",
                needs: Needs::basic(8, 64),
                kernels: &ATTENTION_WG64,
                about: "the same in workgroups of 64: 4× the workgroups, for GPUs with many cores",
            },
        ],
    },
];

/// The most any kernel needs: `BASELINE` and every variant's needs together (what the
/// device is opened with, `device::requested_limits`, where the adapter offers it).
pub fn engine_needs() -> Needs {
    FAMILIES
        .iter()
        .flat_map(|f| f.variants.iter())
        .fold(BASELINE, |acc, v| acc.max(v.needs))
}

/// What `limits` lack for the engine, one line each: the needs of every kernel outside the
/// variants (`BASELINE`), and each family none of whose variants fits. Empty: the adapter
/// can run every op.
pub fn limits_short(limits: &wgpu::Limits) -> Vec<String> {
    let mut out = BASELINE.over(limits);
    for f in FAMILIES {
        let least = f
            .variants
            .iter()
            .map(|v| (v.name, v.needs.over(limits)))
            .min_by_key(|(_, o)| o.len());
        if let Some((name, over)) = least
            && !over.is_empty()
        {
            out.push(format!(
                "{} (no variant fits; {name}): {}",
                f.name,
                over.join(", ")
            ));
        }
    }
    out
}

/// The variant that owns the pipeline (`shader`, `entry`, `constants`), or `None` for a
/// kernel every adapter runs (`BASELINE`).
pub fn owner(
    shader: &str,
    entry: &str,
    constants: &[(&str, f64)],
) -> Option<(&'static Family, &'static Variant)> {
    users(shader, entry, constants).into_iter().next()
}

/// Every variant whose kernels include the pipeline, `owner` first: a kernel may serve
/// variants of two families (conv `packed` runs matmul `packed`'s GEMM).
pub fn users(
    shader: &str,
    entry: &str,
    constants: &[(&str, f64)],
) -> Vec<(&'static Family, &'static Variant)> {
    let mut out = Vec::new();
    for f in FAMILIES {
        let first = f.variants.iter().find(|v| {
            v.kernels.iter().any(|kr| {
                // A pipeline that leaves the telling constant at its default is the first
                // variant's (whose value is the shader's default).
                kr.shader == shader
                    && kr.entry == entry
                    && kr.constant.is_none_or(|c| {
                        constants.contains(&c) || !constants.iter().any(|(n, _)| *n == c.0)
                    })
            })
        });
        out.extend(first.map(|v| (f, v)));
    }
    out
}

/// The family named `name`.
pub fn family(name: &str) -> Option<&'static Family> {
    FAMILIES.iter().find(|f| f.name == name)
}

/// Why `v` cannot run on an adapter of this back end with these limits, features and
/// subgroup sizes (`(min, max)` lanes, as `wgpu::AdapterInfo` gives them), or `None` if it can.
pub fn unsupported(
    v: &Variant,
    backend: wgpu::Backend,
    limits: &wgpu::Limits,
    features: wgpu::Features,
    subgroup_sizes: (u32, u32),
) -> Option<String> {
    let n = v.needs;
    if n.storage_buffers > limits.max_storage_buffers_per_shader_stage {
        return Some(format!(
            "needs {} storage buffers per shader stage, the adapter offers {}",
            n.storage_buffers, limits.max_storage_buffers_per_shader_stage
        ));
    }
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
    // wgpu 30's GL back end has no subgroup operations (it never offers the feature); said
    // here too so that no adapter's report can select a subgroup kernel there.
    if n.subgroups && backend == wgpu::Backend::Gl {
        return Some("needs subgroup operations, which wgpu's GL back end does not have".into());
    }
    // naga's GLSL writer has no f16; wgpu's GL back end never offers SHADER_F16.
    if n.shader_f16 && backend == wgpu::Backend::Gl {
        return Some("needs f16 in shaders, which wgpu's GL back end does not have".into());
    }
    if n.shader_f16 && !features.contains(wgpu::Features::SHADER_F16) {
        return Some("needs f16 in shaders (SHADER_F16), which the adapter lacks".into());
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
/// run (`ok`). Tests and CI select by this rule, never by timing (`tools/test.sh` and
/// `.cargo/config.toml` set `EMERALD_TUNE=off`).
pub fn rule(family: &str, class: &str, cpu: bool, ok: impl Fn(&str) -> bool) -> &'static str {
    let fallback = family_first(family);
    candidates(family, class, cpu)
        .iter()
        .copied()
        .find(|v| ok(v))
        .unwrap_or(fallback)
}

/// The variants shaped for (family, class) on an adapter of this kind, the rule's first.
/// On CPU adapters the tuner times only these: which of `packed` and `shuffle` wins the
/// `big` products (and `packed` or `implicit` the convolutions) depends on the machine —
/// `packed` was 3.0–3.2× `shuffle` at 1024³ on one 2-core EPYC VM and 0.69× on another
/// (BENCHMARKS.md, issue 25) — while the GPU-shaped tiles are never close on llvmpipe.
pub fn candidates(family: &str, class: &str, cpu: bool) -> &'static [&'static str] {
    match (family, class, cpu) {
        // CPU adapters: measured on lavapipe 2026-12-16 (BENCHMARKS.md, issue 14): shuffle
        // 1.6–5× fast on the model's shapes; packed loses on the small preset's (a dispatch
        // per block: a small world-model update 2.22 s with packed, 1.99 s with shuffle)
        // but is 1.8–3.3× shuffle on `big` products (2026-12-18, issue 25).
        ("matmul", "small", true) => &["shuffle", "general"],
        ("matmul", "big", true) => &["packed", "shuffle", "fast", "general"],
        ("matmul", _, true) => &["shuffle", "fast", "general"],
        ("matmul", "small", false) => &["general"],
        // GPUs: f16 operands for imagination's products where the adapter has SHADER_F16
        // (the training products of these classes run tiled_vec4's f32 kernels).
        ("matmul", "large" | "big", false) => &["tiled_f16", "tiled_vec4", "tiled", "general"],
        ("matmul", _, false) => &["tiled_vec4", "tiled", "general"],
        // 1.48× implicit and 1.29× im2col over the paper model's convolutions forward +
        // backward (examples/conv_variants, 64 frames, 2026-12-18).
        ("conv", _, true) => &["packed", "implicit", "im2col"],
        ("conv", _, false) => &["im2col"],
        // Rows of 64 tokens (the learn preset's 4×4×4 latent), 64 samples on lavapipe:
        // bitonic 5.9–8.5 ms a dispatch, count 0.6–1.0 ms (BENCHMARKS.md, issue 33).
        // Long rows (the paper's 512 tokens) keep the sort: count's O(L) loads per token.
        ("maskgit", "short", _) => &["count", "bitonic"],
        ("maskgit", "long", _) => &["bitonic", "count"],
        // MaskGIT's attention in imagination: fused took learn imagination with heads from
        // 3 220 to 3 790 frames/s on lavapipe (BENCHMARKS.md, issue 33). It needs 8-lane
        // subgroups, so GPUs keep the products.
        ("mha", _, true) => &["fused", "matmul"],
        ("mha", _, false) => &["matmul"],
        ("attention", _, true) => &["wg256"],
        ("attention", _, false) => &["wg64", "wg256"],
        _ => &[],
    }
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

/// Shape classes split out of another since runs began recording their kernels:
/// (family, new class, the class its shapes belonged to).
const SPLIT_CLASSES: &[(&str, &str, &str)] = &[("matmul", "big", "large")];

/// Families added since runs began recording their kernels whose rule computes other values
/// than the engine did before the family existed, with the variant that computes as it did
/// (issue 33: attention off the tape as products; `fused` is not `matmul` to the last bit).
/// `maskgit` is not here: its `count` is bit for bit `bitonic`, so an old record leaves it
/// to the rule, as fast as a new run and computing the same.
const ADDED_FAMILIES: &[(&str, &str)] = &[("mha", "matmul")];

/// A run's recorded choices (`parse_choices`), where a record from before a class was split
/// out of another gives the new class the old one's variant: the products it names ran
/// with that variant, so the resumed run computes them as before. A run's own record (every
/// entry `family.class=variant`, as `format_choices` writes it, matmul among them) that
/// lacks a family added since gives it the variant of the code before it; a choice typed
/// for a new run (`--set kernels=matmul=tiled`) leaves the other families to the rule.
pub fn parse_recorded(text: &str, what: &str) -> Result<Vec<Choice>> {
    let mut out = parse_choices(text, what)?;
    let items: Vec<&str> = text
        .split(',')
        .map(str::trim)
        .filter(|i| !i.is_empty())
        .collect();
    let a_record = !items.is_empty()
        && items
            .iter()
            .all(|i| i.split_once('=').is_some_and(|(k, _)| k.contains('.')))
        && out.iter().any(|c| c.family == "matmul");
    for &(fam, old) in ADDED_FAMILIES {
        if a_record && !out.iter().any(|c| c.family == fam) {
            out.extend(parse_choices(&format!("{fam}={old}"), what)?);
        }
    }
    for &(fam, new, old) in SPLIT_CLASSES {
        let has = |class: &str| {
            out.iter()
                .find(|c| c.family == fam && c.class == class)
                .cloned()
        };
        if let (None, Some(from)) = (has(new), has(old)) {
            out.push(Choice { class: new, ..from });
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
    /// Tune (once per adapter and driver, cached): every variant on GPUs, the rule's
    /// candidates on CPU adapters.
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
                "{TUNE_ENV}={v}: choose auto (tune once per adapter, cached), on or off"
            ))),
        }
    }
    /// Whether variants are chosen by timing (`On` and `Auto` alike: `On` is kept for
    /// the scripts that name it).
    pub fn tunes(self) -> bool {
        self != TunePolicy::Off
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

    /// Whether the rule may pick matmul variant `name` on an adapter with these facts.
    fn matmul_selectable(
        name: &str,
        backend: wgpu::Backend,
        limits: &wgpu::Limits,
        features: wgpu::Features,
        subgroup_sizes: (u32, u32),
    ) -> bool {
        let f = family("matmul").expect("matmul");
        let v = f.variants.iter().find(|x| x.name == name).expect("variant");
        unsupported(v, backend, limits, features, subgroup_sizes).is_none()
    }

    #[test]
    fn choices_parse_and_round_trip() {
        let c = parse_choices("matmul=tiled, attention=wg64,matmul.small=general", "test")
            .expect("parse");
        let s = format_choices(&c);
        assert_eq!(
            s,
            "matmul.thin=tiled,matmul.large=tiled,matmul.big=tiled,attention.all=wg64,\
             matmul.small=general"
        );
        assert_eq!(parse_choices(&s, "again").expect("again"), c);
    }

    #[test]
    fn a_record_from_before_a_split_gives_the_new_class_the_old_ones_choice() {
        let old = "matmul.small=shuffle,matmul.thin=shuffle,matmul.large=fast,conv.all=im2col";
        let c = parse_recorded(old, "test").expect("parse");
        assert!(c.contains(&Choice {
            family: "matmul",
            class: "big",
            variant: "fast"
        }));
        // A record that names the class keeps its own choice.
        let c = parse_recorded("matmul.large=fast,matmul.big=packed", "test").expect("parse");
        let big: Vec<_> = c.iter().filter(|c| c.class == "big").collect();
        assert_eq!(big.len(), 1);
        assert_eq!(big[0].variant, "packed");
        // Nothing is made up for a family the record does not name.
        assert!(
            parse_recorded("attention=wg64", "test")
                .expect("parse")
                .len()
                == 1
        );
        // A record from before the mha family runs it as the code before it did (maskgit's
        // variants compute alike: the rule's); one that names them keeps its own choice.
        let c = parse_recorded(
            "matmul.small=shuffle,matmul.thin=shuffle,matmul.large=shuffle,matmul.big=packed,\
             conv.all=packed,attention.all=wg256",
            "test",
        )
        .expect("parse");
        let of = |c: &[Choice], fam: &str| -> Vec<&'static str> {
            c.iter()
                .filter(|x| x.family == fam)
                .map(|x| x.variant)
                .collect()
        };
        assert!(of(&c, "maskgit").is_empty());
        assert_eq!(of(&c, "mha"), ["matmul"]);
        let c = parse_recorded(
            "matmul.small=shuffle,maskgit.short=count,mha.all=fused",
            "test",
        )
        .expect("parse");
        assert_eq!(of(&c, "maskgit"), ["count"]);
        assert_eq!(of(&c, "mha"), ["fused"]);
        // A choice typed for a new run is not a record: the rest is the rule's.
        let c = parse_recorded("matmul=tiled,attention=wg64", "test").expect("parse");
        assert!(of(&c, "maskgit").is_empty() && of(&c, "mha").is_empty());
    }

    #[test]
    fn bad_choices_name_the_valid_ones() {
        let e = parse_choices("matmull=tiled", "X").expect_err("family");
        assert!(
            e.to_string()
                .contains("families: matmul, conv, maskgit, mha, attention"),
            "{e}"
        );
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
        let why = unsupported(
            &tiled,
            wgpu::Backend::Vulkan,
            &low,
            wgpu::Features::empty(),
            (8, 8),
        )
        .expect("refused");
        assert!(why.contains("16384 bytes of workgroup memory"), "{why}");
        let ok = |v: &str| {
            matmul_selectable(
                v,
                wgpu::Backend::Vulkan,
                &low,
                wgpu::Features::empty(),
                (8, 8),
            )
        };
        assert_eq!(rule("matmul", "large", false, ok), "general");
        // GPUs: f16 for imagination where the adapter has it, tiled_vec4 where not.
        assert_eq!(rule("matmul", "large", false, |_| true), "tiled_f16");
        assert_eq!(rule("matmul", "big", false, |_| true), "tiled_f16");
        assert_eq!(rule("matmul", "thin", false, |_| true), "tiled_vec4");
        let no_f16 = |v: &str| {
            matmul_selectable(
                v,
                wgpu::Backend::Vulkan,
                &wgpu::Limits::default(),
                wgpu::Features::SUBGROUP,
                (32, 64),
            )
        };
        assert_eq!(rule("matmul", "large", false, no_f16), "tiled_vec4");
        let why = unsupported(
            &family("matmul").expect("matmul").variants[6],
            wgpu::Backend::Vulkan,
            &wgpu::Limits::default(),
            wgpu::Features::SUBGROUP,
            (32, 64),
        )
        .expect("refused");
        assert!(why.contains("SHADER_F16"), "{why}");
        // The CPU rule never takes f16, whatever the adapter offers.
        for class in family("matmul").expect("matmul").classes {
            assert_ne!(
                rule("matmul", class, true, |_| true),
                "tiled_f16",
                "{class}"
            );
        }
        assert_eq!(rule("matmul", "large", true, |_| true), "shuffle");
        assert_eq!(rule("matmul", "big", true, |_| true), "packed");
        assert_eq!(rule("matmul", "small", true, |_| true), "shuffle");
        // Without subgroups of 8 lanes (a GPU, or an adapter lacking the feature) the CPU
        // rule falls back to the kernels that need none.
        let gpu_like = |v: &str| {
            matmul_selectable(
                v,
                wgpu::Backend::Vulkan,
                &wgpu::Limits::default(),
                wgpu::Features::SUBGROUP,
                (32, 64),
            )
        };
        assert_eq!(rule("matmul", "large", true, gpu_like), "fast");
        assert_eq!(rule("matmul", "big", true, gpu_like), "fast");
        assert_eq!(rule("matmul", "thin", true, gpu_like), "fast");
        assert_eq!(rule("matmul", "small", true, gpu_like), "general");
        let shuffle = family("matmul").expect("matmul").variants[4];
        let why = unsupported(
            &shuffle,
            wgpu::Backend::Vulkan,
            &wgpu::Limits::default(),
            wgpu::Features::SUBGROUP,
            (32, 64),
        )
        .expect("refused");
        assert!(why.contains("exactly 8 lanes"), "{why}");
        let why = unsupported(
            &shuffle,
            wgpu::Backend::Vulkan,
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
        let why = unsupported(
            &packed,
            wgpu::Backend::Vulkan,
            &few,
            wgpu::Features::SUBGROUP,
            (8, 8),
        )
        .expect("refused");
        assert!(why.contains("9 uniform buffers"), "{why}");
        // On GL no subgroup variant is ever selectable, whatever the adapter reports.
        for v in [shuffle, packed] {
            let why = unsupported(
                &v,
                wgpu::Backend::Gl,
                &wgpu::Limits::default(),
                wgpu::Features::SUBGROUP,
                (8, 8),
            )
            .expect("refused on GL");
            assert!(why.contains("GL back end"), "{why}");
        }
        let on_gl = |v: &str| {
            matmul_selectable(
                v,
                wgpu::Backend::Gl,
                &wgpu::Limits::default(),
                wgpu::Features::SUBGROUP,
                (8, 8),
            )
        };
        assert_eq!(rule("matmul", "large", true, on_gl), "fast");
        assert_eq!(rule("matmul", "big", true, on_gl), "fast");
        assert_eq!(rule("matmul", "small", true, on_gl), "general");
        assert_eq!(rule("attention", "all", false, |_| true), "wg64");
        assert!(
            unsupported(
                &tiled,
                wgpu::Backend::Vulkan,
                &wgpu::Limits::default(),
                wgpu::Features::empty(),
                (32, 32)
            )
            .is_none()
        );
    }
}
