//! The WGSL sources, compiled once per (file, entry point, override constants) and cached.
//!
//! Shapes never enter a pipeline key: they travel in each dispatch's uniform block, so one
//! pipeline serves every shape (on lavapipe each pipeline is an LLVM compile).

/// Every WGSL file of `shaders/`, by name. The naga test validates each without a device.
pub const SHADERS: &[(&str, &str)] = &[
    (
        "elementwise",
        include_str!("../../shaders/elementwise.wgsl"),
    ),
    ("reduce", include_str!("../../shaders/reduce.wgsl")),
    ("softmax", include_str!("../../shaders/softmax.wgsl")),
    ("layer_norm", include_str!("../../shaders/layer_norm.wgsl")),
    ("matmul", include_str!("../../shaders/matmul.wgsl")),
    (
        "matmul_shuffle",
        include_str!("../../shaders/matmul_shuffle.wgsl"),
    ),
    (
        "matmul_pack",
        include_str!("../../shaders/matmul_pack.wgsl"),
    ),
    ("matmul_f16", include_str!("../../shaders/matmul_f16.wgsl")),
    (
        "strided_copy",
        include_str!("../../shaders/strided_copy.wgsl"),
    ),
    ("concat", include_str!("../../shaders/concat.wgsl")),
    ("index", include_str!("../../shaders/index.wgsl")),
    ("random", include_str!("../../shaders/random.wgsl")),
    ("adam", include_str!("../../shaders/adam.wgsl")),
    ("maskgit", include_str!("../../shaders/maskgit.wgsl")),
    (
        "maskgit_predict",
        include_str!("../../shaders/maskgit_predict.wgsl"),
    ),
    ("fused_mlp", include_str!("../../shaders/fused_mlp.wgsl")),
    (
        "multi_head_attention",
        include_str!("../../shaders/multi_head_attention.wgsl"),
    ),
    (
        "rel_pos_attention",
        include_str!("../../shaders/rel_pos_attention.wgsl"),
    ),
    ("conv2d", include_str!("../../shaders/conv2d.wgsl")),
    (
        "conv_transpose",
        include_str!("../../shaders/conv_transpose.wgsl"),
    ),
    (
        "categorical",
        include_str!("../../shaders/categorical.wgsl"),
    ),
    (
        "categorical_kl",
        include_str!("../../shaders/categorical_kl.wgsl"),
    ),
    (
        "symlog_twohot",
        include_str!("../../shaders/symlog_twohot.wgsl"),
    ),
    ("returns", include_str!("../../shaders/returns.wgsl")),
    (
        "squared_error",
        include_str!("../../shaders/squared_error.wgsl"),
    ),
];

/// Snippets shared by several kernels, pulled in by a `//! include NAME` line (WGSL has no
/// includes of its own).
pub const INCLUDES: &[(&str, &str)] = &[
    (
        "threefry",
        include_str!("../../shaders/include/threefry.wgsl"),
    ),
    (
        "bcast_index",
        include_str!("../../shaders/include/bcast_index.wgsl"),
    ),
    (
        "matmul_params",
        include_str!("../../shaders/include/matmul_params.wgsl"),
    ),
    (
        "conv_geometry",
        include_str!("../../shaders/include/conv_geometry.wgsl"),
    ),
    (
        "maskgit_confidence",
        include_str!("../../shaders/include/maskgit_confidence.wgsl"),
    ),
    (
        "layer_norm_silu",
        include_str!("../../shaders/include/layer_norm_silu.wgsl"),
    ),
    (
        "online_attention",
        include_str!("../../shaders/include/online_attention.wgsl"),
    ),
];

/// Environment variable: a directory whose `NAME.wgsl` files replace the built-in kernel
/// files of the same name (shader development without a rebuild; the selftest's own test
/// breaks a kernel this way).
pub const SHADERS_DIR_ENV: &str = "EMERALD_SHADERS_DIR";

/// The source of kernel file `name` with its includes expanded: `$EMERALD_SHADERS_DIR/NAME.wgsl`
/// when that file exists (said on stderr), else the built-in one.
pub fn expanded(name: &str) -> Option<String> {
    let builtin = SHADERS.iter().find(|(n, _)| *n == name).map(|(_, s)| *s)?;
    let over = std::env::var_os(SHADERS_DIR_ENV)
        .filter(|d| !d.is_empty())
        .map(|d| std::path::PathBuf::from(d).join(format!("{name}.wgsl")))
        .filter(|f| f.is_file());
    match over.and_then(|f| std::fs::read_to_string(&f).ok().map(|t| (f, t))) {
        Some((f, text)) => {
            eprintln!(
                "kernel file `{name}` from {} ({SHADERS_DIR_ENV})",
                f.display()
            );
            expand(&text)
        }
        None => expand(builtin),
    }
}

fn expand(raw: &str) -> Option<String> {
    let mut out = String::with_capacity(raw.len());
    for line in raw.lines() {
        match line.strip_prefix("//! include ") {
            Some(inc) => out.push_str(
                INCLUDES
                    .iter()
                    .find(|(n, _)| *n == inc.trim())
                    .map(|(_, s)| *s)?,
            ),
            None => out.push_str(line),
        }
        out.push('\n');
    }
    Some(out)
}

/// Parses and validates one WGSL source with naga, as wgpu would; no device needed.
pub fn validate_wgsl(name: &str, src: &str) -> Result<(), String> {
    super::backends::Module::new(name, src).map(|_| ())
}
