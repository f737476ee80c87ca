//! Every kernel translates for Vulkan (SPIR-V), Metal (MSL), DX12 (HLSL) and GL (GLSL ES 3.1)
//! as wgpu 30 would translate it, with the override constants the engine uses; the SPIR-V
//! passes `spirv-val`; what each kernel needs from an adapter matches what the engine
//! declares and checks. No device: naga alone (issue 17).
//!
//! The pipelines come from `pipelines.txt`, the catalogue of every (file, entry point,
//! constants) the engine compiled while `tools/harvest-pipelines.sh` ran the kernel tests,
//! `selftest` and each preset's training; `tests/pipeline_catalogue.rs` fails, on a device,
//! when the engine compiles a pipeline the catalogue lacks. Every entry point is also
//! translated with its default constants, so a kernel missing from the catalogue is still
//! translated.

use emerald_wgpu::engine::backends::{Module, Output, Pipeline, TARGETS, Target};
use emerald_wgpu::engine::{device, kernels, variants};
use std::collections::BTreeMap;

const CATALOGUE: &str = include_str!("pipelines.txt");

fn modules() -> BTreeMap<&'static str, Module> {
    kernels::SHADERS
        .iter()
        .map(|(name, _)| {
            let src = kernels::expanded(name).expect("includes expand");
            (
                *name,
                Module::new(name, &src).expect("the naga test passes"),
            )
        })
        .collect()
}

fn catalogue() -> Vec<Pipeline> {
    CATALOGUE
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| Pipeline::parse(l).unwrap_or_else(|e| panic!("pipelines.txt: {e}")))
        .collect()
}

/// The catalogue, then every entry point with its default constants.
fn pipelines(mods: &BTreeMap<&'static str, Module>) -> Vec<Pipeline> {
    let mut all = catalogue();
    for (name, m) in mods {
        for e in m.entry_points() {
            all.push(Pipeline {
                shader: name.to_string(),
                entry: e,
                constants: Vec::new(),
            });
        }
    }
    all
}

/// Why the engine never selects `p` on an adapter of `target`'s back end (its variant needs
/// what such an adapter cannot have), or `None` when it may. Subgroups of 8 lanes are
/// assumed possible everywhere (llvmpipe's; DX12 on Intel can have them), so the shuffle
/// kernels are translated wherever subgroups exist at all.
fn never_selected(p: &Pipeline, target: Target) -> Option<String> {
    let (_, v) = variants::owner(&p.shader, &p.entry, &p.constant_refs())?;
    // Limits vary by adapter and are checked apart (below); here only what a back end
    // cannot have decides.
    let any = wgpu::Limits {
        max_storage_buffers_per_shader_stage: u32::MAX,
        max_uniform_buffers_per_shader_stage: u32::MAX,
        max_compute_workgroup_storage_size: u32::MAX,
        max_compute_invocations_per_workgroup: u32::MAX,
        max_uniform_buffer_binding_size: u64::MAX,
        ..Default::default()
    };
    variants::unsupported(
        v,
        target.backend(),
        &any,
        target.possible_features(),
        (8, 8),
    )
    .map(|why| format!("variant `{}` {why}", v.name))
}

/// Translates every pipeline for every target it can be selected on; returns the failures
/// and, per target, (translated, not selectable) counts.
fn translate_all(
    mods: &BTreeMap<&'static str, Module>,
    pipes: &[Pipeline],
    checked: bool,
    mut spirv: impl FnMut(&str, Target, &[u32]),
) -> (Vec<String>, Vec<(Target, usize, usize)>) {
    let mut failures = Vec::new();
    let mut counts: Vec<(Target, usize, usize)> = TARGETS.iter().map(|t| (*t, 0, 0)).collect();
    for p in pipes {
        let Some(m) = mods.get(p.shader.as_str()) else {
            failures.push(format!(
                "pipelines.txt names `{}`, which is not in shaders/; run tools/harvest-pipelines.sh",
                p.to_key()
            ));
            continue;
        };
        let s = match m.pipeline(&p.entry, &p.constant_refs()) {
            Ok(s) => s,
            Err(e) => {
                failures.push(e);
                continue;
            }
        };
        for (target, done, skipped) in counts.iter_mut() {
            if never_selected(p, *target).is_some() {
                *skipped += 1;
                continue;
            }
            match s.translate(*target, checked) {
                Ok(Output::Spirv(words)) => spirv(s.label(), *target, &words),
                Ok(Output::Text(t)) => assert!(!t.is_empty(), "{} for {target}: empty", s.label()),
                Err(e) => failures.push(e),
            }
            *done += 1;
        }
    }
    (failures, counts)
}

fn report(counts: &[(Target, usize, usize)]) {
    for (t, done, skipped) in counts {
        let t = t.to_string();
        eprintln!("{t:<22} {done:>5} pipelines translated, {skipped:>4} never selected there");
    }
}

#[test]
fn every_pipeline_translates_for_every_back_end() {
    let mods = modules();
    let pipes = pipelines(&mods);
    let mut failures = Vec::new();
    // Whole files first: wgpu-core validates a module with all its entry points.
    for t in TARGETS {
        for (name, m) in &mods {
            let any = pipes
                .iter()
                .any(|p| p.shader == *name && never_selected(p, *t).is_none());
            if any && let Err(e) = m.validate_for(*t) {
                failures.push(e);
            }
        }
    }
    for checked in [false, true] {
        let (f, counts) = translate_all(&mods, &pipes, checked, |_, _, _| {});
        eprintln!(
            "runtime checks {}:",
            if checked { "on" } else { "off (the default)" }
        );
        report(&counts);
        failures.extend(f);
        // Every target translated something, and only a target without subgroups or f16
        // (GL; f16 also HLSL below SM 6.2) left kernels out.
        for (t, done, skipped) in &counts {
            assert!(*done > 0, "nothing translated for {t}");
            if t.possible_features()
                .contains(wgpu::Features::SUBGROUP | wgpu::Features::SHADER_F16)
            {
                assert_eq!(
                    *skipped, 0,
                    "{t} has subgroups and f16, yet pipelines were left out"
                );
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} translation failures:\n{}",
        failures.len(),
        failures.join("\n\n")
    );
}

#[test]
fn the_subgroup_kernels_are_never_selected_on_gl() {
    let gl = Target::GlslEs { version: 310 };
    let mut left_out = Vec::new();
    for p in catalogue() {
        let needs = variants::owner(&p.shader, &p.entry, &p.constant_refs()).map(|(_, v)| v.needs);
        let subgroups = needs.is_some_and(|n| n.subgroups || n.shader_f16);
        assert_eq!(
            never_selected(&p, gl).is_some(),
            subgroups,
            "{}: left out on GL exactly when it needs subgroups or f16",
            p.to_key()
        );
        if subgroups {
            left_out.push(p.to_key());
        }
    }
    assert!(
        left_out.iter().any(|k| k.starts_with("matmul_shuffle:")),
        "the catalogue has shuffle kernels, and GL leaves them out: {left_out:?}"
    );
    let why = never_selected(
        &Pipeline::parse("matmul_shuffle:matmul_shuffle:WGY=4:BIAS=0").expect("key"),
        gl,
    )
    .expect("refused");
    assert!(why.contains("GL back end"), "{why}");
}

/// `spirv-val`, or `None` with the reason printed (a failure under `CI=true`).
fn spirv_val() -> Option<std::path::PathBuf> {
    let found = std::env::var_os("PATH").and_then(|p| {
        std::env::split_paths(&p)
            .map(|d| d.join("spirv-val"))
            .find(|f| f.is_file())
    });
    if found.is_none() {
        let why = "spirv-val not found (Debian/Ubuntu: `sudo apt-get install spirv-tools`, \
                   or run tools/install-spirv-tools.sh)";
        if std::env::var("CI").is_ok_and(|v| v == "true") {
            panic!("CI=true: {why}");
        }
        eprintln!("SKIPPED: {why}");
    }
    found
}

#[test]
fn spirv_val_accepts_every_spirv_output() {
    let Some(val) = spirv_val() else { return };
    let mods = modules();
    let pipes = pipelines(&mods);
    let dir = std::env::temp_dir().join(format!("emerald-spirv-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let mut files: Vec<(String, String, std::path::PathBuf)> = Vec::new();
    for checked in [false, true] {
        let (failures, _) = translate_all(&mods, &pipes, checked, |label, target, words| {
            let Target::Spirv { version } = target else {
                return;
            };
            // SPIR-V 1.0 is what Vulkan 1.0 takes, 1.3 what Vulkan 1.1 does.
            let env = if version >= (1, 3) {
                "vulkan1.1"
            } else {
                "vulkan1.0"
            };
            let f = dir.join(format!("{}.spv", files.len()));
            std::fs::write(&f, bytemuck::cast_slice::<u32, u8>(words)).expect("write spv");
            files.push((format!("{label} for {target}"), env.to_string(), f));
        });
        assert!(failures.is_empty(), "{}", failures.join("\n"));
    }
    let mut bad = Vec::new();
    for (label, env, f) in &files {
        let out = std::process::Command::new(&val)
            .args(["--target-env", env])
            .arg(f)
            .output()
            .expect("run spirv-val");
        if !out.status.success() {
            bad.push(format!(
                "{label}: spirv-val --target-env {env}: {}{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            ));
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    eprintln!("spirv-val: {} modules checked", files.len());
    assert!(files.len() > 100, "only {} SPIR-V modules", files.len());
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

/// The test's own proof that it can fail: a kernel with a construct one back end cannot
/// express, and one that needs more than the downlevel limits.
#[test]
fn an_unsupported_construct_fails_naming_kernel_entry_and_back_end() {
    // Metal has no 64-bit floats: naga's MSL writer does not support them.
    let src = "@group(0) @binding(0) var<storage, read_write> x: array<f64>;\n\
               @compute @workgroup_size(64)\n\
               fn doubles(@builtin(global_invocation_id) g: vec3<u32>) { x[g.x] = x[g.x] * 2.0lf; }\n";
    let m = Module::new("bad_kernel", src).expect("valid WGSL with every capability");
    let s = m.pipeline("doubles", &[]).expect("one entry");
    let msl = Target::Msl { version: (2, 3) };
    let e = match s.translate(msl, false) {
        Ok(_) => panic!("f64 translated for Metal"),
        Err(e) => e,
    };
    for part in ["bad_kernel::doubles", "MSL 2.3 (Metal)", "FLOAT64"] {
        assert!(e.contains(part), "`{part}` not in: {e}");
    }
    let e = m.validate_for(msl).expect_err("the file is refused too");
    assert!(e.contains("bad_kernel.wgsl for MSL 2.3"), "{e}");
    // The same kernel in f32 passes, so the failure above is the f64's.
    let f32_src = src.replace("f64", "f32").replace("2.0lf", "2.0");
    Module::new("good_kernel", &f32_src)
        .and_then(|m| m.pipeline("doubles", &[])?.translate(msl, false))
        .expect("f32 for Metal");

    // A workgroup of 1 024 invocations is over the downlevel limit of 256.
    let big = "@group(0) @binding(0) var<storage, read_write> x: array<f32>;\n\
               @compute @workgroup_size(1024)\n\
               fn wide(@builtin(global_invocation_id) g: vec3<u32>) { x[g.x] = 1.0; }\n";
    let m = Module::new("wide_kernel", big).expect("valid");
    let n = m
        .pipeline("wide", &[])
        .expect("entry")
        .needs()
        .expect("needs");
    let over = n.over(&wgpu::Limits::downlevel_defaults());
    assert_eq!(over.len(), 1, "{over:?}");
    assert!(
        over[0]
            .contains("max_compute_invocations_per_workgroup: needs 1024, the adapter offers 256"),
        "{over:?}"
    );
}

#[test]
fn declared_needs_match_the_shaders() {
    let mods = modules();
    let pipes = pipelines(&mods);
    let mut baseline = variants::Needs::default();
    let mut per_variant: BTreeMap<(&str, &str), variants::Needs> = BTreeMap::new();
    for p in &pipes {
        let m = &mods[p.shader.as_str()];
        let n = m
            .pipeline(&p.entry, &p.constant_refs())
            .and_then(|s| s.needs())
            .unwrap_or_else(|e| panic!("{e}"));
        let users = variants::users(&p.shader, &p.entry, &p.constant_refs());
        if users.is_empty() {
            baseline = baseline.max(n);
        }
        for (f, v) in users {
            let e = per_variant.entry((f.name, v.name)).or_default();
            *e = e.max(n);
        }
    }
    let mut wrong = Vec::new();
    for f in variants::FAMILIES {
        for v in f.variants {
            // A variant made only of other kernels (mha's `matmul`: the matmul family's
            // products and the softmax) needs nothing of its own.
            if v.kernels.is_empty() {
                if v.needs != variants::Needs::default() {
                    wrong.push(format!(
                        "{}.{}: no kernels of its own, yet it declares {:?}",
                        f.name, v.name, v.needs
                    ));
                }
                continue;
            }
            let Some(found) = per_variant.get(&(f.name, v.name)) else {
                wrong.push(format!(
                    "{}.{}: no pipeline of it in the catalogue",
                    f.name, v.name
                ));
                continue;
            };
            let declared = variants::Needs {
                subgroup_lanes: 0,
                ..v.needs
            };
            if *found != declared {
                wrong.push(format!(
                    "{}.{}: declared {declared:?}, the shaders need {found:?}",
                    f.name, v.name
                ));
            }
        }
    }
    if baseline != variants::BASELINE {
        wrong.push(format!(
            "BASELINE: declared {:?}, the kernels outside the variants need {baseline:?}",
            variants::BASELINE
        ));
    }
    assert!(
        wrong.is_empty(),
        "engine/variants.rs is out of step with the shaders:\n{}",
        wrong.join("\n")
    );
}

/// Every pipeline, each one reflected from its shader (not the declared needs), fits WebGPU's
/// default limits: at most 8 storage buffers and 12 uniform buffers per stage, 16 KiB of
/// workgroup memory, 256 invocations. Subgroups are a feature, checked apart.
#[test]
fn every_pipeline_fits_webgpu_default_limits() {
    let mods = modules();
    let default = wgpu::Limits::default();
    let mut over = Vec::new();
    let mut most_storage = 0;
    for p in pipelines(&mods) {
        let n = mods[p.shader.as_str()]
            .pipeline(&p.entry, &p.constant_refs())
            .and_then(|s| s.needs())
            .unwrap_or_else(|e| panic!("{e}"));
        most_storage = most_storage.max(n.storage_buffers);
        let o = n.over(&default);
        if !o.is_empty() {
            over.push(format!("{}: {}", p.to_key(), o.join(", ")));
        }
    }
    assert!(
        over.is_empty(),
        "over WebGPU's defaults:\n{}",
        over.join("\n")
    );
    assert_eq!(most_storage, 8, "the most storage buffers one kernel binds");
}

/// What the engine needs against WebGPU's two limit sets, exactly: a change here is a
/// change of which adapters can run it, and README's back-end section says the same.
#[test]
fn what_the_engine_needs_against_webgpu_default_and_downlevel_limits() {
    // WebGPU's default limits: every kernel fits (attention's backward binds 8 storage
    // buffers, the guarantee; it bound 12 before its biases and bounds shared one buffer).
    let default = wgpu::Limits::default();
    assert_eq!(device::check_limits(&default), Vec::<String>::new());
    // Downlevel (GL ES 3.1-class) adapters: 4 storage buffers per stage, 16 352 bytes of
    // workgroup memory; several kernels bind more buffers than that.
    let low = device::check_limits(&wgpu::Limits::downlevel_defaults());
    eprintln!("against downlevel_defaults: {low:?}");
    assert_eq!(
        low,
        vec![
            "max_storage_buffers_per_shader_stage: needs 7, the adapter offers 4".to_string(),
            "attention (no variant fits; wg256): max_storage_buffers_per_shader_stage: \
             needs 8, the adapter offers 4"
                .to_string(),
        ]
    );
    // One storage buffer fewer than the guarantee is refused, naming attention.
    let seven = wgpu::Limits {
        max_storage_buffers_per_shader_stage: 7,
        ..Default::default()
    };
    assert_eq!(
        device::check_limits(&seven),
        vec![
            "attention (no variant fits; wg256): max_storage_buffers_per_shader_stage: \
             needs 8, the adapter offers 7"
                .to_string()
        ]
    );
    // Every variant either fits the limits or is refused by `unsupported`.
    for limits in [default, seven] {
        for f in variants::FAMILIES {
            for v in f.variants {
                let over = v.needs.over(&limits);
                let refused = variants::unsupported(
                    v,
                    wgpu::Backend::Vulkan,
                    &limits,
                    wgpu::Features::SUBGROUP | wgpu::Features::SHADER_F16,
                    (8, 8),
                );
                assert_eq!(
                    over.is_empty(),
                    refused.is_none(),
                    "{}.{}: over {over:?}, refused {refused:?}",
                    f.name,
                    v.name
                );
            }
        }
    }
}

#[test]
fn the_catalogue_is_sorted_unique_and_names_real_kernels() {
    let mods = modules();
    let keys: Vec<String> = catalogue().iter().map(Pipeline::to_key).collect();
    let mut sorted = keys.clone();
    sorted.sort();
    sorted.dedup();
    assert_eq!(
        keys, sorted,
        "pipelines.txt is not sorted and unique; run tools/harvest-pipelines.sh"
    );
    assert!(keys.len() > 50, "{} pipelines", keys.len());
    for p in catalogue() {
        let m = mods
            .get(p.shader.as_str())
            .unwrap_or_else(|| panic!("{}: no such shader", p.to_key()));
        assert!(
            m.entry_points().contains(&p.entry),
            "{}: no such entry point",
            p.to_key()
        );
        // Each key reads back to itself.
        assert_eq!(
            Pipeline::parse(&p.to_key()).expect("parse"),
            p,
            "{}",
            p.to_key()
        );
    }
    // Every entry point of every file is in the catalogue: the engine uses them all.
    for (name, m) in &mods {
        for e in m.entry_points() {
            assert!(
                keys.iter()
                    .any(|k| k.starts_with(&format!("{name}:{e}:")) || *k == format!("{name}:{e}")),
                "{name}::{e} is never compiled by the harvest; dead code or a missing case"
            );
        }
    }
}
